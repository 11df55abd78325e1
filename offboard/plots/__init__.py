"""Figures a person wants to look at after a flight, a replay, a simulation or a comparison.

One module per figure kind: ``flight`` (top and side view at equal aspect, distance to the
target), ``commands`` (thrust and body rates with their limits), ``compare`` (paths of every
controller per scenario, box plots per figure); ``trace`` holds the data they draw (one time
origin: seconds since control start), ``sources`` builds it from a simulation, a replay or a
run folder, ``output`` writes the PNGs. matplotlib is optional (the ``plot`` extra) and is
imported only inside the functions that draw, so commands without ``--plot`` never load it.
"""

from __future__ import annotations

from typing import Any

MISSING = 'matplotlib is not installed (pip install -e ".[plot]")'


class PlotError(Exception):
    """A plot that cannot be drawn: matplotlib missing, nothing to draw, a file not written.

    The message is one line for the terminal."""


def available() -> bool:
    """Whether matplotlib can be imported (without importing it)."""
    import importlib.util

    return importlib.util.find_spec("matplotlib") is not None


def figure(**kwargs: Any) -> Any:
    """A new matplotlib Figure on the file-only Agg canvas (no pyplot state, no display).

    PlotError naming the ``plot`` extra when matplotlib is not installed."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise PlotError(MISSING) from None
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig
