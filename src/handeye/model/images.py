"""The networks' image preprocessing (crop, uint8 -> float), one definition for training
(:func:`handeye.model.objective.make_batch`) and inference
(:class:`handeye.model.predictor.GraspPredictor`)."""

from __future__ import annotations

import torch
from torch import Tensor


def normalize(images: Tensor) -> Tensor:
    """uint8 (..., H, W) in [0, 255] -> float32 in [-1, 1]; the one normalisation."""
    return images.to(torch.float32, copy=True).mul_(1 / 127.5).sub_(1.0)


def center_crop(images: Tensor, size: int) -> Tensor:
    """(B, C, H, W) -> (B, C, size, size), the centre square (top-left on odd margins)."""
    h, w = images.shape[-2:]
    if size > h or size > w:
        raise ValueError(f"crop size {size} exceeds image size {h}x{w}")
    top, left = (h - size) // 2, (w - size) // 2
    return images[..., top : top + size, left : left + size]


def random_offsets(
    b: int, h: int, w: int, size: int, generator: torch.Generator | None = None
) -> tuple[list[int], list[int]]:
    """One uniform (top, left) offset per sample for ``size`` crops of (h, w) images."""
    if size > h or size > w:
        raise ValueError(f"crop size {size} exceeds image size {h}x{w}")
    tops = torch.randint(0, h - size + 1, (b,), generator=generator).tolist()
    lefts = torch.randint(0, w - size + 1, (b,), generator=generator).tolist()
    return tops, lefts


def crop_at(images: Tensor, tops: list[int], lefts: list[int], size: int) -> Tensor:
    """(B, C, H, W) -> (B, C, size, size) from each sample's (top, left)."""
    return torch.stack(
        [
            images[i, :, t : t + size, s : s + size]
            for i, (t, s) in enumerate(zip(tops, lefts, strict=True))
        ]
    )


def random_crop(images: Tensor, size: int, generator: torch.Generator | None = None) -> Tensor:
    """(B, C, H, W) -> (B, C, size, size), one uniform offset per sample.

    Channels of a sample share the offset, so I_0 and I_t stay aligned.
    """
    b, _, h, w = images.shape
    return crop_at(images, *random_offsets(b, h, w, size, generator), size)


def pair(i0: Tensor, it: Tensor) -> Tensor:
    """I_0 and I_t, (B, C, H, W) each (C = 3, or 4 for RGB-D frames) -> (B, 2C, H, W),
    I_0 first."""
    return torch.cat([i0, it], dim=1)
