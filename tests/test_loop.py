"""The paper's collection schedule end to end, at toy scale (tiny images and network)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from handeye.config import ConfigError
from handeye.data.shards import read_index
from handeye.model.config import ModelConfig
from handeye.pipelines.loop import LoopConfig, RoundSpec, run_loop, schedule
from handeye.pipelines.recipes import loop_config, train_config
from handeye.sim.config import CellConfig
from handeye.train.config import TrainConfig

pytestmark = [pytest.mark.ray, pytest.mark.slow, pytest.mark.sim]


def test_schedule_is_half_random_and_t_grows_to_ten() -> None:
    rounds = schedule(1000)
    assert [r.policy for r in rounds] == ["random"] + ["servo"] * 4
    assert rounds[0].attempts == 500 and sum(r.attempts for r in rounds) == 1000
    assert [r.steps for r in rounds] == [2, 4, 6, 8, 10]
    with pytest.raises(ValueError, match="too few"):
        schedule(5)
    cpu = schedule(1000, first_steps=3, first_approach=0.5)  # the cpu preset's shape
    assert (cpu[0].steps, cpu[0].random_approach) == (3, 0.5)
    assert [r.steps for r in cpu] == [3, 5, 6, 8, 10]
    assert all(r.random_approach == 0 for r in cpu[1:])


def _mixed() -> list[RoundSpec]:
    """16 attempts: random, servo, random closing in, servo, random closing in (T = 2, 6,
    6, 10, 10): random rounds after servo rounds, which are not refit before."""
    shapes = [(4, 2, "random", 0.0), (4, 6, "servo", 0.0), (2, 6, "random", 0.5)]
    shapes += [(4, 10, "servo", 0.0), (2, 10, "random", 0.5)]
    return [RoundSpec(attempts=n, steps=t, policy=p, random_approach=a) for n, t, p, a in shapes]


def test_a_servo_round_may_not_close_in() -> None:
    with pytest.raises(ValueError, match="random_approach"):
        LoopConfig.model_validate(
            {
                "train": train_config("tiny"),
                "rounds": [
                    {"attempts": 2, "steps": 2, "policy": "random"},
                    {"attempts": 2, "steps": 2, "policy": "servo", "random_approach": 0.5},
                ],
            }
        )
    with pytest.raises(ValueError, match="random_goal"):  # no closing-in moves to aim
        RoundSpec(attempts=2, steps=3, policy="random", random_goal="objects")
    aimed = RoundSpec(
        attempts=2, steps=3, policy="random", random_approach=1.0, random_goal="objects"
    )
    assert aimed.random_goal == "objects"


def test_first_round_must_be_random() -> None:
    with pytest.raises(ValueError, match="first round"):
        LoopConfig.model_validate(
            {
                "train": train_config("tiny"),
                "rounds": [{"attempts": 2, "steps": 2, "policy": "servo"}],
            }
        )
    with pytest.raises((ValueError, ConfigError), match="extra"):
        loop_config("cpu", refits=3)


def test_tiny_loop_keeps_every_round_and_summarises(tmp_path: Path) -> None:
    model = ModelConfig(image_size=32, crop_size=28, filters=8, fc_units=8, pool_strides=(2, 2, 2))
    train = train_config("tiny", epochs=1, batch_size=8, val_objects=0.0).model_copy(
        update={"model": model, "dense_points": 0, "ema_decay": 0.0, "ema_warmup": False}
    )
    cell = CellConfig.model_validate(
        {"camera": {"width": 32, "height": 32}, "objects": {"per_bin": 2}}
    )
    rounds = _mixed()
    config = loop_config(
        "tiny", robots=2, rounds=rounds, warm_start=True, refit_epochs=None, cell=cell, train=train
    )
    rows = run_loop(config, tmp_path, progress=False)
    index = read_index(tmp_path / "data")
    rounds = index.column("round").to_pylist()
    assert sorted(set(rounds)) == [0, 1, 2, 3, 4] and len(rounds) == 16
    policies = dict(zip(rounds, index.column("policy").to_pylist(), strict=True))
    assert [policies[r] for r in range(5)] == ["random", "servo", "random", "servo", "random"]
    models = tmp_path / "models"
    assert sorted(p.name for p in models.iterdir()) == ["final", "round1", "round3"]
    # every refit starts from the one before it
    inits = [
        json.loads((models / run / "config.json").read_text())["init"]
        for run in ("round1", "round3", "final")
    ]
    assert inits == [None, str(models / "round1" / "best.pt"), str(models / "round3" / "best.pt")]
    assert [row["round"] for row in rows] == [0, 1, 2, 3, 4, "final"]
    assert [row.get("T") for row in rows[:5]] == [2, 6, 6, 10, 10]
    assert rows[2]["policy"] == "random (approach 0.5)"
    assert json.loads((tmp_path / "summary.json").read_text()) == json.loads(json.dumps(rows))
    assert "| round |" in (tmp_path / "summary.md").read_text()
    assert (tmp_path / "summary.png").stat().st_size > 0
    # continuing a finished loop adds nothing
    again = run_loop(config, tmp_path, progress=False)
    assert len(read_index(tmp_path / "data")) == 16 and again == rows


def test_rounds_pass_seed_approach_and_the_previous_network_to_collection_and_refits(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The wiring alone, without Ray or a cell: what each round's collection and refit get."""
    import handeye.pipelines.loop as loop

    collected: list[object] = []
    inits: list[object] = []

    epochs: list[int] = []

    def fake_train(config: TrainConfig, data: object, run: Path, **kw: object) -> tuple[Path, dict]:
        inits.append(kw.get("init"))
        epochs.append(config.epochs)
        return run / "best.pt", {}

    monkeypatch.setattr(loop, "collect", lambda config, data, progress: collected.append(config))
    monkeypatch.setattr(loop, "train_once", fake_train)
    monkeypatch.setattr(loop, "_row", lambda data, r, spec, metrics: {"round": r})
    monkeypatch.setattr(loop, "_write_summary", lambda out, rows: None)
    config = loop_config(
        "cpu",
        rounds=_mixed(),
        seed=7,
        warm_start=True,
        refit_epochs=1,
    )
    loop._rounds(config, tmp_path, progress=False)
    assert [c.seed for c in collected] == [7] * 5  # type: ignore[attr-defined]
    assert [c.random_approach for c in collected] == [0.0, 0.0, 0.5, 0.0, 0.5]  # type: ignore[attr-defined]
    models = tmp_path / "models"
    assert [c.checkpoint for c in collected] == [  # type: ignore[attr-defined]
        None,
        str(models / "round1" / "best.pt"),
        None,
        str(models / "round3" / "best.pt"),
        None,
    ]
    assert inits == [None, models / "round1" / "best.pt", models / "round3" / "best.pt"]
    assert epochs == [config.train.epochs, 1, 1]  # the first fit is from scratch
    with pytest.raises(ValueError, match="refit_epochs: only with warm_start"):
        loop_config("cpu", warm_start=False)  # the recipe's refit_epochs=1 kept


