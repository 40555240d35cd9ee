"""Where a camera image's time goes: milliseconds per TinyRenderer image of one cell, by
image size, with and without its shadow pass, and with each body left out in turn;
prints one JSON line.

One cell per robot (``--robots``, default 0 and 1: no shadows and shadows) with the
gripper at the workspace's centre 10 cm above the table, in view; each figure is the
median of ``--repeats`` rounds of ``--images`` renders (``time.process_time``). A body
is left out by making it transparent, as the cell leaves out the parked arm: the image
pass then skips it, the shadow pass does not.

For a robot with shadows, ``composite``: what drawing its scenery once would do to its
images, as the cell does for the robots without: the scenery drawn alone (what moves
taken 50 m away for that image, as a transparent body still casts its shadow), what
moves drawn over it where nearer, at ``--poses`` random gripper poses; the share of
pixels that differ from the full render, at all and by more than 16 levels.

    .venv/bin/python benchmarks/render.py [--robots 0 1] [--images 20] [--repeats 3]
        [--poses 6]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Callable

import numpy as np
import pybullet as p

from handeye.pipelines.recipes import cell_config
from handeye.sim.cell import SimCell


def ms_per_image(render: Callable[[], object], images: int, repeats: int) -> float:
    rounds = []
    for _ in range(repeats):
        t = time.process_time()
        for _ in range(images):
            render()
        rounds.append((time.process_time() - t) / images * 1000)
    return round(float(np.median(rounds)), 2)


def robot_figures(robot: int, a: argparse.Namespace) -> dict[str, object]:
    cell = SimCell(robot, cell_config("cpu"))
    c, cam = cell.client, cell.camera
    centre = np.mean([cell.workspace.low, cell.workspace.high], 0)[:2]
    cell.move_to(np.array([*centre, cell.table_height + 0.1, 0.0]))
    flags = p.ER_NO_SEGMENTATION_MASK

    def timed(render: Callable[[], object]) -> float:
        return ms_per_image(render, a.images, a.repeats)

    out: dict[str, object] = {
        "shadow": cam.variation.shadow,
        "image": timed(lambda: cam.image(flags)),
    }
    config = cam.config
    sizes = {}
    for side in (16, 36, 72, 144):
        cam.config = config.model_copy(update={"width": side, "height": side})
        sizes[str(side)] = timed(lambda: cam.image(flags))
    cam.config = config
    out["by_size"] = sizes
    shadow = cam.variation.shadow
    for key, value in (("without_shadow", False), ("with_shadow", True)):
        cam.variation = dataclasses.replace(cam.variation, shadow=value)
        out[key] = timed(lambda: cam.image(flags))
    cam.variation = dataclasses.replace(cam.variation, shadow=shadow)
    left_out = {}
    for k in range(c.getNumBodies()):
        body = c.getBodyUniqueId(k)
        name = c.getBodyInfo(body)[1].decode() or f"body {body}"
        with cam.left_out([body]):
            left_out[name] = timed(lambda: cam.image(flags))
    out["each_body_left_out"] = left_out
    if shadow:
        out["composite"] = composite_difference(cell, a.poses)
    cell.close()
    return out


def composite_difference(cell: SimCell, poses: int) -> dict[str, float]:
    """The full render against the scenery's own image with what moves laid over it."""
    c, cam, flags = cell.client, cell.camera, p.ER_NO_SEGMENTATION_MASK
    moving = [c.getBodyUniqueId(k) for k in range(c.getNumBodies())]
    moving = [b for b in moving if b not in cam.scenery]
    state = c.saveState()
    for b in moving:
        pos, orn = c.getBasePositionAndOrientation(b)
        c.resetBasePositionAndOrientation(b, (pos[0] + 50, pos[1] + 50, pos[2]), orn)
    back_rgb, back_z, _ = cam.image(flags)
    c.restoreState(state)
    rng = np.random.default_rng(0)
    differ, over_16 = [], []
    low, high = cell.workspace.low, cell.workspace.high
    for _ in range(poses):
        xy = rng.uniform(low[:2], high[:2])
        cell.move_to(
            np.array([*xy, cell.table_height + rng.uniform(0.03, 0.2), rng.uniform(-3, 3)])
        )
        full, _, _ = cam.image(flags)
        with cam.left_out(cam.scenery):
            rgb, z, _ = cam.image(flags)
        composite = np.where((z < back_z)[..., None], rgb, back_rgb)
        d = np.abs(composite.astype(int) - full.astype(int)).max(-1)
        differ.append(float((d > 0).mean()))
        over_16.append(float((d > 16).mean()))
    return {
        "pixels_differing": round(float(np.mean(differ)), 4),
        "over_16": round(float(np.mean(over_16)), 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--images", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--poses", type=int, default=6, help="gripper poses of the composite")
    a = ap.parse_args()
    result = {
        "benchmark": "render",
        "per_robot": {str(r): robot_figures(r, a) for r in a.robots},
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
