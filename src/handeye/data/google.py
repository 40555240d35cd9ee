"""Import the Google Brain Robotics grasping dataset (the paper's real data) without TensorFlow.

The release is TFRecord files of ``tf.train.Example`` records, one per grasp attempt
(see docs/google-dataset.md for the keys this relies on and how to check them). Each
attempt becomes one :class:`EpisodeRecord`, written to handeye's Parquet shards.

Time-step convention (the dataset's step N = 0..K-1, K = ``num_grasp_steps``): image
``grasp/N/image/encoded`` is taken *before* the move of step N, the reached pose
``grasp/N/reached_pose/...`` is measured *after* it. So image N was taken at the reached
pose of step N-1, and the gripper closed at the reached pose of step K-1 (p_T). The pose
at image 0 is not recorded, so image 0 yields no training sample and is dropped. The
record has T = K-1 steps::

    images       = [I_0 = grasp/image/encoded, grasp/1/image, ..., grasp/K-1/image]
    poses        = [reached_0, ..., reached_{K-2}]     (the pose at I_t, t = 1..T)
    closing_pose = reached_{K-1}                       (p_T; no image was taken there)
    commanded    = [commanded_1, ..., commanded_{K-1}] (the move after I_t)

so ``v_t = p_T - p_t = closing_pose - poses[t-1]`` is the paper's exact v_t for every
t = 1..T, the last image's included (its v_T is the final move, not "close now").
:func:`reached_motions` computes the same from the raw reached poses.
"""

from __future__ import annotations

import io
import time
import warnings
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError, Message
from numpy.typing import NDArray
from PIL import Image
from scipy.spatial.transform import Rotation

from handeye.data.resize import centre_square, nearest_square
from handeye.data.schema import EpisodeRecord
from handeye.data.tfrecord import RawRecord, Skipped, TFRecordError, read_tfrecord
from handeye.errors import HandeyeError
from handeye.geometry import FloatArray, encode_motion, motion

OnError = Literal["raise", "skip"]
CONVERTER_VERSION = 2  # 2: poses at the images, p_T in closing_pose
DEFAULT_SIZE = 512  # the paper's stored image side: a 512x512 centre crop of 640x512
DEPTH_UNITS_PER_METRE = 256_000.0  # 24-bit depth in 1/256 mm

KEY_CLEAR_VIEW = "grasp/image/encoded"
KEY_CLEAR_DEPTH = "grasp/depth_image/encoded"  # optional; zeros ("no reading") if absent
KEY_STEPS = "num_grasp_steps"
KEY_SUCCESS = "grasp_success"
KEY_GRIPPER = "gripper/status"
KEY_INTRINSICS = "camera/intrinsics/matrix33"
KEY_CAMERA_T_BASE = "camera/transforms/camera_T_base/matrix44"
KEY_ROBOT = "robot/name"
_POSE = "transforms/base_T_endeffector/vec_quat_7"


def key_image(n: int) -> str:
    return f"grasp/{n}/image/encoded"


def key_depth(n: int) -> str:
    return f"grasp/{n}/depth_image/encoded"


def key_reached(n: int) -> str:
    return f"grasp/{n}/reached_pose/{_POSE}"


def key_commanded(n: int) -> str:
    return f"grasp/{n}/commanded_pose/{_POSE}"


def key_params(n: int) -> str:
    return f"grasp/{n}/params"


REQUIRED_KEYS = (KEY_CLEAR_VIEW, KEY_STEPS, KEY_SUCCESS, KEY_GRIPPER, KEY_ROBOT)


class GoogleDatasetError(ValueError, HandeyeError):
    """An attempt that cannot be converted; names the file, record index and key."""

    def __init__(self, file: str, index: int, key: str | None, reason: str) -> None:
        where = f"{file}: record {index}" + (f": {key!r}" if key else "")
        super().__init__(f"{where}: {reason}")
        self.file, self.index, self.key, self.reason = file, index, key, reason


class MissingFeatureError(GoogleDatasetError):
    """A feature key the converter needs is absent from the Example."""


# ---------------------------------------------------------------- tf.train.Example


