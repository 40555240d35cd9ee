"""The one trainer: fits g(I_t, v_t) to grasp samples, with validation, checkpoints and
exact resume. Each step minimises the network's own loss (``loss`` of
:mod:`handeye.model.objective`'s batch); the trainer knows no architecture.

A run directory holds ``config.json`` (resolved :class:`TrainConfig`, format versions,
data summary), ``splits.json`` (train/val episode ids), ``last.pt`` and ``best.pt``
(best = lowest validation loss) and ``tb/`` (TensorBoard scalars).

Training uses random crops, validation centre crops (the predictor's preprocessing).
Resuming restores weights, optimizer, scheduler, the crop RNG, the global torch RNG and
the epoch/step counters; the sampler's per-epoch permutation is a function of (seed,
epoch), so a resumed run skips exactly the batches it had seen and continues as if
uninterrupted.

Multi-GPU: launched by ``torchrun`` (``WORLD_SIZE``/``RANK``/``LOCAL_RANK`` set), the
network's loss is wrapped in DDP and each rank reads its shard of the permutation (the same
split as ``DistributedSampler``, which cannot start mid-epoch); rank 0 validates,
logs and writes checkpoints. bfloat16 autocast is used on CUDA when ``amp`` is set.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import torch
import torch.distributed as dist
from numpy.typing import NDArray
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from torch.utils.data import DataLoader, Dataset, Sampler

from handeye.config import check_image_size
from handeye.data.dataset import (
    GraspSamples,
    Sample,
    Source,
    image_size,
    split_by_object,
    split_by_order,
    split_by_robot,
)
from handeye.data.shards import read_index
from handeye.errors import HandeyeError
from handeye.model.build import GraspModel, build_model, network_class
from handeye.model.checkpoint import (
    CHECKPOINT_FORMAT_VERSION,
    Checkpoint,
    init_weights,
    load_checkpoint,
    resolve_checkpoint,
    save_checkpoint,
)
from handeye.model.objective import Batch, Loss, Objective, make_batch
from handeye.progress import Bar
from handeye.train.config import TRAIN_FORMAT_VERSION, TrainConfig, stored_config
from handeye.train.metrics import classification_metrics, log_loss, roc_auc

if TYPE_CHECKING:
    from torch.utils.tensorboard import SummaryWriter

# fields a resumed run may change: only how long it runs and how it reports
RESUMABLE_CHANGES = frozenset({"epochs", "num_workers", "log_every", "checkpoint_every"})


_TRAIN_STATE_KEYS = ("progress", "optimizer", "scheduler", "crop_rng", "torch_rng")


class TrainError(ValueError, HandeyeError):
    """Data, a run directory or a config that the trainer cannot use as given."""


@dataclass
class TrainResult:
    """What a run produced; ``metrics`` are the best epoch's validation metrics."""

    out_dir: Path
    best: Path
    last: Path
    step: int
    epoch: int
    metrics: dict[str, float]
    history: list[dict[str, float]] = field(default_factory=list)


class ResumableSampler(Sampler[int]):
    """A permutation seeded by (seed, epoch), sharded over ranks like
    ``DistributedSampler`` (padded by wrap-around), that can start ``skip`` samples in."""

    def __init__(self, n: int, seed: int, rank: int = 0, world_size: int = 1) -> None:
        self.n, self.seed, self.rank, self.world_size = n, seed, rank, world_size
        self.per_rank = math.ceil(n / world_size)
        self.epoch, self.skip = 0, 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.epoch, self.skip = epoch, skip

    def __iter__(self) -> Iterator[int]:
        g = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        perm = torch.randperm(self.n, generator=g).tolist()
        perm += perm[: self.per_rank * self.world_size - self.n]
        return iter(perm[self.rank :: self.world_size][self.skip :])

    def __len__(self) -> int:
        return max(0, self.per_rank - self.skip)


