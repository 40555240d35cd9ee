"""Training samples (I_0, I_t, v_t, label) from Parquet shards, and dataset splits.

Each attempt with T steps yields T samples, t = 1..T, with v_t = p_T - p_t encoded as 5
values in the robot's frame (paper §3.1; :func:`handeye.geometry.encode_motion`): p_t the
pose at image I_t (``poses[t-1]``), p_T the pose where the gripper closed
(:attr:`EpisodeRecord.final_pose`: ``closing_pose`` if the record has one, else
``poses[-1]``). Without a closing pose the last sample (t = T) has v_T = "close now" =
(0, 0, 0, 0, 1); with one (real data, no image at p_T) it is the last move.

``GraspSamples(..., pixels=True)`` fills a sample's ``pixel``: where p_T appears in
the image, from the camera calibration a simulated record keeps in ``extra``
(``camera_T_base``, ``intrinsics``, ``image_size``; the Google data has the first two).
It is a training label for the ``pointer`` network's forward model only, never an input,
taken from where the gripper truly was where the record keeps the simulator's ground
truth (:func:`handeye.data.truth.true_poses`).

``GraspSamples(..., depth=True)`` gives RGB-D frames (:func:`rgbd`): each image with its
depth image as a fourth channel, for the networks' named RGB-D variant
(``model.image_channels: rgbd``); the paper's network sees RGB alone.

Splits take the index from :func:`handeye.data.shards.read_index` and return disjoint
``(train, val)`` lists of episode ids, in index order.
"""

from __future__ import annotations

import json
import os
import zlib
from collections import OrderedDict
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any, Literal, NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch
from numpy.typing import NDArray
from torch.utils.data import Dataset

from handeye.data.shards import (
    DatasetError,
    OnError,
    decode_depth,
    decode_rgb,
    open_shard,
    present_columns,
    read_index,
)
from handeye.data.truth import nearest_object_distances, true_poses
from handeye.geometry import encode_motion, motion, pixels_to_plane, project

Source = str | Path | Sequence[str | Path]
#: which image's objects the dense targets measure: I_0's, or each sample's I_t's
DenseFrame = Literal["first", "current"]
_NO_PIXEL = np.full(2, np.nan, np.float32)
#: dense targets: the nearest object's distance is clipped here and scaled to [0, 1]
DENSE_RANGE = 0.1
#: dense pixels drawn near an object (``dense_targets(near=...)``): the standard deviation
#: (metres, per axis on the table) of their offset from its centre
DENSE_NEAR_STD = 0.03
#: RGB-D frames (:func:`rgbd`): metres of depth per level of the fourth channel, which holds
#: the depth relative to the image's median depth (level 128), +-25 cm
DEPTH_STEP = 0.002


def rgbd(rgb: NDArray[np.uint8], depth: NDArray[np.floating]) -> NDArray[np.uint8]:
    """An RGB-D frame: ``rgb`` (H, W, 3) uint8 and ``depth`` (H, W) metres -> (H, W, 4)
    uint8, the fourth channel ``128 + (depth - median) / DEPTH_STEP`` clipped to 0..255,
    the median over the pixels with a reading (depth > 0; those without read 128). Relative
    to the image itself, the channel needs no calibration and no camera distance: it shows
    what stands above or lies below the bulk of the scene, as the camera sees it."""
    d = np.asarray(depth, dtype=np.float64)
    if d.shape != rgb.shape[:2]:
        raise ValueError(f"rgbd: depth {d.shape} does not match the image {rgb.shape[:2]}")
    valid = np.isfinite(d) & (d > 0)
    ref = float(np.median(d[valid])) if valid.any() else 0.0
    level = np.where(valid, 128.0 + (d - ref) / DEPTH_STEP, 128.0)
    channel = np.clip(np.rint(level), 0, 255).astype(np.uint8)
    return np.concatenate([np.asarray(rgb, np.uint8), channel[..., None]], axis=-1)


