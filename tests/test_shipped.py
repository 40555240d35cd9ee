"""The model shipped in models/ is what its record says, and the servo can load it."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from handeye.model import GraspPredictor, load_checkpoint
from handeye.pipelines.recipes import recipe
from handeye.train.config import stored_config

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "handeye-cpu.pt"


def test_shipped_model_matches_its_record_and_loads() -> None:
    record = json.loads(SHIPPED.with_suffix(".json").read_text())
    assert record["sha256"] == hashlib.sha256(SHIPPED.read_bytes()).hexdigest()
    preset = recipe("cpu")
    ckpt = load_checkpoint(SHIPPED, expected=preset.loop.train.model)
    assert ckpt.step == record["step"] and ckpt.train_state == {}
    # it is the final model of `handeye reproduce --preset cpu`, trained on all its data
    assert record["data"]["attempts"] == sum(r.attempts for r in preset.loop.rounds)
    # with the preset's recipe (the final fit is a refit: loop.refit_epochs epochs)
    expected = {**preset.loop.train.model_dump(mode="json"), "epochs": preset.loop.refit_epochs}
    # read as a config: keys added since the record was written take their defaults
    recorded = stored_config(record["run"]["config"], "record").model_dump(mode="json")
    assert {k: recorded[k] for k in expected} == expected
    commands = [c.split()[:4] for c in record["commands"]]
    assert commands[0] == ["handeye", "reproduce", "--preset", "cpu"]
    assert commands[-1][:2] == ["handeye", "export"]
    pred = GraspPredictor.from_checkpoint(SHIPPED)
    assert pred.version == record["version"]
