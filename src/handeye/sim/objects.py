"""Object sets: the procedural objects of pybullet_data's ``random_urdfs`` or user URDFs.

The 1000 procedural objects are split by an explicit index list: indices ending in 0
are the 100 *novel* (test) objects, the other 900 are for training (less
:data:`BROKEN_INDICES`, checked by loading all 1000). The split is an
explicit index list rather than a glob over directory names, so it cannot silently
change with the files on disk.
"""

from __future__ import annotations

from pathlib import Path

import pybullet_data

NUM_PROCEDURAL = 1000
#: objects whose collision shape is broken (they fall through the bin and the floor)
BROKEN_INDICES: frozenset[int] = frozenset({168})
NOVEL_INDICES: tuple[int, ...] = tuple(i for i in range(NUM_PROCEDURAL) if i % 10 == 0)
TRAIN_INDICES: tuple[int, ...] = tuple(
    i for i in range(NUM_PROCEDURAL) if i % 10 != 0 and i not in BROKEN_INDICES
)


def procedural_urdf(index: int) -> Path:
    """The URDF of procedural object ``index`` (0-999)."""
    if not 0 <= index < NUM_PROCEDURAL:
        raise ValueError(f"procedural object index: expected 0..{NUM_PROCEDURAL - 1}, got {index}")
    return Path(pybullet_data.getDataPath()) / "random_urdfs" / f"{index:03d}" / f"{index:03d}.urdf"


def object_set(spec: str | list[str]) -> list[Path]:
    """Resolve an object-set spec: ``"train"``, ``"novel"``, or a list of URDF paths."""
    if spec == "train":
        return [procedural_urdf(i) for i in TRAIN_INDICES]
    if spec == "novel":
        return [procedural_urdf(i) for i in NOVEL_INDICES]
    if isinstance(spec, str):
        raise ValueError(
            f"objects.set: expected 'train', 'novel' or a list of URDF paths, got {spec!r}"
        )
    paths = [Path(s) for s in spec]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"objects.set: URDF files not found: {missing}")
    if not paths:
        raise ValueError("objects.set: the list of URDF paths is empty")
    return paths


def object_name(path: Path) -> str:
    """A stable, short name for an object: ``proc-042`` or the URDF's stem."""
    if path.parent.parent.name == "random_urdfs":
        return f"proc-{path.stem}"
    return path.stem
