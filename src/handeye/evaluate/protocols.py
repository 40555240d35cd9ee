"""The one protocol runner of the paper's §6: with and without replacement.

An evaluation is a list of *sessions*. A session is one bin fill on one robot followed by
a run of attempts: with replacement, grasped objects are dropped back (the success
detector's drop test does that); without replacement, after a success the lifted object
(the simulator's ground truth, :attr:`Detection.held_name`) is taken out of the bin.

Sessions, bin fills and attempt seeds are functions of (seed, protocol, session, attempt)
only (:func:`plan_sessions`), so every method meets the same robots, objects and seeds,
and the result never depends on how many workers ran it. A (method, session) pair is one
job; jobs run in this process or as Ray tasks, one cell each.

The runner works against the :class:`handeye.robot.Bin` protocol and takes the attempt
itself as a callable, so tests can inject outcomes (:func:`run_session`).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from rich.progress import Progress

from handeye.baselines.policies import NEEDS_NETWORK, Method, make_policy
from handeye.evaluate.config import EvaluationConfig, Protocol
from handeye.evaluate.stats import wilson_interval
from handeye.progress import Bar
from handeye.ray_session import ray_session
from handeye.robot import Bin
from handeye.rollout.policy import Policy
from handeye.servo.servo import GraspScorer

if TYPE_CHECKING:
    from handeye.model.build import GraspModel
    from handeye.model.config import Inference
    from handeye.model.predictor import GraspPredictor

_PROTOCOL_KEY = {"with": 1, "without": 2}


def derive_seed(seed: int, *keys: int) -> int:
    """A 32-bit seed from a base seed and integer keys (independent streams per key)."""
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1)[0])


@dataclass(frozen=True)
class Session:
    """One bin fill on one robot and the seeds of its attempts."""

    protocol: Protocol
    index: int
    robot_id: int
    objects: tuple[str, ...]
    fill_seed: int
    attempt_seeds: tuple[int, ...]

    @property
    def remove_grasped(self) -> bool:
        return self.protocol == "without"


def plan_sessions(config: EvaluationConfig, catalogue: Sequence[str]) -> list[Session]:
    """Every session of the configured protocols, from the object set ``catalogue`` (names).

    With replacement: ``attempts`` split into sessions of ``session_attempts``; without:
    one session per repetition. Session k runs on robot ``first_robot + k mod robots``.
    """
    out: list[Session] = []
    for protocol in config.protocols:
        if protocol == "with":
            w = config.with_replacement
            sizes = [w.session_attempts] * (w.attempts // w.session_attempts)
            if w.attempts % w.session_attempts:
                sizes.append(w.attempts % w.session_attempts)
            n_objects = w.objects
        else:
            wo = config.without_replacement
            sizes, n_objects = [wo.attempts] * wo.repetitions, wo.objects
        if n_objects > len(catalogue):
            raise ValueError(
                f"{protocol} replacement: {n_objects} objects per bin, but the object set "
                f"{config.cell.objects.set!r} has {len(catalogue)}"
            )
        key = _PROTOCOL_KEY[protocol]
        for s, size in enumerate(sizes):
            rng = np.random.default_rng(derive_seed(config.seed, key, s, 0))
            pick = rng.choice(len(catalogue), size=n_objects, replace=False)
            out.append(
                Session(
                    protocol=protocol,
                    index=s,
                    robot_id=config.first_robot + s % config.robots,
                    objects=tuple(catalogue[int(i)] for i in pick),
                    fill_seed=derive_seed(config.seed, key, s, 1),
                    attempt_seeds=tuple(
                        derive_seed(config.seed, key, s, 2, k) for k in range(size)
                    ),
                )
            )
    return out


@dataclass(frozen=True)
class Outcome:
    """What one attempt gave: the detector's verdict, the simulator's truth (None on a
    real robot) and the lifted object's name (ground truth, None if nothing)."""

    detected: bool
    truth: bool | None
    held_name: str | None


@dataclass(frozen=True)
class AttemptResult:
    """One evaluated attempt. ``success`` is what the tables count."""

    method: str
    protocol: str
    session: int
    attempt: int
    robot_id: int
    seed: int
    success: bool
    detected: bool
    truth: bool | None
    held_name: str | None
    removed: str | None
    objects_before: int
    seconds: float


AttemptFn = Callable[[np.random.Generator], Outcome]


