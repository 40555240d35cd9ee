"""Pure metrics of predicted success probabilities against 0/1 labels.

Every function takes ``probs: (N,)`` in [0, 1] and ``labels: (N,)`` in {0, 1} (any
array-like) and returns a float. Undefined values (no samples, one class only for AUC)
are NaN rather than an exception, so an epoch on a degenerate split still logs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.stats import rankdata


def _inputs(probs: ArrayLike, labels: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    p = np.asarray(probs, dtype=np.float64).reshape(-1)
    y = np.asarray(labels, dtype=np.float64).reshape(-1)
    if p.shape != y.shape:
        raise ValueError(f"probs and labels: expected the same length, got {p.shape} and {y.shape}")
    if np.any((p < 0) | (p > 1)) or not np.all(np.isfinite(p)):
        raise ValueError("probs: expected finite values in [0, 1]")
    if np.any((y != 0) & (y != 1)):
        raise ValueError("labels: expected 0 or 1")
    return p, y


def log_loss(probs: ArrayLike, labels: ArrayLike, eps: float = 1e-7) -> float:
    """Mean binary cross-entropy, probabilities clipped to [eps, 1 - eps]."""
    p, y = _inputs(probs, labels)
    if p.size == 0:
        return float("nan")
    p = np.clip(p, eps, 1 - eps)
    return float(-np.mean(y * np.log(p) + (1 - y) * np.log(1 - p)))


def accuracy(probs: ArrayLike, labels: ArrayLike, threshold: float = 0.5) -> float:
    """Fraction of samples where ``probs > threshold`` equals the label."""
    p, y = _inputs(probs, labels)
    if p.size == 0:
        return float("nan")
    return float(np.mean((p > threshold) == (y == 1)))


def roc_auc(probs: ArrayLike, labels: ArrayLike) -> float:
    """Area under the ROC curve: the probability that a random success scores above a
    random failure (ties count half), from the Mann-Whitney U statistic."""
    p, y = _inputs(probs, labels)
    pos = int(y.sum())
    neg = y.size - pos
    if pos == 0 or neg == 0:
        return float("nan")
    ranks = rankdata(p)  # average ranks for ties
    u = ranks[y == 1].sum() - pos * (pos + 1) / 2
    return float(u / (pos * neg))


def expected_calibration_error(probs: ArrayLike, labels: ArrayLike, bins: int = 10) -> float:
    """ECE of p(success): ``sum_b n_b/N * |mean(label in b) - mean(prob in b)|`` over
    ``bins`` equal-width bins of the predicted probability (the last bin includes 1.0).

    Calibration of p itself (not of max(p, 1-p)) is what matters here: the servo compares
    p against the fixed thresholds 0.9 and 0.5.
    """
    if bins < 1:
        raise ValueError(f"bins: expected >= 1, got {bins}")
    p, y = _inputs(probs, labels)
    if p.size == 0:
        return float("nan")
    idx = np.minimum((p * bins).astype(np.int64), bins - 1)
    count = np.bincount(idx, minlength=bins)
    conf = np.bincount(idx, weights=p, minlength=bins)
    hits = np.bincount(idx, weights=y, minlength=bins)
    used = count > 0
    gap = np.abs(hits[used] - conf[used]) / count[used]
    return float(np.sum(count[used] / p.size * gap))


def classification_metrics(probs: ArrayLike, labels: ArrayLike, bins: int = 10) -> dict[str, float]:
    """loss, accuracy, auc, ece and the positive rate in one dict (what an epoch logs)."""
    p, y = _inputs(probs, labels)
    return {
        "loss": log_loss(p, y),
        "accuracy": accuracy(p, y),
        "auc": roc_auc(p, y),
        "ece": expected_calibration_error(p, y, bins),
        "positive_rate": float(y.mean()) if y.size else float("nan"),
    }