@dataclass
class _Dist:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed() -> _Dist:
    """Join the torchrun process group when WORLD_SIZE > 1; single process otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Dist()
    d = _Dist(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))
    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return d


def _device(d: _Dist, device: str | None) -> torch.device:
    if device is not None:
        return torch.device(device)
    if torch.cuda.is_available():
        torch.cuda.set_device(d.local_rank)
        return torch.device("cuda", d.local_rank)
    return torch.device("cpu")


class _Objective(nn.Module):
    """A network's own loss (``net.loss``) as a module's forward: what DDP wraps, since it
    syncs the gradients of what its wrapper's forward computed."""

    def __init__(self, net: GraspModel) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, batch: Batch, objective: Objective, generator: torch.Generator | None
    ) -> Loss:
        return self.net.loss(batch, objective, generator)


def train_step(
    loss_of: Callable[[Batch, Objective, torch.Generator | None], Loss],
    optimizer: torch.optim.Optimizer,
    batch: Batch,
    objective: Objective,
    amp: bool = False,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One optimizer step on ``batch`` of the loss ``loss_of`` gives (a network's
    ``loss``, or the trainer's DDP-wrapped module of it; ``generator`` draws its random
    choices) -> (success loss, logits (B,)), both detached."""
    with torch.autocast(batch.images.device.type, dtype=torch.bfloat16, enabled=amp):
        loss = loss_of(batch, objective, generator)
    optimizer.zero_grad(set_to_none=True)
    loss.total.backward()
    optimizer.step()
    return loss.success.detach(), loss.logits.detach()


def validation_metrics(
    model: GraspModel,
    data: Dataset[Sample],
    batch_size: int,
    device: torch.device,
    bins: int = 10,
    groups: Mapping[str, NDArray[np.bool_]] | None = None,
) -> dict[str, float]:
    """Validation metrics of ``model`` on ``data`` with centre crops (eval mode):
    :func:`classification_metrics` and ``base_loss`` (the log loss of always predicting
    the set's own positive rate, the score to beat); for :class:`GraspSamples` also the
    AUC of the last steps (``auc_final``) and of the others (``auc_moving``, where only
    the motor command says where the gripper will close), and the pointer network's
    ``pixel_error`` and ``yaw_error`` where it has them. ``groups``: sample masks of
    named subsets, each scored the same way under ``"<name>/"``."""
    model.eval()
    probs, labels = [], []
    errors: dict[str, list[NDArray[np.float32]]] = {}
    crop = model.config.crop_size
    loader = DataLoader(data, batch_size=batch_size, shuffle=False)
    with torch.inference_mode():
        for items in loader:
            batch = make_batch(items, crop, device, None)
            probs.append(torch.sigmoid(model(batch.images, batch.motions).float()).cpu().numpy())
            labels.append(batch.labels.cpu().numpy())
            for name, off in model.estimate_errors(batch).items():
                errors.setdefault(name, []).append(off.float().cpu().numpy())
    p = np.concatenate(probs) if probs else np.zeros(0)
    y_ = np.concatenate(labels) if labels else np.zeros(0)
    steps = getattr(data, "final_step", None)  # GraspSamples and views of one
    final = steps() if callable(steps) else None
    metrics = _metrics(p, y_, final, bins)
    for name, parts in errors.items():  # pixels off in the crop; degrees of yaw off
        values = np.concatenate(parts)
        if np.isfinite(values).any():
            metrics[name] = float(np.nanmean(values))
    for name, mask in (groups or {}).items():
        sub = _metrics(p[mask], y_[mask], None if final is None else final[mask], bins)
        metrics |= {f"{name}/{k}": v for k, v in sub.items()}
    return metrics


def _metrics(
    p: NDArray[np.float64], y: NDArray[np.float64], final: NDArray[np.bool_] | None, bins: int
) -> dict[str, float]:
    metrics = classification_metrics(p, y, bins)
    metrics["base_loss"] = log_loss(np.full_like(y, y.mean()), y) if y.size else math.nan
    if final is not None:
        metrics["auc_final"] = roc_auc(p[final], y[final])
        metrics["auc_moving"] = roc_auc(p[~final], y[~final])
    return metrics


def _shown(key: str) -> bool:
    """Whether an epoch's console line shows ``key`` (all of it is in TensorBoard and the
    history): everything but the counters, and of a validation group only its AUC."""
    return key not in ("epoch", "step", "seconds") and (key.count("/") < 2 or key.endswith("/auc"))


def _progress(enabled: bool) -> Bar:
    return Bar(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeRemainingColumn(),
        disable=not enabled,
        transient=False,
    )


def _check_resume(config: TrainConfig, stored: dict[str, Any] | None, path: Path) -> None:
    if stored is None:
        raise TrainError(f"{path}: no train_config in the checkpoint; cannot resume from it")
    old = stored_config(stored, f"{path}: train_config").model_dump()
    new = config.model_dump()
    diff = {k: (old[k], new[k]) for k in new if old[k] != new[k] and k not in RESUMABLE_CHANGES}
    if diff:
        raise TrainError(
            f"{path}: the run was trained with a different config; (run, now): {diff}. "
            f"Only {sorted(RESUMABLE_CHANGES)} may change on --resume"
        )


@dataclass
class _Run:
    """A run's state between optimizer steps: what ``last.pt`` records of it (weights,
    optimizer, scheduler, RNGs, counters, best so far, history) and what writes it."""

    config: TrainConfig
    net: GraspModel
    model: nn.Module  # ``net``'s loss as a module (:class:`_Objective`), or its DDP wrapper
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    crop_rng: torch.Generator
    #: the moving average of ``net``'s weights (``ema_decay``), or None
    average: AveragedModel | None = None
    #: the run started from another run's weights (``init``), not from scratch
    from_init: bool = False
    epoch: int = 0
    step: int = 0
    step_in_epoch: int = 0
    best_loss: float | None = None
    best_metrics: dict[str, float] = field(default_factory=dict)
    history: list[dict[str, float]] = field(default_factory=list)

    @property
    def evaluated(self) -> GraspModel:
        """The weights that are validated and saved: the average's, else the net's."""
        if self.average is None:
            return self.net
        return cast(GraspModel, self.average.module)

    def save(self, path: Path) -> None:
        """The checkpoint of this state (the format :func:`_setup` resumes from)."""
        progress_state = {
            "epoch": self.epoch,
            "step_in_epoch": self.step_in_epoch,
            "best_loss": self.best_loss,
            "best_metrics": self.best_metrics,
            "history": self.history,
            "from_init": self.from_init,
        }
        state = {
            "progress": json.dumps(progress_state),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "crop_rng": self.crop_rng.get_state(),
            "torch_rng": torch.get_rng_state(),
        }
        if self.average is not None:  # the checkpoint's model is the average
            state["weights"] = self.net.state_dict()
        save_checkpoint(
            path,
            self.evaluated,
            step=self.step,
            train_config=self.config.to_json(),
            train_state=state,
        )


def _resume_state(config: TrainConfig, last_path: Path) -> Checkpoint:
    """The checkpoint a resumed run continues from, checked against ``config``."""
    if not last_path.is_file():
        raise TrainError(
            f"{last_path}: nothing to resume (no last checkpoint in {last_path.parent})"
        )
    ckpt = load_checkpoint(last_path, expected=config.model)
    _check_resume(config, ckpt.train_config, last_path)
    missing = sorted(set(_TRAIN_STATE_KEYS) - set(ckpt.train_state))
    if missing:
        raise TrainError(f"{last_path}: train_state lacks {missing}; cannot resume from it")
    return ckpt


def _ema(config: TrainConfig, warmup: bool) -> Callable[..., None]:
    """The moving average's update: ``config.ema_decay``, warmed up if ``warmup``."""
    if not warmup:
        return cast(Callable[..., None], get_ema_multi_avg_fn(config.ema_decay))

    def update(averaged: list[torch.Tensor], current: list[torch.Tensor], n: torch.Tensor) -> None:
        decay = min(config.ema_decay, (1 + float(n)) / (10 + float(n)))
        get_ema_multi_avg_fn(decay)(averaged, current, n)

    return update


