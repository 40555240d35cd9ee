"""The ``handeye`` command. Each subcommand parses its arguments (and config) and calls
one library function; no logic lives here.

Subcommands register themselves with :func:`command`; keep one block per subcommand.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any

Handler = Callable[[argparse.Namespace], int | None]
Builder = Callable[[argparse.ArgumentParser], Handler]
Registry = dict[str, tuple[str, Builder]]
_COMMANDS: Registry = {}


def _registrar(table: Registry) -> Callable[[str, str], Callable[[Builder], Builder]]:
    """A decorator factory that files builders into ``table`` under a name and help."""

    def decorator(name: str, help: str) -> Callable[[Builder], Builder]:
        def register(build: Builder) -> Builder:
            table[name] = (help, build)
            return build

        return register

    return decorator


#: Register a subcommand: the decorated function adds its arguments, returns its handler.
command = _registrar(_COMMANDS)


# ---------------------------------------------------------------- cameras / demo (sim)


@command("demo", "the built-in demonstration: robots making random grasp attempts")
def _demo(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--out", default="runs/demo", help="output directory")
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--attempts", type=int, default=4, help="attempts per robot")
    p.add_argument("--steps", type=int, default=3, help="time steps T per attempt")

    def run(a: argparse.Namespace) -> int:
        from handeye.demo import run_demo

        run_demo(a.out, robots=a.robots, attempts=a.attempts, steps=a.steps)
        return 0

    return run


@command("cameras", "contact sheet of the robots' camera views (the paper's Fig. 7)")
def _cameras(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--robots", type=int, default=14, help="robot ids 0..N-1")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--config", default=None, help="cell config YAML (default: built-in)")
    p.add_argument("--size", type=int, default=None, help="image side in pixels")

    def run(a: argparse.Namespace) -> int:
        from handeye.sim.sheet import write_contact_sheet

        path = write_contact_sheet(a.robots, a.out, config_path=a.config, size=a.size)
        print(f"wrote {path}")
        return 0

    return run


# ---------------------------------------------------------------- data (datasets of attempts)

# `handeye data NAME`: register more with @data_command(NAME, help), same shape as @command.
_DATA_COMMANDS: Registry = {}
data_command = _registrar(_DATA_COMMANDS)


@command("data", "datasets of grasp attempts: summary, pictures, imports")
def _data(p: argparse.ArgumentParser) -> Handler:
    sub = p.add_subparsers(dest="data_command", required=True)
    handlers: dict[str, Handler] = {}
    for name, (help_, build) in _DATA_COMMANDS.items():
        handlers[name] = build(sub.add_parser(name, help=help_, description=help_))

    def run(a: argparse.Namespace) -> int | None:
        return handlers[a.data_command](a)

    return run


@data_command("info", "attempts, images, success rates (per robot, round, T), objects, bytes")
def _data_info(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("dir", help="dataset directory (of Parquet shards)")
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.add_argument("--skip-bad", action="store_true", help="warn about bad shards, skip them")

    def run(a: argparse.Namespace) -> int:
        import json

        from handeye.data.inspect import dataset_info, print_info

        info = dataset_info(a.dir, on_error="skip" if a.skip_bad else "raise")
        if a.json:
            print(json.dumps(info, indent=2))
        else:
            print_info(info)
        return 0

    return run


@data_command("show", "grid image of attempts: I_0, I_1..I_T and the label")
def _data_show(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("dir", help="dataset directory (of Parquet shards)")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--attempts", type=int, default=8, help="how many attempts (rows)")

    def run(a: argparse.Namespace) -> int:
        from handeye.data.inspect import show_grid

        print(f"wrote {show_grid(a.dir, a.out, attempts=a.attempts)}")
        return 0

    return run


@data_command("import-google", "convert Google Brain grasping TFRecords into handeye shards")
def _data_import_google(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("files", nargs="+", help="TFRecord files, or directories of *.tfrecord*")
    p.add_argument("--out", required=True, help="dataset directory to write shards into")
    p.add_argument("--size", type=int, default=512, help="square image side; 0 = native 640x512")
    p.add_argument("--skip-bad", action="store_true", help="warn about bad records, skip them")

    def run(a: argparse.Namespace) -> int:
        from handeye.data.google import import_google

        report = import_google(
            a.files, a.out, size=a.size or None, on_error="skip" if a.skip_bad else "raise"
        )
        print(report.summary())
        return 0

    return run


@data_command("resize", "copy a dataset with its images at another size (for another preset)")
def _data_resize(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("dir", help="dataset directory (of Parquet shards)")
    p.add_argument("--size", type=int, required=True, help="square image side to write")
    p.add_argument("--out", required=True, help="dataset directory to write; a rerun continues")

    def run(a: argparse.Namespace) -> int:
        from handeye.data.resize import resize_dataset

        written = resize_dataset(a.dir, a.out, a.size, progress=True)
        print(f"wrote {len(written)} shards at {a.size}x{a.size} px to {a.out}")
        return 0

    return run


# ---------------------------------------------------------------- train (g(I_t, v_t))


def _weight(text: str) -> float | str:
    """``--positive-weight``: 'balanced' or a number."""
    if text == "balanced":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'balanced', got {text!r}") from None


@command("train", "fit the grasp success network g(I_t, v_t) to a dataset of attempts")
def _train(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("data", help="dataset directory (of Parquet shards)")
    p.add_argument("--out", required=True, help="run directory (checkpoints, config, TensorBoard)")
    p.add_argument(
        "--preset", default="cpu", choices=["cpu", "cpu-fig3", "paper"], help="model + training"
    )
    p.add_argument("--config", default=None, help="YAML with TrainConfig keys over the preset")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate")
    p.add_argument(
        "--positive-weight",
        type=_weight,
        default=None,
        help="the successes' loss weight: a number, or 'balanced' (failures / successes)",
    )
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--workers", type=int, default=None, help="DataLoader worker processes")
    p.add_argument("--fraction", type=float, default=None, help="train on the first F by order")
    p.add_argument("--max-steps", type=int, default=None, help="stop after N optimizer steps")
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    p.add_argument("--init", default=None, help="start from this checkpoint's weights (fine-tune)")
    p.add_argument("--device", default=None, help="e.g. cpu, cuda:0 (default: cuda if present)")

    def run(a: argparse.Namespace) -> int:
        from handeye.train import attempts_by_order, resolve_config, train

        config = resolve_config(
            a.preset,
            a.config,
            epochs=a.epochs,
            batch_size=a.batch_size,
            lr=a.lr,
            positive_weight=a.positive_weight,
            seed=a.seed,
            num_workers=a.workers,
        )
        attempts = attempts_by_order(a.data, a.fraction) if a.fraction is not None else None
        result = train(
            config,
            a.data,
            a.out,
            train_attempts=attempts,
            resume=a.resume,
            init=a.init,
            max_steps=a.max_steps,
            device=a.device,
        )
        summary = " ".join(f"{k} {v:.4f}" for k, v in result.metrics.items())
        print(f"step {result.step}, epoch {result.epoch}: best {result.best} {summary}")
        return 0

    return run


@command("score", "a network's AUC on a dataset: every step, moving steps, last step, v shuffled")
def _score(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("data", help="dataset directory (shards)")
    p.add_argument("--checkpoint", required=True, help="checkpoint file, or a run directory")
    p.add_argument("--seed", type=int, default=0, help="the v_t shuffle's seed (0)")
    p.add_argument("--json", action="store_true", help="print one JSON document")

    def run(a: argparse.Namespace) -> int:
        import json

        from handeye.train.score import score

        result = score(a.checkpoint, a.data, seed=a.seed)
        if a.json:
            print(json.dumps(result, indent=2))
        else:
            for k, v in result.items():
                print(f"{k:>24}  {v:.4f}" if isinstance(v, float) else f"{k:>24}  {v}")
        return 0

    return run


@command("export", "copy a trained network without its training state (for shipping)")
def _export(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("checkpoint", help="checkpoint file, or a run directory (its best.pt)")
    p.add_argument("--out", required=True, help="checkpoint file to write (and OUT.json)")
    p.add_argument(
        "--command",
        action="append",
        default=[],
        help="a command that made the model, kept in the record (repeat, in order)",
    )

    def run(a: argparse.Namespace) -> int:
        import datetime
        import json
        from pathlib import Path

        from handeye import __version__
        from handeye.data.inspect import dataset_info
        from handeye.model.checkpoint import export_checkpoint, resolve_checkpoint

        run_file = resolve_checkpoint(a.checkpoint).parent / "config.json"
        record: dict[str, object] = {
            "exported": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "handeye": __version__,
            "commands": a.command,
        }
        if run_file.is_file():  # a training run's record: its data, split and config
            run_info = json.loads(run_file.read_text())
            record["run"] = run_info
            data = Path(str(run_info.get("data", "")))
            if data.is_dir():
                info = dataset_info(data)
                keep = ("attempts", "successes", "success_rate", "bytes", "per_robot", "per_steps")
                record["data"] = {k: info[k] for k in keep if k in info}
        ckpt = export_checkpoint(a.checkpoint, a.out, record)
        print(f"wrote {ckpt.path} ({ckpt.path.stat().st_size / 2**20:.1f} MiB): {ckpt.version}")
        return 0

    return run


@command("servo", "closed-loop grasps with a trained network, drawn as in the paper's Fig. 3")
def _servo(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--checkpoint", required=True, help="checkpoint file, or a run directory")
    p.add_argument("--robot-id", type=int, default=0)
    p.add_argument("--attempts", type=int, default=3)
    p.add_argument("--steps", type=int, default=10, help="step limit per attempt")
    p.add_argument("--objects", default="novel", choices=["train", "novel"], help="object set")
    p.add_argument("--out", required=True, help="directory for GIFs, PNG frames, summary.json")

    def run(a: argparse.Namespace) -> int:
        from handeye.model.checkpoint import resolve_checkpoint
        from handeye.servo.run import run_servo
        from handeye.sim.config import cell_config

        ckpt = resolve_checkpoint(a.checkpoint)
        cfg = cell_config(**{"objects.set": a.objects})
        results = run_servo(
            ckpt, a.out, robot_id=a.robot_id, attempts=a.attempts, steps=a.steps, cell_config=cfg
        )
        wins = sum(bool(r["success"]) for r in results)
        print(f"{wins}/{len(results)} grasps succeeded; GIFs in {a.out}")
        return 0

    return run


# ---------------------------------------------------------------- collect (the fleet)


@command("collect", "grasp attempts from a fleet of simulated robots (Ray actors) into shards")
def _collect(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--robots", type=int, default=14, help="robot ids 0..R-1, one actor each")
    p.add_argument("--attempts", type=int, required=True, help="N in total; a rerun continues")
    p.add_argument("--steps", type=int, default=None, help="T: time steps per attempt")
    p.add_argument("--out", required=True, help="dataset directory (shared by all robots)")
    p.add_argument("--round", type=int, default=None, help="collection round (default 0)")
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster (default: local)")
    p.add_argument("--checkpoint", default=None, help="run dir or .pt: ε-greedy servo policy")
    p.add_argument("--epsilon", type=float, default=None, help="ε of the servo policy (0.1)")
    p.add_argument("--cell-preset", default="cpu", choices=["cpu", "paper"])
    p.add_argument("--cell-config", default=None, help="cell config YAML over the preset")
    p.add_argument("--records-per-shard", type=int, default=None, help="shard size (16)")
    p.add_argument("--cpus-per-robot", type=float, default=None, help="default: CPUs shared")
    p.add_argument(
        "--random-approach",
        type=float,
        default=None,
        help="random policy: move this fraction of the way to a random grasp point (0)",
    )
    p.add_argument("--objects", default=None, choices=["train", "novel"], help="object set (train)")
    p.add_argument("--seed", type=int, default=None, help="mixed into every attempt's seed (0)")

    def run(a: argparse.Namespace) -> int:
        from handeye.collect import collect, collect_config

        config = collect_config(
            a.attempts,
            robots=a.robots,
            steps=a.steps,
            round=a.round,
            checkpoint=a.checkpoint,
            epsilon=a.epsilon,
            cell_preset=a.cell_preset,
            cell_path=a.cell_config,
            records_per_shard=a.records_per_shard,
            cpus_per_robot=a.cpus_per_robot,
            random_approach=a.random_approach,
            objects=a.objects,
            seed=a.seed,
        )
        print(collect(config, a.out, ray_address=a.ray_address).summary())
        return 0

    return run


# ---------------------------------------------------------------- evaluate (the paper's Table 1)


def _evaluation_flags(p: argparse.ArgumentParser, protocol: str) -> None:
    """The flags of an EvaluationConfig shared by ``evaluate`` and ``data-study``."""
    p.add_argument("--protocol", default=protocol, choices=["with", "without", "both"])
    p.add_argument("--attempts", type=int, default=None, help="with replacement (100)")
    p.add_argument("--repetitions", type=int, default=None, help="without replacement (4)")
    p.add_argument("--workers", type=int, default=None, help="Ray workers; 0/1: in process")
    p.add_argument("--objects", default=None, choices=["train", "novel"], help="(novel)")
    p.add_argument("--steps", type=int, default=None, help="T: step limit per attempt (10)")
    p.add_argument("--robots", type=int, default=None, help="robot ids 0..R-1 (4)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--success", default=None, choices=["truth", "detector"], help="(truth)")
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster (default: local)")


def _print_tables(result: Any) -> None:
    """A result's markdown table(s), then the files it wrote (evaluate, data-study)."""
    print(result.markdown())
    print(f"wrote {', '.join(str(f) for f in result.files.values())}")


