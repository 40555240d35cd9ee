"""``benchmarks/diagnostics/planner_features.py``: what the planner perceives, as a ranking
of a dataset's grasps."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from handeye.data.shards import ShardWriter
from handeye.data.synthetic import make_records

ROOT = Path(__file__).parents[1]
SCRIPT = ROOT / "benchmarks" / "diagnostics" / "planner_features.py"


@pytest.mark.sim
def test_planner_features_rank_counterfactual_grasps(counterfactual_grasps: Path) -> None:
    """On grasps from saved scenes each attempt gets the five features, their AUCs lie in
    [0, 1] (or are absent where every grasp had one outcome), and the near-and-aligned
    closes and the rest split the attempts."""
    data = counterfactual_grasps
    done = subprocess.run(
        [sys.executable, str(SCRIPT), str(data), "--near", "0.05", "--aligned", "90"],
        capture_output=True,
        text=True,
        check=True,
    )
    doc = json.loads(done.stdout[done.stdout.index("{") :])  # pybullet prints first
    assert doc["attempts"] == 12
    assert set(doc["auc"]) == {"distance", "highest", "height", "yaw_error", "short_side"}
    for auc in doc["auc"].values():
        assert auc is None or 0.0 <= auc <= 1.0
    assert doc["near_and_aligned"]["attempts"] + doc["the_rest"]["attempts"] == 12


def test_planner_features_refuse_data_without_the_truth(tmp_path: Path) -> None:
    with ShardWriter(tmp_path / "data", {"synthetic": True}) as w:
        for r in make_records(4):
            w.write(r)
    done = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "data")], capture_output=True, text=True
    )
    assert done.returncode == 2 and "gripper_at_image" in done.stderr
    assert "Traceback" not in done.stderr
