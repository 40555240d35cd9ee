"""The grasp network: shapes, parameter counts, motor path, trunk/head split, checkpoints,
predictor."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from handeye.model import (
    CheckpointError,
    GraspNet,
    GraspPredictor,
    ModelConfig,
    center_crop,
    export_checkpoint,
    load_checkpoint,
    random_crop,
    save_checkpoint,
)
from handeye.model.predictor import Inference, fold_batch_norm, native_bf16
from handeye.pipelines.recipes import train_config

#: the networks of the recipes, and the cpu recipe's Fig. 3 variant (benchmarks/recipes/)
FIG3_YAML = Path(__file__).resolve().parents[1] / "benchmarks" / "recipes" / "cpu-fig3.yaml"
NETWORKS = {
    "cpu": train_config("cpu").model,
    "paper": train_config("paper").model,
    "cpu-fig3": train_config("cpu", FIG3_YAML).model,
}

TINY = ModelConfig(image_size=20, crop_size=16, filters=8, fc_units=8, pool_strides=(2, 2, 2))


def expected_params(filters: int, fc: int, pool3_side: int) -> int:
    """Count from the paper's layer list: conv weights (no bias) + BN scale/shift per conv,
    the motor FC, and the three final FCs."""
    convs = [(6, 6)] + [(5, filters)] * 6 + [(3, filters)] * 9  # (kernel, in-channels)
    n = sum(k * k * c_in * filters + 2 * filters for k, c_in in convs)
    n += 5 * filters + filters  # motor FC
    n += filters * pool3_side**2 * fc + fc + fc * fc + fc + fc + 1
    return n


@pytest.mark.parametrize(
    ("name", "pool3_side"),
    [("cpu-fig3", 4), ("paper", 14)],  # 64->32->16->8->4; 472->236->79->27->14 (ceil pools)
)
def test_presets_output_shape_and_parameter_count(name: str, pool3_side: int) -> None:
    config = NETWORKS[name]
    model = GraspNet(config)
    assert sum(p.numel() for p in model.parameters()) == expected_params(64, 64, pool3_side)
    assert sum(1 for m in model.modules() if isinstance(m, torch.nn.Conv2d)) == 16
    assert sum(1 for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)) == 16
    if name == "cpu-fig3":  # a full forward at paper size is too slow for a unit test
        out = model(torch.randn(2, 6, config.crop_size, config.crop_size), torch.randn(2, 5))
        assert out.shape == (2,)


def test_preset_sizes() -> None:
    assert (NETWORKS["paper"].image_size, NETWORKS["paper"].crop_size) == (512, 472)
    assert (NETWORKS["cpu"].image_size, NETWORKS["cpu"].crop_size) == (64, 64)
    assert NETWORKS["cpu-fig3"] == ModelConfig(image_size=64, crop_size=64, pool_strides=(2, 2, 2))


def test_trunk_output_matches_declared_feature_shape() -> None:
    model = GraspNet(NETWORKS["cpu-fig3"])
    feats = model.trunk(torch.randn(1, 6, 64, 64))
    assert feats.shape[1:] == NETWORKS["cpu-fig3"].feature_shape == (64, 8, 8)


def test_motor_path_is_live() -> None:
    torch.manual_seed(0)
    model = GraspNet(TINY).eval()
    images = torch.randn(1, 6, 16, 16).expand(2, -1, -1, -1)
    v = torch.tensor([[0.0, 0, 0, 0, 1], [0.1, -0.05, -0.2, 1, 0]])
    with torch.no_grad():
        out = model(images, v)
    assert abs(float(out[0] - out[1])) > 1e-4


def test_motion_scale_divides_the_translation_only() -> None:
    """A net with motion_scale 0.1 on v equals, weight for weight, one with scale 1 on
    v with dx, dy, dz in decimetres."""
    torch.manual_seed(2)
    tenth = GraspNet(TINY).eval()
    unit = GraspNet(TINY.model_copy(update={"motion_scale": 1.0})).eval()
    unit.load_state_dict(tenth.state_dict())
    images, v = torch.randn(2, 6, 16, 16), torch.randn(2, 5)
    in_dm = v * torch.tensor([10.0, 10.0, 10.0, 1.0, 1.0])
    with torch.no_grad():
        torch.testing.assert_close(tenth(images, v), unit(images, in_dm))
        assert not torch.allclose(tenth(images, v), unit(images, v))


def test_trunk_head_equals_forward_per_candidate() -> None:
    torch.manual_seed(1)
    model = GraspNet(TINY).eval()
    images = torch.randn(3, 6, 16, 16)
    v = torch.randn(3, 7, 5)
    with torch.no_grad():
        batched = model.head(model.trunk(images), v)
        one_by_one = torch.stack(
            [
                torch.stack([model(images[b : b + 1], v[b, n : n + 1])[0] for n in range(7)])
                for b in range(3)
            ]
        )
    assert batched.shape == (3, 7)
    torch.testing.assert_close(batched, one_by_one, rtol=1e-5, atol=1e-5)


def test_config_rejects_bad_sizes_and_unknown_keys() -> None:
    with pytest.raises(ValueError, match="crop_size"):
        ModelConfig(image_size=60, crop_size=64, pool_strides=(2, 2, 2))
    with pytest.raises(ValueError, match="no spatial map"):
        ModelConfig(image_size=8, crop_size=4)
    with pytest.raises(ValueError, match="extra"):
        ModelConfig.model_validate({"image_size": 20, "crop_size": 16, "filtres": 8})


def test_crops() -> None:
    x = torch.arange(2 * 1 * 6 * 6).reshape(2, 1, 6, 6)
    c = center_crop(x, 4)
    assert torch.equal(c, x[:, :, 1:5, 1:5])
    g = torch.Generator().manual_seed(0)
    r = random_crop(x, 4, g)
    assert r.shape == (2, 1, 4, 4)
    for b in range(2):  # each crop is a contiguous window of its own sample
        top, left = divmod(int(r[b, 0, 0, 0] - x[b, 0, 0, 0]), 6)
        assert torch.equal(r[b], x[b, :, top : top + 4, left : left + 4])
    with pytest.raises(ValueError, match="exceeds"):
        center_crop(x, 7)


def _trained_like(config: ModelConfig) -> GraspNet:
    """A model whose BN running stats differ from the defaults, so they are checked too."""
    torch.manual_seed(2)
    model = GraspNet(config).train()
    model(torch.randn(4, 6, config.crop_size, config.crop_size), torch.randn(4, 5))
    return model.eval()


def test_checkpoint_round_trip_is_bit_exact(tmp_path: Path) -> None:
    model = _trained_like(TINY)
    path = save_checkpoint(tmp_path / "run" / "best.pt", model, step=7, train_config='{"a": 1}')
    ckpt = load_checkpoint(path, expected=TINY)
    assert ckpt.step == 7 and ckpt.config == TINY and ckpt.train_config == {"a": 1}
    ref, got = model.state_dict(), ckpt.model.state_dict()
    assert ref.keys() == got.keys()
    for k in ref:
        assert torch.equal(ref[k], got[k]), k
    assert ckpt.version.startswith("run/best@7:")
    assert not list(path.parent.glob(".*tmp*"))


def test_export_keeps_the_weights_and_drops_the_training_state(tmp_path: Path) -> None:
    model = GraspNet(TINY)
    state = {"optimizer": {"big": torch.zeros(10_000)}}
    src = save_checkpoint(tmp_path / "run" / "best.pt", model, step=7, train_state=state)
    out = export_checkpoint(tmp_path / "run", tmp_path / "shipped.pt", {"made_by": "test"})
    assert out.step == 7 and out.train_state == {} and out.config == TINY
    record = json.loads((tmp_path / "shipped.json").read_text())
    assert record["made_by"] == "test" and record["version"] == out.version
    assert record["sha256"] == hashlib.sha256(out.path.read_bytes()).hexdigest()
    for k, v in model.state_dict().items():
        assert torch.equal(out.model.state_dict()[k], v)
    assert out.path.stat().st_size < src.stat().st_size


def test_bad_checkpoints_name_file_and_problem(tmp_path: Path) -> None:
    model = _trained_like(TINY)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"junk\.pt: not a readable"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"x": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="format"):
        load_checkpoint(tmp_path / "other.pt")

    good = save_checkpoint(tmp_path / "good.pt", model)
    raw = torch.load(good, weights_only=True)
    torch.save({**raw, "format_version": 99}, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match=r"future\.pt: format_version 99"):
        load_checkpoint(tmp_path / "future.pt")
    weights = dict(raw["model"])
    weights.pop(next(iter(weights)))
    torch.save({**raw, "model": weights}, tmp_path / "partial.pt")
    with pytest.raises(CheckpointError, match=r"partial\.pt: weights do not fit.*missing"):
        load_checkpoint(tmp_path / "partial.pt")
    with pytest.raises(CheckpointError, match=r"does not match.*filters"):
        load_checkpoint(good, expected=TINY.model_copy(update={"filters": 4}))
    # weights from another config under this config's name: shapes do not fit
    other = GraspNet(TINY.model_copy(update={"filters": 4}))
    torch.save({**raw, "model": other.state_dict()}, tmp_path / "mixed.pt")
    with pytest.raises(CheckpointError, match=r"mixed\.pt: weights do not fit"):
        load_checkpoint(tmp_path / "mixed.pt")


def test_a_removed_setting_loads_only_with_the_behaviour_that_remains(tmp_path: Path) -> None:
    """A checkpoint written before a switch was removed loads when it stored the value
    whose behaviour remains, and is refused, naming the key, when it stored another."""
    from handeye.model.config import RETIRED_KEYS

    good = save_checkpoint(tmp_path / "good.pt", _trained_like(TINY))
    raw = torch.load(good, weights_only=True)
    stored = json.loads(raw["model_config"])
    for key, kept in RETIRED_KEYS.items():
        torch.save({**raw, "model_config": json.dumps({**stored, key: kept})}, tmp_path / "old.pt")
        assert load_checkpoint(tmp_path / "old.pt").config == TINY
        other = json.dumps({**stored, key: f"not {kept}"})
        torch.save({**raw, "model_config": other}, tmp_path / "gone.pt")
        with pytest.raises(CheckpointError, match=rf"gone\.pt: model_config: {key}=.*removed"):
            load_checkpoint(tmp_path / "gone.pt")


# Largest |p - p_reference| each inference path may differ by (predictor.py's docstring).
TOLERANCE = {"reference": 1e-6, "fp32": 1e-5, "bf16": 1e-2}


@pytest.mark.parametrize("inference", sorted(TOLERANCE))
def test_predictor_scores_like_the_network(tmp_path: Path, inference: Inference) -> None:
    model = _trained_like(TINY)
    path = save_checkpoint(tmp_path / "r" / "last.pt", model, step=3)
    pred = GraspPredictor.from_checkpoint(path, inference=inference)
    assert pred.inference == inference
    rng = np.random.default_rng(0)
    i0 = rng.integers(0, 256, (20, 20, 3), dtype=np.uint8)
    it = rng.integers(0, 256, (20, 20, 3), dtype=np.uint8)
    motions = rng.normal(size=(5, 5)).astype(np.float32)
    p = pred.score(i0, it, motions)
    assert p.shape == (5,) and p.dtype == np.float32 and np.all((p > 0) & (p < 1))
    # same as the network on the centre crop with the training normalisation
    x = torch.cat([torch.from_numpy(i0), torch.from_numpy(it)], dim=2).permute(2, 0, 1)[None]
    x = x[:, :, 2:18, 2:18].float() / 127.5 - 1.0
    with torch.no_grad():
        ref = torch.sigmoid(model(x.expand(5, -1, -1, -1), torch.from_numpy(motions))).numpy()
    np.testing.assert_allclose(p, ref, rtol=0, atol=TOLERANCE[inference])
    assert pred.version == load_checkpoint(path).version
    # the trunk runs once per image pair; a new I_t runs it again
    calls = []
    trunk = pred.net.trunk
    pred.net.trunk = lambda x: calls.append(1) or trunk(x)  # type: ignore[method-assign]
    np.testing.assert_array_equal(pred.score(i0, it, motions), p)
    it2 = it.copy()
    it2[0, 0, 0] ^= 1
    pred.score(i0, it2, motions)
    assert len(calls) == 1
    assert pred.score(i0, it, np.zeros((0, 5), np.float32)).shape == (0,)
    with pytest.raises(ValueError, match=r"\(20, 20, 3\) uint8"):
        pred.score(i0[:16], it, motions)
    with pytest.raises(ValueError, match=r"\(N, 5\)"):
        pred.score(i0, it, motions[:, :4])


@pytest.mark.parametrize("inference", ["fp32", "bf16"])
def test_fast_paths_score_fig3_like_the_reference(inference: Inference) -> None:
    """The full-size network on a CEM-sized batch: what the servo runs, same weights."""
    model = _trained_like(NETWORKS["cpu-fig3"])
    with torch.no_grad():  # logits spread over a unit or so, as a trained network's
        model.joint_layers[-1].weight.mul_(20.0)
    reference = GraspPredictor(model, "m", inference="reference")
    fast = GraspPredictor(model, "m", inference=inference)
    rng = np.random.default_rng(1)
    s = model.config.image_size
    i0, it = rng.integers(0, 256, (2, s, s, 3), dtype=np.uint8)
    motions = rng.normal(0.0, [0.1, 0.1, 0.1, 0.7, 0.7], (64, 5)).astype(np.float32)
    want = reference.score(i0, it, motions)
    got = fast.score(i0, it, motions)
    np.testing.assert_allclose(got, want, rtol=0, atol=TOLERANCE[inference])
    assert np.ptp(want) > 5 * TOLERANCE[inference]  # the scores differ enough to matter
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())  # untouched


def test_fold_batch_norm_removes_every_norm_and_keeps_the_function() -> None:
    model = _trained_like(TINY)
    folded = fold_batch_norm(model)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    assert sum(isinstance(m, torch.nn.Conv2d) for m in folded.modules()) == 16
    x, v = torch.randn(3, 6, 16, 16), torch.randn(3, 5)
    with torch.no_grad():
        torch.testing.assert_close(folded(x, v), model(x, v), rtol=0, atol=1e-5)


def test_auto_inference_uses_bf16_only_where_native() -> None:
    pred = GraspPredictor(GraspNet(TINY), "m")
    assert pred.inference == ("bf16" if native_bf16(torch.device("cpu")) else "fp32")
    with pytest.raises(ValueError, match="inference must be one of"):
        GraspPredictor(GraspNet(TINY), "m", inference="fp16")  # type: ignore[arg-type]


def test_resolve_checkpoint_accepts_a_run_directory(tmp_path: Path) -> None:
    from handeye.model.checkpoint import resolve_checkpoint

    path = save_checkpoint(tmp_path / "run" / "best.pt", GraspNet(TINY))
    assert resolve_checkpoint(tmp_path / "run") == path == resolve_checkpoint(path)
    with pytest.raises(CheckpointError, match=r"best\.pt"):
        resolve_checkpoint(tmp_path)
