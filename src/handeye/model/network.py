"""The grasp success network g(I_t, v_t) of the paper's Fig. 3, split at the motor input.

``trunk`` (everything before v_t joins) depends only on the images, so the servo's CEM
scores N candidate commands with one trunk pass and one batched ``head`` call. Its
objective (:meth:`GraspNet.loss`) is the success cross-entropy alone.
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor, nn

from handeye.model.config import IN_CHANNELS, MOTION_DIM, POOL_KERNELS, ModelConfig
from handeye.model.objective import Batch, Loss, Objective, success_loss


def _conv(
    c_in: int, c_out: int, kernel: int, stride: int = 1, padding: int | None = None
) -> nn.Sequential:
    """Conv (no bias: batch norm has one) -> batch norm -> ReLU, size-preserving at stride 1."""
    pad = kernel // 2 if padding is None else padding
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=pad, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class GraspNet(nn.Module):
    """g(I_t, v_t): logits of p(success | I_0, I_t, v_t)."""

    #: whether the network learns where the gripper appears (its samples need the pixel
    #: labels of ``GraspSamples(pixels=True)``): Fig. 3 does not
    locates: ClassVar[bool] = False

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.architecture != "fig3":
            raise ValueError(f"GraspNet: architecture must be 'fig3', got {config}")
        self.config = config
        f = config.filters
        k1, k2, k3 = POOL_KERNELS
        s1, s2, s3 = config.pool_strides
        self.image_layers = nn.Sequential(
            _conv(IN_CHANNELS, f, 6, stride=2, padding=2),  # conv1
            nn.MaxPool2d(k1, s1, ceil_mode=True),  # pool1
            *[_conv(f, f, 5) for _ in range(6)],  # conv2..conv7
            nn.MaxPool2d(k2, s2, ceil_mode=True),  # pool2
        )
        self.motor = nn.Sequential(nn.Linear(MOTION_DIM, f), nn.ReLU(inplace=True))
        gain = torch.ones(MOTION_DIM)
        gain[:3] = 1.0 / config.motion_scale
        self.motion_gain: Tensor
        self.register_buffer("motion_gain", gain, persistent=False)  # from the config
        side = config.map_sizes()["pool3"]
        self.joint_layers = nn.Sequential(
            *[_conv(f, f, 3) for _ in range(6)],  # conv8..conv13
            nn.MaxPool2d(k3, s3, ceil_mode=True),  # pool3
            *[_conv(f, f, 3) for _ in range(3)],  # conv14..conv16
            nn.Flatten(),
            nn.Linear(f * side * side, config.fc_units),
            nn.ReLU(inplace=True),
            nn.Linear(config.fc_units, config.fc_units),
            nn.ReLU(inplace=True),
            nn.Linear(config.fc_units, 1),  # logit; the sigmoid is applied by the loss/score
        )
        for mod in self.modules():  # He init keeps activations O(1) through 16 convs
            if isinstance(mod, nn.Conv2d):
                nn.init.kaiming_normal_(mod.weight, nonlinearity="relu")

    def trunk(self, images: Tensor) -> Tensor:
        """images: (B, 6, crop, crop) float (see :func:`normalize`) -> (B, C, h, w)."""
        out: Tensor = self.image_layers(images)
        return out

    def head(self, features: Tensor, motions: Tensor) -> Tensor:
        """features: (B, C, h, w), motions: (B, N, 5) (encoded, metres) -> logits (B, N).

        The motor FC output (of the motions over ``config.motion_scale``) is tiled over
        the map and added pointwise (Fig. 3).
        """
        b, c, h, w = features.shape
        n = motions.shape[1]
        m = self.motor(motions * self.motion_gain)  # (B, N, C)
        joined = features.unsqueeze(1) + m[..., None, None]  # (B, N, C, h, w)
        logits: Tensor = self.joint_layers(joined.reshape(b * n, c, h, w))
        return logits.reshape(b, n)

    def success_logits(self, features: Tensor, motions: Tensor) -> Tensor:
        """The success probability's logits (B, N): :meth:`head`'s, which Fig. 3 ranks by."""
        return self.head(features, motions)

    def forward(self, images: Tensor, motions: Tensor) -> Tensor:
        """images: (B, 6, crop, crop) float, motions: (B, 5) -> logits (B,)."""
        return self.head(self.trunk(images), motions.unsqueeze(1)).squeeze(1)

    def loss(
        self, batch: Batch, objective: Objective, generator: torch.Generator | None = None
    ) -> Loss:
        """The success cross-entropy on ``batch``, all of Fig. 3's objective (nothing of
        ``objective`` applies to it; ``generator`` draws nothing)."""
        logits = self(batch.images, batch.motions)
        success = success_loss(logits, batch.labels)
        return Loss(success, success, logits)

    def estimate_errors(self, batch: Batch) -> dict[str, Tensor]:
        """Nothing: Fig. 3 estimates no pixel or yaw to score (validation's ``pixel_error``
        and ``yaw_error``)."""
        return {}
