"""The cross-entropy method over motor commands (paper §3.2 and App. A), as a pure function.

A command is a motion ``v`` (4,): dx, dy, dz, dyaw in the robot's frame, relative to the
current gripper pose. Each iteration draws N commands from a Gaussian, keeps the M best
and refits the Gaussian's mean and covariance to them. The first Gaussian is zero-mean
(centred on the current pose); its standard deviation is a fraction of the workspace's
extent per axis (``init_std_fraction``, default 0.5: from the workspace's centre, about
two standard deviations reach each wall) and ``init_yaw_std`` for the yaw (default pi/2,
so the +-180 degree limit is two standard deviations).

Constraints are imposed by rejection sampling, on every iteration: the final pose
(current pose + motion) lies inside the workspace, |dyaw| <= pi, and the final pose lies
in an optional user region. Commands are scored with their final height moved to the
table (the network only saw sequences ending on the table); the returned commands keep
their sampled height.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import Field, model_validator

from handeye.config import Config
from handeye.errors import HandeyeError
from handeye.geometry import FloatArray, Workspace, as_pose

ScoreFn = Callable[[FloatArray], ArrayLike]
"""Scores motions ``(N, 4)`` (final height already at the table) -> ``(N,)``, higher is better."""

RegionFn = Callable[[FloatArray], NDArray[np.bool_]]
"""A user constraint: final poses ``(N, 4)`` -> ``(N,)`` whether a grasp there is allowed."""


class RegionBox(Config):
    """An allowed box for the final gripper position in x, y (metres, robot frame)."""

    low: tuple[float, float]
    high: tuple[float, float]

    @model_validator(mode="after")
    def _ordered(self) -> RegionBox:
        if any(lo >= hi for lo, hi in zip(self.low, self.high, strict=True)):
            raise ValueError(
                f"RegionBox: expected low < high per axis, got {self.low}, {self.high}"
            )
        return self

    def __call__(self, poses: FloatArray) -> NDArray[np.bool_]:
        """Whether each final pose ``(N, 4)`` lies in the box: ``(N,)``."""
        xy = poses[..., :2]
        return np.all((xy >= np.asarray(self.low)) & (xy <= np.asarray(self.high)), axis=-1)


Region = RegionBox | RegionFn


class CemConfig(Config):
    """CEM settings; defaults are the paper's (N = 64, M = 6, 3 iterations)."""

    num_samples: int = Field(default=64, ge=2)
    num_elites: int = Field(default=6, ge=2)
    iterations: int = Field(default=3, ge=1)
    init_std_fraction: float = Field(default=0.5, gt=0.0)
    init_yaw_std: float = Field(default=np.pi / 2, gt=0.0)
    candidates_per_round: int = Field(default=1024, ge=1)
    """Rejection sampling draws this many candidates per round (cheap next to scoring)."""
    max_resample_rounds: int = Field(default=20, ge=1)
    """Rounds per iteration before giving up with :class:`CemConstraintError`."""
    covariance_jitter: float = Field(default=1e-8, ge=0.0)
    """Added to the refit covariance's diagonal so that it stays positive definite."""

    @model_validator(mode="after")
    def _elites_fewer_than_samples(self) -> CemConfig:
        if self.num_elites >= self.num_samples:
            raise ValueError(
                f"CemConfig.num_elites: expected fewer than num_samples={self.num_samples}, "
                f"got {self.num_elites}"
            )
        return self


class CemConstraintError(ValueError, HandeyeError):
    """No (or too few) commands satisfy the constraints: workspace, yaw, user region."""


@dataclass(frozen=True)
class CemResult:
    """The outcome of :func:`cem`, with every sample kept for visualisation.

    ``best_motion``: (4,) the highest-scoring command over all iterations (sampled height);
    ``best_score``: its score; ``samples``: (iterations, N, 4) commands as sampled;
    ``scores``: (iterations, N) their scores (computed at table height).
    """

    best_motion: FloatArray
    best_score: float
    samples: FloatArray
    scores: FloatArray


