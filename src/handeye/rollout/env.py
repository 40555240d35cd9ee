"""A Gymnasium environment around one simulated cell: vertical pinch grasps from images.

Observation: ``{"image": (H, W, 3) uint8, "pose": (4,) float32}`` (the camera image and the
gripper's x, y, z, yaw in the robot's frame). Action: ``(5,)`` float32 in [-1, 1]: a
task-space motion (dx, dy, dz, dyaw), scaled by ``max_translation`` / ``max_rotation`` and
clipped into the workspace, and a close decision (``action[4] > 0``: close, lift and test,
without moving). Reward 1 when the success detector (paper App. B) reports a grasp, else 0;
the episode terminates after closing and is truncated after ``max_steps`` motions.

Everything goes through the :class:`handeye.robot.Robot` protocol and the same detector as
data collection. ``reset(seed=s)`` rebuilds the cell (same robot, same variation) and fills
its bin from ``s``, so that a seed fixes the episode; a reset without a seed keeps the cell
and runs its upkeep (object swaps, repairs) as between collected attempts.

Importing this module registers the environment as ``handeye/Grasp-v0`` (so
``gymnasium.make("handeye.rollout.env:handeye/Grasp-v0")`` works without an import).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pydantic import Field

from handeye.config import Config
from handeye.geometry import apply_motion
from handeye.rollout.episode import start_pose
from handeye.rollout.success import DetectorConfig, close_lift_and_detect
from handeye.sim.cell import SimCell
from handeye.sim.config import CellConfig

ENV_ID = "handeye/Grasp-v0"
_POSE_LOW = np.array([-3.0, -3.0, -3.0, -np.pi], dtype=np.float32)  # metres, radians


class GraspEnvConfig(Config):
    """The environment: which cell, how far one action moves, when an episode ends."""

    cell: CellConfig = CellConfig()
    robot_id: int = Field(0, ge=0)
    max_steps: int = Field(10, ge=1)
    #: an action component of 1 moves this far (metres) / turns this much (radians)
    max_translation: float = Field(0.05, gt=0.0)
    max_rotation: float = Field(0.5, gt=0.0)
    #: the start pose's height as a fraction of the workspace height (low, high)
    start_height: tuple[float, float] = (0.5, 1.0)
    detector: DetectorConfig = DetectorConfig()


class GraspEnv(gym.Env[dict[str, Any], NDArray[np.float32]]):
    """One robot cell as a Gymnasium environment (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}  # noqa: RUF012

    def __init__(
        self, config: GraspEnvConfig | dict[str, Any] | None = None, render_mode: str | None = None
    ) -> None:
        if isinstance(config, dict):
            config = GraspEnvConfig.model_validate(config)
        self.config = config or GraspEnvConfig()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        cam = self.config.cell.camera
        self.observation_space = spaces.Dict(
            {
                "image": spaces.Box(0, 255, (cam.height, cam.width, 3), np.uint8),
                "pose": spaces.Box(_POSE_LOW, -_POSE_LOW, (4,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (5,), np.float32)
        self._scale = np.array([self.config.max_translation] * 3 + [self.config.max_rotation])
        self._cell = SimCell(self.config.robot_id, self.config.cell)
        self._steps = 0
        self._done = True
        self._closed = False

    @property
    def cell(self) -> SimCell:
        """The simulated cell (for tools and tests; agents see only observations)."""
        return self._cell

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        super().reset(seed=seed)
        cell, rng = self._cell, self.np_random
        if seed is not None:
            cell.close()
            self._cell = cell = SimCell(self.config.robot_id, self.config.cell)
            cell.fill(cell.sample_object_names(rng), seed=int(rng.integers(2**31)))
        else:
            cell.maintain()
        cell.open_gripper()
        cell.move_out_of_view()
        cell.move_to(start_pose(cell, rng, self.config.start_height))
        self._steps, self._done = 0, False
        return self._observation(), {"objects": cell.object_names()}

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[dict[str, NDArray[Any]], float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("step() called on a finished episode: call reset() first")
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(5), -1.0, 1.0)
        cell = self._cell
        self._steps += 1
        if a[4] > 0:
            d = close_lift_and_detect(cell, self.config.detector, cell.held_object)
            self._done = True
            info = {
                "success": d.success,
                "gripper_opening": d.opening,
                "drop_difference": d.drop_difference,
                "lifted_truth": d.lifted_truth,
            }
            return self._observation(), float(d.success), True, False, info
        target = apply_motion(cell.pose(), a[:4] * self._scale)
        cell.move_to(cell.workspace.clip(target))
        truncated = self._steps >= self.config.max_steps
        self._done = truncated
        return self._observation(), 0.0, False, truncated, {}

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        return self._cell.observe().rgb

    def close(self) -> None:
        if not self._closed:
            self._cell.close()
            self._closed = True

    def _observation(self) -> dict[str, NDArray[Any]]:
        return {
            "image": self._cell.observe().rgb,
            "pose": self._cell.pose().astype(np.float32),
        }


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="handeye.rollout.env:GraspEnv")