class Sample(NamedTuple):
    """One (attempt, t) of a dataset; a DataLoader batches it field by field (each with a
    leading batch axis). ``i0``, ``it``: uint8 (3, H, W), or (4, H, W) RGB-D frames
    (:func:`rgbd`) from ``GraspSamples(depth=True)``; ``v``: float32 (5,) encoded;
    ``label``: float32 (). The pointer networks' labels, in pixels (u, v) of the stored
    image, NaN where unknown: ``pixel`` (2,), where p_T appears (all NaN unless
    ``GraspSamples(pixels=True)``); ``dense_pixels`` (K, 2) and ``dense_targets`` (K,),
    K = ``GraspSamples(dense=K)``, 0 by default."""

    i0: torch.Tensor
    it: torch.Tensor
    v: torch.Tensor
    label: torch.Tensor
    pixel: torch.Tensor
    dense_pixels: torch.Tensor
    dense_targets: torch.Tensor
    yaw: torch.Tensor


class _Attempt(NamedTuple):
    """What a sample needs of its attempt's row: the frames (PNG bytes, with depth pairs of
    the image's and the depth's PNG bytes, or decoded: :func:`decode_frame`), the
    motions v_t (T, 5), the label, p_T's pixel as a fraction of the image (u, v) (2,) and
    the dense targets (F, K, 3), F = 1 (I_0's objects, every step) or T (each I_t's):
    pixel as a fraction of the image (u, v), target; the arm's yaw reading at each I_t
    (T,)."""

    frames: list[Any]
    motions: NDArray[np.float32]
    label: float
    pixel: NDArray[np.float32]
    dense: NDArray[np.float32]
    yaws: NDArray[np.float32]


def motions(
    poses: NDArray[np.float64], closing_pose: NDArray[np.float64] | None = None
) -> NDArray[np.float32]:
    """Encoded v_t for t = 1..T of one attempt: poses ``(T, 4)`` (pose at each image) and
    the ``(4,)`` closing pose p_T (None: ``poses[-1]``) -> ``(T, 5)`` float32."""
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 4)
    final = p[-1] if closing_pose is None else np.asarray(closing_pose, dtype=np.float64)
    return encode_motion(motion(p, final))


class RecordCamera(NamedTuple):
    """The camera calibration a record's ``extra`` holds (``camera_T_base``,
    ``intrinsics``, ``image_size``, as :meth:`handeye.robot.Calibration.to_extra` and the
    Google importer write them): a training label's source, never a network input.
    ``size`` (width, height) in pixels; a record without ``image_size`` takes the
    principal point as the image's centre."""

    view: NDArray[np.float64]
    intrinsics: NDArray[np.float64]
    size: tuple[float, float]

    @classmethod
    def from_extra(cls, extra: dict[str, Any]) -> RecordCamera | None:
        """The calibration in ``extra``, or None where it holds none."""
        if "camera_T_base" not in extra or "intrinsics" not in extra:
            return None
        k = np.asarray(extra["intrinsics"], np.float64)
        w, h = extra.get("image_size") or (2 * k[0, 2], 2 * k[1, 2])
        return cls(np.asarray(extra["camera_T_base"], np.float64), k, (w, h))


