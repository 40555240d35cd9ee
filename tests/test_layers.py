"""The package's import layering (docs/architecture.md, "Layers"): every module of
src/handeye imports only its own layer and the layers below it, lazy imports inside
functions included. A new top-level package or module must be placed in LAYERS."""

from __future__ import annotations

import ast
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "handeye"

#: top to bottom; "" is the package root (``from handeye import __version__``)
LAYERS: tuple[tuple[str, ...], ...] = (
    ("cli",),
    ("pipelines",),
    ("evaluate",),
    ("collect",),
    ("baselines",),
    ("servo",),
    ("rollout",),
    ("train",),
    ("sim",),
    ("model",),
    ("data",),
    ("", "robot", "config", "geometry", "errors", "progress", "report", "ray_session"),
)
RANK = {name: len(LAYERS) - i for i, names in enumerate(LAYERS) for name in names}


def _unit(module: str) -> str:
    """``handeye.sim.cell`` -> ``sim``; ``handeye`` -> ``""``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def _imports(tree: ast.AST, module: str, is_package: bool) -> Iterator[tuple[int, str]]:
    """(line, imported handeye module) for every import in ``tree``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "handeye":
                    yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolved against this module's package
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_package else 0)]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            if target.split(".")[0] != "handeye":
                continue
            if target == "handeye":  # ``from handeye import report``: the submodules named
                for alias in node.names:
                    yield node.lineno, f"handeye.{alias.name}" if alias.name in RANK else target
            else:
                yield node.lineno, target


def check_layers(src: Path) -> list[str]:
    """Every import in the package at ``src`` (the ``handeye`` folder) that goes to a higher
    layer, or from or to a unit LAYERS does not place: ``file:line: message``."""
    problems: list[str] = []
    for path in sorted(src.rglob("*.py")):
        rel = path.relative_to(src.parent).with_suffix("")
        is_package = rel.name == "__init__"
        module = ".".join(rel.parts[:-1] if is_package else rel.parts)
        here = _unit(module)
        if here not in RANK:
            problems.append(f"{path}: {module!r} is in no layer (add it to LAYERS)")
            continue
        for line, target in _imports(ast.parse(path.read_text(), str(path)), module, is_package):
            there = _unit(target)
            if there not in RANK:
                problems.append(f"{path}:{line}: imports {target}, which is in no layer")
            elif RANK[there] > RANK[here]:
                problems.append(
                    f"{path}:{line}: {module} (layer {here or 'handeye'}) imports {target} "
                    f"(layer {there}, above it)"
                )
    return problems


def test_no_package_imports_a_layer_above_it() -> None:
    assert check_layers(SRC) == []


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A copy of the package's sources to break."""
    copy = tmp_path / "handeye"
    shutil.copytree(SRC, copy, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return copy


def test_an_upward_import_is_caught(tree: Path) -> None:
    cell = tree / "sim" / "cell.py"
    cell.write_text(
        cell.read_text()
        + "\n\ndef _later() -> None:\n    from handeye.pipelines.loop import run_loop  # noqa\n"
    )
    (problem,) = check_layers(tree)
    assert f"{cell}:" in problem
    assert "handeye.sim.cell (layer sim) imports handeye.pipelines.loop (layer pipelines" in problem


@pytest.mark.parametrize(
    ("where", "text", "target"),
    [
        ("servo/servo.py", "import handeye.collect.fleet\n", "handeye.collect.fleet"),
        ("rollout/policy.py", "from ..servo import ServoStep\n", "handeye.servo"),
        ("geometry.py", "from handeye import cli\n", "handeye.cli"),
        ("model/__init__.py", "from .. import train\n", "handeye.train"),
    ],
)
def test_upward_imports_of_every_form_are_caught(
    tree: Path, where: str, text: str, target: str
) -> None:
    path = tree / where
    path.write_text(path.read_text() + "\n" + text)
    (problem,) = check_layers(tree)
    assert f"imports {target} " in problem


def test_a_unit_without_a_layer_is_caught(tree: Path) -> None:
    (tree / "extras").mkdir()
    (tree / "extras" / "__init__.py").write_text("")
    assert any("'handeye.extras' is in no layer" in p for p in check_layers(tree))


def test_no_function_is_longer_than_a_screen() -> None:
    """Functions stay under 80 lines (issue 19): long ones hide their steps."""
    long = []
    for path in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = (node.end_lineno or node.lineno) - node.lineno + 1
                if lines > 80:
                    long.append(f"{path.relative_to(SRC)}:{node.lineno} {node.name} ({lines})")
    assert not long, long
