"""What a user meets at the command line: a refused input is one line on stderr naming
the file, key or flag at fault, exit status 2, no traceback and nothing left behind;
``--json`` output parses; the dataset tools agree."""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from handeye import cli
from handeye.cli import _COMMANDS, _DATA_COMMANDS, build_parser, main
from handeye.data.shards import list_shards, write_records
from handeye.data.synthetic import make_records
from handeye.errors import HandeyeError


def refused(
    argv: list[str], capsys: pytest.CaptureFixture[str], culprit: str, code: int = 2
) -> str:
    """Run ``argv``; assert the exit status and one stderr line naming ``culprit``."""
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse refuses a flag by exiting
        rc = int(e.code or 0)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == code, err
    assert len(lines) == 1, err
    assert lines[0].startswith("handeye"), err
    assert culprit in lines[0], err
    assert "Traceback" not in err
    return lines[0]


def nothing_in(path: Path) -> bool:
    return not path.exists() or not any(path.iterdir())


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    write_records(tmp_path / "ds", make_records(4, steps=2, size=8), records_per_shard=2)
    return tmp_path / "ds"


# ---------------------------------------------------------------- checkpoints


def foreign_bytes(n: int) -> bytes:
    """Seeded noise that opens like pickle protocol 54, on which torch warns before it fails."""
    return b"\x80\x36" + np.random.default_rng(n).bytes(n - 2)


