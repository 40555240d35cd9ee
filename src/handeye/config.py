"""Typed configuration: pydantic models, YAML presets, strict keys.

Every config model derives from :class:`Config`, which rejects unknown keys and
validates on construction, so a typo in a preset is an error that names the field.
Presets live in ``configs/*.yaml`` at the repository root and inside the package.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterable, Mapping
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


#: settings that change where work runs, never its results: a rerun may change them
WHERE_IT_RUNS = {"workers", "ray_address"}


def claim_directory(out: Path, what: str, record: Mapping[str, Any]) -> None:
    """Write ``record`` (format version, resolved config, inputs) to ``out/config.json``,
    or refuse when the file there records another run: a rerun into the same directory
    continues the same ``what`` (its finished parts are reused, so they must match).
    Creates ``out`` if needed."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "config.json"
    if path.is_file() and json.loads(path.read_text()) != json.loads(json.dumps(record)):
        raise ConfigError(
            f"{path}: {out} holds a {what} of another config or other inputs; use a new "
            "output directory (or the same settings to continue it)"
        )
    path.write_text(json.dumps(record, indent=2))


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings (dotted keys, YAML values) -> overrides for :func:`load_config`,
    e.g. ``["control.solver_iterations=10"]`` -> ``{"control.solver_iterations": 10}``."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {item!r}: expected KEY=VALUE, e.g. camera.width=128")
        out[key] = yaml.safe_load(value)
    return out


def merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``top`` over ``base``: nested mappings merged key by key, anything else replaced."""
    out = dict(base)
    for k, v in top.items():
        old = out.get(k)
        out[k] = merge(old, v) if isinstance(v, Mapping) and isinstance(old, Mapping) else v
    return out


def load_config(cls: type[C], path: str | Path | None = None, **overrides: Any) -> C:
    """Build ``cls`` from an optional YAML file, then apply keyword overrides on top.

    Overrides use ``a.b.c`` dotted keys for nested fields, e.g.
    ``load_config(CellConfig, "configs/cpu.yaml", **{"camera.width": 128})``.
    """
    return config_over(cls, {}, path, overrides)


def config_over(
    cls: type[C],
    base: Mapping[str, Any],
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> C:
    """:func:`load_config` over ``base`` (e.g. a preset's dump): the YAML file's keys on
    top of it (nested blocks merged), then the dotted overrides."""
    data: dict[str, Any] = copy.deepcopy(dict(base))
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
        data = merge(data, loaded)
    for key, value in (overrides or {}).items():
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    try:
        return cls.model_validate(data)
    except ValidationError as e:
        raise ConfigError(f"{where}: invalid {cls.__name__}:\n{e}") from None