def _setup(
    config: TrainConfig,
    last_path: Path,
    d: _Dist,
    dev: torch.device,
    resume: bool,
    init: str | Path | None,
) -> _Run:
    """A new run's state (seeded; ``init``'s weights if given), or the resumed one's."""
    torch.manual_seed(config.seed)
    net = build_model(config.model)
    if init is not None and not resume:
        net.load_state_dict(init_weights(resolve_checkpoint(init), config.model))
    crop_rng = torch.Generator().manual_seed(config.seed * 1_000 + d.rank)
    ckpt = _resume_state(config, last_path) if resume else None
    from_init = init is not None
    if ckpt is not None:
        net = ckpt.model
        from_init = bool(json.loads(ckpt.train_state["progress"]).get("from_init", False))
    net.to(dev)
    average = None
    if config.ema_decay:
        # the warm-up is for untrained weights: from --init's the average starts at once
        warmup = config.ema_warmup and not from_init
        average = AveragedModel(net, multi_avg_fn=_ema(config, warmup), use_buffers=True)
        if ckpt is not None:  # the checkpoint holds the average; the net trains on
            net.load_state_dict(ckpt.train_state["weights"])
            average.n_averaged.fill_(max(1, ckpt.step))  # the updates so far (warm-up)
    model: nn.Module = _Objective(net)
    if d.world_size > 1:
        ids = [d.local_rank] if dev.type == "cuda" else None
        model = nn.parallel.DistributedDataParallel(model, device_ids=ids)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=config.lr_decay)
    run = _Run(config, net, model, optimizer, scheduler, crop_rng, average, from_init)
    if ckpt is not None:
        ts = ckpt.train_state
        optimizer.load_state_dict(ts["optimizer"])
        scheduler.load_state_dict(ts["scheduler"])
        crop_rng.set_state(ts["crop_rng"])
        torch.set_rng_state(ts["torch_rng"])
        s = json.loads(ts["progress"])
        run.epoch, run.step, run.step_in_epoch = s["epoch"], ckpt.step, s["step_in_epoch"]
        run.best_loss, run.best_metrics = s["best_loss"], s["best_metrics"]
        run.history = s["history"]
    return run


