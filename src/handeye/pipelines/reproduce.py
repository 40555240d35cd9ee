"""The whole paper in one command (``handeye reproduce``): the collection schedule and its
final model, Table 1 (every method, both protocols), Table 2 (the data study), a GIF of a
servo attempt, and one ``report.md`` that puts them beside the paper's numbers.

Stages and what marks them done (a rerun skips those; the loop, Table 1 and the data
study also continue inside a stage, from their last finished shard, session or model):

1. ``loop/``: :func:`handeye.pipelines.loop.run_loop`; done when ``models/final`` is
   trained. Its final model (all the data) is the model of Table 1 and the 100% point of
   Table 2, as in the paper, where the two rows are the same.
2. ``table1/``: :func:`handeye.evaluate.evaluate`; done with ``evaluation.json``.
3. ``study/``: :func:`handeye.evaluate.study.data_study`, the same train config as the
   loop's refits and the same sessions as Table 1; done with ``study.json``.
4. ``servo/``: :func:`handeye.pipelines.servo.run_servo`; done with ``summary.json``.

Then ``report.md``, written every time from the stages' files.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from pydantic import Field, model_validator
from rich.console import Console

from handeye import __version__, report
from handeye.config import WHERE_IT_RUNS, Config, check_image_size, claim_directory, merge
from handeye.evaluate.config import EvaluationConfig, Protocol
from handeye.evaluate.evaluation import evaluate
from handeye.evaluate.study import PAPER_FRACTIONS, StudyConfig, data_study, fraction_name
from handeye.model.config import with_inference_options
from handeye.pipelines.loop import LoopConfig, run_loop
from handeye.pipelines.servo import run_servo
from handeye.ray_session import ray_session
from handeye.sim.config import CellConfig

REPRODUCE_FORMAT_VERSION = 1


class ReproduceConfig(Config):
    """Everything the pipeline does; written to ``config.json`` in the output directory."""

    name: str = "custom"  # the preset it came from
    loop: LoopConfig
    #: Table 1: every method on the novel objects, both protocols
    evaluation: EvaluationConfig
    #: Table 2: the servo retrained on these fractions, evaluated with these protocols
    #: (the sessions of Table 1's evaluation)
    fractions: tuple[float, ...] = PAPER_FRACTIONS
    study_protocols: tuple[Protocol, ...] = ("without",)
    #: servo attempts drawn as GIFs (the paper's Fig. 3)
    gif_attempts: int = Field(1, ge=1)

    @model_validator(mode="after")
    def _check(self) -> ReproduceConfig:
        cam = self.loop.cell.camera
        check_image_size(
            cam.width,
            cam.height,
            self.loop.train.model.image_size,
            images="loop.cell.camera",
            fix="the fleet must record what the network trains on (loop.train.model)",
        )
        extra = sorted(set(self.study_protocols) - set(self.evaluation.protocols))
        if extra:
            raise ValueError(
                f"study_protocols: {extra} not in evaluation.protocols "
                f"{self.evaluation.protocols}; Table 2 reuses Table 1's sessions"
            )
        self.study()  # the fractions, and the evaluated camera against the network
        # refused now, not once the loop has run
        with_inference_options(self.loop.train.model, self.evaluation.model, "evaluation.model")
        return self

    def study(self) -> StudyConfig:
        """Table 2: the loop's train config, Table 1's evaluation of the servo alone."""
        evaluation = {
            **self.evaluation.model_dump(),
            "methods": ["servo"],
            "protocols": list(self.study_protocols),
        }
        return StudyConfig(
            fractions=self.fractions,
            train=self.loop.train,
            evaluation=EvaluationConfig.model_validate(evaluation),
        )


# ---------------------------------------------------------------- the pipeline


class _Stages:
    """Numbered stages with progress lines; each stage's time kept in ``stages.json``."""

    def __init__(self, out: Path, total: int) -> None:
        self.path, self.total, self.k = out / "stages.json", total, 0
        self.seconds: dict[str, float] = (
            json.loads(self.path.read_text()) if self.path.is_file() else {}
        )
        self.console = Console(stderr=True)

    def run(self, name: str, what: str, done: Path, work: Callable[[], object]) -> None:
        """Run ``work`` unless ``done`` exists; ``done`` must exist afterwards."""
        self.k += 1
        head = f"[bold]stage {self.k}/{self.total}: {name}[/bold]"
        if done.exists():
            self.console.print(f"{head}: done before ({done}), skipped")
            return
        self.console.print(f"{head}: {what}")
        t0 = time.perf_counter()
        work()
        if not done.exists():
            raise RuntimeError(f"stage {name!r} finished without writing {done}")
        self.seconds[name] = time.perf_counter() - t0
        self.path.write_text(json.dumps(self.seconds, indent=2))
        self.console.print(f"{head}: done in {self.seconds[name]:.1f} s")


