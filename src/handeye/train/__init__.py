"""Training g(I_t, v_t): the trainer, its config and presets, and the metrics it logs."""

from handeye.train.config import TRAIN_FORMAT_VERSION, TRAIN_PRESETS, TrainConfig, resolve_config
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
    "TRAIN_PRESETS",
    "TrainConfig",
    "TrainError",
    "TrainResult",
    "attempts_by_order",
    "fit",
    "resolve_config",
    "train",
    "train_once",
    "validation_metrics",
]
