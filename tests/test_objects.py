"""The object sets: an explicit train/novel split of the procedural objects."""

from __future__ import annotations

from pathlib import Path

import pytest

from handeye.sim.objects import (
    BROKEN_INDICES,
    NOVEL_INDICES,
    TRAIN_INDICES,
    object_name,
    object_set,
    procedural_urdf,
)


def test_novel_objects_are_the_indices_ending_in_zero_and_disjoint_from_training() -> None:
    assert len(NOVEL_INDICES) == 100 and all(i % 10 == 0 for i in NOVEL_INDICES)
    assert not set(NOVEL_INDICES) & set(TRAIN_INDICES)
    assert set(TRAIN_INDICES) == {i for i in range(1000) if i % 10} - BROKEN_INDICES
    names = {object_name(p) for p in object_set("novel")}
    assert "proc-000" in names and "proc-990" in names and "proc-001" not in names


def test_user_urdfs_and_bad_specs(tmp_path: Path) -> None:
    urdf = tmp_path / "mug.urdf"
    urdf.write_text("<robot name='mug'/>")
    assert [object_name(p) for p in object_set([str(urdf)])] == ["mug"]
    with pytest.raises(FileNotFoundError, match=r"missing\.urdf"):
        object_set([str(tmp_path / "missing.urdf")])
    with pytest.raises(ValueError, match=r"objects\.set"):
        object_set("everything")
    with pytest.raises(ValueError, match=r"0\.\.999"):
        procedural_urdf(1000)
