"""Metrics against hand-computed values and scikit-learn."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sklearn.metrics import log_loss as sk_log_loss
from sklearn.metrics import roc_auc_score

from handeye.train.metrics import (
    accuracy,
    classification_metrics,
    expected_calibration_error,
    log_loss,
    roc_auc,
)

P = [0.1, 0.4, 0.35, 0.8, 0.9, 0.5]
Y = [0, 0, 1, 1, 1, 0]


def test_accuracy_by_hand() -> None:
    # predictions > 0.5: 0 0 0 1 1 0 -> correct: y y n y y y
    assert accuracy(P, Y) == pytest.approx(5 / 6)


def test_auc_by_hand_and_sklearn() -> None:
    # positives 0.35, 0.8, 0.9 vs negatives 0.1, 0.4, 0.5: 0.35 beats one, others beat all
    assert roc_auc(P, Y) == pytest.approx(7 / 9)
    assert roc_auc([0.5, 0.5, 0.2], [1, 0, 0]) == pytest.approx(0.75)  # tie counts half
    rng = np.random.default_rng(0)
    p, y = rng.random(200).round(2), rng.integers(0, 2, 200)  # with ties
    assert roc_auc(p, y) == pytest.approx(roc_auc_score(y, p))
    assert math.isnan(roc_auc([0.2, 0.3], [1, 1]))


def test_log_loss_matches_sklearn() -> None:
    assert log_loss(P, Y) == pytest.approx(sk_log_loss(Y, P))


def test_ece_by_hand() -> None:
    # bins of width 0.5: [0.1, 0.4, 0.35] -> conf 0.85/3, acc 1/3; [0.8, 0.9, 0.5] -> conf
    # 2.2/3, acc 2/3
    expected = 0.5 * abs(1 / 3 - 0.85 / 3) + 0.5 * abs(2 / 3 - 2.2 / 3)
    assert expected_calibration_error(P, Y, bins=2) == pytest.approx(expected)
    assert expected_calibration_error([1.0, 0.0], [1, 0], bins=10) == 0.0  # 1.0 in last bin
    assert expected_calibration_error([0.7] * 10, [1] * 7 + [0] * 3) == pytest.approx(0.0)


def test_bad_inputs_and_summary() -> None:
    with pytest.raises(ValueError, match="same length"):
        accuracy([0.1], [0, 1])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        accuracy([1.5], [1])
    with pytest.raises(ValueError, match="0 or 1"):
        accuracy([0.5], [2])
    m = classification_metrics(P, Y, bins=2)
    assert set(m) == {"loss", "accuracy", "auc", "ece", "positive_rate"}
    assert m["positive_rate"] == 0.5
    assert all(math.isnan(v) for v in classification_metrics([], []).values())