def _example_class() -> type[Message]:
    """``tf.train.Example`` as a protobuf message class, built from a descriptor in code.

    Why protobuf and not a hand-written wire decoder: the ``protobuf`` package is a
    maintained dependency already installed (via tensorboard), its upb backend parses in
    C, and it handles packed and unpacked repeated floats, unknown fields and map entries
    exactly as TensorFlow writes them. Only the message shapes are declared here (field
    numbers as in tensorflow/core/example/{example,feature}.proto), in a private pool so
    they never clash with TensorFlow's or tensorboard's registered types.
    """
    fdp = descriptor_pb2.FileDescriptorProto(
        name="handeye_tf_example.proto", package="handeye_tf", syntax="proto3"
    )
    f = descriptor_pb2.FieldDescriptorProto
    rep, opt = f.LABEL_REPEATED, f.LABEL_OPTIONAL
    for name, typ in (("BytesList", f.TYPE_BYTES), ("FloatList", f.TYPE_FLOAT)):
        fdp.message_type.add(name=name).field.add(name="value", number=1, label=rep, type=typ)
    fdp.message_type.add(name="Int64List").field.add(
        name="value", number=1, label=rep, type=f.TYPE_INT64
    )
    feature = fdp.message_type.add(name="Feature")
    feature.oneof_decl.add(name="kind")
    for num, (name, typ) in enumerate(
        (("bytes_list", "BytesList"), ("float_list", "FloatList"), ("int64_list", "Int64List")),
        start=1,
    ):
        feature.field.add(
            name=name,
            number=num,
            label=opt,
            type=f.TYPE_MESSAGE,
            type_name=f".handeye_tf.{typ}",
            oneof_index=0,
        )
    features = fdp.message_type.add(name="Features")
    entry = features.nested_type.add(name="FeatureEntry")
    entry.options.map_entry = True
    entry.field.add(name="key", number=1, label=opt, type=f.TYPE_STRING)
    entry.field.add(
        name="value", number=2, label=opt, type=f.TYPE_MESSAGE, type_name=".handeye_tf.Feature"
    )
    features.field.add(
        name="feature",
        number=1,
        label=rep,
        type=f.TYPE_MESSAGE,
        type_name=".handeye_tf.Features.FeatureEntry",
    )
    fdp.message_type.add(name="Example").field.add(
        name="features",
        number=1,
        label=opt,
        type=f.TYPE_MESSAGE,
        type_name=".handeye_tf.Features",
    )
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("handeye_tf.Example"))


_EXAMPLE = _example_class()


def example_bytes(features: Mapping[str, bytes | Sequence[float]]) -> bytes:
    """A serialized ``tf.train.Example``: each bytes value as a one-value ``bytes_list``,
    each float sequence as a ``float_list`` (synthetic attempts for tests and benchmarks)."""
    msg = _EXAMPLE()
    for key, value in features.items():
        feature = msg.features.feature[key]
        if isinstance(value, bytes):
            feature.bytes_list.value.append(value)
        else:
            feature.float_list.value.extend(value)
    return msg.SerializeToString()


class Example:
    """The features of one parsed ``tf.train.Example``; getters name the missing key."""

    def __init__(self, data: bytes, file: str = "<bytes>", index: int = 0) -> None:
        self.file, self.index = file, index
        msg = _EXAMPLE()
        try:
            msg.ParseFromString(data)
        except DecodeError as e:
            raise GoogleDatasetError(file, index, None, f"not a tf.train.Example ({e})") from e
        self._features: Any = msg.features.feature

    def keys(self) -> list[str]:
        return sorted(self._features)

    def __contains__(self, key: str) -> bool:
        return key in self._features

    def _get(self, key: str, kind: str) -> Any:
        if key not in self._features:
            raise MissingFeatureError(self.file, self.index, key, "feature missing")
        feat = self._features[key]
        if feat.WhichOneof("kind") != kind:
            raise GoogleDatasetError(
                self.file, self.index, key, f"expected a {kind}, got {feat.WhichOneof('kind')}"
            )
        return getattr(feat, kind).value

    def bytes(self, key: str) -> bytes:
        """The single bytes value of ``key``."""
        values = self._get(key, "bytes_list")
        if len(values) != 1:
            raise GoogleDatasetError(
                self.file, self.index, key, f"expected 1 value, got {len(values)}"
            )
        return bytes(values[0])

    def floats(self, key: str, n: int) -> NDArray[np.float64]:
        """The ``(n,)`` float values of ``key``."""
        values = np.asarray(self._get(key, "float_list"), dtype=np.float64)
        if values.shape != (n,):
            raise GoogleDatasetError(
                self.file, self.index, key, f"expected {n} floats, got {values.size}"
            )
        return values

    def error(self, key: str | None, reason: str) -> GoogleDatasetError:
        return GoogleDatasetError(self.file, self.index, key, reason)


# ---------------------------------------------------------------- features CSV


