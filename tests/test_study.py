"""The data study (Table 2) on tiny synthetic shards with injected evaluation outcomes:
what each model trains on, the table and plot, resuming, and reusing an evaluation."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from handeye.config import ConfigError
from handeye.data.dataset import split_by_order
from handeye.data.shards import ShardWriter, read_index
from handeye.data.synthetic import make_records
from handeye.evaluate import evaluate
from handeye.evaluate.protocols import AttemptResult, Job
from handeye.evaluate.study import StudyConfig, data_study, read_rates
from handeye.model import ModelConfig
from handeye.pipelines.recipes import study_config
from handeye.train import TrainConfig

SIZE = 20
TINY = TrainConfig(
    name="tiny",
    model=ModelConfig(image_size=SIZE, crop_size=16, filters=8, fc_units=8, pool_strides=(2, 2, 2)),
    epochs=1,
    batch_size=16,
    val_robots=[],
    val_objects=0.0,
)
EVALUATION = {
    "cell": {"camera": {"width": SIZE, "height": SIZE}},
    "without_replacement": {"repetitions": 2, "attempts": 4, "objects": 4, "windows": [2, 4]},
    "with_replacement": {"attempts": 3, "session_attempts": 3, "objects": 3},
}


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("shards")
    with ShardWriter(root, {"synthetic": True}, records_per_shard=8) as w:
        for r in make_records(16, steps=2, size=SIZE, robots=2):
            w.write(r)
    return root


def config(**overrides: object) -> StudyConfig:
    return StudyConfig.model_validate(
        {"fractions": (0.25, 0.5, 1.0), "train": TINY, "evaluation": EVALUATION, **overrides}
    )


class Runner:
    """Injected outcomes: attempt k of every session fails when k is below ``fails``."""

    def __init__(self, fails: int) -> None:
        self.fails, self.jobs = fails, 0

    def __call__(self, job: Job) -> list[AttemptResult]:
        self.jobs += 1
        s = job.session
        return [
            AttemptResult(job.method, s.protocol, s.index, k, s.robot_id, seed, k >= self.fails,
                          k >= self.fails, k >= self.fails, None, None, 4, 0.0)
            for k, seed in enumerate(s.attempt_seeds)
        ]  # fmt: skip


def test_every_fraction_trains_on_its_first_attempts_and_is_tabled(
    data: Path, tmp_path: Path
) -> None:
    runner = Runner(fails=1)
    result = data_study(config(), data, tmp_path, runner=runner, progress=False)
    index = read_index(data)
    for point, slug in zip(result.points, ("25pct", "50pct", "100pct"), strict=True):
        splits = json.loads((tmp_path / "models" / slug / "splits.json").read_text())
        assert splits["train"] == split_by_order(index, point.fraction)[0]
        assert point.checkpoint == tmp_path / "models" / slug / "best.pt"
    assert [p.attempts for p in result.points] == [4, 8, 16]
    assert runner.jobs == 3 * 2  # the servo on both repetitions, once per fraction
    rows = list(csv.reader((tmp_path / "table2.csv").open()))
    assert rows[0] == [
        "training data",
        "without replacement, first 2 (N = 4)",
        "without replacement, first 4 (N = 8)",
    ]
    names = ["25% (4 attempts)", "50% (8 attempts)", "100% (16 attempts)"]
    assert [r[0] for r in rows[1:]] == names
    assert all(r[1].startswith("50.0% [") and r[2].startswith("25.0% [") for r in rows[1:])
    assert "| 25% (4 attempts) | 50.0% [" in (tmp_path / "table2.md").read_text()
    assert (tmp_path / "data_study.png").stat().st_size > 0
    saved = json.loads((tmp_path / "study.json").read_text())
    assert [p["fraction"] for p in saved["points"]] == [0.25, 0.5, 1.0]

    # the same study again trains and evaluates nothing
    mtime = (tmp_path / "models" / "25pct" / "best.pt").stat().st_mtime_ns
    again = Runner(fails=3)
    rerun = data_study(config(), data, tmp_path, runner=again, progress=False)
    assert again.jobs == 0 and rerun.table_rates() == result.table_rates()
    assert (tmp_path / "models" / "25pct" / "best.pt").stat().st_mtime_ns == mtime
    elsewhere = config(evaluation={**EVALUATION, "workers": 2})  # where it runs may change
    assert data_study(elsewhere, data, tmp_path, runner=again, progress=False).points
    with pytest.raises(ValueError, match="of another config"):
        data_study(config(fractions=(0.5, 1.0)), data, tmp_path, runner=again, progress=False)


def test_an_evaluation_of_more_methods_is_reused_for_its_fraction(
    data: Path, tmp_path: Path
) -> None:
    cfg = config(fractions=(0.5, 1.0))
    first = data_study(cfg, data, tmp_path / "a", runner=Runner(fails=1), progress=False)
    wide = cfg.evaluation.model_copy(
        update={"methods": ["servo", "random"], "protocols": ["with", "without"]}
    )
    model = first.points[1].checkpoint
    evaluate(wide, model, tmp_path / "table1", runner=Runner(fails=2))
    runner = Runner(fails=1)
    result = data_study(
        cfg, data, tmp_path / "b", evaluations={1.0: tmp_path / "table1"}, runner=runner,
        progress=False,
    )  # fmt: skip
    assert runner.jobs == 2  # only the 50% model was evaluated
    full = result.points[1]
    assert full.checkpoint == model and {r.method for r in full.rates} == {"servo"}
    assert [(r.failures, r.n) for r in full.rates] == [(4, 4), (4, 8)]  # without only
    assert not (tmp_path / "b" / "models" / "100pct").exists()
    other = cfg.evaluation.model_copy(update={"seed": 5})
    with pytest.raises(ValueError, match="differs in seed"):
        read_rates(tmp_path / "table1" / "evaluation.json", other)


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="fractions"):
        config(fractions=(0.5, 0.25))
    with pytest.raises(ValueError, match="use no network"):
        config(evaluation={**EVALUATION, "methods": ["random"]})
    with pytest.raises(ValueError, match=r"evaluation\.cell\.camera"):
        config(evaluation={**EVALUATION, "cell": {"camera": {"width": 48, "height": 48}}})
    assert study_config("paper").evaluation.cell.camera.width == 512
    cfg = study_config("cpu", **{"train.epochs": 2, "evaluation.robots": 1})
    assert cfg.train.epochs == 2 and cfg.evaluation.methods == ["servo"]
    with pytest.raises(ConfigError, match="extra"):
        study_config("cpu", refits=2)
