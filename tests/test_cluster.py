"""Collection and evaluation on a multi-node Ray cluster on this machine, with real raylets
(``ray.cluster_utils.Cluster``: a head and a second node, 1 CPU each), the second node
removed mid-run. (The command line against a cluster from ``ray start --head``:
tests/test_cli_errors.py.)

Every Ray file goes under a temporary RAY_TMPDIR, so that no other Ray instance on the
machine finds these clusters (``ray.init()`` connects to the last one ``ray start`` wrote
into its temp dir) and no process outlives the module.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

import pytest

from handeye.collect import AttemptSummary, CollectError, collect, collect_config, episode_id
from handeye.data.shards import read_index
from handeye.data.verify import verify_dataset

ray = pytest.importorskip("ray")
from ray.cluster_utils import Cluster  # noqa: E402

pytestmark = [pytest.mark.ray, pytest.mark.sim]

TINY = {"cell.camera.width": 32, "cell.camera.height": 32, "cell.objects.per_bin": 2}

#: put on node B's PYTHONPATH: while the flag file beside it exists, B's processes cannot
#: read the fleet's node-check marker, as on a node that does not mount the shared --out
HIDE_MARKERS = """\
import os
import pathlib

_FLAG = os.path.join(os.path.dirname(os.path.abspath(__file__)), "hide-markers")
_read_text = pathlib.Path.read_text


def _hiding_read_text(self, *args, **kwargs):
    if self.name.startswith(".handeye-node-check-") and os.path.exists(_FLAG):
        raise FileNotFoundError(2, "No such file or directory", str(self))
    return _read_text(self, *args, **kwargs)


