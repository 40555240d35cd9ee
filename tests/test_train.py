"""The trainer on tiny synthetic shards: learning, checkpoints, exact resume, refusals."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from torch.utils.data import Subset

from handeye.cli import main
from handeye.config import ConfigError
from handeye.data.dataset import GraspSamples
from handeye.data.shards import ShardWriter
from handeye.data.synthetic import make_records
from handeye.model import (
    CheckpointError,
    GraspNet,
    GraspPredictor,
    ModelConfig,
    PointerGraspNet,
    load_checkpoint,
    save_checkpoint,
)
from handeye.pipelines.recipes import train_config
from handeye.train import TrainConfig, TrainError, fit, train
from handeye.train.trainer import ResumableSampler

SIZE = 20
TINY = TrainConfig(
    name="tiny",
    model=ModelConfig(image_size=SIZE, crop_size=16, filters=8, fc_units=8, pool_strides=(2, 2, 2)),
    epochs=2,
    batch_size=16,
    lr=3e-3,
    val_robots=[2],
    val_objects=[],
)


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("shards")
    with ShardWriter(root, {"synthetic": True}, records_per_shard=16) as w:
        for r in make_records(30, steps=2, size=SIZE, robots=3):
            w.write(r)
    return root


def test_a_few_steps_lower_the_loss(data: Path, tmp_path: Path) -> None:
    samples = Subset(GraspSamples(data, cache=True), range(32))
    model = TINY.model.model_copy(update={"filters": 16, "fc_units": 32})
    config = TINY.model_copy(
        update={"model": model, "epochs": 15, "batch_size": 32, "lr": 1e-2, "lr_decay": 1.0}
    )
    result = fit(config, samples, None, tmp_path / "run", progress=False)
    losses = [h["train/loss"] for h in result.history]
    assert sum(losses[-3:]) / 3 < losses[0] - 0.05, losses


def test_training_writes_the_run(data: Path, tmp_path: Path) -> None:
    config = TINY.model_copy(update={"epochs": 3})
    result = train(config, data, tmp_path / "run", progress=False)
    assert len(result.history) == 3
    last = result.history[-1]
    assert {"val/loss", "val/accuracy", "val/auc", "val/ece", "val/auc_final"} <= set(last)
    assert "val/held_out_robots/auc" in last  # no novel object here is on robots 0, 1
    r = last["val/positive_rate"]  # the base-rate predictor's log loss
    assert last["val/base_loss"] == pytest.approx(-r * math.log(r) - (1 - r) * math.log1p(-r))
    assert result.best.is_file() and result.last.is_file() and result.epoch == 3
    run = json.loads((tmp_path / "run" / "config.json").read_text())
    assert run["format_version"] == 1 and run["config"]["model"]["crop_size"] == 16
    assert run["cached"] is True  # 30 tiny attempts fit the default cache_mb
    assert TrainConfig.model_validate(run["config"]) == config
    splits = json.loads((tmp_path / "run" / "splits.json").read_text())
    assert run["val_attempts"] == len(splits["val"]) == 10  # robot 2 of 0..2
    both = run["val_held_out_robots_attempts"] + run["val_novel_objects_attempts"]
    assert both == run["val_attempts"]
    assert not set(splits["train"]) & set(splits["val"])
    assert list((tmp_path / "run" / "tb").glob("events.*"))
    # the predictor loads what the trainer wrote
    pred = GraspPredictor.from_checkpoint(result.best)
    assert pred.version.startswith("run/best@")
    # `handeye export` ships it with a record of its data and training
    made = ["--command", "handeye train DATA --out run"]
    assert main(["export", str(tmp_path / "run"), "--out", str(tmp_path / "ship.pt"), *made]) == 0
    record = json.loads((tmp_path / "ship.json").read_text())
    assert record["commands"] == ["handeye train DATA --out run"]
    assert record["data"]["attempts"] == 30 and record["run"]["val_attempts"] == 10
    assert record["history"] == [json.loads(json.dumps(h)) for h in result.history]


def test_explicit_train_attempts_and_object_holdout(data: Path, tmp_path: Path) -> None:
    ids = [f"synthetic-0-{i:06d}" for i in range(12)]
    config = TINY.model_copy(
        update={"epochs": 1, "val_objects": ["synthetic/obj_0"], "cache_mb": 0}
    )
    train(config, data, tmp_path / "r", train_attempts=ids, progress=False)
    assert json.loads((tmp_path / "r" / "config.json").read_text())["cached"] is False
    splits = json.loads((tmp_path / "r" / "splits.json").read_text())
    assert set(splits["train"]) <= set(ids)
    assert all(int(a[-6:]) % 3 != 2 for a in splits["train"])  # robot 2 held out
    assert len(splits["train"]) < 8  # some of ids 0..11 show obj_0
    with pytest.raises(TrainError, match="not in the dataset"):
        train(config, data, tmp_path / "r2", train_attempts=["nope"], progress=False)


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path).model.state_dict()


@pytest.mark.parametrize(("ema_decay", "ema_warmup"), [(0.0, False), (0.9, False), (0.9, True)])
def test_resume_continues_exactly(
    data: Path, tmp_path: Path, ema_decay: float, ema_warmup: bool
) -> None:
    # 20 train attempts x 2 steps = 40 samples: 3 steps per epoch, so 5 steps cross an
    # epoch boundary (validation, lr decay) and stop mid-epoch
    config = TINY.model_copy(update={"ema_decay": ema_decay, "ema_warmup": ema_warmup})
    full = train(config, data, tmp_path / "full", max_steps=5, progress=False)
    part = train(config, data, tmp_path / "part", max_steps=4, progress=False)
    assert part.step == 4 and load_checkpoint(part.last).step == 4
    resumed = train(config, data, tmp_path / "part", resume=True, max_steps=5, progress=False)
    assert resumed.step == full.step == 5
    a, b = _weights(full.last), _weights(resumed.last)
    for k in a:
        assert torch.equal(a[k], b[k]), k

    def results(history: list[dict[str, float]]) -> list[dict[str, float]]:
        return [{k: v for k, v in row.items() if k != "seconds"} for row in history]

    assert results(resumed.history) == results(full.history)  # all but the wall time
    assert all(row["seconds"] > 0 for row in resumed.history)
    # the run goes on to the end of its epochs from there
    done = train(config, data, tmp_path / "part", resume=True, progress=False)
    assert done.epoch == 2 and done.step == 6


# the second update's decay: ema_decay, or with the warm-up min(0.9, (1 + 1) / (10 + 1))
@pytest.mark.parametrize(("ema_warmup", "decay"), [(False, 0.9), (True, 2 / 11)])
def test_the_saved_weights_are_the_moving_average(
    data: Path, tmp_path: Path, ema_warmup: bool, decay: float
) -> None:
    w1, w2 = (
        _weights(train(TINY, data, tmp_path / f"plain{n}", max_steps=n, progress=False).last)
        for n in (1, 2)
    )
    config = TINY.model_copy(update={"ema_decay": 0.9, "ema_warmup": ema_warmup})
    last = load_checkpoint(train(config, data, tmp_path / "ema", max_steps=2, progress=False).last)
    saved, trained = last.model.state_dict(), last.train_state["weights"]
    for k, v in w2.items():
        assert torch.equal(trained[k], v), k  # the training weights go on unaveraged
        if v.is_floating_point():  # the first step's weights, then the average moves
            torch.testing.assert_close(saved[k], decay * w1[k] + (1 - decay) * v)
    assert not torch.equal(saved["motor.0.weight"], w2["motor.0.weight"])


def test_a_fit_from_trained_weights_averages_without_the_warm_up(
    data: Path, tmp_path: Path
) -> None:
    start = train(TINY, data, tmp_path / "start", max_steps=1, progress=False).last
    a, b = (
        _weights(
            train(
                TINY.model_copy(update={"ema_decay": 0.9, "ema_warmup": warmup}),
                data,
                tmp_path / f"warmup-{warmup}",
                init=start,
                max_steps=2,
                progress=False,
            ).last
        )
        for warmup in (False, True)
    )
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_refusals(data: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"dataset is 20x20 but the network takes 64x64"):
        train(train_config("cpu"), data, tmp_path / "x", progress=False)
    with pytest.raises(TrainError, match="nothing to resume"):
        train(TINY, data, tmp_path / "empty", resume=True, progress=False)
    train(TINY, data, tmp_path / "run", max_steps=1, progress=False)
    with pytest.raises(TrainError, match="already holds a run"):
        train(TINY, data, tmp_path / "run", progress=False)
    with pytest.raises(TrainError, match=r"different config.*'lr'"):
        train(TINY.model_copy(update={"lr": 0.1}), data, tmp_path / "run", resume=True)
    weights_only = tmp_path / "bare" / "last.pt"
    save_checkpoint(weights_only, GraspNet(TINY.model), train_config=TINY.to_json())
    with pytest.raises(TrainError, match=r"last\.pt: train_state lacks"):
        train(TINY, data, tmp_path / "bare", resume=True, progress=False)
    with pytest.raises(ValueError, match="extra"):
        TrainConfig.model_validate({**TINY.model_dump(), "learning_rate": 1.0})


def test_a_config_recorded_before_a_switch_was_removed() -> None:
    """A run's recorded config (a checkpoint's, a shipped record's) reads with its removed
    keys dropped where they held the behaviour that remains; any other value is refused."""
    from handeye.model.config import RETIRED_KEYS as MODEL_KEYS
    from handeye.train.config import RETIRED_KEYS, stored_config

    old = {**TINY.model_dump(), **RETIRED_KEYS}
    old["model"] = {**old["model"], **MODEL_KEYS}
    assert stored_config(old, "run") == TINY
    for key in RETIRED_KEYS:
        with pytest.raises(ConfigError, match=rf"run: {key}=.*removed"):
            stored_config({**old, key: 7}, "run")
    with pytest.raises(ConfigError, match=r"run: model: average_radius=2 is a removed"):
        stored_config({**old, "model": {**old["model"], "average_radius": 2}}, "run")


#: train/loss, val/loss and val/pixel_error per epoch of the seeded runs below, as the
#: trainer gave them before each network owned its objective (commit fbd2307)
GOLDEN = {
    "pointer": [
        [0.7664032459259034, 0.7487450786152655, 7.7204437255859375],
        [0.7579813957214355, 0.7404460379636809, 7.452315330505371],
    ],
    "fig3": [[0.7047437310218811, 0.6986919053183309], [0.7026353120803833, 0.6947991909126005]],
}


def test_seeded_runs_keep_their_losses(data: Path, tmp_path: Path) -> None:
    """A change to a network's objective, its batch, its random draws or the data's order
    changes these; the tolerance is for float rounding on another CPU."""
    pointer = ModelConfig(
        architecture="pointer",
        image_size=SIZE,
        crop_size=16,
        filters=8,
        fc_units=8,
        patch_size=8,
        forward_model="projective",
        dense_readout=True,
        dense_tiebreak=0.5,
    )
    runs = {
        "pointer": TINY.model_copy(
            update={
                "model": pointer,
                "pointer_jitter": 1.5,
                "dense_points": 4,
                "ema_decay": 0.9,
                "ema_warmup": True,
            }
        ),
        "fig3": TINY,
    }
    for name, config in runs.items():
        history = train(config, data, tmp_path / name, progress=False).history
        keys = ["train/loss", "val/loss", "val/pixel_error"][: len(GOLDEN[name][0])]
        got = [h[k] for h in history for k in keys]
        assert got == pytest.approx([x for row in GOLDEN[name] for x in row], rel=1e-4), name
        assert name == "pointer" or "val/pixel_error" not in history[0]


def test_sampler_shards_and_skips() -> None:
    full = list(ResumableSampler(10, seed=3))
    assert sorted(full) == list(range(10))
    s = ResumableSampler(10, seed=3)
    s.set_epoch(0, skip=4)
    assert list(s) == full[4:] and len(s) == 6
    ranks = [list(ResumableSampler(10, 3, rank=r, world_size=3)) for r in range(3)]
    assert all(len(r) == 4 for r in ranks)
    assert set().union(*map(set, ranks)) == set(range(10))
    s.set_epoch(1)
    assert list(s) != full


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_training_on_gpu_with_amp(data: Path, tmp_path: Path) -> None:
    result = train(TINY, data, tmp_path / "gpu", device="cuda", progress=False)
    assert result.epoch == 2 and all(
        torch.isfinite(v).all() for v in _weights(result.last).values()
    )


def test_train_config_layers_preset_yaml_and_flags(tmp_path: Path) -> None:
    path = tmp_path / "t.yaml"
    path.write_text("model:\n  image_size: 96\n  crop_size: 96\nbatch_size: 8\n")
    config = train_config("cpu", path, epochs=3, lr=None)
    assert (config.model.image_size, config.model.crop_size) == (96, 96)
    assert config.model.forward_model == "projective"  # the rest of the preset's model block
    assert (config.batch_size, config.epochs, config.lr) == (8, 3, 1e-3)
    assert train_config("paper").model.crop_size == 472
    path.write_text("model:\n  crop: 88\n")
    with pytest.raises(ConfigError, match=r"t\.yaml: invalid TrainConfig(.|\n)*model\.crop"):
        train_config("cpu", path)
    with pytest.raises(ConfigError, match="unknown 'big'"):
        train_config("big")


def test_init_starts_a_new_run_from_a_checkpoints_weights(data: Path, tmp_path: Path) -> None:
    first = train(TINY.model_copy(update={"epochs": 1}), data, tmp_path / "a", progress=False)
    still = TINY.model_copy(update={"lr": 1e-12})  # one step that cannot move the weights
    second = train(still, data, tmp_path / "b", init=tmp_path / "a", max_steps=1, progress=False)
    fresh = train(still, data, tmp_path / "c", max_steps=1, progress=False)
    start = load_checkpoint(first.best).model.state_dict()
    for k, v in load_checkpoint(second.last).model.state_dict().items():
        if v.is_floating_point() and "running" not in k:  # batch-norm statistics do move
            torch.testing.assert_close(v, start[k], rtol=0, atol=1e-9)
    moved = load_checkpoint(fresh.last).model.state_dict()
    assert not torch.equal(moved["motor.0.weight"], start["motor.0.weight"])
    other = TINY.model_copy(update={"model": TINY.model.model_copy(update={"filters": 4})})
    with pytest.raises(CheckpointError, match="does not match"):
        train(other, data, tmp_path / "d", init=tmp_path / "a", max_steps=1, progress=False)


def test_the_pointer_network_learns_where_the_motion_ends(tmp_path: Path) -> None:
    """On synthetic attempts whose records carry a calibration, the forward model's pixel
    error falls well below a constant guess's, and resume stays exact for it too."""
    root = tmp_path / "data"
    with ShardWriter(root, {"synthetic": True}, records_per_shard=64) as w:
        for r in make_records(120, steps=3, size=32, robots=3):
            w.write(r)
    model = ModelConfig(
        architecture="pointer", image_size=32, crop_size=32, filters=8, fc_units=16, patch_size=8
    )
    config = TINY.model_copy(
        update={"model": model, "epochs": 8, "batch_size": 16, "lr": 3e-3, "lr_decay": 1.0}
    )
    result = train(config, root, tmp_path / "run", progress=False)
    errors = [h["val/pixel_error"] for h in result.history]
    # a constant guess at the centre is about 12 px off (uniform final poses)
    assert errors[-1] < 0.75 * errors[0] and errors[-1] < 7.0, errors
    assert isinstance(load_checkpoint(result.best).model, PointerGraspNet)
    part = train(config, root, tmp_path / "part", max_steps=7, progress=False)
    resumed = train(config, root, tmp_path / "part", resume=True, max_steps=9, progress=False)
    full = train(config, root, tmp_path / "full", max_steps=9, progress=False)
    assert part.step == 7 and resumed.step == full.step == 9
    for k, v in _weights(full.last).items():
        assert torch.equal(v, _weights(resumed.last)[k]), k
