"""The servoing mechanism f(I_t) of the paper's Algorithm 1, and the loop that runs it.

One decision (:func:`servo_step`): infer v* by CEM with the network g, then compare
"close now" against v*: ``p = g(I_t, ∅) / g(I_t, v*)`` where ∅, no motion, is projected
to the table height as every command is: the move straight down to the table that
closing executes, a command like those the network was trained on (∅ as it is,
(0, 0, 0, 0, 1), was measured and removed: docs/recipes.md, "Close now"). g here is the
network's ranking score (:meth:`GraspScorer.score`): the success probability, or with a
dense tie-break that probability less the tie-break, so the ratios compare what CEM
ranked by.

- ``p > close_ratio`` (0.9): close the gripper;
- ``p <= raise_ratio`` (0.5): execute v*'s horizontal and yaw part with the gripper raised
  to a height drawn uniformly in ``raise_height`` (4-10 cm) above the table (App. A);
- otherwise: execute v* (with its sampled height).

Interpretation (documented choice): g only saw sequences ending on the table, so "close
now" means closing on the table: the gripper first moves straight down to the table
height, then closes. The episode runner
(:func:`handeye.rollout.episode.run_attempt`) executes the decisions, ends an attempt
that reaches its step limit the same way (descend, close), lifts and detects success.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field, model_validator

from handeye.config import Config
from handeye.geometry import FloatArray, Workspace, apply_motion, as_pose, encode_motion
from handeye.robot import Robot
from handeye.rollout.policy import Action, Decision, closing_pose, sees_depth
from handeye.servo.cem import CemConfig, CemResult, Region, RegionBox, cem

CLOSE_NOW = np.array([[0.0, 0.0, 0.0, 0.0, 1.0]], dtype=np.float32)
"""The encoded "close without moving" command ∅: (1, 5)."""

Branch = Literal["close", "raise", "move"]


@runtime_checkable
class GraspScorer(Protocol):
    """The grasp-success network g(I_t, v), as the servo sees it."""

    def score(
        self, i0: NDArray[np.uint8], it: NDArray[np.uint8], motions: NDArray[np.float32]
    ) -> NDArray[np.floating]:
        """Scores ``(N,)`` in [0, 1], higher is better, for ``motions`` ``(N, 5)`` (the
        encoding of :func:`handeye.geometry.encode_motion`), given I_0 and I_t, each
        ``(H, W, 3)`` uint8: what commands are ranked by, the success probability only
        where the network has no tie-break
        (:meth:`handeye.model.predictor.GraspPredictor.score` and ``probability``)."""
        ...


#: switches removed after their experiments were measured, each with the stored value whose
#: behaviour remains (:func:`handeye.config.drop_retired`)
RETIRED_KEYS: dict[str, Any] = {
    "close_scored_as": "descent",
    "refine_scale": None,
    "move_clearance": None,
}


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
class ServoStep(Decision):
    """Diagnostics of one servo decision, enough to draw the paper's Fig. 3: the rollout's
    :class:`~handeye.rollout.policy.Decision` (``branch``: ``close``, ``raise`` or
    ``move``) and ``p``: Algorithm 1's ratio g(I_t, ∅) / g(I_t, v*) of the two ranking
    scores ``score_close`` and ``score_best`` (:meth:`GraspScorer.score`); ``cem``: the
    CEM samples and scores.
    """

    p: float = float("nan")
    score_close: float = float("nan")
    score_best: float = float("nan")
    cem: CemResult | None = None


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
    closing = closing_pose(p0, workspace, table_height)
    descent = encode_motion((closing - p0)[None])  # ∅, projected to the table
    score_close = float(np.asarray(scorer.score(i0, it, descent)).reshape(-1)[0])
    score_best = res.best_score
    p = score_close / max(score_best, 1e-12)
    target = apply_motion(p0, res.best_motion)
    branch: Branch
    if p > config.close_ratio:
        branch = "close"
        target = closing
    elif p <= config.raise_ratio:
        branch = "raise"
        z = table_height + rng.uniform(*config.raise_height)
        target[2] = np.clip(z, workspace.low[2], workspace.high[2])
    else:
        branch = "move"
    return ServoStep(step, branch, p0, target, p, score_close, score_best, res)


@dataclass
class ServoPolicy:
    """The learned controller f(I_t): :func:`servo_step` as a
    :class:`~handeye.rollout.policy.Policy`."""

    scorer: GraspScorer
    config: ServoConfig = field(default_factory=lambda: ServoConfig())
    region: Region | None = None

    @property
    def sees_depth(self) -> bool:
        """Its network's (:func:`handeye.rollout.policy.sees_depth`)."""
        return sees_depth(self.scorer)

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