def _open_run_dir(
    out: Path, run: _Run, d: _Dist, run_info: dict[str, Any] | None, resume: bool
) -> SummaryWriter | None:
    """Rank 0: ``config.json`` written and the TensorBoard writer (a resumed run's later
    scalars purged); other ranks: None."""
    if not d.main:
        return None
    out.mkdir(parents=True, exist_ok=True)
    info = {
        "format_version": TRAIN_FORMAT_VERSION,
        "checkpoint_format_version": CHECKPOINT_FORMAT_VERSION,
        "config": run.config.model_dump(mode="json"),
        "world_size": d.world_size,
        **(run_info or {}),
    }
    (out / "config.json").write_text(json.dumps(info, indent=2, sort_keys=True))
    from torch.utils.tensorboard import SummaryWriter  # slow to import: only when used

    return SummaryWriter(str(out / "tb"), purge_step=run.step if resume else None)


@dataclass
class _Epoch:
    """One pass's running sums (what its history row reports) and whether it stopped
    at ``max_steps``."""

    loss_sum: float = 0.0
    hits: float = 0.0
    seen: int = 0
    stopped: bool = False


@dataclass
class _Loop:
    """What every epoch of a run uses and does not change."""

    train_set: Dataset[Sample]
    sampler: ResumableSampler
    dev: torch.device
    d: _Dist
    writer: SummaryWriter | None
    max_steps: int | None
    last_path: Path


