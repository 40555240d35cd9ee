"""A trained ``cpu`` (pointer) checkpoint turned into one with ``model.head_yaw: gripper``
that scores every command exactly as before, to fine-tune from (``handeye train --init``).

The network keeps every weight. Its forward model gains two outputs, the estimate of the
gripper's yaw in I_t (drawn small: it starts untrained), and its success head two inputs,
the final yaw, whose weights start at zero: until training moves them, the head reads v's
change of yaw alone, as the original did.

    .venv/bin/python scripts/with_gripper_yaw.py RUN_OR_CHECKPOINT OUT.pt
"""

from __future__ import annotations

import argparse
import sys

import torch

from handeye.errors import HandeyeError
from handeye.model import ModelConfig, PointerGraspNet, build_model
from handeye.model.checkpoint import load_checkpoint, resolve_checkpoint, save_checkpoint


def widened(old: PointerGraspNet) -> PointerGraspNet:
    """``old`` (``head_yaw: relative``, projective) as a ``head_yaw: gripper`` network with
    the same scores."""
    new = build_model(ModelConfig.model_validate(old.config.model_dump() | {"head_yaw": "gripper"}))
    assert isinstance(new, PointerGraspNet)
    state = new.state_dict()
    with torch.no_grad():
        for name, value in old.state_dict().items():
            target = state[name]
            if target.shape == value.shape:
                target.copy_(value)
            elif name.startswith("locator.") and target.shape[0] == value.shape[0] + 2:
                target[: value.shape[0]] = value  # q and A; the yaw estimate's rows stay new
            elif name == "success.0.weight" and target.shape[1] == value.shape[1] + 2:
                target.zero_()
                target[:, : value.shape[1]] = value  # the final yaw's inputs start at zero
            else:
                raise HandeyeError(
                    f"{name}: {tuple(value.shape)} has no place in {tuple(target.shape)}"
                )
    new.load_state_dict(state)
    return new


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", help="a cpu (pointer, projective) run or checkpoint")
    ap.add_argument("out", help="the checkpoint to write")
    a = ap.parse_args()
    try:
        old = load_checkpoint(resolve_checkpoint(a.checkpoint)).model
        cfg = old.config
        if not isinstance(old, PointerGraspNet) or cfg.forward_model != "projective":
            raise HandeyeError(
                f"{a.checkpoint}: expected a pointer network with the projective forward model"
            )
        if cfg.head_yaw != "relative":
            raise HandeyeError(f"{a.checkpoint}: its head already reads the gripper's yaw")
        save_checkpoint(a.out, widened(old))
    except HandeyeError as e:
        print(f"with_gripper_yaw: {e}", file=sys.stderr)
        return 2
    print(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
