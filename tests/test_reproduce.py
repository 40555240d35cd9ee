"""``handeye reproduce``: the presets, and the tiny preset end to end through every stage
(collect, refit, final model, Table 1, Table 2, servo GIF, report), then continued."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from handeye.cli import main
from handeye.config import ConfigError
from handeye.pipelines.recipes import RECIPES, reproduce_config
from handeye.pipelines.reproduce import run_reproduce


def test_presets_validate_and_errors_name_the_field() -> None:
    for name in RECIPES:
        cfg = reproduce_config(name)
        size = cfg.loop.train.model.image_size
        assert cfg.name == name and cfg.evaluation.cell.camera.width == size
        assert cfg.study().evaluation.methods == ["servo"]
    paper = reproduce_config("paper")
    assert sum(r.attempts for r in paper.loop.rounds) == 800_000
    assert paper.loop.train.model.image_size == 512
    assert reproduce_config("cpu", **{"loop.robots": 2}).loop.robots == 2
    with pytest.raises(ConfigError, match=r"loop\.cell\.camera"):
        reproduce_config("tiny", **{"loop.cell.camera.width": 48})
    with pytest.raises(ConfigError, match=r"evaluation\.cell\.camera"):
        reproduce_config("tiny", **{"evaluation.cell.camera.width": 48})
    with pytest.raises(ConfigError, match="study_protocols"):
        reproduce_config("tiny", **{"evaluation.protocols": ["with"]})
    with pytest.raises(ConfigError, match=r"evaluation\.model"):
        reproduce_config("tiny", **{"evaluation.model": {"filters": 4}})
    with pytest.raises(ValueError, match="preset"):
        reproduce_config("huge")


#: the settings a recipe's size is made of (leaf names): all ``tiny`` may set otherwise
#: than ``cpu``; seeds are data, ``workers`` where it runs
SIZES = {
    "name", "robots", "image_size", "crop_size", "filters", "fc_units", "patch_size",
    "epochs", "refit_epochs", "batch_size", "val_objects", "cache_mb", "width", "height",
    "per_bin", "attempts", "steps", "session_attempts", "objects", "repetitions",
    "windows", "fractions", "workers", "seed",
}  # fmt: skip


def _switches(node: object, key: str = "") -> dict[str, object]:
    """Every setting of a config dump but its sizes, by dotted key; the rounds as the
    sequence of their kinds (policy and approach, repeats merged)."""
    if key.endswith("rounds") and isinstance(node, list):
        kinds = [(r["policy"], r["random_approach"]) for r in node]
        return {key: [k for i, k in enumerate(kinds) if i == 0 or kinds[i - 1] != k]}
    if isinstance(node, dict):
        out: dict[str, object] = {}
        for k, v in node.items():
            if k not in SIZES:
                out |= _switches(v, f"{key}.{k}" if key else k)
        return out
    return {key: node}


def test_tiny_is_the_cpu_recipe_scaled_down() -> None:
    """CI's recipe runs every switch the shipped one sets, set the same way."""
    cpu, tiny = (_switches(reproduce_config(n).model_dump(mode="json")) for n in ("cpu", "tiny"))
    assert tiny == cpu
    on = {k for k, v in cpu.items() if v not in (None, False, 0, 0.0, "", [], {})}
    shipped = {"loop.train.model.architecture", "loop.train.model.forward_model"}
    shipped |= {"loop.train.model.dense_readout", "loop.train.model.dense_tiebreak"}
    shipped |= {"loop.train.dense_points", "loop.train.pointer_jitter", "loop.train.ema_decay"}
    shipped |= {"loop.train.ema_warmup", "loop.warm_start", "loop.rounds"}
    assert shipped <= on


def images(report: str) -> list[str]:
    return re.findall(r"!\[[^]]*\]\(([^)]+)\)", report)


@pytest.mark.sim
@pytest.mark.ray
@pytest.mark.slow  # about 30 s on 2 cores: Ray's start, three collection rounds, 5 evaluations
def test_tiny_reproduce_passes_every_stage_and_continues(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(["reproduce", "--preset", "tiny", "--out", str(out)]) == 0
    assert f"report: {out / 'report.md'}" in capsys.readouterr().out
    summary = json.loads((out / "loop" / "summary.json").read_text())
    assert [row["round"] for row in summary] == [0, 1, 2, "final"]
    table1 = json.loads((out / "table1" / "evaluation.json").read_text())
    assert table1["checkpoint"] == str(out / "loop" / "models" / "final" / "best.pt")
    rows = {(r["method"], r["column"]): r for r in table1["rates"]}
    assert {m for m, _ in rows} == {"servo", "open-loop", "hand-engineered", "random"}
    study = json.loads((out / "study" / "study.json").read_text())
    assert [p["fraction"] for p in study["points"]] == [0.5, 1.0]
    assert (out / "study" / "models" / "50pct" / "best.pt").is_file()
    full = study["points"][1]  # Table 2's 100% row is Table 1's servo row
    assert full["checkpoint"] == table1["checkpoint"]
    for r in full["rates"]:
        assert r == rows["servo", r["column"]] and r["column"].startswith("without")
    report = (out / "report.md").read_text()
    for heading in ("## Table 1", "## Table 2", "## A servo attempt"):
        assert heading in report
    pictures = images(report)
    assert len(pictures) == 3 and pictures[-1].endswith("attempt.gif")
    assert all((out / p).stat().st_size > 0 for p in pictures)
    stages = json.loads((out / "stages.json").read_text())
    assert list(stages) == ["collect and train", "Table 1", "Table 2", "servo GIF"]

    # again: every stage is skipped, the report rewritten from the same files
    run_reproduce(reproduce_config("tiny"), out, progress=False)
    assert capsys.readouterr().err.count("skipped") == 4
    assert json.loads((out / "stages.json").read_text()) == stages
    assert (out / "report.md").read_text() == report
    with pytest.raises(ValueError, match="of another config"):
        run_reproduce(reproduce_config("tiny", gif_attempts=2), out)
