"""``handeye data info``, ``handeye data show`` and ``handeye data resize``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from handeye.cli import main
from handeye.data.resize import resize_dataset
from handeye.data.shards import DatasetError, list_shards, read_records, shard_config, write_records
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


def test_resize_writes_every_frame_at_the_new_size_and_keeps_the_rest(
    tiny: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "small"
    assert main(["data", "resize", str(tiny), "--size", "4", "--out", str(out)]) == 0
    assert "wrote 3 shards at 4x4" in capsys.readouterr().out
    before, after = list(read_records(tiny)), list(read_records(out))
    assert [r.episode_id for r in after] == [r.episode_id for r in before]
    for a, b in zip(before, after, strict=True):
        assert {im.shape for im in b.images} == {(4, 4, 3)}
        assert {d.shape for d in b.depths} == {(4, 4)}
        # area averaging: each output pixel is the mean of its 2x2 block (rounded)
        block = a.images[1][:2, :2].reshape(-1, 3).astype(float).mean(0)
        np.testing.assert_allclose(b.images[1][0, 0], block, atol=1)
        assert b.depths[1][0, 0] in a.depths[1][:2, :2]  # nearest pixel, never a mean
        np.testing.assert_array_equal(b.poses, a.poses)
        assert (b.label, b.objects, b.variation) == (a.label, a.objects, a.variation)
    assert shard_config(list_shards(out)[0])["resized"]["size"] == 4
    # a rerun (after a crash, say) writes only what is missing
    list_shards(out)[1].unlink()
    assert len(resize_dataset(tiny, out, 4)) == 1
    assert len(list_shards(out)) == 3


def test_resize_refuses_bad_input(tiny: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="size"):
        resize_dataset(tiny, tmp_path / "x", 0)
    with pytest.raises(ValueError, match="source dataset"):
        resize_dataset(tiny, tiny, 4)
    with pytest.raises(DatasetError, match="not found"):
        resize_dataset(tmp_path / "missing", tmp_path / "x", 4)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no shards"):
        resize_dataset(tmp_path / "empty", tmp_path / "x", 4)