def run_session(
    method: str,
    session: Session,
    bin: Bin,
    attempt: AttemptFn,
    success_from: Literal["truth", "detector"] = "truth",
    upkeep: Callable[[], object] | None = None,
) -> list[AttemptResult]:
    """Fill ``bin``, run the session's attempts with ``attempt`` (given each attempt's
    generator), remove grasped objects when the protocol says so, call ``upkeep`` (the
    cell's repairs) between attempts."""
    bin.fill(list(session.objects), session.fill_seed)
    results: list[AttemptResult] = []
    for k, seed in enumerate(session.attempt_seeds):
        before = len(bin.object_names())
        t0 = time.perf_counter()
        out = attempt(np.random.default_rng(seed))
        if success_from == "truth":
            if out.truth is None:
                raise ValueError(
                    "success='truth' needs the simulator's ground truth; use success='detector'"
                )
            success = out.truth
        else:
            success = out.detected
        removed = None
        if session.remove_grasped and success and out.held_name in bin.object_names():
            removed = out.held_name
            bin.remove_object(removed)
        if upkeep is not None:
            upkeep()
        results.append(
            AttemptResult(
                method=method,
                protocol=session.protocol,
                session=session.index,
                attempt=k,
                robot_id=session.robot_id,
                seed=seed,
                success=bool(success),
                detected=out.detected,
                truth=out.truth,
                held_name=out.held_name,
                removed=removed,
                objects_before=before,
                seconds=time.perf_counter() - t0,
            )
        )
    return results


@dataclass(frozen=True)
class Job:
    """One method on one session."""

    method: Method
    session: Session

    @property
    def key(self) -> str:
        """What names the job in a journal: method, protocol and session index."""
        return f"{self.method}/{self.session.protocol}/{self.session.index}"


def evaluated_policy(
    method: Method, scorer: GraspScorer | None, config: EvaluationConfig
) -> Policy:
    """The policy of ``method`` with the evaluation's settings for it."""
    hand_engineered = config.hand_engineered
    if config.conditions.depth_sensor is not None:
        hand_engineered = hand_engineered.model_copy(
            update={"sensor": config.conditions.depth_sensor}
        )
    return make_policy(
        method,
        scorer,
        servo=config.servo,
        open_loop=config.open_loop,
        hand_engineered=hand_engineered,
        pregrasp_height=config.pregrasp_height,
    )


@dataclass(frozen=True)
class Network:
    """The evaluated network, loaded once per evaluation (its inference options set) and
    handed to every job, which makes its own scorer of it."""

    model: GraspModel
    version: str

    def scorer(self, inference: Inference = "auto") -> GraspPredictor:
        from handeye.model.predictor import GraspPredictor

        return GraspPredictor(self.model, self.version, inference=inference)


def run_job(job: Job, config: EvaluationConfig, network: Network | None) -> list[AttemptResult]:
    """Run one job in a fresh simulated cell (what a worker does)."""
    from handeye.evaluate.conditions import PushDuringGrasp
    from handeye.rollout.episode import run_attempt
    from handeye.sim.cell import SimCell

    scorer = None
    if job.method in NEEDS_NETWORK:
        if network is None:
            raise ValueError(f"method {job.method!r} needs a checkpoint")
        scorer = network.scorer(config.inference)
    policy = evaluated_policy(job.method, scorer, config)
    cell = SimCell(job.session.robot_id, config.cell_config())
    if config.conditions.push is not None:
        policy = PushDuringGrasp(policy, cell, config.conditions.push)

    def attempt(rng: np.random.Generator) -> Outcome:
        a = run_attempt(cell, policy, rng, config.attempt, cell.held_object)
        return Outcome(a.detection.success, a.detection.lifted_truth, a.detection.held_name)

    try:
        return run_session(job.method, job.session, cell, attempt, config.success, cell.maintain)
    finally:
        cell.close()


def _ray_job(job: Job, config: EvaluationConfig, network: Network | None) -> list[AttemptResult]:
    import torch

    torch.set_num_threads(1)  # one CPU per worker: the cell and the network share it
    return run_job(job, config, network)


JobRunner = Callable[[Job], list[AttemptResult]]