def dense_targets(
    extra: dict[str, Any],
    table_z: float,
    size: tuple[int, int],
    k: int,
    margin: int,
    seed: int,
    frames: Sequence[int] = (0,),
    near: float = 0.0,
) -> NDArray[np.float32]:
    """``k`` pixels of I_0 drawn with ``seed`` at least ``margin`` pixels inside its edges,
    each with the horizontal distance from the table point under it to the nearest
    object's centre as the objects lay in each image of ``frames``, clipped at
    :data:`DENSE_RANGE` and scaled to [0, 1]: ``(len(frames), k, 3)`` (u and v as
    fractions of the width and height, target; the same pixels in every frame). NaN rows
    without ground truth or calibration. A simulator-only training aid
    (``TrainConfig.dense_points``).

    A ``near`` fraction of the pixels (rounded) lie under the table point of an object's
    centre in I_0, drawn uniformly among the objects, moved by Gaussian noise of
    :data:`DENSE_NEAR_STD` per axis; one whose pixel falls outside the margin is drawn
    uniformly instead, as the rest are."""
    out = np.full((len(frames), k, 3), np.nan, np.float32)
    camera = RecordCamera.from_extra(extra)
    if camera is None:
        return out
    w, h = size
    rng = np.random.default_rng(seed)
    low = np.array([margin, margin], np.float64)
    high = np.array([max(margin, w - margin), max(margin, h - margin)], np.float64)
    uv = rng.uniform(low, high, (k, 2))
    objects = (extra.get("truth") or {}).get("objects_at_image") or [{}]
    centres = np.array(list(objects[0].values()), np.float64).reshape(-1, 3)
    n_near = round(near * k)
    if n_near and len(centres):
        chosen = centres[rng.integers(len(centres), size=n_near)]
        spots = chosen[:, :2] + rng.normal(0.0, DENSE_NEAR_STD, (n_near, 2))
        poses = np.column_stack([spots, np.full(n_near, table_z), np.zeros(n_near)])
        drawn = pose_pixels(poses, extra).astype(np.float64) * np.array([w, h])
        inside = np.all((drawn >= low) & (drawn <= high), axis=1)  # False where NaN
        uv[:n_near][inside] = drawn[inside]
    points = pixels_to_plane(uv, camera.view, camera.intrinsics, table_z)
    for f, frame in enumerate(frames):
        distances = nearest_object_distances(points, extra, frame)
        if distances is None:
            continue
        out[f, :, 0], out[f, :, 1] = uv[:, 0] / w, uv[:, 1] / h
        # NaN where no ray meets the table
        out[f, :, 2] = np.minimum(distances, DENSE_RANGE) / DENSE_RANGE
    return out


def pose_pixels(poses: NDArray[np.float64], extra: dict[str, Any]) -> NDArray[np.float32]:
    """Where each of ``poses`` (N, 4) appears in the image, as fractions of its width and
    height ``(N, 2)`` (u, v; x right, y down), from the calibration in a record's
    ``extra``; NaN rows without one or behind the camera."""
    pts = np.asarray(poses, np.float64).reshape(-1, 4)
    camera = RecordCamera.from_extra(extra)
    if camera is None:
        return np.full((len(pts), 2), np.nan, np.float32)
    uv, front = project(pts[:, :3], camera.view, camera.intrinsics)
    return np.where(front[:, None], uv / np.array(camera.size), np.nan).astype(np.float32)


def final_pixel(final_pose: NDArray[np.float64], extra: dict[str, Any]) -> NDArray[np.float32]:
    """Where ``final_pose`` (4,) appears in the image (:func:`pose_pixels`): ``(2,)``."""
    return pose_pixels(final_pose, extra)[0]


