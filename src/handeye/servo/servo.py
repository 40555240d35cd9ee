"""The servoing mechanism f(I_t) of the paper's Algorithm 1, and the loop that runs it.

One decision (:func:`servo_step`): infer v* by CEM with the network g, then compare
"close now" against v*: ``p = g(I_t, ∅) / g(I_t, v*)`` where ∅ is no motion, encoded
(0, 0, 0, 0, 1).

- ``p > close_ratio`` (0.9): close the gripper;
- ``p <= raise_ratio`` (0.5): execute v*'s horizontal and yaw part with the gripper raised
  to a height drawn uniformly in ``raise_height`` (4-10 cm) above the table (App. A);
- otherwise: execute v* (with its sampled height).

Interpretation (documented choice): g only saw sequences ending on the table, so "close
now" means closing on the table: the gripper first moves straight down to the table
height, then closes. The episode runner
(:func:`handeye.collect.episode.run_attempt`) executes the decisions, ends an attempt
that reaches its step limit the same way (descend, close), lifts and detects success.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field, model_validator

from handeye.config import Config
from handeye.geometry import (
    FloatArray,
    Workspace,
    apply_motion,
    as_pose,
    encode_motion,
    wrap_angle,
)
from handeye.robot import Robot
from handeye.servo.cem import CemConfig, CemResult, Region, RegionBox, cem

CLOSE_NOW = np.array([[0.0, 0.0, 0.0, 0.0, 1.0]], dtype=np.float32)
"""The encoded "close without moving" command ∅: (1, 5)."""

Branch = Literal["close", "raise", "move", "random"]


@runtime_checkable
class GraspScorer(Protocol):
    """The grasp-success network g(I_t, v), as the servo sees it."""

    def score(
        self, i0: NDArray[np.uint8], it: NDArray[np.uint8], motions: NDArray[np.float32]
    ) -> NDArray[np.floating]:
        """Success probabilities ``(N,)`` for ``motions`` ``(N, 5)`` (the encoding of
        :func:`handeye.geometry.encode_motion`), given I_0 and I_t, each ``(H, W, 3)`` uint8."""
        ...


class ServoConfig(Config):
    """Every number of Algorithm 1 and App. A."""

    cem: CemConfig = CemConfig()
    close_ratio: float = Field(default=0.9, gt=0.0)
    raise_ratio: float = Field(default=0.5, gt=0.0)
    raise_height: tuple[float, float] = (0.04, 0.10)
    """Raised height range above the table (metres), drawn uniformly."""
    region: RegionBox | None = None
    """Where grasps are allowed (final x, y); None: anywhere in the workspace."""

    @model_validator(mode="after")
    def _ordered(self) -> ServoConfig:
        if self.raise_ratio > self.close_ratio:
            raise ValueError(
                f"ServoConfig.raise_ratio ({self.raise_ratio}) must not exceed "
                f"close_ratio ({self.close_ratio})"
            )
        lo, hi = self.raise_height
        if not 0.0 <= lo <= hi:
            raise ValueError(f"ServoConfig.raise_height: expected 0 <= low <= high, got {lo}, {hi}")
        return self


@dataclass(frozen=True)
class ServoStep:
    """Diagnostics of one decision, enough to draw the paper's Fig. 3.

    ``pose``: (4,) gripper pose when I_t was taken; ``target``: (4,) the commanded pose (for
    ``close``: where the gripper closes); ``p``: g(I_t, ∅) / g(I_t, v*) (NaN for random
    steps); ``cem``: the CEM samples and scores (None for random steps).
    """

    step: int
    branch: Branch
    pose: FloatArray
    target: FloatArray
    p: float = float("nan")
    p_close: float = float("nan")
    p_best: float = float("nan")
    cem: CemResult | None = None


@dataclass(frozen=True)
class Action:
    """What a policy decides: go to ``target`` (4,) (an absolute pose in the robot's frame),
    or, when ``close``, move to ``target`` and close the gripper there."""

    target: FloatArray
    close: bool
    info: ServoStep


@runtime_checkable
class Policy(Protocol):
    """Chooses the next command of a grasp attempt.

    ``i0``/``it``: (H, W, 3) uint8 images before the attempt and now; ``step``: 0-based
    index in the attempt. The policy only reads the robot (pose, workspace, table height);
    the caller executes the returned :class:`Action`.
    """

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action: ...


def closing_pose(pose: ArrayLike, workspace: Workspace, table_height: float) -> FloatArray:
    """``pose`` (4,) moved straight down to the table height, clipped into the workspace
    (a measured pose may lie a little outside it after actuation error or contact)."""
    out = workspace.clip(as_pose(pose))
    out[2] = np.clip(table_height, workspace.low[2], workspace.high[2])
    return out


def servo_step(
    scorer: GraspScorer,
    i0: NDArray[np.uint8],
    it: NDArray[np.uint8],
    pose: ArrayLike,
    workspace: Workspace,
    table_height: float,
    rng: np.random.Generator,
    config: ServoConfig,
    region: Region | None = None,
    step: int = 0,
) -> ServoStep:
    """One decision of Algorithm 1 from the gripper's ``pose`` (4,); nothing is executed.

    ``region`` overrides ``config.region`` (e.g. with a predicate on final poses).
    """
    p0 = as_pose(pose)
    allowed = region if region is not None else config.region

    def score(motions: FloatArray) -> NDArray[np.floating]:
        return np.asarray(scorer.score(i0, it, encode_motion(motions)))

    res = cem(score, p0, workspace, table_height, rng, config.cem, allowed)
    p_close = float(np.asarray(scorer.score(i0, it, CLOSE_NOW)).reshape(-1)[0])
    p_best = res.best_score
    p = p_close / max(p_best, 1e-12)
    target = apply_motion(p0, res.best_motion)
    branch: Branch
    if p > config.close_ratio:
        branch = "close"
        target = closing_pose(p0, workspace, table_height)
    elif p <= config.raise_ratio:
        branch = "raise"
        z = table_height + rng.uniform(*config.raise_height)
        target[2] = np.clip(z, workspace.low[2], workspace.high[2])
    else:
        branch = "move"
    return ServoStep(step, branch, p0, target, p, p_close, p_best, res)


@dataclass
class ServoPolicy:
    """The learned controller f(I_t): :func:`servo_step` as a :class:`Policy`."""

    scorer: GraspScorer
    config: ServoConfig = field(default_factory=lambda: ServoConfig())
    region: Region | None = None

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action:
        info = servo_step(
            self.scorer,
            i0,
            it,
            robot.pose(),
            robot.workspace,
            robot.table_height,
            rng,
            self.config,
            self.region,
            step,
        )
        return Action(info.target, info.branch == "close", info)


@dataclass
class RandomPolicy:
    """Random motor commands. Never closes by itself; the attempt closes at its last step.

    ``approach`` = 0 (the default): every target is drawn uniformly in the workspace
    (position and yaw), so consecutive poses are unrelated.

    ``approach`` = a in (0, 1]: the first decision draws a grasp point uniformly on the
    table (position and yaw); every move then goes the fraction a of the way from the
    current pose to it, plus a horizontal jitter uniform in +-``jitter`` metres. The
    attempt still ends on a random point, but its later steps are short moves near it,
    like a servo's.
    """

    approach: float = 0.0
    jitter: float = 0.02
    _goal: FloatArray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not 0.0 <= self.approach <= 1.0:
            raise ValueError(f"RandomPolicy.approach: expected [0, 1], got {self.approach}")
        if self.jitter < 0.0:
            raise ValueError(f"RandomPolicy.jitter: expected >= 0 metres, got {self.jitter}")

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action:
        pose, ws = robot.pose(), robot.workspace
        if self.approach == 0.0:
            target = ws.sample(rng)
        else:
            if step == 0 or self._goal is None:
                self._goal = closing_pose(ws.sample(rng), ws, robot.table_height)
            move = self._goal - pose
            move[3] = wrap_angle(move[3])
            move[:2] += rng.uniform(-self.jitter, self.jitter, size=2)
            target = ws.clip(apply_motion(pose, self.approach * move))
        return Action(target, False, ServoStep(step, "random", pose, target))


@dataclass
class EpsilonGreedy:
    """With probability ``epsilon`` a step's command comes from ``explore`` instead of
    ``policy`` (paper §6: ε = 0.1 during data collection)."""

    policy: Policy
    epsilon: float = 0.1
    explore: Policy = field(default_factory=RandomPolicy)

    def __post_init__(self) -> None:
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(
                f"EpsilonGreedy.epsilon: expected a value in [0, 1], got {self.epsilon}"
            )

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action:
        chosen = self.explore if rng.random() < self.epsilon else self.policy
        return chosen.act(robot, i0, it, step, rng)
