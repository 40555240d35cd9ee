"""The paper's Table 2 (§6, data requirements): the network retrained on the first 12, 25,
50 and 100% of a dataset in collection order, every model evaluated on the same sessions
(without replacement by default), failure rates with 95% Wilson intervals as a table
(markdown, CSV) and a plot of failure rate against the fraction of data.

The output directory keeps every model (``models/<pct>/``) and every evaluation
(``eval/<pct>/``); the same study run again reuses what is finished (an unfinished
training run continues from its last checkpoint), so a crash loses at most the model or
the evaluation in progress.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import Field, field_validator, model_validator
from rich.console import Console

from handeye import __version__, report
from handeye.baselines.policies import NEEDS_NETWORK
from handeye.config import (
    WHERE_IT_RUNS,
    Config,
    ConfigError,
    check_image_size,
    claim_directory,
)
from handeye.data.dataset import Source, split_by_order
from handeye.data.shards import read_index
from handeye.evaluate.config import (
    EVALUATION_FORMAT_VERSION,
    EvaluationConfig,
    stored_evaluation,
)
from handeye.evaluate.evaluation import evaluate
from handeye.evaluate.protocols import JobRunner, Rate, table_columns
from handeye.evaluate.report import csv_table, markdown_table
from handeye.train.config import TrainConfig

STUDY_FORMAT_VERSION = 1
PAPER_FRACTIONS = (0.12, 0.25, 0.5, 1.0)

#: evaluation settings that never change a result (where the work runs), and the ones a
#: study may take from a wider evaluation of the same model (sessions are planned per
#: protocol, the same for every method)
_NOT_COMPARED = WHERE_IT_RUNS | {"methods", "protocols"}


def _servo_without() -> EvaluationConfig:
    return EvaluationConfig(methods=["servo"], protocols=["without"])


class StudyConfig(Config):
    """The fractions, how every model is trained, and how every model is evaluated."""

    #: the first F of the attempts in collection order, increasing, in (0, 1]
    fractions: tuple[float, ...] = PAPER_FRACTIONS
    train: TrainConfig
    #: the paper's Table 2: the servo, without replacement (first 10, 20, 30 attempts)
    evaluation: EvaluationConfig = Field(default_factory=_servo_without)

    @field_validator("evaluation", mode="before")
    @classmethod
    def _servo_by_default(cls, value: Any) -> Any:
        """An evaluation given without methods or protocols is the paper's Table 2 (not
        EvaluationConfig's defaults, every method and protocol)."""
        if isinstance(value, dict):
            value = {"methods": ["servo"], "protocols": ["without"], **value}
        return value

    @model_validator(mode="after")
    def _check(self) -> StudyConfig:
        f = self.fractions
        if not f or list(f) != sorted(set(f)) or f[0] <= 0 or f[-1] > 1:
            raise ValueError(f"fractions: expected increasing values in (0, 1], got {f}")
        free = [m for m in self.evaluation.methods if m not in NEEDS_NETWORK]
        if free:
            raise ValueError(
                f"evaluation.methods: {free} use no network, so the data cannot change them; "
                f"expected some of {sorted(NEEDS_NETWORK)}"
            )
        cam = self.evaluation.cell.camera
        check_image_size(
            cam.width,
            cam.height,
            self.train.model.image_size,
            images="evaluation.cell.camera",
            fix="the evaluated cell must render what the network (train.model) trains on",
        )
        return self


def fraction_name(fraction: float) -> str:
    """``0.125`` -> ``"12.5%"``."""
    return f"{100 * fraction:g}%"


@dataclass(frozen=True)
class StudyPoint:
    """One fraction: the attempts it trained on (validation included), the model, its
    failure rates (``Rate.method`` is the evaluated method)."""

    fraction: float
    attempts: int
    checkpoint: Path
    rates: list[Rate]

    def to_dict(self) -> dict[str, object]:
        return {
            "fraction": self.fraction,
            "attempts": self.attempts,
            "checkpoint": str(self.checkpoint),
            "rates": [r.to_dict() for r in self.rates],
        }


