"""``evaluate``: every method on the same sessions, then Table 1, its CSV, a bar plot and
``evaluation.json`` (the resolved config, the checkpoint, every session's robot, objects
and seeds, every attempt) in the output directory."""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from handeye import __version__
from handeye.baselines.policies import NEEDS_NETWORK
from handeye.config import ConfigError, check_image_size
from handeye.evaluate.config import (
    EVALUATION_FORMAT_VERSION,
    HELD_OUT_FIRST_ROBOT,
    EvaluationConfig,
)
from handeye.evaluate.protocols import (
    AttemptResult,
    JobRunner,
    Network,
    Rate,
    Session,
    failure_rates,
    make_jobs,
    plan_sessions,
    run_jobs,
)
from handeye.evaluate.report import (
    bar_plot,
    comparison_table,
    csv_table,
    differences,
    markdown_table,
)
from handeye.model.build import with_options
from handeye.model.checkpoint import Checkpoint, resolve_checkpoint
from handeye.model.predictor import resolve_inference, with_options_version
from handeye.sim.objects import object_name, object_set


@dataclass
class EvaluationResult:
    """The rates of Table 1, every attempt, and where the report files went."""

    config: EvaluationConfig
    rates: list[Rate]
    attempts: list[AttemptResult]
    sessions: list[Session]
    checkpoint: str | None = None
    model_version: str | None = None
    #: the path the network ran on (``inference`` resolved on this machine's CPU; Ray
    #: workers elsewhere resolve ``auto`` on their own)
    inference: str | None = None
    files: dict[str, Path] = field(default_factory=dict)

    def markdown(self) -> str:
        """Table 1, then the servo against each baseline where both were run."""
        table = markdown_table(self.rates, title=_title(self.config))
        comparison = comparison_table(self.rates)
        return f"{table}\n{comparison}" if comparison else table

    def to_dict(self) -> dict[str, object]:
        return {
            "format_version": EVALUATION_FORMAT_VERSION,
            "handeye_version": __version__,
            "config": self.config.model_dump(mode="json"),
            "cell": self.config.cell_config().model_dump(mode="json"),
            "checkpoint": self.checkpoint,
            "model_version": self.model_version,
            "inference": self.inference,
            "rates": [r.to_dict() for r in self.rates],
            "differences": [d.to_dict() for d in differences(self.rates)],
            "sessions": [asdict(s) for s in self.sessions],
            "attempts": [asdict(a) for a in self.attempts],
        }


def _title(config: EvaluationConfig) -> str:
    conditions = config.conditions.names()
    extra = f"; conditions: {', '.join(conditions)}" if conditions else ""
    first = config.first_robot
    held = "held out" if first >= HELD_OUT_FIRST_ROBOT else "fleet ids"
    return (
        f"Failure rates on {config.cell.objects.set} objects, robots {first}-"
        f"{first + config.robots - 1} ({held}), seed {config.seed}, 95% Wilson intervals "
        f"(success: {config.success}){extra}"
    )


def evaluate(
    config: EvaluationConfig,
    checkpoint: str | Path | Checkpoint | None,
    out_dir: str | Path,
    runner: JobRunner | None = None,
) -> EvaluationResult:
    """Run ``config.methods`` under ``config.protocols`` and write the report into
    ``out_dir``. ``checkpoint`` (file or run directory, or one loaded already) is needed
    by servo and open loop; it is read once, and every job gets the loaded network.
    ``runner`` replaces the simulated jobs (tests). Each finished session goes to
    ``out_dir/jobs.jsonl`` at once; the same evaluation again into ``out_dir`` reads those
    back and runs only the rest."""
    needs = [m for m in config.methods if m in NEEDS_NETWORK]
    ckpt: str | None = None
    version: str | None = None
    network: Network | None = None
    if needs:
        if checkpoint is None:
            raise ConfigError(f"methods {needs} need a trained network: pass a checkpoint")
        from handeye.model.checkpoint import load_checkpoint

        if isinstance(checkpoint, Checkpoint):
            path, loaded = checkpoint.path, checkpoint
        else:
            path = resolve_checkpoint(checkpoint)
            loaded = load_checkpoint(path)
        size, cam = loaded.config.image_size, config.cell.camera
        check_image_size(
            cam.width,
            cam.height,
            size,
            images=f"{path}: cell.camera",
            fix=f"set cell.camera.width/height to {size}",
        )
        ckpt, version, model = str(path), loaded.version, loaded.model
        if config.model:  # refused here, before any job, if the network does not take it
            model = with_options(model, config.model, f"{path}: model options")
            version = with_options_version(version, config.model)
        network = Network(model, version)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    catalogue = [object_name(p) for p in object_set(config.cell.objects.set)]
    sessions = plan_sessions(config, catalogue)
    started = time.time()
    # finished sessions survive a crash: a rerun into the same directory reads them back
    fingerprint = hashlib.sha256(
        json.dumps([config.model_dump(mode="json"), version], sort_keys=True).encode()
    ).hexdigest()
    attempts = run_jobs(
        make_jobs(config.methods, sessions),
        config,
        network,
        runner,
        out / "jobs.jsonl",
        fingerprint,
    )
    inference = None
    if network is not None:
        inference = resolve_inference(config.inference, torch.device("cpu"))
    result = EvaluationResult(
        config, failure_rates(attempts, config), attempts, sessions, ckpt, version, inference
    )
    files = {
        "table": out / "table1.md",
        "csv": out / "table1.csv",
        "plot": out / "failure_rates.png",
        "json": out / "evaluation.json",
    }
    files["table"].write_text(result.markdown())
    files["csv"].write_text(csv_table(result.rates))
    bar_plot(result.rates, files["plot"], title=_title(config))
    data = result.to_dict()
    data["wall_seconds"] = time.time() - started
    files["json"].write_text(json.dumps(data, indent=2))
    result.files = files
    return result
