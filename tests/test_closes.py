"""``benchmarks/diagnostics/closes.py``: where attempts closed, their success there, the
attempts that ran to the step cap, and what a network said at each close."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from conftest import diagnostic

from handeye.data.shards import ShardWriter
from handeye.data.synthetic import make_record, make_records
from handeye.data.truth import closing_distance
from handeye.model import ModelConfig
from handeye.train import TrainConfig, train

pytestmark = pytest.mark.usefixtures("one_thread")

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "diagnostics" / "closes.py"


@pytest.fixture(scope="module")
def script() -> ModuleType:
    return diagnostic("closes")


def run(*args: str) -> dict:
    out = subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def test_closes_group_attempts_by_where_they_closed_and_by_the_step_cap(tmp_path: Path) -> None:
    """Synthetic attempts succeed where they close within the blob's 5 cm: every group
    under 5 cm succeeds, the one beyond fails, and nothing lay there at I_0 either (the
    blob stays put). Attempts of 3 steps are at the data's cap, those of 2 are not."""
    records = make_records(30, steps=3, size=32) + [
        make_record(i, 2, 32, 0, 2) for i in range(30, 50)
    ]
    with ShardWriter(tmp_path / "data", {"synthetic": True}) as w:
        for r in records:
            w.write(r)
    doc = run(str(tmp_path / "data"))
    assert doc["attempts"] == 50 and doc["success"] == np.mean([r.label for r in records])
    distances = [closing_distance(r.poses, r.extra, -1) for r in records]
    near, far = doc["groups"][:3], doc["groups"][3]
    assert sum(g["attempts"] for g in near) == sum(d < 0.05 for d in distances)
    assert all(g["success"] == 1.0 for g in near if g["attempts"])
    assert far["success"] == 0.0 and far["nothing_there_at_i0"] == 1.0
    assert doc["step_cap"] == 3
    assert doc["at_the_step_cap"]["attempts"] == 30 and doc["before_it"]["attempts"] == 20
    assert "p_mean" not in far


def test_closes_give_a_networks_mean_probability_per_group_and_refuse_data_without_truth(
    tmp_path: Path, script: ModuleType
) -> None:
    records = make_records(40, steps=3, size=32)
    with ShardWriter(tmp_path / "data", {"synthetic": True}) as w:
        for r in records:
            w.write(r)
    config = TrainConfig(
        model=ModelConfig(
            architecture="pointer", image_size=32, crop_size=32, filters=8, fc_units=8, patch_size=8
        ),
        epochs=1,
        batch_size=16,
        val_robots=[],
        val_objects=0.0,
    )
    train(config, tmp_path / "data", tmp_path / "run", progress=False)
    doc = script.closes(tmp_path / "data", tmp_path / "run")
    groups = [g for g in doc["groups"] if g["attempts"]] + [doc["at_the_step_cap"]]
    assert groups and all(0.0 < g["p_mean"] < 1.0 for g in groups)
    assert all(g["pixel_error_median"] >= 0.0 for g in groups)
    assert 0.0 <= doc["auc_final"] <= 1.0 and 0.0 <= doc["auc_final_true_pixel"] <= 1.0
    with ShardWriter(tmp_path / "real", {"synthetic": True}) as w:
        for r in records:
            r.extra.pop("truth")
            w.write(r)
    with pytest.raises(SystemExit, match="simulator's truth"):
        script.closes(tmp_path / "real")
