"""Looking at a dataset: summary counts (``handeye data info``) and a grid of attempts
(``handeye data show``)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from itertools import islice
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw
from rich.console import Console
from rich.table import Table

from handeye.data.shards import (
    SHARD_SUFFIX,
    DatasetError,
    OnError,
    list_shards,
    read_index,
    read_records,
)

SUCCESS_RGB = (40, 170, 60)
FAILURE_RGB = (200, 50, 40)


def _rates(keys: Iterable[Any], labels: list[int]) -> dict[str, dict[str, Any]]:
    counts: dict[Any, list[int]] = defaultdict(lambda: [0, 0])
    for k, lab in zip(keys, labels, strict=True):
        counts[k][0] += 1
        counts[k][1] += lab
    return {
        str(k): {"attempts": n, "successes": s, "success_rate": s / n}
        for k, (n, s) in sorted(counts.items())
    }


def dataset_info(root: str | Path, on_error: OnError = "raise") -> dict[str, Any]:
    """Counts of a dataset directory, JSON-ready: attempts, images (RGB frames I_0..I_T),
    success rate overall and per robot / round / T, distinct objects, shards, bytes."""
    index = read_index(root, on_error)
    labels = index.column("label").to_pylist()
    steps = index.column("steps").to_pylist()
    shards = sorted(set(index.column("shard").to_pylist()))
    sizes = sorted(
        {
            f"{h}x{w}"
            for h, w in zip(
                index.column("height").to_pylist(), index.column("width").to_pylist(), strict=True
            )
        }
    )
    objects = {o for objs in index.column("objects").to_pylist() for o in objs}
    ids = index.column("episode_id").to_pylist()
    n = len(labels)
    return {
        "path": str(root),
        "shards": len(shards),
        "bytes": sum(Path(s).stat().st_size for s in shards),
        "attempts": n,
        "duplicate_ids": n - len(set(ids)),
        "images": sum(t + 1 for t in steps),
        "successes": sum(labels),
        "success_rate": sum(labels) / n if n else None,
        "objects": len(objects),
        "image_sizes": sizes,
        "per_robot": _rates(index.column("robot_id").to_pylist(), labels),
        "per_round": _rates(index.column("round").to_pylist(), labels),
        "per_steps": _rates(steps, labels),
    }


def locate_dataset(root: str | Path) -> Path:
    """The directory of shards that ``root`` names: ``root`` itself when it holds shards
    (or is one), else the one directory below it that does (``handeye demo --out DIR``
    writes them to ``DIR/data``). Raises :class:`DatasetError` saying where shards are
    when there are none at ``root`` or several datasets below it."""
    p = Path(root)
    if list_shards(p):
        return p
    below = sorted({q.parent for q in p.rglob(f"*{SHARD_SUFFIX}") if list_shards(q.parent)})
    if len(below) == 1:
        return below[0]
    if below:
        names = ", ".join(str(q) for q in below[:5]) + (", ..." if len(below) > 5 else "")
        raise DatasetError(f"{p}: no shards here; datasets below it: {names}")
    raise DatasetError(f"{p}: no shards (*{SHARD_SUFFIX}) here or in its subdirectories")


def info_warnings(info: dict[str, Any]) -> list[str]:
    """What a reader of :func:`dataset_info` should not miss."""
    dup = info.get("duplicate_ids", 0)
    if not dup:
        return []
    return [
        f"{info['path']}: {dup} attempts repeat an episode id already in the dataset "
        "(the same attempts written twice?); training refuses such a dataset"
    ]


def print_info(info: dict[str, Any], console: Console | None = None) -> None:
    """Rich tables of :func:`dataset_info`'s result."""
    console = console or Console()
    summary = Table(title=f"dataset {info['path']}", show_header=False)
    rate = info["success_rate"]
    for key, value in [
        ("attempts", info["attempts"]),
        ("repeated episode ids", info.get("duplicate_ids", 0)),
        ("images", info["images"]),
        ("success rate", "-" if rate is None else f"{rate:.1%} ({info['successes']})"),
        ("distinct objects", info["objects"]),
        ("image size", ", ".join(info["image_sizes"]) or "-"),
        ("shards", info["shards"]),
        ("bytes on disk", f"{info['bytes']:,}"),
    ]:
        summary.add_row(key, str(value))
    console.print(summary)
    for key, title in [("per_robot", "robot"), ("per_round", "round"), ("per_steps", "T")]:
        table = Table(title=f"per {title}")
        for col in (title, "attempts", "successes", "success rate"):
            table.add_column(col, justify="right")
        for k, row in info[key].items():
            rate = f"{row['success_rate']:.1%}"
            table.add_row(k, str(row["attempts"]), str(row["successes"]), rate)
        console.print(table)


def show_grid(
    root: str | Path,
    out: str | Path,
    attempts: int = 8,
    min_cell: int = 96,
    on_error: OnError = "raise",
) -> Path:
    """Write a PNG grid of the first ``attempts`` attempts (in shard order): one row per
    attempt with I_0, I_1..I_T, framed green (success) or red (failure), and its label.
    Small images are enlarged (nearest) to at least ``min_cell`` pixels."""
    if attempts < 1:
        raise ValueError(f"attempts: expected >= 1, got {attempts}")
    if not list_shards(root):
        raise DatasetError(f"{root}: no shards")
    records = list(islice(read_records(root, columns=["images"], on_error=on_error), attempts))
    if not records:
        raise DatasetError(f"{root}: the dataset has no attempts")
    h, w = records[0].images[0].shape[:2]
    scale = max(1, -(-min_cell // max(h, w)))
    ch, cw, pad, head, label_w = h * scale, w * scale, 4, 16, 80
    cols = max(r.steps for r in records) + 1
    grid = Image.new(
        "RGB",
        (label_w + cols * (cw + pad) + pad, head + len(records) * (ch + pad) + pad),
        (255, 255, 255),
    )
    draw = ImageDraw.Draw(grid)
    for k in range(cols):
        draw.text((label_w + pad + k * (cw + pad), 2), f"I_{k}", fill=(0, 0, 0))
    for j, rec in enumerate(records):
        y = head + pad + j * (ch + pad)
        colour = SUCCESS_RGB if rec.label else FAILURE_RGB
        text = f"robot {rec.robot_id}\n#{rec.attempt}\n{'success' if rec.label else 'failure'}"
        draw.text((2, y + 2), text, fill=colour)
        for k, img in enumerate(rec.images):
            x = label_w + pad + k * (cw + pad)
            big = np.asarray(img).repeat(scale, axis=0).repeat(scale, axis=1)
            draw.rectangle((x - 2, y - 2, x + cw + 1, y + ch + 1), fill=colour)
            grid.paste(Image.fromarray(big), (x, y))
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    grid.save(path)
    return path
