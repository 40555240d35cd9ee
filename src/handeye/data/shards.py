"""Parquet shards of grasp attempts: one row per :class:`EpisodeRecord`.

A dataset is a directory of shards; every collection round adds new shards and never
rewrites old ones. Layout of a row (all fields of the record, plus two derived ones):

- ``images``: list<binary>, T+1 PNG files, RGB uint8 (I_0..I_T).
- ``depths``: list<binary>, T+1 16-bit grayscale PNG files in units of 0.1 mm
  (value = round(depth_m * 10000)), clipped to 0..65535, i.e. 0..6.5535 m; NaN and
  non-positive depth are stored as 0 ("no reading"), so decoded depth 0.0 means unknown.
- ``poses``, ``commanded``: list<float64> of length 4*T, the (T, 4) arrays row-major.
- ``closing_pose``: list<float64> of length 4, or null (the gripper closed at
  ``poses[-1]``). Added in schema version 2; version-1 shards have no such column and
  read as records without a closing pose.
- ``objects``: list<string>; ``variation``, ``extra``: JSON strings.
- ``height``, ``width``: the image size, so it can be read without decoding a PNG.

The file's key-value metadata holds :data:`SCHEMA_VERSION` (``handeye.schema_version``)
and the collection config that produced it (``handeye.config``, JSON). One attempt per
Parquet row group, so random access reads (and decodes) exactly the attempt it needs.

Shards are written to a hidden temporary name in the same directory, fsynced, then
renamed with :func:`os.replace`: a crash leaves either a complete shard or a ``.tmp``
file that :func:`list_shards` ignores.
"""

from __future__ import annotations

import io
import json
import os
import uuid
import warnings
from collections.abc import Iterable, Iterator, Sequence
from datetime import datetime, timezone
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray
from PIL import Image

from handeye.data.schema import SCHEMA_VERSION, SUPPORTED_SCHEMA_VERSIONS, EpisodeRecord
from handeye.errors import HandeyeError

OnError = Literal["raise", "skip"]

VERSION_KEY = b"handeye.schema_version"
CONFIG_KEY = b"handeye.config"
SHARD_SUFFIX = ".parquet"
TMP_SUFFIX = ".tmp"
DEPTH_SCALE = 10_000.0  # stored units per metre (0.1 mm)
_UINT16_MAX = 65535

ARROW_SCHEMA = pa.schema(
    [
        ("episode_id", pa.string()),
        ("robot_id", pa.int64()),
        ("attempt", pa.int64()),
        ("round", pa.int64()),
        ("seed", pa.int64()),
        ("policy", pa.string()),
        ("steps", pa.int64()),
        ("height", pa.int64()),
        ("width", pa.int64()),
        ("images", pa.list_(pa.binary())),
        ("depths", pa.list_(pa.binary())),
        ("poses", pa.list_(pa.float64())),
        ("commanded", pa.list_(pa.float64())),
        ("label", pa.int64()),
        ("gripper_opening", pa.float64()),
        ("drop_difference", pa.float64()),
        ("lifted_truth", pa.bool_()),
        ("objects", pa.list_(pa.string())),
        ("variation", pa.string()),
        ("model_version", pa.string()),
        ("epsilon", pa.float64()),
        ("started_at", pa.float64()),
        ("finished_at", pa.float64()),
        ("extra", pa.string()),
        ("closing_pose", pa.list_(pa.float64())),
    ]
)
#: columns added after version 1: a shard of an older version may lack them
ADDED_IN_VERSION = {"closing_pose": 2}
HEAVY_COLUMNS = ("images", "depths")
COLUMNS = tuple(ARROW_SCHEMA.names)
# min/max statistics of PNG bytes would be large and useless
_STATS_COLUMNS = [c for c in COLUMNS if c not in HEAVY_COLUMNS]
INDEX_COLUMNS = (
    "episode_id",
    "robot_id",
    "attempt",
    "round",
    "seed",
    "policy",
    "steps",
    "height",
    "width",
    "label",
    "objects",
    "model_version",
    "epsilon",
    "started_at",
)


class DatasetError(ValueError, HandeyeError):
    """A shard or dataset directory that cannot be read as handeye episodes."""


# ---------------------------------------------------------------- encoding


