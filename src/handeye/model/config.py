"""The grasp network's typed config.

The recipes (:mod:`handeye.pipelines.recipes`) use three networks of two architectures
(``ModelConfig.architecture``; why ``cpu`` differs from the paper, each difference with
its measurement: docs/recipes.md):

``paper``
    Fig. 3 (:class:`handeye.model.network.GraspNet`, every layer of the paper's figure):
    512x512 stored images, 472x472 random crops (§3.1). The paper does not give the
    pooling strides; we read its pools as non-overlapping (stride = kernel: 3, 3, 2),
    which gives maps 472 -> conv1 236 -> pool1 79 -> pool2 27 -> pool3 14.

``cpu``
    The pointer network (:class:`handeye.model.pointer.PointerGraspNet`): 64x64 stored
    images seen whole (no crop), 32 filters, the projective forward model
    (``forward_model="projective"``), and the dense readout (``dense_readout``), which
    breaks the success head's ties at inference (``dense_tiebreak=0.5``).

``cpu-fig3`` (benchmarks/recipes/cpu-fig3.yaml, over the ``cpu`` recipe's training)
    Fig. 3 at the ``cpu`` size, what the pointer network replaced there: 64x64 stored
    images seen whole (``crop_size`` 64). Beside the size, the one change from ``paper``
    is the pooling strides, (2, 2, 2) instead of (3, 3, 2): with stride 3 a 64-pixel
    input would shrink to 32 -> 11 -> 4 -> 2, and the motor command would be added to a
    4x4 map, too coarse to localise the gripper against the objects. Stride 2 keeps the
    map where v_t joins at 8x8 (64 -> conv1 32 -> pool1 16 -> pool2 8 -> pool3 4), one
    cell per 8 input pixels, finer than the paper's one per 17.5 (27 cells over 472).

The side 64 was chosen on Fig. 3, when it was the ``cpu`` preset and cropped 64 of 72,
by measurement against 48 and 96 crops of the same attempts
(``benchmarks/diagnostics/resolution.py``; docs/notes/learning-history.md, "The cpu
preset's resolution"): 48 lost validation quality; 96 gained little over 64, within one
run's epoch-to-epoch swing, at a much higher training cost per image.

Every preset feeds the network dx, dy, dz divided by ``motion_scale`` (0.1 m): Fig. 3's
motor FC and the pointer network's forward model alike. The translation, which decides
where the gripper closes, then enters at the same O(1) scale as sin/cos of the yaw and as
the image features it is added to. The paper does not say how it scales v_t; in metres
(``motion_scale=1``) a move of a few centimetres changes the motor FC's output by a few
hundredths, and Adam's steps of about ``lr`` per weight take thousands of steps just to
bring it to the features' scale.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import Field, model_validator

from handeye.config import Config, ConfigError, config_over

#: how :class:`~handeye.model.predictor.GraspPredictor` runs a network (its docstring)
Inference = Literal["auto", "reference", "fp32", "bf16"]

IN_CHANNELS = 6  # I_0 and I_t, RGB each, concatenated along channels
MOTION_DIM = 5  # dx, dy, dz, sin(dyaw), cos(dyaw)
POOL_KERNELS = (3, 3, 2)  # pool1, pool2, pool3 of Fig. 3


#: the config keys that act at inference only: a trained network takes them unchanged
INFERENCE_OPTIONS = ("dense_tiebreak",)


#: switches removed after their experiments were measured, each with the stored value whose
#: behaviour remains (:func:`handeye.config.drop_retired`); git and docs/notes keep them
RETIRED_KEYS: dict[str, Any] = {"average_radius": 0, "head_activation": "relu"}


def conv1_out(size: int) -> int:
    """Side after the 6x6 stride-2 conv1 with padding 2 (halves an even side)."""
    return (size + 2 * 2 - 6) // 2 + 1


def pool_out(size: int, kernel: int, stride: int) -> int:
    """Side after a max-pool in ceil mode (``ceil((size - kernel) / stride) + 1``)."""
    return -(-(size - kernel) // stride) + 1


class ModelConfig(Config):
    """Sizes of g(I_t, v_t). ``image_size`` is what the dataset stores (square side),
    ``crop_size`` what the network sees (random crops in training, centre crops at
    inference). ``architecture``: ``fig3`` the paper's network
    (:class:`handeye.model.network.GraspNet`), ``pointer`` the data-efficient one of the
    ``cpu`` preset (:class:`handeye.model.pointer.PointerGraspNet`)."""

    architecture: Literal["fig3", "pointer"] = "fig3"
    image_size: int = Field(gt=0)
    crop_size: int = Field(gt=0)
    filters: int = Field(default=64, gt=0)  # conv channels and the motor FC's width
    fc_units: int = Field(default=64, gt=0)  # the two final fully connected layers
    pool_strides: tuple[int, int, int] = (3, 3, 2)
    #: metres per unit of dx, dy, dz at the motor FC's input (sin/cos of the yaw unscaled)
    motion_scale: float = Field(default=0.1, gt=0)
    #: pointer only: the side in pixels of the I_0 patch the success head reads
    patch_size: int = Field(default=24, gt=0)
    #: pointer only: the images the success head's patch is cut from: ``i0`` (the bin
    #: without the arm) or ``both`` (I_0 and I_t, 6 channels: I_t shows objects the arm
    #: has pushed since I_0)
    patch_images: Literal["i0", "both"] = "i0"
    #: pointer only: a linear readout of the patch features, trained on dense simulator
    #: targets (``TrainConfig.dense_points``); a training aid, used at inference only
    #: through ``dense_tiebreak``
    dense_readout: bool = False
    #: pointer only: the forward model of the gripper in the image. ``mlp``: v through an
    #: MLP, added to the image map, then convolutions and an FC to the pixel.
    #: ``projective``: the image map alone gives, through the same layers, the gripper's
    #: pixel q in I_t and a 3x3 matrix A, and the pixel of p_t + v is (q + A_xy v) /
    #: (1 + A_z v): a pinhole camera's image of the point v away from the gripper, so
    #: exact for any length of move once q and A are right (no calibration is input)
    forward_model: Literal["mlp", "projective"] = "mlp"
    #: pointer with the projective forward model only: the yaw the success head reads
    #: beside its patch. ``relative``: v's change of yaw alone, so the head cannot know
    #: which way the fingers will close (every attempt starts at a random yaw).
    #: ``gripper``: also the gripper's final yaw in the robot's frame as (cos 2y, sin 2y)
    #: (the fingers are alike under a half turn), the forward model's estimate of the
    #: gripper's yaw in I_t turned by v's change of yaw; the estimate is trained on the
    #: arm's yaw reading (``TrainConfig.yaw_weight``), a training label, never an input
    head_yaw: Literal["relative", "gripper"] = "relative"
    #: pointer with the projective forward model only: how it reads q, the gripper's pixel
    #: in I_t (the pixel of every short move, and the patch a close reads). ``fc``: from
    #: the same fully connected layer as A. ``heatmap``: the soft-argmax of a map over the
    #: trunk's 16x16 cells (one convolution on the joint map; the expected cell centre
    #: under its softmax), which keeps the map's translation equivariance and reads the
    #: gripper's place to a fraction of a cell
    gripper_pixel: Literal["fc", "heatmap"] = "fc"
    #: pointer with ``head_yaw: gripper`` only: how the success head's patch is cut.
    #: ``image``: an axis-aligned square of ``patch_size`` pixels of the image. ``gripper``:
    #: the table seen from the gripper at the end of v, a square ``2 * patch_extent``
    #: metres on a side centred on the grasp point, its first axis along the fingers'
    #: final yaw: the forward model's Jacobian there (from q and A, no calibration)
    #: undoes the camera's rotation, scale and slant, so that the head reads every
    #: grasp, on every robot, in the fingers' frame
    patch_frame: Literal["image", "gripper"] = "image"
    #: pointer with ``patch_frame: gripper``: half the side of the patch, metres on the table
    patch_extent: float = Field(default=0.1, gt=0)
    #: pointer with ``dense_readout`` only: the scores the servo and open loop rank
    #: commands by (``GraspPredictor.score``) are the success probability minus this
    #: times the dense readout (the predicted distance to the nearest object's centre,
    #: scaled to [0, 1]): of the commands the success head scores alike, the one nearest
    #: an object's centre wins; 0 leaves the head alone. The network's probability
    #: (validation, ``handeye score``) is the success head's alone
    dense_tiebreak: float = Field(default=0.0, ge=0.0)
    #: pointer only: what each image holds. ``rgb``, the paper's network's input; ``rgbd``,
    #: a named variant: every image with its depth image as a fourth channel (relative to
    #: the image's median depth, :func:`handeye.data.dataset.rgbd`), for the trunk and the
    #: success head's patch alike; it needs data that stores depths, and a robot that
    #: gives them at every image
    image_channels: Literal["rgb", "rgbd"] = "rgb"

    @property
    def channels(self) -> int:
        """Channels of each image: 3 (RGB) or 4 (RGB-D)."""
        return 4 if self.image_channels == "rgbd" else 3

    @model_validator(mode="after")
    def _check_sizes(self) -> ModelConfig:
        if self.crop_size > self.image_size:
            raise ValueError(
                f"crop_size ({self.crop_size}) must not exceed image_size ({self.image_size})"
            )
        if self.dense_tiebreak and not (self.architecture == "pointer" and self.dense_readout):
            raise ValueError("dense_tiebreak: needs a pointer model with dense_readout: true")
        if self.head_yaw == "gripper" and not (
            self.architecture == "pointer" and self.forward_model == "projective"
        ):
            raise ValueError(
                "head_yaw: gripper needs a pointer model with forward_model: projective"
            )
        if self.gripper_pixel == "heatmap" and not (
            self.architecture == "pointer" and self.forward_model == "projective"
        ):
            raise ValueError(
                "gripper_pixel: heatmap needs a pointer model with forward_model: projective"
            )
        if self.image_channels == "rgbd" and self.architecture != "pointer":
            raise ValueError("image_channels: rgbd needs a pointer model (architecture: pointer)")
        if self.patch_frame == "gripper" and self.head_yaw != "gripper":
            raise ValueError("patch_frame: gripper needs head_yaw: gripper (the fingers' yaw)")
        if self.architecture == "pointer":
            if self.crop_size % 16 or self.patch_size % 4 or self.patch_size > self.crop_size:
                raise ValueError(
                    f"pointer: crop_size must be a multiple of 16 and patch_size a multiple "
                    f"of 4 no larger than it, got {self.crop_size} and {self.patch_size}"
                )
            return self
        if any(s < 1 for s in self.pool_strides):
            raise ValueError(f"pool_strides must be >= 1, got {self.pool_strides}")
        sizes = self.map_sizes()
        if min(sizes.values()) < 1 or sizes["conv1"] < POOL_KERNELS[0]:
            raise ValueError(
                f"crop_size {self.crop_size} with pool_strides {self.pool_strides} leaves "
                f"no spatial map: {sizes}"
            )
        return self

    def map_sizes(self) -> dict[str, int]:
        """Spatial side of the feature map after each resolution change."""
        c1 = conv1_out(self.crop_size)
        p1 = pool_out(c1, POOL_KERNELS[0], self.pool_strides[0])
        p2 = pool_out(p1, POOL_KERNELS[1], self.pool_strides[1])
        p3 = pool_out(p2, POOL_KERNELS[2], self.pool_strides[2])
        return {"conv1": c1, "pool1": p1, "pool2": p2, "pool3": p3}

    @property
    def feature_shape(self) -> tuple[int, int, int]:
        """Shape ``(C, h, w)`` of the trunk's output (pool2), where v_t joins."""
        s = self.map_sizes()["pool2"]
        return (self.filters, s, s)


def with_inference_options(
    config: ModelConfig, changes: Mapping[str, Any], where: str
) -> ModelConfig:
    """``config`` with :data:`INFERENCE_OPTIONS` keys ``changes`` set (e.g.
    ``{"dense_tiebreak": 0}``); any other key is refused, since it changes the trained
    network's layers or function (a :class:`ConfigError` naming ``where``)."""
    other = sorted(set(changes) - set(INFERENCE_OPTIONS))
    if other:
        raise ConfigError(
            f"{where}: {other} would change the trained network's layers or function; "
            f"only the options that act at inference can be set here: {list(INFERENCE_OPTIONS)}"
        )
    return config_over(ModelConfig, config.model_dump(), None, changes, where=where)