def _train_epoch(run: _Run, loop: _Loop, bar: Bar) -> _Epoch:
    """The rest of epoch ``run.epoch`` (from ``run.step_in_epoch``), a ``last.pt`` every
    ``checkpoint_every`` steps; stops early at ``max_steps``."""
    config, dev = run.config, loop.dev
    loop.sampler.set_epoch(run.epoch, skip=run.step_in_epoch * config.batch_size)
    loader = DataLoader(
        loop.train_set,
        batch_size=config.batch_size,
        sampler=loop.sampler,
        num_workers=config.num_workers,
        pin_memory=dev.type == "cuda",
    )
    task = bar.add_task(
        f"epoch {run.epoch + 1}/{config.epochs}",
        total=math.ceil(loop.sampler.per_rank / config.batch_size),
        completed=run.step_in_epoch,
        info="",
    )
    amp = config.amp and dev.type == "cuda"
    run.model.train()
    e = _Epoch()
    for items in loader:
        batch = make_batch(items, config.model.crop_size, dev, run.crop_rng)
        y = batch.labels
        loss, logits = train_step(run.model, run.optimizer, batch, config, amp, run.crop_rng)
        if run.average is not None:
            run.average.update_parameters(run.net)
        run.step += 1
        run.step_in_epoch += 1
        e.loss_sum += float(loss) * len(y)
        e.hits += float(((logits > 0).float() == y).sum())
        e.seen += len(y)
        bar.update(task, advance=1, info=f"loss {e.loss_sum / e.seen:.4f}")
        if loop.writer is not None and run.step % config.log_every == 0:
            loop.writer.add_scalar("train/loss_step", float(loss), run.step)
        if loop.max_steps is not None and run.step >= loop.max_steps:
            e.stopped = True
            break
        if config.checkpoint_every and run.step % config.checkpoint_every == 0 and loop.d.main:
            run.save(loop.last_path)
    return e


def _validate(
    run: _Run,
    e: _Epoch,
    val_set: Dataset[Sample] | None,
    dev: torch.device,
    val_groups: Mapping[str, NDArray[np.bool_]] | None,
    seconds: float,
) -> tuple[dict[str, float], dict[str, float]]:
    """(the epoch's history row, its validation metrics): counters, lr, the training
    sums, ``val/``-prefixed metrics of ``val_set`` (none without one)."""
    config = run.config
    row = {
        "epoch": float(run.epoch),
        "step": float(run.step),
        "seconds": seconds,  # wall, this run
        "lr": run.optimizer.param_groups[0]["lr"],
    }
    if e.seen:
        row |= {"train/loss": e.loss_sum / e.seen, "train/accuracy": e.hits / e.seen}
    val = (
        validation_metrics(
            run.evaluated, val_set, config.batch_size, dev, config.ece_bins, val_groups
        )
        if val_set
        else {}
    )
    row |= {f"val/{k}": v for k, v in val.items()}
    return row, val


def _log_epoch(run: _Run, row: dict[str, float], writer: SummaryWriter, console: Console) -> None:
    """The row's finite scalars to TensorBoard, its short form to the console."""
    for k, value in row.items():
        if k not in ("epoch", "step") and math.isfinite(value):
            writer.add_scalar(k, value, run.step)
    writer.flush()
    console.print(
        f"epoch {run.epoch}/{run.config.epochs} step {run.step}: "
        + " ".join(f"{k} {v:.4f}" for k, v in row.items() if _shown(k))
    )


def _checkpoint(run: _Run, row: dict[str, float], val: dict[str, float], out: Path) -> None:
    """``best.pt`` when the epoch's score (validation loss, else training loss) is the
    lowest so far, then ``last.pt``."""
    score = val.get("loss", row.get("train/loss", math.inf))
    if run.best_loss is None or score < run.best_loss:
        run.best_loss, run.best_metrics = score, val
        run.save(out / "best.pt")
    run.save(out / "last.pt")


