"""Checkpoints: a state_dict, the model config as JSON and a format version, never a
pickled object.

A checkpoint is one file written by ``torch.save`` holding a dict of tensors, numbers
and JSON strings only, read back with ``torch.load(weights_only=True)``. Training adds
its resumable state (optimizer, scheduler, RNG, counters) under ``train_state``, made of
the same kinds of values. Files are written to a temporary name and renamed, so a crash
never leaves half a checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError
from torch import Tensor

from handeye.config import ConfigError, drop_retired
from handeye.errors import HandeyeError
from handeye.model.build import GraspModel, build_model
from handeye.model.config import RETIRED_KEYS, ModelConfig

CHECKPOINT_FORMAT = "handeye.grasp-net"
CHECKPOINT_FORMAT_VERSION = 2  # 2: the motor input is scaled (ModelConfig.motion_scale)
SUPPORTED_CHECKPOINT_VERSIONS = (2,)


class CheckpointError(ValueError, HandeyeError):
    """A file that is not a readable checkpoint of the expected model."""


@dataclass
class Checkpoint:
    """A loaded checkpoint; ``model`` has its weights loaded and is in eval mode."""

    path: Path
    model: GraspModel
    config: ModelConfig
    step: int
    version: str
    train_config: dict[str, Any] | None = None
    train_state: dict[str, Any] = field(default_factory=dict)


def save_checkpoint(
    path: str | Path,
    model: GraspModel,
    *,
    step: int = 0,
    train_config: str | None = None,
    train_state: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``model`` (its state_dict and config) to ``path`` atomically.

    ``train_config`` is the trainer's resolved config as a JSON string; ``train_state``
    a mapping of tensors, numbers, strings and nested dicts/lists of those.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    payload: dict[str, Any] = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_FORMAT_VERSION,
        "model_config": model.config.to_json(),
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "step": int(step),
        "train_config": train_config or "",
        "train_state": dict(train_state or {}),
    }
    tmp = p.with_name(f".{p.name}.tmp-{os.getpid()}")
    torch.save(payload, tmp)
    os.replace(tmp, p)
    return p


def export_checkpoint(
    source: str | Path, dest: str | Path, record: Mapping[str, Any] | None = None
) -> Checkpoint:
    """Copy a checkpoint (file or run directory) to ``dest`` without its resumable
    training state: the weights, the model config, the step and the train config, a
    third of a training checkpoint's size (what the repository ships).

    Beside it, ``dest`` with the suffix ``.json``: ``record`` (e.g. how the model was
    made) with the source, the training history the source checkpoint kept, the new
    file's version string and SHA-256, so a shipped file can be checked against it."""
    src = resolve_checkpoint(source)
    ckpt = load_checkpoint(src)
    tc = json.dumps(ckpt.train_config) if ckpt.train_config is not None else None
    out = load_checkpoint(save_checkpoint(dest, ckpt.model, step=ckpt.step, train_config=tc))
    progress = json.loads(ckpt.train_state.get("progress", "{}"))
    info = {
        **dict(record or {}),
        "source": str(src),
        "source_version": ckpt.version,
        "step": ckpt.step,
        "best_metrics": progress.get("best_metrics"),
        "history": progress.get("history"),
        "version": out.version,
        "sha256": _file_hash(out.path),
    }
    out.path.with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
    return out


