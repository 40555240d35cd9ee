"""``benchmarks/diagnostics/failures.py``: the failure causes on scripted values, and a
short witnessed session with scripted grasps for the ceiling."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest
from conftest import diagnostic

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "diagnostics" / "failures.py"


@pytest.fixture(scope="module")
def failures() -> ModuleType:
    return diagnostic("failures")


@pytest.mark.parametrize(
    ("pinched", "touched", "held", "height", "nearest", "cause"),
    [
        (False, False, False, 0.001, 0.10, "empty"),
        (False, False, False, 0.001, 0.02, "beside"),
        (False, True, False, 0.001, 0.08, "beside"),  # one finger grazed it
        (False, False, False, 0.05, 0.01, "too_high"),
        (False, True, False, 0.03, 0.01, "too_high"),
        (True, True, False, 0.001, 0.01, "lost_at_lift"),
        (True, True, False, 0.04, 0.01, "lost_at_lift"),  # pinched on top of another
        (True, True, True, 0.001, 0.01, "dropped"),
        (False, True, True, 0.001, 0.01, "other"),
    ],
)
def test_classify_names_each_cause(
    failures: ModuleType,
    pinched: bool,
    touched: bool,
    held: bool,
    height: float,
    nearest: float,
    cause: str,
) -> None:
    assert cause in failures.CAUSES
    assert failures.classify(pinched, touched, held, height, nearest) == cause
    assert failures.classify(pinched, touched, held, height, nearest, success=True) is None


def test_disturbed_looks_at_the_object_nearest_the_close(failures: ModuleType) -> None:
    before = {"a": [0.0, 0.0, 0.0], "b": [0.2, 0.0, 0.0]}
    pushed = {"a": [0.015, 0.0, 0.0], "b": [0.2, 0.0, 0.0]}
    assert failures.disturbed(before, pushed, [0.02, 0.0])
    assert not failures.disturbed(before, pushed, [0.19, 0.0])  # b did not move
    assert not failures.disturbed(before, before, [0.0, 0.0])
    assert failures.nearest_distance(pushed, [0.015, 0.04, 0.3]) == pytest.approx(0.04)
    assert failures.nearest_distance({}, [0.0, 0.0]) == float("inf")


def test_failures_script_counts_add_up(tmp_path: Path) -> None:
    rows, table = tmp_path / "rows.json", tmp_path / "table.md"
    cmd = [sys.executable, str(SCRIPT), "--methods", "random", "--attempts", "2"]
    cmd += ["--ceiling", "2", "--out", str(rows), "--table", str(table)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    result = json.loads(out.stdout[out.stdout.index("{") :])  # pybullet prints first
    r = result["methods"]["random"]
    assert r["attempts"] == 2 and 0 <= r["failures"] <= 2
    assert sum(r["by_cause"].values()) == r["failures"]
    ceiling = r["ceiling"]
    assert ceiling["attempts"] + ceiling["not_tried"] == 2 and ceiling["k"] == 2
    assert 0 <= ceiling["single_grasp"] <= ceiling["best_of_k"] <= 1
    assert ceiling["failure_rate"] == pytest.approx(1 - ceiling["best_of_k"])
    kept = json.loads(rows.read_text())
    assert len(kept) == 2 and all(len(k["ceiling"]) == 2 for k in kept)
    assert sum(not k["success"] for k in kept) == r["failures"]
    assert all((k["cause"] is None) == k["success"] for k in kept)
    lines = table.read_text().splitlines()
    assert lines[0].startswith("| method | failures |") and lines[2].startswith("| random | ")
