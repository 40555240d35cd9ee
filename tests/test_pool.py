"""Table 1 pooled over runs: :func:`handeye.evaluate.report.pooled` and
``benchmarks/diagnostics/pool.py``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from handeye.evaluate.protocols import Rate
from handeye.evaluate.report import pooled

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "diagnostics" / "pool.py"


def test_pooled_sums_each_cell_and_drops_a_column_some_run_lacks() -> None:
    one = [Rate("servo", "with", 3, 10), Rate("random", "with", 7, 10), Rate("servo", "w10", 1, 4)]
    two = [Rate("random", "with", 5, 10), Rate("servo", "with", 4, 10)]
    assert pooled([one, two]) == [Rate("servo", "with", 7, 20), Rate("random", "with", 12, 20)]
    assert pooled([one]) == one


def write_run(out: Path, seed: int, failures: int, first_robot: int = 100) -> Path:
    out.mkdir()
    rates = [
        {"method": m, "column": "with replacement", "failures": f, "n": 100}
        for m, f in (("servo", failures), ("hand-engineered", 20))
    ]
    config = {"seed": seed, "robots": 4, "first_robot": first_robot}
    doc = {"config": config, "cell": {"objects": {"set": "novel"}}, "rates": rates}
    (out / "evaluation.json").write_text(json.dumps(doc))
    return out


def test_pool_prints_the_pooled_table_and_refuses_runs_of_other_robots(tmp_path: Path) -> None:
    a, b = write_run(tmp_path / "a", 1000, 30), write_run(tmp_path / "b", 1001, 40)
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(a), str(b)], capture_output=True, text=True, check=True
    )
    assert "robots 100-103, seeds 1000, 1001 pooled" in out.stdout
    assert "| servo | 35.0% [28.7, 41.8] |" in out.stdout  # 70 of 200
    assert "+15.0 [" in out.stdout  # servo minus hand-engineered, 35% - 20%
    other = write_run(tmp_path / "c", 1002, 30, first_robot=0)
    refused = subprocess.run(
        [sys.executable, str(SCRIPT), str(a), str(other)], capture_output=True, text=True
    )
    assert refused.returncode != 0 and "first_robot" in refused.stderr
    assert "Traceback" not in refused.stderr
