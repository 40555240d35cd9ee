"""The docs against the code (issue 34): README's preset table against the recipes,
every ``handeye`` command README names against the command line's flags, the command
README says ``make demo`` runs against the Makefile, and the length limits of README.md
and BENCHMARKS.md. Reads files and configs only: no simulation."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BENCHMARKS = ROOT / "BENCHMARKS.md"
MAKEFILE = ROOT / "Makefile"

#: README's preset table: the heading it sits under, and its columns
PRESET_HEADING = "## Presets"
PRESET_COLUMNS = [
    "preset",
    "network",
    "image (px)",
    "crop (px)",
    "forward model",
    "tie-break",
    "robots",
    "attempts",
]
NONE = "-"  # a cell that does not apply (a Fig. 3 network has no forward model)


def _table_under(text: str, heading: str) -> list[dict[str, str]]:
    """The first Markdown table under the line ``heading``, one dict per body row keyed by
    the header's cells (backticks stripped)."""
    lines = text.splitlines()
    assert heading in lines, f"README.md: no line {heading!r}"
    rows: list[list[str]] = []
    for line in lines[lines.index(heading) + 1 :]:
        if line.startswith("#"):
            break
        if line.startswith("|"):
            rows.append([c.strip().strip("`") for c in line.strip().strip("|").split("|")])
        elif rows:
            break
    assert len(rows) > 2, f"README.md: no table under {heading!r}"
    header, _rule, *body = rows
    return [dict(zip(header, row, strict=True)) for row in body]


def _preset_rows() -> list[dict[str, str]]:
    return _table_under(README.read_text(), PRESET_HEADING)


def test_readme_preset_table_has_its_columns() -> None:
    rows = _preset_rows()
    assert list(rows[0]) == PRESET_COLUMNS


def test_readme_preset_table_names_every_recipe() -> None:
    from handeye.pipelines.recipes import RECIPES

    assert [r["preset"] for r in _preset_rows()] == list(RECIPES)


def _check_model(row: dict[str, str], model: Any, where: str) -> None:
    assert model.architecture == row["network"], where
    assert model.image_size == int(row["image (px)"]), where
    assert model.crop_size == int(row["crop (px)"]), where
    if model.architecture == "pointer":
        assert model.forward_model == row["forward model"], where
        assert model.dense_tiebreak == float(row["tie-break"]), where
    else:
        assert (row["forward model"], row["tie-break"]) == (NONE, NONE), where


@pytest.mark.parametrize("row", _preset_rows(), ids=lambda r: r["preset"])
def test_readme_preset_row_matches_the_code(row: dict[str, str]) -> None:
    from handeye.pipelines.recipes import recipe

    name = row["preset"]
    config = recipe(name)
    where = f"recipe {name!r}"
    _check_model(row, config.loop.train.model, f"{where}: loop.train.model")
    assert config.loop.cell.camera.width == int(row["image (px)"]), where
    assert config.loop.robots == int(row["robots"]), where
    attempts = sum(r.attempts for r in config.loop.rounds)
    assert attempts == int(row["attempts"].replace(",", "")), where


def _handeye_commands(text: str) -> list[list[str]]:
    """Every inline code span of ``text`` that is a ``handeye`` command, as words."""
    spans = re.findall(r"`([^`]+)`", re.sub(r"```.*?```", "", text, flags=re.S))
    return [shlex.split(s) for s in spans if s.startswith("handeye ")]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _placeholder(word: str) -> bool:
    """``DIR``, ``FILE.pt``, ``N``: a word README stands in for a value."""
    return word.split(".")[0].isupper()


def test_every_command_in_readme_exists_with_its_flags() -> None:
    from handeye.cli import build_parser

    commands = _handeye_commands(README.read_text())
    assert len(commands) >= 10, commands
    for words in commands:
        parser = build_parser()
        rest = words[1:]
        while rest and not rest[0].startswith("-") and _subparsers(parser):
            if _placeholder(rest[0]):  # `handeye CMD --help`
                break
            choices = _subparsers(parser)
            if rest[0] not in choices:
                pytest.fail(f"README.md: {' '.join(words)}: no command {rest[0]!r}")
            parser, rest = choices[rest[0]], rest[1:]
        options = {s: a for a in parser._actions for s in a.option_strings}
        for i, word in enumerate(rest):
            if not word.startswith("--"):
                continue
            if word not in options:
                pytest.fail(f"README.md: {' '.join(words)}: no flag {word}")
            action = options[word]
            value = rest[i + 1] if i + 1 < len(rest) else ""
            literal = bool(value) and not value.startswith("-") and not _placeholder(value)
            if action.choices is not None and literal and value not in action.choices:
                pytest.fail(f"README.md: {' '.join(words)}: {word} {value} is no choice")


def test_readme_states_the_command_make_demo_runs() -> None:
    recipe = MAKEFILE.read_text().split("\ndemo:", 1)[1].split("\n\n", 1)[0]
    recipe = recipe.split("\n", 1)[1].replace("\\\n", " ").replace("$(VENV)/bin/", "")
    demo = shlex.split(recipe)
    assert demo[:2] == ["handeye", "evaluate"], demo
    assert demo in _handeye_commands(README.read_text())


def test_readme_and_benchmarks_stay_short() -> None:
    assert len(README.read_text().splitlines()) < 150
    assert len(BENCHMARKS.read_text().splitlines()) < 500
