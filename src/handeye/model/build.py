"""One constructor for every grasp success network, chosen by its config."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from handeye.config import ConfigError, config_over
from handeye.model.config import ModelConfig
from handeye.model.network import GraspNet
from handeye.model.pointer import PointerGraspNet

GraspModel = GraspNet | PointerGraspNet


def build_model(config: ModelConfig) -> GraspModel:
    """The network ``config.architecture`` names, freshly initialised."""
    if config.architecture == "pointer":
        return PointerGraspNet(config)
    return GraspNet(config)


def with_options(model: GraspModel, changes: Mapping[str, Any], where: str) -> GraspModel:
    """A copy of trained ``model`` with config keys ``changes`` set and its weights kept:
    options that act at inference only, e.g. ``{"average_radius": 1}``. A change that
    alters the weights' shapes is refused (a :class:`ConfigError` naming ``where``)."""
    config = config_over(ModelConfig, model.config.model_dump(), None, changes, where=where)
    rebuilt = build_model(config)
    try:
        rebuilt.load_state_dict(model.state_dict())
    except RuntimeError:
        raise ConfigError(
            f"{where}: {dict(changes)} changes the network's layers, so its trained weights "
            "no longer fit; only options that act at inference can be set here (e.g. "
            "average_radius, dense_tiebreak)"
        ) from None
    return rebuilt
