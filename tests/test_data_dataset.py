"""Training samples, splits, image size, and the synthetic data they are tested on."""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from torch.utils.data import DataLoader

from handeye.data.dataset import (
    GraspSamples,
    RecordCamera,
    Sample,
    image_size,
    motions,
    split_by_object,
    split_by_order,
    split_by_robot,
)
from handeye.data.schema import EpisodeRecord
from handeye.data.shards import (
    ARROW_SCHEMA,
    DatasetError,
    read_index,
    read_records,
    record_to_row,
    write_records,
)
from handeye.data.synthetic import BLOB_RADIUS, make_records


def hand_made(steps_poses: list[list[float]], eid: str = "hand-0", label: int = 1) -> EpisodeRecord:
    """A record whose frame k is filled with the value 10 * k."""
    t = len(steps_poses)
    return EpisodeRecord(
        episode_id=eid,
        robot_id=0,
        attempt=0,
        round=0,
        seed=0,
        policy="random",
        steps=t,
        images=[np.full((8, 8, 3), 10 * k, np.uint8) for k in range(t + 1)],
        depths=[np.ones((8, 8), np.float32) for _ in range(t + 1)],
        poses=np.array(steps_poses),
        commanded=np.array(steps_poses),
        label=label,
        gripper_opening=0.0,
        drop_difference=0.0,
        lifted_truth=bool(label),
        objects=["a"],
        variation={},
    )


POSES = [[0.0, 0.0, 0.3, 3.0], [0.1, 0.05, 0.1, math.pi / 2], [0.2, -0.1, 0.0, -3.0]]
# v_t = p_3 - p_t, yaw wrapped to [-pi, pi): (dx, dy, dz, sin, cos)
EXPECTED_V = [
    [0.2, -0.1, -0.3, math.sin(2 * math.pi - 6.0), math.cos(2 * math.pi - 6.0)],
    [0.1, -0.15, -0.1, math.sin(2 * math.pi - 3.0 - math.pi / 2), math.cos(-3.0 - math.pi / 2)],
    [0.0, 0.0, 0.0, 0.0, 1.0],
]


def test_motion_encoding_matches_hand_computed_values(tmp_path: Path) -> None:
    np.testing.assert_allclose(motions(np.array(POSES)), EXPECTED_V, atol=1e-6)
    write_records(tmp_path, [hand_made(POSES)])
    ds = GraspSamples(tmp_path)
    assert len(ds) == 3
    for t in (1, 2, 3):
        sample = ds[t - 1]
        i0, it, v, label = sample.i0, sample.it, sample.v, sample.label
        assert sample.pixel.isnan().all() and sample.dense_targets.shape == (0,)  # not asked
        assert i0.dtype == torch.uint8 and i0.shape == (3, 8, 8) and int(i0.max()) == 0
        assert it.dtype == torch.uint8 and bool((it == 10 * t).all())
        assert v.dtype == torch.float32 and v.shape == (5,)
        np.testing.assert_allclose(v.numpy(), EXPECTED_V[t - 1], atol=1e-6)
        assert label.dtype == torch.float32 and label.shape == () and float(label) == 1.0


def test_record_without_closing_pose_closes_at_the_last_image(tmp_path: Path) -> None:
    write_records(tmp_path, [hand_made(POSES)])
    [back] = read_records(tmp_path)
    assert back.closing_pose is None
    np.testing.assert_array_equal(back.final_pose, POSES[-1])


# The same images, but the gripper closed one move after the last image (as in the real
# Google data): p_T = CLOSED, every v_t = CLOSED - p_t, the last one included.
CLOSED = [0.25, -0.1, -0.02, 0.5]
EXPECTED_V_CLOSED = [
    [0.25, -0.1, -0.32, math.sin(0.5 - 3.0), math.cos(0.5 - 3.0)],
    [0.15, -0.15, -0.12, math.sin(0.5 - math.pi / 2), math.cos(0.5 - math.pi / 2)],
    [0.05, 0.0, -0.02, math.sin(3.5 - 2 * math.pi), math.cos(3.5)],
]


