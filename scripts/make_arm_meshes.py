"""Write the cell's decimated arm meshes: the Kuka iiwa's eight visual link meshes of
``pybullet_data/kuka_iiwa/meshes`` (14,758 triangles in all) simplified to a fraction of
their triangles by quadric decimation (``fast-simplification``), into
``src/handeye/sim/assets/kuka_iiwa/meshes``. Only the visual meshes change: the arm's
collision meshes stay pybullet_data's (see ``CellConfig.arm_meshes``).

    .venv/bin/pip install -e ".[assets]"
    .venv/bin/python scripts/make_arm_meshes.py [--keep 0.1]
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import fast_simplification
import numpy as np
import pybullet_data
from numpy.typing import NDArray

SOURCE = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "meshes"
OUT = Path(__file__).resolve().parents[1] / "src/handeye/sim/assets/kuka_iiwa/meshes"
LINKS = 8


def read_obj(path: Path) -> tuple[NDArray[np.float64], NDArray[np.int64], list[str]]:
    """Vertices (n, 3), triangles (m, 3) and the material lines of an OBJ file."""
    vertices, faces, head = [], [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            vertices.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(t.split("/")[0]) - 1 for t in line.split()[1:4]])
        elif line.startswith(("mtllib", "o ", "usemtl")):
            head.append(line)
    return np.array(vertices), np.array(faces), head


def vertex_normals(v: NDArray[np.float64], f: NDArray[np.int64]) -> NDArray[np.float64]:
    """Area-weighted vertex normals (smooth shading, as the originals have)."""
    n = np.zeros_like(v)
    face_normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    for k in range(3):
        np.add.at(n, f[:, k], face_normals)
    out: NDArray[np.float64] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=float, default=0.1, help="the fraction of triangles kept")
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    before = after = 0
    for i in range(LINKS):
        src = SOURCE / f"link_{i}.obj"
        v, f, head = read_obj(src)
        v2, f2 = fast_simplification.simplify(v, f, target_reduction=1 - a.keep)
        n2 = vertex_normals(v2, f2)
        lines = [f"# pybullet_data kuka_iiwa/meshes/{src.name}, {a.keep:g} of its triangles"]
        lines += head
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v2]
        lines += [f"vn {x:.4f} {y:.4f} {z:.4f}" for x, y, z in n2]
        lines += [f"f {x + 1}//{x + 1} {y + 1}//{y + 1} {z + 1}//{z + 1}" for x, y, z in f2]
        (OUT / src.name).write_text("\n".join(lines) + "\n")
        shutil.copy(src.with_suffix(".mtl"), OUT / src.with_suffix(".mtl").name)
        before, after = before + len(f), after + len(f2)
    print(f"{before} -> {after} triangles in {OUT}")


if __name__ == "__main__":
    main()
