"""DDP through torchrun on CPU (gloo): the multi-GPU code path, without GPUs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from handeye.data.shards import ShardWriter
from handeye.data.synthetic import make_records
from handeye.model import ModelConfig, load_checkpoint
from handeye.train import TrainConfig

TINY = TrainConfig(
    name="tiny",
    model=ModelConfig(image_size=20, crop_size=16, filters=8, fc_units=8, pool_strides=(2, 2, 2)),
    epochs=2,
    batch_size=16,
    val_robots=[2],
    val_objects=[],
)


@pytest.fixture
def data(tmp_path: Path) -> Path:
    with ShardWriter(tmp_path / "data", {"synthetic": True}, records_per_shard=16) as w:
        for r in make_records(30, steps=2, size=20, robots=3):
            w.write(r)
    return tmp_path / "data"


DDP_SCRIPT = """
import sys, torch
from handeye.train import TrainConfig, train
torch.set_num_threads(1)
config = TrainConfig.model_validate_json(sys.argv[3])
result = train(config, sys.argv[1], sys.argv[2], progress=False)
import os, pathlib
out = pathlib.Path(sys.argv[2]).parent / f"result-{os.environ['RANK']}.txt"
out.write_text(f"{result.step} {result.epoch}")
"""


@pytest.mark.slow
def test_ddp_on_cpu_with_torchrun(data: Path, tmp_path: Path) -> None:
    """Two gloo processes: each rank takes half of every epoch; rank 0 writes the run."""
    script = tmp_path / "ddp.py"
    script.write_text(DDP_SCRIPT)
    torchrun = Path(sys.executable).with_name("torchrun")
    cmd = [str(torchrun), "--nproc_per_node=2", str(script), str(data), str(tmp_path / "run")]
    proc = subprocess.run([*cmd, TINY.to_json()], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    # 20 train attempts x 2 steps = 40 samples: 20 per rank, 2 batches (16 + 4) per epoch
    for rank in (0, 1):
        assert (tmp_path / f"result-{rank}.txt").read_text() == "4 2"
    assert load_checkpoint(tmp_path / "run" / "last.pt").step == 4
