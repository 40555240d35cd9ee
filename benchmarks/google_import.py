"""Google grasping dataset import: conversion speed and bytes per attempt.

Uses synthetic attempts in the dataset's format, written by the tests' independent
TFRecord writer (tests/test_google_bench.py); prints one line per stored size and a
final JSON line.

    .venv/bin/python benchmarks/google_import.py --attempts 8 --sizes 512 256 0 --noise 6
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_google_bench import bench


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--attempts", type=int, default=8)
    ap.add_argument("--sizes", type=int, nargs="+", default=[512], help="0 = native 640x512")
    ap.add_argument("--noise", type=float, default=6.0)
    ap.add_argument("--work", default="/tmp/handeye-google-bench")
    a = ap.parse_args()
    rows = bench(Path(a.work), a.attempts, [s or None for s in a.sizes], a.noise)
    for r in rows:
        print(
            f"size={r['size'] or 'native'}: {r['attempts_per_s']:.2f} attempts/s, "
            f"input {r['input_bytes_per_attempt'] / 1e6:.2f} MB/attempt, stored "
            f"{r['bytes_per_attempt'] / 1e6:.2f} MB/attempt -> "
            f"{r['bytes_per_attempt'] * 800_000 / 1e12:.2f} TB for 800,000 attempts"
        )
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