def encode_rgb(image: NDArray[np.uint8]) -> bytes:
    """PNG bytes of an ``(H, W, 3)`` uint8 image (lossless)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG")
    return buf.getvalue()


def decode_rgb(data: bytes) -> NDArray[np.uint8]:
    """``(H, W, 3)`` uint8 from PNG bytes."""
    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def encode_depth(depth: NDArray[np.float32]) -> bytes:
    """16-bit PNG bytes of an ``(H, W)`` depth map in metres (0.1 mm units, clipped)."""
    d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=np.inf, neginf=0.0)
    units = np.clip(np.round(d * DEPTH_SCALE), 0, _UINT16_MAX).astype(np.uint16)
    buf = io.BytesIO()
    Image.fromarray(units).save(buf, format="PNG")
    return buf.getvalue()


def decode_depth(data: bytes) -> NDArray[np.float32]:
    """``(H, W)`` float32 metres from :func:`encode_depth` bytes."""
    with Image.open(io.BytesIO(data)) as im:
        units = np.asarray(im).astype(np.float32)
    return units / np.float32(DEPTH_SCALE)


def _check_frames(record: EpisodeRecord) -> tuple[int, int]:
    first = np.asarray(record.images[0])
    if first.ndim != 3 or first.shape[2] != 3:
        raise ValueError(f"{record.episode_id}: images: expected (H, W, 3), got {first.shape}")
    h, w = first.shape[:2]
    for k, (img, dep) in enumerate(zip(record.images, record.depths, strict=True)):
        img, dep = np.asarray(img), np.asarray(dep)
        if img.shape != (h, w, 3) or img.dtype != np.uint8:
            raise ValueError(
                f"{record.episode_id}: images[{k}]: expected ({h}, {w}, 3) uint8, "
                f"got {img.shape} {img.dtype}"
            )
        if dep.shape != (h, w):
            raise ValueError(
                f"{record.episode_id}: depths[{k}]: expected ({h}, {w}), got {dep.shape}"
            )
    return h, w


def record_to_row(record: EpisodeRecord) -> dict[str, Any]:
    """The Parquet row of a record (PNG-encodes its frames)."""
    h, w = _check_frames(record)
    return {
        "episode_id": record.episode_id,
        "robot_id": int(record.robot_id),
        "attempt": int(record.attempt),
        "round": int(record.round),
        "seed": int(record.seed),
        "policy": record.policy,
        "steps": int(record.steps),
        "height": h,
        "width": w,
        "images": [encode_rgb(np.asarray(im)) for im in record.images],
        "depths": [encode_depth(np.asarray(d)) for d in record.depths],
        "poses": record.poses.reshape(-1).tolist(),
        "commanded": record.commanded.reshape(-1).tolist(),
        "label": int(record.label),
        "gripper_opening": float(record.gripper_opening),
        "drop_difference": float(record.drop_difference),
        "lifted_truth": bool(record.lifted_truth),
        "objects": list(record.objects),
        "variation": json.dumps(record.variation, sort_keys=True),
        "model_version": record.model_version,
        "epsilon": float(record.epsilon),
        "started_at": float(record.started_at),
        "finished_at": float(record.finished_at),
        "extra": json.dumps(record.extra, sort_keys=True),
        "closing_pose": None if record.closing_pose is None else record.closing_pose.tolist(),
    }


def row_to_record(row: dict[str, Any]) -> EpisodeRecord:
    """Inverse of :func:`record_to_row`. Frames of a column left out of ``row`` become
    empty arrays (``(0, 0, 3)`` images, ``(0, 0)`` depths), one per step. A row without
    ``closing_pose`` (a version-1 shard) has none."""
    closing = row.get("closing_pose")
    n = int(row["steps"]) + 1
    images = (
        [decode_rgb(b) for b in row["images"]]
        if "images" in row
        else [np.zeros((0, 0, 3), np.uint8) for _ in range(n)]
    )
    depths = (
        [decode_depth(b) for b in row["depths"]]
        if "depths" in row
        else [np.zeros((0, 0), np.float32) for _ in range(n)]
    )
    return EpisodeRecord(
        episode_id=row["episode_id"],
        robot_id=row["robot_id"],
        attempt=row["attempt"],
        round=row["round"],
        seed=row["seed"],
        policy=row["policy"],
        steps=row["steps"],
        images=images,
        depths=depths,
        poses=np.asarray(row["poses"], dtype=np.float64).reshape(-1, 4),
        commanded=np.asarray(row["commanded"], dtype=np.float64).reshape(-1, 4),
        label=row["label"],
        gripper_opening=row["gripper_opening"],
        drop_difference=row["drop_difference"],
        lifted_truth=row["lifted_truth"],
        objects=list(row["objects"]),
        variation=json.loads(row["variation"]),
        model_version=row["model_version"],
        epsilon=row["epsilon"],
        started_at=row["started_at"],
        finished_at=row["finished_at"],
        extra=json.loads(row["extra"]),
        closing_pose=None if closing is None else np.asarray(closing, dtype=np.float64),
    )


# ---------------------------------------------------------------- writing


class ShardWriter:
    """Buffers records and writes them as complete shards into ``out_dir``.

    A shard is flushed every ``records_per_shard`` records and on close. Leaving the
    ``with`` block by an exception still flushes the records written so far (each is a
    complete attempt), then lets the exception propagate; a process killed outright
    loses only its buffer. Shard names are unique (UTC time, writer id, counter), so
    writers never overwrite each other or earlier rounds, and sort in write order.
    """

    def __init__(
        self,
        out_dir: str | Path,
        config: dict[str, Any],
        prefix: str = "shard",
        records_per_shard: int = 64,
    ) -> None:
        if records_per_shard < 1:
            raise ValueError(f"records_per_shard: expected >= 1, got {records_per_shard}")
        if not prefix or "/" in prefix or prefix.startswith("."):
            raise ValueError(f"prefix: expected a plain file-name prefix, got {prefix!r}")
        try:
            self._config_json = json.dumps(config, sort_keys=True)
        except (TypeError, ValueError) as e:
            raise ValueError(f"config: expected a JSON-serialisable dict ({e})") from None
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.records_per_shard = records_per_shard
        self.paths: list[Path] = []  # shards written so far
        self._rows: list[dict[str, Any]] = []
        self._id = uuid.uuid4().hex[:8]
        self._closed = False

    def write(self, record: EpisodeRecord) -> None:
        """Encode ``record`` (errors surface here, naming the episode) and buffer it."""
        if self._closed:
            raise RuntimeError(f"ShardWriter({self.out_dir}): write after close")
        self._rows.append(record_to_row(record))
        if len(self._rows) >= self.records_per_shard:
            self.flush()

    def flush(self) -> Path | None:
        """Write the buffered records as one shard; returns its path (None if empty)."""
        if not self._rows:
            return None
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
        name = f"{self.prefix}-{stamp}-{self._id}-{len(self.paths):05d}{SHARD_SUFFIX}"
        final = self.out_dir / name
        tmp = self.out_dir / f".{name}{TMP_SUFFIX}"
        if final.exists():
            raise FileExistsError(f"{final}: refusing to overwrite an existing shard")
        table = pa.Table.from_pylist(self._rows, schema=ARROW_SCHEMA).replace_schema_metadata(
            {VERSION_KEY: str(SCHEMA_VERSION).encode(), CONFIG_KEY: self._config_json.encode()}
        )
        try:
            with open(tmp, "wb") as f:
                pq.write_table(table, f, row_group_size=1, write_statistics=_STATS_COLUMNS)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, final)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        _fsync_dir(self.out_dir)
        self._rows = []
        self.paths.append(final)
        return final

    def close(self) -> None:
        if not self._closed:
            self.flush()
            self._closed = True

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def write_records(
    out_dir: str | Path,
    records: Iterable[EpisodeRecord],
    config: dict[str, Any] | None = None,
    prefix: str = "shard",
    records_per_shard: int = 64,
) -> list[Path]:
    """Write ``records`` as new shards in ``out_dir``; returns the shards written."""
    with ShardWriter(out_dir, config or {}, prefix, records_per_shard) as writer:
        for record in records:
            writer.write(record)
    return writer.paths


def _fsync_dir(path: Path) -> None:
    """Make the rename durable (POSIX); a no-op where directories cannot be opened."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# ---------------------------------------------------------------- reading


