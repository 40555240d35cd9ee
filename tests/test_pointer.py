"""The cpu preset's pointer network: shapes, batched scoring, teacher forcing, labels."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from handeye.data.dataset import final_pixel
from handeye.geometry import project
from handeye.model import MODEL_PRESETS, GraspPredictor, ModelConfig, PointerGraspNet, build_model
from handeye.model.pointer import patches

CPU = MODEL_PRESETS["cpu"]
SMALL = ModelConfig(architecture="pointer", image_size=36, crop_size=32, filters=8, patch_size=8)


def test_cpu_preset_is_the_pointer_network_with_its_shapes() -> None:
    model = build_model(CPU)
    assert isinstance(model, PointerGraspNet)
    x, v = torch.randn(3, 6, 64, 64), torch.randn(3, 5)
    fmap, i0 = model.trunk(x)
    assert fmap.shape == (3, 32, 16, 16) and torch.equal(i0, x[:, :3])
    assert model.locate((fmap, i0), v[:, None].expand(3, 7, 5)).shape == (3, 7, 2)
    assert model.head((fmap, i0), torch.randn(3, 7, 5)).shape == (3, 7)
    assert model(x, v).shape == (3,)
    logits, pixels = model(x, v, torch.full((3, 2), float("nan")))
    assert logits.shape == (3,) and pixels.shape == (3, 2)


def test_batched_scoring_equals_one_at_a_time() -> None:
    """CEM scores 64 commands in one head call; each must score as it would alone."""
    torch.manual_seed(0)
    model = build_model(SMALL).eval()
    x, v = torch.randn(1, 6, 32, 32), torch.randn(1, 16, 5)
    with torch.no_grad():
        batched = model.head(model.trunk(x), v)[0]
        alone = torch.stack([model(x, v[:, k]) for k in range(16)]).squeeze(1)
    torch.testing.assert_close(batched, alone, rtol=0, atol=1e-5)
    assert batched.std() > 0  # the commands are told apart


def test_predictor_scores_the_pointer_network_like_the_module() -> None:
    torch.manual_seed(1)
    model = build_model(SMALL).eval()
    pred = GraspPredictor(model, "m", inference="fp32")
    rng = np.random.default_rng(0)
    i0, it = rng.integers(0, 256, (2, 36, 36, 3), dtype=np.uint8)
    motions = rng.normal(0, [0.1, 0.1, 0.1, 0.7, 0.7], (64, 5)).astype(np.float32)
    x = torch.from_numpy(np.concatenate([i0, it], -1)[2:34, 2:34]).permute(2, 0, 1)[None]
    with torch.no_grad():
        want = torch.sigmoid(
            model.head(model.trunk(x.float() / 127.5 - 1), torch.tensor(motions)[None])
        )
    np.testing.assert_allclose(pred.score(i0, it, motions), want[0].numpy(), atol=1e-5)


def test_teacher_pixel_moves_the_patch_and_nan_keeps_the_prediction() -> None:
    torch.manual_seed(2)
    model = build_model(SMALL).eval()
    x, v = torch.randn(2, 6, 32, 32), torch.randn(2, 5)
    with torch.no_grad():
        plain = model(x, v)
        same, predicted = model(x, v, torch.full((2, 2), float("nan")))
        forced, _ = model(x, v, torch.tensor([[0.9, -0.9], [float("nan")] * 2]))
    torch.testing.assert_close(same, plain)
    assert not torch.isclose(forced[0], plain[0]) and torch.isclose(forced[1], plain[1])
    assert predicted.shape == (2, 2)


def test_patches_cut_the_square_around_a_centre() -> None:
    image = torch.arange(16 * 16, dtype=torch.float32).reshape(1, 1, 16, 16).expand(1, 3, 16, 16)
    # the centre of pixel (row 4, col 10) in [-1, 1]: (10.5 / 16 * 2 - 1, 4.5 / 16 * 2 - 1)
    out = patches(image.contiguous(), torch.tensor([[10.5 / 8 - 1, 4.5 / 8 - 1]]), 3)
    torch.testing.assert_close(out[0, 0], image[0, 0, 3:6, 9:12])


def test_pointer_config_checks_its_sizes() -> None:
    with pytest.raises(ValueError, match="multiple of 16"):
        ModelConfig(architecture="pointer", image_size=72, crop_size=60)
    with pytest.raises(ValueError, match="architecture must be 'pointer'"):
        PointerGraspNet(MODEL_PRESETS["cpu-fig3"])


def test_final_pixel_projects_with_the_recorded_calibration() -> None:
    view = np.eye(4)
    view[2, 3] = 1.0  # the camera 1 m behind the point along its optical axis
    k = np.array([[50.0, 0, 36], [0, 50.0, 36], [0, 0, 1]])
    extra = {"camera_T_base": view.tolist(), "intrinsics": k.tolist(), "image_size": [72, 72]}
    pose = np.array([0.1, -0.2, 0.0, 0.3])
    uv, _ = project(pose[None, :3], view, k)
    np.testing.assert_allclose(final_pixel(pose, extra), uv[0] / 72, rtol=1e-6)
    np.testing.assert_allclose(final_pixel(pose, extra) * 72, [41.0, 26.0], rtol=1e-6)
    assert np.isnan(final_pixel(pose, {})).all()
    view[2, 3] = -1.0  # behind the camera
    assert np.isnan(final_pixel(pose, extra | {"camera_T_base": view.tolist()})).all()
