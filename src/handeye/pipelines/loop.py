"""The paper's collection schedule end to end (§5.2, §3.3): fitted Q iteration in practice.

Round 0 collects with random motor commands and T = 2. Before each servo round the
network is refit to all data so far, and the fleet collects with the latest network
(ε-greedy servo, ε = 0.1) while T grows towards 10; about half of all attempts are
random. After the last round the network is fitted once more to everything: that is the
loop's final model. ``rounds`` may list any sequence of random and servo rounds (the
``cpu`` recipe has two random rounds first); refits may start from the
previous network (``warm_start``; the ``cpu`` recipe uses it). Every round's
data (one dataset directory, rounds told apart by the record's ``round``), model and
metrics are kept; ``summary.md``/``summary.json`` put them in one table, and ``summary.png`` plots
the success rate by round and policy. Running the same command again continues where it
stopped.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, model_validator
from rich.console import Console
from rich.table import Table

from handeye import report
from handeye.collect.fleet import CollectConfig, collect
from handeye.config import Config
from handeye.data.shards import read_index
from handeye.evaluate.stats import wilson_interval
from handeye.ray_session import ray_session
from handeye.rollout.episode import AttemptConfig
from handeye.sim.config import CellConfig
from handeye.train.config import TrainConfig
from handeye.train.trainer import train_once

LOOP_FORMAT_VERSION = 1


class RoundSpec(Config):
    """One collection round: how many attempts, with which T and which policy."""

    attempts: int = Field(ge=1)
    steps: int = Field(ge=2, le=50)
    policy: Literal["random", "servo"]
    #: random rounds only: moves that close in on one grasp point (``--random-approach``)
    random_approach: float = Field(0.0, ge=0.0, le=1.0)
    #: random rounds only: where those moves aim (``--random-goal``; CollectConfig)
    random_goal: Literal["uniform", "objects"] = "uniform"

    @model_validator(mode="after")
    def _approach(self) -> RoundSpec:
        if self.random_approach and self.policy != "random":
            raise ValueError("random_approach: only for a round with policy 'random'")
        if self.random_goal != "uniform" and not self.random_approach:
            raise ValueError("random_goal: only for a random round with random_approach > 0")
        return self


class LoopConfig(Config):
    """The schedule and everything each round's collection and refit uses."""

    robots: int = Field(14, ge=1)
    rounds: list[RoundSpec]
    epsilon: float = Field(0.1, ge=0.0, le=1.0)
    #: each refit starts from the previous refit's network instead of from scratch (it is
    #: still fitted to all data so far); the paper does not say which it did
    warm_start: bool = False
    #: epochs of each warm-started refit (and of the final fit); None: ``train.epochs``.
    #: The first fit, from scratch, always takes ``train.epochs``
    refit_epochs: int | None = Field(None, ge=1)
    #: mixed into every round's attempt seeds (each refit's seed is ``train.seed``)
    seed: int = Field(0, ge=0)
    cell: CellConfig = CellConfig()
    train: TrainConfig
    records_per_shard: int = Field(16, ge=1)

    @model_validator(mode="after")
    def _schedule(self) -> LoopConfig:
        if self.rounds[0].policy != "random":
            raise ValueError("rounds[0].policy: the first round has no network yet; use 'random'")
        if self.refit_epochs is not None and not self.warm_start:
            raise ValueError(
                "refit_epochs: only with warm_start (a refit from scratch takes train.epochs)"
            )
        return self


def schedule(
    total: int,
    refits: int = 4,
    first_steps: int = 2,
    last_steps: int = 10,
    first_approach: float = 0.0,
) -> list[RoundSpec]:
    """The paper's shape: half of ``total`` random with T = ``first_steps``, the other half
    split over ``refits`` servo rounds whose T grows evenly to ``last_steps``.

    ``first_approach`` > 0: the first round's random moves close in on one point (the
    ``cpu`` recipe's exploration, short moves down to the table like the servo's)."""
    if total < 2 * refits:
        raise ValueError(f"schedule: total attempts {total} too few for {refits} refits")
    random_half = total // 2
    rounds = [
        RoundSpec(
            attempts=random_half, steps=first_steps, policy="random", random_approach=first_approach
        )
    ]
    for r in range(1, refits + 1):
        steps = round(first_steps + (last_steps - first_steps) * r / refits)
        rounds.append(
            RoundSpec(attempts=_share(total - random_half, refits, r), steps=steps, policy="servo")
        )
    return rounds


def scale_rounds(rounds: list[RoundSpec], total: int) -> list[RoundSpec]:
    """``rounds`` with ``total`` attempts in all, each round's share of them kept (largest
    remainders rounded up, at least one each) and its T, policy and approach unchanged:
    a preset's schedule at another size."""
    if total < len(rounds):
        raise ValueError(f"expected at least {len(rounds)} attempts, one per round, got {total}")
    weights = [r.attempts for r in rounds]
    exact = [total * w / sum(weights) for w in weights]
    counts = [max(1, int(x)) for x in exact]
    by_remainder = sorted(range(len(rounds)), key=lambda i: int(exact[i]) - exact[i])
    for i in by_remainder[: max(0, total - sum(counts))]:
        counts[i] += 1
    while sum(counts) > total:  # the rounds raised to one came out of the largest
        counts[counts.index(max(counts))] -= 1
    return [r.model_copy(update={"attempts": n}) for r, n in zip(rounds, counts, strict=True)]


def _share(n: int, parts: int, r: int) -> int:
    """Part r (1-based) of n split into ``parts`` near-equal whole parts."""
    return n // parts + (1 if r <= n % parts else 0)