def _file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_checkpoint(
    path: str | Path, expected: ModelConfig | None = None, map_location: str = "cpu"
) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Raises :class:`CheckpointError` naming the file and what is wrong: not a file, not a
    checkpoint, another format version, an invalid or (against ``expected``) different
    model config, missing or unexpected weights.
    """
    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: checkpoint not found (expected a file from save_checkpoint)")
    try:
        with warnings.catch_warnings():
            # a foreign file whose first bytes look like another pickle protocol makes
            # torch warn before it fails; the error below says all there is to say
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            raw = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises several types for foreign or corrupt files
        # torch's own message suggests weights_only=False, which would run pickled code
        raise CheckpointError(
            f"{p}: not a readable checkpoint ({type(e).__name__}): expected a file written "
            "by handeye train or handeye export; this one is truncated, corrupt or another "
            "kind of file"
        ) from e
    if not isinstance(raw, dict) or raw.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{p}: not a {CHECKPOINT_FORMAT} checkpoint (no 'format' marker)")
    version = raw.get("format_version")
    if version not in SUPPORTED_CHECKPOINT_VERSIONS:
        raise CheckpointError(
            f"{p}: format_version {version!r}, this handeye reads {SUPPORTED_CHECKPOINT_VERSIONS}"
        )
    missing = [k for k in ("model_config", "model", "step") if k not in raw]
    if missing:
        raise CheckpointError(f"{p}: missing fields {missing}")
    try:
        stored = json.loads(raw["model_config"])
        if not isinstance(stored, dict):
            raise TypeError(f"expected a JSON object, got {type(stored).__name__}")
        config = ModelConfig.model_validate(drop_retired(stored, RETIRED_KEYS, "model_config"))
    except ConfigError as e:  # a removed setting with another value than the one kept
        raise CheckpointError(f"{p}: {e}") from None
    except (ValidationError, json.JSONDecodeError, TypeError) as e:
        raise CheckpointError(f"{p}: model_config is not a valid ModelConfig: {e}") from None
    if expected is not None and config != expected:
        a, b = config.model_dump(), expected.model_dump()
        diff = {k: (a[k], b[k]) for k in a if a[k] != b[k]}
        raise CheckpointError(
            f"{p}: model_config does not match the expected one; (checkpoint, expected): {diff}"
        )
    model = build_model(config)
    try:
        result = model.load_state_dict(raw["model"], strict=False)
    except RuntimeError as e:  # shape mismatches
        raise CheckpointError(f"{p}: weights do not fit the model config: {e}") from None
    if result.missing_keys or result.unexpected_keys:
        raise CheckpointError(
            f"{p}: weights do not fit the model config: missing {result.missing_keys[:5]}, "
            f"unexpected {result.unexpected_keys[:5]}"
        )
    model.eval()
    step = int(raw["step"])
    tc = raw.get("train_config") or None
    return Checkpoint(
        path=p,
        model=model,
        config=config,
        step=step,
        version=f"{p.parent.name}/{p.stem}@{step}:{_file_hash(p)[:12]}",
        train_config=json.loads(tc) if tc else None,
        train_state=dict(raw.get("train_state") or {}),
    )


def init_weights(path: str | Path, config: ModelConfig) -> dict[str, Tensor]:
    """The weights of checkpoint ``path`` for a new network of ``config`` (fine-tuning's
    ``--init``): the checkpoint's config may differ where the weights do not, e.g. in how
    the success head cuts its patch (``patch_frame``) or an inference option. A whole
    module that the checkpoint's network lacks (e.g. ``gripper_map`` of ``gripper_pixel:
    heatmap``) starts from its initialisation. Raises :class:`CheckpointError` naming
    the file and the configs' differences where any other weight is missing, or one is
    extra or of another shape."""
    ckpt = load_checkpoint(path)
    state, target = ckpt.model.state_dict(), build_model(config).state_dict()
    modules = {k.split(".")[0] for k in state}
    fresh = {k for k in target if k.split(".")[0] not in modules}
    fits = set(state) == set(target) - fresh and all(
        state[k].shape == target[k].shape for k in state
    )
    if not fits:
        a, b = ckpt.config.model_dump(), config.model_dump()
        diff = {k: (a[k], b[k]) for k in a if a[k] != b[k]}
        raise CheckpointError(
            f"{path}: its weights do not fit the model config (its model_config does not "
            f"match the expected one where the weights differ); (checkpoint, expected): {diff}"
        )
    return {k: state.get(k, v) for k, v in target.items()}


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint file, or a training run directory (its ``best.pt``), as a file path."""
    p = Path(path)
    file = p / "best.pt" if p.is_dir() else p
    if not file.is_file():
        raise CheckpointError(
            f"{path}: expected a checkpoint file or a training run directory with best.pt; "
            f"{file} not found"
        )
    return file
