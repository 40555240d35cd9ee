"""The Google grasping-dataset importer, on TFRecord files written here.

The writer below is independent of the reader: it frames records and masks CRCs with the
``crc32c`` package directly and hand-encodes the protobuf wire format of
``tf.train.Example`` (field numbers from tensorflow/core/example/*.proto).
"""

from __future__ import annotations

import io
import struct
from pathlib import Path

import crc32c
import numpy as np
import pytest
from PIL import Image

from handeye.data.google import (
    Example,
    GoogleDatasetError,
    MissingFeatureError,
    example_to_record,
    import_google,
    reached_motions,
    read_features_csv,
    vec_quat_to_pose,
)
from handeye.data.tfrecord import TFRecordError, read_tfrecord

W, H = 640, 512

# ---------------------------------------------------------------- independent writer


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _ld(field: int, payload: bytes) -> bytes:
    """A length-delimited field (wire type 2)."""
    return _varint(field << 3 | 2) + _varint(len(payload)) + payload


def bytes_feature(value: bytes) -> bytes:
    return _ld(1, _ld(1, value))  # Feature.bytes_list(1) -> BytesList.value(1)


def float_feature(values: list[float], packed: bool = True) -> bytes:
    if packed:  # FloatList.value as one packed field, as TensorFlow writes it
        body = _ld(1, struct.pack(f"<{len(values)}f", *values))
    else:  # one fixed32 (wire type 5) field per value, also valid protobuf
        body = b"".join(_varint(1 << 3 | 5) + struct.pack("<f", v) for v in values)
    return _ld(2, body)  # Feature.float_list(2)


def example_bytes(features: dict[str, bytes]) -> bytes:
    """Example{features(1): Features{feature(1): map entries {key(1), value(2)}}}."""
    entries = b"".join(_ld(1, _ld(1, k.encode()) + _ld(2, v)) for k, v in features.items())
    return _ld(1, entries)


def masked(data: bytes) -> int:
    crc = crc32c.crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF


def frame(data: bytes) -> bytes:
    length = struct.pack("<Q", len(data))
    return length + struct.pack("<I", masked(length)) + data + struct.pack("<I", masked(data))


def write_tfrecord(path: Path, payloads: list[bytes]) -> list[int]:
    """Write the records; returns each record's byte offset in the file."""
    offsets, blob = [], b""
    for p in payloads:
        offsets.append(len(blob))
        blob += frame(p)
    path.write_bytes(blob)
    return offsets


# ---------------------------------------------------------------- a synthetic attempt

# Top-down gripper (approach axis z pointing down) with yaw y: R = Rz(y) Rx(pi), whose
# quaternion (x, y, z, w) is (cos y/2, sin y/2, 0, 0) (Hamilton product by hand).
REACHED_XYZ = [(0.10, 0.20, 0.30), (0.12, 0.18, 0.25), (0.15, 0.16, 0.20), (0.20, 0.10, 0.05)]
REACHED_YAW = [0.1, 0.3, -0.2, 3.0]
INTRINSICS = [[600.0, 0.0, 320.0], [0.0, 610.0, 256.0], [0.0, 0.0, 1.0]]
CAMERA_T_BASE = [
    [0.0, -1.0, 0.0, 0.1],
    [-1.0, 0.0, 0.0, 0.2],
    [0.0, 0.0, -1.0, 0.9],
    [0.0, 0.0, 0.0, 1.0],
]


def vec_quat(xyz: tuple[float, float, float], yaw: float) -> list[float]:
    return [*xyz, float(np.cos(yaw / 2)), float(np.sin(yaw / 2)), 0.0, 0.0]


def colour(n: int) -> tuple[int, int, int]:
    """The flat colour of image N (N = -1: the clear view)."""
    return (40 + 50 * (n + 1), 200 - 40 * (n + 1), 100)


def jpeg(rgb: tuple[int, int, int], border: tuple[int, int, int] = (0, 0, 0)) -> bytes:
    """640x512 flat image with a 64-pixel band of ``border`` on the left (outside the
    centred 512x512 crop)."""
    a = np.empty((H, W, 3), np.uint8)
    a[:] = rgb
    a[:, :64] = border
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="JPEG", quality=95)
    return buf.getvalue()


