"""Typed configuration: pydantic models, YAML presets, strict keys.

Every config model derives from :class:`Config`, which rejects unknown keys and
validates on construction, so a typo in a preset is an error that names the field.
The named presets are one table of composed recipes (``tiny``, ``cpu``, ``paper``:
:mod:`handeye.pipelines.recipes`), of which every command takes its part;
:func:`preset_config` builds any part the same way: the preset, a YAML file's keys on top
(nested blocks merged), then dotted overrides.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, TypeAlias, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from handeye.errors import HandeyeError

C = TypeVar("C", bound="Config")


class Config(BaseModel):
    """Base for every config: unknown keys are errors; instances are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    def to_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), indent=2, sort_keys=True)


class ConfigError(ValueError, HandeyeError):
    """A config file or override that does not fit its schema."""


#: the square image side of the ``cpu`` recipe's network (stored and seen whole) and the
#: default camera; the ``paper`` recipe's side (the paper's 512x512 crop of 640x512)
CPU_IMAGE_SIZE = 64
PAPER_IMAGE_SIZE = 512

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
    ``load_config(CellConfig, "cell.yaml", **{"camera.width": 128})``.
    """
    return config_over(cls, {}, path, overrides)


def config_over(
    cls: type[C],
    base: Mapping[str, Any],
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    where: str | None = None,
) -> C:
    """:func:`load_config` over ``base`` (e.g. a preset's dump): the YAML file's keys on
    top of it (nested blocks merged), then the dotted overrides. Errors name the file, or
    ``where`` without one."""
    data: dict[str, Any] = copy.deepcopy(dict(base))
    where = f"{where}: " if where else ""
    if path is not None:
        p = Path(path)
        where = f"{p}: "
        data = merge(data, read_yaml(p))
    data = overridden(data, overrides or {})
    try:
        return cls.model_validate(data)
    except ValidationError as e:
        raise ConfigError(f"{where}invalid {cls.__name__}: {describe_validation(e)}") from None


def overridden(data: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of a config's keys with ``a.b.c``-dotted ``overrides`` set, each replacing
    what was there (a nested block given whole replaces the block)."""
    out: dict[str, Any] = copy.deepcopy(dict(data))
    for key, value in overrides.items():
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return out


#: a preset: a config, a mapping of its keys (None: the defaults), or a function giving one
Preset: TypeAlias = "Config | Mapping[str, Any] | Callable[[], Config] | None"


def preset_config(
    cls: type[C],
    presets: Mapping[str, Preset],
    preset: str,
    path: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    what: str | None = None,
) -> C:
    """The one preset mechanism: ``presets[preset]`` (validated as ``cls``), then the YAML
    file at ``path`` on top (nested blocks merged), then dotted ``overrides``. An unknown
    preset (``what`` names the table), a bad file or a bad key is a :class:`ConfigError`
    that names it."""
    if preset not in presets:
        name = what or cls.__name__
        raise ConfigError(f"{name} preset: unknown {preset!r}; expected one of {sorted(presets)}")
    value = presets[preset]
    if callable(value) and not isinstance(value, Config):
        value = value()
    base = value if isinstance(value, cls) else cls.model_validate(value or {})
    where = None if path else f"preset {preset!r}"
    return config_over(cls, base.model_dump(), path, overrides, where=where)


def drop_retired(data: Mapping[str, Any], retired: Mapping[str, Any], where: str) -> dict[str, Any]:
    """A stored config's keys (e.g. a checkpoint's) without the switches since removed:
    ``retired`` maps each to the value whose behaviour is the one that remains, or a
    nested block's name to its own such mapping. A stored value other than that asked for
    a behaviour this handeye no longer has: a :class:`ConfigError` naming ``where`` and
    the (dotted) key."""
    out = dict(data)
    for key, kept in retired.items():
        if key not in out:
            continue
        if isinstance(kept, Mapping):  # a nested block
            if isinstance(out[key], Mapping):
                out[key] = drop_retired(out[key], kept, f"{where}: {key}")
        elif out.pop(key) != kept:
            raise ConfigError(
                f"{where}: {key}={data[key]!r} is a removed setting (this handeye has only "
                f"the behaviour of {key}={kept!r}); use the handeye version that wrote it"
            )
    return out


def check_image_size(width: int, height: int, size: int, *, images: str, fix: str) -> None:
    """Refuse ``width`` x ``height`` images (``images`` says whose: a camera, a dataset)
    for a network that takes ``size`` x ``size`` ones, with a :class:`ConfigError` that
    ends with ``fix``. Every check of a camera or dataset against a network is this one."""
    if (width, height) != (size, size):
        raise ConfigError(
            f"{images} is {width}x{height} but the network takes {size}x{size} images "
            f"(model.image_size); {fix}"
        )


def read_yaml(path: str | Path) -> dict[str, Any]:
    """A config file's top-level mapping (empty for an empty file); a missing file,
    malformed YAML or another top-level type is a :class:`ConfigError` naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: config file not found")
    try:
        loaded = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"{p}: not valid YAML: {_yaml_problem(e)}") from None
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        kind = type(loaded).__name__
        raise ConfigError(f"{p}: expected a mapping at the top level, got {kind}")
    return loaded


def _yaml_problem(error: yaml.YAMLError) -> str:
    """Where and what, without the parser's quoted snippet."""
    mark = getattr(error, "problem_mark", None)
    problem = getattr(error, "problem", None)
    if mark is None or problem is None:
        return one_line(str(error))
    return f"line {mark.line + 1}, column {mark.column + 1}: {problem}"


def one_line(text: str) -> str:
    """``text`` with its lines joined by "; " and runs of spaces collapsed: a message for
    one line of a terminal."""
    return "; ".join(" ".join(line.split()) for line in text.splitlines() if line.strip())


def describe_validation(error: ValidationError) -> str:
    """A pydantic error on one line: each failing key (dotted) with what was wrong and
    the value given, e.g. ``attempt.steps: Input should be greater than or equal to 1
    (got 0)``."""
    parts = []
    for item in error.errors():
        key = ".".join(str(k) for k in item["loc"]) or "(top level)"
        got = repr(item.get("input"))
        got = got if len(got) <= 60 else got[:57] + "..."
        shown = "" if item["type"] == "missing" else f" (got {got})"
        msg = item["msg"][:1].lower() + item["msg"][1:]
        parts.append(f"{key}: {msg}{shown}")
    return one_line("; ".join(parts))
