"""The grasp success networks g(I_t, v_t) (paper §3.1: Fig. 3; the cpu preset: a learned
pointer), their presets, checkpoints and the inference wrapper the servo uses."""

from handeye.model.build import GraspModel, build_model
from handeye.model.checkpoint import (
    CHECKPOINT_FORMAT_VERSION,
    Checkpoint,
    CheckpointError,
    export_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from handeye.model.config import MODEL_PRESETS, ModelConfig
from handeye.model.network import GraspNet, center_crop, normalize, pair, random_crop
from handeye.model.pointer import PointerGraspNet
from handeye.model.predictor import GraspPredictor

__all__ = [
    "CHECKPOINT_FORMAT_VERSION",
    "MODEL_PRESETS",
    "Checkpoint",
    "CheckpointError",
    "GraspModel",
    "GraspNet",
    "GraspPredictor",
    "ModelConfig",
    "PointerGraspNet",
    "build_model",
    "center_crop",
    "export_checkpoint",
    "load_checkpoint",
    "normalize",
    "pair",
    "random_crop",
    "save_checkpoint",
]
