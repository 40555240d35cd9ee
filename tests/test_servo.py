"""Algorithm 1 on crafted network outputs, run against the fake robot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from fakes import FakeRobot
from PIL import Image

from handeye.geometry import FloatArray, encode_motion
from handeye.model import GraspNet, GraspPredictor, ModelConfig
from handeye.model.predictor import Inference
from handeye.robot import Robot
from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.rollout.policy import Action, Decision, EpsilonGreedy, RandomPolicy
from handeye.servo import (
    CLOSE_NOW,
    RegionBox,
    ServoConfig,
    ServoPolicy,
    ServoStep,
    servo_step,
)
from handeye.servo.visualize import save_attempt, score_colour

IMG = np.zeros((8, 8, 3), np.uint8)


class ConstScorer:
    """g(I_t, ∅) = ``close`` (∅ as it is or projected to the table: no horizontal move,
    no turn); g(I_t, v) = ``move`` for every other command."""

    def __init__(self, close: float, move: float) -> None:
        self.close, self.move = close, move
        self.seen: list[np.ndarray] = []

    def score(self, i0: np.ndarray, it: np.ndarray, motions: np.ndarray) -> np.ndarray:
        assert motions.shape[1:] == (5,) and motions.dtype == np.float32
        self.seen.append(motions)
        out = np.full(len(motions), self.move)
        still = np.all(motions[:, [0, 1, 3, 4]] == CLOSE_NOW[0, [0, 1, 3, 4]], axis=1)
        out[still & (motions[:, 2] <= 0)] = self.close
        return out


def decide(scorer: ConstScorer, seed: int = 0, **cfg: object) -> tuple[FakeRobot, ServoStep]:
    robot = FakeRobot()
    robot.move_to([0.5, 0.0, 0.2, 0.0])
    config = ServoConfig.model_validate(cfg)
    step = servo_step(
        scorer, IMG, IMG, robot.pose(), robot.workspace, robot.table_height,
        np.random.default_rng(seed), config,
    )  # fmt: skip
    return robot, step


def test_fake_robot_implements_the_protocol() -> None:
    assert isinstance(FakeRobot(), Robot)


def test_close_branch_descends_and_closes() -> None:
    robot, step = decide(ConstScorer(close=0.95, move=1.0))
    assert step.branch == "close" and step.p == pytest.approx(0.95)
    np.testing.assert_allclose(step.target, [0.5, 0.0, robot.table_height, 0.0])
    attempt = run_attempt(robot, ServoPolicy(ConstScorer(0.95, 1.0)), np.random.default_rng(0))
    assert attempt.closed_by == "policy" and len(attempt.decisions) == 1
    # one move (down to the table), then the closing step: "close without moving"
    assert attempt.steps == 2
    assert attempt.poses[-1][2] == pytest.approx(robot.table_height)
    assert "close" in [k for k, _ in robot.history]


def test_close_now_is_scored_as_the_descent_to_the_table() -> None:
    scorer = ConstScorer(close=0.95, move=1.0)
    robot, step = decide(scorer)
    close_now = scorer.seen[-1]  # after CEM's batches, the one "close now" command
    assert close_now.shape == (1, 5)
    expected = encode_motion(np.array([[0.0, 0.0, robot.table_height - 0.2, 0.0]]))
    np.testing.assert_allclose(close_now, expected, atol=1e-6)
    assert step.branch == "close"


def test_close_target_stays_in_the_workspace_when_the_pose_drifted_out() -> None:
    robot = FakeRobot()
    pose = np.array([0.7005, 0.0, 0.1, 0.0])  # 0.5 mm past the workspace's x edge
    step = servo_step(
        ConstScorer(0.95, 1.0), IMG, IMG, pose, robot.workspace, robot.table_height,
        np.random.default_rng(0), ServoConfig(),
    )  # fmt: skip
    assert step.branch == "close" and robot.workspace.contains(step.target)


@pytest.mark.parametrize("seed", range(10))
def test_raise_branch_keeps_v_star_xy_yaw_and_lifts_4_to_10_cm(seed: int) -> None:
    robot, step = decide(ConstScorer(close=0.3, move=0.9), seed)
    assert step.branch == "raise" and step.p <= 0.5
    assert step.cem is not None
    v_star = step.cem.best_motion
    np.testing.assert_allclose(step.target[[0, 1]], step.pose[[0, 1]] + v_star[[0, 1]])
    assert np.isclose(np.cos(step.target[3] - step.pose[3] - v_star[3]), 1.0)
    assert 0.04 <= step.target[2] - robot.table_height <= 0.10


def test_move_branch_executes_v_star() -> None:
    _, step = decide(ConstScorer(close=0.6, move=0.9))
    assert step.branch == "move" and 0.5 < step.p <= 0.9
    assert step.cem is not None
    expected = step.pose + step.cem.best_motion
    np.testing.assert_allclose(step.target[:3], expected[:3])
    assert np.isclose(np.cos(step.target[3] - expected[3]), 1.0)


def test_thresholds_are_config() -> None:
    _, step = decide(ConstScorer(close=0.6, move=0.9), close_ratio=0.6)
    assert step.branch == "close"
    with pytest.raises(ValueError, match="raise_ratio"):
        ServoConfig(raise_ratio=0.95)
    with pytest.raises(ValueError, match="extra"):
        ServoConfig.model_validate({"close_threshold": 0.9})


def test_step_limit_closes_anyway_on_the_table() -> None:
    robot = FakeRobot()
    attempt = run_attempt(
        robot, ServoPolicy(ConstScorer(0.6, 0.9)), np.random.default_rng(0), AttemptConfig(steps=4)
    )
    assert attempt.closed_by == "step_limit" and len(attempt.decisions) == 3
    assert [s.branch for s in attempt.decisions] == ["move"] * 3
    assert attempt.poses[-1][2] == pytest.approx(robot.table_height)
    # I_0 was taken with the arm out of view, before any move into the workspace
    assert [k for k, _ in robot.history[:2]] == ["open", "out_of_view"]


def test_region_constrains_the_commands() -> None:
    region = {"low": (0.55, 0.1), "high": (0.65, 0.2)}
    _, step = decide(ConstScorer(close=0.6, move=0.9), region=region)
    assert RegionBox(**region)(step.target[None])[0]


@pytest.mark.parametrize("seed", range(5))
def test_random_approach_closes_in_on_one_random_grasp_point(seed: int) -> None:
    robot, policy = FakeRobot(), RandomPolicy(approach=0.5, jitter=0.0)
    attempt = run_attempt(robot, policy, np.random.default_rng(seed), AttemptConfig(steps=6))
    remaining = np.linalg.norm(attempt.poses[-1, :3] - attempt.poses[:, :3], axis=1)
    # without jitter each move halves the way left to the grasp point (the last one is
    # lowered to the table), so v_t = p_T - p_t shrinks step by step
    assert np.all(np.diff(remaining) < 0) and remaining[-1] == 0.0
    assert attempt.poses[-1][2] == pytest.approx(robot.table_height)
    # every move descends towards the table and is shorter than the one before it
    assert np.all(np.diff(attempt.poses[:, 2]) < 0)
    moves = np.linalg.norm(np.diff(attempt.poses[:-1, :3], axis=0), axis=1)
    assert np.all(np.diff(moves) < 0)
    assert robot.workspace.contains(attempt.poses).all()
    with pytest.raises(ValueError, match="approach"):
        RandomPolicy(approach=1.5)


class Still:
    """A policy that never moves (cheap, for counting exploration)."""

    def act(self, robot, i0, it, step, rng) -> Action:  # type: ignore[no-untyped-def]
        pose = robot.pose()
        return Action(pose, False, Decision(step, "move", pose, pose))


def test_epsilon_greedy_explores_one_step_in_ten() -> None:
    robot = FakeRobot()
    robot.move_to([0.5, 0.0, 0.2, 0.0])
    policy = EpsilonGreedy(Still(), epsilon=0.1)
    rng = np.random.default_rng(0)
    branches = [policy.act(robot, IMG, IMG, t, rng).info.branch for t in range(2000)]
    assert 0.08 < branches.count("random") / 2000 < 0.12
    explored = EpsilonGreedy(Still(), epsilon=1.0).act(robot, IMG, IMG, 0, rng)
    assert explored.info.branch == "random" and robot.workspace.contains(explored.target)
    with pytest.raises(ValueError, match="epsilon"):
        EpsilonGreedy(Still(), epsilon=1.5)


def test_visualiser_writes_one_frame_per_step(tmp_path: Path) -> None:
    robot = FakeRobot()
    attempt = run_attempt(
        robot, ServoPolicy(ConstScorer(0.6, 0.9)), np.random.default_rng(0), AttemptConfig(steps=5)
    )
    gif = save_attempt(
        attempt.images[1:], attempt.decisions, robot.calibration(), robot.table_height, tmp_path,
        scale=2,
    )  # fmt: skip
    with Image.open(gif) as im:
        assert im.n_frames == 4
        assert im.size == (2 * robot.camera.width, 2 * robot.camera.height)
    assert len(list(tmp_path.glob("step_*.png"))) == 4
    assert score_colour(1.0) == (0, 255, 0) and score_colour(0.0) == (255, 0, 0)


def test_servo_decides_alike_on_the_folded_fp32_predictor() -> None:
    """The fast inference path changes the cost of a decision, not the decision."""
    torch.manual_seed(0)
    config = ModelConfig(image_size=20, crop_size=16, filters=8, fc_units=8, pool_strides=(2, 2, 2))
    net = GraspNet(config)
    i0, it = np.random.default_rng(0).integers(0, 256, (2, 20, 20, 3), dtype=np.uint8)
    robot = FakeRobot()
    robot.move_to([0.5, 0.0, 0.2, 0.0])

    def step(inference: Inference) -> ServoStep:
        scorer = GraspPredictor(net, "m", inference=inference)
        rng = np.random.default_rng(3)
        return servo_step(
            scorer, i0, it, robot.pose(), robot.workspace, robot.table_height, rng, ServoConfig()
        )

    ref, fast = step("reference"), step("fp32")
    assert ref.cem is not None and fast.cem is not None
    np.testing.assert_array_equal(fast.cem.samples, ref.cem.samples)  # same elites each time
    np.testing.assert_allclose(fast.cem.scores, ref.cem.scores, rtol=0, atol=1e-5)
    assert fast.branch == ref.branch
    np.testing.assert_array_equal(fast.target, ref.target)


def test_ground_truth_is_taken_with_every_frame_and_kept_in_extra() -> None:
    robot, calls = FakeRobot(), []

    class Truth:
        def object_positions(self) -> dict[str, list[float]]:
            calls.append(len(robot.history))
            return {"obj": [0.5, 0.0, float(len(calls))]}

        def true_pose(self) -> FloatArray:
            return robot.pose() + np.array([0.01, 0.0, 0.0, 0.0])

    attempt = run_attempt(
        robot, RandomPolicy(), np.random.default_rng(0), AttemptConfig(steps=3), truth=Truth()
    )
    assert attempt.truth is not None and len(attempt.truth) == len(attempt.images) == 4
    record = attempt.record(
        episode_id="e", robot_id=0, attempt=0, round=0, seed=0, policy="random",
        objects=["obj"], variation={}, extra={"k": 1},
    )  # fmt: skip
    assert record.extra["k"] == 1
    assert [f["obj"][2] for f in record.extra["truth"]["objects_at_image"]] == [1, 2, 3, 4]
    true = np.array(record.extra["truth"]["gripper_at_image"])  # I_1..I_T, 1 cm off in x
    np.testing.assert_allclose(true - attempt.poses, [[0.01, 0, 0, 0]] * 3)