def run_loop(
    config: LoopConfig, out_dir: str | Path, ray_address: str | None = None, progress: bool = True
) -> list[dict[str, Any]]:
    """Run (or continue) the schedule into ``out_dir``; returns the summary rows."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(
        json.dumps(
            {"format_version": LOOP_FORMAT_VERSION, "loop": config.model_dump(mode="json")},
            indent=2,
        )
    )
    with ray_session(ray_address):  # one Ray session for every round (the fleet's)
        return _rounds(config, out, progress)


def _rounds(config: LoopConfig, out: Path, progress: bool) -> list[dict[str, Any]]:
    data = out / "data"
    rows: list[dict[str, Any]] = []
    checkpoint: Path | None = None
    metrics: dict[str, float] = {}
    for r, spec in enumerate(config.rounds):
        if spec.policy == "servo":
            run = out / "models" / f"round{r}"
            checkpoint, metrics = train_once(
                _refit(config, checkpoint),
                data,
                run,
                init=_init(config, checkpoint),
                progress=progress,
            )
        collect(
            CollectConfig(
                robots=config.robots,
                attempts=spec.attempts,
                round=r,
                seed=config.seed,
                attempt=AttemptConfig(steps=spec.steps),
                cell=config.cell,
                checkpoint=str(checkpoint) if spec.policy == "servo" else None,
                epsilon=config.epsilon,
                random_approach=spec.random_approach,
                random_goal=spec.random_goal,
                records_per_shard=config.records_per_shard,
            ),
            data,
            progress=progress,
        )
        rows.append(_row(data, r, spec, metrics if spec.policy == "servo" else {}))
        _write_summary(out, rows)
    final, metrics = train_once(
        _refit(config, checkpoint),
        data,
        out / "models" / "final",
        init=_init(config, checkpoint),
        progress=progress,
    )
    rows.append({"round": "final", "model": str(final), **_metric_cols(metrics)})
    _write_summary(out, rows)
    return rows


def _init(config: LoopConfig, previous: Path | None) -> Path | None:
    return previous if config.warm_start else None


def _refit(config: LoopConfig, previous: Path | None) -> TrainConfig:
    """The train config of a fit: ``refit_epochs`` when it starts from ``previous``."""
    if _init(config, previous) is None or config.refit_epochs is None:
        return config.train
    return config.train.model_copy(update={"epochs": config.refit_epochs})


def _metric_cols(metrics: dict[str, float]) -> dict[str, Any]:
    """AUC is undefined (NaN) on a one-class validation set: reported as missing."""

    def value(key: str) -> float | None:
        v = metrics.get(key)
        return None if v is None or math.isnan(v) else v

    return {"val_auc": value("auc"), "val_accuracy": value("accuracy")}


def _row(data: Path, r: int, spec: RoundSpec, metrics: dict[str, float]) -> dict[str, Any]:
    index = read_index(data)
    rounds = index.column("round").to_pylist()
    labels = [
        lab for lab, rr in zip(index.column("label").to_pylist(), rounds, strict=True) if rr == r
    ]
    return {
        "round": r,
        "attempts": len(labels),
        "T": spec.steps,
        "policy": spec.policy
        + (f" (approach {spec.random_approach})" if spec.random_approach else "")
        + (f" (goal {spec.random_goal})" if spec.random_goal != "uniform" else ""),
        "success_rate": sum(labels) / len(labels) if labels else None,
        **_metric_cols(metrics),
    }


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def _write_summary(out: Path, rows: list[dict[str, Any]]) -> None:
    (out / "summary.json").write_text(json.dumps(rows, indent=2))
    cols = ["round", "attempts", "T", "policy", "success_rate", "val_auc", "val_accuracy"]
    table = report.markdown_table([cols, *([_fmt(row.get(c)) for c in cols] for row in rows)])
    (out / "summary.md").write_text(
        "Collection success rate per round; validation AUC/accuracy of the model that "
        "collected it (held-out robots and objects).\n\n" + table
    )
    success_plot(rows, out / "summary.png", title=f"loop {out}")
    shown = Table(title=f"loop {out}")
    for c in cols:
        shown.add_column(c)
    for row in rows:
        shown.add_row(*(_fmt(row.get(c)) for c in cols))
    Console(stderr=True).print(shown)


def success_plot(rows: list[dict[str, Any]], path: Path, title: str = "") -> Path:
    """Collection success rate (%) by round, one marker per policy, with 95% Wilson
    interval whiskers: the servo's rounds against the random rounds beside them."""
    fig, ax = report.figure((6.5, 3.8))
    done = [r for r in rows if isinstance(r["round"], int) and r["success_rate"] is not None]
    for policy in dict.fromkeys(r["policy"] for r in done):
        got = [r for r in done if r["policy"] == policy]
        k = [round(r["success_rate"] * r["attempts"]) for r in got]
        ys = [100 * r["success_rate"] for r in got]
        bounds = [wilson_interval(ki, r["attempts"]) for ki, r in zip(k, got, strict=True)]
        err = [
            [y - 100 * lo for y, (lo, _) in zip(ys, bounds, strict=True)],
            [100 * hi - y for y, (_, hi) in zip(ys, bounds, strict=True)],
        ]
        label = policy + (" (T = 2)" if got[0]["round"] == 0 else "")
        ax.errorbar(
            [r["round"] for r in got],
            ys,
            yerr=err,
            marker="o",
            capsize=3,
            linestyle="-" if policy == "servo" else ":",
            label=label,
        )
    ax.set_xticks([r["round"] for r in done], [f"{r['round']}\nT={r['T']}" for r in done])
    ax.set_xlabel("round")
    ax.set_ylabel("collection success (%)")
    ax.set_ylim(bottom=0)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    return report.save_figure(fig, path)
