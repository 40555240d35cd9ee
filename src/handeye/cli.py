"""The ``handeye`` command. Each subcommand parses its arguments (and config) and calls
one library function; no logic lives here.

Subcommands register themselves with :func:`command`; keep one block per subcommand.

Plain argparse rather than a CLI generated from the pydantic configs (tyro,
pydantic-settings' CLI): each command exposes a chosen few of its config's fields under
names of its own, and a YAML file (``--config``, ``--cell-config``) reaches the rest; a
generated CLI would put every nested field on the command line.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from handeye.errors import HandeyeError

if TYPE_CHECKING:
    from handeye.model.checkpoint import Checkpoint

Handler = Callable[[argparse.Namespace], int | None]
Builder = Callable[[argparse.ArgumentParser], Handler]
#: name -> (help, example command line, builder)
Registry = dict[str, tuple[str, str, Builder]]
_COMMANDS: Registry = {}
#: the environment variable that, set to 1, shows the traceback of a named error
DEBUG_ENV = "HANDEYE_DEBUG"


def _registrar(table: Registry) -> Callable[[str, str, str], Callable[[Builder], Builder]]:
    """A decorator factory that files builders into ``table`` under a name, a help line and
    one example (shown in the command's ``--help``)."""

    def decorator(name: str, help: str, example: str) -> Callable[[Builder], Builder]:
        def register(build: Builder) -> Builder:
            table[name] = (help, example, build)
            return build

        return register

    return decorator


#: Register a subcommand: the decorated function adds its arguments, returns its handler.
command = _registrar(_COMMANDS)


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every flag's default in its help; the epilog (the example) as written. A default
    of None (the preset's or the config's value, named in the help) or False (a switch)
    is not shown."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default in (None, False) or action.required:
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    """A refused flag in one line on stderr (argparse's usage lines are one ``--help``
    away), exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _RecipeNames:
    """``choices`` for a ``--preset`` flag: the names of the one recipe table
    (:data:`handeye.pipelines.recipes.RECIPES`), read when first needed (a value checked,
    help written), so that building the parser imports no network or simulator code and
    every flag offers what the table holds."""

    def _names(self) -> list[str]:
        _import_pybullet_quietly()  # the recipes' modules import it
        from handeye.pipelines.recipes import RECIPES

        return list(RECIPES)

    def __contains__(self, name: object) -> bool:
        return name in self._names()

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())


def _add_parser(sub: Any, name: str, help_: str, example: str) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = sub.add_parser(
        name,
        help=help_,
        description=help_,
        epilog=f"example:\n  {example}\n",
        formatter_class=_Formatter,
    )
    return parser


#: keys no flag sets that a ``--config`` YAML reaches, with what each does, by the config
#: class they belong to (``tests/test_cli_errors.py`` checks that each is a field); the
#: commands' ``--help`` lists them (:func:`_config_keys`), under their block's prefix
TRAIN_KEYS: dict[str, str] = {
    "lr_decay": "factor on the learning rate after each epoch (0.9)",
    "pointer_weight": "pointer network: weight of the forward model's pixel error (1.0)",
    "pointer_teacher": "pointer network: share of the patches read at the true pixel (0.5)",
    "dense_weight": "pointer network: weight of the dense readout's error (1.0)",
    "dense_frame": "dense targets to the objects of I_0 (first) or of each I_t (current) (first)",
    "dense_near": "share of the dense pixels drawn near I_0's objects, not uniformly (0)",
    "yaw_weight": "with model.head_yaw gripper: weight of the yaw estimate's error (1.0)",
    "model.head_yaw": "pointer: the head reads the change of yaw, or the final (relative)",
    "model.motion_scale": "metres a motion is divided by before the network (0.1)",
    "model.patch_images": "pointer network: patch of i0 only, or of both I_0 and I_t (i0)",
    "amp": "bfloat16 autocast on CUDA (true)",
    "checkpoint_every": "steps between saves of last.pt; 0: once per epoch (0)",
    "log_every": "steps between TensorBoard training scalars (10)",
    "ece_bins": "bins of the calibration error in the metrics (10)",
}
CELL_KEYS: dict[str, str] = {"seed": "mixed into every robot's variation and the bin's draws (0)"}
EVALUATION_KEYS: dict[str, str] = {
    "servo.region": "{low: [x, y], high: [x, y]}: where the servo may close (anywhere)",
    "servo.cem.init_std_fraction": "CEM's first Gaussian, share of the workspace (0.5)",
    "servo.cem.init_yaw_std": "CEM's first Gaussian's yaw deviation, radians (pi/2)",
    "servo.cem.candidates_per_round": "CEM: draws per try at the constraints (1024)",
    "servo.cem.max_resample_rounds": "CEM: tries before a constraint error (20)",
    "servo.cem.covariance_jitter": "CEM: added to the covariance's diagonal (1e-8)",
    "open_loop.candidates": "grasps open loop scores on the first images (512)",
    "pregrasp_height": "planners: metres above the grasp they descend from (0.10)",
    "hand_engineered.voxel_size": "planner: metres per voxel of the depth cloud (0.01)",
    "hand_engineered.min_height": "planner: lower points (metres over the table) are floor (0.008)",
    "hand_engineered.max_height": "planner: higher points (metres over the table) dropped (0.3)",
    "hand_engineered.crop_margin": "planner: points this near its x-y edges are dropped (0.02)",
    "hand_engineered.min_object_voxels": "planner: smaller clusters are noise (4)",
    "hand_engineered.height_step": "planner: metres of height step that split two objects (0.02)",
    "cell.seed": CELL_KEYS["seed"],
}
LOOP_KEYS: dict[str, str] = {
    "cell.seed": CELL_KEYS["seed"],
    **{f"train.{key}": line for key, line in TRAIN_KEYS.items()},
}
REPRODUCE_KEYS: dict[str, str] = {
    "gif_attempts": "servo attempts drawn as GIFs, as the paper's Fig. 3 (1)",
    "study_protocols": "Table 2's protocols, a subset of evaluation.protocols ([without])",
    **{f"loop.{key}": line for key, line in LOOP_KEYS.items()},
    **{f"evaluation.{key}": line for key, line in EVALUATION_KEYS.items()},
}


def _config_keys(keys: Mapping[str, str], flag: str = "--config") -> str:
    """The help's list of ``keys`` that ``flag``'s YAML sets, each with its line."""
    lines = "".join(f"  {key}: {line}\n" for key, line in keys.items())
    return f"{flag} keys without a flag:\n{lines}\n"


# ---------------------------------------------------------------- flag values


def _int_at_least(low: int, high: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``low..high``, refused before anything runs."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low or (high is not None and value > high):
            span = f">= {low}" if high is None else f"in {low}..{high}"
            raise argparse.ArgumentTypeError(f"expected an integer {span}, got {value}")
        return value

    parse.__name__ = "int"  # argparse names the type in its messages
    return parse


positive_int = _int_at_least(1)
nonnegative_int = _int_at_least(0)
#: T, time steps of an attempt (AttemptConfig.steps)
steps_int = _int_at_least(2, 50)


def _float_in(low: float, high: float | None, low_open: bool, what: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        too_low = value <= low if low_open else value < low
        if too_low or (high is not None and value > high) or value != value:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text}")
        return value

    parse.__name__ = "float"
    return parse


#: a probability or a fraction of a whole: 0..1
probability = _float_in(0.0, 1.0, False, "a number in 0..1")
#: a share that must hold something: (0, 1]
fraction = _float_in(0.0, 1.0, True, "a number in (0, 1]")
positive_float = _float_in(0.0, None, True, "a number > 0")


def _fractions(text: str) -> list[float]:
    """``--fractions``: a comma list of numbers in (0, 1]."""
    values = [fraction(f.strip()) for f in text.split(",") if f.strip()]
    if not values:
        raise argparse.ArgumentTypeError(f"expected a comma list of numbers, got {text!r}")
    return values


@contextlib.contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    """Everything written to stdout (Python's and the C library's, e.g. PyBullet's
    ``argv[0]=`` at connect) goes to stderr inside the block, so a ``--json`` command's
    stdout holds its one JSON document alone."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no file descriptor 1 (an embedded interpreter)
        saved = -1
    if saved >= 0:
        os.dup2(2, 1)
    python_stdout, sys.stdout = sys.stdout, sys.stderr
    try:
        yield
    finally:
        sys.stdout.flush()
        sys.stdout = python_stdout
        if saved >= 0:
            os.dup2(saved, 1)
            os.close(saved)


def _import_pybullet_quietly() -> None:
    """Import PyBullet with the C library's stderr sent to /dev/null: its import prints
    a build-time line there, which would be a second line beside a one-line error."""
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:
        return
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 2)
    try:
        import pybullet  # noqa: F401
    except ImportError:
        pass
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def _print_json(document: object) -> None:
    print(json.dumps(document, indent=2))


