"""``benchmarks/diagnostics/patch_probe.py``: a small head on one image's patch at the grasp."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import diagnostic

from handeye.data.shards import ShardWriter
from handeye.data.synthetic import make_records

ROOT = Path(__file__).parents[1]
SCRIPT = ROOT / "benchmarks" / "diagnostics" / "patch_probe.py"


def test_patches_are_centred_on_the_pixel() -> None:
    """A patch centred on a pixel's centre reads that pixel in its middle, for every
    channel."""
    images = np.zeros((1, 16, 16, 4), dtype=np.float32)
    images[0, 5, 9] = [1.0, 2.0, 3.0, 4.0]  # row 5 (v), column 9 (u)
    out = diagnostic("patch_probe").patches(images, np.array([[9.5, 5.5]]), 5)
    assert out.shape == (1, 4, 5, 5)
    assert torch.equal(out[0, :, 2, 2], torch.tensor([1.0, 2.0, 3.0, 4.0]))
    assert float(out[0].abs().sum()) == 10.0  # nothing else lit


@pytest.mark.sim
def test_patch_probe_trains_and_scores_on_counterfactual_grasps(
    counterfactual_grasps: Path,
) -> None:
    data = counterfactual_grasps
    probe = ["--image", "-1", "--epochs", "2", "--patch", "8", "--channels", "rgb", "d"]
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--train", str(data), "--test", f"same={data}", *probe],
        capture_output=True,
        text=True,
        check=True,
    )
    doc = json.loads(done.stdout[done.stdout.index("{") :])  # pybullet prints first
    assert doc["image"] == -1 and doc["train_attempts"] == 12
    assert doc["tests"]["same"][0] == 12
    for channels in ("rgb", "d"):
        run = doc[channels]
        assert len(run["epochs"]) == 2 and run["epoch"] in (1, 2)
        assert run["at_epoch"] == run["epochs"][run["epoch"] - 1]
        auc = run["at_epoch"]["same"]
        assert auc is None or 0.0 <= auc <= 1.0


def test_patch_probe_refuses_data_without_the_truth(tmp_path: Path) -> None:
    with ShardWriter(tmp_path / "data", {"synthetic": True}) as w:
        for r in make_records(4):
            w.write(r)
    d = str(tmp_path / "data")
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--train", d, "--test", f"x={d}"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "gripper_at_image" in done.stderr
    assert "Traceback" not in done.stderr