@dataclass(frozen=True)
class FeatureList:
    """A subset's ``features_NNN.csv``: declared feature count, attempt count, keys."""

    path: str
    count: int
    attempts: int
    keys: tuple[str, ...]

    def missing(self, required: Sequence[str] = REQUIRED_KEYS) -> list[str]:
        """Required keys the CSV does not list (some CSVs omit ``grasp_success`` and
        ``gripper/status`` although the records hold them: check a record to be sure)."""
        return [k for k in required if k not in self.keys]


def read_features_csv(path: str | Path) -> FeatureList:
    """Parse ``features_NNN.csv``: line 1 the feature count, line 2 the number of
    attempts, then one feature key per line."""
    lines = [ln.strip() for ln in Path(path).read_text().splitlines()]
    lines = [ln for ln in lines if ln]
    if len(lines) < 2:
        raise ValueError(f"{path}: expected a feature count and an attempt count, got {lines}")
    numbers = []
    for lineno, name in ((1, "feature count"), (2, "attempt count")):
        try:
            numbers.append(int(lines[lineno - 1]))
        except ValueError:
            raise ValueError(
                f"{path}: line {lineno}: expected the {name} (an integer), "
                f"got {lines[lineno - 1]!r}"
            ) from None
    return FeatureList(str(path), numbers[0], numbers[1], tuple(lines[2:]))


# ---------------------------------------------------------------- images, depth, poses


