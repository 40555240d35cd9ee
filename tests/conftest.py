"""Shared fixtures: small simulated cells (48x48 camera) that build in well under a second."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

#: the diagnostic scripts, imported by their tests as modules
DIAGNOSTICS = Path(__file__).parents[1] / "benchmarks" / "diagnostics"

SMALL_CAMERA = {"width": 48, "height": 48}
NO_ACTUATION_ERROR = {
    "actuation_bias_xy": 0.0,
    "actuation_noise_xy": 0.0,
    "actuation_noise_yaw": 0.0,
    "kinematic_error_xy": 0.0,
}


def diagnostic(name: str) -> ModuleType:
    """The script ``benchmarks/diagnostics/<name>.py`` as a module; it imports its
    neighbours there, as the script does."""
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(DIAGNOSTICS))
        return importlib.import_module(name)


def small_config(**sections: Any) -> Any:
    """A CellConfig with a 48x48 camera; ``sections`` override whole sections' fields,
    e.g. ``small_config(objects={"per_bin": 1})``."""
    from handeye.sim.config import CellConfig

    data: dict[str, Any] = {"camera": dict(SMALL_CAMERA)}
    for key, value in sections.items():
        data[key] = {**data.get(key, {}), **value} if isinstance(value, dict) else value
    return CellConfig.model_validate(data)


@pytest.fixture
def make_cell() -> Iterator[Callable[..., Any]]:
    """A factory of small cells ``make_cell(robot_id=0, **sections)``, closed after the test."""
    from handeye.sim.cell import SimCell

    cells: list[Any] = []

    def make(robot_id: int = 0, **sections: Any) -> Any:
        cell = SimCell(robot_id, small_config(**sections))
        cells.append(cell)
        return cell

    yield make
    for cell in cells:
        cell.close()


@pytest.fixture(scope="module")
def small_cell() -> Iterator[Any]:
    """One small cell shared by a module's tests (robot 0, five training objects)."""
    from handeye.sim.cell import SimCell

    cell = SimCell(0, small_config())
    yield cell
    cell.close()


@pytest.fixture
def one_thread() -> Iterator[None]:
    """Tiny ops gain nothing from threads, and a busy 2-core machine makes them stall;
    modules opt in with ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def counterfactual_grasps(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """12 counterfactual grasps (robot 0, 2 scenes of 4 objects, 6 grasps each) written by
    ``scripts/collect_counterfactual.py``: records with the simulator's truth, the I_0
    depth and the calibration, for the diagnostics that read them."""
    import subprocess
    import sys

    out = tmp_path_factory.mktemp("cf") / "cf"
    script = Path(__file__).parents[1] / "scripts" / "collect_counterfactual.py"
    args = ["--robots", "0", "--scenes", "2", "--grasps", "6", "--per-bin", "4"]
    subprocess.run(
        [sys.executable, str(script), *args, "--workers", "1", "--out", str(out)],
        check=True,
        capture_output=True,
    )
    return out