class GraspSamples(Dataset[Sample]):
    """Every (attempt, t) of a dataset as a :class:`Sample`.

    With ``pixels=True`` its ``pixel`` is the pixel ``(u, v)`` of p_T in the stored image
    (:func:`final_pixel`), NaN where unknown. With ``dense=K`` (and ``pixels``) its
    ``dense_pixels`` are K pixels of I_0 at least ``dense_margin`` inside its edges and
    its ``dense_targets`` their targets (:func:`dense_targets`), NaN where unknown: with
    the objects as they lay in I_0, or with ``dense_frame="current"`` in the sample's
    I_t (the same pixels at every step of an attempt); a ``dense_near`` fraction of them
    near I_0's objects.

    Only the index stays in memory; an item reads its attempt's row group on demand and
    keeps the last ``lru_rows`` attempts (still PNG-encoded) in a
    small LRU, decoding just the two frames it needs. ``cache=True`` decodes everything
    up front instead (small datasets). Open files belong to one process: after a fork
    (DataLoader workers) each worker reopens its own, so ``num_workers > 0`` is safe.

    ``attempts`` selects episode ids (e.g. from a split), kept in the order given.
    ``depth=True``: RGB-D frames (:func:`rgbd`) from the records' depths.
    """

    def __init__(
        self,
        root_or_shards: Source,
        attempts: Sequence[str] | None = None,
        cache: bool = False,
        lru_rows: int = 8,
        on_error: OnError = "raise",
        pixels: bool = False,
        dense: int = 0,
        dense_margin: int = 0,
        dense_frame: DenseFrame = "first",
        dense_near: float = 0.0,
        depth: bool = False,
    ) -> None:
        if dense and not pixels:
            raise ValueError(
                "GraspSamples: dense targets come with pixels=True (a pointer network)"
            )
        self.pixels, self.dense, self.dense_margin = pixels, dense, dense_margin
        self.dense_frame, self.dense_near = dense_frame, dense_near
        self.depth = depth
        index = read_index(root_or_shards, on_error)
        ids = index.column("episode_id").to_pylist()
        shards = index.column("shard").to_pylist()
        where: dict[str, int] = {}
        for k, eid in enumerate(ids):
            if eid in where:
                raise DatasetError(
                    f"episode_id {eid!r} appears twice: in {shards[where[eid]]} and {shards[k]}"
                )
            where[eid] = k
        if attempts is not None:
            missing = [a for a in attempts if a not in where]
            if missing:
                raise DatasetError(
                    f"{root_or_shards}: {len(missing)} requested attempts not in the dataset, "
                    f"e.g. {missing[:3]}"
                )
            index = index.take(pa.array([where[a] for a in attempts], pa.int64()))
        self.index: pa.Table = index
        self.lru_rows = max(1, lru_rows)
        self._shards: list[str] = index.column("shard").to_pylist()
        self._groups = index.column("group").to_numpy()
        self._group_rows = index.column("group_row").to_numpy()
        steps = index.column("steps").to_numpy().astype(np.int64)
        self._attempt = np.repeat(np.arange(len(steps)), steps)
        self._t = np.concatenate([np.arange(1, s + 1) for s in steps]) if len(steps) else steps
        self._pid = os.getpid()
        self._files: dict[str, pq.ParquetFile] = {}
        self._lru: OrderedDict[int, _Attempt] = OrderedDict()
        self._cache: list[_Attempt] | None = None
        if cache:
            self._cache = []
            for a in range(len(steps)):
                row = self._read(a)
                self._cache.append(row._replace(frames=[decode_frame(f) for f in row.frames]))

    def __len__(self) -> int:
        return len(self._attempt)

    def __getitem__(self, i: int) -> Sample:
        if not -len(self) <= i < len(self):
            raise IndexError(f"GraspSamples: index {i} out of range for {len(self)} samples")
        a, t = int(self._attempt[i]), int(self._t[i])
        row = self._row(a)
        i0 = _chw(row.frames[0])
        size = torch.tensor([i0.shape[2], i0.shape[1]], dtype=torch.float32)  # (W, H)
        d = torch.from_numpy(row.dense[min(t, len(row.dense)) - 1])
        return Sample(
            i0,
            _chw(row.frames[t]),
            torch.from_numpy(row.motions[t - 1].copy()),
            torch.tensor(row.label, dtype=torch.float32),
            torch.from_numpy(row.pixel) * size,
            d[:, :2] * size,
            d[:, 2],
            torch.tensor(row.yaws[t - 1]),
        )

    def labels(self) -> NDArray[np.float64]:
        """Every sample's label (its attempt's), from the index."""
        return np.asarray(self.index.column("label").to_numpy(), np.float64)[self._attempt]

    def samples_of(self, attempts: Collection[str]) -> NDArray[np.bool_]:
        """Per sample, whether it belongs to one of the episode ids ``attempts``."""
        wanted = set(attempts)
        ids = self.index.column("episode_id").to_pylist()
        return np.array([ids[a] in wanted for a in self._attempt], dtype=np.bool_)

    def final_step(self) -> NDArray[np.bool_]:
        """Per sample, whether it is its attempt's last step (t = T): the one the gripper
        closes from, scored by the image alone when v_T is "close now"."""
        steps = self.index.column("steps").to_numpy().astype(np.int64)
        return np.asarray(self._t == steps[self._attempt], dtype=np.bool_)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_files"], state["_lru"] = {}, OrderedDict()
        return state

    def _row(self, a: int) -> _Attempt:
        if self._cache is not None:
            return self._cache[a]
        if a in self._lru:
            self._lru.move_to_end(a)
            return self._lru[a]
        row = self._read(a)
        self._lru[a] = row
        while len(self._lru) > self.lru_rows:
            self._lru.popitem(last=False)
        return row

    def _read(self, a: int) -> _Attempt:
        if os.getpid() != self._pid:  # a forked worker: never share file handles
            self._pid, self._files, self._lru = os.getpid(), {}, OrderedDict()
        path = self._shards[a]
        if path not in self._files:
            self._files[path] = open_shard(path)
        group = int(self._groups[a])
        f = self._files[path]
        wanted = ["images", "poses", "closing_pose", "label"] + (["extra"] if self.pixels else [])
        wanted += ["depths"] if self.depth else []  # every shard has them (the schema's)
        columns = present_columns(f, wanted)
        try:
            table = f.read_row_group(group, columns=columns)
        except (pa.ArrowException, OSError) as e:
            raise DatasetError(f"{path}: row group {group}: unreadable (corrupt?): {e}") from e
        row = table.slice(int(self._group_rows[a]), 1).to_pylist()[0]
        closing = row.get("closing_pose")  # absent in a version-1 shard, null in the sim's
        poses = np.asarray(row["poses"], np.float64).reshape(-1, 4)
        final = poses[-1] if closing is None else np.asarray(closing, np.float64)
        v = motions(poses, final)
        extra = json.loads(row.get("extra") or "{}") if self.pixels else {}
        # pixels are where the gripper truly was (ground truth where kept), motions are
        # between the arm's readings, as the network is given them
        seen = true_poses(poses, extra) if self.pixels else poses
        pixel = (
            final_pixel(seen[-1] if closing is None else final, extra) if self.pixels else _NO_PIXEL
        )
        dense = np.zeros((1, 0, 3), np.float32)
        if self.dense:
            size = extra.get("image_size") or decode_rgb(row["images"][0]).shape[1::-1]
            eid = str(self.index.column("episode_id")[a].as_py())
            dense = dense_targets(
                extra,
                float(final[2]),
                tuple(size),
                self.dense,
                self.dense_margin,
                zlib.crc32(eid.encode()),
                range(1, len(poses) + 1) if self.dense_frame == "current" else (0,),
                self.dense_near,
            )
        yaws = poses[:, 3].astype(np.float32)
        frames: list[Any] = row["images"]
        if self.depth:
            frames = list(zip(frames, row["depths"], strict=True))
        return _Attempt(frames, v, float(row["label"]), pixel, dense, yaws)


