"""The one preset mechanism (each command's part of one recipe), its one error type, and
the one image-size check."""

from __future__ import annotations

from pathlib import Path

import pytest

from handeye.config import (
    CPU_IMAGE_SIZE,
    PAPER_IMAGE_SIZE,
    ConfigError,
    check_image_size,
    preset_config,
)
from handeye.errors import HandeyeError
from handeye.pipelines.recipes import (
    RECIPES,
    cell_config,
    loop_config,
    recipe,
    reproduce_config,
    study_config,
    train_config,
)
from handeye.sim.config import CellConfig


def test_every_preset_function_refuses_an_unknown_name_with_a_config_error() -> None:
    for build in (train_config, cell_config, loop_config, study_config, reproduce_config):
        with pytest.raises(ConfigError, match=r"preset: unknown 'huge'; expected one of \["):
            build("huge")
    with pytest.raises(ConfigError, match=r"recipe: unknown 'huge'"):
        recipe("huge")
    assert issubclass(ConfigError, HandeyeError)


def test_a_yaml_file_goes_over_the_preset_and_overrides_over_the_file(tmp_path: Path) -> None:
    path = tmp_path / "loop.yaml"
    path.write_text("robots: 3\ntrain:\n  epochs: 7\ncell:\n  camera:\n    fov_deg: 30\n")
    config = loop_config("cpu", path, **{"train.batch_size": 4})
    preset = loop_config("cpu")
    assert (config.robots, config.train.epochs, config.train.batch_size) == (3, 7, 4)
    # nested blocks merge key by key: the rest of the preset's train config is kept
    assert config.train.model == preset.train.model and config.rounds == preset.rounds
    assert config.cell.camera.fov_deg == 30 and config.cell.camera.width == CPU_IMAGE_SIZE
    cell = tmp_path / "cell.yaml"
    cell.write_text("camera:\n  width: 64\n  height: 64\n")
    assert cell_config("paper", cell).camera.width == 64  # the file is over the preset
    with pytest.raises(ConfigError, match=r"cell\.yaml: invalid CellConfig: camera\.widht"):
        cell.write_text("camera:\n  widht: 64\n")
        cell_config("cpu", cell)
    with pytest.raises(ConfigError, match=r"preset 'cpu': invalid LoopConfig: robots"):
        loop_config("cpu", robots=0)


def test_a_preset_may_be_a_config_a_mapping_none_or_a_function() -> None:
    presets = {
        "a": CellConfig(seed=1),
        "b": {"seed": 2},
        "c": None,
        "d": lambda: CellConfig(seed=4),
    }
    seeds = [preset_config(CellConfig, presets, n).seed for n in "abcd"]
    assert seeds == [1, 2, 0, 4]


def test_the_image_side_is_defined_once() -> None:
    assert train_config("paper").model.image_size == PAPER_IMAGE_SIZE
    assert train_config("cpu").model.image_size == CellConfig().camera.width == CPU_IMAGE_SIZE
    assert cell_config("paper").camera.height == PAPER_IMAGE_SIZE
    for name in RECIPES:
        cfg = reproduce_config(name)
        size = cfg.loop.train.model.image_size
        assert cfg.loop.cell.camera.width == cfg.evaluation.cell.camera.width == size


def test_the_image_size_check_names_both_sides_and_the_fix() -> None:
    check_image_size(72, 72, 72, images="cell.camera", fix="-")
    with pytest.raises(ConfigError, match=r"cell.camera is 64x72 but the network takes 72x72 "):
        check_image_size(64, 72, 72, images="cell.camera", fix="set it")


#: every command-line flag that takes a preset name, and the command's part of the recipe
PRESET_FLAGS = {
    ("train", "preset"): train_config,
    ("collect", "cell_preset"): cell_config,
    ("loop", "preset"): loop_config,
    ("data-study", "preset"): study_config,
    ("reproduce", "preset"): reproduce_config,
}


def test_every_preset_flag_offers_the_recipes_names_and_defaults_to_cpu() -> None:
    from handeye.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    flags = {
        (name, a.dest): a
        for name, command in sub.choices.items()  # type: ignore[union-attr]
        for a in command._actions
        if "preset" in a.dest
    }
    assert set(flags) == set(PRESET_FLAGS)  # no other flag takes a preset name
    for action in flags.values():
        assert list(action.choices) == list(RECIPES) and action.default == "cpu"


@pytest.mark.parametrize("name", list(RECIPES))
def test_every_commands_preset_is_its_part_of_the_one_recipe(name: str) -> None:
    whole = recipe(name)
    assert reproduce_config(name) == whole
    assert loop_config(name) == whole.loop
    assert train_config(name) == whole.loop.train
    assert cell_config(name) == whole.loop.cell
    assert study_config(name) == whole.study()
    assert whole.name == name and whole.loop.train.name == name


def test_a_recorded_evaluation_reads_without_its_removed_switches() -> None:
    """An ``evaluation.json`` written before a switch was removed reads as today's config
    where it held the behaviour that remains; another value is refused, naming the key."""
    from handeye.evaluate.config import RETIRED_KEYS, EvaluationConfig, stored_evaluation

    config = EvaluationConfig(seed=3)
    old = config.model_dump(mode="json")
    for block, keys in RETIRED_KEYS.items():
        old[block] = {**old[block], **keys}
    assert stored_evaluation(old, "evaluation.json") == config
    block, keys = next(iter(RETIRED_KEYS.items()))
    key = next(iter(keys))
    other = {**old, block: {**old[block], key: "something else"}}
    with pytest.raises(ConfigError, match=rf"evaluation\.json: {block}: {key}=.*removed"):
        stored_evaluation(other, "evaluation.json")
