"""offboard.plots: figures drawn from small real data (a short simulation, a recorded flight,
a two-seed comparison), checked through their Figure objects and as PNG files."""

from __future__ import annotations

import csv
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offboard.config import Config, with_overrides
from offboard.plots import MISSING, PlotError
from offboard.plots.trace import break_at_gaps
from offboard.simulate import simulate

mpl = pytest.importorskip("matplotlib")

FIXTURES = Path(__file__).parent / "fixtures" / "pre_refactor"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path: Path) -> tuple[int, int]:
    """Height and width of a PNG file (it must decode)."""
    from matplotlib.image import imread

    assert path.read_bytes()[:8] == PNG_MAGIC
    img = imread(path)
    return int(img.shape[0]), int(img.shape[1])


def _lines_with_label(ax, start: str):
    return [ln for ln in ax.get_lines() if str(ln.get_label()).startswith(start)]


def _hlines(ax) -> list[float]:
    """The y of every horizontal line spanning the axes (axhline)."""
    out = []
    for ln in ax.get_lines():
        x, y = np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)
        if len(y) == 2 and y[0] == y[1] and list(x) == [0.0, 1.0]:
            out.append(float(y[0]))
    return out


@pytest.fixture(scope="module")
def sim():
    cfg = with_overrides(Config(), controller="pid")
    return cfg, simulate(cfg, duration_s=3.0, seed=1)


def test_flight_figure_of_a_simulation_has_equal_aspect_views_and_the_target(sim):
    from offboard.plots.flight import flight_figure
    from offboard.plots.sources import trace_from_sim

    cfg, result = sim
    fig = flight_figure(trace_from_sim(result, cfg))
    top, side, dist = fig.axes
    assert top.get_aspect() == 1.0 and side.get_aspect() == 1.0
    assert (top.get_xlabel(), top.get_ylabel()) == ("east [m]", "north [m]")
    assert (side.get_xlabel(), side.get_ylabel()) == ("north [m]", "altitude -D [m]")
    # the true path is drawn as it is: east/north in the top view, north/altitude-up on the side
    (true_top,) = _lines_with_label(top, "true path")
    np.testing.assert_array_equal(true_top.get_xdata(), result.true_ned_m[:, 1])
    np.testing.assert_array_equal(true_top.get_ydata(), result.true_ned_m[:, 0])
    (true_side,) = _lines_with_label(side, "true path")
    np.testing.assert_array_equal(true_side.get_ydata(), -result.true_ned_m[:, 2])
    assert _lines_with_label(top, "estimate") and _lines_with_label(top, "measured")
    # the 0.5 m circle around the target, in data units
    circles = [p for p in top.patches if type(p).__name__ == "Circle"]
    assert len(circles) == 1 and circles[0].get_radius() == 0.5
    assert circles[0].center == (
        result.summary["target_ned_m"][1],
        result.summary["target_ned_m"][0],
    )
    assert dist.get_yscale() == "log" and 0.5 in _hlines(dist)
    assert dist.get_xlabel().startswith("time since control start [s]")


def test_commands_figure_marks_hover_thrust_and_saturation(sim):
    from offboard.plots.commands import commands_figure
    from offboard.plots.sources import trace_from_sim

    cfg, result = sim
    fig = commands_figure(trace_from_sim(result, cfg))
    thrust_ax, rate_ax = fig.axes
    assert {0.0, 1.0, cfg.vehicle.hover_thrust} <= set(_hlines(thrust_ax))
    lim = cfg.vehicle.max_rate_rad_s
    assert {lim[0], -lim[0], lim[2], -lim[2]} <= set(_hlines(rate_ax))
    (thrust,) = _lines_with_label(thrust_ax, "thrust sent")
    np.testing.assert_array_equal(thrust.get_ydata(), result.commands[result.sent, 0])
    assert len([ln for ln in rate_ax.get_lines() if "rate" in str(ln.get_label())]) == 3
    assert rate_ax.get_ylabel() == "body rate FRD [rad/s]"


def test_simulate_plot_writes_two_pngs(tmp_path, sim):
    from offboard.plots.output import plot_simulation

    cfg, result = sim
    line = plot_simulation(tmp_path / "p", result, cfg)
    assert line.startswith("plot: ")
    for name in ("simulate_flight.png", "simulate_commands.png"):
        h, w = _is_png(tmp_path / "p" / name)
        assert h > 300 and w > 600


def test_break_at_gaps_puts_nan_where_dt_exceeds_three_medians():
    t = np.array([0.0, 0.01, 0.02, 0.03, 0.2, 0.21, 0.22])
    v = np.arange(7.0)[:, None] * np.ones((1, 3))
    t2, v2 = break_at_gaps(t, v)
    assert t2.shape == (8,) and v2.shape == (8, 3)
    assert np.isnan(t2[4]) and np.isnan(v2[4]).all()
    np.testing.assert_array_equal(np.delete(v2, 4, axis=0), v)
    t3, v3 = break_at_gaps(t[:4], v[:4])  # regular: unchanged
    assert t3 is not None and not np.isnan(t3).any() and v3.shape == (4, 3)


