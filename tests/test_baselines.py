"""The baselines as policies: hand-engineered (depth), open loop, random; on the fake robot
with crafted depth and scores, and each completing an attempt in the simulated cell."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from fakes import FakeRobot
from test_handeng import CAM, render_depth

from handeye.baselines import (
    BaselineStep,
    HandEngineeredPolicy,
    OpenLoopConfig,
    OpenLoopPolicy,
    best_candidate,
    candidate_grasps,
    make_policy,
    object_goal,
)
from handeye.geometry import decode_motion
from handeye.robot import Observation
from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.rollout.policy import RandomPolicy

IMG = np.zeros((8, 8, 3), np.uint8)


@dataclass
class DepthRobot(FakeRobot):
    """The fake robot whose depth camera sees boxes standing on the table."""

    boxes: list[tuple[float, float, float, float, float, float]] | None = None

    def observe(self, depth: bool = False) -> Observation:
        obs = super().observe(depth)
        if not depth:
            return obs
        return Observation(obs.rgb, render_depth(self.camera, self.boxes or [], self.table_height))


class GoalScorer:
    """Scores a motion by how close its end lands to ``goal`` (x, y); counts its calls."""

    def __init__(self, robot: FakeRobot, goal: tuple[float, float]) -> None:
        self.robot, self.goal, self.calls = robot, np.array(goal), 0

    def score(self, i0: np.ndarray, it: np.ndarray, motions: np.ndarray) -> np.ndarray:
        self.calls += 1
        end = self.robot.pose()[:2] + decode_motion(motions)[:, :2]
        return np.exp(-np.sum((end - self.goal) ** 2, axis=1) / 0.01**2)


def test_hand_engineered_goes_above_the_planned_grasp_then_closes_on_it() -> None:
    robot = DepthRobot(camera=CAM, boxes=[(0.52, 0.05, 0.3, 0.10, 0.04, 0.05)])
    robot.move_to([0.4, -0.1, 0.25, 0.0])
    policy = HandEngineeredPolicy(pregrasp_height=0.1)
    rng = np.random.default_rng(0)
    first = policy.act(robot, IMG, IMG, 0, rng)
    assert robot.history[-1][0] == "out_of_view"  # the depth image shows no arm
    info = first.info
    assert isinstance(info, BaselineStep) and info.found and info.grasp is not None
    np.testing.assert_allclose(info.grasp[:2], (0.52, 0.05), atol=0.01)
    assert not first.close
    np.testing.assert_allclose(first.target[[0, 1, 3]], info.grasp[[0, 1, 3]])
    assert first.target[2] == pytest.approx(info.grasp[2] + 0.1)
    robot.move_to(first.target)
    second = policy.act(robot, IMG, IMG, 1, rng)
    assert second.close and second.info.branch == "close"
    np.testing.assert_allclose(second.target[[0, 1, 3]], info.grasp[[0, 1, 3]])
    assert second.target[2] == robot.table_height


def test_hand_engineered_closes_in_place_on_an_empty_bin() -> None:
    robot = DepthRobot(camera=CAM, boxes=[])
    attempt = run_attempt(robot, HandEngineeredPolicy(), np.random.default_rng(1), AttemptConfig())
    (decision,) = attempt.decisions
    assert isinstance(decision, BaselineStep) and not decision.found
    assert attempt.closed_by == "policy"
    # closed straight below the pose it decided at
    np.testing.assert_allclose(attempt.poses[-1][[0, 1, 3]], decision.pose[[0, 1, 3]])
    assert attempt.poses[-1][2] == robot.table_height


@pytest.mark.parametrize("seed", range(4))
def test_random_attempts_aimed_at_objects_close_on_one_of_them(seed: int) -> None:
    boxes = [(0.52, 0.05, 0.3, 0.10, 0.04, 0.05), (0.40, -0.12, 0.3, 0.04, 0.04, 0.08)]
    robot = DepthRobot(camera=CAM, boxes=boxes)
    policy = RandomPolicy(approach=1.0, jitter=0.01, goal=object_goal())
    attempt = run_attempt(robot, policy, np.random.default_rng(seed), AttemptConfig(steps=3))
    assert "out_of_view" in [h[0] for h in robot.history]  # its depth image shows no arm
    closed = attempt.poses[-1]
    centres = np.array([b[:2] for b in boxes])
    # the last move lands on the chosen object's centre, moved by the jitter
    assert np.min(np.abs(centres - closed[:2]).max(axis=1)) <= 0.01 + 0.01
    assert closed[2] == pytest.approx(robot.table_height)


def test_random_attempts_aimed_at_objects_fall_back_to_uniform_on_an_empty_bin() -> None:
    robot = DepthRobot(camera=CAM, boxes=[])
    assert object_goal()(robot, np.random.default_rng(0)) is None
    policy = RandomPolicy(approach=1.0, goal=object_goal())
    attempt = run_attempt(robot, policy, np.random.default_rng(0), AttemptConfig(steps=3))
    assert robot.workspace.contains(attempt.poses).all()
    with pytest.raises(ValueError, match="approach"):
        RandomPolicy(goal=object_goal())


def test_best_candidate_is_the_highest_scored() -> None:
    robot = FakeRobot()
    robot.move_to([0.5, 0.0, 0.2, 0.0])
    cands = candidate_grasps(robot.workspace, robot.table_height, np.random.default_rng(0), 300)
    assert np.all(cands[:, 2] == robot.table_height) and np.all(robot.workspace.contains(cands))
    scorer = GoalScorer(robot, (0.61, -0.07))
    best, scores = best_candidate(scorer, IMG, IMG, robot.pose(), cands)
    assert scores.shape == (300,) and best == int(np.argmax(scores))
    d = np.linalg.norm(cands[:, :2] - [0.61, -0.07], axis=1)
    assert best == int(np.argmin(d))


def test_open_loop_executes_its_first_choice_without_looking_again() -> None:
    robot = FakeRobot()
    scorer = GoalScorer(robot, (0.35, 0.15))
    policy = OpenLoopPolicy(0.08, scorer, OpenLoopConfig(candidates=400))
    attempt = run_attempt(robot, policy, np.random.default_rng(2), AttemptConfig(steps=6))
    first, second = attempt.decisions
    assert scorer.calls == 1  # one look, then no feedback
    assert first.scores is not None and first.grasp is not None
    assert first.branch == "move" and second.branch == "close"
    assert np.linalg.norm(first.grasp[:2] - [0.35, 0.15]) < 0.03
    np.testing.assert_allclose(attempt.poses[1], [*first.grasp[:2], 0.08, first.grasp[3]])
    np.testing.assert_allclose(attempt.poses[-1], first.grasp)  # closed at the grasp
    assert attempt.commanded[-1][2] == robot.table_height


def test_make_policy_needs_a_network_for_servo_and_open_loop() -> None:
    with pytest.raises(ValueError, match="needs a trained network"):
        make_policy("servo")
    with pytest.raises(ValueError, match="needs a trained network"):
        make_policy("open-loop")
    assert type(make_policy("random")).__name__ == "RandomPolicy"


@pytest.mark.sim
@pytest.mark.parametrize("method", ["random", "hand-engineered", "open-loop"])
def test_each_baseline_completes_an_attempt_in_the_cell(method: str) -> None:
    from handeye.sim.cell import SimCell
    from handeye.sim.config import CellConfig

    cfg = CellConfig(camera={"width": 48, "height": 48}, objects={"per_bin": 3, "set": "novel"})
    cell = SimCell(0, cfg)

    class Random:
        def score(self, i0: np.ndarray, it: np.ndarray, motions: np.ndarray) -> np.ndarray:
            assert i0.shape == it.shape == (48, 48, 3)
            return np.random.default_rng(len(motions)).random(len(motions))

    try:
        policy = make_policy(method, Random(), open_loop=OpenLoopConfig(candidates=64))  # type: ignore[arg-type]
        attempt = run_attempt(cell, policy, np.random.default_rng(3), AttemptConfig(steps=4))
        assert attempt.label in (0, 1) and len(attempt.images) == attempt.steps + 1
        assert attempt.poses[-1][2] < cell.table_height + 0.03  # closed down on the table
        if method != "random":
            assert attempt.closed_by == "policy" and attempt.steps == 3
    finally:
        cell.close()
