"""`handeye servo` end to end: an untrained cpu-preset checkpoint drives the default cell
(64x64 camera) and leaves a GIF, PNG frames and summary.json per attempt."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from handeye.cli import main
from handeye.model import GraspNet, ModelConfig, center_crop, normalize, save_checkpoint

pytestmark = pytest.mark.sim

pytest.importorskip("pybullet")
Image = pytest.importorskip("PIL.Image")

STEPS = 3


def motion_sensitive_net() -> GraspNet:
    """An untrained cpu-preset network whose scores depend strongly on the command, with
    "close now" near 0.5: an untrained net scores every command alike (p ~ 1, so the servo
    closes at once and draws one frame); this one moves, so the GIF has several frames."""
    torch.manual_seed(0)
    fig3 = ModelConfig(image_size=64, crop_size=64, pool_strides=(2, 2, 2))
    net = GraspNet(fig3).eval()
    size = fig3.image_size
    image = torch.randint(0, 256, (1, 6, size, size), dtype=torch.uint8)
    motor_fc, logit_fc = net.motor[0], net.joint_layers[-1]
    assert isinstance(motor_fc, nn.Linear) and isinstance(logit_fc, nn.Linear)
    with torch.no_grad():
        motor_fc.weight.mul_(100.0)
        logit_fc.weight.mul_(50.0)
        feats = net.trunk(normalize(center_crop(image, fig3.crop_size)))
        close_now = torch.tensor([[[0.0, 0.0, 0.0, 0.0, 1.0]]])
        logit_fc.bias.sub_(net.head(feats, close_now)[0, 0])
    return net


def test_servo_command_writes_frames_gif_and_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ckpt = save_checkpoint(tmp_path / "run" / "best.pt", motion_sensitive_net())
    out = tmp_path / "servo"

    rc = main(
        ["servo", "--checkpoint", str(ckpt.parent), "--attempts", "1", "--steps", str(STEPS),
         "--out", str(out)]
    )  # fmt: skip

    assert rc == 0
    assert "grasps succeeded" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["checkpoint"] == str(ckpt)
    assert summary["model_version"].startswith("run/best@0:")
    assert summary["robot_id"] == 0
    (attempt,) = summary["attempts"]
    assert set(attempt) == {"attempt", "success", "steps", "closed_by", "branches", "gif"}
    assert attempt["attempt"] == 0
    assert isinstance(attempt["success"], bool)
    assert attempt["closed_by"] in {"policy", "step_limit"}
    # T images; the last one is taken where the gripper closes, so T - 1 decisions at most
    # (fewer when the network says "close" early)
    branches = attempt["branches"]
    assert 1 <= len(branches) <= STEPS - 1
    assert attempt["steps"] == len(branches) + 1
    assert set(branches) <= {"close", "raise", "move"}
    assert (attempt["closed_by"] == "policy") == (branches[-1] == "close")

    folder = out / "attempt_000"
    gif = folder / "attempt.gif"
    assert attempt["gif"] == str(gif)
    pngs = sorted(folder.glob("step_*.png"))
    assert [p.name for p in pngs] == [f"step_{i:03d}.png" for i in range(len(branches))]
    with Image.open(gif) as im:
        assert im.n_frames == len(branches)
        assert im.size == (64 * 4, 64 * 4)
    with Image.open(pngs[0]) as im:
        assert im.size == (64 * 4, 64 * 4)
    with Image.open(out / "last_decisions.png") as im:  # one attempt: one framed tile
        assert im.size == (64 * 4 + 8, 64 * 4 + 8)
        colour = (40, 170, 60) if attempt["success"] else (200, 50, 40)
        assert im.convert("RGB").getpixel((1, 1)) == colour
        inner = np.asarray(im.convert("RGB"))[4:-4, 4:-4]
    with Image.open(pngs[-1]) as last:
        np.testing.assert_array_equal(inner, np.asarray(last.convert("RGB")))
