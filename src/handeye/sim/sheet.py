"""A contact sheet of the robots' camera views, the gripper in the same pose in each robot's
frame (the paper's Fig. 7): how much the cells differ in camera pose, bin and lighting."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from handeye.config import load_config
from handeye.sim.cell import SimCell
from handeye.sim.config import CellConfig

#: the pose shown in every view: the workspace centre, this high above the table, yaw 0
SHEET_HEIGHT = 0.10
DEFAULT_SIZE = 128
_LABEL = 14  # pixels of label strip under each view


def sheet_pose(cell: SimCell) -> np.ndarray:
    """(4,) the workspace centre ``SHEET_HEIGHT`` above the table, yaw 0."""
    ws = cell.workspace
    x, y = ((lo + hi) / 2 for lo, hi in zip(ws.low[:2], ws.high[:2], strict=True))
    return np.array([x, y, cell.table_height + SHEET_HEIGHT, 0.0])


def grid_shape(n: int) -> tuple[int, int]:
    """(rows, columns) of a near-square grid for ``n`` views, wider than tall."""
    if n < 1:
        raise ValueError(f"robots: expected at least 1, got {n}")
    cols = math.ceil(math.sqrt(n * 16 / 9)) if n > 3 else n
    cols = min(cols, n)
    return math.ceil(n / cols), cols


def write_contact_sheet(
    robots: int,
    out: str | Path,
    config_path: str | Path | None = None,
    size: int | None = None,
) -> Path:
    """Render robots ``0..robots-1`` with the gripper at :func:`sheet_pose` into a grid of
    ``size``-pixel views labelled "robot k", and write it to ``out`` (PNG)."""
    side = DEFAULT_SIZE if size is None else int(size)
    base = load_config(CellConfig, config_path)
    config = base.model_copy(
        update={"camera": base.camera.model_copy(update={"width": side, "height": side})}
    )
    config = CellConfig.model_validate(config.model_dump())  # validate the new size
    rows, cols = grid_shape(robots)
    sheet = Image.new("RGB", (cols * side, rows * (side + _LABEL)), "white")
    draw = ImageDraw.Draw(sheet)
    for k in range(robots):
        cell = SimCell(robot_id=k, config=config)
        try:
            cell.move_to(sheet_pose(cell))
            rgb = cell.observe().rgb
        finally:
            cell.close()
        r, c = divmod(k, cols)
        x, y = c * side, r * (side + _LABEL)
        sheet.paste(Image.fromarray(rgb), (x, y))
        draw.text((x + 4, y + side + 1), f"robot {k}", fill="black")
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)
    return path
