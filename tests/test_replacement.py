"""``benchmarks/diagnostics/replacement.py``: what follows a success with replacement."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "diagnostics" / "replacement.py"


def attempt(method: str, session: int, k: int, held: str | None, protocol: str = "with") -> dict:
    return {
        "method": method,
        "protocol": protocol,
        "session": session,
        "attempt": k,
        "success": held is not None,
        "held_name": held,
    }


def write_jobs(out: Path) -> Path:
    out.mkdir()
    planner = [  # session 0 written out of order: the script sorts by attempt
        attempt("hand-engineered", 0, 1, "a"),
        attempt("hand-engineered", 0, 0, "a"),
        attempt("hand-engineered", 0, 2, None),
        attempt("hand-engineered", 0, 3, "b"),
    ]
    servo = [attempt("servo", 1, 0, "a"), attempt("servo", 1, 1, "c"), attempt("servo", 1, 2, None)]
    without = [attempt("servo", 0, k, "a", protocol="w30") for k in range(3)]
    jobs = [{"job": "he", "attempts": planner}, {"job": "servo", "attempts": servo + without}]
    (out / "jobs.jsonl").write_text("\n".join(json.dumps(j) for j in jobs) + "\n")
    return out


def test_counts_what_follows_each_attempt_and_the_object_grasped_again(tmp_path: Path) -> None:
    run = write_jobs(tmp_path / "run")
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(run)], capture_output=True, text=True, check=True
    )
    doc = json.loads(out.stdout)
    he, servo = doc["hand-engineered"], doc["servo"]
    # a, a, miss, b: after the two successes one success and one miss; after the miss, b
    assert he["attempts"] == 4 and he["success"] == 0.75
    assert he["after_success"] == [2, 0.5] and he["after_failure"] == [1, 1.0]
    assert he["regrasped"] == 1 and he["regrasped_share_of_successes"] == round(1 / 3, 4)
    # the without-replacement attempts are left out; a then c is not the same object
    assert servo["attempts"] == 3 and servo["regrasped"] == 0
    assert servo["after_success"] == [2, 0.5] and servo["after_failure"] == [0, None]


def test_a_directory_without_jobs_is_a_one_line_error(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path)], capture_output=True, text=True
    )
    assert out.returncode == 2
    assert "jobs.jsonl: not found" in out.stderr and "Traceback" not in out.stderr
