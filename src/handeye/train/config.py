"""The trainer's typed config (each recipe's is ``loop.train``: :mod:`handeye.pipelines.recipes`).

Optimizer: Adam, learning rate 1e-3, decayed by ``lr_decay`` per epoch. The paper does
not name its optimizer. Adam at its standard rate trains this batch-normalised network
without per-preset tuning, and it copes with the very different scales of the image
features and the 5 motor values (metres next to sin/cos); the same rate works across
the 12%-100% data-size study, which trains on very different numbers of steps.

Validation is held out by robot *and* by object: an attempt goes to validation when it
comes from a validation robot or shows a validation object, so training never sees
either (the paper tests on novel objects; its robots differ in camera pose and wear).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import Field, model_validator

from handeye.config import config_over, drop_retired
from handeye.model.config import RETIRED_KEYS as RETIRED_MODEL_KEYS
from handeye.model.config import ModelConfig
from handeye.model.objective import Objective

TRAIN_FORMAT_VERSION = 1


class TrainConfig(Objective):
    """Everything that decides a training run (written as ``config.json`` beside it): the
    network's objective (the fields of :class:`~handeye.model.objective.Objective`), the
    optimizer, the data and the schedule."""

    name: str = "custom"  # the preset it came from, for messages and run records
    model: ModelConfig
    epochs: int = Field(default=10, ge=1)
    batch_size: int = Field(default=32, ge=1)
    lr: float = Field(default=1e-3, gt=0)
    lr_decay: float = Field(default=0.9, gt=0, le=1)  # multiplies lr after every epoch
    #: 0: off; else the weights validated and saved (``best.pt``, ``last.pt``'s model)
    #: are an exponential moving average of the training weights (and batch-norm
    #: statistics), updated every step with this decay; the training weights themselves
    #: go on unaveraged (``last.pt`` keeps them to resume from)
    ema_decay: float = Field(default=0.0, ge=0, lt=1)
    #: with ``ema_decay``, on a fit from scratch: after n updates the decay is
    #: min(ema_decay, (1 + n) / (10 + n)) (TensorFlow's ExponentialMovingAverage with
    #: num_updates), so that a run of few steps averages its own trained weights rather
    #: than keeping its untrained start; a fit from ``init``'s trained weights averages
    #: with them at ``ema_decay`` from the first step
    ema_warmup: bool = False
    seed: int = 0
    # validation split: None = the highest robot id when there are >= 2 robots
    val_robots: list[int] | None = None
    # object names, or a fraction of the distinct objects drawn with ``seed``; 0 = none
    val_objects: list[str] | float = 0.05
    num_workers: int = Field(default=0, ge=0)  # DataLoader worker processes
    # decode every image up front when the decoded dataset fits in this many MiB (0 =
    # never): streaming reads and decodes each sample's attempt on every read, a cost
    # beside each training step's; cached epochs decode nothing
    cache_mb: int = Field(default=1024, ge=0)
    amp: bool = True  # bfloat16 autocast; only ever used on CUDA
    checkpoint_every: int = Field(default=0, ge=0)  # steps between "last" saves; 0 = epochs
    log_every: int = Field(default=10, ge=1)  # steps between TensorBoard train scalars
    ece_bins: int = Field(default=10, ge=1)

    @model_validator(mode="after")
    def _dense(self) -> TrainConfig:
        if self.dense_points and not (
            self.model.architecture == "pointer" and self.model.dense_readout
        ):
            raise ValueError("dense_points: needs a pointer model with dense_readout: true")
        if self.dense_frame == "current" and self.model.patch_images != "both":
            raise ValueError(
                "dense_frame: current needs model.patch_images: both (a readout of I_0's "
                f"patch alone cannot see where the objects lie in I_t), got "
                f"{self.model.patch_images!r}"
            )
        return self


#: switches removed after their experiments were measured, each with the stored value whose
#: behaviour remains (:func:`handeye.config.drop_retired`); git and docs/notes keep them
RETIRED_KEYS: dict[str, Any] = {
    "positive_weight": 1.0,
    "final_step_repeat": 1,
    "forward_targets": 0,
    "weight_decay": 0.0,
}


def stored_config(data: Mapping[str, Any], where: str) -> TrainConfig:
    """A train config an earlier run recorded (a checkpoint's, a run's ``config.json``):
    its removed switches dropped where they held the behaviour that remains, any other
    value refused (a :class:`~handeye.config.ConfigError` naming ``where`` and the key)."""
    kept = drop_retired(data, {**RETIRED_KEYS, "model": RETIRED_MODEL_KEYS}, where)
    return config_over(TrainConfig, kept, where=where)
