"""Closed-loop grasping with a trained network in a simulated cell (``handeye servo``).

Each attempt is written as a GIF plus PNG frames in which every step shows the CEM's
sampled commands as lines coloured by predicted success (the paper's Fig. 3).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from handeye.config import check_image_size
from handeye.model.predictor import GraspPredictor
from handeye.progress import track
from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.servo.servo import ServoConfig, ServoPolicy
from handeye.servo.visualize import save_attempt
from handeye.sim.cell import SimCell
from handeye.sim.config import CellConfig


def run_servo(
    checkpoint: str | Path,
    out: str | Path,
    *,
    robot_id: int = 0,
    attempts: int = 3,
    steps: int = 10,
    cell_config: CellConfig | None = None,
    servo_config: ServoConfig | None = None,
    seed: int = 0,
) -> list[dict[str, object]]:
    """Run ``attempts`` servo attempts on robot ``robot_id``; returns one summary each."""
    out = Path(out)
    predictor = GraspPredictor.from_checkpoint(checkpoint)
    cfg = cell_config or CellConfig()
    size = predictor.config.image_size
    check_image_size(
        cfg.camera.width,
        cfg.camera.height,
        size,
        images=f"{checkpoint}: camera",
        fix=f"set camera.width/height to {size}",
    )
    out.mkdir(parents=True, exist_ok=True)  # only once the inputs are known to fit
    cell = SimCell(robot_id, cfg)
    policy = ServoPolicy(predictor, servo_config or ServoConfig())
    attempt_config = AttemptConfig(steps=steps)
    summaries: list[dict[str, object]] = []
    try:
        for k in track(range(attempts), description=f"servo on robot {robot_id}"):
            rng = np.random.default_rng([seed, robot_id, k])
            attempt = run_attempt(cell, policy, rng, attempt_config, cell.held_object)
            folder = out / f"attempt_{k:03d}"
            gif = save_attempt(
                attempt.images[1:], attempt.decisions, cell.calibration(), cell.table_height, folder
            )
            summaries.append(
                {
                    "attempt": k,
                    "success": bool(attempt.label),
                    "steps": attempt.steps,
                    "closed_by": attempt.closed_by,
                    "branches": [d.branch for d in attempt.decisions],
                    "gif": str(gif),
                }
            )
            cell.maintain()
    finally:
        cell.close()
    (out / "summary.json").write_text(
        json.dumps(
            {
                "checkpoint": str(checkpoint),
                "model_version": predictor.version,
                "robot_id": robot_id,
                "attempts": summaries,
            },
            indent=2,
        )
    )
    return summaries
