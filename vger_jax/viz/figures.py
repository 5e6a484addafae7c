"""The one way a figure becomes PNG bytes.

Every figure function in ``vger_jax.viz`` returns a ``matplotlib.figure.Figure`` built without
pyplot (no global state, no display); ``figure_png`` renders it with the Agg canvas, so a
command can render everything in memory before it writes anything.
"""

from __future__ import annotations

import io


def figure_png(fig, dpi: int = 120, *, tight: bool = False) -> bytes:
    """PNG bytes of a matplotlib Figure (Agg canvas). tight: crop to the drawn content."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, **({"bbox_inches": "tight"} if tight else {}))
    return buf.getvalue()


__all__ = ["figure_png"]