def depth_units(n: int) -> np.ndarray:
    """Known 24-bit depth values for depth image N, (H, W) uint32."""
    base = 200_000 + 1000 * n  # 0.78 m + n * 3.9 mm
    return base + (np.arange(H)[:, None] * 7 + np.arange(W)[None, :] * 3).astype(np.uint32)


def depth_png(units: np.ndarray) -> bytes:
    rgb = np.stack([(units >> 16) & 255, (units >> 8) & 255, units & 255], -1).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return buf.getvalue()


def attempt_features(success: float = 1.0, drop: tuple[str, ...] = ()) -> dict[str, bytes]:
    k = len(REACHED_XYZ)
    f = {
        "num_grasp_steps": bytes_feature(str(k).encode()),
        "grasp_success": float_feature([success]),
        "gripper/status": float_feature([0.35], packed=False),
        "robot/name": bytes_feature(b"kuka_3"),
        "grasp/image/encoded": bytes_feature(jpeg(colour(-1))),
        "camera/intrinsics/matrix33": float_feature(np.array(INTRINSICS).T.ravel().tolist()),
        "camera/transforms/camera_T_base/matrix44": float_feature(
            np.array(CAMERA_T_BASE).ravel().tolist()
        ),
        "post_grasp/image/encoded": bytes_feature(jpeg((1, 2, 3))),
    }
    for n in range(k):
        f[f"grasp/{n}/image/encoded"] = bytes_feature(jpeg(colour(n), border=(255, 255, 255)))
        f[f"grasp/{n}/depth_image/encoded"] = bytes_feature(depth_png(depth_units(n)))
        pose = vec_quat(REACHED_XYZ[n], REACHED_YAW[n])
        f[f"grasp/{n}/reached_pose/transforms/base_T_endeffector/vec_quat_7"] = float_feature(pose)
        cmd = vec_quat(tuple(c + 0.01 for c in REACHED_XYZ[n]), REACHED_YAW[n])  # type: ignore[arg-type]
        f[f"grasp/{n}/commanded_pose/transforms/base_T_endeffector/vec_quat_7"] = float_feature(cmd)
        f[f"grasp/{n}/params"] = float_feature([0.01 * n, 0.0, 0.0, 0.0, 1.0])
    for key in drop:
        del f[key]
    return f


@pytest.fixture(scope="module")
def example() -> Example:
    return Example(example_bytes(attempt_features()), "a.tfrecord", 7)


# ---------------------------------------------------------------- TFRecord framing


def test_reader_yields_file_index_and_payload(tmp_path: Path) -> None:
    path = tmp_path / "x.tfrecord-00000-of-00001"
    write_tfrecord(path, [b"alpha", b"", b"gamma" * 100])
    got = list(read_tfrecord(path))
    assert [(r.file, r.index, r.data) for r in got] == [
        (str(path), 0, b"alpha"),
        (str(path), 1, b""),
        (str(path), 2, b"gamma" * 100),
    ]


def test_flipped_data_byte_is_named_error_or_skipped_and_reported(tmp_path: Path) -> None:
    path = tmp_path / "bad.tfrecord"
    offsets = write_tfrecord(path, [b"r0", b"r1-payload", b"r2"])
    blob = bytearray(path.read_bytes())
    blob[offsets[1] + 12 + 3] ^= 0x01  # a data byte of record 1
    path.write_bytes(bytes(blob))

    with pytest.raises(TFRecordError, match=r"bad\.tfrecord: record 1: data CRC") as e:
        list(read_tfrecord(path))
    assert (e.value.file, e.value.index) == (str(path), 1)

    skipped: list = []
    with pytest.warns(UserWarning, match="record 1"):
        got = list(read_tfrecord(path, on_error="skip", skipped=skipped))
    assert [r.data for r in got] == [b"r0", b"r2"]
    assert [(s.file, s.index) for s in skipped] == [(str(path), 1)]


