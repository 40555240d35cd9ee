"""Training g(I_t, v_t): the trainer, its config, and the metrics it logs."""

from handeye.train.config import TRAIN_FORMAT_VERSION, TrainConfig
from handeye.train.trainer import (
    TrainError,
    TrainResult,
    attempts_by_order,
    fit,
    train,
    train_once,
    validation_metrics,
)

__all__ = [
    "TRAIN_FORMAT_VERSION",
    "TrainConfig",
    "TrainError",
    "TrainResult",
    "attempts_by_order",
    "fit",
    "train",
    "train_once",
    "validation_metrics",
]
