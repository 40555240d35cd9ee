"""The paper's Table 1 from failure rates: markdown, CSV, and a bar plot with 95% Wilson
intervals. Rows are methods, columns the protocols' windows; a cell reads
``failure% [low, high]``. Beside it, the servo against each baseline: the difference of
their failure rates with its 95% Newcombe interval (:func:`comparison_rows`)."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from handeye import report
from handeye.evaluate.protocols import Rate
from handeye.evaluate.stats import newcombe_interval


def format_rate(rate: Rate) -> str:
    """``"35.0% [26.4, 44.7]"``: the failure rate and its 95% interval, in percent."""
    lo, hi = rate.interval
    return f"{100 * rate.rate:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"


def _grid(rates: Sequence[Rate]) -> tuple[list[str], list[str], dict[tuple[str, str], Rate]]:
    methods = list(dict.fromkeys(r.method for r in rates))
    columns = list(dict.fromkeys(r.column for r in rates))
    return methods, columns, {(r.method, r.column): r for r in rates}


def _header(column: str, rates: dict[tuple[str, str], Rate]) -> str:
    ns = {r.n for (_, c), r in rates.items() if c == column}
    n = f"N = {ns.pop()}" if len(ns) == 1 else "N varies"
    return f"{column} ({n})"


def table_rows(rates: Sequence[Rate], rows_are: str = "method") -> list[list[str]]:
    """Header row then one row per method (``Rate.method``, headed ``rows_are``); a
    missing cell is ``"-"``."""
    methods, columns, by = _grid(rates)
    rows = [[rows_are, *(_header(c, by) for c in columns)]]
    for m in methods:
        rows.append([m, *(format_rate(by[m, c]) if (m, c) in by else "-" for c in columns)])
    return rows


def markdown_table(
    rates: Sequence[Rate], title: str | None = None, rows_are: str = "method"
) -> str:
    """Table 1 as a markdown table (failure rates, lower is better)."""
    return report.markdown_table(table_rows(rates, rows_are), title)


@dataclass(frozen=True)
class Difference:
    """``method``'s failure rate minus ``against``'s in one column, with the 95% Newcombe
    interval (``low``, ``high``) of the difference: below zero, ``method`` fails less
    often."""

    method: str
    against: str
    column: str
    difference: float
    low: float
    high: float

    def to_dict(self) -> dict[str, object]:
        return {
            "method": self.method,
            "against": self.against,
            "column": self.column,
            "difference": self.difference,
            "ci95": [self.low, self.high],
        }


def differences(rates: Sequence[Rate], method: str = "servo") -> list[Difference]:
    """``method`` against each other method, per column (empty without ``method`` or
    another method)."""
    methods, columns, by = _grid(rates)
    out: list[Difference] = []
    for other in (m for m in methods if m != method):
        for c in columns:
            a, b = by.get((method, c)), by.get((other, c))
            if a is not None and b is not None:
                lo, hi = newcombe_interval(a.failures, a.n, b.failures, b.n)
                out.append(Difference(method, other, c, a.rate - b.rate, lo, hi))
    return out


def comparison_rows(rates: Sequence[Rate], method: str = "servo") -> list[list[str]]:
    """Header row then one row per other method: ``method``'s failure rate minus that
    method's, in points, ``"-0.6 [-8.3, +7.1]"`` (:func:`differences`); no rows, not even
    the header, when there is nothing to compare."""
    found = differences(rates, method)
    if not found:
        return []
    columns = list(dict.fromkeys(d.column for d in found))
    by = {(d.against, d.column): d for d in found}
    rows = [[f"{method} minus", *columns]]
    for other in dict.fromkeys(d.against for d in found):
        cells = [
            f"{100 * d.difference:+.1f} [{100 * d.low:+.1f}, {100 * d.high:+.1f}]"
            if (d := by.get((other, c))) is not None
            else "-"
            for c in columns
        ]
        rows.append([other, *cells])
    return rows


def comparison_table(rates: Sequence[Rate], method: str = "servo") -> str:
    """:func:`comparison_rows` as markdown under a title, or ``""`` with nothing to compare."""
    rows = comparison_rows(rates, method)
    if not rows:
        return ""
    title = (
        f"{method} against each method: difference of failure rates in points, 95% "
        f"Newcombe intervals (below zero: {method} fails less often)"
    )
    return report.markdown_table(rows, title)


def pooled(tables: Sequence[Sequence[Rate]]) -> list[Rate]:
    """Several runs' Table 1 (e.g. one per seed) as one: each method's failures and
    attempts summed per column, in the order first seen; a column that some run lacks is
    left out, so every pooled cell holds every run."""
    cells: dict[tuple[str, str], list[Rate]] = {}
    for table in tables:
        for r in table:
            cells.setdefault((r.method, r.column), []).append(r)
    return [
        Rate(m, c, sum(r.failures for r in rs), sum(r.n for r in rs))
        for (m, c), rs in cells.items()
        if len(rs) == len(tables)
    ]


def csv_table(rates: Sequence[Rate], rows_are: str = "method") -> str:
    """Table 1 as CSV, the same cells as :func:`markdown_table`."""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(table_rows(rates, rows_are))
    return buf.getvalue()


def bar_plot(rates: Sequence[Rate], path: str | Path, title: str = "Failure rates") -> Path:
    """Grouped bars (one group per column, one bar per method) with 95% interval whiskers."""
    import textwrap

    import numpy as np

    methods, columns, by = _grid(rates)
    x = np.arange(len(columns))
    width = 0.8 / max(len(methods), 1)
    fig, ax = report.figure((3.5 + 1.6 * len(columns), 4.0))
    for i, m in enumerate(methods):
        vals: list[float] = []
        err: list[list[float]] = [[], []]
        for c in columns:
            r = by.get((m, c))
            v = 100 * r.rate if r else np.nan
            lo, hi = (100 * b for b in r.interval) if r else (np.nan, np.nan)
            vals.append(v)
            err[0].append(v - lo)
            err[1].append(hi - v)
        ax.bar(x + (i - (len(methods) - 1) / 2) * width, vals, width, yerr=err, capsize=3, label=m)
    ax.set_xticks(x, [textwrap.fill(_header(c, by), 18) for c in columns], fontsize=8)
    ax.set_ylabel("failure rate (%)")
    ax.set_ylim(0, 100)
    ax.set_title(textwrap.fill(title, 70), fontsize=9)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return report.save_figure(fig, path)
