"""Table 1 pooled over several evaluations (e.g. the report seeds 1000-1002): each
method's failures and attempts summed per column, with 95% Wilson intervals, and the
servo against each method with 95% Newcombe intervals; prints Markdown.

    .venv/bin/python benchmarks/diagnostics/pool.py runs/eval-1000 runs/eval-1001 ...

Each argument is a ``handeye evaluate --out`` directory (its ``evaluation.json``). The
runs should differ only in their seed: the robots, objects, cell and network are checked
to be the same, and the title names them with the seeds.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from handeye.evaluate.protocols import Rate
from handeye.evaluate.report import comparison_table, markdown_table, pooled

SAME = ("robots", "first_robot", "with_replacement", "without_replacement", "attempt")


def load(path: Path) -> dict[str, Any]:
    """An evaluation.json, or a one-line error naming the file."""
    f = path / "evaluation.json" if path.is_dir() else path
    try:
        data: dict[str, Any] = json.loads(f.read_text())
        data["rates"] = [
            Rate(r["method"], r["column"], int(r["failures"]), int(r["n"])) for r in data["rates"]
        ]
    except (OSError, ValueError, KeyError, TypeError) as e:
        sys.exit(f"{f}: expected a handeye evaluate evaluation.json ({e})")
    return data


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="handeye evaluate --out directories")
    a = ap.parse_args()
    runs = [load(p) for p in a.runs]
    first = runs[0]
    for path, run in zip(a.runs[1:], runs[1:], strict=True):
        differ = [k for k in SAME if run["config"].get(k) != first["config"].get(k)]
        if run["cell"] != first["cell"]:
            differ.append("cell")
        if run.get("model_version") != first.get("model_version"):
            differ.append("model_version")
        if differ:
            sys.exit(f"{path}: differs from {a.runs[0]} in {differ}; pool runs of one setting")
    cfg = first["config"]
    lo, n = cfg["first_robot"], cfg["robots"]
    seeds = ", ".join(str(r["config"]["seed"]) for r in runs)
    objects = first["cell"].get("objects", {}).get("set", "?")
    title = (
        f"Failure rates on {objects} objects, robots {lo}-{lo + n - 1}, seeds {seeds} pooled, "
        "95% Wilson intervals"
    )
    rates = pooled([r["rates"] for r in runs])
    print(markdown_table(rates, title))
    print()
    print(comparison_table(rates))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
