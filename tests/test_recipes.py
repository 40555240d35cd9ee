"""Every recipe in benchmarks/recipes/ loads as the config its command line names: a YAML
over a part of the one named recipe (handeye.pipelines.recipes), or an evaluation's."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from handeye.evaluate.config import evaluation_config
from handeye.pipelines.recipes import recipe, reproduce_config, train_config

RECIPES = sorted((Path(__file__).parents[1] / "benchmarks" / "recipes").glob("*.yaml"))


@pytest.mark.parametrize("path", RECIPES, ids=lambda p: p.name)
def test_recipe_loads_as_its_commands_config(path: Path) -> None:
    text = path.read_text()
    keys = set(yaml.safe_load(text))
    if "handeye evaluate" in text:  # an evaluation's --config
        config = evaluation_config(path)
        assert keys <= set(type(config).model_fields)
    elif "handeye train" in text:  # a training's --config over the cpu recipe's loop.train
        assert "--preset cpu --config" in text
        train_config("cpu", path)
    else:  # a reproduce run's --config over the cpu preset
        assert "handeye reproduce --preset cpu" in text
        reproduce_config("cpu", path)


def test_the_fig3_variant_changes_the_cpu_recipes_network_alone() -> None:
    """cpu-fig3.yaml: the paper's Fig. 3 at 64 px (pool strides 2) in place of the pointer
    network, with the pointer network's own objective settings off; the rest of the cpu
    recipe's training as it is."""
    from handeye.model import ModelConfig

    cpu = train_config("cpu")
    fig3 = train_config("cpu", RECIPES[0].parent / "cpu-fig3.yaml")
    assert fig3.model == ModelConfig(image_size=64, crop_size=64, pool_strides=(2, 2, 2))
    assert (fig3.pointer_jitter, fig3.dense_points) == (0.0, 0)
    same = set(type(cpu).model_fields) - {"name", "model", "pointer_jitter", "dense_points"}
    assert {k: getattr(fig3, k) for k in same} == {k: getattr(cpu, k) for k in same}


def test_there_are_recipes() -> None:
    assert len(RECIPES) >= 4


def test_recipe_defaults_lists_the_keys_every_recipe_leaves_at_their_default() -> None:
    """``benchmarks/diagnostics/recipe_defaults.py``: a key any recipe sets is not listed;
    one no recipe sets is, with its default, and the rounds count only if all leave it."""
    import subprocess
    import sys

    script = Path(__file__).parents[1] / "benchmarks" / "diagnostics" / "recipe_defaults.py"
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    keys = {line.split(" = ")[0]: line for line in out.stdout.splitlines() if " = " in line}
    assert (
        "loop.train.model.patch_images" in keys and "'i0'" in keys["loop.train.model.patch_images"]
    )
    assert "loop.rounds[].random_goal" in keys  # no round of any recipe aims at objects
    for set_by_some in ("loop.train.ema_decay", "loop.warm_start", "loop.rounds[].random_approach"):
        assert set_by_some not in keys
    assert "keys left at their default by every recipe (tiny, cpu, paper)" in out.stdout


@pytest.mark.parametrize("name", ["tiny", "cpu", "paper"])
def test_a_recipe_evaluates_with_the_arm_it_collects_with(name: str) -> None:
    """The evaluation's cell draws the arm's visual meshes as the collection's does: the
    paper recipe's pybullet_data meshes, the cpu recipe's decimated ones."""
    config = recipe(name)
    assert config.evaluation.cell.arm_meshes == config.loop.cell.arm_meshes
