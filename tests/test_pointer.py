"""The cpu preset's pointer network: shapes, batched scoring, teacher forcing, labels."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from handeye.data.dataset import DENSE_NEAR_STD, DENSE_RANGE, GraspSamples, final_pixel, motions
from handeye.data.shards import ShardWriter
from handeye.data.synthetic import WORKSPACE_HALF, make_records
from handeye.data.truth import true_poses
from handeye.geometry import pixels_to_plane, project
from handeye.model import GraspPredictor, ModelConfig, PointerGraspNet, build_model
from handeye.model.checkpoint import CheckpointError, init_weights, load_checkpoint, save_checkpoint
from handeye.model.images import normalize
from handeye.model.objective import Batch, Objective
from handeye.model.pointer import coordinates, patches, soft_argmax
from handeye.pipelines.recipes import train_config
from handeye.train import TrainConfig, train

CPU = train_config("cpu").model
SMALL = ModelConfig(architecture="pointer", image_size=36, crop_size=32, filters=8, patch_size=8)


def test_cpu_preset_is_the_pointer_network_with_its_shapes() -> None:
    model = build_model(CPU)
    assert isinstance(model, PointerGraspNet)
    x, v = torch.randn(3, 6, 64, 64), torch.randn(3, 5)
    features = model.trunk(x)
    assert features.map.shape == (3, 32, 16, 16) and torch.equal(features.images, x[:, :3])
    assert model.locate(features, v[:, None].expand(3, 7, 5)).shape == (3, 7, 2)
    assert model.head(features, torch.randn(3, 7, 5)).shape == (3, 7)
    assert model(x, v).shape == (3,)
    out = model(x, v, torch.full((3, 2), float("nan")))
    assert out.logits.shape == (3,) and out.pixels.shape == (3, 1, 2) and out.dense is None


def test_patches_from_both_images_carry_six_channels() -> None:
    x, v = torch.randn(2, 6, 32, 32), torch.randn(2, 5, 5)
    changed = x.clone()
    changed[:, 3:] += 1.0  # I_t alone changes
    pixels = torch.zeros(2, 5, 2)  # read at fixed pixels: only the patch can differ
    for images, follows in (("i0", False), ("both", True)):
        torch.manual_seed(0)
        model = build_model(SMALL.model_copy(update={"patch_images": images})).eval()
        features = model.trunk(x)
        assert features[1].shape == (2, 6 if follows else 3, 32, 32)
        assert model.head(features, v).shape == (2, 5)
        with torch.no_grad():
            before = model.score(features, v, pixels)
            after = model.score(model.trunk(changed), v, pixels)
        assert torch.allclose(before, after) is not follows, images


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


def _observation(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, torch.Tensor]:
    """I_0, I_t (36, 36, 3) uint8, ``n`` motions (n, 5), and the pair's centre 32-pixel
    crop (1, 6, 32, 32) uint8 as the predictor cuts it for ``SMALL``."""
    rng = np.random.default_rng(0)
    i0, it = rng.integers(0, 256, (2, 36, 36, 3), dtype=np.uint8)
    motions = rng.normal(0, [0.1, 0.1, 0.1, 0.7, 0.7], (n, 5)).astype(np.float32)
    x = torch.from_numpy(np.concatenate([i0, it], -1)[2:34, 2:34]).permute(2, 0, 1)[None]
    return i0, it, motions, x


def test_predictor_scores_the_pointer_network_like_the_module() -> None:
    torch.manual_seed(1)
    model = build_model(SMALL).eval()
    pred = GraspPredictor(model, "m", inference="fp32")
    i0, it, motions, x = _observation(64)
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
        same, predicted, _, _ = model(x, v, torch.full((2, 2), float("nan")))
        forced, _, _, _ = model(x, v, torch.tensor([[0.9, -0.9], [float("nan")] * 2]))
    torch.testing.assert_close(same, plain)
    assert not torch.isclose(forced[0], plain[0]) and torch.isclose(forced[1], plain[1])
    assert predicted.shape == (2, 1, 2)


def test_patches_cut_the_square_around_a_centre() -> None:
    image = torch.arange(16 * 16, dtype=torch.float32).reshape(1, 1, 16, 16).expand(1, 3, 16, 16)
    # the centre of pixel (row 4, col 10) in [-1, 1]: (10.5 / 16 * 2 - 1, 4.5 / 16 * 2 - 1)
    out = patches(image.contiguous(), torch.tensor([[[10.5 / 8 - 1, 4.5 / 8 - 1]]]), 3)
    torch.testing.assert_close(out[0, 0], image[0, 0, 3:6, 9:12])


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_patches_of_several_images_are_those_of_one_sampling_call_per_patch(
    dtype: torch.dtype,
) -> None:
    images = torch.randn(2, 3, 16, 16).to(dtype)
    centers = (torch.rand(2, 3, 2) * 2.4 - 1.2).to(dtype)  # some past the edges
    out = patches(images, centers, 5)
    # each patch sampled from its own copy of its image: the same numbers, bit for bit
    theta = torch.zeros(6, 2, 3, dtype=dtype)
    theta[:, 0, 0] = theta[:, 1, 1] = 5 / 16
    theta[:, :, 2] = centers.reshape(6, 2)
    grid = torch.nn.functional.affine_grid(theta, [6, 3, 5, 5], align_corners=False)
    one_by_one = torch.nn.functional.grid_sample(
        images.repeat_interleave(3, 0), grid, align_corners=False, padding_mode="border"
    )
    assert out.shape == (6, 3, 5, 5) and torch.equal(out, one_by_one)
    # pixel (row 4, col 10) of the second image, as the second patch of three
    at = torch.tensor([[[0.0, 0.0], [10.5 / 8 - 1, 4.5 / 8 - 1], [0.0, 0.0]]]).expand(2, 3, 2)
    torch.testing.assert_close(patches(images.float(), at, 3)[4], images[1, :, 3:6, 9:12].float())


@pytest.mark.parametrize("channels_last", [False, True])
def test_patches_at_inference_are_the_sampled_ones(channels_last: bool) -> None:
    """Without gradients the patches are cut from the image, not sampled pixel by pixel:
    the same values to float rounding, far past the edges too, in the input's layout; in
    bfloat16 within its rounding of the float32 patches (the sampler's own bfloat16 grid
    is coarser: its points land up to a tenth of a pixel off)."""
    images = torch.randn(2, 4, 20, 20)
    if channels_last:
        images = images.contiguous(memory_format=torch.channels_last)
    centers = torch.rand(2, 7, 2) * 6 - 3  # most within the image, some far past its edges
    centers[0, 0] = torch.tensor([-2.9, 2.9])
    sampled = patches(images, centers, 6)
    with torch.no_grad():
        cut = patches(images, centers, 6)
        cut_bf16 = patches(images.bfloat16(), centers.bfloat16().float(), 6)
    torch.testing.assert_close(cut, sampled, atol=1e-5, rtol=1e-5)
    assert cut.is_contiguous(memory_format=torch.channels_last) == channels_last
    with torch.enable_grad():
        exact = patches(images, centers.bfloat16().float(), 6)
    assert cut_bf16.dtype == torch.bfloat16
    torch.testing.assert_close(cut_bf16.float(), exact, atol=0.02, rtol=0.01)


def test_pointer_config_checks_its_sizes() -> None:
    with pytest.raises(ValueError, match="multiple of 16"):
        ModelConfig(architecture="pointer", image_size=72, crop_size=60)
    with pytest.raises(ValueError, match="architecture must be 'pointer'"):
        PointerGraspNet(ModelConfig(image_size=64, crop_size=64, pool_strides=(2, 2, 2)))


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


def test_pixels_to_plane_inverts_project_for_a_tilted_camera() -> None:
    a = np.deg2rad(35.0)  # looking down at the table from the side
    rot = np.array([[1.0, 0, 0], [0, -np.sin(a), -np.cos(a)], [0, np.cos(a), -np.sin(a)]])
    view = np.eye(4)
    view[:3, :3], view[:3, 3] = rot, -rot @ np.array([0.0, -0.6, 0.7])
    k = np.array([[60.0, 0, 36], [0, 60.0, 36], [0, 0, 1]])
    points = np.column_stack(
        [np.random.default_rng(0).uniform(-0.2, 0.2, (20, 2)), np.full(20, 0.05)]
    )
    uv, front = project(points, view, k)
    assert front.all()
    np.testing.assert_allclose(pixels_to_plane(uv, view, k, 0.05), points, atol=1e-9)
    above = pixels_to_plane([[36.0, -500.0]], view, k, 0.05)  # a ray up into the sky
    assert np.isnan(above).all()


def test_dense_targets_measure_the_distance_to_the_nearest_object(tmp_path: Path) -> None:
    with ShardWriter(tmp_path, {"synthetic": True}, records_per_shard=8) as w:
        for r in make_records(6, steps=3, size=32):
            w.write(r)
    samples = GraspSamples(tmp_path, pixels=True, dense=5, dense_margin=3)
    seen = []
    for i in range(0, len(samples), 3):
        item = samples[i]
        assert len(item) == 8
        pixels, targets = item[5].numpy(), item[6].numpy()
        assert pixels.shape == (5, 2) and targets.shape == (5,)
        assert ((pixels >= 3) & (pixels <= 29)).all()
        record = make_records(6, steps=3, size=32)[i // 3]
        xy = pixels / 32 * (2 * WORKSPACE_HALF) - WORKSPACE_HALF  # to_pixel's inverse
        want = np.minimum(np.linalg.norm(xy - record.extra["blob_xy"], axis=1), DENSE_RANGE)
        np.testing.assert_allclose(targets, want / DENSE_RANGE, atol=1e-5)
        np.testing.assert_array_equal(samples[i + 1][5], item[5])  # fixed per attempt
        seen.append(pixels)
    assert not np.allclose(seen[0], seen[1])  # and drawn anew for each attempt
    with pytest.raises(ValueError, match="pixels=True"):
        GraspSamples(tmp_path, dense=5)


def test_near_dense_targets_lie_near_the_objects(tmp_path: Path) -> None:
    """``dense_near``: that share of the pixels lies within a few DENSE_NEAR_STD of the
    object's centre (the rest as uniform as before), their targets still the distance."""
    with ShardWriter(tmp_path, {"synthetic": True}, records_per_shard=8) as w:
        for r in make_records(8, steps=1, size=32):
            w.write(r)
    records = make_records(8, steps=1, size=32)
    uniform = GraspSamples(tmp_path, pixels=True, dense=8, dense_margin=1)
    near = GraspSamples(tmp_path, pixels=True, dense=8, dense_margin=1, dense_near=0.5)
    close, spread = [], []
    for i, record in enumerate(records):
        pixels = near[i].dense_pixels.numpy()
        xy = pixels / 32 * (2 * WORKSPACE_HALF) - WORKSPACE_HALF
        d = np.linalg.norm(xy - record.extra["blob_xy"], axis=1)
        want = np.minimum(d, DENSE_RANGE) / DENSE_RANGE
        np.testing.assert_allclose(near[i].dense_targets.numpy(), want, atol=1e-5)
        close.extend(d[:4])
        spread.extend(d[4:])
        # the uniform pixels come from the same draws as without ``dense_near``
        np.testing.assert_array_equal(pixels[4:], uniform[i].dense_pixels.numpy()[4:])
    assert np.median(close) < 2 * DENSE_NEAR_STD < np.median(spread)


