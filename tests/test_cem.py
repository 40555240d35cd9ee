"""CEM: finds a known maximum, respects every constraint, fails clearly when it must."""

from __future__ import annotations

import numpy as np
import pytest

from handeye.geometry import Workspace
from handeye.servo.cem import CemConfig, CemConstraintError, RegionBox, cem

WS = Workspace(low=(0.3, -0.2, 0.0), high=(0.7, 0.2, 0.3))
POSE = np.array([0.5, 0.0, 0.2, 0.3])
TABLE = 0.0


def bump(goal_xy: np.ndarray, pose: np.ndarray = POSE, width: float = 0.05):
    """Scores a Gaussian bump at ``goal_xy`` of the final x, y; records every call."""
    calls: list[np.ndarray] = []

    def score(m: np.ndarray) -> np.ndarray:
        calls.append(m.copy())
        d2 = np.sum((pose[:2] + m[:, :2] - goal_xy) ** 2, axis=1)
        return np.exp(-d2 / (2 * width**2))

    return score, calls


def test_finds_the_maximum_of_a_bump() -> None:
    goal = np.array([0.62, -0.11])
    errors = []
    for seed in range(5):
        score, _ = bump(goal)
        res = cem(score, POSE, WS, TABLE, np.random.default_rng(seed))
        errors.append(np.linalg.norm(POSE[:2] + res.best_motion[:2] - goal))
        assert res.best_score == pytest.approx(res.scores.max())
        assert res.samples.shape == (3, 64, 4) and res.scores.shape == (3, 64)
    assert np.median(errors) < 0.015
    assert max(errors) < 0.03


def test_refits_towards_the_elites() -> None:
    score, _ = bump(np.array([0.65, 0.15]))
    res = cem(score, POSE, WS, TABLE, np.random.default_rng(0))
    assert res.scores[-1].mean() > res.scores[0].mean() + 0.2


def test_every_sample_is_feasible_and_scored_at_table_height() -> None:
    region = RegionBox(low=(0.35, 0.05), high=(0.5, 0.18))
    score, calls = bump(np.array([0.6, 0.0]))
    pose = np.array([0.68, -0.18, 0.25, 3.0])  # near a corner, yaw near +180 deg
    res = cem(score, pose, WS, TABLE, np.random.default_rng(1), region=region)
    final = pose + res.samples.reshape(-1, 4)
    assert np.all(WS.contains(final))
    assert np.all(np.abs(res.samples[..., 3]) <= np.pi)
    assert np.all(region(final))
    assert region(pose + res.best_motion[None])[0]
    scored = np.concatenate(calls)
    np.testing.assert_allclose(pose[2] + scored[:, 2], TABLE)
    np.testing.assert_allclose(scored[:, [0, 1, 3]], res.samples.reshape(-1, 4)[:, [0, 1, 3]])
    # the returned commands keep their sampled heights
    assert np.ptp(res.samples[..., 2]) > 0.01


def test_from_outside_the_workspace_it_moves_into_it() -> None:
    """An arm that did not reach its start pose: every command still ends inside."""
    score, _ = bump(np.array([0.6, 0.0]))
    far = np.array(WS.high) + np.array([0.4, -0.1, 0.3])  # beyond x and z, inside y
    pose = np.array([*far, 0.0])
    res = cem(score, pose, WS, TABLE, np.random.default_rng(2))
    assert np.all(WS.contains(pose + res.samples.reshape(-1, 4)))


def test_predicate_region() -> None:
    score, _ = bump(np.array([0.6, 0.0]))

    def left_half(poses: np.ndarray) -> np.ndarray:
        return poses[:, 1] > 0.0

    res = cem(score, POSE, WS, TABLE, np.random.default_rng(2), region=left_half)
    assert np.all((POSE + res.samples.reshape(-1, 4))[:, 1] > 0.0)


def test_region_outside_workspace_raises_clearly() -> None:
    score, _ = bump(np.array([0.6, 0.0]))
    region = RegionBox(low=(1.0, 1.0), high=(1.2, 1.2))
    cfg = CemConfig(max_resample_rounds=5)
    with pytest.raises(CemConstraintError, match="user region"):
        cem(score, POSE, WS, TABLE, np.random.default_rng(0), cfg, region)


def test_config_rejects_unknown_keys_and_bad_elites() -> None:
    with pytest.raises(ValueError, match="num_elites"):
        CemConfig(num_samples=6, num_elites=6)
    with pytest.raises(ValueError, match="extra"):
        CemConfig.model_validate({"samples": 10})


def test_bad_score_shape_is_an_error() -> None:
    with pytest.raises(ValueError, match="score_fn returned shape"):
        cem(lambda m: np.zeros(3), POSE, WS, TABLE, np.random.default_rng(0))
