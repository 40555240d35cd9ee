"""The fleet: a tiny collection, resuming it, a robot's worker killed mid-run, bad input."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from handeye.cli import main
from handeye.collect import (
    AttemptSummary,
    CollectError,
    attempt_seed,
    collect,
    collect_config,
    episode_id,
)
from handeye.config import ConfigError
from handeye.data.shards import list_shards, read_index, read_records, shard_config
from handeye.sim.variation import sample_variation

ray = pytest.importorskip("ray")

SIZE = 32
TINY = {"cell.camera.width": SIZE, "cell.camera.height": SIZE, "cell.objects.per_bin": 2}


def tiny_config(attempts: int, **kw: Any) -> Any:
    kw = {"robots": 2, "steps": 2, "records_per_shard": 2, **kw}
    return collect_config(attempts, **kw, **TINY)


def ids(out: Path) -> list[str]:
    return sorted(read_index(out).column("episode_id").to_pylist())


def expected_ids(n: int, robots: int = 2, round: int = 0) -> list[str]:
    return sorted(episode_id(round, i % robots, i) for i in range(n))


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    """One local Ray instance for the module: collect() uses the running one."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


# ---------------------------------------------------------------- no Ray needed


def test_a_seeded_round_with_ids_from_before_the_seed_is_refused(tmp_path: Path) -> None:
    from handeye.collect.fleet import _check_seeded_ids

    config = tiny_config(4, seed=2)
    with pytest.raises(CollectError, match="without its seed 2"):
        _check_seeded_ids(tmp_path, config, {"r0-robot000-00000000"})
    _check_seeded_ids(tmp_path, config, {"s2-r0-robot000-00000000"})  # today's ids
    _check_seeded_ids(tmp_path, tiny_config(4), {"r0-robot000-00000000"})  # seed 0


def test_ids_and_seeds_depend_only_on_round_robot_attempt() -> None:
    assert episode_id(1, 3, 17) == "r1-robot003-00000017"
    # another seed gives other ids: datasets of two seeds can be trained on together
    assert episode_id(1, 3, 17, seed=2) == "s2-r1-robot003-00000017"
    assert attempt_seed(0, 1, 3, 17) == attempt_seed(0, 1, 3, 17)
    seeds = {attempt_seed(0, r, k, i) for r in range(2) for k in range(3) for i in range(5)}
    assert len(seeds) == 30


def test_config_rejects_unknown_keys_and_options_of_the_other_policy() -> None:
    with pytest.raises(ConfigError, match="bogus"):
        collect_config(4, **{"bogus": 1})
    with pytest.raises(ConfigError, match="checkpoint"):
        collect_config(4, epsilon=0.2)
    with pytest.raises(ConfigError, match="random_approach"):
        collect_config(4, random_approach=0.5, checkpoint="run")
    assert collect_config(4, random_approach=0.5).random_approach == 0.5
    aimed = collect_config(4, random_approach=1.0, random_goal="objects")
    assert aimed.random_goal == "objects"
    with pytest.raises(ConfigError, match="random_goal"):
        collect_config(4, random_goal="objects")  # no closing-in moves to aim
    with pytest.raises(ConfigError, match="robots"):
        collect_config(4, robots=0)


def test_out_that_is_a_file_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    afile = tmp_path / "data.txt"
    afile.write_text("not a directory")
    with pytest.raises(CollectError, match=r"--out .*data\.txt.*is a file"):
        collect(tiny_config(2), afile, progress=False)
    assert main(["collect", "--robots", "2", "--attempts", "2", "--out", str(afile)]) == 2
    assert "handeye collect: error:" in capsys.readouterr().err


