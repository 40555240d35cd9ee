"""Diagnostic: what grasping with replacement gives back. Each grasped object is dropped
back into the bin by the drop test, on top of the others; the paper notes that the protocol
"allows the robot to repeatedly pick up easy objects". Per method, over the with-replacement
sessions of one or more ``handeye evaluate --out`` directories (their ``jobs.jsonl``): the
success rate, the success rate of the attempt after a success and after a failure, and how
many attempts grasped the very object that the attempt before had grasped and dropped back
(the simulator's truth, ``held_name``). Prints one JSON document.

    .venv/bin/python benchmarks/diagnostics/replacement.py runs/eval-0 [runs/eval-1 ...]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any


class ReplacementError(ValueError):
    """A directory without the evaluation's per-attempt records."""


def sessions(path: Path) -> dict[tuple[str, int], list[dict[str, Any]]]:
    """The with-replacement attempts of ``path/jobs.jsonl`` by (method, session), in order."""
    f = path / "jobs.jsonl" if path.is_dir() else path
    if not f.is_file():
        raise ReplacementError(f"{f}: not found (expected a `handeye evaluate --out` directory)")
    out: dict[tuple[str, int], list[dict[str, Any]]] = defaultdict(list)
    for n, line in enumerate(f.read_text().splitlines(), 1):
        try:
            attempts = json.loads(line)["attempts"]
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise ReplacementError(f"{f}, line {n}: expected a job with 'attempts' ({e})") from e
        for a in attempts:
            if a["protocol"] == "with":
                out[(a["method"], a["session"])].append(a)
    for seq in out.values():
        seq.sort(key=lambda a: a["attempt"])
    return out


def replacement(paths: list[Path]) -> dict[str, Any]:
    """Per method: attempts, success, success after a success / after a failure, and the
    attempts that held the object the one before held (``regrasped``)."""
    tally: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for path in paths:
        for (method, _), seq in sessions(path).items():
            t = tally[method]
            t["attempts"] += len(seq)
            t["successes"] += sum(bool(a["success"]) for a in seq)
            for before, now in itertools.pairwise(seq):
                kind = "after_success" if before["success"] else "after_failure"
                t[kind] += 1
                t[f"{kind}_successes"] += bool(now["success"])
                held = now.get("held_name")
                t["regrasped"] += bool(before["success"] and held and held == before["held_name"])
    if not tally:
        raise ReplacementError(f"{', '.join(map(str, paths))}: no with-replacement attempts")

    def rate(k: int, n: int) -> float | None:
        return round(k / n, 4) if n else None

    def after(t: dict[str, int], kind: str) -> list[int | float | None]:
        return [t[kind], rate(t[f"{kind}_successes"], t[kind])]

    return {
        m: {
            "attempts": t["attempts"],
            "success": rate(t["successes"], t["attempts"]),
            "after_success": after(t, "after_success"),
            "after_failure": after(t, "after_failure"),
            "regrasped": t["regrasped"],
            "regrasped_share_of_successes": rate(t["regrasped"], t["successes"]),
        }
        for m, t in tally.items()
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+", help="`handeye evaluate --out` directories")
    a = ap.parse_args()
    try:
        doc = replacement(a.runs)
    except (ReplacementError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
