"""Parquet shards: round trip, atomic writes, bad input."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from handeye.data import shards as shards_mod
from handeye.data.schema import SCHEMA_VERSION, EpisodeRecord
from handeye.data.shards import (
    DatasetError,
    ShardWriter,
    episode_ids,
    list_shards,
    read_index,
    read_records,
    shard_config,
    write_records,
)
from handeye.data.synthetic import make_records


def assert_same(a: EpisodeRecord, b: EpisodeRecord, depth_tol: float = 0.5e-4) -> None:
    for name in a.__dataclass_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if name == "images":
            assert all(
                np.array_equal(p, q) and q.dtype == np.uint8 for p, q in zip(x, y, strict=True)
            )
        elif name == "depths":
            for p, q in zip(x, y, strict=True):
                assert q.dtype == np.float32
                np.testing.assert_allclose(q, p, atol=depth_tol, rtol=0)
        elif name in ("poses", "commanded"):
            assert np.array_equal(x, y)
        else:
            assert x == y, name


def test_round_trip_keeps_every_field(tmp_path: Path) -> None:
    rec = make_records(1, steps=3, size=16)[0]
    rec.model_version = "ckpt-7"
    rec.epsilon = 0.1
    rec.poses[1] = [0.1234567890123, -1e-9, 0.3, np.pi - 1e-12]  # float64 exact
    config = {"robots": 2, "policy": {"name": "random"}}
    [path] = write_records(tmp_path, [rec], config=config)
    [back] = read_records(tmp_path)
    assert_same(rec, back)
    assert shard_config(path) == config
    meta = pq.ParquetFile(path).schema_arrow.metadata
    assert meta[b"handeye.schema_version"] == str(SCHEMA_VERSION).encode()


def test_depth_is_stored_in_tenth_millimetres_and_clipped(tmp_path: Path) -> None:
    rec = make_records(1, steps=1, size=8)[0]
    d = np.full((8, 8), 0.71234, np.float32)
    d[0, 0], d[0, 1], d[0, 2] = 100.0, np.nan, -1.0
    rec.depths = [d, d]
    write_records(tmp_path, [rec])
    [back] = read_records(tmp_path)
    got = back.depths[0]
    assert got[1, 1] == pytest.approx(0.7123, abs=1e-6)  # rounded to 0.1 mm
    assert got[0, 0] == pytest.approx(6.5535)  # clipped to uint16
    assert got[0, 1] == 0.0 and got[0, 2] == 0.0  # no reading


def test_shards_flush_every_n_and_never_overwrite(tmp_path: Path) -> None:
    recs = make_records(5, size=8)
    first = write_records(tmp_path, recs, records_per_shard=2)
    assert len(first) == 3
    second = write_records(tmp_path, make_records(2, size=8, seed=1))  # a later round
    assert len(set(first + second)) == 4
    assert list_shards(tmp_path) == sorted(first + second)
    ids = [r.episode_id for r in read_records(first)]
    assert ids == [r.episode_id for r in recs]
    assert len(episode_ids(tmp_path)) == 7


def test_exception_inside_with_flushes_complete_records(tmp_path: Path) -> None:
    recs = make_records(3, size=8)
    with (
        pytest.raises(RuntimeError, match="collector died"),
        ShardWriter(tmp_path, {}, records_per_shard=2) as w,
    ):
        for r in recs:
            w.write(r)
        raise RuntimeError("collector died")
    assert [r.episode_id for r in read_records(tmp_path)] == [r.episode_id for r in recs]


def test_failure_during_flush_leaves_no_shard(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def die(*_: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(shards_mod.os, "replace", die)
    with pytest.raises(OSError, match="disk full"):
        write_records(tmp_path, make_records(2, size=8))
    assert list_shards(tmp_path) == []
    assert list(tmp_path.iterdir()) == []  # the temp file is removed


def test_killed_process_leaves_only_complete_shards(tmp_path: Path) -> None:
    script = textwrap.dedent(
        f"""
        import os
        from handeye.data.shards import ShardWriter
        from handeye.data.synthetic import make_records
        w = ShardWriter({str(tmp_path)!r}, {{}}, records_per_shard=2)
        for r in make_records(3, size=8):
            w.write(r)
        os._exit(1)  # killed: no close, no flush of the third record
        """
    )
    assert subprocess.run([sys.executable, "-c", script]).returncode == 1
    # and a write that was cut off half-way leaves a temp file behind
    (tmp_path / ".shard-half.parquet.tmp").write_bytes(b"PAR1 half a shard")
    assert len(list_shards(tmp_path)) == 1
    assert len(list(read_records(tmp_path))) == 2


def test_truncated_shard_is_an_error_naming_the_file(tmp_path: Path) -> None:
    [path] = write_records(tmp_path, make_records(2, size=8))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=path.name):
        read_index(tmp_path)
    with pytest.raises(DatasetError, match=path.name):
        list(read_records(tmp_path))


def test_foreign_parquet_is_an_error_and_skip_mode_warns(tmp_path: Path) -> None:
    write_records(tmp_path, make_records(2, size=8))
    foreign = tmp_path / "other.parquet"
    pq.write_table(pa.table({"x": [1, 2]}), foreign)
    with pytest.raises(DatasetError, match=r"other\.parquet.*not a handeye shard"):
        read_index(tmp_path)
    with pytest.warns(UserWarning, match=r"other\.parquet"):
        assert read_index(tmp_path, on_error="skip").num_rows == 2
    with pytest.warns(UserWarning, match=r"other\.parquet"):
        assert len(list(read_records(tmp_path, on_error="skip"))) == 2


def test_unknown_schema_version_names_found_and_supported(tmp_path: Path) -> None:
    [path] = write_records(tmp_path, make_records(1, size=8))
    table = pq.read_table(path)
    meta = dict(table.schema.metadata)
    meta[b"handeye.schema_version"] = b"99"
    pq.write_table(table.replace_schema_metadata(meta), path)
    with pytest.raises(DatasetError, match=r"schema version '99'.*supported: 1"):
        list(read_records(path))


def test_index_reads_light_columns_only(tmp_path: Path) -> None:
    recs = make_records(3, size=8)
    paths = write_records(tmp_path, recs, records_per_shard=2)
    index = read_index(tmp_path)
    assert "images" not in index.column_names
    assert index.column("episode_id").to_pylist() == [r.episode_id for r in recs]
    assert index.column("shard").to_pylist() == [str(paths[0])] * 2 + [str(paths[1])]
    assert index.column("row").to_pylist() == [0, 1, 0]
    assert index.column("objects").to_pylist() == [r.objects for r in recs]
    (tmp_path / "empty").mkdir()
    empty = read_index(tmp_path / "empty")
    assert empty.num_rows == 0 and empty.column_names == index.column_names


def test_columns_choose_which_frames_to_decode(tmp_path: Path) -> None:
    rec = make_records(1, steps=2, size=8)[0]
    write_records(tmp_path, [rec])
    [back] = read_records(tmp_path, columns=["images"])
    assert np.array_equal(back.images[2], rec.images[2])
    assert len(back.depths) == 3 and back.depths[0].size == 0
    with pytest.raises(ValueError, match="unknown"):
        list(read_records(tmp_path, columns=["imgs"]))


def test_bad_records_and_configs_are_refused(tmp_path: Path) -> None:
    rec = make_records(1, size=8)[0]
    rec.images[1] = rec.images[1].astype(np.float32)
    with pytest.raises(ValueError, match=rf"{rec.episode_id}: images\[1\]"):
        write_records(tmp_path, [rec])
    with pytest.raises(ValueError, match="config"):
        ShardWriter(tmp_path, {"bad": object()})
    with pytest.raises(DatasetError, match="not found"):
        list_shards(tmp_path / "missing")
    assert episode_ids(tmp_path / "missing") == set()