def list_shards(path: str | Path) -> list[Path]:
    """Complete shards in a dataset directory, sorted by name (= write order per writer).

    Temporary files of unfinished writes (hidden, ``.tmp``) are never listed. A path to a
    single ``.parquet`` file lists just that file.
    """
    p = Path(path)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise DatasetError(f"{p}: dataset directory not found")
    return sorted(
        q for q in p.iterdir() if q.is_file() and q.suffix == SHARD_SUFFIX and q.name[0] != "."
    )


def open_shard(path: str | Path) -> pq.ParquetFile:
    """Open and validate a shard: readable Parquet, handeye metadata, supported version."""
    p = Path(path)
    try:
        f = pq.ParquetFile(p)
    except (pa.ArrowException, OSError) as e:
        raise DatasetError(f"{p}: not a readable Parquet file (truncated or corrupt?): {e}") from e
    meta = f.schema_arrow.metadata or {}
    if VERSION_KEY not in meta:
        raise DatasetError(
            f"{p}: not a handeye shard: no {VERSION_KEY.decode()!r} in the Parquet key-value "
            "metadata (a foreign Parquet file?)"
        )
    raw = meta[VERSION_KEY].decode(errors="replace")
    try:
        version = int(raw)
    except ValueError:
        version = -1
    if version not in SUPPORTED_SCHEMA_VERSIONS:
        raise DatasetError(
            f"{p}: schema version {raw!r} is not supported "
            f"(supported: {', '.join(map(str, SUPPORTED_SCHEMA_VERSIONS))})"
        )
    missing = [
        c
        for c in COLUMNS
        if c not in f.schema_arrow.names and ADDED_IN_VERSION.get(c, 1) <= version
    ]
    if missing:
        raise DatasetError(f"{p}: missing columns {missing} (schema version {version})")
    return f