def test_closing_pose_gives_the_exact_motion_of_every_image(tmp_path: Path) -> None:
    rec = hand_made(POSES)
    rec.closing_pose = np.array(CLOSED)
    np.testing.assert_allclose(
        motions(np.array(POSES), np.array(CLOSED)), EXPECTED_V_CLOSED, atol=1e-6
    )
    write_records(tmp_path, [rec])
    [back] = read_records(tmp_path)
    np.testing.assert_array_equal(back.closing_pose, CLOSED)
    for ds in (GraspSamples(tmp_path), GraspSamples(tmp_path, cache=True)):
        got = [ds[t - 1][2].numpy() for t in (1, 2, 3)]
        np.testing.assert_allclose(got, EXPECTED_V_CLOSED, atol=1e-6)


def test_closing_pose_of_the_wrong_shape_is_an_error() -> None:
    rec = hand_made(POSES)
    with pytest.raises(ValueError, match=r"hand-0: closing_pose: expected shape \(4,\)"):
        EpisodeRecord(**{**rec.__dict__, "closing_pose": np.zeros(3)})


def test_version_1_shard_still_reads(tmp_path: Path) -> None:
    """A shard written before schema version 2: no closing_pose column, version 1."""
    row = record_to_row(hand_made(POSES))
    del row["closing_pose"]
    schema = pa.schema([f for f in ARROW_SCHEMA if f.name != "closing_pose"])
    table = pa.Table.from_pylist([row], schema=schema).replace_schema_metadata(
        {b"handeye.schema_version": b"1", b"handeye.config": b"{}"}
    )
    pq.write_table(table, tmp_path / "old.parquet", row_group_size=1)
    [back] = read_records(tmp_path)
    assert back.closing_pose is None
    np.testing.assert_array_equal(back.poses, POSES)
    ds = GraspSamples(tmp_path)
    np.testing.assert_allclose([ds[t][2].numpy() for t in range(3)], EXPECTED_V, atol=1e-6)


def test_version_2_shard_without_closing_pose_column_is_an_error(tmp_path: Path) -> None:
    row = record_to_row(hand_made(POSES))
    del row["closing_pose"]
    schema = pa.schema([f for f in ARROW_SCHEMA if f.name != "closing_pose"])
    table = pa.Table.from_pylist([row], schema=schema).replace_schema_metadata(
        {b"handeye.schema_version": b"2"}
    )
    pq.write_table(table, tmp_path / "bad.parquet")
    with pytest.raises(DatasetError, match=r"bad\.parquet: missing columns \['closing_pose'\]"):
        list(read_records(tmp_path))


@pytest.fixture
def dataset_dir(tmp_path: Path) -> Path:
    recs = [r for steps in (2, 3, 4) for r in make_records(4, steps=steps, size=16, seed=steps)]
    write_records(tmp_path, recs, records_per_shard=5)
    return tmp_path


def test_length_is_sum_of_steps_and_cache_gives_the_same_items(dataset_dir: Path) -> None:
    lazy, cached = GraspSamples(dataset_dir, lru_rows=2), GraspSamples(dataset_dir, cache=True)
    assert len(lazy) == len(cached) == 4 * (2 + 3 + 4)
    for i in (0, 5, len(lazy) - 1, 7, 0):
        for a, b in zip(lazy[i], cached[i], strict=True):
            assert torch.equal(a, b) or (a.isnan().all() and b.isnan().all())  # no pixel
    assert len(lazy._lru) <= 2
    with pytest.raises(IndexError):
        lazy[len(lazy)]
    final = lazy.final_step()  # attempts of 2, 3 and 4 steps, four of each, in that order
    want = [t == s for s in (2, 3, 4) for _ in range(4) for t in range(1, s + 1)]
    assert final.tolist() == want


def test_attempts_select_and_order(dataset_dir: Path) -> None:
    ids = read_index(dataset_dir).column("episode_id").to_pylist()
    ds = GraspSamples(dataset_dir, attempts=[ids[5], ids[0]])
    assert ds.index.column("episode_id").to_pylist() == [ids[5], ids[0]]
    with pytest.raises(DatasetError, match="not in the dataset"):
        GraspSamples(dataset_dir, attempts=["nope"])


def test_duplicate_episode_ids_are_an_error(tmp_path: Path) -> None:
    write_records(tmp_path, make_records(2, size=8))
    write_records(tmp_path, make_records(1, size=8))
    with pytest.raises(DatasetError, match=r"synthetic-0-000000.*twice"):
        GraspSamples(tmp_path)


