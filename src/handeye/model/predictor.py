"""Inference wrapper around a trained network: what the servo controller calls."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from handeye.model.checkpoint import load_checkpoint
from handeye.model.config import MOTION_DIM, ModelConfig
from handeye.model.network import GraspNet, center_crop, normalize, pair


class GraspPredictor:
    """Scores candidate motor commands for one image pair: eval mode, no gradients,
    centre crop to the model's crop size, the training normalisation.

    The trunk's features of the last image pair are kept, so the servo's repeated calls
    on one observation (three CEM iterations, then g(I_t, close)) run the trunk once.
    """

    def __init__(self, model: GraspNet, version: str, device: str | torch.device = "cpu") -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self._version = version
        self._last: tuple[np.ndarray, np.ndarray, torch.Tensor] | None = None

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, device: str | torch.device = "cpu"
    ) -> GraspPredictor:
        ckpt = load_checkpoint(path)
        return cls(ckpt.model, ckpt.version, device)

    @property
    def version(self) -> str:
        """Identifies the weights (run/checkpoint@step:hash); recorded with collected data."""
        return self._version

    @property
    def config(self) -> ModelConfig:
        return self.model.config

    def _check_image(self, name: str, image: np.ndarray) -> None:
        s = self.config.image_size
        if image.dtype != np.uint8 or image.shape != (s, s, 3):
            raise ValueError(
                f"GraspPredictor.score: {name} must be ({s}, {s}, 3) uint8 (the model's "
                f"image_size), got {image.shape} {image.dtype}"
            )

    @torch.inference_mode()
    def score(self, i0: np.ndarray, it: np.ndarray, motions: np.ndarray) -> NDArray[np.float32]:
        """i0, it: (H, W, 3) uint8; motions: (N, 5) encoded commands -> (N,) p(success)."""
        self._check_image("i0", i0)
        self._check_image("it", it)
        v = np.asarray(motions, dtype=np.float32)
        if v.ndim != 2 or v.shape[1] != MOTION_DIM or not np.all(np.isfinite(v)):
            raise ValueError(f"GraspPredictor.score: motions must be finite (N, 5), got {v.shape}")
        if v.shape[0] == 0:
            return np.zeros(0, dtype=np.float32)

        features = self.features(i0, it)
        logits = self.model.head(features, torch.from_numpy(v)[None].to(self.device))
        return torch.sigmoid(logits[0]).float().cpu().numpy()

    @torch.inference_mode()
    def features(self, i0: np.ndarray, it: np.ndarray) -> torch.Tensor:
        """Trunk features ``(1, C, h, w)`` of an image pair (reused for the same pair)."""
        last = self._last
        if last is not None and np.array_equal(last[0], i0) and np.array_equal(last[1], it):
            return last[2]

        def to_tensor(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1)[None]

        images = center_crop(pair(to_tensor(i0), to_tensor(it)), self.config.crop_size)
        feats = self.model.trunk(normalize(images).to(self.device))
        self._last = (i0.copy(), it.copy(), feats)
        return feats