def feasible(
    motions: FloatArray,
    current_pose: FloatArray,
    workspace: Workspace,
    region: Region | None = None,
) -> NDArray[np.bool_]:
    """Which motions ``(N, 4)`` satisfy the constraints from ``current_pose`` (4,): ``(N,)``."""
    final = current_pose + motions
    ok = workspace.contains(final) & (np.abs(motions[:, 3]) <= np.pi)
    if region is not None:
        ok &= np.asarray(region(final), dtype=bool)
    return ok


def to_table_height(
    motions: FloatArray, current_pose: FloatArray, table_height: float
) -> FloatArray:
    """The motions ``(N, 4)`` with dz changed so that each ends at ``table_height``."""
    out = np.array(motions, dtype=np.float64, copy=True)
    out[:, 2] = table_height - current_pose[2]
    return out


def _sample_feasible(
    mean: FloatArray,
    cov: FloatArray,
    current_pose: FloatArray,
    workspace: Workspace,
    region: Region | None,
    rng: np.random.Generator,
    config: CemConfig,
    iteration: int,
) -> FloatArray:
    n = config.num_samples
    kept: list[FloatArray] = []
    count = 0
    drawn = 0
    for _ in range(config.max_resample_rounds):
        m = config.candidates_per_round
        cand = rng.multivariate_normal(mean, cov, size=m, method="cholesky")
        drawn += m
        good = cand[feasible(cand, current_pose, workspace, region)]
        kept.append(good)
        count += len(good)
        if count >= n:
            return np.concatenate(kept)[:n]
    where = "the user region (does it overlap the workspace?)" if region is not None else "none"
    raise CemConstraintError(
        f"CEM iteration {iteration}: only {count} of {drawn} sampled commands satisfied the "
        f"constraints after {config.max_resample_rounds} rounds (needed {n}); current pose "
        f"{np.round(current_pose, 4).tolist()}, workspace low={list(workspace.low)} "
        f"high={list(workspace.high)}, |yaw change| <= 180 deg, user region: {where}"
    )


def cem(
    score_fn: ScoreFn,
    current_pose: ArrayLike,
    workspace: Workspace,
    table_height: float,
    rng: np.random.Generator,
    config: CemConfig | None = None,
    region: Region | None = None,
) -> CemResult:
    """Maximise ``score_fn`` over motions from ``current_pose`` (4,) by the cross-entropy method.

    ``score_fn`` gets the feasible samples ``(N, 4)`` with their final height at
    ``table_height`` and returns ``(N,)`` scores. The first iteration is zero-mean; from a
    pose outside the workspace it is centred on the shortest move into the workspace.
    Raises :class:`CemConstraintError` when the constraints leave too few commands (e.g. a
    user region outside the workspace).
    """
    cfg = config or CemConfig()
    pose = as_pose(current_pose, "current_pose")
    extent = np.asarray(workspace.high) - np.asarray(workspace.low)
    std = np.concatenate([cfg.init_std_fraction * extent, [cfg.init_yaw_std]])
    # zero-mean around the current pose; from outside the workspace (an arm that did not
    # reach its start), around the shortest move into it, or no sample could be feasible
    mean = np.zeros(4)
    mean[:3] = np.asarray(workspace.clip(pose))[:3] - pose[:3]
    cov = np.diag(std**2)
    all_samples = np.empty((cfg.iterations, cfg.num_samples, 4))
    all_scores = np.empty((cfg.iterations, cfg.num_samples))
    for it in range(cfg.iterations):
        samples = _sample_feasible(mean, cov, pose, workspace, region, rng, cfg, it)
        scores = np.asarray(score_fn(to_table_height(samples, pose, table_height)), np.float64)
        if scores.shape != (cfg.num_samples,):
            raise ValueError(
                f"cem: score_fn returned shape {scores.shape}, expected ({cfg.num_samples},)"
            )
        all_samples[it], all_scores[it] = samples, scores
        elites = samples[np.argsort(scores)[-cfg.num_elites :]]
        mean = elites.mean(axis=0)
        cov = np.cov(elites, rowvar=False) + cfg.covariance_jitter * np.eye(4)
    flat = int(np.argmax(all_scores))
    it_best, i_best = divmod(flat, cfg.num_samples)
    return CemResult(
        best_motion=all_samples[it_best, i_best].copy(),
        best_score=float(all_scores[it_best, i_best]),
        samples=all_samples,
        scores=all_scores,
    )
