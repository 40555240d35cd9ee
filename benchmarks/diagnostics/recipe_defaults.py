"""The config fields every named recipe leaves at its default: candidates for a constant, a
documented user option, or removal (DESIGN.md, house style 10).

    .venv/bin/python benchmarks/diagnostics/recipe_defaults.py [--markdown]

Walks each recipe (``tiny``, ``cpu``, ``paper``: handeye.pipelines.recipes) field by field
against its default: the default of the nearest enclosing field that has one (so the
evaluation's cell is compared with EvaluationConfig's own default cell, not CellConfig's),
else the class's. A list of configs (the rounds) counts a field as left at its default
only where every item leaves it. Prints, one per line, each dotted key left at its default
by every recipe, its default, the command-line flags whose name is the key's last
part (a hint of where a user sets it, not a proof), and ``help`` where ``handeye
reproduce --help`` lists it among the keys only a ``--config`` YAML sets
(``handeye.cli.REPRODUCE_KEYS``).
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from handeye.cli import REPRODUCE_KEYS
from handeye.pipelines.recipes import RECIPES, recipe

MISSING = object()  # a required field: no default to be left at
SET = object()  # a list's field that some item sets
CLI = Path(__file__).resolve().parents[2] / "src" / "handeye" / "cli.py"


def leaves(config: BaseModel, default: Any, key: str = "") -> Iterator[tuple[str, Any, Any]]:
    """(dotted key, value, default) for every leaf field of ``config``; ``default`` is the
    default instance of the enclosing field, or None for the class's own defaults."""
    for name, field in type(config).model_fields.items():
        value = getattr(config, name)
        if default is not None:
            dflt = getattr(default, name)
        elif field.is_required():
            dflt = MISSING
        else:
            dflt = field.get_default(call_default_factory=True)
            dflt = MISSING if dflt is PydanticUndefined else dflt
        path = f"{key}.{name}" if key else name
        if isinstance(value, BaseModel):
            yield from leaves(value, dflt if isinstance(dflt, BaseModel) else None, path)
        elif value and isinstance(value, list | tuple) and isinstance(value[0], BaseModel):
            items = [{k: (v, d) for k, v, d in leaves(item, None)} for item in value]
            for k, (_, d) in items[0].items():
                same = all(i[k][0] == d for i in items)
                yield f"{path}[].{k}", d if same else SET, d
        else:
            yield path, value, dflt


def survivors() -> dict[str, Any]:
    """Each key every recipe leaves at its default, with that default."""
    at: dict[str, Any] | None = None
    for name in RECIPES:
        here = {k: d for k, v, d in leaves(recipe(name), None) if d is not MISSING and v == d}
        at = here if at is None else {k: d for k, d in at.items() if k in here}
    return at or {}


def flags(key: str, source: str) -> list[str]:
    """The command-line flags spelled like the key's last part (``random_goal`` ->
    ``--random-goal``)."""
    leaf = key.rsplit(".", 1)[-1].replace("_", "-")
    return sorted(set(re.findall(rf'"(--{re.escape(leaf)})"', source)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--markdown", action="store_true", help="a Markdown table")
    a = ap.parse_args()
    source = CLI.read_text()
    found = survivors()
    if a.markdown:
        print("| key | default | flag |\n|---|---|---|")
    for key, default in found.items():
        flag = ", ".join(flags(key, source) + (["help"] if key in REPRODUCE_KEYS else [])) or "-"
        if a.markdown:
            print(f"| `{key}` | `{default!r}` | {flag} |")
        else:
            print(f"{key} = {default!r}  [{flag}]")
    print(f"\n{len(found)} keys left at their default by every recipe ({', '.join(RECIPES)})")
    listed = sum(key in REPRODUCE_KEYS for key in found)
    print(f"{listed} of them listed by handeye reproduce --help as --config keys")


if __name__ == "__main__":
    main()