def decode_frame(frame: bytes | tuple[bytes, bytes] | NDArray[np.uint8]) -> NDArray[np.uint8]:
    """A stored frame -> ``(H, W, C)`` uint8: an image's PNG bytes (C = 3), a pair of an
    image's and its depth's PNG bytes (C = 4, :func:`rgbd`), or a decoded frame as it is."""
    if isinstance(frame, bytes):
        return decode_rgb(frame)
    if isinstance(frame, tuple):
        return rgbd(decode_rgb(frame[0]), decode_depth(frame[1]))
    return frame


def _chw(frame: bytes | tuple[bytes, bytes] | NDArray[np.uint8]) -> torch.Tensor:
    """A stored frame (:func:`decode_frame`) -> ``(C, H, W)`` uint8 tensor."""
    img = decode_frame(frame)
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))


# ---------------------------------------------------------------- image size


def image_size(source: pa.Table | Source) -> tuple[int, int]:
    """``(H, W)`` of a dataset's images, from the index (no PNG decoded).

    Raises :class:`DatasetError` for an empty dataset or one with mixed sizes, so a
    trainer can refuse data that does not fit its preset.
    """
    index = source if isinstance(source, pa.Table) else read_index(source)
    if index.num_rows == 0:
        raise DatasetError(f"{_name(source)}: the dataset has no attempts")
    sizes = sorted(
        set(zip(index.column("height").to_pylist(), index.column("width").to_pylist(), strict=True))
    )
    if len(sizes) > 1:
        raise DatasetError(f"{_name(source)}: mixed image sizes (H, W) {sizes}")
    return int(sizes[0][0]), int(sizes[0][1])


