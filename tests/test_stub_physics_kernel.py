"""The stub's compiled RK4 stages (sitl_stub.physics_kernel) are the Python-float stages of
sitl_stub.physics bit for bit, on random states, commands and disturbances."""

from __future__ import annotations

import numpy as np

from offboard.config import Config
from sitl_stub import physics_kernel
from sitl_stub.physics import Disturbance, Plant


def test_compiled_rk4_stages_equal_the_python_floats_bit_for_bit() -> None:
    p = Config().vehicle
    plant = Plant(p)
    consts = physics_kernel.pack(p)
    rng = np.random.default_rng(7)
    for k in range(500):
        s = rng.normal(size=17) * (10.0 ** rng.integers(-3, 3))
        s[6:10] /= np.linalg.norm(s[6:10])
        s[13:17] = rng.uniform(0.0, p.max_rotor_speed_rad_s, 4)
        cmd = rng.uniform(0.0, p.max_rotor_speed_rad_s, 4)
        dist = Disturbance(rng.normal(size=3) * 3, rng.normal(size=3), rng.normal(size=3) * 0.1)
        dt = float(rng.choice([1e-3, 5e-4, 2.5e-3]))
        got = physics_kernel.rk4_stages(
            s, cmd, dist.wind_ned_m_s, dist.accel_ned_m_s2, dist.ang_accel_frd_rad_s2, dt, consts
        )
        want = np.array(plant._rk4_stages(s.tolist(), cmd.tolist(), dist, dt))
        assert got.tobytes() == want.tobytes(), f"case {k}: {np.max(np.abs(got - want))}"


def test_plant_step_is_the_python_formulation() -> None:
    """Plant.step on the compiled stages gives the state the Python stages give."""
    p = Config().vehicle
    a, b = Plant(p, np.array([0.0, 0.0, -5.0])), Plant(p, np.array([0.0, 0.0, -5.0]))
    rng = np.random.default_rng(3)
    for _ in range(300):
        cmd = rng.uniform(500.0, 700.0, 4)
        dist = Disturbance(rng.normal(size=3), rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.01)
        a.step(1e-3, cmd, dist)
        s1 = np.array(b._rk4_stages(b.s.tolist(), cmd.tolist(), dist, 1e-3))
        q = s1[6:10]
        q /= np.sqrt(q.dot(q))
        s1[13:17] = np.clip(s1[13:17], 0.0, p.max_rotor_speed_rad_s)
        b.s = s1
        assert a.s.tobytes() == b.s.tobytes()