def test_dataloader_with_workers_and_pickling(dataset_dir: Path) -> None:
    ds = GraspSamples(dataset_dir)
    ds[0]  # open a file in this process first: workers must not share it
    labels = []
    for batch in DataLoader(ds, batch_size=8, shuffle=True, num_workers=2):
        assert isinstance(batch, Sample)  # batched field by field
        i0, it, v = batch.i0, batch.it, batch.v
        assert i0.shape[1:] == (3, 16, 16) and it.dtype == torch.uint8 and v.shape[1] == 5
        labels.append(batch.label)
    assert torch.cat(labels).numel() == len(ds)
    want = sum(float(ds[i].label) for i in range(len(ds)))
    assert float(torch.cat(labels).sum()) == want
    copy = pickle.loads(pickle.dumps(ds))
    assert torch.equal(copy[3][1], ds[3][1])


def test_splits_are_disjoint_and_cover_everything(dataset_dir: Path) -> None:
    index = read_index(dataset_dir)
    ids = index.column("episode_id").to_pylist()
    everything = set(ids)
    objects = dict(zip(ids, index.column("objects").to_pylist(), strict=True))
    robots = dict(zip(ids, index.column("robot_id").to_pylist(), strict=True))
    train, val = split_by_robot(index, [1])
    assert set(train).isdisjoint(val) and set(train) | set(val) == everything
    assert {robots[e] for e in val} == {1} and {robots[e] for e in train} == {0}
    with pytest.raises(DatasetError, match=r"\[7\]"):
        split_by_robot(index, [7])

    train, val = split_by_object(index, 0.3, seed=1)
    assert set(train).isdisjoint(val) and set(train) | set(val) == everything and val
    val_objects = {o for e in val for o in objects[e]} - {o for e in train for o in objects[e]}
    assert all(set(objects[e]) & val_objects for e in val)  # each val attempt has a novel one
    assert split_by_object(index, 0.3, seed=1) == (train, val)
    some = min(o for objs in objects.values() for o in objs)
    train, val = split_by_object(index, [some])
    assert val and all(some in objects[e] for e in val)
    assert all(some not in objects[e] for e in train)
    with pytest.raises(DatasetError, match="obj_99"):
        split_by_object(index, ["obj_99"])


def test_split_by_order_takes_the_earliest_attempts(tmp_path: Path) -> None:
    recs = make_records(10, size=8)
    for k, r in enumerate(recs):
        r.started_at = 100.0 - k  # written first, collected last
    write_records(tmp_path, recs, records_per_shard=3)
    index = read_index(tmp_path)
    head, rest = split_by_order(index, 0.25)
    ids = [r.episode_id for r in recs]
    assert head == ids[::-1][:3] and rest == ids[::-1][3:]  # 2.5 rounds to 3
    assert split_by_order(index, 1.0) == (ids[::-1], [])
    with pytest.raises(ValueError, match="fraction"):
        split_by_order(index, 0.0)


def test_image_size_refuses_mixed_sizes(tmp_path: Path) -> None:
    write_records(tmp_path, make_records(2, size=16))
    assert image_size(tmp_path) == (16, 16)
    write_records(tmp_path, make_records(1, size=8, seed=5))
    with pytest.raises(DatasetError, match="mixed image sizes"):
        image_size(read_index(tmp_path))


def test_synthetic_records_are_deterministic_and_labelled_by_the_blob() -> None:
    a, b = make_records(6, seed=3), make_records(12, seed=3)[:6]
    assert all(np.array_equal(x.images[2], y.images[2]) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0].images[0], make_records(1, seed=4)[0].images[0])
    recs = make_records(40, steps=2, robots=3)
    assert {r.robot_id for r in recs} == {0, 1, 2}
    labels = [r.label for r in recs]
    assert 0.2 < np.mean(labels) < 0.8
    for r in recs:
        blob = np.asarray(r.extra["blob_xy"])
        assert r.label == int(np.linalg.norm(r.poses[-1, :2] - blob) < BLOB_RADIUS)


def test_record_camera_reads_the_calibration_a_record_holds() -> None:
    view, k = np.eye(4).tolist(), [[50.0, 0.0, 31.5], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]]
    assert RecordCamera.from_extra({"intrinsics": k}) is None
    camera = RecordCamera.from_extra({"camera_T_base": view, "intrinsics": k})
    assert camera is not None and camera.size == (63.0, 47.0)  # the principal point: centre
    extra = {"camera_T_base": view, "intrinsics": k, "image_size": [64, 48]}
    sized = RecordCamera.from_extra(extra)
    assert sized is not None and sized.size == (64, 48)
    np.testing.assert_array_equal(sized.view, np.eye(4))