def fit(
    config: TrainConfig,
    train_set: Dataset[Sample],
    val_set: Dataset[Sample] | None,
    out_dir: str | Path,
    *,
    resume: bool = False,
    init: str | Path | None = None,
    max_steps: int | None = None,
    progress: bool = True,
    device: str | None = None,
    run_info: dict[str, Any] | None = None,
    val_groups: Mapping[str, NDArray[np.bool_]] | None = None,
) -> TrainResult:
    """Train on any dataset of :class:`~handeye.data.dataset.Sample` items (images at
    ``config.model.image_size``) and write the run to ``out_dir``.

    ``max_steps`` stops after that many optimizer steps in total (saving ``last.pt``),
    e.g. for a time-boxed refit; ``resume`` continues the run in ``out_dir``. ``init``: a
    checkpoint (file or run directory) of the same model config whose weights a new run
    starts from, with a fresh optimizer (fine-tuning). ``val_groups``: named sample masks
    over ``val_set``, each also scored on its own.
    """
    out = Path(out_dir)
    d = _init_distributed()
    dev = _device(d, device)
    last_path, best_path = out / "last.pt", out / "best.pt"
    n_train = len(train_set)  # type: ignore[arg-type]
    if n_train == 0:
        raise TrainError(f"{out}: the training set is empty")
    if last_path.exists() and not resume:
        raise TrainError(f"{out}: already holds a run (last.pt); pass --resume or a new --out")
    run = _setup(config, last_path, d, dev, resume, init)
    writer = _open_run_dir(out, run, d, run_info, resume)
    sampler = ResumableSampler(n_train, config.seed, d.rank, d.world_size)
    loop = _Loop(train_set, sampler, dev, d, writer, max_steps, last_path)
    started = time.perf_counter()
    trained = run.history[-1].get("seconds", 0.0) if run.history else 0.0
    console = Console()
    stopped = False
    with _progress(progress and d.main) as bar:
        while run.epoch < config.epochs and not stopped:
            e = _train_epoch(run, loop, bar)
            stopped = e.stopped
            if stopped:
                break
            run.scheduler.step()
            run.epoch += 1
            run.step_in_epoch = 0
            if writer is not None:  # rank 0: validate, log, checkpoint
                seconds = trained + time.perf_counter() - started
                row, val = _validate(run, e, val_set, dev, val_groups, seconds)
                run.history.append(row)
                _log_epoch(run, row, writer, console)
                _checkpoint(run, row, val, out)
            if d.world_size > 1:
                dist.barrier()
    if d.main:
        if stopped:
            run.save(last_path)
        if not best_path.exists():  # stopped before the first epoch ended
            run.save(best_path)
        if writer is not None:
            writer.close()
    return TrainResult(
        out, best_path, last_path, run.step, run.epoch, run.best_metrics, run.history
    )


def train_val_split(
    index: Any, config: TrainConfig, train_attempts: Sequence[str] | None
) -> tuple[list[str], list[str], dict[str, list[str]]]:
    """(train ids, val ids, val groups): validation = validation robots or validation
    objects; the groups are ``held_out_robots`` (every attempt of a validation robot) and
    ``novel_objects`` (validation objects on the training robots)."""
    robots = sorted(set(index.column("robot_id").to_pylist()))
    val_robots = config.val_robots
    if val_robots is None:
        val_robots = robots[-1:] if len(robots) >= 2 else []
    by_robot: set[str] = set(split_by_robot(index, val_robots)[1]) if val_robots else set()
    by_object: set[str] = set()
    if config.val_objects:
        by_object = set(split_by_object(index, config.val_objects, seed=config.seed)[1])
    val = by_robot | by_object
    ids = index.column("episode_id").to_pylist()
    pool = ids if train_attempts is None else list(train_attempts)
    known = set(ids)
    missing = [a for a in pool if a not in known]
    if missing:
        raise TrainError(
            f"train_attempts: {len(missing)} ids not in the dataset, e.g. {missing[:3]}"
        )
    groups = {
        "held_out_robots": [a for a in ids if a in by_robot],
        "novel_objects": [a for a in ids if a in by_object and a not in by_robot],
    }
    return [a for a in pool if a not in val], [a for a in ids if a in val], groups


def attempts_by_order(data_dir: Source, fraction: float) -> list[str]:
    """Episode ids of the first ``fraction`` of a dataset in collection order (Table 2)."""
    return split_by_order(read_index(data_dir), fraction)[0]


def _sample_sets(
    config: TrainConfig,
    data_dir: Source,
    train_ids: list[str],
    val_ids: list[str],
    cache: bool,
    side: int,
) -> tuple[Dataset[Sample], GraspSamples | None]:
    """The training samples (with the pixel labels the network needs and the dense
    targets the config asks for) and the validation samples (None without any)."""
    pixels = network_class(config.model).locates  # the forward model's labels
    depth = config.model.image_channels == "rgbd"
    samples = GraspSamples(
        data_dir,
        attempts=train_ids,
        cache=cache,
        pixels=pixels,
        dense=config.dense_points,
        dense_margin=side - config.model.crop_size,  # inside every random crop
        dense_frame=config.dense_frame,
        dense_near=config.dense_near,
        depth=depth,
    )
    val_set = (
        GraspSamples(data_dir, attempts=val_ids, cache=cache, pixels=pixels, depth=depth)
        if val_ids
        else None
    )
    return samples, val_set