def shard_config(path: str | Path) -> dict[str, Any]:
    """The collection config stored in a shard's metadata."""
    meta = open_shard(path).schema_arrow.metadata or {}
    try:
        config = json.loads(meta.get(CONFIG_KEY, b"{}"))
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: metadata {CONFIG_KEY.decode()!r}: invalid JSON ({e})") from e
    if not isinstance(config, dict):
        raise DatasetError(f"{path}: metadata {CONFIG_KEY.decode()!r}: expected a JSON object")
    return config


def _shards(source: str | Path | Sequence[str | Path]) -> list[Path]:
    if isinstance(source, str | Path):
        return list_shards(source)
    return [Path(s) for s in source]


def _each_shard(
    source: str | Path | Sequence[str | Path], on_error: OnError
) -> Iterator[tuple[Path, pq.ParquetFile]]:
    """Open each shard; in skip mode a bad one is reported with a warning and left out."""
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error: expected 'raise' or 'skip', got {on_error!r}")
    for path in _shards(source):
        try:
            yield path, open_shard(path)
        except DatasetError as e:
            if on_error == "raise":
                raise
            warnings.warn(f"skipping shard: {e}", stacklevel=3)


def present_columns(f: pq.ParquetFile, columns: Iterable[str]) -> list[str]:
    """``columns`` that the (opened) shard holds: those added after its schema version
    are left out of an older shard."""
    names = set(f.schema_arrow.names)
    return [c for c in columns if c in names]


def _read_group(
    path: Path, f: pq.ParquetFile, group: int, columns: Sequence[str]
) -> list[dict[str, Any]]:
    try:
        return f.read_row_group(group, columns=present_columns(f, columns)).to_pylist()
    except (pa.ArrowException, OSError) as e:
        raise DatasetError(f"{path}: row group {group}: unreadable (corrupt?): {e}") from e


def read_records(
    source: str | Path | Sequence[str | Path],
    columns: Iterable[str] | None = None,
    on_error: OnError = "raise",
) -> Iterator[EpisodeRecord]:
    """Stream the records of a shard, a dataset directory or a list of shards.

    ``columns`` chooses which of the heavy columns (``images``, ``depths``) to decode; the
    light fields are always read. Left-out frames come back as empty arrays. Reads one
    row group at a time, so memory stays bounded.
    """
    wanted = set(COLUMNS if columns is None else columns)
    unknown = wanted - set(COLUMNS)
    if unknown:
        raise ValueError(f"columns: unknown {sorted(unknown)}; expected names from {COLUMNS}")
    cols = [c for c in COLUMNS if c not in HEAVY_COLUMNS or c in wanted]
    for path, f in _each_shard(source, on_error):
        for g in range(f.num_row_groups):
            for row in _read_group(path, f, g, cols):
                yield row_to_record(row)


def read_index(source: str | Path | Sequence[str | Path], on_error: OnError = "raise") -> pa.Table:
    """The light columns of every attempt, without touching the images.

    Columns: :data:`INDEX_COLUMNS` plus ``shard`` (path, string), ``row`` (row within the
    shard), ``group`` (its row group) and ``group_row`` (row within that group).
    """
    tables = []
    for path, f in _each_shard(source, on_error):
        try:
            t = f.read(columns=list(INDEX_COLUMNS))
        except (pa.ArrowException, OSError) as e:
            raise DatasetError(f"{path}: unreadable (corrupt?): {e}") from e
        sizes = [f.metadata.row_group(g).num_rows for g in range(f.num_row_groups)]
        group = np.repeat(np.arange(len(sizes)), sizes)
        group_row = np.concatenate([np.arange(s) for s in sizes]) if sizes else np.zeros(0, int)
        n = t.num_rows
        t = t.replace_schema_metadata(None)
        t = t.append_column("shard", pa.array([str(path)] * n, pa.string()))
        t = t.append_column("row", pa.array(np.arange(n), pa.int64()))
        t = t.append_column("group", pa.array(group, pa.int64()))
        t = t.append_column("group_row", pa.array(group_row, pa.int64()))
        tables.append(t)
    if not tables:
        fields = [ARROW_SCHEMA.field(c) for c in INDEX_COLUMNS]
        fields += [pa.field("shard", pa.string())]
        fields += [pa.field(c, pa.int64()) for c in ("row", "group", "group_row")]
        return pa.schema(fields).empty_table()
    return pa.concat_tables(tables)


def episode_ids(source: str | Path, on_error: OnError = "raise") -> set[str]:
    """Episode ids already in a dataset (empty if the directory does not exist yet): what
    a resumed collection skips."""
    if not Path(source).exists():
        return set()
    return set(read_index(source, on_error).column("episode_id").to_pylist())