def test_current_dense_targets_follow_the_objects_of_each_i_t(tmp_path: Path) -> None:
    """With ``dense_frame="current"`` step t's targets measure the objects of I_t, at the
    pixels of step 1; with the default, every step's are I_0's; the current frame needs
    a patch that shows I_t."""
    records = make_records(2, steps=3, size=32)
    moved = np.array([0.1, -0.05])
    with ShardWriter(tmp_path, {"synthetic": True}, records_per_shard=8) as w:
        for r in records:  # the blob pushed by ``moved`` between I_1 and I_2
            frames = r.extra["truth"]["objects_at_image"]
            x, y, z = frames[0]["blob"]
            pushed = {"blob": [x + moved[0], y + moved[1], z]}
            r.extra["truth"]["objects_at_image"] = [*frames[:2], pushed, pushed]
            w.write(r)
    first = GraspSamples(tmp_path, pixels=True, dense=5, dense_margin=3)
    current = GraspSamples(tmp_path, pixels=True, dense=5, dense_margin=3, dense_frame="current")
    for a, record in enumerate(records):
        blob = np.asarray(record.extra["blob_xy"])
        for t, at in enumerate((blob, blob + moved, blob + moved)):
            i = 3 * a + t
            pixels = current[i].dense_pixels.numpy()
            np.testing.assert_array_equal(pixels, first[i].dense_pixels.numpy())
            xy = pixels / 32 * (2 * WORKSPACE_HALF) - WORKSPACE_HALF
            for samples, where in ((current, at), (first, blob)):
                want = np.minimum(np.linalg.norm(xy - where, axis=1), DENSE_RANGE) / DENSE_RANGE
                np.testing.assert_allclose(samples[i].dense_targets.numpy(), want, atol=1e-5)
    model = SMALL.model_copy(update={"dense_readout": True})
    with pytest.raises(ValueError, match="patch_images: both"):
        TrainConfig(model=model, dense_points=8, dense_frame="current")
    both = model.model_copy(update={"patch_images": "both"})
    assert TrainConfig(model=both, dense_points=8, dense_frame="current").dense_frame == "current"


