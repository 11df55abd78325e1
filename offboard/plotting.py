"""matplotlib, when it is installed (the optional ``plot`` extra), on the file-only Agg backend."""

from __future__ import annotations

from typing import Any

MISSING = 'matplotlib is not installed (pip install -e ".[plot]")'


def pyplot() -> Any | None:
    """matplotlib.pyplot on the Agg backend, or None when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt
