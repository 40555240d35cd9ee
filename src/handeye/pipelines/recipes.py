"""The named experiments (``tiny``, ``cpu``, ``paper``): one composed recipe each, a whole
:class:`~handeye.pipelines.reproduce.ReproduceConfig` (cell, network, training, schedule,
evaluation), and the one preset table of the command line. Every command takes its part
of the same recipe: ``handeye reproduce`` the whole, ``loop`` :attr:`ReproduceConfig.loop`,
``train`` ``loop.train``, ``data-study`` :meth:`ReproduceConfig.study`, ``collect``'s
``--cell-preset`` ``loop.cell``. The lower layers keep plain config defaults and no table.

A recipe's cameras (the collection's and the evaluation's cell) are derived once, from the
network's image side (:func:`_composed`). ``tiny`` is ``cpu`` with smaller sizes alone
(:data:`_TINY_SIZES`), so CI runs every switch the shipped recipe sets. Variants of a
recipe are YAML files over it (``--config``; benchmarks/recipes/).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from handeye.config import (
    CPU_IMAGE_SIZE,
    PAPER_IMAGE_SIZE,
    Config,
    ConfigError,
    config_over,
    overridden,
    preset_config,
)
from handeye.evaluate.config import REPORT_SEEDS, EvaluationConfig
from handeye.evaluate.study import StudyConfig
from handeye.model.config import ModelConfig
from handeye.pipelines.loop import LoopConfig, RoundSpec, schedule
from handeye.pipelines.reproduce import ReproduceConfig
from handeye.sim.config import CellConfig
from handeye.train.config import TrainConfig

C = TypeVar("C", bound=Config)


def _composed(keys: Mapping[str, Any], where: str) -> ReproduceConfig:
    """A recipe from a ReproduceConfig's keys, with the collection's and the evaluation's
    cameras set to the network's image side: the one place a recipe's camera comes from."""
    side = keys["loop"]["train"]["model"]["image_size"]
    cameras = {
        f"{cell}.camera.{axis}": side
        for cell in ("loop.cell", "evaluation.cell")
        for axis in ("width", "height")
    }
    return config_over(ReproduceConfig, keys, None, cameras, where=where)


def _cpu_keys() -> dict[str, Any]:
    """The keys of the ``cpu`` recipe (:func:`_cpu`), before its cameras are set."""
    model = ModelConfig(
        architecture="pointer",
        image_size=CPU_IMAGE_SIZE,
        crop_size=CPU_IMAGE_SIZE,  # the whole view: no crop
        filters=32,
        forward_model="projective",
        dense_readout=True,
        dense_tiebreak=0.5,
    )
    train = TrainConfig(
        name="cpu",
        model=model,
        epochs=5,
        batch_size=32,
        pointer_jitter=1.5,
        dense_points=8,
        val_robots=[],
        val_objects=0.02,
        # the 18,000 attempts' 64 px frames, about 1 GB, stay decoded in memory
        cache_mb=3072,
        ema_decay=0.999,
        ema_warmup=True,
    )
    servo_rounds = schedule(4000, first_steps=3)[1:]  # 4 x 500, T = 5, 6, 8, 10
    closing_in = RoundSpec(attempts=14000, steps=3, policy="random", random_approach=0.5)
    uniform = RoundSpec(attempts=2000, steps=3, policy="random")
    loop = LoopConfig(
        robots=4,
        rounds=[closing_in, uniform, *servo_rounds],
        warm_start=True,
        refit_epochs=1,
        train=train,
    )
    evaluation = EvaluationConfig(workers=2, seed=REPORT_SEEDS[0])
    return {"name": "cpu", "loop": loop.model_dump(), "evaluation": evaluation.model_dump()}


#: what ``tiny`` changes of the ``cpu`` recipe: sizes alone (``tests/test_reproduce.py``
#: checks that every other setting is the ``cpu`` recipe's); its cameras follow the
#: network's 32 px (:func:`_composed`)
_TINY_SIZES: dict[str, Any] = {
    "name": "tiny",
    "loop.robots": 2,
    # the cpu recipe's rounds, a few attempts each, with T = 3
    "loop.rounds": [
        {"attempts": 2, "steps": 3, "policy": "random", "random_approach": 0.5},
        {"attempts": 1, "steps": 3, "policy": "random"},
        {"attempts": 2, "steps": 3, "policy": "servo"},
    ],
    "loop.cell.objects.per_bin": 2,
    "loop.train.name": "tiny",
    "loop.train.model.image_size": 32,
    "loop.train.model.crop_size": 32,
    "loop.train.model.filters": 8,
    "loop.train.model.fc_units": 8,
    "loop.train.model.patch_size": 8,
    "loop.train.epochs": 1,
    "loop.train.batch_size": 8,
    "loop.train.val_objects": 0.0,  # a held-out object would leave too few attempts
    "evaluation": {
        "robots": 1,
        "attempt": {"steps": 2},
        "with_replacement": {"attempts": 2, "session_attempts": 2, "objects": 2},
        "without_replacement": {"repetitions": 1, "attempts": 2, "objects": 2, "windows": [1, 2]},
    },
    "fractions": [0.5, 1.0],
}


def _tiny() -> ReproduceConfig:
    """The ``cpu`` recipe scaled down, for CI: every switch it sets set the same way (the
    pointer network with the projective forward model, the dense readout and its
    tie-break, teacher jitter, the warmed-up moving average, warm-started one-epoch
    refits, closing-in and uniform random rounds before the servo's) at the sizes of
    :data:`_TINY_SIZES`, which run every stage in seconds."""
    return _composed(overridden(_cpu_keys(), _TINY_SIZES), "tiny")


def _cpu() -> ReproduceConfig:
    """Sized for a 2-core machine (its wall time: README.md): a random round of 16,000
    attempts, then the paper's 4 refits with 500 servo attempts each; the paper's
    evaluation sizes (100 with, 4 x 30 without replacement).

    Where it differs from the paper's recipe, each measured (docs/recipes.md):
    the pointer network instead of Fig. 3 (``handeye.model.pointer``) with the projective
    forward model, with the dense readout trained on the simulator's distances to the
    nearest object (a training aid, ``train.dense_points``) and breaking the success
    head's ties at inference (``model.dense_tiebreak``); 14,000 of the random attempts
    close in on one point with T = 3 (short moves down to the table, like the servo's) and
    2,000 make the default policy's uniform jumps with T = 3, instead of uniform jumps with
    T = 2 throughout; 89% of the attempts random instead of half (the network's AUC still
    rises with more random attempts, and the servo rounds cost the most time per attempt);
    the saved weights are a moving average of the trained ones, warmed up
    (``train.ema_decay``, ``train.ema_warmup``); each refit starts from the previous
    network and takes one epoch (the first fit takes 5); and every robot's data is trained
    on (validation holds out 2% of the objects), as the paper evaluated on the robots that
    collected."""
    return _composed(_cpu_keys(), "cpu")


def _paper() -> ReproduceConfig:
    """The paper's values: 800,000 attempts by 14 robots (half random with T = 2, then 4
    refits as T grows to 10), Fig. 3 on 512x512 images cropped to 472 (a cluster)."""
    model = ModelConfig(image_size=PAPER_IMAGE_SIZE, crop_size=472, pool_strides=(3, 3, 2))
    train = TrainConfig(name="paper", model=model, epochs=10, batch_size=32, num_workers=8)
    loop = LoopConfig(
        robots=14,
        rounds=schedule(800_000),
        cell=CellConfig(arm_meshes="original"),
        train=train,
    )
    # a cell given keeps CellConfig's bin upkeep in the record (per_bin 5, swap_every 20),
    # as this recipe always has; the evaluation switches it off (cell_config()) either way.
    # The evaluation's arm is the collection's: pybullet_data's meshes (docs/recipes.md)
    evaluation = EvaluationConfig.model_validate(
        {"workers": 14, "seed": REPORT_SEEDS[0], "cell": {"arm_meshes": "original"}}
    )
    keys = {"name": "paper", "loop": loop.model_dump(), "evaluation": evaluation.model_dump()}
    return _composed(keys, "paper")


#: the named experiments, each one composed config
RECIPES: dict[str, Callable[[], ReproduceConfig]] = {
    "tiny": _tiny,
    "cpu": _cpu,
    "paper": _paper,
}


def recipe(name: str) -> ReproduceConfig:
    """The named recipe; an unknown name is a :class:`~handeye.config.ConfigError`."""
    if name not in RECIPES:
        raise ConfigError(f"recipe: unknown {name!r}; expected one of {sorted(RECIPES)}")
    return RECIPES[name]()


def _part(
    cls: type[C],
    part: Callable[[ReproduceConfig], C],
    preset: str,
    path: str | Path | None,
    overrides: Mapping[str, Any],
    what: str,
) -> C:
    """``part`` of the ``preset`` recipe, a YAML file's keys on top (nested blocks merged),
    then dotted overrides."""
    presets = {name: (lambda make=make: part(make())) for name, make in RECIPES.items()}
    return preset_config(cls, presets, preset, path, overrides, what=what)


def reproduce_config(
    preset: str = "cpu", path: str | Path | None = None, **overrides: Any
) -> ReproduceConfig:
    """``handeye reproduce``: the whole recipe."""
    return _part(ReproduceConfig, lambda r: r, preset, path, overrides, "reproduce")


def loop_config(
    preset: str = "cpu", path: str | Path | None = None, **overrides: Any
) -> LoopConfig:
    """``handeye loop``: the recipe's schedule, with its cell and training (a whole
    ``train`` or ``cell`` given replaces the recipe's)."""
    return _part(LoopConfig, lambda r: r.loop, preset, path, overrides, "loop")


def train_config(
    preset: str = "cpu", path: str | Path | None = None, **overrides: Any
) -> TrainConfig:
    """``handeye train``: the network and training of the recipe's loop (its first fit);
    ``None`` overrides are ignored (a command-line flag left unset keeps the recipe's)."""
    given = {k: v for k, v in overrides.items() if v is not None}
    return _part(TrainConfig, lambda r: r.loop.train, preset, path, given, "train")


def study_config(
    preset: str = "cpu", path: str | Path | None = None, **overrides: Any
) -> StudyConfig:
    """``handeye data-study``: the recipe's Table 2 (its loop's training, Table 1's
    evaluation of the servo alone)."""
    return _part(StudyConfig, lambda r: r.study(), preset, path, overrides, "study")


def cell_config(
    preset: str = "cpu", path: str | Path | None = None, **overrides: Any
) -> CellConfig:
    """``handeye collect --cell-preset``: the cell the recipe's fleet collects in."""
    return _part(CellConfig, lambda r: r.loop.cell, preset, path, overrides, "cell")