def run_reproduce(
    config: ReproduceConfig,
    out_dir: str | Path,
    ray_address: str | None = None,
    progress: bool = True,
) -> Path:
    """Run (or continue) every stage into ``out_dir``; returns ``report.md``."""
    out = Path(out_dir)
    claim_directory(
        out,
        "reproduction",
        {
            "format_version": REPRODUCE_FORMAT_VERSION,
            "config": config.model_dump(mode="json", exclude={"evaluation": WHERE_IT_RUNS}),
        },
    )
    loop_dir, table1, study, servo = out / "loop", out / "table1", out / "study", out / "servo"
    final_run = loop_dir / "models" / "final" / "result.json"
    stages = _Stages(out, total=4)
    attempts = sum(r.attempts for r in config.loop.rounds)
    needed = not final_run.is_file() or config.evaluation.workers > 1
    # one Ray session for every stage that uses it (the fleet, parallel evaluations)
    with ray_session(ray_address, needed=needed):
        stages.run(
            "collect and train",
            f"{attempts} attempts by {config.loop.robots} robots, "
            f"{sum(r.policy == 'servo' for r in config.loop.rounds)} refits, then the final model "
            f"-> {loop_dir}",
            final_run,
            lambda: run_loop(config.loop, loop_dir, ray_address, progress),
        )
        final = Path(json.loads(final_run.read_text())["best"])
        stages.run(
            "Table 1",
            f"{', '.join(config.evaluation.methods)} with the final model -> {table1}",
            table1 / "evaluation.json",
            lambda: evaluate(config.evaluation, final, table1),
        )
        stages.run(
            "Table 2",
            f"the servo trained on the first {', '.join(map(fraction_name, config.fractions))}"
            f" of the data -> {study}",
            study / "study.json",
            lambda: data_study(
                config.study(),
                loop_dir / "data",
                study,
                evaluations={1.0: table1},
                progress=progress,
            ),
        )
        cell = config.evaluation.cell_config().model_dump()
        objects = {"objects": {"per_bin": config.evaluation.with_replacement.objects}}
        stages.run(
            "servo GIF",
            f"{config.gif_attempts} servo attempt(s) drawn as in Fig. 3 -> {servo}",
            servo / "summary.json",
            lambda: run_servo(
                final,
                servo,
                attempts=config.gif_attempts,
                steps=config.evaluation.attempt.steps,
                cell_config=CellConfig.model_validate(merge(cell, objects)),
                servo_config=config.evaluation.servo,
                seed=config.evaluation.seed,
            ),
        )
    written = write_report(config, out, stages.seconds)
    stages.console.print(f"report: {written}")
    return written


# ---------------------------------------------------------------- the report

# The paper's failure rates (real robots, §6), to compare the shape against.
PAPER_TABLE1 = """| method | first 10 | first 20 | first 30 | with replacement |
|---|---|---|---|---|
| random | 67.5% | 70.0% | 72.5% | 69% |
| hand-designed | 32.5% | 35.0% | 50.8% | 35% |
| open loop | 27.5% | 38.7% | 33.7% | 43% |
| our method | 10.0% | 17.5% | 17.5% | 20% |
"""
PAPER_TABLE2 = """| data | first 10 | first 20 | first 30 |
|---|---|---|---|
| 12% | 52.5% | 45.0% | 47.5% |
| 25% | 30.0% | 32.5% | 36.7% |
| 50% | 25.0% | 22.5% | 25.0% |
| 100% | 10.0% | 17.5% | 17.5% |
"""


def write_report(config: ReproduceConfig, out: Path, seconds: dict[str, float]) -> Path:
    """``report.md`` from the stages' files in ``out`` (links relative to it)."""
    gifs = sorted((out / "servo").glob("attempt_*/attempt.gif"))
    servo = json.loads((out / "servo" / "summary.json").read_text())["attempts"]
    loop, cell = config.loop, config.loop.cell.camera
    ev = config.evaluation
    total = sum(seconds.values())
    lines = [
        f"# Levine et al. 2016 reproduced in simulation (preset `{config.name}`)",
        "",
        f"handeye {__version__}; resolved config in `config.json`. Collection: "
        f"{sum(r.attempts for r in loop.rounds)} attempts by {loop.robots} robots, "
        f"{cell.width}x{cell.height} images, T = {', '.join(str(r.steps) for r in loop.rounds)} "
        f"over the rounds. Evaluation: {ev.cell.objects.set} objects, success from the "
        f"{'simulator' if ev.success == 'truth' else 'success detector'}, "
        f"{ev.with_replacement.attempts} attempts with replacement, "
        f"{ev.without_replacement.repetitions} x {ev.without_replacement.attempts} without.",
        "",
        report.markdown_table(
            [
                ("stage", "seconds"),
                *((name, f"{s:.0f}") for name, s in seconds.items()),
                ("all stages", f"{total:.0f}"),
            ]
        ),
        "## Data collection and refits",
        "",
        (out / "loop" / "summary.md").read_text(),
        "## Table 1: failure rates of every method",
        "",
        (out / "table1" / "table1.md").read_text(),
        "![Table 1](table1/failure_rates.png)",
        "",
        "The paper's (real robots):",
        "",
        PAPER_TABLE1,
        "## Table 2: failure rates against the amount of data",
        "",
        (out / "study" / "table2.md").read_text(),
        "![Table 2](study/data_study.png)",
        "",
        "The paper's (without replacement):",
        "",
        PAPER_TABLE2,
        "## A servo attempt (Fig. 3)",
        "",
        "CEM samples coloured by predicted success (red 0 to green 1), the chosen command "
        "in white.",
        "",
        *(
            f"![attempt {a['attempt']}]({gif.relative_to(out)}) "
            f"{'success' if a['success'] else 'failure'}, {a['steps']} steps"
            for gif, a in zip(gifs, servo, strict=True)
        ),
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
