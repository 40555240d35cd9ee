"""Every recipe in benchmarks/recipes/ loads as the config its command line names."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from handeye.evaluate.config import evaluation_config
from handeye.pipelines.reproduce import reproduce_config

RECIPES = sorted((Path(__file__).parents[1] / "benchmarks" / "recipes").glob("*.yaml"))


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.name)
def test_recipe_loads_as_its_commands_config(path: Path) -> None:
    text = path.read_text()
    keys = set(yaml.safe_load(text))
    if "handeye evaluate" in text:  # an evaluation's --config
        config = evaluation_config(path)
        assert keys <= set(type(config).model_fields)
    else:  # a reproduce run's --config over the cpu preset
        assert "handeye reproduce --preset cpu" in text
        reproduce_config("cpu", path)


def test_there_are_recipes() -> None:
    assert len(RECIPES) >= 4