def test_dense_targets_train_the_patch_readout(tmp_path: Path) -> None:
    """The readout of I_0's patches learns where the object is from the dense targets."""
    with ShardWriter(tmp_path / "data", {"synthetic": True}, records_per_shard=64) as w:
        for r in make_records(96, steps=2, size=32):
            w.write(r)
    model = SMALL.model_copy(update={"image_size": 32, "crop_size": 32, "dense_readout": True})
    config = TrainConfig(
        model=model,
        epochs=4,
        batch_size=16,
        lr=3e-3,
        lr_decay=1.0,
        val_robots=[],
        val_objects=0.0,
        dense_points=8,
    )
    result = train(config, tmp_path / "data", tmp_path / "run", progress=False)
    net = load_checkpoint(result.last).model
    assert isinstance(net, PointerGraspNet)
    samples = GraspSamples(tmp_path / "data", pixels=True, dense=8)
    items = [samples[i] for i in range(0, len(samples), 2)]
    i0 = normalize(torch.stack([torch.cat([it[0], it[1]]) for it in items]))[:, :3]
    pixels = torch.stack([it[5] for it in items]) / 32 * 2 - 1
    targets = torch.stack([it[6] for it in items])
    with torch.no_grad():
        err = (net.dense(i0, pixels) - targets).pow(2).mean()
    assert err < 0.6 * (targets - targets.mean()).pow(2).mean(), float(err)
    with pytest.raises(ValueError, match="dense_readout"):
        TrainConfig(model=SMALL, dense_points=8)


