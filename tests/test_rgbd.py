"""The RGB-D variant (``model.image_channels: rgbd``): the frame's encoding, the samples,
the network and the predictor, and the runner giving a depth-reading policy its frames."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import torch
from fakes import FakeRobot

from handeye.baselines.policies import HandEngineeredPolicy, OpenLoopPolicy
from handeye.data.dataset import DEPTH_STEP, GraspSamples, rgbd
from handeye.data.shards import ShardWriter
from handeye.data.synthetic import make_records
from handeye.geometry import FloatArray
from handeye.model import GraspPredictor, ModelConfig, PointerGraspNet, build_model
from handeye.model.checkpoint import load_checkpoint, save_checkpoint
from handeye.robot import Robot
from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.rollout.policy import Action, Decision, EpsilonGreedy, sees_depth
from handeye.servo.servo import ServoPolicy
from handeye.train import TrainConfig, train

RGBD = ModelConfig(
    architecture="pointer",
    image_size=32,
    crop_size=32,
    filters=8,
    patch_size=8,
    patch_images="both",
    image_channels="rgbd",
)


def test_the_fourth_channel_is_the_depth_about_the_images_median() -> None:
    rgb = np.zeros((2, 3, 3), np.uint8)
    depth = np.array([[1.0, 1.0, 1.0 + DEPTH_STEP], [1.0 - 3 * DEPTH_STEP, 9.0, 0.0]])
    out = rgbd(rgb, depth)
    assert out.shape == (2, 3, 4) and out.dtype == np.uint8
    assert np.array_equal(out[..., :3], rgb)
    # median of the five readings is 1.0; 9 m is clipped; no reading (0) is the median
    assert out[..., 3].tolist() == [[128, 128, 129], [125, 255, 128]]
    with pytest.raises(ValueError, match="does not match"):
        rgbd(rgb, depth[:, :2])


def _dataset(tmp_path: Path, n: int = 4) -> Path:
    with ShardWriter(tmp_path / "data", {"synthetic": True}) as w:
        for r in make_records(n, steps=2, size=32):
            w.write(r)
    return tmp_path / "data"


def test_samples_with_depth_carry_the_rgbd_frames(tmp_path: Path) -> None:
    data = _dataset(tmp_path)
    plain, deep = GraspSamples(data), GraspSamples(data, depth=True, cache=True)
    records = make_records(4, steps=2, size=32)
    for k in (0, 3):
        a, b = plain[k], deep[k]
        assert b.i0.shape == (4, 32, 32) and torch.equal(b.i0[:3], a.i0)
        record, t = records[k // 2], k % 2 + 1
        want = rgbd(record.images[t], record.depths[t])[..., 3]
        # the stored depth is rounded to 0.1 mm: a level of 2 mm may move by one
        assert (b.it[3].numpy().astype(int) - want.astype(int)).__abs__().max() <= 1


def test_the_rgbd_network_reads_four_channels_and_its_predictor_asks_for_them() -> None:
    torch.manual_seed(0)
    model = build_model(RGBD).eval()
    assert isinstance(model, PointerGraspNet)
    x, v = torch.randn(2, 8, 32, 32), torch.randn(2, 5)
    assert model.trunk(x).images.shape == (2, 8, 32, 32)  # both frames, 4 channels each
    changed = x.clone()
    changed[:, 7] += 1.0  # I_t's depth alone
    with torch.no_grad():
        assert not torch.allclose(model(x, v), model(changed, v))
    pred = GraspPredictor(model, "m", inference="fp32")
    assert pred.sees_depth and sees_depth(ServoPolicy(pred))
    assert sees_depth(OpenLoopPolicy(scorer=pred)) and not sees_depth(HandEngineeredPolicy())
    frame = np.zeros((32, 32, 4), np.uint8)
    assert pred.score(frame, frame, np.zeros((3, 5), np.float32)).shape == (3,)
    with pytest.raises(ValueError, match=r"\(32, 32, 4\) uint8 RGB-D frame"):
        pred.score(frame[..., :3], frame[..., :3], np.zeros((3, 5), np.float32))
    with pytest.raises(ValueError, match="pointer"):
        ModelConfig(image_size=32, crop_size=32, image_channels="rgbd")


def test_an_rgbd_network_trains_on_records_with_depths(tmp_path: Path) -> None:
    data = _dataset(tmp_path, n=8)
    config = TrainConfig(model=RGBD, batch_size=4, epochs=1, val_robots=[1])
    result = train(config, data, tmp_path / "run", progress=False)
    assert np.isfinite(result.metrics["loss"]) and result.step >= 1
    net = load_checkpoint(result.best).model
    assert net.config.image_channels == "rgbd"
    frames = np.zeros((2, 32, 32, 4), np.uint8)
    scores = GraspPredictor(net, "m").score(frames[0], frames[1], np.zeros((2, 5), np.float32))
    assert scores.shape == (2,) and np.all(np.isfinite(scores))


@dataclass
class Recorder:
    """A policy that keeps the frames it was given; reads depth when ``sees_depth``."""

    sees_depth: bool
    seen: list[tuple[int, int]] = field(default_factory=list)

    def act(
        self,
        robot: Robot,
        i0: np.ndarray,
        it: np.ndarray,
        step: int,
        rng: np.random.Generator,
    ) -> Action:
        self.seen.append((i0.shape[-1], it.shape[-1]))
        target: FloatArray = robot.pose()
        return Action(target, False, Decision(step, "move", target, target))


@pytest.mark.parametrize("depth", [False, True])
def test_the_runner_gives_a_depth_reading_policy_rgbd_frames(depth: bool) -> None:
    policy = Recorder(depth)
    wrapped = EpsilonGreedy(policy, epsilon=0.0)
    assert sees_depth(wrapped) is depth
    attempt = run_attempt(FakeRobot(), wrapped, np.random.default_rng(0), AttemptConfig(steps=3))
    channels = 4 if depth else 3
    assert policy.seen == [(channels, channels)] * 2
    assert all(image.shape[-1] == 3 for image in attempt.images)  # records keep RGB


@pytest.mark.parametrize("patch_images", ["i0", "both"])
def test_an_rgb_checkpoint_widens_to_rgbd_with_the_same_scores(
    tmp_path: Path, patch_images: str
) -> None:
    """``scripts/widen_network.py --depth``: the widened network scores every command on
    RGB-D frames as the original did on their RGB (the depth weights start at zero), and
    any depth then moves nothing; a network that already reads depth is refused."""
    script = Path(__file__).parents[1] / "scripts" / "widen_network.py"
    config = RGBD.model_copy(update={"image_channels": "rgb", "patch_images": patch_images})
    torch.manual_seed(0)
    original = save_checkpoint(tmp_path / "a.pt", build_model(config))
    out = tmp_path / "b.pt"
    subprocess.run([sys.executable, str(script), str(original), str(out), "--depth"], check=True)
    old, new = load_checkpoint(original).model.eval(), load_checkpoint(out).model.eval()
    assert new.config == config.model_copy(update={"image_channels": "rgbd"})
    rgb, v = torch.randn(2, 2, 3, 32, 32), torch.randn(2, 7, 5)
    depth = torch.randn(2, 2, 1, 32, 32)
    frames = torch.cat([rgb, depth], 2).reshape(2, 8, 32, 32)
    with torch.no_grad():
        want = old.head(old.trunk(rgb.reshape(2, 6, 32, 32)), v)
        torch.testing.assert_close(new.head(new.trunk(frames), v), want)
    refused = subprocess.run(
        [sys.executable, str(script), str(out), str(tmp_path / "c.pt"), "--depth"],
        capture_output=True,
        text=True,
    )
    assert refused.returncode == 2 and "already reads depth" in refused.stderr
