"""A flight's memory is flat (issue 12, item 8): tracemalloc over lockstep control steps of the
default controller against the stub, counting bytes (not time). Before the fix the per-step lists
of the flight record grew ~350 bytes a step (measured 351 B/step over steps 1000..6000); the
record is now streaming figures, fixed-size histograms and a preallocated, decimated trace.
"""

from __future__ import annotations

import copy
import io
import tracemalloc

import pytest
from test_fly_e2e import Stub, free_udp_port

from offboard.config import Config
from offboard.controller import make_controller
from offboard.fly import FlyOptions, Output, fly

FROM_STEP, TO_STEP = 600, 2600  # after the 5 s hover-estimate tail has filled (500 steps)
MAX_GROWTH_B_PER_STEP = 20.0


class Probe:
    """The default controller, reading tracemalloc's traced bytes at two step counts."""

    marks: dict[int, int]

    def __init__(self, cfg, target, seed):
        self.c = make_controller(cfg, target, seed)
        self.n = 0
        self.marks = {}

    def hover_command(self, t_s):
        return self.c.hover_command(t_s)

    @property
    def disturbance_estimate(self):
        return getattr(self.c, "disturbance_estimate", None)

    def update(self, obs):
        self.n += 1
        if self.n in (FROM_STEP, TO_STEP):
            self.marks[self.n] = tracemalloc.get_traced_memory()[0]
        return self.c.update(obs)

    def __deepcopy__(self, memo):  # the copy timed before OFFBOARD reads nothing
        p = Probe.__new__(Probe)
        p.c, p.n, p.marks = copy.deepcopy(self.c, memo), -(10**9), {}
        return p


@pytest.mark.slow
def test_memory_per_control_step_is_flat_in_lockstep(tmp_path):
    probes: list[Probe] = []

    def factory(cfg, target, seed):
        probes.append(Probe(cfg, target, seed))
        return probes[-1]

    port = free_udp_port()
    stub = Stub(port, "--lockstep")
    tracemalloc.start(1)
    try:
        opts = FlyOptions(
            cfg=Config(),
            url=f"udpin:127.0.0.1:{port}",
            log_dir=tmp_path / "log",
            connect_timeout_s=30.0,
            controller_factory=factory,
            lockstep=True,
            duration_s=(TO_STEP + 20) * Config().dt_s,
        )
        result = fly(opts, Output(0, io.StringIO(), io.StringIO()))
    finally:
        tracemalloc.stop()
        stub.stop()
    assert result.exit_code == 0, result.summary
    assert result.summary["steps"] >= TO_STEP
    marks = probes[-1].marks
    growth = (marks[TO_STEP] - marks[FROM_STEP]) / (TO_STEP - FROM_STEP)
    assert growth < MAX_GROWTH_B_PER_STEP, f"{growth:.1f} bytes per step"
