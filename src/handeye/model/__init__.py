"""The grasp success networks g(I_t, v_t) (paper §3.1: Fig. 3; the cpu preset: a learned
pointer), their config, checkpoints and the inference wrapper the servo uses."""

from handeye.model.build import GraspModel, build_model
from handeye.model.checkpoint import (
    CHECKPOINT_FORMAT_VERSION,
    Checkpoint,
    CheckpointError,
    export_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from handeye.model.config import ModelConfig
from handeye.model.images import center_crop, normalize, pair, random_crop
from handeye.model.network import GraspNet
from handeye.model.objective import Batch, Loss, Objective, make_batch
from handeye.model.pointer import PointerGraspNet
from handeye.model.predictor import GraspPredictor

__all__ = [
    "CHECKPOINT_FORMAT_VERSION",
    "Batch",
    "Checkpoint",
    "CheckpointError",
    "GraspModel",
    "GraspNet",
    "GraspPredictor",
    "Loss",
    "ModelConfig",
    "Objective",
    "PointerGraspNet",
    "build_model",
    "center_crop",
    "export_checkpoint",
    "load_checkpoint",
    "make_batch",
    "normalize",
    "pair",
    "random_crop",
    "save_checkpoint",
]
