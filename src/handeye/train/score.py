"""Any network's figures on any dataset: what it learned, and whether it reads v_t.

``auc_moving_v_shuffled`` scores the moving steps (t < T) again with their v_t permuted
among themselves: the images stay, the motions lose their link to them. A network that
tells where a motion leads loses AUC there; one that judges the scene alone does not.

Where the records carry the simulator's truth, two references for ``auc_final`` that no
network changes (:func:`truth_references`): ``auc_final_truth_it`` ranks the attempts by
how near the true closing point lay to an object's centre, with the objects as they lay
in the final step's image I_t (t = T, taken on the table before the close: the image
``auc_final`` scores), and ``auc_final_truth_i0`` with the objects as they lay in I_0. A
network that reads the scene of I_0 alone can reach the second, not the first: the gap
is what the arm's own moves changed.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch.utils.data import Dataset

from handeye.data.dataset import GraspSamples, Sample, Source
from handeye.data.shards import read_index, read_records
from handeye.data.truth import closing_distance
from handeye.model.checkpoint import load_checkpoint, resolve_checkpoint
from handeye.train.metrics import roc_auc
from handeye.train.trainer import validation_metrics


class ShuffledMotions(Dataset[Sample]):
    """``data`` with sample i's motion taken from sample ``order[i]`` (pixels dropped:
    they belong to the original motion)."""

    def __init__(self, data: GraspSamples, order: NDArray[np.int64]) -> None:
        self.data, self.order = data, order

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, i: int) -> Sample:
        sample = self.data[i]
        unknown = torch.full_like(sample.pixel, float("nan"))
        return sample._replace(v=self.data[int(self.order[i])].v, pixel=unknown)

    def final_step(self) -> NDArray[np.bool_]:
        return self.data.final_step()


def truth_references(data: Source) -> dict[str, float]:
    """``auc_final_truth_it`` and ``auc_final_truth_i0`` (module docstring) over the
    attempts whose records carry the truth; empty where none does, or where their
    outcomes are all alike."""
    labels: list[int] = []
    near: list[tuple[float, float]] = []
    for r in read_records(data, columns=()):
        last, first = (closing_distance(r.poses, r.extra, frame) for frame in (-1, 0))
        if last is not None and first is not None:
            labels.append(r.label)
            near.append((last, first))
    if len(set(labels)) < 2:
        return {}
    d = 1.0 / (1.0 + np.asarray(near))  # in (0, 1], nearer ranks higher
    return {
        "auc_final_truth_it": roc_auc(d[:, 0], labels),
        "auc_final_truth_i0": roc_auc(d[:, 1], labels),
    }


def score(
    checkpoint: str | Path,
    data: Source,
    *,
    batch_size: int = 256,
    seed: int = 0,
    cache_mb: int = 1024,
    device: str = "cpu",
) -> dict[str, Any]:
    """Figures of ``checkpoint`` (a file or a run directory) on every sample of ``data``:
    ``auc``, ``auc_moving``, ``auc_final``, ``auc_moving_v_shuffled``, ``loss``,
    ``base_loss`` (and ``pixel_error`` for a pointer network on calibrated data), plus
    the counts and, on data with the simulator's truth, :func:`truth_references`."""
    return score_many(
        [checkpoint], data, batch_size=batch_size, seed=seed, cache_mb=cache_mb, device=device
    )[0]


def score_many(
    checkpoints: Sequence[str | Path],
    data: Source,
    *,
    batch_size: int = 256,
    seed: int = 0,
    cache_mb: int = 1024,
    device: str = "cpu",
) -> list[dict[str, Any]]:
    """:func:`score` for several networks on the same samples, in one call: the dataset
    is read (and, where it fits in ``cache_mb``, decoded) once per image size, and every
    network sees the same v_t shuffle. The figures are of the success probability, which
    no inference option changes (``dense_tiebreak`` acts on the servo's ranking alone)."""
    index = read_index(data)
    frames = int(np.asarray(index.column("steps").to_numpy()).sum() + index.num_rows)
    dev = torch.device(device)
    # per image size and labels: the samples and one v_t shuffle of the moving steps
    loaded: dict[tuple[int, bool, int], tuple[GraspSamples, NDArray[np.int64], int]] = {}
    references = truth_references(data)
    results = []
    for checkpoint in checkpoints:
        path = resolve_checkpoint(checkpoint)
        model = load_checkpoint(path).model
        key = (model.config.image_size, model.locates, model.config.channels)
        if key not in loaded:
            size, locates, channels = key
            cache = frames * size * size * channels <= cache_mb * 2**20
            samples = GraspSamples(data, cache=cache, pixels=locates, depth=channels == 4)
            moving = np.flatnonzero(~samples.final_step())
            order = np.arange(len(samples))
            order[moving] = np.random.default_rng(seed).permutation(moving)
            loaded[key] = samples, order, len(moving)
        samples, order, n_moving = loaded[key]
        metrics = validation_metrics(model, samples, batch_size, dev)
        shuffled = validation_metrics(model, ShuffledMotions(samples, order), batch_size, dev)
        labels = samples.labels()
        results.append(
            {
                "checkpoint": str(path),
                "data": str(data),
                "attempts": index.num_rows,
                "samples": len(samples),
                "moving_samples": n_moving,
                "success_rate": float(index.column("label").to_numpy().mean()),
                "positive_rate": float(labels.mean()),
                **{k: metrics[k] for k in ("auc", "auc_moving", "auc_final", "loss", "base_loss")},
                "auc_moving_v_shuffled": shuffled["auc_moving"],
                **({"pixel_error": metrics["pixel_error"]} if "pixel_error" in metrics else {}),
                **references,
            }
        )
    return results
