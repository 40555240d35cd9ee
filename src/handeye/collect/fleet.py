"""A fleet of simulated robots collecting grasp attempts (paper §5.2): one Ray actor per
robot, each holding its own :class:`~handeye.sim.cell.SimCell` and its own shard writer.

- Work split: attempt ``i`` (0..N-1) of a round belongs to robot ``i mod R``, so raising N
  never moves an attempt to another robot.
- Ids and seeds are functions of (round, robot, attempt): :func:`episode_id`,
  :func:`attempt_seed`. A resumed attempt has the same id and seed as it would have had in
  an uninterrupted run, but not necessarily the same bin contents or actuation noise: the
  cell's state (objects swapped every K attempts, its noise generator) depends on what
  that robot process did before. The seed drives the attempt's own choices (start pose,
  random commands, the ε draws); objects and variation are recorded with every attempt.
- Resume: episode ids already in the output directory are skipped, so the same command
  again continues to N without duplicates.
- Faults: every actor writes small shards itself (temporary name, then rename), and its
  replies say when its buffer reached the disk. A robot whose worker dies (or whose attempt
  raises) is re-created; the attempts it had not written yet are re-queued, after
  checking the robot's shards on disk. A robot that fails more than ``max_restarts``
  times stops the collection with its last error. Robots that Ray cannot place (a lost
  node's robots with no CPU left for them) stop it after ``placement_timeout`` seconds
  without a reply, naming them, instead of waiting forever.
- A cluster: before any attempt, every node with CPUs must read a marker the driver
  wrote into the output directory (:func:`handeye.collect.nodes.nodes_not_seeing`).
- The driver only sees small :class:`AttemptSummary` replies; images never leave the
  actor. Ray is imported when a collection starts, not with this module.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import Field, model_validator

from handeye import __version__
from handeye.collect.nodes import MARKER_PREFIX, nodes_not_seeing
from handeye.config import (
    Config,
    ConfigError,
    check_image_size,
    config_over,
    drop_retired,
    load_config,
)
from handeye.data.shards import episode_ids, list_shards, read_index, shard_config
from handeye.errors import HandeyeError
from handeye.ray_session import ray_session
from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.servo.servo import RETIRED_KEYS as SERVO_RETIRED
from handeye.servo.servo import ServoConfig
from handeye.sim.config import CellConfig

if TYPE_CHECKING:
    from ray.actor import ActorHandle

COLLECT_FORMAT_VERSION = 1
"""Version of the collection metadata stored in every shard (``handeye.config``)."""

NEW_CELL = "new cell"  # an upkeep entry: the robot's cell was replaced

#: the removed switches of the config's blocks (:func:`handeye.config.drop_retired`)
RETIRED_KEYS: dict[str, Any] = {"servo": SERVO_RETIRED}

#: settings that must match the shards a round already has for a rerun to continue it
_SAME_ROUND = (
    "robots",
    "seed",
    "attempt",
    "cell",
    "checkpoint",
    "random_approach",
    "random_goal",
    "epsilon",
    "servo",
)


class CollectError(RuntimeError, HandeyeError):
    """A collection that cannot start or cannot go on (bad output, a robot failing)."""


class CollectConfig(Config):
    """One collection round of the fleet."""

    #: R robots, ids first_robot..first_robot+R-1; each is one Ray actor with its own cell
    robots: int = Field(14, ge=1, le=100_000)
    #: the first robot's id: machines that collect into one directory each take their own
    #: ids (robot k's camera, lighting and wear are drawn from k, its attempts' ids carry it)
    first_robot: int = Field(0, ge=0, le=100_000)
    #: N: attempts of these robots in this round; a rerun into the same directory continues
    #: to N
    attempts: int = Field(ge=0)
    round: int = Field(0, ge=0)
    #: mixed into every attempt's seed (with round, robot and attempt index)
    seed: int = Field(0, ge=0)
    attempt: AttemptConfig = AttemptConfig()
    cell: CellConfig = CellConfig()
    #: a checkpoint file (or a training run directory: its best.pt): ε-greedy servo policy
    #: with that network; None: random motor commands
    checkpoint: str | None = None
    #: the random policy's approach fraction (:class:`handeye.servo.RandomPolicy`); 0:
    #: every target uniform in the workspace
    random_approach: float = Field(0.0, ge=0.0, le=1.0)
    #: where the random policy's closing-in moves aim: a point uniform on the table, or the
    #: centre of an object the hand-engineered planner's perception finds in a depth image
    #: (exploration aimed at objects: :func:`handeye.baselines.policies.object_goal`)
    random_goal: Literal["uniform", "objects"] = "uniform"
    #: ε of the ε-greedy servo policy (one decision in ten at random in the paper)
    epsilon: float = Field(0.1, ge=0.0, le=1.0)
    servo: ServoConfig = ServoConfig()
    #: small shards: a killed robot loses (and redoes) at most this many attempts
    records_per_shard: int = Field(16, ge=1)
    #: how often one robot may fail (worker died, attempt raised) before collection stops
    max_restarts: int = Field(3, ge=0)
    #: calls queued per robot: with 2, the next attempt waits in the robot's queue while
    #: one runs, so that no robot idles for the round trip to the driver (replies are
    #: still handled in order); more where that round trip is long (a cluster)
    queued_calls: int = Field(2, ge=1)
    #: Ray CPUs reserved per robot actor; None: the cluster's CPUs shared evenly, at most 1
    cpus_per_robot: float | None = Field(None, gt=0.0)
    #: seconds robots may wait for Ray to place them (a lost node's robots, no CPU free)
    #: while no robot replies, before the collection stops naming them
    placement_timeout: float = Field(300.0, gt=0.0)

    @model_validator(mode="after")
    def _goal_closes_in(self) -> CollectConfig:
        if self.random_goal != "uniform" and (self.checkpoint or not self.random_approach):
            raise ValueError(
                f"random_goal: {self.random_goal!r} aims the random policy's closing-in "
                "moves; it needs random_approach > 0 and no checkpoint"
            )
        return self

    @property
    def policy(self) -> str:
        """The policy name recorded with each attempt."""
        return "random" if self.checkpoint is None else "servo"


def collect_config(
    attempts: int,
    *,
    robots: int | None = None,
    first_robot: int | None = None,
    steps: int | None = None,
    round: int | None = None,
    checkpoint: str | Path | None = None,
    epsilon: float | None = None,
    cell: CellConfig | None = None,
    cell_path: str | Path | None = None,
    records_per_shard: int | None = None,
    cpus_per_robot: float | None = None,
    random_approach: float | None = None,
    random_goal: str | None = None,
    objects: str | None = None,
    seed: int | None = None,
    **overrides: Any,
) -> CollectConfig:
    """A :class:`CollectConfig` from the command line's options (None: the default) and
    dotted ``overrides`` (e.g. ``**{"attempt.detector.drop_wait": 0.5}``). The cell is
    ``cell`` (a recipe's: ``--cell-preset``; None: the defaults) with the YAML file at
    ``cell_path`` on top and then ``objects``."""
    if epsilon is not None and checkpoint is None:
        raise ConfigError("epsilon: only used by the servo policy; pass a checkpoint as well")
    if random_approach is not None and checkpoint is not None:
        raise ConfigError("random_approach: only used by the random policy; drop the checkpoint")
    given = {
        "attempts": attempts,
        "robots": robots,
        "first_robot": first_robot,
        "attempt.steps": steps,
        "round": round,
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "epsilon": epsilon,
        "records_per_shard": records_per_shard,
        "cpus_per_robot": cpus_per_robot,
        "random_approach": random_approach,
        "random_goal": random_goal,
        "seed": seed,
    }
    values: dict[str, Any] = {k: v for k, v in given.items() if v is not None}
    cell_over = {} if objects is None else {"objects.set": objects}
    base = (cell or CellConfig()).model_dump()
    values["cell"] = config_over(CellConfig, base, cell_path, cell_over).model_dump()
    return load_config(CollectConfig, None, **values, **overrides)


def episode_id(round: int, robot: int, attempt: int, seed: int = 0) -> str:
    """The id of attempt ``attempt`` (global index in its round) of ``robot``; a nonzero
    collection ``seed`` leads it, so that datasets collected with different seeds can be
    trained on together."""
    head = f"s{seed}-" if seed else ""
    return f"{head}r{round}-robot{robot:03d}-{attempt:08d}"


def attempt_seed(seed: int, round: int, robot: int, attempt: int) -> int:
    """The seed of one attempt: the same in every run, whatever ran before it."""
    return int(np.random.SeedSequence([seed, round, robot, attempt]).generate_state(1)[0])


def shard_prefix(round: int, robot: int) -> str:
    """File-name prefix of a robot's shards in a round (the writer appends ``-...``)."""
    return f"r{round}-robot{robot:03d}"


@dataclass(frozen=True)
class AttemptSummary:
    """What a robot reports per attempt. ``written``: this attempt and every earlier one
    of this robot process are in shards on disk (``shards``: those written now);
    ``upkeep``: what the cell's maintenance after the attempt did (swap, repairs).
    ``seconds``/``cpu_seconds``: the call's wall and process CPU time in the robot's
    process, ``write_seconds`` the part spent encoding and writing the record (what
    ``benchmarks/collect.py`` splits the fleet's time by); ``node``: the Ray node the
    robot runs on (empty outside Ray)."""

    attempt: int
    episode_id: str
    robot_id: int
    label: int
    written: bool
    shards: list[str]
    pid: int
    upkeep: list[str] = field(default_factory=list)  # what the cell's maintenance did
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    write_seconds: float = 0.0
    node: str = ""


@dataclass(frozen=True)
class CollectSummary:
    """The outcome of :func:`collect`. ``new``: attempts this run wrote; ``skipped``:
    already in the directory; ``shards``/``bytes``: shards this run wrote."""

    out_dir: str
    round: int
    attempts: int
    new: int
    skipped: int
    successes: int
    restarts: int
    seconds: float
    new_cells: int = 0  # cells replaced because they could not be repaired
    shards: list[str] = field(default_factory=list)
    bytes: int = 0

    @property
    def success_rate(self) -> float:
        return self.successes / self.new if self.new else float("nan")

    @property
    def attempts_per_second(self) -> float:
        return self.new / self.seconds if self.seconds > 0 else float("nan")

    @property
    def bytes_per_attempt(self) -> float:
        return self.bytes / self.new if self.new else float("nan")

    def to_dict(self) -> dict[str, object]:
        out = asdict(self)
        out.pop("shards")
        out["shard_count"] = len(self.shards)
        out["success_rate"] = self.success_rate
        out["attempts_per_second"] = self.attempts_per_second
        out["bytes_per_attempt"] = self.bytes_per_attempt
        return out

    def summary(self) -> str:
        return (
            f"{self.out_dir}: round {self.round}, {self.attempts} attempts "
            f"({self.new} new, {self.skipped} already there), success rate "
            f"{self.success_rate:.1%}, {self.attempts_per_second:.2f} attempts/s, "
            f"{self.bytes_per_attempt / 1e3:.1f} kB/attempt, {self.restarts} restarts, "
            f"{self.new_cells} new cells"
        )


# ---------------------------------------------------------------- the robot (a Ray actor)


class RobotWorker:
    """One robot: a simulated cell, its policy and its shard writer (run as a Ray actor)."""

    def __init__(self, robot_id: int, config: CollectConfig, out_dir: str) -> None:
        from handeye.data.shards import ShardWriter
        from handeye.sim.cell import SimCell

        self.robot_id = robot_id
        self.config = config
        self.node = _node_id()
        self.cell = SimCell(robot_id, config.cell)
        self.policy, self.model_version = _make_policy(config)
        self.writer = ShardWriter(
            out_dir,
            shard_metadata(config),
            prefix=shard_prefix(config.round, robot_id),
            records_per_shard=config.records_per_shard,
        )

    def pid(self) -> int:
        return os.getpid()

    def attempt(self, index: int) -> AttemptSummary:
        start, start_cpu = time.perf_counter(), time.process_time()
        cfg, cell, k = self.config, self.cell, self.robot_id
        seed = attempt_seed(cfg.seed, cfg.round, k, index)
        eid = episode_id(cfg.round, k, index, cfg.seed)
        objects = cell.object_names()
        attempt = run_attempt(
            cell,
            self.policy,
            np.random.default_rng(seed),
            cfg.attempt,
            cell.held_object,
            cell,
        )
        record = attempt.record(
            episode_id=eid,
            robot_id=k,
            attempt=index,
            round=cfg.round,
            seed=seed,
            policy=cfg.policy,
            objects=objects,
            variation=cell.variation.to_dict(),
            model_version=self.model_version,
            epsilon=cfg.epsilon if cfg.checkpoint is not None else 0.0,
            extra=cell.calibration().to_extra(),
        )
        before, write_start = len(self.writer.paths), time.perf_counter()
        self.writer.write(record)
        write_seconds = time.perf_counter() - write_start
        written = [str(p) for p in self.writer.paths[before:]]
        upkeep = self._maintain(seed)
        return AttemptSummary(
            index,
            eid,
            k,
            record.label,
            bool(written),
            written,
            os.getpid(),
            upkeep,
            seconds=time.perf_counter() - start,
            cpu_seconds=time.process_time() - start_cpu,
            write_seconds=write_seconds,
            node=self.node,
        )

    def _maintain(self, seed: int) -> list[str]:
        """The cell's upkeep between attempts. A cell that cannot repair itself (e.g. an
        object that keeps falling through the floor) is replaced by a new cell of the same
        robot with a fresh draw of objects (from ``seed``), so the robot goes on."""
        from handeye.sim.cell import SimCell, SimulationError

        try:
            return self.cell.maintain()
        except SimulationError as e:
            self.cell.close()
            self.cell = SimCell(self.robot_id, self.config.cell)
            rng = np.random.default_rng([seed, 0xCE11])
            self.cell.fill(self.cell.sample_object_names(rng), seed=int(rng.integers(2**31)))
            return [f"{NEW_CELL} after {type(e).__name__}: {e}"]

    def close(self) -> list[str]:
        """Flush the buffer; returns the shards written by this call."""
        before = len(self.writer.paths)
        self.writer.close()
        return [str(p) for p in self.writer.paths[before:]]


def _has_worker(actor: ActorHandle) -> bool:
    """Whether Ray has given ``actor`` a worker process (which may still be starting), or
    has not placed it yet. Ray's own actor table says so (``ray._private.state``: no public
    API does without the dashboard); where that private API has changed, False."""
    try:
        from ray._private.state import actors

        return bool(actors(actor._actor_id.hex()).get("Pid"))
    except (ImportError, AttributeError, KeyError, TypeError):
        return False


def _node_id() -> str:
    import ray

    return ray.get_runtime_context().get_node_id() if ray.is_initialized() else ""


def _make_policy(config: CollectConfig) -> tuple[Any, str | None]:
    from handeye.baselines.policies import object_goal
    from handeye.rollout.policy import EpsilonGreedy, RandomPolicy
    from handeye.servo.servo import ServoPolicy

    if config.checkpoint is None:
        goal = object_goal() if config.random_goal == "objects" else None
        return RandomPolicy(approach=config.random_approach, goal=goal), None
    from handeye.model.predictor import GraspPredictor

    predictor = GraspPredictor.from_checkpoint(config.checkpoint)
    return EpsilonGreedy(ServoPolicy(predictor, config.servo), config.epsilon), predictor.version


def shard_metadata(config: CollectConfig) -> dict[str, Any]:
    """What every shard of a collection stores as ``handeye.config``."""
    return {
        "source": "handeye.collect",
        "format_version": COLLECT_FORMAT_VERSION,
        "handeye_version": __version__,
        "collect": config.model_dump(mode="json"),
    }


# ---------------------------------------------------------------- checks before starting


def _check_out_dir(out_dir: str | Path) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise CollectError(f"--out {out}: expected a dataset directory, but it is a file")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CollectError(f"--out {out}: cannot create the dataset directory: {e}") from e
    if not os.access(out, os.W_OK):
        raise CollectError(f"--out {out}: the dataset directory is not writable")
    return out


def _resolve_checkpoint(config: CollectConfig) -> CollectConfig:
    """The checkpoint as an absolute file path, checked against the cell's camera."""
    if config.checkpoint is None:
        return config
    from handeye.model.checkpoint import load_checkpoint, resolve_checkpoint

    path = resolve_checkpoint(config.checkpoint)
    size = load_checkpoint(path).config.image_size
    cam = config.cell.camera
    check_image_size(
        cam.width,
        cam.height,
        size,
        images=f"checkpoint {path}: cell.camera",
        fix="collect with a cell preset of that image size",
    )
    return config.model_copy(update={"checkpoint": str(path.resolve())})


def _round_shards(out: Path, round: int, robot: int | None = None) -> list[Path]:
    prefix = f"r{round}-robot" if robot is None else f"{shard_prefix(round, robot)}-"
    return [p for p in list_shards(out) if p.name.startswith(prefix)]


def _check_same_round(out: Path, config: CollectConfig) -> None:
    """A rerun continues a round only with the settings that round was collected with."""
    shards = _round_shards(out, config.round)
    if not shards:
        return
    stored = shard_config(shards[0]).get("collect")
    if not isinstance(stored, dict):
        raise CollectError(f"{shards[0]}: no 'collect' settings in its metadata")
    # a switch removed since holds the behaviour that remains, or no rerun can match it
    stored = drop_retired(stored, RETIRED_KEYS, f"{shards[0]}: collect")
    new = config.model_dump(mode="json")
    # a setting newer than the shard is missing from it: the shard ran as at its default
    defaults = CollectConfig(attempts=0).model_dump(mode="json")
    differ = [k for k in _SAME_ROUND if stored.get(k, defaults[k]) != new[k]]
    if differ:
        raise CollectError(
            f"{out}: round {config.round} was collected with other settings of {differ} "
            f"(see {shards[0].name}); rerun with those, or use another --round or --out"
        )


def _check_seeded_ids(out: Path, config: CollectConfig, done: set[str]) -> None:
    """A round collected with a nonzero seed before attempt ids carried it cannot be
    continued: its ids would not be recognised, and its attempts would be made again."""
    if config.seed and any(eid.startswith(f"r{config.round}-robot") for eid in done):
        raise CollectError(
            f"{out}: round {config.round} holds attempt ids without its seed {config.seed} "
            "(collected before ids carried the seed); continue it with the version that "
            "made it, or collect into another --out"
        )


def _check_nodes_see(out: Path) -> None:
    """Every node that can run a robot must see ``out`` at the same path."""
    unseen = nodes_not_seeing(out)
    if unseen:
        raise CollectError(
            f"--out {out}: {'; '.join(unseen)} (the marker {MARKER_PREFIX}* the driver wrote "
            "there); every node must see --out at the same path, a shared filesystem mounted "
            "there, or be left out of the cluster"
        )


# ---------------------------------------------------------------- the driver


def collect(
    config: CollectConfig,
    out_dir: str | Path,
    ray_address: str | None = None,
    progress: bool = True,
    on_attempt: Callable[[AttemptSummary], None] | None = None,
) -> CollectSummary:
    """Run (or continue) one collection round: ``config.attempts`` attempts in total, spread
    over ``config.robots`` Ray actors, written as shards into ``out_dir``.

    Uses the running Ray instance if there is one, else connects to ``ray_address`` or
    starts a local one (all of this machine's CPUs; shut down again at the end).
    ``on_attempt`` sees every robot's reply as it arrives. The summary's ``seconds`` count
    from the fleet's start (robots starting included, Ray's own start not).
    """
    out = _check_out_dir(out_dir)
    config = _resolve_checkpoint(config)
    _check_same_round(out, config)
    done = episode_ids(out)
    _check_seeded_ids(out, config, done)
    todo: dict[int, deque[int]] = {config.first_robot + j: deque() for j in range(config.robots)}
    for i in range(config.attempts):
        k = config.first_robot + i % config.robots
        if episode_id(config.round, k, i, config.seed) not in done:
            todo[k].append(i)
    queued = sum(len(q) for q in todo.values())
    result: dict[str, Any] = dict(out_dir=str(out), round=config.round, attempts=config.attempts)
    if not queued:
        return CollectSummary(
            **result, new=0, skipped=config.attempts, successes=0, restarts=0, seconds=0.0
        )

    with ray_session(ray_address, num_cpus=os.cpu_count()):
        _check_nodes_see(out.resolve())  # a cluster: before any attempt
        start = time.perf_counter()  # after Ray's start: the fleet's own time
        fleet = _Fleet(config, out.resolve(), todo, progress, on_attempt)
        with _sigterm_interrupts():
            fleet.run()
    new = len(fleet.durable)
    if new != queued:  # every queued attempt must have reached a shard
        raise CollectError(f"{out}: {queued} attempts queued but {new} written (a bug)")
    return CollectSummary(
        **result,
        new=new,
        skipped=config.attempts - queued,
        successes=sum(fleet.labels.values()),
        restarts=sum(fleet.restarts.values()),
        seconds=time.perf_counter() - start,
        new_cells=fleet.new_cells,
        shards=fleet.shards,
        bytes=sum(Path(p).stat().st_size for p in fleet.shards),
    )


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM (a scheduler, ``kill``) raises KeyboardInterrupt while collecting, so that
    the robots write their buffers and Ray shuts down before the process exits."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


_CLOSE = -1  # the attempt index of a robot's final close() call


class _Fleet:
    """The driver's bookkeeping: ``calls[k]``: robot k's calls in flight, oldest first
    (at most ``queued_calls``); ``pending[k]``: attempts given to robot k's current
    process and not yet known to be on disk, in the order given; ``starting[k]``: the
    first call of robot k's process while it has not answered (Ray has not placed it, or
    its worker is starting); ``replied``: when any call last answered."""

    def __init__(
        self,
        config: CollectConfig,
        out: Path,
        todo: dict[int, deque[int]],
        progress: bool,
        on_attempt: Callable[[AttemptSummary], None] | None,
    ) -> None:
        import ray

        self.config, self.out, self.todo, self.on_attempt = config, out, todo, on_attempt
        total = ray.cluster_resources().get("CPU", 1.0)
        share = config.cpus_per_robot or min(1.0, total / config.robots)
        self.cpus = max(math.floor(share * 1e4) / 1e4, 1e-4)  # Ray's resource granularity
        self.actor_class: Any = ray.remote(num_cpus=self.cpus, max_restarts=0)(RobotWorker)
        self.actors: dict[int, ActorHandle] = {}
        self.starting: dict[int, Any] = {}
        self.replied = time.perf_counter()
        self.calls: dict[int, deque[tuple[Any, int]]] = {k: deque() for k in todo}
        self.pending: dict[int, list[int]] = {k: [] for k in todo}
        self.labels: dict[int, int] = {}
        self.durable: set[int] = set()
        self.restarts: dict[int, int] = {k: 0 for k in todo}
        self.shards: list[str] = []
        self.new_cells = 0
        self.queued = sum(len(q) for q in todo.values())
        self.progress = progress

    def run(self) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        skipped = self.config.attempts - self.queued
        self.bar = Progress(
            TextColumn(f"collect round {self.config.round}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]:.2f} attempts/s, success {task.fields[success]}"),
            TextColumn("restarts {task.fields[restarts]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            disable=not self.progress,
        )
        self.t0 = self.logged = time.perf_counter()
        finished = False
        with self.bar:
            self.task = self.bar.add_task(
                "collect",
                total=self.config.attempts,
                completed=skipped,
                rate=0.0,
                success="-",
                restarts=0,
            )
            try:
                for k in self.todo:
                    if self.todo[k]:
                        self.actors[k] = self._spawn(k)
                        self._submit(k)
                while any(self.calls.values()):
                    self._receive()
                finished = True
            finally:
                self._stop(flush=not finished)

    def _spawn(self, k: int) -> ActorHandle:
        actor = self.actor_class.remote(k, self.config, str(self.out))
        self.starting[k] = actor.pid.remote()  # answers once Ray has placed and built it
        return actor

    def _submit(self, k: int) -> None:
        """Queue robot k's next calls: attempts while it has any, then its close()."""
        actor, calls = self.actors[k], self.calls[k]
        while len(calls) < self.config.queued_calls and not (calls and calls[-1][1] == _CLOSE):
            if self.todo[k]:
                i = self.todo[k].popleft()
                self.pending[k].append(i)
                calls.append((actor.attempt.remote(i), i))
            else:
                calls.append((actor.close.remote(), _CLOSE))

    def _receive(self) -> None:
        """Wait for replies and handle every one that is ready (one wait per batch), each
        robot's in the order they were asked for."""
        import ray

        refs = [ref for calls in self.calls.values() for ref, _ in calls]
        refs += self.starting.values()
        timeout = None
        if self.starting:  # robots not up yet: wait for a reply only so long
            timeout = max(0.0, self.replied + self.config.placement_timeout - time.perf_counter())
        if not ray.wait(refs, num_returns=1, timeout=timeout)[0]:
            if not any(_has_worker(self.actors[k]) for k in self.starting):
                raise self._unplaced()
            self.replied = time.perf_counter()  # one is starting (a loaded node): wait on
            return
        self.replied = time.perf_counter()
        ready = set(ray.wait(refs, num_returns=len(refs), timeout=0)[0])
        for k, ref in list(self.starting.items()):
            if ref in ready:
                del self.starting[k]
        for k, calls in self.calls.items():
            while calls and calls[0][0] in ready:
                self._handle(k)
        self._show()

    def _handle(self, k: int) -> None:
        import ray
        from ray.exceptions import RayActorError, RayTaskError

        ref, i = self.calls[k].popleft()
        try:
            reply = ray.get(ref)
        except (RayActorError, RayTaskError) as e:
            self._restart(k, e)
            self._submit(k)
            return
        if i == _CLOSE:
            self.shards += reply
            self._written(k, len(self.pending[k]))
            ray.kill(self.actors.pop(k))
            self.starting.pop(k, None)  # answered before its close, in any case
            return
        self.labels[i] = reply.label
        self.shards += reply.shards
        if reply.written:  # attempt i and every one given before it
            self._written(k, self.pending[k].index(i) + 1)
        for note in reply.upkeep:
            if note.startswith(NEW_CELL):
                self.new_cells += 1
                self.bar.console.print(f"robot {k}: {note}")
        self._submit(k)
        if self.on_attempt is not None:
            self.on_attempt(reply)

    def _unplaced(self) -> CollectError:
        """The robots Ray has not placed (no worker process), while no robot replied for
        ``placement_timeout``."""
        import ray

        robots = sorted(self.starting)
        names = f"robot{'s' if len(robots) > 1 else ''} {', '.join(map(str, robots))}"
        alive = [n for n in ray.nodes() if n.get("Alive")]
        total = sum(n.get("Resources", {}).get("CPU", 0.0) for n in alive)
        free = ray.available_resources().get("CPU", 0.0)
        return CollectError(
            f"{names} cannot be placed: each needs {self.cpus:g} CPU, and none started in "
            f"{self.config.placement_timeout:g} s while no robot replied (the cluster: "
            f"{len(alive)} alive node{'s' if len(alive) != 1 else ''}, {total:g} CPU, "
            f"{free:g} free); the attempts written are kept in {self.out}: add a node or free "
            "CPUs, then run the same command again"
        )

    def _written(self, k: int, n: int) -> None:
        """The first ``n`` pending attempts of robot k are on disk."""
        self.durable.update(self.pending[k][:n])
        del self.pending[k][:n]

    def _restart(self, k: int, error: Exception) -> None:
        """Replace robot k's process; re-queue what it had not written to disk."""
        import ray

        self.restarts[k] += 1
        if self.restarts[k] > self.config.max_restarts:
            raise CollectError(
                f"robot {k} failed {self.restarts[k]} times (max_restarts "
                f"{self.config.max_restarts}); last error: {error}"
            ) from error
        ray.kill(self.actors[k], no_restart=True)
        shards = _round_shards(self.out, self.config.round, k)
        on_disk = set(read_index(shards).column("episode_id").to_pylist()) if shards else set()
        r = self.config.round
        seed = self.config.seed
        lost = [i for i in self.pending[k] if episode_id(r, k, i, seed) not in on_disk]
        self.durable |= set(self.pending[k]) - set(lost)
        for i in lost:
            self.labels.pop(i, None)
        self.todo[k].extendleft(reversed(lost))
        self.pending[k] = []
        self.calls[k].clear()  # the dead process's later calls: their attempts re-queued
        self.actors[k] = self._spawn(k)
        why = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        self.bar.console.print(
            f"robot {k}: worker failed ({type(error).__name__}: {why[:120]}); restarted, "
            f"{len(lost)} unwritten attempts re-queued"
        )

    def _show(self) -> None:
        n = len(self.labels)
        now = time.perf_counter()
        completed = self.config.attempts - self.queued + n
        rate = n / max(now - self.t0, 1e-9)
        success = f"{sum(self.labels.values()) / n:.1%}" if n else "-"
        restarts = sum(self.restarts.values())
        self.bar.update(
            self.task, completed=completed, rate=rate, success=success, restarts=restarts
        )
        if self.progress and not self.bar.console.is_terminal and now - self.logged > 60:
            self.logged = now  # no live bar in a log file: a line a minute instead
            self.bar.console.print(
                f"{completed}/{self.config.attempts} attempts, {rate:.2f} attempts/s, "
                f"success {success}, restarts {restarts}, new cells {self.new_cells}"
            )

    def _stop(self, flush: bool) -> None:
        """Release the actors; after a failure, first let them write their buffers."""
        import ray
        from ray.exceptions import GetTimeoutError, RayError

        if flush:  # a robot never placed has nothing to write (nor would it answer)
            closing: list[Any] = [
                a.close.remote() for k, a in self.actors.items() if k not in self.starting
            ]
            for ref in closing:  # each after its robot's attempt in flight
                # a dead robot has nothing left to write; the original error follows
                with contextlib.suppress(RayError, GetTimeoutError):
                    self.shards += ray.get(ref, timeout=120)
        for actor in self.actors.values():
            ray.kill(actor)
        self.actors = {}