def _evaluation_overrides(a: argparse.Namespace, prefix: str = "") -> dict[str, object]:
    """Dotted EvaluationConfig overrides (under ``prefix``) of the flags that were given."""
    given = {
        "protocols": ["with", "without"] if a.protocol == "both" else [a.protocol],
        "with_replacement.attempts": a.attempts,
        "without_replacement.repetitions": a.repetitions,
        "workers": a.workers,
        "cell.objects.set": a.objects,
        "attempt.steps": a.steps,
        "robots": a.robots,
        "seed": a.seed,
        "success": a.success,
        "ray_address": a.ray_address,
    }
    return {prefix + k: v for k, v in given.items() if v is not None}


@command("evaluate", "the paper's evaluation protocols: Table 1 with Wilson intervals, a bar plot")
def _evaluate(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--checkpoint", default=None, help="checkpoint file or training run directory")
    p.add_argument(
        "--methods",
        default=None,
        help="comma list of servo,open-loop,hand-engineered,random (default: all; without a "
        "checkpoint, the ones that need none)",
    )
    _evaluation_flags(p, protocol="both")
    p.add_argument(
        "--condition",
        action="append",
        default=[],
        help="camera (poses outside the training variation), push (objects pushed during "
        "the grasp), actuation (doubled actuation error); repeat or comma-separate",
    )
    p.add_argument("--config", default=None, help="YAML with EvaluationConfig keys")
    p.add_argument("--out", required=True, help="directory for the table, CSV, plot and JSON")
    p.add_argument("--json", action="store_true", help="print the rates as JSON")

    def run(a: argparse.Namespace) -> int:
        import json

        from handeye.baselines import METHODS, NEEDS_NETWORK
        from handeye.evaluate import ConditionsConfig, evaluate, evaluation_config

        if a.methods is None:
            methods = [m for m in METHODS if a.checkpoint or m not in NEEDS_NETWORK]
            if not a.checkpoint:
                print("no --checkpoint: skipping servo and open-loop", file=sys.stderr)
        else:
            methods = [m.strip() for m in a.methods.split(",") if m.strip()]
            needy = [m for m in methods if m in NEEDS_NETWORK]
            if needy and not a.checkpoint:
                p.error(f"--methods {','.join(needy)} need a trained network: pass --checkpoint")
        names = [n.strip() for c in a.condition for n in c.split(",") if n.strip()]
        overrides = _evaluation_overrides(a)
        overrides["methods"] = methods
        if names:
            conditions = ConditionsConfig.from_names(names).model_dump()
            overrides.update({f"conditions.{k}": v for k, v in conditions.items()})
        config = evaluation_config(a.config, **overrides)
        result = evaluate(config, a.checkpoint, a.out)
        if a.json:
            files = {k: str(v) for k, v in result.files.items()}
            print(json.dumps({"rates": [r.to_dict() for r in result.rates], "files": files}))
        else:
            _print_tables(result)
        return 0

    return run


@command("loop", "the paper's schedule: random round, then 4 refits with the servo collecting")
def _loop(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--out", required=True, help="directory for every round's data and models")
    p.add_argument("--preset", default="cpu", choices=["cpu", "paper"])
    p.add_argument("--attempts", type=int, default=None, help="total attempts over all rounds")
    p.add_argument("--robots", type=int, default=None)
    p.add_argument("--epochs", type=int, default=None, help="epochs per refit")
    p.add_argument(
        "--interleave",
        type=float,
        default=0.0,
        help="fraction of the random attempts moved after each servo round, closing in with "
        "that round's T (default 0: all random attempts first, as in the paper)",
    )
    p.add_argument(
        "--warm-start", action="store_true", help="start each refit from the previous network"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the attempts and of every refit (0)"
    )
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster")

    def run(a: argparse.Namespace) -> int:
        from handeye.collect.loop import LOOP_PRESETS, loop_config, run_loop, schedule

        over: dict[str, object] = {}
        if a.attempts is not None or a.interleave:
            total = a.attempts or sum(r.attempts for r in LOOP_PRESETS[a.preset]["rounds"])
            over["rounds"] = schedule(total, interleave=a.interleave)
        if a.warm_start:
            over["warm_start"] = True
        if a.robots is not None:
            over["robots"] = a.robots
        train = LOOP_PRESETS[a.preset]["train"]
        if a.epochs is not None:
            train = train.model_copy(update={"epochs": a.epochs})
        if a.seed:
            over["seed"] = a.seed
            train = train.model_copy(update={"seed": a.seed})
        over["train"] = train
        run_loop(loop_config(a.preset, **over), a.out, ray_address=a.ray_address)
        print(f"summary: {a.out}/summary.md")
        return 0

    return run


@command("data-study", "Table 2: the servo retrained on the first 12, 25, 50, 100 pct of a dataset")
def _data_study(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("data", help="dataset directory (of Parquet shards)")
    p.add_argument("--out", required=True, help="directory for models, evaluations, table, plot")
    p.add_argument(
        "--preset", default="cpu", choices=["cpu", "cpu-fig3", "paper"], help="model + training"
    )
    p.add_argument("--config", default=None, help="YAML with StudyConfig keys over the preset")
    p.add_argument("--fractions", default=None, help="comma list (0.12,0.25,0.5,1)")
    p.add_argument("--epochs", type=int, default=None, help="epochs of every training run")
    _evaluation_flags(p, protocol="without")

    def run(a: argparse.Namespace) -> int:
        from handeye.evaluate.study import data_study, study_config

        overrides = _evaluation_overrides(a, prefix="evaluation.")
        if a.fractions is not None:
            overrides["fractions"] = [float(f) for f in a.fractions.split(",") if f.strip()]
        if a.epochs is not None:
            overrides["train.epochs"] = a.epochs
        result = data_study(study_config(a.preset, a.config, **overrides), a.data, a.out)
        _print_tables(result)
        return 0

    return run


@command("reproduce", "the whole paper: loop, final model, Tables 1 and 2, a servo GIF, a report")
def _reproduce(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--out", required=True, help="output directory; a rerun continues it")
    p.add_argument("--preset", default="cpu", choices=["tiny", "cpu", "paper"])
    p.add_argument("--config", default=None, help="YAML with ReproduceConfig keys over the preset")
    p.add_argument("--workers", type=int, default=None, help="evaluation workers (Ray)")
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster (default: local)")

    def run(a: argparse.Namespace) -> int:
        from handeye.reproduce import reproduce_config, run_reproduce

        over = {} if a.workers is None else {"evaluation.workers": a.workers}
        report = run_reproduce(reproduce_config(a.preset, a.config, **over), a.out, a.ray_address)
        print(f"report: {report}")
        return 0

    return run


# ---------------------------------------------------------------- entry point


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="handeye", description="Learning hand-eye coordination for robotic grasping."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (help_, build) in _COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_run=build(p))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