# ---------------------------------------------------------------- cameras / demo (sim)


@command(
    "demo",
    "the built-in demonstration: robots making random grasp attempts",
    "handeye demo --robots 2 --attempts 3 --out runs/demo",
)
def _demo(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--out", default="runs/demo", help="output directory")
    p.add_argument("--robots", type=positive_int, default=4, help="robot ids 0..R-1")
    p.add_argument("--attempts", type=positive_int, default=4, help="attempts per robot")
    p.add_argument("--steps", type=steps_int, default=3, help="time steps T per attempt")

    def run(a: argparse.Namespace) -> int:
        from handeye.data.shards import DatasetError, list_shards
        from handeye.pipelines.demo import run_demo

        data = Path(a.out) / "data"
        if data.is_dir() and list_shards(data):
            raise DatasetError(
                f"--out {a.out}: {data} already holds a demo dataset, and a second run would "
                "write the same attempt ids again; use a new --out (or delete that one)"
            )

        run_demo(a.out, robots=a.robots, attempts=a.attempts, steps=a.steps)
        return 0

    return run


@command(
    "cameras",
    "contact sheet of the robots' camera views (the paper's Fig. 7)",
    "handeye cameras --robots 14 --out sheet.png",
)
def _cameras(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--robots", type=positive_int, default=14, help="robot ids 0..N-1")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--config", default=None, help="cell config YAML (default: built-in)")
    p.add_argument(
        "--size", type=positive_int, default=None, help="image side in pixels (default: 128)"
    )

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


@command(
    "data",
    "datasets of grasp attempts: summary, checks, pictures, imports",
    "handeye data info runs/demo/data",
)
def _data(p: argparse.ArgumentParser) -> Handler:
    sub = p.add_subparsers(dest="data_command", required=True)
    handlers: dict[str, Handler] = {}
    for name, (help_, example, build) in _DATA_COMMANDS.items():
        q = _add_parser(sub, name, help_, example)
        handlers[name] = build(q)
        q.set_defaults(_prog=q.prog)

    def run(a: argparse.Namespace) -> int | None:
        return handlers[a.data_command](a)

    return run


@data_command(
    "info",
    "attempts, images, success rates (per robot, round, T), objects, bytes",
    "handeye data info runs/demo --json",
)
def _data_info(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("dir", help="dataset directory (of Parquet shards, or a folder above one)")
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.add_argument("--skip-bad", action="store_true", help="warn about bad shards, skip them")

    def run(a: argparse.Namespace) -> int:
        from handeye.data.inspect import dataset_info, info_warnings, locate_dataset, print_info

        root = locate_dataset(a.dir)
        if str(root) != str(a.dir):
            print(f"{a.dir}: no shards there; reading {root}", file=sys.stderr)
        with _stdout_to_stderr() if a.json else contextlib.nullcontext():
            info = dataset_info(root, on_error="skip" if a.skip_bad else "raise")
        if a.json:
            _print_json(info)
        else:
            print_info(info)
        for warning in info_warnings(info):
            print(f"handeye data info: warning: {warning}", file=sys.stderr)
        return 0

    return run


@data_command(
    "verify",
    "read every row group and decode every image; name each bad shard and row",
    "handeye data verify runs/demo/data --json",
)
def _data_verify(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("dir", help="dataset directory (of Parquet shards, or a folder above one)")
    p.add_argument("--json", action="store_true", help="print one JSON document")

    def run(a: argparse.Namespace) -> int:
        from handeye.data.inspect import locate_dataset
        from handeye.data.verify import verify_dataset

        root = locate_dataset(a.dir)
        if str(root) != str(a.dir):
            print(f"{a.dir}: no shards there; reading {root}", file=sys.stderr)
        with _stdout_to_stderr() if a.json else contextlib.nullcontext():
            report = verify_dataset(root)
        if a.json:
            _print_json(report.to_dict())
        else:
            print(report.summary())
        if not report.ok:
            print(
                f"handeye data verify: error: {len(report.faults)} bad rows or shards in "
                f"{', '.join(report.bad_shards)}",
                file=sys.stderr,
            )
            return 1
        return 0

    return run


@data_command(
    "show",
    "grid image of attempts: I_0, I_1..I_T and the label",
    "handeye data show runs/demo/data --attempts 4 --out grid.png",
)
def _data_show(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("dir", help="dataset directory (of Parquet shards)")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--attempts", type=positive_int, default=8, help="how many attempts (rows)")

    def run(a: argparse.Namespace) -> int:
        from handeye.data.inspect import show_grid

        print(f"wrote {show_grid(a.dir, a.out, attempts=a.attempts)}")
        return 0

    return run


@data_command(
    "import-google",
    "convert Google Brain grasping TFRecords into handeye shards",
    "handeye data import-google grasping_dataset_057.tfrecord* --size 64 --out runs/google",
)
def _data_import_google(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("files", nargs="+", help="TFRecord files, or directories of *.tfrecord*")
    p.add_argument("--out", required=True, help="dataset directory to write shards into")
    p.add_argument(
        "--size", type=nonnegative_int, default=512, help="square image side; 0 = native 640x512"
    )
    p.add_argument("--skip-bad", action="store_true", help="warn about bad records, skip them")

    def run(a: argparse.Namespace) -> int:
        from handeye.data.google import import_google

        report = import_google(
            a.files, a.out, size=a.size or None, on_error="skip" if a.skip_bad else "raise"
        )
        print(report.summary())
        return 0

    return run


@data_command(
    "resize",
    "copy a dataset with its images at another size (for another preset)",
    "handeye data resize runs/demo/data --size 32 --out runs/demo-32",
)
def _data_resize(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("dir", help="dataset directory (of Parquet shards)")
    p.add_argument("--size", type=positive_int, required=True, help="square image side to write")
    p.add_argument("--out", required=True, help="dataset directory to write; a rerun continues")

    def run(a: argparse.Namespace) -> int:
        from handeye.data.resize import resize_dataset

        written = resize_dataset(a.dir, a.out, a.size, progress=True)
        print(f"wrote {len(written)} shards at {a.size}x{a.size} px to {a.out}")
        return 0

    return run


# ---------------------------------------------------------------- train (g(I_t, v_t))


@command(
    "train",
    "fit the grasp success network g(I_t, v_t) to a dataset of attempts",
    "handeye train runs/demo/data --epochs 2 --out runs/train-demo",
)
def _train(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("data", help="dataset directory (of Parquet shards)")
    p.add_argument("--out", required=True, help="run directory (checkpoints, config, TensorBoard)")
    p.add_argument(
        "--preset",
        default="cpu",
        choices=_RecipeNames(),
        help="the recipe whose network and training (loop.train) to use",
    )
    p.add_argument(
        "--config",
        default=None,
        help="YAML with TrainConfig keys over the preset's, e.g. benchmarks/recipes/cpu-fig3.yaml",
    )
    p.epilog = _config_keys(TRAIN_KEYS) + (p.epilog or "")
    p.add_argument("--epochs", type=positive_int, default=None, help="(default: the preset's)")
    p.add_argument("--batch-size", type=positive_int, default=None, help="(default: the preset's)")
    p.add_argument(
        "--lr", type=positive_float, default=None, help="Adam learning rate (the preset's)"
    )
    p.add_argument("--seed", type=nonnegative_int, default=None, help="(default: the preset's)")
    p.add_argument(
        "--workers", type=nonnegative_int, default=None, help="DataLoader worker processes"
    )
    p.add_argument(
        "--fraction", type=fraction, default=None, help="train on the first F by order (all)"
    )
    p.add_argument(
        "--max-steps", type=positive_int, default=None, help="stop after N optimizer steps"
    )
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    p.add_argument("--init", default=None, help="start from this checkpoint's weights (fine-tune)")
    p.add_argument("--device", default=None, help="e.g. cpu, cuda:0 (default: cuda if present)")

    def run(a: argparse.Namespace) -> int:
        from handeye.pipelines.recipes import train_config
        from handeye.train import attempts_by_order, train

        config = train_config(
            a.preset,
            a.config,
            epochs=a.epochs,
            batch_size=a.batch_size,
            lr=a.lr,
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


@command(
    "score",
    "a network's AUC on a dataset: every step, moving steps, last step, v shuffled",
    "handeye score runs/demo/data --checkpoint models/handeye-cpu.pt --json",
)
def _score(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("data", help="dataset directory (shards)")
    p.add_argument(
        "--checkpoint",
        required=True,
        action="append",
        help="checkpoint file, or a run directory; repeat to score several on the same samples "
        "(then --json prints a list, in order)",
    )
    p.add_argument("--seed", type=nonnegative_int, default=0, help="the v_t shuffle's seed")
    p.add_argument("--json", action="store_true", help="print one JSON document")

    def run(a: argparse.Namespace) -> int:
        from handeye.train.score import score_many

        with _stdout_to_stderr() if a.json else contextlib.nullcontext():
            results = score_many(a.checkpoint, a.data, seed=a.seed)
        if a.json:
            _print_json(results[0] if len(results) == 1 else results)
            return 0
        for k in dict.fromkeys(k for r in results for k in r):  # a pointer's pixel_error too
            cells = [r.get(k, "") for r in results]
            text = [f"{v:.4f}" if isinstance(v, float) else str(v) for v in cells]
            print(f"{k:>24}  " + "  ".join(text))
        return 0

    return run


@command(
    "export",
    "copy a trained network without its training state (for shipping)",
    'handeye export runs/train-demo --out model.pt --command "handeye train ..."',
)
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


@command(
    "servo",
    "closed-loop grasps with a trained network, drawn as in the paper's Fig. 3",
    "handeye servo --checkpoint models/handeye-cpu.pt --attempts 2 --out runs/servo",
)
def _servo(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--checkpoint", required=True, help="checkpoint file, or a run directory")
    p.add_argument("--robot-id", type=nonnegative_int, default=0, help="the cell's robot")
    p.add_argument("--attempts", type=positive_int, default=3, help="grasp attempts")
    p.add_argument("--steps", type=steps_int, default=10, help="step limit per attempt")
    p.add_argument("--objects", default="novel", choices=["train", "novel"], help="object set")
    p.add_argument("--out", required=True, help="directory for GIFs, PNG frames, summary.json")

    def run(a: argparse.Namespace) -> int:
        from handeye.config import load_config
        from handeye.model.checkpoint import resolve_checkpoint
        from handeye.pipelines.servo import run_servo
        from handeye.sim.config import CellConfig

        ckpt = resolve_checkpoint(a.checkpoint)
        cfg = load_config(CellConfig, **{"objects.set": a.objects})
        results = run_servo(
            ckpt, a.out, robot_id=a.robot_id, attempts=a.attempts, steps=a.steps, cell_config=cfg
        )
        wins = sum(bool(r["success"]) for r in results)
        print(f"{wins}/{len(results)} grasps succeeded; GIFs in {a.out}")
        return 0

    return run


# ---------------------------------------------------------------- collect (the fleet)


def _first_robot_flag(p: argparse.ArgumentParser, help: str) -> None:
    """``--first-robot``: robot ids from F (collect: a machine's share; evaluate: which)."""
    p.add_argument("--first-robot", type=nonnegative_int, default=None, help=help)


@command(
    "collect",
    "grasp attempts from a fleet of simulated robots (Ray actors) into shards",
    "handeye collect --robots 2 --attempts 20 --steps 3 --out runs/collect",
)
def _collect(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--robots", type=positive_int, default=14, help="R robots, one actor each (14)")
    _first_robot_flag(p, "robot ids from this one (0): another machine's share of one dataset")
    p.add_argument(
        "--attempts", type=positive_int, required=True, help="N in total; a rerun continues"
    )
    p.add_argument("--steps", type=steps_int, default=None, help="T: time steps per attempt (5)")
    p.add_argument("--out", required=True, help="dataset directory (shared by all robots)")
    p.add_argument("--round", type=nonnegative_int, default=None, help="collection round (0)")
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster (default: local)")
    p.add_argument("--checkpoint", default=None, help="run dir or .pt: ε-greedy servo policy")
    p.add_argument("--epsilon", type=probability, default=None, help="ε of the servo policy (0.1)")
    p.add_argument(
        "--cell-preset",
        default="cpu",
        choices=_RecipeNames(),
        help="the recipe whose collection cell (loop.cell) to use",
    )
    p.add_argument("--cell-config", default=None, help="cell config YAML over the preset")
    p.epilog = _config_keys(CELL_KEYS, "--cell-config") + (p.epilog or "")
    p.add_argument("--records-per-shard", type=positive_int, default=None, help="shard size (16)")
    p.add_argument(
        "--cpus-per-robot", type=positive_float, default=None, help="(default: CPUs shared)"
    )
    p.add_argument(
        "--random-approach",
        type=probability,
        default=None,
        help="random policy: move this fraction of the way to a random grasp point (0)",
    )
    p.add_argument(
        "--random-goal",
        default=None,
        choices=["uniform", "objects"],
        help="random policy: close in on a uniform point or an object seen in depth (uniform)",
    )
    p.add_argument("--objects", default=None, choices=["train", "novel"], help="object set (train)")
    p.add_argument(
        "--seed", type=nonnegative_int, default=None, help="mixed into every attempt's seed (0)"
    )

    def run(a: argparse.Namespace) -> int:
        from handeye.collect import collect, collect_config
        from handeye.pipelines.recipes import cell_config

        config = collect_config(
            a.attempts,
            robots=a.robots,
            first_robot=a.first_robot,
            steps=a.steps,
            round=a.round,
            checkpoint=a.checkpoint,
            epsilon=a.epsilon,
            cell=cell_config(a.cell_preset),
            cell_path=a.cell_config,
            records_per_shard=a.records_per_shard,
            cpus_per_robot=a.cpus_per_robot,
            random_approach=a.random_approach,
            random_goal=a.random_goal,
            objects=a.objects,
            seed=a.seed,
        )
        print(collect(config, a.out, ray_address=a.ray_address).summary())
        return 0

    return run


# ---------------------------------------------------------------- evaluate (the paper's Table 1)


def _evaluation_flags(p: argparse.ArgumentParser, protocol: str, preset: bool = False) -> None:
    """The flags of an EvaluationConfig shared by ``evaluate`` and ``data-study``;
    ``preset``: the seed and workers default to the preset's (data-study's recipe)."""
    seed, workers = ("the preset's", "the preset's") if preset else ("0", "0")
    p.add_argument("--protocol", default=protocol, choices=["with", "without", "both"])
    p.add_argument("--attempts", type=positive_int, default=None, help="with replacement (100)")
    p.add_argument("--repetitions", type=positive_int, default=None, help="without replacement (4)")
    p.add_argument(
        "--workers",
        type=nonnegative_int,
        default=None,
        help=f"Ray workers; 0/1: in process ({workers})",
    )
    p.add_argument("--objects", default=None, choices=["train", "novel"], help="(novel)")
    p.add_argument("--steps", type=steps_int, default=None, help="T: step limit per attempt (10)")
    p.add_argument("--robots", type=positive_int, default=None, help="R robots (4)")
    _first_robot_flag(
        p, "robot ids F..F+R-1 (100: held out of every training fleet; 0: the fleet's)"
    )
    p.add_argument(
        "--seed",
        type=nonnegative_int,
        default=None,
        help=f"design seeds 0-99; report 1000- ({seed})",
    )
    p.add_argument("--success", default=None, choices=["truth", "detector"], help="(truth)")
    p.add_argument(
        "--inference",
        default=None,
        choices=["auto", "reference", "fp32", "bf16"],
        help="the network's path for servo and open loop (auto: bf16 where the CPU has it)",
    )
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
        "first_robot": a.first_robot,
        "seed": a.seed,
        "success": a.success,
        "inference": a.inference,
        "ray_address": a.ray_address,
    }
    return {prefix + k: v for k, v in given.items() if v is not None}


def _claim_evaluation(out: Path, config: dict[str, Any], checkpoint: Checkpoint | None) -> None:
    """Refuse an ``--out`` that holds an evaluation of other settings (its tables would be
    overwritten); say so on stderr when a rerun goes on with finished sessions there.
    ``checkpoint``: the evaluated network, loaded (None when no method needs one)."""
    from handeye.config import WHERE_IT_RUNS, ConfigError, drop_retired
    from handeye.evaluate.config import RETIRED_KEYS
    from handeye.model.predictor import with_options_version

    def what(c: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in c.items() if k not in WHERE_IT_RUNS}

    report, journal = out / "evaluation.json", out / "jobs.jsonl"
    if report.is_file():
        try:
            earlier = json.loads(report.read_text())
        except json.JSONDecodeError as e:
            raise ConfigError(f"{report}: not readable JSON ({e}); use another --out") from None
        # written before a switch was removed: read without it where it held today's behaviour
        stored = drop_retired(earlier.get("config", {}), RETIRED_KEYS, str(report))
        # the same file may hold another network since (a new shipped model)
        version = None
        if checkpoint is not None:  # recorded with its inference options
            version = with_options_version(checkpoint.version, config.get("model") or {})
        same_ckpt = checkpoint is None or (
            earlier.get("checkpoint") == str(checkpoint.path)
            and earlier.get("model_version") == version
        )
        if what(stored) != what(config) or not same_ckpt:
            diff = sorted(
                k for k in set(config) | set(stored)
                if k not in WHERE_IT_RUNS and config.get(k) != stored.get(k)
            ) + ([] if same_ckpt else ["--checkpoint"])  # fmt: skip
            raise ConfigError(
                f"--out {out}: holds an evaluation of other settings ({', '.join(diff)} "
                "differ); use a new --out, or the same settings to continue it"
            )
    if journal.is_file() and journal.stat().st_size:
        print(
            f"{journal}: sessions finished there with the same settings are reused; "
            "a new --out runs them all again",
            file=sys.stderr,
        )


@command(
    "evaluate",
    "the paper's evaluation protocols: Table 1 with Wilson intervals, a bar plot",
    "handeye evaluate --checkpoint models/handeye-cpu.pt --protocol with --out runs/eval",
)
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
        "the grasp), actuation (doubled actuation error, the kinematic error the arm cannot "
        "sense too), depth-sensor (the hand-engineered planner's depth with a Kinect-like "
        "camera's noise and holes); repeat or comma-separate",
    )
    p.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a network option set at inference for servo and open loop, e.g. "
        "dense_tiebreak=0 (repeatable)",
    )
    p.add_argument("--config", default=None, help="YAML with EvaluationConfig keys")
    p.epilog = _config_keys(EVALUATION_KEYS) + (p.epilog or "")
    p.add_argument("--out", required=True, help="directory for the table, CSV, plot and JSON")
    p.add_argument("--json", action="store_true", help="print the rates as JSON")

    def run(a: argparse.Namespace) -> int:
        from handeye.baselines import METHODS, NEEDS_NETWORK
        from handeye.config import ConfigError, parse_overrides
        from handeye.evaluate import ConditionsConfig, differences, evaluate, evaluation_config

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
        if a.model:
            try:
                overrides["model"] = parse_overrides(a.model)
            except ConfigError as e:
                p.error(f"--model: {e}")
        config = evaluation_config(a.config, **overrides)
        from handeye.model.checkpoint import load_checkpoint, resolve_checkpoint

        needs = bool(a.checkpoint) and any(m in NEEDS_NETWORK for m in config.methods)
        # read once: the --out check and every job use this one
        loaded = load_checkpoint(resolve_checkpoint(a.checkpoint)) if needs else None
        _claim_evaluation(Path(a.out), config.model_dump(mode="json"), loaded)
        with _stdout_to_stderr() if a.json else contextlib.nullcontext():
            result = evaluate(config, loaded, a.out)
        if a.json:
            files = {k: str(v) for k, v in result.files.items()}
            rates = [r.to_dict() for r in result.rates]
            diffs = [d.to_dict() for d in differences(result.rates)]
            _print_json({"rates": rates, "differences": diffs, "files": files})
        else:
            _print_tables(result)
        return 0

    return run


@command(
    "loop",
    "the collection schedule: random rounds, then 4 refits with the servo collecting",
    "handeye loop --preset cpu --attempts 400 --out runs/loop",
)
def _loop(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--out", required=True, help="directory for every round's data and models")
    p.add_argument(
        "--preset",
        default="cpu",
        choices=_RecipeNames(),
        help="the recipe whose schedule, cell and training (loop) to use",
    )
    p.add_argument("--config", default=None, help="YAML with LoopConfig keys over the preset")
    p.epilog = _config_keys(LOOP_KEYS) + (p.epilog or "")
    p.add_argument(
        "--attempts",
        type=positive_int,
        default=None,
        help="total attempts over all rounds, each round keeping its share, T and policy",
    )
    p.add_argument("--robots", type=positive_int, default=None, help="(the preset's)")
    p.add_argument(
        "--epochs",
        type=positive_int,
        default=None,
        help="train.epochs: the first fit's, and each refit's where no refit epochs are set",
    )
    p.add_argument(
        "--warm-start",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="start each refit from the previous network (default: the preset's)",
    )
    p.add_argument(
        "--refit-epochs",
        type=positive_int,
        default=None,
        help="with warm start: epochs of each refit after the first fit (the preset's)",
    )
    p.add_argument(
        "--seed", type=nonnegative_int, default=0, help="seed of the attempts and of every refit"
    )
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster")

    def run(a: argparse.Namespace) -> int:
        from handeye.pipelines.loop import run_loop, scale_rounds
        from handeye.pipelines.recipes import loop_config

        preset = loop_config(a.preset, a.config)
        over: dict[str, object] = {}
        if a.attempts is not None:  # the preset's rounds, each with its share
            try:
                over["rounds"] = scale_rounds(preset.rounds, a.attempts)
            except ValueError as e:
                p.error(f"--attempts: {e}")
        warm_start = preset.warm_start if a.warm_start is None else a.warm_start
        if a.warm_start is not None:
            over["warm_start"] = a.warm_start
            if not a.warm_start:  # a refit from scratch takes train.epochs
                over["refit_epochs"] = None
        if a.refit_epochs is not None:
            if not warm_start:
                p.error(
                    "--refit-epochs: only with --warm-start (a refit from scratch takes --epochs)"
                )
            over["refit_epochs"] = a.refit_epochs
        if a.robots is not None:
            over["robots"] = a.robots
        train = preset.train
        if a.epochs is not None:
            train = train.model_copy(update={"epochs": a.epochs})
        if a.seed:
            over["seed"] = a.seed
            train = train.model_copy(update={"seed": a.seed})
        over["train"] = train
        run_loop(loop_config(a.preset, a.config, **over), a.out, ray_address=a.ray_address)
        print(f"summary: {a.out}/summary.md")
        return 0

    return run


@command(
    "data-study",
    "Table 2: the servo retrained on the first 12, 25, 50, 100 pct of a dataset",
    "handeye data-study runs/loop/data --fractions 0.25,1 --out runs/study",
)
def _data_study(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("data", help="dataset directory (of Parquet shards)")
    p.add_argument("--out", required=True, help="directory for models, evaluations, table, plot")
    p.add_argument(
        "--preset",
        default="cpu",
        choices=_RecipeNames(),
        help="the recipe whose Table 2 (its loop's training, Table 1's evaluation) to use",
    )
    p.add_argument("--config", default=None, help="YAML with StudyConfig keys over the preset")
    p.add_argument(
        "--fractions",
        type=_fractions,
        default=None,
        help="comma list (the preset's; cpu: 0.12,0.25,0.5,1)",
    )
    p.add_argument("--epochs", type=positive_int, default=None, help="epochs of every training run")
    _evaluation_flags(p, protocol="without", preset=True)

    def run(a: argparse.Namespace) -> int:
        from handeye.evaluate.study import data_study
        from handeye.pipelines.recipes import study_config

        overrides = _evaluation_overrides(a, prefix="evaluation.")
        if a.fractions is not None:
            overrides["fractions"] = a.fractions
        if a.epochs is not None:
            overrides["train.epochs"] = a.epochs
        result = data_study(study_config(a.preset, a.config, **overrides), a.data, a.out)
        _print_tables(result)
        return 0

    return run


@command(
    "reproduce",
    "the whole paper: loop, final model, Tables 1 and 2, a servo GIF, a report",
    "handeye reproduce --preset tiny --out runs/tiny",
)
def _reproduce(p: argparse.ArgumentParser) -> Handler:
    p.add_argument("--out", required=True, help="output directory; a rerun continues it")
    p.add_argument(
        "--preset",
        default="cpu",
        choices=_RecipeNames(),
        help="the recipe (tiny: cpu scaled down, for CI)",
    )
    p.add_argument("--config", default=None, help="YAML with ReproduceConfig keys over the preset")
    p.epilog = _config_keys(REPRODUCE_KEYS) + (p.epilog or "")
    p.add_argument("--workers", type=nonnegative_int, default=None, help="evaluation workers (Ray)")
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster (default: local)")

    def run(a: argparse.Namespace) -> int:
        from handeye.pipelines.recipes import reproduce_config
        from handeye.pipelines.reproduce import run_reproduce

        over = {} if a.workers is None else {"evaluation.workers": a.workers}
        report = run_reproduce(reproduce_config(a.preset, a.config, **over), a.out, a.ray_address)
        print(f"report: {report}")
        return 0

    return run


# ---------------------------------------------------------------- entry point


def build_parser() -> argparse.ArgumentParser:
    from handeye import __version__

    parser = _Parser(
        prog="handeye",
        description="Learning hand-eye coordination for robotic grasping.",
        epilog="example:\n  handeye demo --out runs/demo\n\n"
        "'handeye CMD --help' shows a command's flags, their defaults and an example.",
        formatter_class=_Formatter,
    )
    parser.add_argument("--version", action="version", version=f"handeye {__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help=f"show the traceback of a refused input (or set {DEBUG_ENV}=1)",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (help_, example, build) in _COMMANDS.items():
        p = _add_parser(sub, name, help_, example)
        p.set_defaults(_run=build(p), _prog=p.prog)
    return parser


def error_line(error: BaseException) -> str:
    """A named error's message on one line (pydantic's and others' run over several)."""
    from handeye.config import one_line

    return one_line(str(error)) or type(error).__name__


class Interrupted(BaseException):
    """SIGTERM, raised where the command is, as Ctrl-C's KeyboardInterrupt is."""


def _terminate(signum: int, frame: object) -> NoReturn:
    raise Interrupted(signum)


def interrupted_line(prog: str, signum: int, out: str | None) -> str:
    """What an interrupted command says: the signal, and where its finished work is kept
    (every long command writes each finished piece at once, so a rerun continues)."""
    kept = f" in {out}" if out else ""
    return (
        f"{prog}: interrupted by {signal.Signals(signum).name}; everything finished is kept"
        f"{kept}; the same command again continues from there"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """The error boundary: a named error (:class:`HandeyeError`) is a bad input, told in
    one line ``handeye CMD: error: ...`` on stderr with exit status 2; ``--debug`` or
    HANDEYE_DEBUG=1 shows its traceback instead. Ctrl-C (SIGINT) and SIGTERM are one line
    too, with exit status 128 + the signal's number (130, 143). Any other exception is a
    bug and keeps its traceback."""
    args = build_parser().parse_args(argv)
    debug = args.debug or os.environ.get(DEBUG_ENV, "") not in ("", "0")
    _import_pybullet_quietly()
    out = getattr(args, "out", None)
    fresh = Path(out) if isinstance(out, str) and not Path(out).exists() else None
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    try:
        return int(args._run(args) or 0)
    except (KeyboardInterrupt, Interrupted) as e:
        if debug:
            raise
        signum = e.args[0] if isinstance(e, Interrupted) else signal.SIGINT
        print(interrupted_line(args._prog, signum, out), file=sys.stderr)
        return 128 + int(signum)
    except HandeyeError as e:
        if fresh is not None and fresh.is_dir() and not any(fresh.iterdir()):
            fresh.rmdir()  # a refused command leaves no empty --out behind
        if debug:
            raise
        print(f"{args._prog}: error: {error_line(e)}", file=sys.stderr)
        return 2
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
