"""Closed-loop grasping with a trained network in a simulated cell (``handeye servo``).

Each attempt is written as a GIF plus PNG frames in which every step shows the CEM's
sampled commands as lines coloured by predicted success (the paper's Fig. 3), and
``last_decisions.png`` tiles every attempt's last decision, framed green (the grasp
succeeded) or red.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from handeye.config import check_image_size
from handeye.data.inspect import FAILURE_RGB, SUCCESS_RGB
from handeye.model.predictor import GraspPredictor
from handeye.progress import track
from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.servo.servo import ServoConfig, ServoPolicy
from handeye.servo.visualize import save_attempt
from handeye.sim.cell import SimCell
from handeye.sim.config import CellConfig
from handeye.sim.sheet import grid_shape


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
    if summaries:
        write_last_decisions(out, [bool(s["success"]) for s in summaries])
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


def write_last_decisions(out: Path, successes: list[bool], border: int = 4) -> Path:
    """Tile the last ``step_*.png`` of ``out/attempt_000``, ``attempt_001``, ... (one per
    entry of ``successes``), each framed green or red, into ``out/last_decisions.png``."""
    frames = []
    for k in range(len(successes)):
        last = sorted((out / f"attempt_{k:03d}").glob("step_*.png"))[-1]
        with Image.open(last) as im:
            frames.append(im.convert("RGB"))
    w, h = frames[0].size
    rows, cols = grid_shape(len(frames))
    cw, ch = w + 2 * border, h + 2 * border
    sheet = Image.new("RGB", (cols * cw, rows * ch), "white")
    for k, (frame, success) in enumerate(zip(frames, successes, strict=True)):
        r, c = divmod(k, cols)
        colour = SUCCESS_RGB if success else FAILURE_RGB
        sheet.paste(Image.new("RGB", (cw, ch), colour), (c * cw, r * ch))
        sheet.paste(frame, (c * cw + border, r * ch + border))
    path = out / "last_decisions.png"
    sheet.save(path)
    return path
