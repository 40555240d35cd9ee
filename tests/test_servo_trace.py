"""``benchmarks/diagnostics/servo_trace.py``: a short with-replacement session traced."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from conftest import diagnostic

from handeye.baselines.handeng import (
    HandEngConfig,
    find_objects,
    grasp_pose,
    plan_grasp,
    scene_points,
)
from handeye.geometry import encode_motion
from handeye.model import build_model
from handeye.model.checkpoint import save_checkpoint
from handeye.pipelines.recipes import train_config
from handeye.rollout.policy import Action, Decision
from handeye.sim.cell import SimCell

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "diagnostics" / "servo_trace.py"


def test_servo_trace_reports_every_attempt(tmp_path: Path) -> None:
    rows = tmp_path / "rows.json"
    cmd = [sys.executable, str(SCRIPT), "--method", "random", "--attempts", "2"]
    out = subprocess.run([*cmd, "--out", str(rows)], capture_output=True, text=True, check=True)
    result = json.loads(out.stdout[out.stdout.index("{") :])  # pybullet prints first
    assert result["attempts"] == 2 and 0 <= result["successes"] <= 2
    assert sum(b["attempts"] for b in result["by_distance_m"].values()) == 2
    assert all(0.1 < cm < 10 for cm in result["cm_per_pixel_by_robot"].values())
    kept = json.loads(rows.read_text())
    assert len(kept) == 2 and all(r["distance"] >= 0 for r in kept)


def test_servo_trace_refuses_random_yaw_for_the_servo() -> None:
    cmd = [sys.executable, str(SCRIPT), "--method", "servo", "--random-yaw"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode == 2 and "--random-yaw" in out.stderr


def test_servo_trace_runs_the_servo_on_oracle_pixels(tmp_path: Path) -> None:
    """The calibration in place of the forward model: the servo runs on the true pixels."""
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "cpu.pt", build_model(train_config("cpu").model))
    cmd = [sys.executable, str(SCRIPT), "--checkpoint", str(ckpt), "--attempts", "1"]
    out = subprocess.run([*cmd, "--oracle-pixels"], capture_output=True, text=True, check=True)
    result = json.loads(out.stdout[out.stdout.index("{") :])
    assert result["oracle_pixels"] and result["attempts"] == 1
    assert 0 <= result["score_best_at_ceiling"] <= 1  # the ReLU head's ceiling is read


def test_servo_trace_oracle_head_closes_on_an_object() -> None:
    """The ground truth in place of the network: open loop goes to an object's centre."""
    cmd = [sys.executable, str(SCRIPT), "--method", "open-loop", "--oracle-head"]
    out = subprocess.run([*cmd, "--attempts", "2"], capture_output=True, text=True, check=True)
    result = json.loads(out.stdout[out.stdout.index("{") :])
    assert result["oracle_head"] and result["attempts"] == 2
    assert result["median_distance_m"] < 0.03  # the nearest centre, up to actuation error


def test_servo_trace_applies_a_condition() -> None:
    cmd = [sys.executable, str(SCRIPT), "--method", "random", "--attempts", "1"]
    push = ["--condition", "push", "--push-speed", "2"]
    out = subprocess.run([*cmd, *push], capture_output=True, text=True, check=True)
    result = json.loads(out.stdout[out.stdout.index("{") :])
    assert result["conditions"] == ["push"] and result["attempts"] == 1
    assert result["push_speed"] == 2.0
    refused = subprocess.run([*cmd, "--push-speed", "2"], capture_output=True, text=True)
    assert refused.returncode == 2 and "--push-speed" in refused.stderr


