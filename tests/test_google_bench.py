"""``benchmarks/google_import.py`` (the figures of docs/google-dataset.md) on two small
attempts, and the writer helpers it uses, read back by the importer's reader."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from handeye.data.google import Example, example_bytes
from handeye.data.shards import read_records
from handeye.data.tfrecord import read_tfrecord, write_tfrecord

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "google_import.py"


def test_written_examples_read_back(tmp_path: Path) -> None:
    payloads = [
        example_bytes({"robot/name": b"kuka_3", "grasp_success": [1.0, 0.5]}),
        example_bytes({}),
    ]
    write_tfrecord(tmp_path / "a.tfrecord", payloads)
    records = list(read_tfrecord(tmp_path / "a.tfrecord"))
    assert [(r.index, r.data) for r in records] == list(enumerate(payloads))
    ex = Example(records[0].data)
    assert ex.bytes("robot/name") == b"kuka_3"
    assert np.array_equal(ex.floats("grasp_success", 2), [1.0, 0.5])
    assert Example(records[1].data).keys() == []


@pytest.mark.slow
def test_bench_converts_full_size_attempts(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--attempts", "2", "--sizes", "64", "--work", str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    )
    (r,) = json.loads(out.stdout.splitlines()[-1])
    assert r["converted"] == 2 and r["size"] == 64 and r["bytes_per_attempt"] > 0
    recs = list(read_records(tmp_path / "out_64"))
    assert [rec.steps for rec in recs] == [10, 10]  # K - 1, with the K = 11 of the script
    assert all(im.shape == (64, 64, 3) for im in recs[0].images)