@dataclass
class StudyResult:
    config: StudyConfig
    points: list[StudyPoint]
    files: dict[str, Path] = field(default_factory=dict)

    def table_rates(self) -> list[Rate]:
        """The points' rates with a row per (method, fraction), as the table writers take."""
        methods = self.config.evaluation.methods
        return [
            Rate(_row_name(p, r.method, len(methods) > 1), r.column, r.failures, r.n)
            for m in methods
            for p in self.points
            for r in p.rates
            if r.method == m
        ]

    def markdown(self) -> str:
        return markdown_table(self.table_rates(), _title(self.config), rows_are=_ROWS)


_ROWS = "training data"


def _row_name(point: StudyPoint, method: str, with_method: bool) -> str:
    name = f"{fraction_name(point.fraction)} ({point.attempts} attempts)"
    return f"{method}, {name}" if with_method else name


def _title(config: StudyConfig) -> str:
    return (
        f"Failure rates after training on the first part of the data (collection order), "
        f"{config.evaluation.cell.objects.set} objects, 95% Wilson intervals "
        f"(success: {config.evaluation.success})"
    )


def read_rates(path: Path, config: EvaluationConfig) -> tuple[Path | None, list[Rate]]:
    """(checkpoint, rates of ``config``'s methods and columns) of an ``evaluation.json``
    made on the same sessions, which may hold more methods and protocols. Raises when the
    file is another evaluation's."""
    data = json.loads(path.read_text())
    if data.get("format_version") != EVALUATION_FORMAT_VERSION:
        raise ConfigError(
            f"{path}: format_version {data.get('format_version')!r}, "
            f"expected {EVALUATION_FORMAT_VERSION}"
        )
    stored = stored_evaluation(data["config"], f"{path}: config")
    theirs, mine = (c.model_dump(mode="json", exclude=_NOT_COMPARED) for c in (stored, config))
    differs = [k for k in mine if theirs[k] != mine[k]]
    for key in ("methods", "protocols"):
        lacks = sorted(set(getattr(config, key)) - set(getattr(stored, key)))
        if lacks:
            differs.append(f"{key} (lacks {lacks})")
    if differs:
        raise ConfigError(
            f"{path}: another evaluation (differs in {', '.join(differs)}); "
            "remove it or use a new output directory"
        )
    columns = {name for name, _, _ in table_columns(config)}
    rates = [
        Rate(r["method"], r["column"], r["failures"], r["n"])
        for r in data["rates"]
        if r["method"] in config.methods and r["column"] in columns
    ]
    return (None if data["checkpoint"] is None else Path(data["checkpoint"])), rates


