"""Drawing the servo's CEM samples on the camera image, as in the paper's Fig. 3.

Each sampled command is a line from the current gripper position to the command's final
position at table height (where the network scored it), coloured by its score from red
(0.0) to green (1.0); the chosen target is drawn last, in white. Uses the known camera
calibration, so this is for inspection only: the controller never sees it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from PIL import Image, ImageDraw

from handeye.geometry import project
from handeye.robot import Calibration
from handeye.rollout.policy import Decision
from handeye.servo.servo import ServoStep


def score_colour(score: float) -> tuple[int, int, int]:
    """Red (0.0) to green (1.0), scores clipped to [0, 1]."""
    s = float(np.clip(score, 0.0, 1.0))
    return (round(255 * (1 - s)), round(255 * s), 0)


def draw_step(
    image: NDArray[np.uint8],
    step: Decision,
    calibration: Calibration,
    table_height: float,
    scale: int = 4,
) -> NDArray[np.uint8]:
    """Draw one decision's CEM samples (a :class:`ServoStep`'s; other decisions have none)
    on I_t ``(H, W, 3)``; returns ``(H*scale, W*scale, 3)``.

    Pixel coordinates are rescaled when the image size differs from the calibration's.
    """
    h, w = image.shape[:2]
    img = Image.fromarray(image).resize((w * scale, h * scale), Image.Resampling.NEAREST)
    draw = ImageDraw.Draw(img)
    sx, sy = scale * w / calibration.width, scale * h / calibration.height

    def to_px(points: NDArray[np.float64]) -> list[tuple[float, float]]:
        uv, _ = project(points, calibration.view, calibration.intrinsics)
        return [(float(u) * sx, float(v) * sy) for u, v in uv]

    servo = step if isinstance(step, ServoStep) else None
    start = to_px(step.pose[None, :3])[0]
    if servo is not None and servo.cem is not None:
        finals = step.pose[:3] + servo.cem.samples.reshape(-1, 4)[:, :3]
        finals[:, 2] = table_height
        scores = servo.cem.scores.reshape(-1)
        order = np.argsort(scores)  # best drawn on top
        for end, s in zip(to_px(finals[order]), scores[order], strict=True):
            draw.line([start, end], fill=score_colour(s), width=1)
    draw.line([start, to_px(step.target[None, :3])[0]], fill=(255, 255, 255), width=2)
    p = servo.p if servo is not None else float("nan")
    draw.text((2, 2), f"t={step.step} {step.branch} p={p:.2f}", fill=(255, 255, 255))
    return np.asarray(img)


def save_attempt(
    images: Sequence[NDArray[np.uint8]],
    decisions: Sequence[Decision],
    calibration: Calibration,
    table_height: float,
    out_dir: str | Path,
    scale: int = 4,
    frame_ms: int = 500,
) -> Path:
    """Write ``step_XXX.png`` per decision and ``attempt.gif`` (one frame per decision) to
    ``out_dir``; ``images[k]`` is the image decision ``k`` was made on. Returns the GIF."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not decisions:
        raise ValueError(f"save_attempt: the attempt has no decisions to draw (out_dir={out})")
    frames = [
        Image.fromarray(draw_step(im, st, calibration, table_height, scale))
        for im, st in zip(images, decisions, strict=False)
    ]
    for i, frame in enumerate(frames):
        frame.save(out / f"step_{i:03d}.png")
    gif = out / "attempt.gif"
    frames[0].save(gif, save_all=True, append_images=frames[1:], duration=frame_ms, loop=0)
    return gif