def run_jobs(
    jobs: Sequence[Job],
    config: EvaluationConfig,
    network: Network | None,
    runner: JobRunner | None = None,
    journal: Path | None = None,
    fingerprint: str = "",
) -> list[AttemptResult]:
    """Run ``jobs`` in this process (``workers`` 0 or 1, or a custom ``runner``) or as Ray
    tasks on ``workers`` CPUs (one cell per task, ``network`` sent to the cluster once);
    results in job order.

    ``journal``: a JSON-lines file that gets each job's attempts as soon as the job ends;
    jobs already there under the same ``fingerprint`` (what makes the results what they
    are: config and network) are read back instead of run, so an interrupted evaluation
    goes on where it stopped."""
    earlier = read_journal(journal, fingerprint) if journal is not None else {}
    results: list[list[AttemptResult] | None] = [earlier.get(job.key) for job in jobs]
    todo = [i for i, r in enumerate(results) if r is None]
    with Bar(*Progress.get_default_columns(), transient=True) as progress:
        bar = progress.add_task(
            "evaluation sessions", total=len(jobs), completed=len(jobs) - len(todo)
        )

        def finish(i: int, attempts: list[AttemptResult]) -> None:
            results[i] = attempts
            if journal is not None:
                line = {
                    "fingerprint": fingerprint,
                    "job": jobs[i].key,
                    "attempts": [asdict(a) for a in attempts],
                }
                with journal.open("a") as f:
                    f.write(json.dumps(line) + "\n")
                    f.flush()
                    os.fsync(f.fileno())
            progress.advance(bar)

        if runner is not None or config.workers <= 1:
            run = runner or (lambda job: run_job(job, config, network))
            for i in todo:
                finish(i, run(jobs[i]))
        elif todo:
            import ray

            address = config.ray_address or None
            with ray_session(address, num_cpus=config.workers):  # no worker output here
                remote = ray.remote(num_cpus=1)(_ray_job)
                shared = ray.put(network)  # one copy of the weights for every task
                index = {remote.remote(jobs[i], config, shared): i for i in todo}
                pending = list(index)
                while pending:
                    done, pending = ray.wait(pending, num_returns=1)
                    finish(index[done[0]], ray.get(done[0]))
    return [r for batch in results if batch is not None for r in batch]


def read_journal(journal: Path, fingerprint: str) -> dict[str, list[AttemptResult]]:
    """The jobs a journal of :func:`run_jobs` holds under ``fingerprint``, by
    :attr:`Job.key`; a line cut short by a crash is ignored (that job runs again)."""
    out: dict[str, list[AttemptResult]] = {}
    if not journal.is_file():
        return out
    for text in journal.read_text().splitlines():
        try:
            line = json.loads(text)
        except json.JSONDecodeError:
            continue
        if line.get("fingerprint") == fingerprint:
            out[line["job"]] = [AttemptResult(**a) for a in line["attempts"]]
    return out


def make_jobs(methods: Sequence[Method], sessions: Sequence[Session]) -> list[Job]:
    """Every method on every session; the longest sessions first (they bound the wall
    time), methods interleaved so all of them progress together."""
    order = sorted(sessions, key=lambda s: -len(s.attempt_seeds))
    return [Job(m, s) for s in order for m in methods]


# ---------------------------------------------------------------- failure rates


@dataclass(frozen=True)
class Rate:
    """A failure rate with its 95% Wilson interval, for one method and table column."""

    method: str
    column: str
    failures: int
    n: int

    @property
    def rate(self) -> float:
        return self.failures / self.n

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.failures, self.n)

    def to_dict(self) -> dict[str, object]:
        lo, hi = self.interval
        return {
            "method": self.method,
            "column": self.column,
            "failures": self.failures,
            "n": self.n,
            "failure_rate": self.rate,
            "ci95": [lo, hi],
        }


def table_columns(config: EvaluationConfig) -> list[tuple[str, Protocol, int | None]]:
    """The table's columns: (name, protocol, first-N window or None for all attempts)."""
    cols: list[tuple[str, Protocol, int | None]] = []
    if "without" in config.protocols:
        windows = config.without_replacement.windows
        cols += [(f"without replacement, first {w}", "without", w) for w in windows]
    if "with" in config.protocols:
        cols.append(("with replacement", "with", None))
    return cols


def failure_rates(results: Sequence[AttemptResult], config: EvaluationConfig) -> list[Rate]:
    """Failure rates per method and column: without replacement over the first N attempts
    of every repetition (N x repetitions attempts), with replacement over all attempts."""
    rates = []
    for method in config.methods:
        for name, protocol, window in table_columns(config):
            mine = [
                r
                for r in results
                if r.method == method
                and r.protocol == protocol
                and (window is None or r.attempt < window)
            ]
            if mine:
                rates.append(Rate(method, name, sum(not r.success for r in mine), len(mine)))
    return rates
