"""What a grasp network trains on, and the objective each network owns.

A training step makes a :class:`Batch` of the data layer's samples (:func:`make_batch`),
asks the network for its :class:`Loss` (``net.loss(batch, objective, generator)``) and
minimises ``Loss.total``; the trainer knows no architecture.
:class:`~handeye.model.network.GraspNet` scores the success cross-entropy alone;
:class:`~handeye.model.pointer.PointerGraspNet` adds its forward model's and its dense
readout's losses, with teacher forcing, as :class:`Objective` sets them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from pydantic import Field
from torch import Tensor
from torch.nn.functional import binary_cross_entropy_with_logits

from handeye.config import Config
from handeye.data.dataset import DenseFrame, Sample
from handeye.model.images import crop_at, normalize, pair, random_offsets


@dataclass
class Batch:
    """A network's training or validation input. ``images`` (B, 6, crop, crop) float,
    normalised; ``motions`` (B, 5); ``labels`` (B,); the pointer networks' labels in the
    crop's [-1, 1] coordinates (x right, y down), NaN where unknown: ``pixels`` (B, 2),
    where p_T appears, ``dense_pixels`` (B, K, 2) and ``dense_targets`` (B, K), K >= 0;
    ``yaws`` (B,), the arm's yaw reading at I_t (radians, robot frame)."""

    images: Tensor
    motions: Tensor
    labels: Tensor
    pixels: Tensor
    dense_pixels: Tensor
    dense_targets: Tensor
    yaws: Tensor | None = None


def make_batch(
    samples: Sample, crop: int, device: torch.device, generator: torch.Generator | None
) -> Batch:
    """A DataLoader's batch of :class:`~handeye.data.dataset.Sample` -> the networks'
    input: random crops with ``generator`` (training), centre crops without (validation,
    as the predictor does), normalised, on ``device``; the pixel labels follow the crop."""
    images = pair(samples.i0, samples.it)
    b, _, h, w = images.shape
    if generator is not None:
        tops, lefts = random_offsets(b, h, w, crop, generator)
    else:  # the centre square, as center_crop takes it
        tops, lefts = [(h - crop) // 2] * b, [(w - crop) // 2] * b
    images = crop_at(images, tops, lefts, crop)
    corner = torch.tensor([lefts, tops], dtype=torch.float32).T  # (B, 2): x, y
    return Batch(
        normalize(images.to(device, non_blocking=True)),
        samples.v.to(device),
        samples.label.to(device),
        ((samples.pixel - corner) / crop * 2 - 1).to(device),
        ((samples.dense_pixels - corner[:, None]) / crop * 2 - 1).to(device),
        samples.dense_targets.to(device),
        samples.yaw.to(device),
    )


class Objective(Config):
    """A network's objective beside the success cross-entropy; each setting acts on the
    networks it names (the trainer's ``TrainConfig`` holds these at its top level)."""

    #: pointer networks: the weight of the forward model's loss (squared error of the
    #: predicted pixel of p_T, in crop coordinates [-1, 1]) beside the success loss
    pointer_weight: float = Field(default=1.0, ge=0)
    #: pointer networks: the fraction of training samples whose success head reads the
    #: patch at the true pixel of p_T instead of the predicted one (teacher forcing)
    pointer_teacher: float = Field(default=0.5, ge=0, le=1)
    #: pointer networks: the standard deviation in pixels, per axis, of Gaussian noise
    #: added to the true pixel a teacher-forced sample's success head reads, so that the
    #: head learns to score where the forward model may point, not only the exact pixel
    pointer_jitter: float = Field(default=0.0, ge=0)
    #: pointer networks with ``model.dense_readout``: K pixels of each I_0 whose patch's
    #: dense readout learns the distance from the table point under it to the nearest
    #: object (simulator ground truth, a training aid), and that loss's weight
    dense_points: int = Field(default=0, ge=0)
    dense_weight: float = Field(default=1.0, ge=0)
    #: which image's objects those distances measure: ``first``, I_0's (the readout reads
    #: I_0's patch); ``current``, the objects as each sample's I_t shows them, after the
    #: arm's own moves (needs ``model.patch_images: both``, whose patch shows I_t)
    dense_frame: DenseFrame = "first"
    #: the fraction of those K pixels drawn near an object rather than uniformly: at the
    #: centre of one of I_0's objects moved by Gaussian noise on the table
    #: (:data:`handeye.data.dataset.DENSE_NEAR_STD`), where the readout must tell 1 cm
    #: from 3 cm; uniform pixels mostly land beyond its range, on the empty table
    dense_near: float = Field(default=0.0, ge=0, le=1)
    #: pointer networks with ``model.head_yaw: gripper``: the weight of the squared error
    #: of the forward model's estimate of the gripper's yaw in I_t, as (cos 2y, sin 2y)
    yaw_weight: float = Field(default=1.0, ge=0)


class Loss(NamedTuple):
    """A network's loss on a batch: ``total``, what a step minimises; ``success``, its
    success cross-entropy (what the trainer reports); ``logits`` (B,) of success."""

    total: Tensor
    success: Tensor
    logits: Tensor


def success_loss(logits: Tensor, labels: Tensor) -> Tensor:
    """The success cross-entropy, in float32 whatever the logits' precision."""
    return binary_cross_entropy_with_logits(logits.float(), labels)


def masked_mean(err: Tensor, known: Tensor) -> Tensor:
    """The sum of ``err``'s squares where ``known`` (broadcast to it) over the number of
    known entries of ``known``: per known pixel row for a (B, 1) mask of (B, 2) errors."""
    return torch.where(known, err, 0.0).pow(2).sum() / known.sum().clamp(min=1)
