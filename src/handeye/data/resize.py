"""Datasets at another image size: every frame of every attempt resized, nothing else.

A network preset fixes the image side it trains on (``model.image_size``), and
``handeye train`` refuses data of another size. ``handeye data resize SRC --size S --out
DST`` writes a copy of SRC at S x S, so one collection serves presets of several
resolutions (the cpu preset's resolution was chosen this way, in
docs/notes/learning-history.md). RGB frames are area-averaged (PIL's box filter), depth
frames take the nearest pixel (never averaging depths across an edge); a non-square
frame is centre-cropped to a square first. Each source shard becomes one shard of the
same name stem, written atomically, so a rerun after a crash continues with the shards
not yet written.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from handeye.data.schema import EpisodeRecord
from handeye.data.shards import (
    SHARD_SUFFIX,
    DatasetError,
    list_shards,
    read_records,
    shard_config,
    write_records,
)
from handeye.progress import track

Scalar = TypeVar("Scalar", bound=np.generic)


def centre_square(h: int, w: int) -> tuple[int, int, int]:
    """Top, left, side of the centred square crop of an ``h x w`` image."""
    side = min(h, w)
    return (h - side) // 2, (w - side) // 2, side


def nearest_square(a: NDArray[Scalar], size: int) -> NDArray[Scalar]:
    """The centred square of ``a`` (H, W, ...) resampled to ``size`` by nearest pixel."""
    top, left, side = centre_square(a.shape[0], a.shape[1])
    idx = ((np.arange(size) + 0.5) * side / size).astype(np.int64)
    return a[top + idx[:, None], left + idx[None, :]]


def resize_rgb(image: NDArray[np.uint8], size: int) -> NDArray[np.uint8]:
    """``(H, W, 3)`` uint8 -> ``(size, size, 3)``: centre square, area-averaged."""
    top, left, side = centre_square(image.shape[0], image.shape[1])
    square = image[top : top + side, left : left + side]
    if side == size:
        return np.ascontiguousarray(square)
    out = Image.fromarray(square).resize((size, size), Image.Resampling.BOX)
    return np.asarray(out, dtype=np.uint8)


def resize_record(record: EpisodeRecord, size: int) -> EpisodeRecord:
    """``record`` with every RGB and depth frame at ``size`` x ``size``."""
    return dataclasses.replace(
        record,
        images=[resize_rgb(im, size) for im in record.images],
        depths=[np.ascontiguousarray(nearest_square(d, size)) for d in record.depths],
    )


def resize_dataset(
    src: str | Path, out: str | Path, size: int, progress: bool = False
) -> list[Path]:
    """Write the dataset ``src`` into ``out`` at ``size`` x ``size``; returns the shards
    written by this call (those already in ``out`` from an earlier call are skipped).
    ``progress``: a progress bar over the shards."""
    if size < 1:
        raise ValueError(f"size: expected a positive image side, got {size}")
    src, out = Path(src), Path(out)
    shards = list_shards(src)
    if not shards:
        raise DatasetError(f"{src}: no shards (*{SHARD_SUFFIX}) to resize")
    if out.resolve() == src.resolve():
        raise ValueError(f"out: {out} is the source dataset; expected another directory")
    written: list[Path] = []
    for shard in track(shards, description=f"resize to {size} px", disable=not progress):
        stem = shard.name.removesuffix(SHARD_SUFFIX)
        if out.is_dir() and any(out.glob(f"{stem}-*{SHARD_SUFFIX}")):
            continue
        records = [resize_record(r, size) for r in read_records(shard)]
        config = {**shard_config(shard), "resized": {"from": str(shard), "size": size}}
        written += write_records(
            out, records, config, prefix=stem, records_per_shard=max(1, len(records))
        )
    return written


__all__ = ["centre_square", "nearest_square", "resize_dataset", "resize_record", "resize_rgb"]
