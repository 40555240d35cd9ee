"""``handeye data info`` and ``handeye data show``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image

from handeye.cli import main
from handeye.data.shards import write_records
from handeye.data.synthetic import make_records


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    recs = make_records(5, steps=2, size=8, robots=2) + make_records(2, steps=4, size=8, seed=1)
    recs[-1].round = 1
    write_records(tmp_path / "ds", recs, records_per_shard=3)
    return tmp_path / "ds"


def test_info_json_counts(tiny: Path, capsys: pytest.CaptureFixture[str]) -> None:
    recs = make_records(5, steps=2, size=8) + make_records(2, steps=4, size=8, seed=1)
    assert main(["data", "info", str(tiny), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    labels = [r.label for r in recs]
    assert info["attempts"] == 7 and info["shards"] == 3
    assert info["images"] == 5 * 3 + 2 * 5
    assert info["successes"] == sum(labels)
    assert info["success_rate"] == pytest.approx(sum(labels) / 7)
    assert info["objects"] == len({o for r in recs for o in r.objects})
    assert {k: v["attempts"] for k, v in info["per_robot"].items()} == {"0": 4, "1": 3}
    assert {k: v["attempts"] for k, v in info["per_round"].items()} == {"0": 6, "1": 1}
    assert {k: v["attempts"] for k, v in info["per_steps"].items()} == {"2": 5, "4": 2}
    assert info["per_steps"]["4"]["successes"] == sum(labels[5:])
    assert info["bytes"] == sum(p.stat().st_size for p in tiny.iterdir())
    assert info["image_sizes"] == ["8x8"]


def test_info_tables_and_show_grid(
    tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["data", "info", str(tiny)]) == 0
    assert "success rate" in capsys.readouterr().out
    out = tmp_path / "grid.png"
    assert main(["data", "show", str(tiny), "--out", str(out), "--attempts", "3"]) == 0
    with Image.open(out) as im:
        w, h = im.size
        assert im.mode == "RGB"
    main(["data", "show", str(tiny), "--out", str(out), "--attempts", "6"])
    with Image.open(out) as im:
        assert im.size[1] > h and im.size[0] > w  # more rows; T = 4 adds columns
