"""Ctrl-C (SIGINT) and SIGTERM of a long command: one line saying what was kept, exit
status 128 + the signal, no traceback, and the same command again finishes the work."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from handeye.cli import interrupted_line
from handeye.data.shards import list_shards, read_index

HANDEYE = [sys.executable, "-c", "import sys; from handeye.cli import main; sys.exit(main())"]


def interrupt_when(
    argv: list[str], ready: Callable[[], bool], signum: int, timeout: float = 300
) -> tuple[int, str]:
    """Run ``argv``, send ``signum`` once ``ready()``; the exit status and stderr.

    The command starts with SIGINT at its default, as in a terminal's foreground: a shell
    starts background jobs (``make test &``, nohup) with SIGINT ignored, and Python keeps
    an ignored SIGINT ignored."""
    proc = subprocess.Popen(
        argv,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None, f"finished before it was interrupted: {proc.stderr}"
        assert time.monotonic() < deadline, "never got ready"
        time.sleep(0.2)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


def said_once(err: str, signum: int) -> None:
    assert "Traceback" not in err, err
    said = [line for line in err.splitlines() if "interrupted by" in line]
    assert len(said) == 1 and signal.Signals(signum).name in said[0], err


def test_the_line_names_the_signal_and_the_output() -> None:
    line = interrupted_line("handeye collect", signal.SIGTERM, "runs/x")
    assert line.startswith("handeye collect: interrupted by SIGTERM") and "runs/x" in line


@pytest.mark.sim
def test_sigterm_of_evaluate_keeps_its_sessions_and_a_rerun_finishes(tmp_path: Path) -> None:
    config = tmp_path / "eval.yaml"
    config.write_text("with_replacement: {session_attempts: 2, objects: 3}\n")
    out = tmp_path / "eval"
    argv = [*HANDEYE, "evaluate", "--methods", "random", "--protocol", "with", "--attempts"]
    argv += ["6", "--steps", "2", "--workers", "0", "--config", str(config), "--out", str(out)]
    journal = out / "jobs.jsonl"

    def one_session() -> bool:
        return journal.is_file() and journal.read_text().count("\n") >= 1

    rc, err = interrupt_when(argv, one_session, signal.SIGTERM)
    assert rc == 128 + signal.SIGTERM, err
    said_once(err, signal.SIGTERM)
    kept = journal.read_text().count("\n")
    assert 1 <= kept < 3 and not (out / "evaluation.json").exists()
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    result = json.loads((out / "evaluation.json").read_text())
    assert len(result["attempts"]) == 6
    assert journal.read_text().count("\n") == 3  # the kept sessions were not run again


@pytest.mark.sim
@pytest.mark.ray
@pytest.mark.slow  # Ray's start
def test_ctrl_c_of_collect_keeps_its_shards_and_a_rerun_finishes(tmp_path: Path) -> None:
    out = tmp_path / "data"
    argv = [*HANDEYE, "collect", "--robots", "1", "--attempts", "40", "--steps", "2"]
    argv += ["--records-per-shard", "2", "--out", str(out)]

    def first_shard() -> bool:
        return out.is_dir() and len(list_shards(out)) >= 1

    rc, err = interrupt_when(argv, first_shard, signal.SIGINT)
    assert rc == 128 + signal.SIGINT, err
    said_once(err, signal.SIGINT)
    kept = read_index(out).num_rows
    assert 2 <= kept < 40
    verify = subprocess.run([*HANDEYE, "data", "verify", str(out)], capture_output=True)
    assert verify.returncode == 0, verify.stderr
    done = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    ids = read_index(out)["episode_id"].to_pylist()
    assert len(ids) == 40 and len(set(ids)) == 40
