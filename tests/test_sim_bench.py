"""``benchmarks/sim.py``: the cell's speed with random commands and with the servo."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch

from handeye.model import build_model
from handeye.model.checkpoint import save_checkpoint
from handeye.pipelines.recipes import train_config

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "sim.py"


def run(*args: str) -> dict[str, object]:
    cmd = [sys.executable, str(SCRIPT), "--attempts", "1", "--warmup", "0", "--steps", "3"]
    out = subprocess.run([*cmd, *args], capture_output=True, text=True, check=True)
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def test_servo_attempts_split_their_time_between_network_and_decisions(tmp_path: Path) -> None:
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "cpu.pt", build_model(train_config("cpu").model))
    servo = run("--checkpoint", str(ckpt))
    split = servo["time_split"]
    assert isinstance(split, dict) and split["network"] > 0 and split["decide"] > 0
    assert str(ckpt) in str(servo["policy"])
    random = run()
    split = random["time_split"]
    assert isinstance(split, dict) and split["network"] == 0 == split["decide"]
    assert split["physics"] > 0 and random["policy"] == "random"