def _run_folder_with_truth_and_gap(tmp_path: Path) -> Path:
    """The recorded pid flight (fixture), with a truth.csv written from its reported path."""
    from offboard.link.tlog import read_flight

    folder = tmp_path / "run"
    shutil.copytree(FIXTURES / "pid", folder)
    samples = read_flight(folder / "offboard.tlog", 245, 191)
    with open(folder / "truth.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "pos_n_m", "pos_e_m", "pos_d_m", "mode"])
        for s in samples:
            w.writerow([s.obs.t_s, *(s.obs.pos_ned_m + 0.01), "OFFBOARD"])
        w.writerow(["bad", "row", "", "", ""])  # skipped, not fatal
    return folder


def test_run_folder_trace_has_truth_estimate_and_one_time_origin(tmp_path):
    from offboard.plots.flight import flight_figure
    from offboard.plots.output import plot_run_folder
    from offboard.plots.sources import trace_from_run_folder

    folder = _run_folder_with_truth_and_gap(tmp_path)
    trace = trace_from_run_folder(folder)
    labels = [s.label for s in trace.paths]
    assert labels[0] == "true path (truth.csv)" and any(x.startswith("estimate") for x in labels)
    assert trace.t0_boot_s is not None and trace.break_gaps
    # time 0 is the first controlled sample, for the paths and the commands alike
    assert trace.cmd_t_s[0] == 0.0
    est = next(s for s in trace.paths if s.label.startswith("estimate"))
    assert est.t_s[0] == 0.0
    assert f"boot time {trace.t0_boot_s:.3f} s" in trace.time_label
    fig = flight_figure(trace)
    assert fig.axes[2].get_xlabel() == trace.time_label
    assert plot_run_folder(folder).startswith("plot: ")
    for name in ("flight.png", "commands.png"):
        _is_png(folder / name)


def test_replay_lines_break_at_telemetry_gaps(tmp_path):
    from offboard.link.tlog import read_flight
    from offboard.plots.commands import commands_figure
    from offboard.plots.flight import flight_figure
    from offboard.plots.sources import trace_from_replay
    from offboard.replay import Row

    samples = read_flight(FIXTURES / "pid" / "offboard.tlog", 245, 191)
    rows = [Row(s, ran=s.controlled, computed=s.recorded) for s in samples]
    del rows[1200:1260]  # a telemetry gap of 60 samples while in control
    trace = trace_from_replay(rows, (20.0, 0.0, -5.0), Config(), "replay")
    fig = flight_figure(trace)
    (line,) = _lines_with_label(fig.axes[0], "reported")
    assert np.isnan(np.asarray(line.get_xdata(), float)).sum() == 1
    (thrust,) = _lines_with_label(commands_figure(trace).axes[0], "thrust sent")
    assert np.isnan(np.asarray(thrust.get_ydata(), float)).sum() == 1


def test_replay_cli_plot_writes_both_figures(tmp_path, capsys):
    from offboard.cli import main

    out = tmp_path / "out"
    tlog = tmp_path / "run" / "offboard.tlog"
    shutil.copytree(FIXTURES / "pid", tmp_path / "run")
    assert main(["replay", str(tlog), "--out", str(out), "--plot", "--quiet"]) == 0
    for name in ("replay_flight.png", "replay_commands.png"):
        _is_png(out / name)


def test_compare_figures_paths_of_every_controller_and_a_box_per_figure(tmp_path):
    from offboard.compare import FIGURES, plot_paths, run_comparison
    from offboard.plots.compare import boxes_figure
    from offboard.sim.scenarios import SCENARIOS

    cfg = Config()
    sc = [SCENARIOS["paper"]]
    comp = run_comparison(cfg, ["pid", "improved"], sc, [0, 1], 1, 1.0, keep_paths=True)
    written = plot_paths(tmp_path, cfg, sc, comp.paths, 0, comp.per_seed)
    assert sorted(p.name for p in written) == ["boxes_paper.png", "paths_paper.png"]
    for p in written:
        _is_png(p)
    fig = boxes_figure("paper", {c: v["paper"] for c, v in comp.per_seed.items()}, FIGURES)
    visible = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in visible] == list(FIGURES)
    ticks = [t.get_text() for t in visible[0].get_xticklabels()]
    assert [t.split("\n")[0] for t in ticks] == ["pid", "improved"]
    assert all(t.endswith("/2 reached") for t in ticks)


def test_without_matplotlib_one_line_names_the_extra(monkeypatch, sim):
    from offboard.plots import figure
    from offboard.plots.output import plot_simulation

    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    with pytest.raises(PlotError, match=re.escape('pip install -e ".[plot]"')):
        figure()
    cfg, result = sim
    line = plot_simulation(Path("/nonexistent"), result, cfg)
    assert line == f"plot: not written: {MISSING}" and "\n" not in line


def test_commands_do_not_import_matplotlib():
    code = (
        "import sys\n"
        "import offboard.cli.fly, offboard.cli.demo, offboard.cli.replay\n"
        "import offboard.cli.simulate, offboard.cli.compare\n"
        "assert 'matplotlib' not in sys.modules, 'matplotlib imported'\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
