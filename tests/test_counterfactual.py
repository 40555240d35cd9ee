"""``scripts/collect_counterfactual.py``: grasps from one saved scene, written as attempts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from handeye.baselines.handeng import HandEngConfig, grasp_pose, graspable_objects
from handeye.data.dataset import GraspSamples
from handeye.data.shards import read_records
from handeye.sim.cell import SimCell

SCRIPT = Path(__file__).parents[1] / "scripts" / "collect_counterfactual.py"


def test_the_grasps_of_a_scene_share_i0_and_read_as_t2_attempts(tmp_path: Path) -> None:
    """Every grasp of a scene starts from its I_0 and saved state: one I_0 for all, two
    moving images each, the label the simulator's truth, the objects' positions at every
    image; the trainer's dataset reads them with the final pixel and dense targets."""
    out = tmp_path / "cf"
    args = ["--robots", "0", "--scenes", "2", "--grasps", "3", "--per-bin", "3"]
    done = subprocess.run(
        [sys.executable, str(SCRIPT), *args, "--workers", "1", "--out", str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert '"grasps": 6' in done.stdout
    records = sorted(read_records(out), key=lambda r: r.attempt)
    assert [r.attempt for r in records] == list(range(6))
    for scene in (records[:3], records[3:]):
        for r in scene:
            assert r.steps == 2 and r.policy == "counterfactual" and len(r.images) == 3
            np.testing.assert_array_equal(r.images[0], scene[0].images[0])
            assert r.label == int(r.lifted_truth)
            truth = r.extra["truth"]
            assert len(truth["objects_at_image"]) == 3 and truth["objects_at_image"][0]
            assert truth["objects_at_image"][0] == scene[0].extra["truth"]["objects_at_image"][0]
            # the gripper starts above the table and ends on it
            assert r.poses[0, 2] > r.poses[1, 2]
    assert not np.array_equal(records[0].images[0], records[3].images[0])  # a new scene
    samples = GraspSamples(out, pixels=True, dense=4)
    assert len(samples) == 12
    assert bool(torch.isfinite(samples[0].pixel).all()) and samples[0].dense_targets.shape == (4,)


def test_bad_counts_are_refused_without_a_traceback(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--robots", "0", "--scenes", "0", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "--scenes" in done.stderr and "Traceback" not in done.stderr


def test_planner_aimed_grasps_take_the_planners_objects_at_its_yaw(tmp_path: Path) -> None:
    """``--aim planner`` (no jitter): every grasp closes at the centre and yaw of a grasp the
    hand-engineered planner plans on the scene's I_0 depth, the table height beneath; with
    no ``--offset`` and ``--yaw-offset``, from straight above it at the grasp's yaw, as the
    planner descends."""
    out = tmp_path / "cf"
    args = ["--robots", "0", "--scenes", "1", "--grasps", "4", "--per-bin", "4"]
    aim = ["--aim", "planner", "--jitter", "0", "--yaw-jitter", "0"]
    aim += ["--offset", "0", "--yaw-offset", "0", "--height", "0.1", "0.1"]
    subprocess.run(
        [sys.executable, str(SCRIPT), *args, *aim, "--workers", "1", "--out", str(out)],
        capture_output=True,
        text=True,
        check=True,
    )
    cell = SimCell(0)
    try:
        ws, table, calibration = cell.workspace, cell.table_height, cell.calibration()
    finally:
        cell.close()
    records = list(read_records(out))
    he = HandEngConfig()
    planned = [
        grasp_pose(o, ws, table, he)
        for o in graspable_objects(records[0].depths[0], calibration, ws, table, he)
    ]
    assert planned and len(records) == 4
    for r in records:
        grasp = r.commanded[0]
        # the stored depth is rounded: the planner finds the same grasps to a fraction of a mm
        assert min(np.abs(grasp - g)[[0, 1, 3]].max() for g in planned) < 2e-3
        assert grasp[2] == table
        start = r.poses[0]
        assert np.abs(start[[0, 1, 3]] - grasp[[0, 1, 3]]).max() < 5e-3, (start, grasp)
        assert abs(start[2] - (table + 0.1)) < 5e-3