def _name(source: pa.Table | Source) -> str:
    return "index" if isinstance(source, pa.Table) else str(source)


# ---------------------------------------------------------------- splits


def _ids(index: pa.Table) -> list[str]:
    return list(index.column("episode_id").to_pylist())


def _partition(index: pa.Table, is_val: Sequence[bool]) -> tuple[list[str], list[str]]:
    ids = _ids(index)
    return (
        [e for e, v in zip(ids, is_val, strict=True) if not v],
        [e for e, v in zip(ids, is_val, strict=True) if v],
    )


def split_by_robot(index: pa.Table, val_robots: Collection[int]) -> tuple[list[str], list[str]]:
    """Attempts of ``val_robots`` go to validation, the rest to training."""
    robots = index.column("robot_id").to_pylist()
    unknown = sorted(set(val_robots) - set(robots))
    if unknown:
        raise DatasetError(
            f"val_robots: robots {unknown} are not in the dataset (present: {sorted(set(robots))})"
        )
    val = set(val_robots)
    return _partition(index, [r in val for r in robots])


def split_by_object(
    index: pa.Table, val_objects: Collection[str] | float, seed: int = 0
) -> tuple[list[str], list[str]]:
    """Validation on objects never seen in training.

    An attempt goes to validation when *any* of its bin objects is a validation object,
    so no training attempt ever shows one (the paper tests on novel objects). Hence the
    validation share of attempts is usually larger than the share of objects.
    ``val_objects`` is a set of names, or a fraction in (0, 1) of the distinct objects,
    drawn with ``seed`` (at least one).
    """
    per_attempt = [set(objs) for objs in index.column("objects").to_pylist()]
    objects = sorted(set().union(*per_attempt))
    if isinstance(val_objects, float | int) and not isinstance(val_objects, bool):
        if not 0.0 < float(val_objects) < 1.0:
            raise ValueError(f"val_objects: a fraction must lie in (0, 1), got {val_objects}")
        k = max(1, int(np.floor(float(val_objects) * len(objects) + 0.5)))
        order = np.random.default_rng(seed).permutation(len(objects))
        chosen = {objects[j] for j in order[:k]}
    else:
        chosen = set(val_objects)  # type: ignore[arg-type]
        unknown = sorted(chosen - set(objects))
        if unknown:
            raise DatasetError(f"val_objects: {unknown} are not in the dataset")
    return _partition(index, [bool(objs & chosen) for objs in per_attempt])


def collection_order(index: pa.Table) -> NDArray[np.int64]:
    """Row order of the index in collection order: started_at, then round, attempt,
    robot_id, episode_id (ties broken deterministically)."""
    keys = ["started_at", "round", "attempt", "robot_id", "episode_id"]
    return np.asarray(
        pc.sort_indices(index, sort_keys=[(k, "ascending") for k in keys]),
        dtype=np.int64,
    )


def split_by_order(index: pa.Table, fraction: float) -> tuple[list[str], list[str]]:
    """The first ``fraction`` of attempts in collection order, and the rest (both in
    collection order): the data-size study of the paper's Table 2 (12/25/50/100 %)."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction: expected a value in (0, 1], got {fraction}")
    ids = _ids(index)
    order = collection_order(index)
    k = int(np.floor(fraction * len(ids) + 0.5))
    return [ids[j] for j in order[:k]], [ids[j] for j in order[k:]]
