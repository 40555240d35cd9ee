"""``benchmarks/diagnostics/pushes.py``: how far the arm's moves push the object it closes
on, per phase, and the success of each group."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from handeye.data.shards import ShardWriter
from handeye.data.synthetic import make_records

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "diagnostics" / "pushes.py"


def test_pushes_split_attempts_by_how_far_their_object_moved_and_when(tmp_path: Path) -> None:
    """Every third record's blob moves 3 cm in the final descent, every third other one
    7 mm before the last decision; the rest stay put."""
    records = make_records(30, steps=3, size=32)
    with ShardWriter(tmp_path / "data", {"synthetic": True}) as w:
        for i, r in enumerate(records):
            frames = r.extra["truth"]["objects_at_image"]
            x, y, z = frames[0]["blob"]
            if i % 3 == 1:  # pushed on the way down: the last image shows it moved
                moved = {"blob": [x + 0.03, y, z]}
                r.extra["truth"]["objects_at_image"] = [*frames[:-1], moved]
            elif i % 3 == 2:  # pushed before the last decision, then left alone
                moved = {"blob": [x, y + 0.007, z]}
                r.extra["truth"]["objects_at_image"] = [frames[0], moved, moved, moved]
            w.write(r)
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "data")],
        capture_output=True,
        text=True,
        check=True,
    )
    doc = json.loads(out.stdout)
    assert doc["attempts"] == 30
    assert [g["attempts"] for g in doc["groups"]] == [10, 10, 0, 10]
    still = [r.label for i, r in enumerate(records) if i % 3 == 0]
    assert doc["groups"][0]["success"] == sum(still) / 10
    assert doc["phases"]["final_descent"] == {"over_1cm": 1 / 3, "over_2cm": 1 / 3}
    assert doc["phases"]["before_the_last_decision"] == {"over_1cm": 0.0, "over_2cm": 0.0}
    for r in records:
        r.extra.pop("truth")
    with ShardWriter(tmp_path / "real", {"synthetic": True}) as w:
        for r in records:
            w.write(r)
    refused = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "real")], capture_output=True, text=True
    )
    assert refused.returncode != 0 and "extra.truth" in refused.stderr
