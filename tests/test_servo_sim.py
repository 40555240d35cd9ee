"""The servo in the simulated cell, driven by an oracle network that knows where an object is."""

from __future__ import annotations

import numpy as np
import pytest

from handeye.geometry import decode_motion
from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.servo import ServoPolicy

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
