"""Inference wrapper around a trained network: what the servo controller, the evaluation
and the fleet's epsilon-greedy policy call.

Four inference paths, one architecture and one checkpoint format:

``reference``
    the network as trained, in eval mode: the definition the other paths are tested
    against (``tests/test_model.py``).
``fp32``
    an inference copy with batch norm folded into each convolution's weights
    (:func:`torch.nn.utils.fusion.fuse_conv_bn_eval`), fed channels-last images (oneDNN's
    faster layout; the feature maps follow): the same function, probabilities within
    1e-5 of the reference.
``bf16``
    as ``fp32`` with bfloat16 weights and activations (the convolutions accumulate in
    float32): probabilities within 0.01 of the reference (the tests' bound; the error
    grows with the logits' magnitude), faster than the reference on a CPU with AMX
    (BENCHMARKS.md, "Servo controller").
``auto`` (default)
    ``bf16`` where the device computes bfloat16 natively (a CPU with AVX512-BF16 or AMX,
    a CUDA device that supports it), ``fp32`` elsewhere (emulated bfloat16 is slower).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from pathlib import Path
from typing import Any, get_args

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from handeye.model.build import GraspModel, with_options
from handeye.model.checkpoint import load_checkpoint
from handeye.model.config import MOTION_DIM, Inference, ModelConfig
from handeye.model.images import center_crop, normalize, pair
from handeye.model.pointer import PointerFeatures

Features = torch.Tensor | PointerFeatures


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bfloat16 in hardware (so that it pays off)."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        return torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
    return False


def resolve_inference(inference: Inference, device: torch.device) -> Inference:
    """The path ``inference`` takes on ``device``: ``auto`` is ``bf16`` where the device
    computes bfloat16 natively, ``fp32`` elsewhere; the others are themselves."""
    if inference not in get_args(Inference):
        raise ValueError(f"inference must be one of {get_args(Inference)}, got {inference!r}")
    if inference == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return inference


def fold_batch_norm(model: GraspModel) -> GraspModel:
    """An eval-mode copy of ``model`` with every conv -> batch norm pair fused into one
    conv (the norm replaced by an identity); ``model`` itself is untouched."""
    folded = copy.deepcopy(model).eval()
    for block in folded.modules():
        if not isinstance(block, nn.Sequential):
            continue
        for i in range(len(block) - 1):
            conv, bn = block[i], block[i + 1]
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                block[i] = fuse_conv_bn_eval(conv, bn)
                block[i + 1] = nn.Identity()
    return folded


def with_options_version(version: str, options: Mapping[str, Any]) -> str:
    """A checkpoint's version with the inference options set on it: ``VERSION+k=v,...``."""
    shown = ",".join(f"{k}={v}" for k, v in sorted(options.items()))
    return f"{version}+{shown}" if shown else version


