"""Typed configuration: pydantic models, YAML presets, strict keys.

Every config model derives from :class:`Config`, which rejects unknown keys and
validates on construction, so a typo in a preset is an error that names the field.
Presets live in ``configs/*.yaml`` at the repository root and inside the package.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

C = TypeVar("C", bound="Config")

CONFIG_FORMAT_VERSION = 1


class Config(BaseModel):
    """Base for every config: unknown keys are errors; instances are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    def to_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), indent=2, sort_keys=True)


class ConfigError(ValueError):
    """A config file or override that does not fit its schema."""


def load_config(cls: type[C], path: str | Path | None = None, **overrides: Any) -> C:
    """Build ``cls`` from an optional YAML file, then apply keyword overrides on top.

    Overrides use ``a.b.c`` dotted keys for nested fields, e.g.
    ``load_config(CellConfig, "configs/cpu.yaml", **{"camera.width": 128})``.
    """
    data: dict[str, Any] = {}
    where = "overrides"
    if path is not None:
        p = Path(path)
        where = str(p)
        if not p.is_file():
            raise ConfigError(f"{p}: config file not found")
        loaded = yaml.safe_load(p.read_text())
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            kind = type(loaded).__name__
            raise ConfigError(f"{p}: expected a mapping at the top level, got {kind}")
        data = loaded
    for key, value in overrides.items():
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    try:
        return cls.model_validate(data)
    except ValidationError as e:
        raise ConfigError(f"{where}: invalid {cls.__name__}:\n{e}") from None