def test_servo_trace_refuses_the_oracle_head_for_a_baseline() -> None:
    cmd = [sys.executable, str(SCRIPT), "--method", "random", "--oracle-head"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode == 2 and "--oracle-head" in out.stderr


def test_servo_trace_sets_evaluation_keys() -> None:
    cmd = [sys.executable, str(SCRIPT), "--method", "servo", "--oracle-head", "--attempts", "1"]
    refine = ["--set", "servo.close_ratio=0.95"]
    out = subprocess.run([*cmd, *refine], capture_output=True, text=True, check=True)
    result = json.loads(out.stdout[out.stdout.index("{") :])
    assert result["set"] == {"servo.close_ratio": 0.95} and result["attempts"] == 1
    bad = subprocess.run([*cmd, "--set", "servo.refine=0.3"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--set" in bad.stderr and "refine" in bad.stderr


Looked = tuple[Any, SimCell, Any]


@pytest.fixture
def looked() -> Iterator[Looked]:
    """The diagnostic as a module, a filled cell and a ``FirstDepth`` over it that holds
    I_0's depth (the arm out of view)."""
    trace = diagnostic("servo_trace")
    cell = SimCell(0)
    try:
        cell.fill(cell.sample_object_names(np.random.default_rng(0)), seed=0)
        robot = trace.FirstDepth(cell)
        robot.move_out_of_view()
        robot.observe(depth=True)
        yield trace, cell, robot
    finally:
        cell.close()


def test_servo_yaw_override_takes_the_planners_yaw_for_the_nearest_object(looked: Looked) -> None:
    """``--servo-yaw planner``: a target near an object segmented in I_0's depth gets the
    planner's grasp yaw for it; ``random`` changes the yaw and nothing else."""
    trace, cell, robot = looked
    cfg = HandEngConfig()
    args = (cell.workspace, cell.table_height, cfg)
    obj = find_objects(scene_points(robot.depth, cell.calibration(), *args), *args)[0]
    aim = np.array([*obj.centre, cell.table_height + 0.05, 3.0])

    class Aim:
        def act(self, *_: object) -> Action:
            return Action(aim.copy(), False, Decision(0, "move", aim, aim))

    image = np.zeros((2, 2, 3), np.uint8)
    rng = np.random.default_rng(1)
    planner = trace.YawOverride(Aim(), "planner", cfg)
    got = planner.act(robot, image, image, 0, rng).target
    assert got[3] == pytest.approx(grasp_pose(obj, *args)[3])
    assert np.array_equal(got[:3], aim[:3])
    uniform = trace.YawOverride(Aim(), "random", cfg).act(robot, image, image, 0, rng).target
    assert uniform[3] != aim[3] and np.array_equal(uniform[:3], aim[:3])


def test_planner_variant_grasps_the_object_it_is_told_to(looked: Looked) -> None:
    """``--planner-pick``: ``lowest`` grasps the lowest graspable object the planner
    segments, ``highest`` plans as the planner does; ``random_yaw`` keeps the position."""
    trace, cell, robot = looked
    cfg = HandEngConfig()
    args = (cell.workspace, cell.table_height, cfg)
    depth = robot.depth
    objects = find_objects(scene_points(depth, cell.calibration(), *args), *args)
    assert len({round(o.top, 4) for o in objects}) > 1  # a choice to make
    image = np.zeros((2, 2, 3), np.uint8)

    def grasp(pick: str, random_yaw: bool = False) -> np.ndarray:
        policy = trace.PlannerVariant(0.10, cfg, pick, random_yaw)
        policy.act(cell, image, image, 0, np.random.default_rng(1))
        assert policy._grasp is not None
        return policy._grasp

    lowest = min(objects, key=lambda o: o.top)
    highest = max(objects, key=lambda o: o.top)
    assert np.allclose(grasp("lowest"), grasp_pose(lowest, *args))
    assert np.allclose(grasp("highest"), grasp_pose(highest, *args))
    turned = grasp("highest", random_yaw=True)
    assert np.allclose(turned[:3], grasp_pose(highest, *args)[:3])
    assert turned[3] != pytest.approx(grasp_pose(highest, *args)[3])


def test_planner_oracle_scores_best_at_the_planners_grasp_point(looked: Looked) -> None:
    """``--oracle-target planner``: commands score by how near they end to the grasp point
    the planner picks on I_0's depth; the flag needs ``--oracle-head``."""
    trace, cell, robot = looked
    oracle = trace.PlannerOracle(HandEngConfig())
    oracle.cell = cell
    oracle.look(robot, 0)
    planned = plan_grasp(robot.depth, cell.calibration(), cell.workspace, cell.table_height)
    assert planned is not None and oracle.goal is not None
    np.testing.assert_allclose(oracle.goal, planned.pose[:2])
    here = cell.true_pose()
    to_goal = np.array([*(oracle.goal - here[:2]), 0.0, 0.0])
    aside = to_goal + np.array([0.05, 0.0, 0.0, 0.0])
    image = np.zeros((2, 2, 3), np.uint8)
    scores = oracle.score(image, image, encode_motion(np.stack([to_goal, aside])))
    assert scores[0] == pytest.approx(0.95) and scores[1] < 0.2
    cmd = [sys.executable, str(SCRIPT), "--method", "servo", "--oracle-target", "planner"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode == 2 and "--oracle-target" in out.stderr