class GraspPredictor:
    """Scores candidate motor commands for one image pair: eval mode, no gradients,
    centre crop to the model's crop size, the training normalisation, the ``inference``
    path of the module docstring.

    The trunk's features of the last image pair are kept, so the servo's repeated calls
    on one observation (three CEM iterations, then g(I_t, close)) run the trunk once.
    """

    def __init__(
        self,
        model: GraspModel,
        version: str,
        device: str | torch.device = "cpu",
        inference: Inference = "auto",
    ) -> None:
        self.device = torch.device(device)
        try:
            self.inference: Inference = resolve_inference(inference, self.device)
        except ValueError as e:
            raise ValueError(f"GraspPredictor: {e}") from None
        self.model = model.to(self.device).eval()
        self.dtype = torch.bfloat16 if self.inference == "bf16" else torch.float32
        self.memory_format = (
            torch.preserve_format if self.inference == "reference" else torch.channels_last
        )
        self.net = (
            self.model
            if self.inference == "reference"
            else fold_batch_norm(self.model).to(self.dtype)
        )
        self._version = version
        self._last: tuple[np.ndarray, np.ndarray, Features] | None = None

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        device: str | torch.device = "cpu",
        inference: Inference = "auto",
        options: Mapping[str, Any] | None = None,
    ) -> GraspPredictor:
        """The network of checkpoint ``path``; ``options``: model config keys set at
        inference (:func:`~handeye.model.build.with_options`, e.g. ``dense_tiebreak``),
        recorded in the version."""
        ckpt = load_checkpoint(path)
        if not options:
            return cls(ckpt.model, ckpt.version, device, inference)
        model = with_options(ckpt.model, options, f"{path}: model options")
        return cls(model, with_options_version(ckpt.version, options), device, inference)

    @property
    def version(self) -> str:
        """Identifies the weights (run/checkpoint@step:hash); recorded with collected data."""
        return self._version

    @property
    def config(self) -> ModelConfig:
        return self.model.config

    @property
    def sees_depth(self) -> bool:
        """Whether the network takes RGB-D frames (``image_channels: rgbd``): its callers
        pass :func:`handeye.data.dataset.rgbd` frames, (H, W, 4), in place of images."""
        return self.config.image_channels == "rgbd"

    def _check_image(self, what: str, name: str, image: np.ndarray) -> None:
        s, c = self.config.image_size, self.config.channels
        if image.dtype != np.uint8 or image.shape != (s, s, c):
            kind = "RGB-D frame (image_channels: rgbd)" if c == 4 else "RGB image"
            raise ValueError(
                f"GraspPredictor.{what}: {name} must be a ({s}, {s}, {c}) uint8 {kind} (the "
                f"model's image_size), got {image.shape} {image.dtype}"
            )

    @torch.inference_mode()
    def score(self, i0: np.ndarray, it: np.ndarray, motions: np.ndarray) -> NDArray[np.float32]:
        """i0, it: (H, W, 3) uint8 ((H, W, 4) RGB-D frames where :attr:`sees_depth`);
        motions: (N, 5) encoded commands -> (N,) the scores in
        [0, 1] the servo and open loop rank commands by (the network's ``head``):
        the success probability, less the dense tie-break where the network has one
        (``dense_tiebreak``), which makes it a ranking, no longer a probability."""
        return self._sigmoid("score", i0, it, motions, ranked=True)

    @torch.inference_mode()
    def probability(
        self, i0: np.ndarray, it: np.ndarray, motions: np.ndarray
    ) -> NDArray[np.float32]:
        """As :meth:`score`, the success probability itself (N,): never tie-broken, what
        calibration and success rates compare with (equal to :meth:`score` without a
        tie-break)."""
        return self._sigmoid("probability", i0, it, motions, ranked=False)

    def _sigmoid(
        self, what: str, i0: np.ndarray, it: np.ndarray, motions: np.ndarray, ranked: bool
    ) -> NDArray[np.float32]:
        self._check_image(what, "i0", i0)
        self._check_image(what, "it", it)
        v = np.asarray(motions, dtype=np.float32)
        if v.ndim != 2 or v.shape[1] != MOTION_DIM or not np.all(np.isfinite(v)):
            raise ValueError(f"GraspPredictor.{what}: motions must be finite (N, 5), got {v.shape}")
        if v.shape[0] == 0:
            return np.zeros(0, dtype=np.float32)

        features = self.features(i0, it)
        head = self.net.head if ranked else self.net.success_logits
        logits = head(
            features,  # type: ignore[arg-type]  # each network takes its own trunk's
            torch.from_numpy(v)[None].to(self.device, self.dtype),
        )
        return torch.sigmoid(logits[0].float()).cpu().numpy()

    @torch.inference_mode()
    def features(self, i0: np.ndarray, it: np.ndarray) -> Features:
        """Trunk features of an image pair (reused for the same pair): ``(1, C, h, w)``,
        or the pointer network's pair of tensors."""
        last = self._last
        if last is not None and np.array_equal(last[0], i0) and np.array_equal(last[1], it):
            return last[2]

        def to_tensor(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1)[None]

        images = center_crop(pair(to_tensor(i0), to_tensor(it)), self.config.crop_size)
        x = normalize(images).to(self.device, self.dtype, memory_format=self.memory_format)
        feats = self.net.trunk(x)
        self._last = (i0.copy(), it.copy(), feats)
        return feats