def test_random_bytes_as_checkpoint(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "random.pt"
    bad.write_bytes(foreign_bytes(4096))
    out = tmp_path / "out" / "model.pt"
    line = refused(["export", str(bad), "--out", str(out)], capsys, str(bad))
    assert "weights_only" not in line and "not a readable checkpoint" in line
    assert not (tmp_path / "out").exists()


def test_text_file_as_checkpoint(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "notes.pt"
    bad.write_text("hello, this is not a network\n")
    line = refused(["export", str(bad), "--out", str(tmp_path / "m.pt")], capsys, str(bad))
    assert "101" not in line and "expected a file written by handeye" in line
    assert not (tmp_path / "m.pt").exists()


def test_debug_flag_and_environment_show_the_traceback(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bad = tmp_path / "random.pt"
    bad.write_bytes(foreign_bytes(256))
    argv = ["export", str(bad), "--out", str(tmp_path / "m.pt")]
    with pytest.raises(HandeyeError, match="not a readable checkpoint"):
        main(["--debug", *argv])
    monkeypatch.setenv("HANDEYE_DEBUG", "1")
    with pytest.raises(HandeyeError):
        main(argv)


def test_a_refused_collect_leaves_no_out_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "random.pt"
    bad.write_bytes(foreign_bytes(256))
    out = tmp_path / "collected"
    argv = ["collect", "--attempts", "2", "--robots", "1", "--checkpoint", str(bad)]
    refused([*argv, "--out", str(out)], capsys, str(bad))
    assert not out.exists()


def test_an_unexpected_error_keeps_its_traceback(
    dataset: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import handeye.data.inspect

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("a bug")

    monkeypatch.setattr(handeye.data.inspect, "dataset_info", broken)
    with pytest.raises(RuntimeError, match="a bug"):
        main(["data", "info", str(dataset)])


def test_the_installed_command_prints_one_line(tmp_path: Path) -> None:
    """The real process: no import-time lines from PyBullet, no traceback."""
    bad = tmp_path / "random.pt"
    bad.write_bytes(foreign_bytes(512))
    argv = [sys.executable, "-m", "handeye.cli", "export", str(bad), "--out", "m.pt"]
    done = subprocess.run(argv, capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [done.stderr.strip()]
    assert done.stderr.startswith(f"handeye export: error: {bad}: not a readable checkpoint")
    assert done.stdout == "" and not (tmp_path / "m.pt").exists()


# ---------------------------------------------------------------- flags


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["demo", "--attempts", "0"], "--attempts"),
        (["demo", "--robots", "0"], "--robots"),
        (["demo", "--steps", "1"], "--steps"),
        (["collect", "--attempts", "0"], "--attempts"),
        (["collect", "--attempts", "4", "--epsilon", "1.5"], "--epsilon"),
        (["collect", "--attempts", "4", "--records-per-shard", "0"], "--records-per-shard"),
        (["servo", "--checkpoint", "x.pt", "--attempts", "0"], "--attempts"),
        (["servo", "--checkpoint", "x.pt", "--attempts", "-1"], "--attempts"),
        (["cameras", "--robots", "0"], "--robots"),
        (["train", "DATA", "--fraction", "0"], "--fraction"),
        (["train", "DATA", "--lr", "-1"], "--lr"),
        (["evaluate", "--attempts", "0"], "--attempts"),
        (["data-study", "DATA", "--fractions", "0.5,0"], "--fractions"),
        (["data", "show", "DATA", "--out", "g.png", "--attempts", "0"], "--attempts"),
    ],
)
def test_bad_counts_and_probabilities_are_refused_before_anything_is_written(
    argv: list[str], flag: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    full = [*argv, "--out", str(out)] if "--out" not in argv else argv
    line = refused(full, capsys, flag)
    assert "expected" in line
    assert not out.exists()


def test_every_help_shows_defaults_and_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    assert "example:" in parser.format_help()
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.startswith("handeye 0.")
    commands = [[n] for n in _COMMANDS if n != "data"] + [["data", n] for n in _DATA_COMMANDS]
    for argv in commands:
        with pytest.raises(SystemExit):
            main([*argv, "--help"])
        text = capsys.readouterr().out
        assert "example:\n  handeye " + " ".join(argv) in text, argv
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    assert "(default: 4)" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "keys", "cls"),
    [
        (["train"], cli.TRAIN_KEYS, "handeye.train.config:TrainConfig"),
        (["evaluate"], cli.EVALUATION_KEYS, "handeye.evaluate.config:EvaluationConfig"),
        (["loop"], cli.LOOP_KEYS, "handeye.pipelines.loop:LoopConfig"),
        (["reproduce"], cli.REPRODUCE_KEYS, "handeye.pipelines.reproduce:ReproduceConfig"),
        (["collect"], cli.CELL_KEYS, "handeye.sim.config:CellConfig"),
    ],
)
def test_the_help_lists_config_keys_that_exist(
    argv: list[str], keys: dict[str, str], cls: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Each key a command's --help lists for its YAML is a field of that config class, so
    that the list cannot outlive a removed setting."""
    module, name = cls.split(":")
    root = getattr(importlib.import_module(module), name)
    for key, line in keys.items():
        model = root
        *blocks, last = key.split(".")
        for block in blocks:
            model = model.model_fields[block].annotation
        assert last in model.model_fields, key
        # a default the line quotes is the field's
        quoted = re.search(r"\(([-+0-9.e]+|true|false|i0)\)$", line)
        if quoted:
            default = model.model_fields[last].default
            want = quoted.group(1)
            if isinstance(default, bool):
                assert want == str(default).lower(), key
            elif isinstance(default, int | float):
                assert float(want) == default, key
            else:
                assert want == default, key
    with pytest.raises(SystemExit):
        main([*argv, "--help"])
    text = capsys.readouterr().out
    assert all(f"  {key}: " in text for key in keys)


# ---------------------------------------------------------------- configs


def test_config_with_an_unknown_key_is_one_line_naming_file_and_key(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "train.yaml"
    cfg.write_text("epochs: 0\nmodel: {crop: 3}\n")
    out = tmp_path / "run"
    line = refused(["train", str(dataset), "--config", str(cfg), "--out", str(out)], capsys, "")
    assert line.startswith(f"handeye train: error: {cfg}: invalid TrainConfig: ")
    assert "epochs" in line and "model.crop" in line and "overrides" not in line
    assert not out.exists()


def test_malformed_yaml_names_the_file(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "broken.yaml"
    cfg.write_text("epochs: [1,\nlr: }\n")
    out = tmp_path / "run"
    line = refused(["train", str(dataset), "--config", str(cfg), "--out", str(out)], capsys, "")
    assert f"{cfg}: not valid YAML: line 2" in line and "ParserError" not in line
    assert not out.exists()


# ---------------------------------------------------------------- datasets


def test_demo_into_a_folder_that_holds_a_demo_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    write_records(tmp_path / "demo" / "data", make_records(2, steps=2, size=8), prefix="demo")
    before = list_shards(tmp_path / "demo" / "data")
    refused(["demo", "--out", str(tmp_path / "demo")], capsys, "--out")
    assert list_shards(tmp_path / "demo" / "data") == before
    assert not (tmp_path / "demo" / "cameras.png").exists()


def test_info_finds_the_shards_of_a_demo_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    write_records(tmp_path / "demo" / "data", make_records(3, steps=2, size=8))
    assert main(["data", "info", str(tmp_path / "demo"), "--json"]) == 0
    captured = capsys.readouterr()
    info = json.loads(captured.out)
    assert info["attempts"] == 3 and info["path"] == str(tmp_path / "demo" / "data")
    assert "reading" in captured.err
    (tmp_path / "empty").mkdir()
    refused(["data", "info", str(tmp_path / "empty")], capsys, "no shards")


def test_info_counts_and_warns_about_repeated_ids(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recs = make_records(3, steps=2, size=8)
    write_records(tmp_path / "ds", recs)
    write_records(tmp_path / "ds", recs[:2])  # the same attempts written again
    assert main(["data", "info", str(tmp_path / "ds"), "--json"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["duplicate_ids"] == 2
    assert "warning: " in captured.err and "2 attempts repeat an episode id" in captured.err
    assert main(["data", "info", str(tmp_path / "ds")]) == 0
    assert "repeated episode ids" in capsys.readouterr().out


def _damage(shard: Path, size: int = 20_000) -> None:
    """Zero ``size`` bytes in the middle of a file (a bad disk block, a torn copy)."""
    data = bytearray(shard.read_bytes())
    mid, size = len(data) // 2, min(size, len(data) // 4)
    data[mid - size // 2 : mid + size // 2] = bytes(size)
    shard.write_bytes(bytes(data))


def test_verify_names_a_shard_damaged_in_the_middle(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    paths = write_records(tmp_path / "ds", make_records(8, steps=3, size=64), records_per_shard=4)
    assert main(["data", "verify", str(tmp_path / "ds"), "--json"]) == 0
    clean = json.loads(capsys.readouterr().out)
    assert clean["ok"] and clean["attempts"] == 8 and clean["images"] == 8 * 4 * 2
    _damage(paths[1])
    assert main(["data", "verify", str(tmp_path / "ds"), "--json"]) == 1
    captured = capsys.readouterr()
    report = json.loads(captured.out)
    assert not report["ok"] and report["bad_shards"] == [str(paths[1])]
    assert report["faults"] and all(f["shard"] == str(paths[1]) for f in report["faults"])
    assert all(f["row"] is not None for f in report["faults"])
    assert 4 <= report["attempts"] < 8
    assert str(paths[1]) in captured.err.strip().splitlines()[-1]
    assert main(["data", "verify", str(tmp_path / "ds")]) == 1
    text = capsys.readouterr().out
    assert f"{paths[1]} row " in text
    # show and train meet the damage as a one-line error, not a traceback
    grid = tmp_path / "grid.png"
    refused(["data", "show", str(tmp_path / "ds"), "--attempts", "8", "--out", str(grid)],
            capsys, str(paths[1]))  # fmt: skip
    assert not grid.exists()
    (tmp_path / "t.yaml").write_text(
        "model: {image_size: 64, crop_size: 64}\nval_robots: []\nval_objects: 0.0\nepochs: 1\n"
    )
    train = ["train", str(tmp_path / "ds"), "--out", str(tmp_path / "run")]
    refused([*train, "--config", str(tmp_path / "t.yaml")], capsys, str(paths[1]))


# ---------------------------------------------------------------- evaluate


def small_evaluation(tmp_path: Path) -> list[str]:
    (tmp_path / "tiny.yaml").write_text(
        "cell: {camera: {width: 48, height: 48}}\n"
        "with_replacement: {session_attempts: 1, objects: 2}\n"
    )
    return [
        "evaluate", "--methods", "random", "--config", str(tmp_path / "tiny.yaml"),
        "--protocol", "with", "--attempts", "1", "--steps", "2", "--workers", "0",
    ]  # fmt: skip


@pytest.mark.sim
def test_evaluate_json_is_the_whole_stdout_and_a_rerun_says_it_reuses(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    argv = [*small_evaluation(tmp_path), "--out", str(tmp_path / "out"), "--json"]
    assert main(argv) == 0
    captured = capfd.readouterr()
    first = json.loads(captured.out)
    assert "argv[0]=" in captured.err  # PyBullet's line at connect, sent to stderr
    assert [r["method"] for r in first["rates"]] == ["random"]
    assert main(argv) == 0
    captured = capfd.readouterr()
    assert json.loads(captured.out) == first
    assert "reused" in captured.err


def test_evaluate_into_a_folder_of_other_settings_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    report = {"config": {"seed": 7, "robots": 9, "workers": 0}, "checkpoint": None}
    (out / "evaluation.json").write_text(json.dumps(report))
    (out / "table1.md").write_text("the earlier table")
    line = refused([*small_evaluation(tmp_path), "--out", str(out)], capsys, f"--out {out}")
    assert "other settings" in line and "seed" in line and "robots" in line
    assert (out / "table1.md").read_text() == "the earlier table"


def test_evaluate_into_a_folder_of_another_network_at_the_same_path_is_refused(
    tmp_path: Path,
) -> None:
    from handeye.cli import _claim_evaluation
    from handeye.config import ConfigError
    from handeye.model.checkpoint import load_checkpoint, save_checkpoint
    from handeye.model.config import ModelConfig
    from handeye.model.network import GraspNet

    cfg = ModelConfig(image_size=32, crop_size=28, filters=8, fc_units=8, pool_strides=(2, 2, 2))
    path = save_checkpoint(tmp_path / "model.pt", GraspNet(cfg))
    config = {"methods": ["servo"], "seed": 0}
    out = tmp_path / "out"
    out.mkdir()
    report = {"config": config, "checkpoint": str(path), "model_version": "an earlier network"}
    (out / "evaluation.json").write_text(json.dumps(report))
    with pytest.raises(ConfigError, match="--checkpoint differ"):
        _claim_evaluation(out, config, load_checkpoint(path))


def test_evaluate_refuses_a_network_option_that_reshapes_its_layers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from handeye.model.checkpoint import save_checkpoint
    from handeye.model.config import ModelConfig
    from handeye.model.network import GraspNet

    cfg = ModelConfig(image_size=48, crop_size=44, filters=8, fc_units=8, pool_strides=(2, 2, 2))
    path = save_checkpoint(tmp_path / "model.pt", GraspNet(cfg))
    argv = [*small_evaluation(tmp_path), "--checkpoint", str(path), "--out", str(tmp_path / "o")]
    argv[argv.index("random")] = "servo"
    line = refused([*argv, "--model", "filters=4"], capsys, "model options")
    assert "layers" in line and not (tmp_path / "o").exists()
    refused([*argv, "--model", "filters"], capsys, "--model")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(
    "command",
    [["collect", "--attempts", "1"], ["evaluate", "--methods", "random", "--workers", "2"]],
)
def test_a_ray_address_where_nothing_listens_is_one_line_not_a_hang(
    command: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    address = f"127.0.0.1:{free_port()}"
    argv = [*command, "--out", str(out), "--ray-address", address]
    line = refused(argv, capsys, "--ray-address")
    assert address in line and "no Ray cluster answers" in line
    assert nothing_in(out)
    refused(
        ["collect", "--attempts", "1", "--out", str(out), "--ray-address", "x"], capsys, "HOST:PORT"
    )


# ---------------------------------------------------------------- a cluster from `ray start`


def kill_processes_under(root: Path) -> None:
    """SIGKILL every process whose command line names ``root`` (what ``ray start`` left
    running there), each by its id; never ``ray stop``, which stops every Ray instance on
    the machine."""
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        with contextlib.suppress(OSError, ValueError):
            if str(root).encode() in cmdline.read_bytes():
                os.kill(int(cmdline.parent.name), signal.SIGKILL)


@pytest.fixture(scope="module")
def ray_start_cluster() -> Iterator[str]:
    """Two nodes of 1 CPU each started as docs/scaling.md says: ``ray start --head --port
    P`` and ``ray start --address 127.0.0.1:P`` (their files in a private temp dir, and
    RAY_TMPDIR too: no other Ray on the machine finds this cluster); the address
    ``127.0.0.1:P``. Their processes are killed at the end, even on a failure."""
    root = Path(tempfile.mkdtemp(prefix="hx", dir="/tmp"))  # short: socket paths
    port = free_port()
    ray_bin = str(Path(sys.executable).parent / "ray")
    head = [
        "--head", "--port", str(port), "--include-dashboard", "false",
        "--ray-client-server-port", str(free_port()),
    ]  # fmt: skip
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("RAY_TMPDIR", str(root))
            for node in (head, ["--address", f"127.0.0.1:{port}"]):
                argv = [
                    ray_bin, "start", *node, "--num-cpus", "1", "--temp-dir", str(root),
                    "--disable-usage-stats", "--dashboard-agent-listen-port", str(free_port()),
                ]  # fmt: skip
                started = subprocess.run(argv, capture_output=True, text=True, timeout=180)
                assert started.returncode == 0, started.stdout + started.stderr
            yield f"127.0.0.1:{port}"
    finally:
        kill_processes_under(root)
        shutil.rmtree(root, ignore_errors=True)


@pytest.mark.ray
@pytest.mark.sim
def test_collect_on_a_cluster_from_ray_start(
    ray_start_cluster: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import ray

    from handeye.data.shards import read_index

    out = tmp_path / "ds"
    argv = ["collect", "--robots", "2", "--attempts", "2", "--steps", "2", "--out", str(out)]
    assert main([*argv, "--ray-address", ray_start_cluster]) == 0, capsys.readouterr().err
    ids = sorted(read_index(out).column("episode_id").to_pylist())
    assert ids == ["r0-robot000-00000000", "r0-robot001-00000001"]  # a robot on each node
    assert not ray.is_initialized()  # the command's session ended with it


@pytest.mark.ray
def test_a_cluster_of_another_ray_version_is_named_in_one_line(
    ray_start_cluster: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import ray
    import ray._private.utils as ray_utils

    py = ".".join(map(str, sys.version_info[:3]))
    # this process claims other versions: Ray's own check on connecting then refuses it
    monkeypatch.setattr(ray_utils, "compute_version_info", lambda: ("2.0.0", "3.9.1"))
    out = tmp_path / "ds"
    argv = ["collect", "--attempts", "1", "--out", str(out), "--ray-address", ray_start_cluster]
    line = refused(argv, capsys, f"--ray-address {ray_start_cluster}")
    assert f"the cluster runs Ray {ray.__version__} on Python {py}" in line
    assert "this process Ray 2.0.0 on Python 3.9.1" in line
    assert not ray.is_initialized() and nothing_in(out)
