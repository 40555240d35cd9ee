"""``benchmarks/diagnostics/ceiling.py`` on tiny synthetic data, and the ground truth it reads."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from handeye.data.shards import ShardWriter
from handeye.data.synthetic import make_records
from handeye.data.truth import closing_offsets

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "diagnostics" / "ceiling.py"


def _write(root: Path, n: int, truth: bool) -> Path:
    with ShardWriter(root, {"synthetic": True}, records_per_shard=64) as w:
        for r in make_records(n, steps=2, size=16):
            if not truth:
                r.extra.pop("truth")
            w.write(r)
    return root


def test_ceiling_script_scores_ground_truth(tmp_path: Path) -> None:
    data = _write(tmp_path / "d", 60, truth=True)
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(data), "--folds", "3"],
        capture_output=True,
        text=True,
        check=True,
    )
    result = json.loads(out.stdout)
    assert result["attempts"] == 60 and result["without_truth"] == 0
    # synthetic success is exactly "the closing point lies within the blob's radius"
    assert result["auc_nearest_distance"] == pytest.approx(1.0)
    assert result["auc_nearest_distance_at_i0"] == pytest.approx(1.0)  # nothing moves here
    assert 0.5 < result["auc_boosting_3_nearest"] <= 1.0


def test_ceiling_script_refuses_data_without_truth(tmp_path: Path) -> None:
    data = _write(tmp_path / "d", 12, truth=False)
    out = subprocess.run([sys.executable, str(SCRIPT), str(data)], capture_output=True, text=True)
    assert out.returncode == 2 and "12 without" in out.stderr


def test_closing_offsets_are_in_the_gripper_frame_nearest_first() -> None:
    extra = {"truth": {"objects_at_image": [{}, {"a": [1.0, 0.1, 0.0], "b": [1.0, 0.0, 0.0]}]}}
    pose = np.array([1.0, 0.0, 0.0, np.pi / 2])  # the gripper's x axis along the robot's y
    x = closing_offsets(pose, extra, nearest=3)
    assert x is not None
    np.testing.assert_allclose(x, [0, 0, 0, 0.1, 0, 0, 1, 1, 1], atol=1e-12)
    assert closing_offsets(pose, {}) is None