def test_flipped_length_byte_skips_rest_of_file_and_says_so(tmp_path: Path) -> None:
    path = tmp_path / "badlen.tfrecord"
    offsets = write_tfrecord(path, [b"r0", b"r1", b"r2"])
    blob = bytearray(path.read_bytes())
    blob[offsets[1]] ^= 0x04
    path.write_bytes(bytes(blob))
    with pytest.raises(TFRecordError, match="record 1: length CRC"):
        list(read_tfrecord(path))
    skipped: list = []
    with pytest.warns(UserWarning):
        got = list(read_tfrecord(path, on_error="skip", skipped=skipped))
    assert [r.data for r in got] == [b"r0"]
    assert len(skipped) == 1 and skipped[0].index == 1 and "rest of the file" in skipped[0].reason


def test_truncated_file_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "trunc.tfrecord"
    write_tfrecord(path, [b"r0", b"r1-long-payload"])
    path.write_bytes(path.read_bytes()[:-6])
    with pytest.raises(TFRecordError, match="record 1: truncated"):
        list(read_tfrecord(path))


# ---------------------------------------------------------------- Example parsing


def test_example_parses_packed_and_unpacked_floats_and_names_missing_key(example: Example) -> None:
    assert example.bytes("robot/name") == b"kuka_3"
    assert example.floats("gripper/status", 1)[0] == pytest.approx(0.35)  # unpacked
    assert example.floats("grasp_success", 1)[0] == 1.0  # packed
    with pytest.raises(MissingFeatureError) as e:
        example.bytes("grasp/99/image/encoded")
    assert (e.value.file, e.value.index, e.value.key) == ("a.tfrecord", 7, "grasp/99/image/encoded")
    assert "a.tfrecord: record 7: 'grasp/99/image/encoded'" in str(e.value)
    with pytest.raises(GoogleDatasetError, match="expected 7 floats"):
        example.floats("grasp_success", 7)


def test_garbage_is_not_an_example() -> None:
    with pytest.raises(GoogleDatasetError, match=r"f: record 2: not a tf\.train\.Example"):
        Example(b"\xff\xff\xff", "f", 2)


# ---------------------------------------------------------------- conversion


def test_yaw_of_top_down_quaternion() -> None:
    vq = np.array([vec_quat((0.0, 0.0, 0.0), y) for y in (0.0, 0.5, -2.0, 3.1)])
    np.testing.assert_allclose(vec_quat_to_pose(vq)[:, 3], [0.0, 0.5, -2.0, 3.1], atol=1e-12)


# image N (N = 1, 2, 3) was taken at reached pose N-1; p_T = reached pose 3.
# dyaw: 3.0-0.1 = 2.9; 3.0-0.3 = 2.7; 3.0-(-0.2) = 3.2 -> wrapped 3.2 - 2 pi.
DYAW = np.array([2.9, 2.7, 3.2 - 2 * np.pi])
EXACT_V = [
    [0.10, -0.10, -0.25, np.sin(DYAW[0]), np.cos(DYAW[0])],
    [0.08, -0.08, -0.20, np.sin(DYAW[1]), np.cos(DYAW[1])],
    [0.05, -0.06, -0.15, np.sin(DYAW[2]), np.cos(DYAW[2])],  # the last image: not "close now"
]


def test_motions_match_hand_computed_values() -> None:
    reached = np.array([vec_quat(x, y) for x, y in zip(REACHED_XYZ, REACHED_YAW, strict=True)])
    np.testing.assert_allclose(reached_motions(reached), EXACT_V, atol=1e-6)


def test_record_pairs_images_with_poses_at_image_time(example: Example) -> None:
    rec = example_to_record(example, size=None)
    assert rec.steps == 3  # num_grasp_steps 4, image 0 dropped (no pose recorded for it)
    assert rec.episode_id == "google/a.tfrecord/7" and rec.attempt == 7
    # I_0 is the clear view; I_t is grasp/t/image/encoded, t = 1..3.
    for t, n in enumerate([-1, 1, 2, 3]):
        centre = rec.images[t][100:400, 200:500].reshape(-1, 3).mean(axis=0)
        np.testing.assert_allclose(centre, colour(n), atol=3)
    assert rec.images[1].shape == (H, W, 3)
    # poses[t-1] = pose at I_t = reached pose t-1, t = 1..3 (the last image's included).
    np.testing.assert_allclose(rec.poses[:, :3], REACHED_XYZ[:3])
    np.testing.assert_allclose(rec.poses[:, 3], [0.1, 0.3, -0.2], atol=1e-12)
    # the gripper closed at reached pose 3, where no image was taken.
    assert rec.closing_pose is not None
    np.testing.assert_allclose(rec.closing_pose, [*REACHED_XYZ[3], 3.0], atol=1e-12)
    np.testing.assert_array_equal(rec.final_pose, rec.closing_pose)
    # the command after I_t: commanded pose of step t (the last one moves to p_T).
    np.testing.assert_allclose(rec.commanded[:, :3], np.array(REACHED_XYZ[1:]) + 0.01, atol=1e-6)