def data_study(
    config: StudyConfig,
    data_dir: Source,
    out_dir: str | Path,
    *,
    evaluations: Mapping[float, str | Path] | None = None,
    progress: bool = True,
    runner: JobRunner | None = None,
) -> StudyResult:
    """Train on every fraction of ``data_dir`` and evaluate, into ``out_dir`` (resumable).

    ``evaluations`` maps a fraction to an evaluation directory already made of a model
    trained on that fraction with ``config.train`` (e.g. Table 1's of the final model,
    for 1.0): its checkpoint and rates are used instead of training and evaluating again.
    ``runner`` replaces the simulated evaluation jobs (tests).
    """
    from handeye.train.trainer import train_once

    out = Path(out_dir)
    claim_directory(
        out,
        "data study",
        {
            "format_version": STUDY_FORMAT_VERSION,
            "config": config.model_dump(mode="json", exclude={"evaluation": WHERE_IT_RUNS}),
            "data": str(data_dir),
        },
    )
    index = read_index(data_dir)
    console = Console(stderr=True)
    points: list[StudyPoint] = []
    for fraction in config.fractions:
        name = fraction_name(fraction)
        ids = split_by_order(index, fraction)[0]
        if not ids:
            raise ConfigError(
                f"fractions: {name} of the {index.num_rows} attempts in {data_dir} is none"
            )
        given = (evaluations or {}).get(fraction)
        if given is not None:
            source = Path(given) / "evaluation.json"
            stored, rates = read_rates(source, config.evaluation)
            if stored is None:
                raise ConfigError(f"{source}: evaluates no network; expected the {name} model's")
            checkpoint = stored
            console.print(f"data study {name}: model and rates from {source}")
        else:
            slug = name.rstrip("%") + "pct"
            console.print(f"data study {name}: training on the first {len(ids)} attempts")
            checkpoint, _ = train_once(
                config.train, data_dir, out / "models" / slug, train_attempts=ids, progress=progress
            )
            done = out / "eval" / slug / "evaluation.json"
            if done.is_file():
                stored, rates = read_rates(done, config.evaluation)
                if stored is None or stored.resolve() != checkpoint.resolve():
                    raise ConfigError(f"{done}: evaluates {stored}, not {checkpoint}")
            else:
                console.print(f"data study {name}: evaluating {checkpoint}")
                rates = evaluate(config.evaluation, checkpoint, done.parent, runner).rates
        points.append(StudyPoint(fraction, len(ids), checkpoint, rates))
    result = StudyResult(config, points)
    result.files = _write(result, out)
    return result


def _write(result: StudyResult, out: Path) -> dict[str, Path]:
    files = {
        "table": out / "table2.md",
        "csv": out / "table2.csv",
        "plot": out / "data_study.png",
        "json": out / "study.json",
    }
    rates = result.table_rates()
    files["table"].write_text(result.markdown())
    files["csv"].write_text(csv_table(rates, rows_are=_ROWS))
    fraction_plot(result.points, files["plot"], title=_title(result.config))
    files["json"].write_text(
        json.dumps(
            {
                "format_version": STUDY_FORMAT_VERSION,
                "handeye_version": __version__,
                "config": result.config.model_dump(mode="json"),
                "points": [p.to_dict() for p in result.points],
            },
            indent=2,
        )
    )
    return files


def fraction_plot(
    points: Sequence[StudyPoint], path: str | Path, title: str = "Failure rate"
) -> Path:
    """Failure rate (%) against the fraction of data (log scale), one line per method and
    table column, with 95% Wilson interval whiskers."""
    import textwrap

    x = [100 * p.fraction for p in points]
    lines = list(dict.fromkeys((r.method, r.column) for p in points for r in p.rates))
    multi = len({m for m, _ in lines}) > 1
    fig, ax = report.figure((6.5, 4.0))
    for i, (method, column) in enumerate(lines):
        got = [
            (xi, r) for xi, p in zip(x, points, strict=True) for r in p.rates
            if (r.method, r.column) == (method, column)
        ]  # fmt: skip
        dodge = 1.0 + 0.02 * (i - (len(lines) - 1) / 2)  # the whiskers side by side
        xs = [xi * dodge for xi, _ in got]
        ys = [100 * r.rate for _, r in got]
        lo = [y - 100 * r.interval[0] for y, (_, r) in zip(ys, got, strict=True)]
        hi = [100 * r.interval[1] - y for y, (_, r) in zip(ys, got, strict=True)]
        label = f"{method}: {column}" if multi else column
        ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3, label=label)
    ax.set_xscale("log")
    ax.set_xticks(x, [fraction_name(p.fraction) for p in points])
    ax.minorticks_off()
    ax.set_xlabel("training data: first part in collection order")
    ax.set_ylabel("failure rate (%)")
    ax.set_ylim(0, 100)
    ax.set_title(textwrap.fill(title, 70), fontsize=9)
    ax.legend(fontsize=8)
    return report.save_figure(fig, path)