def _pinhole(model: PointerGraspNet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sets ``model``'s q and A (its first 11 frame outputs) to those of a camera 0.8 m
    off, tilted down, for a gripper at a fixed point; returns the camera's view, its
    intrinsics and the gripper's position in the robot's frame."""
    angle = 0.7
    rot = np.array(
        [[0.0, -1, 0], [-np.cos(angle), 0, -np.sin(angle)], [np.sin(angle), 0, -np.cos(angle)]]
    )
    view = np.eye(4)
    view[:3, :3], view[:3, 3] = rot, [0.02, 0.05, 0.8]
    k = np.array([[40.0, 0, 16], [0, 40, 16], [0, 0, 1]])
    gripper = np.array([0.05, -0.03, 0.1])
    m = np.array([[2 / 32, 0, -1], [0, 2 / 32, -1], [0, 0, 1]]) @ k
    c = rot @ gripper + view[:3, 3]
    qa = np.concatenate([(m @ c / c[2])[:2], (m @ rot / c[2] * SMALL.motion_scale).ravel()])
    last = model.locator[-1]
    assert isinstance(last, torch.nn.Linear)
    with torch.no_grad():
        last.weight.zero_()
        last.bias[:11] = torch.tensor(qa, dtype=torch.float32)
    return view, k, gripper


def test_projective_forward_model_is_a_pinhole_camera_of_the_move() -> None:
    """With q and A set to a camera's, the pixel of p_t + v is project()'s, however long v."""
    model = build_model(SMALL.model_copy(update={"forward_model": "projective"})).eval()
    assert isinstance(model, PointerGraspNet)
    view, k, gripper = _pinhole(model)
    moves = np.random.default_rng(0).uniform(-0.25, 0.25, (1, 9, 3))
    v = torch.zeros(1, 9, 5)
    v[..., :3], v[..., 4] = torch.tensor(moves, dtype=torch.float32), 1.0
    with torch.no_grad():
        got = model.locate(model.trunk(torch.randn(1, 6, 32, 32)), v)[0].numpy()
    uv, front = project(gripper + moves[0], view, k)
    assert front.all()
    np.testing.assert_allclose(got, uv / 16 - 1, atol=1e-4)


def test_pointer_jitter_moves_only_the_teacher_pixel_the_head_reads() -> None:
    """The loss's jitter: the teacher-forced pixels are the true ones plus noise of that
    standard deviation (in pixels); the forward model's loss still aims at the true ones."""
    seen: list[torch.Tensor] = []
    model = build_model(SMALL)
    plain_forward = model.forward

    def recording(*args: torch.Tensor) -> object:
        seen.append(args[2].clone())
        return plain_forward(*args)

    model.forward = recording  # type: ignore[method-assign]
    n = 1000
    truth = torch.rand(n, 2) - 0.5
    none = (torch.zeros(n, 0, 2), torch.zeros(n, 0))
    batch = Batch(torch.randn(n, 6, 32, 32), torch.randn(n, 5), torch.ones(n), truth, *none)
    gen = torch.Generator().manual_seed(0)
    pixel = 2 / SMALL.crop_size  # one pixel in the crop's [-1, 1] coordinates
    for jitter in (0.1 / pixel, 0.0):
        objective = Objective(pointer_teacher=1.0, pointer_jitter=jitter)
        model.loss(batch, objective, gen)
    jittered, exact = seen
    torch.testing.assert_close(exact, truth)
    assert abs(float((jittered - truth).std()) - 0.1) < 0.01
    assert abs(float((jittered - truth).mean())) < 0.01


def test_dense_tiebreak_prefers_the_nearest_object_among_tied_commands() -> None:
    with pytest.raises(ValueError, match="dense_tiebreak"):
        ModelConfig.model_validate(SMALL.model_dump() | {"dense_tiebreak": 0.01})
    config = SMALL.model_copy(update={"dense_readout": True, "dense_tiebreak": 0.01})
    torch.manual_seed(0)
    model = build_model(config).eval()
    x, v = torch.randn(1, 6, 32, 32), torch.randn(1, 16, 5)
    with torch.no_grad():
        model.success[0].bias.fill_(-1e3)  # every hidden unit off: the success head ties
        features = model.trunk(x)
        logits = model.head(features, v)[0]
        readout = model.dense(features[1], model.locate(features, v))[0]
    assert logits.std() > 0
    assert int(logits.argmax()) == int(readout.argmin())
    torch.testing.assert_close(
        torch.sigmoid(logits), torch.sigmoid(model.success[2].bias) - 0.01 * readout
    )
    with torch.no_grad():  # the probability (validation, handeye score) has no tie-break
        probability = model(x.expand(16, -1, -1, -1), v[0])
    torch.testing.assert_close(probability, model.success[2].bias.expand(16))


def test_the_tie_break_reads_each_patch_once_with_the_same_numbers() -> None:
    """The success head and the dense readout share one read of each patch: the ranking
    score is exactly what reading it twice gives, on the image and off it (where the
    success head reads the clamped patch, still partly on the image with patches half
    its size, and the readout the one past the edge)."""
    config = SMALL.model_copy(
        update={"dense_readout": True, "dense_tiebreak": 0.5, "patch_size": 16}
    )
    torch.manual_seed(4)
    model = build_model(config).eval()
    x, v = torch.randn(2, 6, 32, 32), torch.randn(2, 16, 5)
    locate = model.locate
    for scale in (1.0, 8.0):  # the pixels as predicted (on the image); some pushed off it
        model.locate = lambda f, m, k=scale: locate(f, m) * k  # type: ignore[method-assign]
        with torch.no_grad():
            features = model.trunk(x)
            pixels = model.locate(features, v)
            twice = torch.sigmoid(model.score(features, v, pixels)) - 0.5 * model.dense(
                features[1], pixels
            )
            expected = torch.logit(twice.clamp(1e-6, 1 - 1e-6))
            got = model.head(features, v)
        assert (pixels.abs().max() > 1.2) == (scale > 1)
        torch.testing.assert_close(got, expected, rtol=0, atol=0)


def test_the_predictor_keeps_the_ranking_score_apart_from_the_probability() -> None:
    """``score`` ranks by the tie-broken head; ``probability`` is the success head's
    probability, what the network's own forward (validation, calibration) gives."""
    config = SMALL.model_copy(update={"dense_readout": True, "dense_tiebreak": 0.5})
    torch.manual_seed(3)
    model = build_model(config).eval()
    pred = GraspPredictor(model, "m", inference="reference")
    i0, it, motions, x = _observation(8)
    with torch.no_grad():
        logits = model(normalize(x).expand(8, -1, -1, -1), torch.tensor(motions))
    np.testing.assert_allclose(pred.probability(i0, it, motions), torch.sigmoid(logits), atol=1e-6)
    assert not np.allclose(pred.score(i0, it, motions), pred.probability(i0, it, motions))
    untied = GraspPredictor(build_model(SMALL), "m", inference="reference")  # no tie-break
    np.testing.assert_array_equal(
        untied.score(i0, it, motions), untied.probability(i0, it, motions)
    )


def test_inference_options_are_set_on_a_trained_network(tmp_path: Path) -> None:
    """``GraspPredictor.from_checkpoint(options=...)``: the weights kept, the option set
    and recorded in the version; an option that reshapes the layers is refused."""
    from handeye.config import ConfigError
    from handeye.model.build import with_options
    from handeye.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    net = build_model(CPU)
    path = save_checkpoint(tmp_path / "cpu.pt", net)
    plain = GraspPredictor.from_checkpoint(path, inference="reference")
    untied = GraspPredictor.from_checkpoint(
        path, inference="reference", options={"dense_tiebreak": 0.0}
    )
    assert untied.config.dense_tiebreak == 0.0 and plain.config.dense_tiebreak == 0.5
    assert untied.version == f"{plain.version}+dense_tiebreak=0.0"
    kept = untied.model.state_dict()
    for name, weights in plain.model.state_dict().items():
        assert torch.equal(weights, kept[name]), name
    rng = np.random.default_rng(0)
    s = plain.config.image_size
    img = rng.integers(0, 255, (s, s, 3), dtype=np.uint8)
    moves = rng.normal(0, 0.05, (4, 5)).astype(np.float32)
    assert not np.allclose(plain.score(img, img, moves), untied.score(img, img, moves))
    with pytest.raises(ConfigError, match="layers"):
        with_options(net, {"filters": 16}, "test")
    with pytest.raises(ConfigError, match="motion_scale"):  # same shapes, another function
        with_options(net, {"motion_scale": 1.0}, "test")
    bare = build_model(CPU.model_copy(update={"dense_readout": False, "dense_tiebreak": 0.0}))
    with pytest.raises(ConfigError, match="dense_readout"):
        with_options(bare, {"dense_tiebreak": 0.5}, "test")


def test_pixels_come_from_the_true_poses_and_motions_from_the_readings(tmp_path: Path) -> None:
    """Where a record keeps the gripper's true poses (an arm with a kinematic error it
    cannot sense), the forward model's labels are where the camera saw the gripper."""
    records = make_records(2, steps=3, size=32)
    offset = np.array([0.02, -0.01, 0.0, 0.0])
    for r in records:
        r.extra["truth"] = {"gripper_at_image": (np.asarray(r.poses) + offset).tolist()}
    with ShardWriter(tmp_path, {"synthetic": True}, records_per_shard=8) as w:
        for r in records:
            w.write(r)
    samples = GraspSamples(tmp_path, pixels=True)
    for i in range(len(samples)):
        record, t = records[i // 3], i % 3 + 1
        poses = np.asarray(record.poses)
        item = samples[i]
        np.testing.assert_allclose(item[2].numpy(), motions(poses)[t - 1], atol=1e-6)
        want = final_pixel(poses[-1] + offset, record.extra) * 32
        np.testing.assert_allclose(item[4].numpy(), want, atol=1e-4)
        assert not np.allclose(want, final_pixel(poses[-1], record.extra) * 32, atol=0.1)
    with pytest.raises(ValueError, match="gripper_at_image"):
        true_poses(np.zeros((3, 4)), {"truth": {"gripper_at_image": [[0.0] * 4] * 2}})


def test_the_gripper_yaw_head_reads_the_final_yaw() -> None:
    """``head_yaw: gripper``: the head reads the change of yaw and the final yaw, the I_t
    estimate (or the teacher) turned by it, as (cos 2y, sin 2y); its estimate is trained
    on the arm's reading and scored in degrees; it needs the projective forward model."""
    with pytest.raises(ValueError, match="head_yaw"):
        ModelConfig.model_validate(SMALL.model_dump() | {"head_yaw": "gripper"})
    config = SMALL.model_copy(update={"forward_model": "projective", "head_yaw": "gripper"})
    torch.manual_seed(0)
    model = build_model(config)
    assert isinstance(model, PointerGraspNet)
    x = torch.randn(2, 6, 32, 32)
    dyaw = torch.tensor([[0.3, -1.0, 2.5], [0.0, 1.2, -2.0]])
    v = torch.zeros(2, 3, 5)
    v[..., 3], v[..., 4] = torch.sin(dyaw), torch.cos(dyaw)
    features = model.trunk(x)
    assert features.frame is not None and features.frame.shape == (2, 13)
    told = torch.tensor([0.7, float("nan")])
    got = model.yaw_inputs(features, v, told)
    assert got.shape == (2, 3, 4)
    torch.testing.assert_close(got[..., :2], v[..., 3:])
    final = told[0] + dyaw[0]
    torch.testing.assert_close(
        got[0, :, 2:], torch.stack([torch.cos(2 * final), torch.sin(2 * final)], -1)
    )
    guess = torch.atan2(features.frame[1, 12], features.frame[1, 11]) / 2  # the estimate
    final = guess + dyaw[1]
    torch.testing.assert_close(
        got[1, :, 2:], torch.stack([torch.cos(2 * final), torch.sin(2 * final)], -1)
    )
    assert model.head(features, v).shape == (2, 3)
    # the loss trains the estimate toward the arm's reading; the error is in degrees
    n = 4
    truth = torch.zeros(n, 2)
    none = (torch.zeros(n, 0, 2), torch.zeros(n, 0))
    labels = torch.ones(n)
    yaws = torch.tensor([0.1, 1.0, -1.4, 2.9])
    batch = Batch(torch.randn(n, 6, 32, 32), torch.randn(n, 5), labels, truth, *none, yaws)
    gen = torch.Generator().manual_seed(0)
    objective = Objective(yaw_weight=0.0)
    base = float(model.loss(batch, objective, gen).total.detach())
    gen = torch.Generator().manual_seed(0)
    weighted = float(model.loss(batch, Objective(yaw_weight=1.0), gen).total.detach())
    assert weighted > base
    errors = model.estimate_errors(batch)["yaw_error"]
    assert errors.shape == (n,) and ((errors >= 0) & (errors <= 90)).all()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(150):
        opt.zero_grad()
        model.loss(batch, Objective(yaw_weight=1.0, pointer_weight=0.0)).total.backward()
        opt.step()
    with torch.no_grad():
        trained = model.estimate_errors(batch)["yaw_error"]
    assert float(trained.mean()) < 5.0
    assert "yaw_error" not in build_model(SMALL).estimate_errors(batch)  # the relative head


GRIPPER_FRAME = SMALL.model_copy(
    update={
        "forward_model": "projective",
        "head_yaw": "gripper",
        "patch_frame": "gripper",
        "dense_readout": True,
        "dense_tiebreak": 0.5,
    }
)


def test_the_gripper_frame_patch_is_the_table_along_the_fingers() -> None:
    """``patch_frame: gripper``: a patch's axes are the image of ``patch_extent`` metres
    on the table along the fingers' final yaw and across it, at the motion's end, through
    the forward model alone (here a known camera's); it needs the gripper's yaw."""
    with pytest.raises(ValueError, match="patch_frame"):
        ModelConfig.model_validate(SMALL.model_dump() | {"patch_frame": "gripper"})
    model = build_model(GRIPPER_FRAME).eval()
    assert isinstance(model, PointerGraspNet)
    view, k, gripper = _pinhole(model)
    moves = np.array([[0.08, -0.05, -0.1], [-0.1, 0.12, -0.08], [0.0, 0.0, 0.0]])
    dyaw = np.array([0.4, -1.3, 2.0])
    v = torch.zeros(1, 3, 5)
    v[0, :, :3] = torch.tensor(moves, dtype=torch.float32)
    v[0, :, 3], v[0, :, 4] = torch.sin(torch.tensor(dyaw)), torch.cos(torch.tensor(dyaw))
    with torch.no_grad():
        features = model.trunk(torch.randn(1, 6, 32, 32))
        told = torch.tensor([0.3])
        axes = model.patch_axes(features, v, model.yaw_inputs(features, v, told))[0].numpy()
    extent, step = GRIPPER_FRAME.patch_extent, 1e-4
    for j, (move, yaw) in enumerate(zip(moves, 0.3 + dyaw, strict=True)):
        end = gripper + move
        along = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        across = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        at = project(end[None], view, k)[0][0]
        expected = (
            np.stack(
                [(project((end + step * d)[None], view, k)[0][0] - at) for d in (along, across)], 1
            )
            / 16
            / step
            * extent
        )  # pixels -> [-1, 1]
        # the fingers are alike under a half turn: the patch may be the other way round
        sign = np.sign(np.sum(axes[j] * expected))
        np.testing.assert_allclose(axes[j], sign * expected, rtol=1e-3, atol=1e-5)


def test_the_gripper_frame_patch_turns_with_the_fingers() -> None:
    """A quarter turn of the fingers turns the patch the head reads by a quarter turn;
    the head and the tie-break run on it, and training moves the forward model's q and A
    through the pixel loss alone (the patch's frame is detached)."""
    torch.manual_seed(0)
    model = build_model(GRIPPER_FRAME).eval()
    assert isinstance(model, PointerGraspNet)
    x = torch.randn(1, 6, 32, 32)
    dyaw = torch.tensor([0.5, 0.5 + math.pi / 2])
    v = torch.zeros(1, 2, 5)
    v[0, :, :3] = torch.tensor([0.03, -0.02, -0.05])
    v[..., 3], v[..., 4] = torch.sin(dyaw), torch.cos(dyaw)
    with torch.no_grad():
        features = model.trunk(x)
        pixels = model.locate(features, v)
        axes = model.patch_axes(features, v, model.yaw_inputs(features, v))
        assert axes is not None
        cut = patches(features.images, pixels, 8, axes)
        torch.testing.assert_close(cut[1], torch.rot90(cut[0], 1, (1, 2)), atol=1e-5, rtol=0)
        assert model.head(features, v).shape == (1, 2)
    n = 4
    dense = (torch.rand(n, 3, 2) * 2 - 1, torch.rand(n, 3))
    batch = Batch(
        torch.randn(n, 6, 32, 32),
        torch.randn(n, 5),
        torch.ones(n),
        torch.zeros(n, 2),
        *dense,
        torch.zeros(n),
    )
    model.train()
    model.loss(batch, Objective(), torch.Generator().manual_seed(0)).total.backward()
    assert (
        model.locator[-1].weight.grad is not None
        and model.patch_layers[0][0].weight.grad.abs().sum() > 0
    )


def test_init_takes_the_weights_of_another_patch_frame(tmp_path: Path) -> None:
    """``handeye train --init``: a checkpoint whose config differs where the weights do not
    (the patch's frame) gives its weights; one whose weights differ is refused, naming the
    file and the configs' differences."""
    image = GRIPPER_FRAME.model_copy(update={"patch_frame": "image"})
    torch.manual_seed(0)
    old = build_model(image)
    save_checkpoint(tmp_path / "old.pt", old)
    got = init_weights(tmp_path / "old.pt", GRIPPER_FRAME)
    assert got.keys() == old.state_dict().keys()
    assert all(torch.equal(got[k], v) for k, v in old.state_dict().items())
    wider = GRIPPER_FRAME.model_copy(update={"filters": 16})
    with pytest.raises(CheckpointError, match=r"old\.pt.*'filters': \(8, 16\)"):
        init_weights(tmp_path / "old.pt", wider)


def test_a_sample_carries_the_arms_yaw_at_i_t(tmp_path: Path) -> None:
    records = make_records(2, steps=3, size=32)
    with ShardWriter(tmp_path, {"synthetic": True}, records_per_shard=8) as w:
        for r in records:
            w.write(r)
    samples = GraspSamples(tmp_path)
    for a, record in enumerate(records):
        for t in range(3):
            assert float(samples[3 * a + t].yaw) == pytest.approx(record.poses[t][3], abs=1e-6)


def test_a_relative_yaw_checkpoint_widens_to_the_gripper_yaw_with_the_same_scores(
    tmp_path: Path,
) -> None:
    """``scripts/widen_network.py --gripper-yaw``: the widened network scores every command
    as the original did (the final yaw's weights start at zero) and estimates a yaw; it
    refuses a network without the projective forward model."""
    script = Path(__file__).parents[1] / "scripts" / "widen_network.py"
    config = SMALL.model_copy(update={"forward_model": "projective"})
    torch.manual_seed(0)
    original = save_checkpoint(tmp_path / "a.pt", build_model(config))
    out = tmp_path / "b.pt"
    run = [sys.executable, str(script), str(original), str(out), "--gripper-yaw"]
    subprocess.run(run, check=True)
    old, new = load_checkpoint(original).model.eval(), load_checkpoint(out).model.eval()
    assert isinstance(new, PointerGraspNet) and new.config.head_yaw == "gripper"
    x, v = torch.randn(2, 6, 32, 32), torch.randn(2, 7, 5)
    with torch.no_grad():
        torch.testing.assert_close(new.head(new.trunk(x), v), old.head(old.trunk(x), v))
        frame = new.trunk(x).frame
    assert frame is not None and frame.shape == (2, 13)
    mlp = save_checkpoint(tmp_path / "mlp.pt", build_model(SMALL))
    refused = subprocess.run(
        [sys.executable, str(script), str(mlp), str(tmp_path / "c.pt"), "--gripper-yaw"],
        capture_output=True,
        text=True,
    )
    assert refused.returncode == 2 and "projective" in refused.stderr


def test_soft_argmax_reads_the_cell_centre_and_between_cells() -> None:
    """A map peaked on one cell gives that cell's centre (the map's edges at +-1, as the
    patches read pixels); two equal peaks give their midpoint."""
    heat = torch.full((2, 1, 4, 8), -1e4)
    heat[0, 0, 1, 6] = 0.0  # row 1 of 4, column 6 of 8
    heat[1, 0, 3, 0] = heat[1, 0, 3, 1] = 0.0
    got = soft_argmax(heat)
    torch.testing.assert_close(got[0], torch.tensor([(2 * 6 + 1) / 8 - 1, (2 * 1 + 1) / 4 - 1]))
    torch.testing.assert_close(got[1], torch.tensor([(1 + 3) / 16 - 1, (2 * 3 + 1) / 4 - 1]))


def test_the_heatmap_gripper_pixel_moves_q_alone(tmp_path: Path) -> None:
    """``gripper_pixel: heatmap``: q (the pixel of no move, the patch a close reads) is the
    heatmap's soft-argmax, A stays the FC's; ``--init`` from a network without the heatmap
    keeps every weight it has and starts the heatmap fresh (not the other way round); the
    option needs the projective forward model."""
    projective = SMALL.model_copy(update={"forward_model": "projective"})
    heatmap = projective.model_copy(update={"gripper_pixel": "heatmap"})
    torch.manual_seed(0)
    fc = build_model(projective).eval()
    path = save_checkpoint(tmp_path / "fc.pt", fc)
    got = init_weights(path, heatmap)
    assert all(torch.equal(got[k], v) for k, v in fc.state_dict().items())
    assert sorted(set(got) - set(fc.state_dict())) == [
        "gripper_map.0.bias",
        "gripper_map.0.weight",
        "gripper_map.2.bias",
        "gripper_map.2.weight",
    ]
    heat = build_model(heatmap).eval()
    heat.load_state_dict(got)
    with pytest.raises(CheckpointError, match="gripper_pixel"):
        init_weights(save_checkpoint(tmp_path / "heat.pt", heat), projective)
    x = torch.randn(2, 6, 32, 32)
    v = torch.zeros(2, 3, 5)
    v[..., 4] = 1.0
    v[:, 1:, :3] = torch.randn(2, 2, 3) * 0.05
    with torch.no_grad():
        a, b = fc.trunk(x), heat.trunk(x)
        assert a.frame is not None and b.frame is not None
        torch.testing.assert_close(b.frame[:, 2:], a.frame[:, 2:])
        joined = torch.cat([b.map, coordinates(2, 8, 8, b.map)], 1)
        assert isinstance(heat, PointerGraspNet) and heat.gripper_map is not None
        q = soft_argmax(heat.gripper_map(joined))
        torch.testing.assert_close(heat.locate(b, v)[:, 0], q)  # no move: q itself
        assert not torch.allclose(q, a.frame[:, :2])
    with pytest.raises(ValueError, match="gripper_pixel: heatmap"):
        ModelConfig.model_validate(SMALL.model_dump() | {"gripper_pixel": "heatmap"})
