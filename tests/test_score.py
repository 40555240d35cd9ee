"""`handeye score`: any network's figures on any dataset, several networks in one call."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from handeye.cli import main
from handeye.data.shards import ShardWriter
from handeye.data.synthetic import make_records
from handeye.model import ModelConfig
from handeye.train import TrainConfig, train
from handeye.train.score import score, truth_references

pytestmark = pytest.mark.usefixtures("one_thread")

KEYS = {"auc", "auc_moving", "auc_final", "auc_moving_v_shuffled", "loss", "base_loss"}


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """A synthetic dataset (calibrated, T = 3), a pointer and a Fig. 3 network on it."""
    root = tmp_path_factory.mktemp("score")
    data = root / "data"
    with ShardWriter(data, {"synthetic": True}, records_per_shard=32) as w:
        for r in make_records(40, steps=3, size=32, robots=2):
            w.write(r)
    base = TrainConfig(
        model=ModelConfig(image_size=32, crop_size=32, filters=8, fc_units=8),
        epochs=1,
        batch_size=16,
        val_robots=[],
        val_objects=0.0,
    )
    pointer = base.model_copy(
        update={"model": base.model.model_copy(update={"architecture": "pointer", "patch_size": 8})}
    )
    fig3 = base.model_copy(
        update={"model": base.model.model_copy(update={"pool_strides": (2, 2, 2)})}
    )
    train(pointer, data, root / "pointer", progress=False)
    train(fig3, data, root / "fig3", progress=False)
    return data, root / "pointer", root / "fig3"


def test_score_counts_every_sample_and_reports_the_figures(
    trained: tuple[Path, Path, Path],
) -> None:
    data, pointer, _ = trained
    result = score(pointer, data)
    assert result["attempts"] == 40 and result["samples"] == 120 and result["moving_samples"] == 80
    assert result.keys() >= KEYS and "pixel_error" in result
    assert result["auc_final_truth_it"] == result["auc_final_truth_i0"] == 1.0  # test below
    assert all(0.0 <= result[k] <= 1.0 for k in KEYS if k.startswith("auc"))
    assert result["checkpoint"].endswith("best.pt")


def test_several_checkpoints_in_one_call_score_as_they_do_alone(
    trained: tuple[Path, Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    data, pointer, fig3 = trained
    argv = ["score", str(data), "--checkpoint", str(pointer), "--checkpoint", str(fig3), "--json"]
    assert main(argv) == 0
    both = json.loads(capsys.readouterr().out)  # stdout holds the JSON list alone
    assert [r["checkpoint"] for r in both] == [str(pointer / "best.pt"), str(fig3 / "best.pt")]
    assert "pixel_error" not in both[1]
    for alone, path in zip(both, (pointer, fig3), strict=True):
        assert main(["score", str(data), "--checkpoint", str(path), "--json"]) == 0
        assert json.loads(capsys.readouterr().out) == alone
    assert main(["score", str(data), "--checkpoint", str(pointer), "--checkpoint", str(fig3)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert any(line.split()[0] == "auc_moving" and len(line.split()) == 3 for line in table)


def test_the_truth_references_rank_by_the_objects_of_i0_and_of_i_t(tmp_path: Path) -> None:
    """Synthetic outcomes are a closing point within the blob's radius: its distance
    ranks them perfectly. A blob that the later images show elsewhere ranks them by I_0's
    alone; records without the truth give no reference."""
    records = make_records(40, steps=3, size=32)
    with ShardWriter(tmp_path / "still", {"synthetic": True}) as w:
        for r in records:
            w.write(r)
    assert truth_references(tmp_path / "still") == {
        "auc_final_truth_it": 1.0,
        "auc_final_truth_i0": 1.0,
    }
    with ShardWriter(tmp_path / "moved", {"synthetic": True}) as w:
        for r, other in zip(records, records[1:] + records[:1], strict=True):
            # from I_1 on, each blob lies where another attempt's blob lay
            frames = r.extra["truth"]["objects_at_image"]
            moved_to = other.extra["truth"]["objects_at_image"][0]
            r.extra["truth"]["objects_at_image"] = [frames[0]] + [moved_to] * (len(frames) - 1)
            w.write(r)
    moved = truth_references(tmp_path / "moved")
    assert moved["auc_final_truth_i0"] == 1.0 and moved["auc_final_truth_it"] < 0.8
    with ShardWriter(tmp_path / "real", {"synthetic": True}) as w:
        for r in records:
            r.extra.pop("truth")
            w.write(r)
    assert truth_references(tmp_path / "real") == {}