def train(
    config: TrainConfig,
    data_dir: Source,
    out_dir: str | Path,
    *,
    train_attempts: Sequence[str] | None = None,
    resume: bool = False,
    init: str | Path | None = None,
    max_steps: int | None = None,
    progress: bool = True,
    device: str | None = None,
) -> TrainResult:
    """Train on the shards in ``data_dir``; the function the CLI and the loop call.

    Refuses data whose images are not ``config.model.image_size`` square (or whose schema
    the data layer rejects). ``train_attempts`` restricts training to those episode ids
    (e.g. the first X% by collection order); validation attempts are never trained on.
    """
    index = read_index(data_dir)
    h, w = image_size(index)
    s = config.model.image_size
    check_image_size(
        w,
        h,
        s,
        images=f"{data_dir}: the dataset",
        fix=f"the '{config.name}' config takes {s} px images; collect at {s} px (or "
        f"resize: handeye data resize DIR --size {s} --out NEW) or choose a preset/config whose "
        "model.image_size matches",
    )
    train_ids, val_ids, val_groups = train_val_split(index, config, train_attempts)
    if not train_ids:
        raise TrainError(f"{data_dir}: no training attempts left after holding out validation")
    frames = np.asarray(index.column("steps").to_numpy(), dtype=np.int64) + 1
    cache = int(frames.sum()) * h * w * config.model.channels <= config.cache_mb * 2**20
    train_set, val_set = _sample_sets(config, data_dir, train_ids, val_ids, cache, h)
    out = Path(out_dir)
    splits = {"train": train_ids, "val": val_ids}
    if resume and (out / "splits.json").is_file():
        if json.loads((out / "splits.json").read_text()) != splits:
            raise TrainError(
                f"{out / 'splits.json'}: the data or split changed since the run started; "
                "an exact resume needs the same train/val attempts (start a new --out)"
            )
    elif int(os.environ.get("RANK", "0")) == 0:
        out.mkdir(parents=True, exist_ok=True)
        (out / "splits.json").write_text(json.dumps(splits))
    info = {
        "data": str(data_dir),
        "train_attempts": len(train_ids),
        "val_attempts": len(val_ids),
        "train_samples": len(train_set),  # type: ignore[arg-type]
        "val_samples": len(val_set) if val_set else 0,
        "cached": cache,
        "init": None if init is None else str(init),
        **{f"val_{name}_attempts": len(ids) for name, ids in val_groups.items()},
    }
    return fit(
        config,
        train_set,
        val_set,
        out,
        resume=resume,
        init=init,
        max_steps=max_steps,
        progress=progress,
        device=device,
        run_info=info,
        val_groups={name: val_set.samples_of(ids) for name, ids in val_groups.items() if ids}
        if val_set
        else None,
    )


def train_once(
    config: TrainConfig,
    data_dir: Source,
    out_dir: str | Path,
    *,
    train_attempts: Sequence[str] | None = None,
    init: str | Path | None = None,
    progress: bool = True,
) -> tuple[Path, dict[str, float]]:
    """(best checkpoint, its validation metrics) of the finished run in ``out_dir``, or of a
    new one: a run interrupted before it finished continues from ``last.pt``. For
    pipelines that are rerun to continue (the loop, the data study)."""
    out = Path(out_dir)
    done = out / "result.json"
    if done.is_file():
        result = json.loads(done.read_text())
        return Path(result["best"]), result["metrics"]
    fitted = train(
        config,
        data_dir,
        out,
        train_attempts=train_attempts,
        resume=(out / "last.pt").is_file(),
        init=init,
        progress=progress,
    )
    done.write_text(json.dumps({"best": str(fitted.best), "metrics": fitted.metrics}))
    return fitted.best, fitted.metrics
