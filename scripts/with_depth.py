"""A trained ``cpu`` (pointer) checkpoint turned into one with ``model.image_channels: rgbd``
that scores every command exactly as before, to fine-tune from (``handeye train --init``).

The network keeps every weight. The two layers that read images, the trunk's first
convolution (I_0, I_t and the coordinate channels) and the success head's first (its
patch of I_0, and of I_t with ``patch_images: both``), gain one input channel per image,
its depth (:func:`handeye.data.dataset.rgbd`), whose weights start at zero: until training
moves them, the network reads the RGB channels alone, as the original did. The depth
variant is a named variant beside the paper's RGB network (docs/recipes.md).

    .venv/bin/python scripts/with_depth.py RUN_OR_CHECKPOINT OUT.pt
"""

from __future__ import annotations

import argparse
import sys

import torch
from torch import Tensor

from handeye.errors import HandeyeError
from handeye.model import ModelConfig, PointerGraspNet, build_model
from handeye.model.checkpoint import load_checkpoint, resolve_checkpoint, save_checkpoint

#: the layers whose input channels are images (then, for the trunk, the coordinates)
IMAGE_INPUTS = ("image_layers.0.0.weight", "patch_layers.0.0.weight")


def spread(old: Tensor, images: int) -> Tensor:
    """A conv weight (out, 3 * images + rest, k, k) -> (out, 4 * images + rest, k, k): each
    image's RGB weights in place, a zero depth channel after each, the rest at the end."""
    out, _, kh, kw = old.shape
    new = old.new_zeros(out, old.shape[1] + images, kh, kw)
    for k in range(images):
        new[:, 4 * k : 4 * k + 3] = old[:, 3 * k : 3 * k + 3]
    new[:, 4 * images :] = old[:, 3 * images :]
    return new


def widened(old: PointerGraspNet) -> PointerGraspNet:
    """``old`` (RGB) as an ``image_channels: rgbd`` network with the same scores."""
    config = old.config.model_dump() | {"image_channels": "rgbd"}
    new = build_model(ModelConfig.model_validate(config))
    assert isinstance(new, PointerGraspNet)
    state = new.state_dict()
    frames = {"image_layers.0.0.weight": 2, "patch_layers.0.0.weight": new.patch_frames}
    with torch.no_grad():
        for name, value in old.state_dict().items():
            target = state[name]
            if name in IMAGE_INPUTS:
                target.copy_(spread(value, frames[name]))
            elif target.shape == value.shape:
                target.copy_(value)
            else:
                raise HandeyeError(
                    f"{name}: {tuple(value.shape)} has no place in {tuple(target.shape)}"
                )
    new.load_state_dict(state)
    return new


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", help="a cpu (pointer) run or checkpoint, RGB")
    ap.add_argument("out", help="the checkpoint to write")
    a = ap.parse_args()
    try:
        old = load_checkpoint(resolve_checkpoint(a.checkpoint)).model
        if not isinstance(old, PointerGraspNet):
            raise HandeyeError(f"{a.checkpoint}: expected a pointer network")
        if old.config.image_channels != "rgb":
            raise HandeyeError(f"{a.checkpoint}: its network already reads depth")
        save_checkpoint(a.out, widened(old))
    except HandeyeError as e:
        print(f"with_depth: {e}", file=sys.stderr)
        return 2
    print(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