def test_checkpoint_of_another_image_size_is_refused(tmp_path: Path) -> None:
    from handeye.model.checkpoint import CheckpointError, save_checkpoint
    from handeye.model.config import ModelConfig
    from handeye.model.network import GraspNet

    model = GraspNet(ModelConfig(image_size=20, crop_size=16, filters=8, fc_units=8))
    save_checkpoint(tmp_path / "run" / "best.pt", model)
    with pytest.raises(ConfigError, match=r"cell.camera is 32x32 but the network takes 20x20"):
        collect(tiny_config(2, checkpoint=tmp_path / "run"), tmp_path / "out", progress=False)
    with pytest.raises(CheckpointError, match="not found"):
        collect(tiny_config(2, checkpoint=tmp_path / "none"), tmp_path / "out", progress=False)


# ---------------------------------------------------------------- with Ray and the simulator


@pytest.mark.ray
@pytest.mark.sim
def test_tiny_collection_then_resume_adds_no_duplicates(local_ray: None, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    config = tiny_config(4)
    first = collect(config, out, progress=False)
    assert (first.new, first.skipped, first.attempts) == (4, 0, 4)
    assert ids(out) == expected_ids(4)
    assert first.bytes == sum(p.stat().st_size for p in list_shards(out)) > 0
    assert all(p.name.startswith(("r0-robot000-", "r0-robot001-")) for p in list_shards(out))

    records = list(read_records(out))
    for r in records:
        assert r.robot_id == r.attempt % 2 and r.round == 0
        assert r.seed == attempt_seed(0, 0, r.robot_id, r.attempt)
        assert r.policy == "random" and r.model_version is None and r.epsilon == 0.0
        assert r.steps == 2 and len(r.images) == 3 and r.images[0].shape == (SIZE, SIZE, 3)
        assert r.poses.shape == (2, 4) and r.label in (0, 1)
        assert r.variation and all(isinstance(o, str) for o in r.objects)
    assert first.successes == sum(r.label for r in records)
    meta = shard_config(list_shards(out)[0])
    assert meta["collect"] == config.model_dump(mode="json")
    assert meta["collect"]["cell"]["camera"]["width"] == SIZE

    again = collect(config, out, progress=False)  # nothing left to do
    assert (again.new, again.skipped) == (0, 4)
    more = collect(tiny_config(7), out, progress=False)
    assert (more.new, more.skipped, more.attempts) == (3, 4, 7)
    assert ids(out) == expected_ids(7)  # each id once

    with pytest.raises(CollectError, match=r"round 0 was collected with other settings.*attempt"):
        collect(tiny_config(8, steps=3), out, progress=False)
    other_round = collect(tiny_config(2, steps=3, round=1), out, progress=False)
    assert other_round.new == 2 and len(ids(out)) == 9


def test_machines_with_their_own_robot_ids_share_one_dataset(
    local_ray: None, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    for first in (0, 1):  # two machines of one robot each
        config = tiny_config(2, robots=1, first_robot=first)
        done = collect(config, out, progress=False)
        assert (done.new, done.skipped) == (2, 0)
    assert ids(out) == sorted(episode_id(0, k, i) for k in (0, 1) for i in (0, 1))
    for r in read_records(out):
        drawn = sample_variation(r.robot_id, config.cell).to_dict()
        assert r.variation == json.loads(json.dumps(drawn))  # robot k's camera, light, wear
        assert r.seed == attempt_seed(0, 0, r.robot_id, r.attempt)
    again = collect(tiny_config(2, robots=1, first_robot=1), out, progress=False)
    assert (again.new, again.skipped) == (0, 2)


def test_a_round_collected_before_a_setting_existed_continues_at_its_default(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import handeye.collect.fleet as fleet

    config = fleet.CollectConfig(attempts=4)
    old = config.model_dump(mode="json")
    del old["random_approach"]  # metadata written before the field was added
    monkeypatch.setattr(fleet, "_round_shards", lambda out, round: [tmp_path / "r0.parquet"])
    monkeypatch.setattr(fleet, "shard_config", lambda path: {"collect": old})
    fleet._check_same_round(tmp_path, config)  # the default: the same round
    with pytest.raises(CollectError, match="random_approach"):
        fleet._check_same_round(tmp_path, config.model_copy(update={"random_approach": 0.5}))


def test_a_round_collected_with_a_since_removed_switch_continues_where_it_held_what_remains(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import handeye.collect.fleet as fleet

    config = fleet.CollectConfig(attempts=4)
    old = config.model_dump(mode="json")
    old["servo"]["refine_scale"] = None  # a servo switch removed since, at its kept value
    monkeypatch.setattr(fleet, "_round_shards", lambda out, round: [tmp_path / "r0.parquet"])
    monkeypatch.setattr(fleet, "shard_config", lambda path: {"collect": old})
    fleet._check_same_round(tmp_path, config)
    old["servo"]["refine_scale"] = 0.3  # a behaviour this version no longer has
    with pytest.raises(ConfigError, match=r"r0.parquet: collect: servo: refine_scale=0.3"):
        fleet._check_same_round(tmp_path, config)


@pytest.mark.ray
@pytest.mark.sim
def test_killed_worker_is_restarted_and_nothing_is_lost_or_doubled(
    local_ray: None, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    killed: list[int] = []

    def kill_robot0_once(reply: AttemptSummary) -> None:
        # robot 0 has buffered, unwritten attempts (4 per shard) and one in flight
        if reply.robot_id == 0 and not reply.written and not killed:
            killed.append(reply.pid)
            os.kill(reply.pid, signal.SIGKILL)

    summary = collect(
        tiny_config(12, records_per_shard=4), out, progress=False, on_attempt=kill_robot0_once
    )
    assert len(killed) == 1 and summary.restarts == 1
    assert summary.new == 12
    assert ids(out) == expected_ids(12)  # exactly N distinct attempts
    assert len(list(read_records(out, columns=["images"]))) == 12  # every shard readable
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary leftovers


@pytest.mark.ray
@pytest.mark.sim
def test_servo_policy_records_model_version_and_epsilon(local_ray: None, tmp_path: Path) -> None:
    from handeye.model.checkpoint import load_checkpoint, save_checkpoint
    from handeye.model.config import ModelConfig
    from handeye.model.network import GraspNet

    cfg = ModelConfig(image_size=SIZE, crop_size=28, filters=8, fc_units=8, pool_strides=(2, 2, 2))
    path = save_checkpoint(tmp_path / "run" / "best.pt", GraspNet(cfg))
    version = load_checkpoint(path).version
    config = tiny_config(2, checkpoint=tmp_path / "run", epsilon=0.5)
    summary = collect(config, tmp_path / "ds", progress=False)
    assert summary.new == 2
    records = list(read_records(tmp_path / "ds", columns=[]))
    assert {(r.policy, r.model_version, r.epsilon) for r in records} == {("servo", version, 0.5)}
    stored = shard_config(list_shards(tmp_path / "ds")[0])["collect"]
    assert stored["checkpoint"] == str(path.resolve())
    assert np.isfinite(summary.attempts_per_second)


@pytest.mark.sim
def test_a_cell_that_cannot_be_repaired_is_replaced(tmp_path: Path) -> None:
    from handeye.collect.fleet import NEW_CELL, RobotWorker
    from handeye.sim.cell import SimulationError

    worker = RobotWorker(0, tiny_config(2, records_per_shard=4), str(tmp_path))
    broken = worker.cell

    def fail() -> list[str]:
        raise SimulationError("robot 0: simulation unstable after a rebuild")

    broken.maintain = fail  # type: ignore[method-assign]
    reply = worker.attempt(0)
    assert reply.upkeep and reply.upkeep[0].startswith(NEW_CELL) and "unstable" in reply.upkeep[0]
    assert worker.cell is not broken and worker.cell.object_names()
    assert worker.attempt(2).upkeep == [] and worker.close()
    assert ids(tmp_path) == ["r0-robot000-00000000", "r0-robot000-00000002"]
