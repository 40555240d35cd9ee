"""``benchmarks/diagnostics/pointer_oracle.py``: the last steps at the forward model's pixel
against the true one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from conftest import diagnostic

from handeye.data.dataset import GraspSamples
from handeye.data.shards import ShardWriter
from handeye.data.synthetic import make_records
from handeye.model import ModelConfig, PointerGraspNet, build_model

PROJECTIVE = ModelConfig(
    architecture="pointer",
    image_size=32,
    crop_size=32,
    filters=8,
    patch_size=8,
    forward_model="projective",
)


def test_final_step_scores_each_close_at_both_pixels(tmp_path: Path) -> None:
    records = make_records(12, steps=2, size=32)
    for k, r in enumerate(records):
        r.label = k % 2
    with ShardWriter(tmp_path, {"synthetic": True}) as w:
        for r in records:
            w.write(r)
    samples = GraspSamples(tmp_path, pixels=True, cache=True)
    torch.manual_seed(0)
    model = build_model(PROJECTIVE).eval()
    assert isinstance(model, PointerGraspNet)
    out = diagnostic("pointer_oracle").final_step(model, samples)
    assert out["samples"] == 12  # one last step per attempt
    for key in ("auc_final_predicted_pixel", "auc_final_true_pixel"):
        assert 0.0 <= out[key] <= 1.0
    # an untrained forward model points anywhere: its error is large, and the two differ
    assert out["pixel_error_median"] > 1.0 and np.isfinite(out["pixel_error_mean"])
    assert out["auc_final_predicted_pixel"] != out["auc_final_true_pixel"]
