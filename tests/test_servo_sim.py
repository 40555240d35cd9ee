"""The servo in the simulated cell, driven by an oracle network that knows where an object is."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from handeye.geometry import decode_motion
from handeye.rollout.episode import Attempt, AttemptConfig, run_attempt
from handeye.servo import ServoPolicy, ServoStep

pytestmark = pytest.mark.sim

cell_module = pytest.importorskip("handeye.sim.cell")
config_module = pytest.importorskip("handeye.sim.config")


class OracleScorer:
    """High probability when a command ends near ``goal`` (x, y); reads the gripper's pose
    from the cell, which a real network would have to infer from I_t."""

    def __init__(self, cell: object, goal: np.ndarray, width: float = 0.03) -> None:
        self.cell, self.goal, self.width = cell, goal, width

    def score(self, i0: np.ndarray, it: np.ndarray, motions: np.ndarray) -> np.ndarray:
        final = self.cell.pose()[:2] + decode_motion(motions)[:, :2]  # type: ignore[attr-defined]
        d2 = np.sum((final - self.goal) ** 2, axis=1)
        return np.exp(-d2 / (2 * self.width**2))


def test_servo_closes_the_gripper_over_a_known_object() -> None:
    cfg = config_module.CellConfig(objects={"per_bin": 1})
    cell = cell_module.SimCell(robot_id=0, config=cfg)
    try:
        (name,) = cell.object_names()
        goal = cell.object_position(name)[:2]
        rng = np.random.default_rng(0)
        attempt = run_attempt(
            cell, ServoPolicy(OracleScorer(cell, goal)), rng, AttemptConfig(steps=10),
            held_object=cell.held_object,
        )  # fmt: skip
        assert attempt.closed_by == "policy"
        assert {"raise", "move"} & {s.branch for s in attempt.decisions}
        closed_at = attempt.poses[-1]  # where the gripper closed
        assert np.linalg.norm(closed_at[:2] - goal) < 0.02
        assert closed_at[2] < cell.table_height + 0.03
        assert attempt.commanded[-1][2] == closed_at[2]  # closed without moving
    finally:
        cell.close()


def test_seeded_servo_attempts_are_the_same_with_patches_cut_or_sampled(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """At inference the pointer network cuts its patches from the image instead of
    sampling them (:func:`handeye.model.pointer.patches`): the shipped network's seeded
    servo attempts are the same either way, image for image and pose for pose."""
    import torch

    from handeye.model import GraspPredictor, pointer

    model = Path(__file__).parents[1] / "models" / "handeye-cpu.pt"
    predictor = GraspPredictor.from_checkpoint(model, inference="fp32")
    sampled = pointer.patches

    def sampled_patches(*args: object) -> torch.Tensor:
        with torch.enable_grad():
            return sampled(*args)  # type: ignore[arg-type]

    def attempts() -> list[Attempt]:
        cell = cell_module.SimCell(robot_id=0)
        rng = np.random.default_rng(3)
        try:
            return [
                run_attempt(cell, ServoPolicy(predictor), rng, AttemptConfig(steps=6))
                for _ in range(2)
            ]
        finally:
            cell.close()

    cut = attempts()
    monkeypatch.setattr(pointer, "patches", sampled_patches)
    for a, b in zip(cut, attempts(), strict=True):
        assert len(a.images) == len(b.images) > 2
        for x, y in zip(a.images, b.images, strict=True):
            assert np.array_equal(x, y)
        assert np.array_equal(a.poses, b.poses) and a.detection == b.detection
        scores = [s.score_best for s in a.decisions if isinstance(s, ServoStep)]
        again = [s.score_best for s in b.decisions if isinstance(s, ServoStep)]
        assert len(scores) == len(a.decisions)
        np.testing.assert_allclose(scores, again, atol=1e-5)