def decode_image(data: bytes, size: int | None) -> NDArray[np.uint8]:
    """JPEG/PNG bytes -> ``(S, S, 3)`` uint8: centre square crop resized to ``size``
    (area-averaging), or ``(H, W, 3)`` at native size when ``size`` is None."""
    with Image.open(io.BytesIO(data)) as im:
        if size is not None:
            im.draft("RGB", (size * im.width // min(im.size), size * im.height // min(im.size)))
            top, left, side = centre_square(im.height, im.width)
            out: Image.Image = im.convert("RGB").crop((left, top, left + side, top + side))
            if side != size:
                out = out.resize((size, size), Image.Resampling.BOX)
        else:
            out = im.convert("RGB")
        return np.asarray(out, dtype=np.uint8)


def decode_google_depth(data: bytes, size: int | None) -> NDArray[np.float32]:
    """24-bit depth PNG -> ``(S, S)`` float32 metres: (R*65536 + G*256 + B) / 256000.

    Cropped like :func:`decode_image`, resized by nearest neighbour (never averaging
    depths across an edge).
    """
    with Image.open(io.BytesIO(data)) as im:
        rgb = np.asarray(im.convert("RGB"), dtype=np.uint32)
    units = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    if size is not None:
        units = nearest_square(units, size)
    return (units / DEPTH_UNITS_PER_METRE).astype(np.float32)


def approach_axis(vec_quat: NDArray[np.float64]) -> int:
    """The end-effector axis (0 x, 1 y, 2 z) closest to the base's vertical, averaged
    over the poses ``(N, 7)``: the gripper's approach axis in a top-down grasp."""
    r = Rotation.from_quat(np.asarray(vec_quat, dtype=np.float64)[:, 3:7]).as_matrix()
    return int(np.argmax(np.abs(r[:, 2, :]).mean(axis=0)))


def vec_quat_to_pose(vec_quat: NDArray[np.float64], axis: int | None = None) -> FloatArray:
    """``(N, 7)`` x, y, z, qx, qy, qz, qw (base_T_endeffector) -> ``(N, 4)`` x, y, z, yaw.

    Yaw is the heading, in the base's horizontal plane, of the end-effector axis that
    follows the approach axis cyclically (approach z -> heading of x; x -> y; y -> z):
    for a gripper pointing down, its rotation about the base's vertical axis. ``axis``
    is the approach axis (default: :func:`approach_axis` of these poses), so that every
    pose of one attempt measures yaw on the same axis and yaw differences are exact.
    """
    vq = np.asarray(vec_quat, dtype=np.float64).reshape(-1, 7)
    a = approach_axis(vq) if axis is None else axis
    r = Rotation.from_quat(vq[:, 3:7]).as_matrix()
    h = r[:, :, (a + 1) % 3]  # heading axis in base coordinates, (N, 3)
    yaw = np.arctan2(h[:, 1], h[:, 0])
    return np.column_stack([vq[:, :3], yaw])


def reached_motions(reached: NDArray[np.float64]) -> NDArray[np.float32]:
    """The paper's v_t = p_T - p_t for the images that have a known pose: ``(K, 7)``
    reached poses of steps 0..K-1 -> ``(K-1, 5)`` encoded motions (dx, dy, dz, sin, cos)
    for images 1..K-1 (image N at reached pose N-1; p_T = reached pose K-1)."""
    p = vec_quat_to_pose(reached)
    return encode_motion(motion(p[:-1], p[-1]))


def _matrix(ex: Example, key: str, n: int, last: list[float]) -> list[list[float]]:
    """An ``n x n`` matrix stored row-major, possibly transposed: un-transposed so that its
    last row is ``last`` (intrinsics: 0 0 1; a rigid transform: 0 0 0 1)."""
    m = ex.floats(key, n * n).reshape(n, n)
    if not np.allclose(m[-1], last, atol=1e-6):
        if not np.allclose(m[:, -1], last, atol=1e-6):
            raise ex.error(key, f"expected a last row or column {last}, got\n{m}")
        m = m.T
    return m.tolist()


def robot_id(name: str) -> int:
    """A stable id for a robot name (CRC-32, 31 bits): the same across files and runs."""
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


# ---------------------------------------------------------------- one attempt


def example_to_record(ex: Example, size: int | None = DEFAULT_SIZE) -> EpisodeRecord:
    """Convert one attempt (see the module docstring for the time-step convention)."""
    raw_steps = ex.bytes(KEY_STEPS)
    try:
        k = int(raw_steps.decode())
    except (UnicodeDecodeError, ValueError):
        raise ex.error(KEY_STEPS, f"expected an integer as text, got {raw_steps!r}") from None
    if k < 2:
        raise ex.error(KEY_STEPS, f"expected >= 2 steps (image 0 has no pose), got {k}")
    reached = np.stack([ex.floats(key_reached(n), 7) for n in range(k)])
    commanded = np.stack([ex.floats(key_commanded(n), 7) for n in range(1, k)])
    axis = approach_axis(reached)
    at_image = vec_quat_to_pose(reached[:-1], axis)  # pose at images 1..K-1
    p_final = vec_quat_to_pose(reached[-1:], axis)[0]  # where the gripper closed

    def image(key: str) -> NDArray[np.uint8]:
        try:
            return decode_image(ex.bytes(key), size)
        except OSError as e:
            raise ex.error(key, f"undecodable image ({e})") from e

    def depth(key: str) -> NDArray[np.float32]:
        try:
            return decode_google_depth(ex.bytes(key), size)
        except OSError as e:
            raise ex.error(key, f"undecodable depth PNG ({e})") from e

    images = [image(KEY_CLEAR_VIEW)] + [image(key_image(n)) for n in range(1, k)]
    depths = [depth(key_depth(n)) for n in range(1, k)]
    if KEY_CLEAR_DEPTH in ex:
        depths.insert(0, depth(KEY_CLEAR_DEPTH))
    else:
        depths.insert(0, np.zeros(images[0].shape[:2], np.float32))  # 0 = no reading
    for key, arr in [(key_image(n), images[n]) for n in range(1, k)] + [
        (key_depth(n), depths[n]) for n in range(1, k)
    ]:
        if arr.shape[:2] != images[0].shape[:2]:
            raise ex.error(key, f"expected {images[0].shape[:2]} like I_0, got {arr.shape[:2]}")

    robot = ex.bytes(KEY_ROBOT).decode(errors="replace")
    success = float(ex.floats(KEY_SUCCESS, 1)[0])
    extra: dict[str, object] = {
        "source": "google-brain-grasping",
        "file": ex.file,
        "index": ex.index,
        "robot_name": robot,
        "num_grasp_steps": k,
        "grasp_success": success,
        "approach_axis": "xyz"[axis],
        "params": [ex.floats(key_params(n), 5).tolist() for n in range(1, k)],
        "depth0_missing": KEY_CLEAR_DEPTH not in ex,
        "gripper_opening_unit": "gripper/status reading, 0..1 (not metres)",
    }
    if KEY_INTRINSICS in ex:
        extra["intrinsics"] = _matrix(ex, KEY_INTRINSICS, 3, [0, 0, 1])
    if KEY_CAMERA_T_BASE in ex:
        extra["camera_T_base"] = _matrix(ex, KEY_CAMERA_T_BASE, 4, [0, 0, 0, 1])
    stem = Path(ex.file).name
    return EpisodeRecord(
        episode_id=f"google/{stem}/{ex.index}",
        robot_id=robot_id(robot),
        attempt=ex.index,
        round=0,
        seed=-1,  # real data: no seed
        policy="google",
        steps=k - 1,
        images=images,
        depths=depths,
        poses=at_image,
        commanded=vec_quat_to_pose(commanded, axis),
        closing_pose=p_final,
        label=int(success >= 0.5),
        gripper_opening=float(ex.floats(KEY_GRIPPER, 1)[0]),
        drop_difference=float("nan"),  # not in the dataset
        lifted_truth=False,  # no simulator ground truth for real data
        objects=[],
        variation={},
        extra=extra,
    )


# ---------------------------------------------------------------- whole files


@dataclass
class ImportReport:
    """What :func:`import_google` did."""

    out_dir: str
    files: list[str]
    converted: int = 0
    skipped: list[Skipped] = field(default_factory=list)
    seconds: float = 0.0
    shards: list[str] = field(default_factory=list)

    def summary(self) -> str:
        rate = self.converted / self.seconds if self.seconds > 0 else 0.0
        lines = [
            f"converted {self.converted} attempts from {len(self.files)} files into "
            f"{self.out_dir} ({len(self.shards)} shards, {self.seconds:.1f} s, {rate:.1f}/s)",
            f"skipped {len(self.skipped)} records",
        ]
        lines += [f"  {s}" for s in self.skipped]
        return "\n".join(lines)


def expand_files(files: Sequence[str | Path]) -> list[Path]:
    """Files as given; a directory stands for its ``*.tfrecord*`` files, sorted."""
    out: list[Path] = []
    for f in map(Path, files):
        if f.is_dir():
            found = sorted(p for p in f.glob("*.tfrecord*") if p.is_file())
            if not found:
                raise FileNotFoundError(f"{f}: no *.tfrecord* files in this directory")
            out += found
        elif f.is_file():
            out.append(f)
        else:
            raise FileNotFoundError(f"{f}: no such TFRecord file or directory")
    return out


def _records(paths: Sequence[Path], on_error: OnError, report: ImportReport) -> Iterator[RawRecord]:
    for p in paths:
        yield from read_tfrecord(p, on_error=on_error, skipped=report.skipped)


def import_google(
    files: Sequence[str | Path],
    out_dir: str | Path,
    *,
    size: int | None = DEFAULT_SIZE,
    on_error: OnError = "raise",
    progress: bool = True,
    records_per_shard: int = 64,
) -> ImportReport:
    """Convert Google grasping TFRecords into handeye shards in ``out_dir``.

    ``size``: square image side (centre crop of the 640x512 frames, then resize), or None
    for the native size. ``on_error="skip"``: a record with a bad CRC, a missing key or an
    undecodable image is warned about, left out and listed in the report; ``"raise"``
    stops at the first one (shards written so far stay complete).
    """
    from rich.progress import BarColumn, TextColumn, TimeElapsedColumn

    from handeye.data.shards import ShardWriter
    from handeye.progress import Bar

    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error: expected 'raise' or 'skip', got {on_error!r}")
    if size is not None and size < 1:
        raise ValueError(f"size: expected a positive image side or None, got {size}")
    paths = expand_files(files)
    report = ImportReport(out_dir=str(out_dir), files=[str(p) for p in paths])
    config = {
        "source": "google-brain-grasping",
        "converter_version": CONVERTER_VERSION,
        "size": size,
        "files": report.files,
    }
    start = time.perf_counter()
    bar = Bar(
        TextColumn("import-google"),
        BarColumn(),
        TextColumn("{task.completed} attempts, {task.fields[skipped]} skipped"),
        TimeElapsedColumn(),
        disable=not progress,
    )
    with (
        bar,
        ShardWriter(out_dir, config, prefix="google", records_per_shard=records_per_shard) as w,
    ):
        task = bar.add_task("import", total=None, skipped=0)
        for raw in _records(paths, on_error, report):
            try:
                record = example_to_record(Example(raw.data, raw.file, raw.index), size)
            except GoogleDatasetError as e:
                if on_error == "raise":
                    raise
                warnings.warn(f"skipping {e}", stacklevel=2)
                report.skipped.append(Skipped(raw.file, raw.index, f"{e.key or ''}: {e.reason}"))
                continue
            w.write(record)
            report.converted += 1
            bar.update(task, advance=1, skipped=len(report.skipped))
    report.seconds = time.perf_counter() - start
    report.shards = [str(p) for p in w.paths]
    return report


__all__ = [
    "DEFAULT_SIZE",
    "Example",
    "FeatureList",
    "GoogleDatasetError",
    "ImportReport",
    "MissingFeatureError",
    "TFRecordError",
    "decode_google_depth",
    "decode_image",
    "example_to_record",
    "import_google",
    "reached_motions",
    "read_features_csv",
    "vec_quat_to_pose",
]