pathlib.Path.read_text = _hiding_read_text
"""


def tiny_config(attempts: int, **kw: Any) -> Any:
    kw = {"robots": 2, "steps": 2, "records_per_shard": 2, **kw}
    return collect_config(attempts, **kw, **TINY)


def ids(out: Path) -> list[str]:
    return sorted(read_index(out).column("episode_id").to_pylist())


def expected_ids(n: int, robots: int = 2) -> list[str]:
    return sorted(episode_id(0, i % robots, i) for i in range(n))


class TwoNodes:
    """A head node (the driver's) and node B, 1 CPU each; B can be removed and re-added."""

    def __init__(self, root: Path) -> None:
        self.hooks = root / "hooks"
        self.hooks.mkdir()
        (self.hooks / "sitecustomize.py").write_text(HIDE_MARKERS)
        self.cluster = Cluster(
            initialize_head=True,
            head_node_args={"num_cpus": 1, "include_dashboard": False},
            enable_token_auth=False,
        )
        self.b: Any = None

    @property
    def address(self) -> str:
        return str(self.cluster.address)

    def ensure_b(self) -> Any:
        if self.b is None:
            path = os.pathsep.join(p for p in (str(self.hooks), os.environ.get("PYTHONPATH")) if p)
            self.b = self.cluster.add_node(num_cpus=1, env_vars={"PYTHONPATH": path})
            self.cluster.wait_for_nodes()
        return self.b

    def remove_b(self) -> None:
        self.cluster.remove_node(self.b)
        self.b = None

    def hide_markers_on_b(self, hide: bool) -> None:
        flag = self.hooks / "hide-markers"
        flag.touch() if hide else flag.unlink(missing_ok=True)

    def b_runs(self, title: str) -> bool:
        """Whether one of node B's worker processes is running ``title`` (a task's or an
        actor's name, as Ray sets it in the process title)."""
        raylet = self.b.all_processes["raylet"][0].process.pid
        for stat in Path("/proc").glob("[0-9]*/stat"):
            with contextlib.suppress(OSError, IndexError):
                if int(stat.read_text().rsplit(")", 1)[1].split()[1]) != raylet:
                    continue
                if (stat.parent / "cmdline").read_bytes().startswith(title.encode()):
                    return True
        return False


@pytest.fixture(scope="module")
def ray_tmpdir() -> Iterator[Path]:
    """A short private RAY_TMPDIR (unix socket paths have a length limit)."""
    root = Path(tempfile.mkdtemp(prefix="hx", dir="/tmp"))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RAY_TMPDIR", str(root))
        yield root
    shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def nodes(ray_tmpdir: Path) -> Iterator[TwoNodes]:
    two = TwoNodes(ray_tmpdir)
    try:
        yield two
    finally:
        two.cluster.shutdown()


@pytest.fixture
def two_nodes(nodes: TwoNodes) -> Iterator[TwoNodes]:
    """Both nodes up, nothing hidden, no driver connected before and after the test."""
    nodes.ensure_b()
    nodes.hide_markers_on_b(False)
    yield nodes
    ray.shutdown()
    nodes.hide_markers_on_b(False)


# ---------------------------------------------------------------- where the shards go


def test_a_node_that_does_not_see_out_is_refused_before_any_attempt(
    two_nodes: TwoNodes, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    two_nodes.hide_markers_on_b(True)
    with pytest.raises(CollectError) as refused:
        collect(tiny_config(4), out, ray_address=two_nodes.address, progress=False)
    line = str(refused.value)
    assert "\n" not in line and f"--out {out.resolve()}" in line
    assert f"id {two_nodes.b.node_id}" in line and "cannot read it" in line
    assert two_nodes.cluster.head_node.node_id not in line  # the head sees it
    assert list(out.iterdir()) == []  # no attempt ran, no marker left behind


# ---------------------------------------------------------------- collection


def test_two_node_collection_loses_a_node_and_finishes_every_attempt_once(
    two_nodes: TwoNodes, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    b = two_nodes.b.node_id
    seen: dict[int, set[str]] = {}  # robot -> nodes it replied from
    lost: list[int] = []  # robot ids that were on B when it went

    def remove_b_after_its_first_shard(reply: AttemptSummary) -> None:
        seen.setdefault(reply.robot_id, set()).add(reply.node)
        if reply.node == b and reply.written and not lost:
            lost.append(reply.robot_id)
            two_nodes.remove_b()

    summary = collect(
        tiny_config(12),
        out,
        ray_address=two_nodes.address,
        progress=False,
        on_attempt=remove_b_after_its_first_shard,
    )
    head = two_nodes.cluster.head_node.node_id
    assert lost and {n for s in seen.values() for n in s} == {head, b}  # spread over both
    assert seen[lost[0]] == {head, b}  # the lost robot came back on the head
    assert summary.restarts == 1 and summary.new == 12
    assert ids(out) == expected_ids(12)  # every attempt exactly once
    report = verify_dataset(out)
    assert report.ok and report.attempts == 12, report.faults


def test_lost_robots_with_no_cpu_left_stop_the_collection_and_a_rerun_completes(
    two_nodes: TwoNodes, tmp_path: Path
) -> None:
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    out = tmp_path / "ds"
    config = tiny_config(6, robots=1, placement_timeout=2.0)
    ray.init(address=two_nodes.address, include_dashboard=False, log_to_driver=False)
    head = two_nodes.cluster.head_node.node_id
    affinity = NodeAffinitySchedulingStrategy(head, soft=False)

    @ray.remote(num_cpus=1, scheduling_strategy=affinity)
    class OtherJob:  # holds the head's only CPU
        def ready(self) -> bool:
            return True

    other = OtherJob.remote()  # type: ignore[attr-defined]
    assert ray.get(other.ready.remote())

    def remove_b(reply: AttemptSummary) -> None:
        if reply.written and two_nodes.b is not None:
            two_nodes.remove_b()

    with pytest.raises(CollectError) as stopped:
        collect(config, out, progress=False, on_attempt=remove_b)
    line = str(stopped.value)
    assert "\n" not in line and line.startswith("robot 0 cannot be placed")
    assert "0 free" in line and "run the same command again" in line
    kept = ids(out)
    assert 0 < len(kept) < 6

    two_nodes.ensure_b()  # a node rejoins
    again = collect(config, out, progress=False)
    assert (again.new, again.skipped) == (6 - len(kept), len(kept))
    assert ids(out) == expected_ids(6, robots=1)
    assert verify_dataset(out).ok


# ---------------------------------------------------------------- evaluation


def test_two_node_evaluation_loses_a_node_and_gives_the_single_node_table(
    two_nodes: TwoNodes, tmp_path: Path
) -> None:
    from handeye.evaluate import evaluate, evaluation_config

    config = evaluation_config(**{
        "methods": ["random", "hand-engineered"], "protocols": ["with"], "attempt.steps": 2,
        "with_replacement.attempts": 4, "with_replacement.session_attempts": 1,
        "with_replacement.objects": 2, "cell.camera.width": 32, "cell.camera.height": 32,
    })  # fmt: skip
    single = evaluate(config, None, tmp_path / "single")  # in this process

    journal = tmp_path / "two" / "jobs.jsonl"
    removed = threading.Event()

    def remove_b_while_it_runs_a_session() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            finished = journal.is_file() and journal.read_text().count("\n") >= 1
            if finished and two_nodes.b_runs("ray::_ray_job"):
                two_nodes.remove_b()
                removed.set()
                return
            time.sleep(0.02)

    watcher = threading.Thread(target=remove_b_while_it_runs_a_session, daemon=True)
    watcher.start()
    two = evaluate(
        config.model_copy(update={"workers": 2, "ray_address": two_nodes.address}),
        None,
        tmp_path / "two",
    )
    watcher.join()
    assert removed.is_set()  # B went while a session ran there
    assert (tmp_path / "two" / "table1.md").read_text() == single.files["table"].read_text()
    assert [r.to_dict() for r in two.rates] == [r.to_dict() for r in single.rates]
    assert [outcome(a) for a in two.attempts] == [outcome(a) for a in single.attempts]
    jobs = [json.loads(line)["job"] for line in journal.read_text().splitlines()]
    assert len(jobs) == len(set(jobs)) == 8  # every session once: none lost, none twice


def outcome(a: Any) -> dict[str, object]:
    """An attempt's result without its wall time."""
    return {k: v for k, v in asdict(a).items() if k != "seconds"}