def test_loop_command_builds_the_schedule_its_flags_ask_for(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import handeye.pipelines.loop as loop
    from handeye.cli import main

    got: list[LoopConfig] = []
    monkeypatch.setattr(loop, "run_loop", lambda config, out, ray_address: got.append(config))
    args = ["loop", "--out", str(tmp_path), "--attempts", "40", "--robots", "2", "--epochs", "1"]
    assert main([*args, "--seed", "3"]) == 0
    config, preset = got[-1], loop_config("cpu")
    assert config.seed == 3 and config.train.seed == 3
    assert config.robots == 2 and config.train.epochs == 1
    # the recipe's warm start and refit epochs, unless a flag says otherwise
    assert (config.warm_start, config.refit_epochs) == (True, preset.refit_epochs)
    assert main([*args, "--refit-epochs", "2"]) == 0
    assert got[-1].refit_epochs == 2 and got[-1].train.epochs == 1
    assert main([*args, "--no-warm-start"]) == 0
    assert (got[-1].warm_start, got[-1].refit_epochs) == (False, None)
    assert main(args) == 0
    assert got[-1].seed == 0 and got[-1].train == preset.train.model_copy(update={"epochs": 1})


def test_scale_rounds_keeps_every_round_and_the_total() -> None:
    from handeye.pipelines.loop import RoundSpec, scale_rounds

    rounds = [RoundSpec(attempts=14000, steps=3, policy="random", random_approach=0.5)]
    rounds += [RoundSpec(attempts=500, steps=t, policy="servo") for t in (5, 6, 8, 10)]
    for total in (5, 7, 100, 1601, 16001):
        scaled = scale_rounds(rounds, total)
        assert sum(r.attempts for r in scaled) == total and min(r.attempts for r in scaled) >= 1
        assert [r.steps for r in scaled] == [3, 5, 6, 8, 10]
    assert [r.attempts for r in scale_rounds(rounds, 320)] == [280, 10, 10, 10, 10]
    with pytest.raises(ValueError, match="at least 5 attempts"):
        scale_rounds(rounds, 4)


@pytest.mark.parametrize("name", ["tiny", "cpu"])
def test_loop_attempts_keep_the_recipes_round_shapes(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``handeye loop --preset P --attempts N``: the recipe's rounds, each with its share of
    N, its T, policy, approach and goal; nothing rebuilt with ``schedule()``'s defaults."""
    import handeye.pipelines.loop as loop
    from handeye.cli import main

    got: list[LoopConfig] = []
    monkeypatch.setattr(loop, "run_loop", lambda config, out, ray_address: got.append(config))
    preset = loop_config(name)
    for attempts in (len(preset.rounds), 40, 400):
        assert (
            main(["loop", "--preset", name, "--out", str(tmp_path), "--attempts", str(attempts)])
            == 0
        )
        rounds = got[-1].rounds
        assert sum(r.attempts for r in rounds) == attempts
        assert [r.model_copy(update={"attempts": 1}) for r in rounds] == [
            r.model_copy(update={"attempts": 1}) for r in preset.rounds
        ]
        assert got[-1].model_copy(update={"rounds": preset.rounds}) == preset
    if name == "cpu":  # each round's share: the closing-in round keeps the most
        assert [r.attempts for r in got[-1].rounds] == [311, 45, 11, 11, 11, 11]
        assert (rounds[0].steps, rounds[0].random_approach) == (3, 0.5)


def test_scale_rounds_gives_each_round_its_share_of_a_small_total() -> None:
    """A total near the number of rounds: every round gets one, the rest goes by share (a
    negative remainder once handed the surplus to every round but one)."""
    from handeye.pipelines.loop import scale_rounds

    rounds = loop_config("cpu").rounds  # 14,000, 2,000, 4 x 500
    assert [r.attempts for r in scale_rounds(rounds, 7)] == [2, 1, 1, 1, 1, 1]
    assert [r.attempts for r in scale_rounds(rounds, 16)] == [11, 1, 1, 1, 1, 1]
    assert [r.attempts for r in scale_rounds(rounds, 40)] == [31, 5, 1, 1, 1, 1]
