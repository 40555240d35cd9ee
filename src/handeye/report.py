"""The one report writer: Markdown tables and matplotlib figures for every artifact
(Table 1, Table 2, the loop's summary, the reproduction's report).

Figures are drawn on their own Agg canvas (:class:`matplotlib.figure.Figure`), never
through pyplot, so writing a plot neither changes the caller's backend nor keeps the
figure alive in pyplot's registry. matplotlib is imported when a figure is made.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def markdown_table(rows: Sequence[Sequence[object]], title: str | None = None) -> str:
    """A Markdown table, ``rows[0]`` its header, cells as ``str``; with ``title``, a bold
    line and a blank line above it. Ends with a newline."""
    if not rows:
        raise ValueError("markdown_table: expected a header row, got no rows")
    lines = [f"**{title}**", ""] if title else []
    lines.append("| " + " | ".join(map(str, rows[0])) + " |")
    lines.append("|" + "---|" * len(rows[0]))
    lines += ["| " + " | ".join(map(str, r)) + " |" for r in rows[1:]]
    return "\n".join(lines) + "\n"


def figure(figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    """A figure of ``figsize`` inches with one axes, on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.subplots()


def save_figure(fig: Figure, path: str | Path, dpi: int = 120) -> Path:
    """Lay out ``fig`` tightly and write it to ``path`` (the format from its suffix)."""
    out = Path(path)
    fig.tight_layout()
    fig.savefig(out, dpi=dpi)
    return out