def test_depth_decodes_24_bit_rule_exactly(example: Example) -> None:
    rec = example_to_record(example, size=None)
    for t in (1, 2, 3):
        expected = (depth_units(t) / 256_000.0).astype(np.float32)
        np.testing.assert_array_equal(rec.depths[t], expected)
    assert rec.depths[0].shape == (H, W) and not rec.depths[0].any()  # no clear-view depth
    assert rec.extra["depth0_missing"] is True


def test_centre_crop_and_resize(example: Example) -> None:
    rec = example_to_record(example, size=64)
    assert all(im.shape == (64, 64, 3) for im in rec.images)
    assert all(d.shape == (64, 64) for d in rec.depths)
    # the white 64-pixel band on the left of the 640-wide frame is cropped away
    assert rec.images[1][:, :4].mean() < 200
    # nearest-neighbour depth: pixel (i, j) of the 64x64 crop is source pixel
    # row (i + 0.5) * 8, column 64 + (j + 0.5) * 8
    src = depth_units(1)[4::8, 64 + 4 : 64 + 512 : 8] / 256_000.0
    np.testing.assert_array_equal(rec.depths[1], src.astype(np.float32))


def test_labels_calibration_and_metadata() -> None:
    for success, label in ((0.0, 0), (0.49, 0), (0.5, 1), (1.0, 1)):
        ex = Example(example_bytes(attempt_features(success)), "f", 0)
        assert example_to_record(ex, size=16).label == label
    rec = example_to_record(Example(example_bytes(attempt_features()), "f", 0), size=16)
    assert rec.gripper_opening == pytest.approx(0.35)
    intrinsics = np.asarray(rec.extra["intrinsics"], float)
    np.testing.assert_allclose(intrinsics, INTRINSICS)  # un-transposed
    np.testing.assert_allclose(np.asarray(rec.extra["camera_T_base"], float), CAMERA_T_BASE)
    assert rec.extra["robot_name"] == "kuka_3"
    other = Example(example_bytes(attempt_features()), "g", 5)
    assert example_to_record(other, size=16).robot_id == rec.robot_id  # stable per name


def test_missing_key_names_file_index_and_key() -> None:
    key = "grasp/2/reached_pose/transforms/base_T_endeffector/vec_quat_7"
    ex = Example(example_bytes(attempt_features(drop=(key,))), "f.tfrecord", 4)
    with pytest.raises(MissingFeatureError, match=f"f.tfrecord: record 4: '{key}'"):
        example_to_record(ex, size=16)


# ---------------------------------------------------------------- features CSV


def test_features_csv(tmp_path: Path) -> None:
    p = tmp_path / "features_052.csv"
    p.write_text(
        "5\n1234\nnum_grasp_steps\nrobot/name\ngrasp/image/encoded\ngrasp_success\ngripper/status\n"
    )
    fl = read_features_csv(p)
    assert (fl.count, fl.attempts, len(fl.keys)) == (5, 1234, 5)
    assert fl.missing() == []


def test_features_csv_that_omits_grasp_success(tmp_path: Path) -> None:
    p = tmp_path / "features_057.csv"
    p.write_text("3\n99\nnum_grasp_steps\nrobot/name\ngrasp/image/encoded\n")
    assert read_features_csv(p).missing() == ["grasp_success", "gripper/status"]
    bad = tmp_path / "bad.csv"
    bad.write_text("three\n99\n")
    with pytest.raises(ValueError, match=r"bad\.csv: line 1: expected the feature count"):
        read_features_csv(bad)


