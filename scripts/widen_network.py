"""A trained ``cpu`` (pointer) checkpoint turned into one with more inputs that scores every
command exactly as before, to fine-tune from (``handeye train --init``).

The network keeps every weight; each new input's weights start at zero, so that until
training moves them the network reads what the original did.

``--gripper-yaw`` (``model.head_yaw: gripper``; the projective forward model): the forward
model gains two outputs, the estimate of the gripper's yaw in I_t (drawn small: it starts
untrained), and the success head two inputs, the final yaw.

``--depth`` (``model.image_channels: rgbd``, a named variant beside the paper's RGB): the
two layers that read images, the trunk's first convolution (I_0, I_t and the coordinate
channels) and the success head's first (its patch of I_0, and of I_t with ``patch_images:
both``), gain one input channel per image, its depth
(:func:`handeye.data.dataset.rgbd`).

    .venv/bin/python scripts/widen_network.py RUN_OR_CHECKPOINT OUT.pt [--gripper-yaw]
        [--depth]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from handeye.errors import HandeyeError
from handeye.model import ModelConfig, PointerGraspNet, build_model
from handeye.model.checkpoint import load_checkpoint, resolve_checkpoint, save_checkpoint

#: how one weight of the old network fills the new one's of another shape, or None
Filler = Callable[[str, Tensor, Tensor], bool]


def widened(old: PointerGraspNet, change: dict[str, Any], fill: Filler) -> PointerGraspNet:
    """``old`` with its config changed by ``change``: every weight of the same shape
    copied, the others given to ``fill(name, old, new)`` (False: no place for it)."""
    new = build_model(ModelConfig.model_validate(old.config.model_dump() | change))
    assert isinstance(new, PointerGraspNet)
    state = new.state_dict()
    with torch.no_grad():
        for name, value in old.state_dict().items():
            target = state[name]
            if target.shape == value.shape:
                target.copy_(value)
            elif not fill(name, value, target):
                raise HandeyeError(
                    f"{name}: {tuple(value.shape)} has no place in {tuple(target.shape)}"
                )
    new.load_state_dict(state)
    return new


def with_gripper_yaw(old: PointerGraspNet) -> PointerGraspNet:
    """``old`` (``head_yaw: relative``, projective) as a ``head_yaw: gripper`` network with
    the same scores."""
    cfg = old.config
    if cfg.forward_model != "projective":
        raise HandeyeError("--gripper-yaw: expected a network with the projective forward model")
    if cfg.head_yaw != "relative":
        raise HandeyeError("--gripper-yaw: its head already reads the gripper's yaw")

    def fill(name: str, value: Tensor, target: Tensor) -> bool:
        if name.startswith("locator.") and target.shape[0] == value.shape[0] + 2:
            target[: value.shape[0]] = value  # q and A; the yaw estimate's rows stay new
            return True
        if name == "success.0.weight" and target.shape[1] == value.shape[1] + 2:
            target.zero_()
            target[:, : value.shape[1]] = value  # the final yaw's inputs start at zero
            return True
        return False

    return widened(old, {"head_yaw": "gripper"}, fill)


def spread(old: Tensor, images: int) -> Tensor:
    """A conv weight (out, 3 * images + rest, k, k) -> (out, 4 * images + rest, k, k): each
    image's RGB weights in place, a zero depth channel after each, the rest at the end."""
    out, _, kh, kw = old.shape
    new = old.new_zeros(out, old.shape[1] + images, kh, kw)
    for k in range(images):
        new[:, 4 * k : 4 * k + 3] = old[:, 3 * k : 3 * k + 3]
    new[:, 4 * images :] = old[:, 3 * images :]
    return new


def with_depth(old: PointerGraspNet) -> PointerGraspNet:
    """``old`` (RGB) as an ``image_channels: rgbd`` network with the same scores."""
    if old.config.image_channels != "rgb":
        raise HandeyeError("--depth: its network already reads depth")
    frames = {"image_layers.0.0.weight": 2, "patch_layers.0.0.weight": old.patch_frames}

    def fill(name: str, value: Tensor, target: Tensor) -> bool:
        if name not in frames:
            return False
        target.copy_(spread(value, frames[name]))
        return True

    return widened(old, {"image_channels": "rgbd"}, fill)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", help="a cpu (pointer) run or checkpoint")
    ap.add_argument("out", help="the checkpoint to write")
    ap.add_argument("--gripper-yaw", action="store_true", help="model.head_yaw: gripper")
    ap.add_argument("--depth", action="store_true", help="model.image_channels: rgbd")
    a = ap.parse_args()
    if not (a.gripper_yaw or a.depth):
        ap.error("expected --gripper-yaw, --depth or both")
    try:
        net = load_checkpoint(resolve_checkpoint(a.checkpoint)).model
        if not isinstance(net, PointerGraspNet):
            raise HandeyeError(f"{a.checkpoint}: expected a pointer network")
        if a.gripper_yaw:
            net = with_gripper_yaw(net)
        if a.depth:
            net = with_depth(net)
        save_checkpoint(a.out, net)
    except HandeyeError as e:
        print(f"widen_network: {a.checkpoint}: {e}", file=sys.stderr)
        return 2
    print(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
