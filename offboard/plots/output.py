"""Writing figures as PNG files, and the one-line notes the commands print about them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from offboard.plots import PlotError
from offboard.plots.trace import FlightTrace

DPI = 100


def save(fig: Any, path: Path) -> Path:
    """Write fig as a PNG at path (parents created); PlotError (one line) when it cannot."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=DPI)
    except OSError as exc:
        raise PlotError(f"cannot write {path}: {exc.strerror or exc}") from None
    return path


def write_flight_plots(trace: FlightTrace, folder: Path, stem: str = "") -> list[Path]:
    """folder/<stem>flight.png and folder/<stem>commands.png."""
    from offboard.plots.commands import commands_figure
    from offboard.plots.flight import flight_figure

    return [
        save(flight_figure(trace), folder / f"{stem}flight.png"),
        save(commands_figure(trace), folder / f"{stem}commands.png"),
    ]


def note(paths: list[Path]) -> str:
    """What the commands print after writing plots."""
    return "plot: " + ", ".join(str(p) for p in paths)


def plot_run_folder(folder: Path) -> str:
    """Plots of a flight's run folder (fly, demo); the line to print (written, or why not)."""
    from offboard.plots.sources import trace_from_run_folder

    try:
        return note(write_flight_plots(trace_from_run_folder(folder), folder))
    except PlotError as exc:
        return f"plot: not written: {exc}"


def plot_replay(
    folder: Path, rows: list[Any], target_ned_m: tuple[float, float, float], cfg: Any, tlog: Path
) -> str:
    """Plots of a replay (``offboard.replay`` rows) as folder/replay_*.png; the line to print."""
    from offboard.plots.sources import trace_from_replay

    try:
        trace = trace_from_replay(rows, target_ned_m, cfg, f"offboard replay: {tlog}")
        return note(write_flight_plots(trace, folder, "replay_"))
    except PlotError as exc:
        return f"plot: not written: {exc}"


def plot_simulation(folder: Path, result: Any, cfg: Any) -> str:
    """Plots of ``offboard.simulate.SimResult`` as folder/simulate_*.png; the line to print."""
    from offboard.plots.sources import trace_from_sim

    try:
        return note(write_flight_plots(trace_from_sim(result, cfg), folder, "simulate_"))
    except PlotError as exc:
        return f"plot: not written: {exc}"