# ---------------------------------------------------------------- whole import


def test_import_google_round_trip_through_shards(tmp_path: Path) -> None:
    from handeye.data.shards import read_records

    src = tmp_path / "grasping_dataset_052.tfrecord-00000-of-00001"
    write_tfrecord(src, [example_bytes(attempt_features(s)) for s in (1.0, 0.0, 1.0)])
    report = import_google([src], tmp_path / "out", size=32, progress=False)
    assert report.converted == 3 and report.skipped == []
    recs = list(read_records(tmp_path / "out"))
    assert [r.label for r in recs] == [1, 0, 1]
    assert [r.episode_id for r in recs] == [f"google/{src.name}/{i}" for i in range(3)]
    np.testing.assert_allclose(recs[0].poses[:, :3], REACHED_XYZ[:3])
    np.testing.assert_allclose(recs[0].final_pose[:3], REACHED_XYZ[3])
    np.testing.assert_allclose(recs[0].images[2].reshape(-1, 3).mean(0), colour(2), atol=3)
    expected = (depth_units(1)[8::16, 64 + 8 : 576 : 16] / 256_000.0).astype(np.float32)
    np.testing.assert_allclose(recs[0].depths[1], expected, atol=0.6e-4)  # shards: 0.1 mm


def test_imported_attempt_trains_on_the_exact_motion_of_every_image(tmp_path: Path) -> None:
    from handeye.data.dataset import GraspSamples

    src = tmp_path / "grasping_dataset_052.tfrecord-00000-of-00001"
    write_tfrecord(src, [example_bytes(attempt_features())])
    import_google([src], tmp_path / "out", size=16, progress=False)
    ds = GraspSamples(tmp_path / "out")
    assert len(ds) == 3  # images 1..3
    for t in (1, 2, 3):
        sample = ds[t - 1]
        np.testing.assert_allclose(sample.it.float().mean(dim=(1, 2)), colour(t), atol=3)
        np.testing.assert_allclose(sample.v.numpy(), EXACT_V[t - 1], atol=1e-6)
        assert float(sample.label) == 1.0


def test_import_google_skip_mode_reports_bad_crc_and_missing_key(tmp_path: Path) -> None:
    src = tmp_path / "grasping_dataset_057.tfrecord-00000-of-00001"
    missing = "grasp/1/image/encoded"
    payloads = [
        example_bytes(attempt_features()),
        example_bytes(attempt_features()),
        example_bytes(attempt_features(drop=(missing,))),
        example_bytes(attempt_features()),
    ]
    offsets = write_tfrecord(src, payloads)
    blob = bytearray(src.read_bytes())
    blob[offsets[1] + 40] ^= 0xFF
    src.write_bytes(bytes(blob))

    with pytest.raises(TFRecordError, match="record 1"):
        import_google([src], tmp_path / "strict", size=16, progress=False)

    with pytest.warns(UserWarning):
        report = import_google(
            [tmp_path], tmp_path / "out", size=16, on_error="skip", progress=False
        )
    assert report.converted == 2
    assert [(s.file, s.index) for s in report.skipped] == [(str(src), 1), (str(src), 2)]
    assert "CRC" in report.skipped[0].reason and missing in report.skipped[1].reason
    assert f"{src}:2:" in report.summary()


def test_cli_import_google(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from handeye.cli import main
    from handeye.data.shards import read_records

    src = tmp_path / "grasping_dataset_052.tfrecord-00000-of-00001"
    write_tfrecord(src, [example_bytes(attempt_features()), b"not an example"])
    argv = ["data", "import-google", str(src), "--size", "16", "--out"]
    assert main([*argv, str(tmp_path / "strict")]) == 2  # a bad record fails the command
    assert "record 1: not a tf" in capsys.readouterr().err
    with pytest.warns(UserWarning):
        assert main([*argv, str(tmp_path / "out"), "--skip-bad"]) == 0
    out = capsys.readouterr().out
    assert "converted 1 attempts" in out and f"{src}:1:" in out
    assert [r.images[0].shape for r in read_records(tmp_path / "out")] == [(16, 16, 3)]
