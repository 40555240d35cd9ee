"""The hand-engineered baseline on depth images ray-cast analytically through a pinhole."""

from __future__ import annotations

import numpy as np
import pytest
from fakes import look_down_calibration

from handeye.baselines.handeng import (
    DepthSensorConfig,
    HandEngConfig,
    min_area_rectangle,
    plan_grasp,
    sensed_depth,
)
from handeye.geometry import Workspace, unproject, wrap_angle
from handeye.robot import Calibration

WS = Workspace(low=(0.3, -0.2, 0.0), high=(0.7, 0.2, 0.3))
TABLE = 0.0
CAM = look_down_calibration(width=240, height=180, eye=(0.5, -0.5, 0.7), target=(0.5, 0.0, 0.0))

Box = tuple[float, float, float, float, float, float]  # cx, cy, yaw, length, width, height


def render_depth(cal: Calibration, boxes: list[Box], table: float = TABLE) -> np.ndarray:
    """Depth (H, W) along the optical axis of boxes standing on the plane z = ``table``."""
    k, r, t = cal.intrinsics, cal.view[:3, :3], cal.view[:3, 3]
    u, v = np.meshgrid(np.arange(cal.width) + 0.5, np.arange(cal.height) + 0.5)
    d_cam = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], -1)
    d = d_cam.reshape(-1, 3) @ r  # robot-frame ray directions; camera z component is 1
    o = -r.T @ t  # camera centre
    depth = (table - o[2]) / d[:, 2]  # the ray parameter is the depth along the optical axis
    for cx, cy, yaw, length, width, height in boxes:
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> box
        ob = rot @ (o - [cx, cy, table])
        db = d @ rot.T
        half = np.array([length / 2, width / 2, height])
        lo, hi = np.array([-length / 2, -width / 2, 0.0]), half
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - ob) / db, (hi - ob) / db
        near = np.nanmax(np.minimum(t1, t2), axis=1)
        far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (near <= far) & (near > 0)
        depth = np.where(hit & (near < depth), near, depth)
    return depth.reshape(cal.height, cal.width).astype(np.float32)


def axis_error(a: float, b: float) -> float:
    """Angle between two undirected axes (radians)."""
    return abs(float(wrap_angle(2 * (a - b)))) / 2


def test_renderer_agrees_with_unproject() -> None:
    pts = unproject(render_depth(CAM, []), CAM.view, CAM.intrinsics)
    np.testing.assert_allclose(pts[:, 2], TABLE, atol=1e-6)


@pytest.mark.parametrize("yaw", [0.0, np.radians(30), np.radians(-70)])
def test_one_box_centre_and_long_axis(yaw: float) -> None:
    centre = np.array([0.52, 0.03])
    depth = render_depth(CAM, [(*centre, yaw, 0.12, 0.05, 0.04)])
    grasp = plan_grasp(depth, CAM, WS, TABLE)
    assert grasp is not None and len(grasp.objects) == 1
    obj = grasp.target
    assert np.linalg.norm(obj.centre - centre) < 0.01
    assert axis_error(obj.long_axis, yaw) < np.radians(10)
    assert obj.length == pytest.approx(0.12, abs=0.015)
    assert obj.width == pytest.approx(0.05, abs=0.015)
    assert obj.top == pytest.approx(0.04, abs=0.005)
    # fingers close across the short side: with yaw_offset 0 the grasp yaw is the short axis
    np.testing.assert_allclose(grasp.pose[:2], obj.centre)
    assert axis_error(grasp.pose[3], yaw + np.pi / 2) < np.radians(10)
    assert grasp.pose[2] == pytest.approx(0.02, abs=0.006)  # finger_depth below the top


def test_yaw_offset_shifts_the_grasp_yaw() -> None:
    depth = render_depth(CAM, [(0.5, 0.0, 0.0, 0.12, 0.05, 0.04)])
    grasp = plan_grasp(depth, CAM, WS, TABLE, HandEngConfig(yaw_offset=np.pi / 2))
    assert grasp is not None and axis_error(grasp.pose[3], 0.0) < np.radians(10)


def test_empty_bin_gives_none() -> None:
    assert plan_grasp(render_depth(CAM, []), CAM, WS, TABLE) is None


def test_two_separated_boxes_give_two_objects_and_the_highest_is_chosen() -> None:
    boxes = [(0.42, -0.08, 0.3, 0.1, 0.04, 0.03), (0.6, 0.08, -0.5, 0.08, 0.05, 0.06)]
    grasp = plan_grasp(render_depth(CAM, boxes), CAM, WS, TABLE)
    assert grasp is not None and len(grasp.objects) == 2
    assert np.linalg.norm(grasp.target.centre - [0.6, 0.08]) < 0.01


def test_touching_boxes_of_different_heights_split_top_to_bottom() -> None:
    # the short box stands in front of the tall one (the camera looks along +y)
    boxes = [(0.5, 0.02, 0.0, 0.1, 0.04, 0.08), (0.5, -0.02, 0.0, 0.1, 0.04, 0.02)]
    grasp = plan_grasp(render_depth(CAM, boxes), CAM, WS, TABLE)
    assert grasp is not None and len(grasp.objects) == 2
    assert np.linalg.norm(grasp.target.centre - [0.5, 0.02]) < 0.01
    assert grasp.target.top == pytest.approx(0.08, abs=0.005)


def test_too_wide_objects_are_not_graspable() -> None:
    depth = render_depth(CAM, [(0.5, 0.0, 0.0, 0.15, 0.12, 0.04)])
    assert plan_grasp(depth, CAM, WS, TABLE) is None


def test_min_area_rectangle_of_a_rotated_rectangle() -> None:
    rng = np.random.default_rng(0)
    local = rng.uniform([-0.05, -0.02], [0.05, 0.02], size=(500, 2))
    a = np.radians(25)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    centre, axis, length, width = min_area_rectangle(local @ rot.T + [0.4, 0.1])
    np.testing.assert_allclose(centre, [0.4, 0.1], atol=2e-3)
    assert axis_error(axis, a) < np.radians(2)
    assert length == pytest.approx(0.1, abs=4e-3) and width == pytest.approx(0.04, abs=4e-3)


def test_depth_shape_must_match_the_calibration() -> None:
    with pytest.raises(ValueError, match="expected shape"):
        plan_grasp(np.ones((10, 10), np.float32), CAM, WS, TABLE)


def test_the_depth_sensor_adds_noise_growing_with_distance_and_loses_edges() -> None:
    """A flat plane 1 m and 2 m away: the noise's deviation is the model's there, and about
    ``loss_at_1m`` times z^2 of the pixels read nothing; a step of 5 cm loses about half
    the pixels beside it."""
    cfg, rng = DepthSensorConfig(), np.random.default_rng(0)
    for z in (1.0, 2.0):
        read = sensed_depth(np.full((200, 200), z, np.float32), cfg, rng)
        lost = np.isnan(read)
        assert read.dtype == np.float32 and lost.mean() == pytest.approx(0.02 * z**2, abs=0.005)
        sigma = cfg.noise_a + cfg.noise_b * (z - cfg.noise_z0) ** 2
        assert np.nanstd(read) == pytest.approx(sigma, rel=0.05)
        assert np.nanmean(read) == pytest.approx(z, abs=1e-3)
    step = np.full((200, 200), 1.0, np.float32)
    step[:, 100:] = 0.95
    lost = np.isnan(sensed_depth(step, cfg, rng))
    assert lost[:, 99:101].mean() == pytest.approx(0.5 + 0.02 * 0.5, abs=0.06)
    assert lost[:, :90].mean() == pytest.approx(0.02, abs=0.005)


def test_the_planner_still_finds_a_box_through_the_depth_sensor() -> None:
    centre = np.array([0.52, 0.03])
    exact = render_depth(CAM, [(*centre, 0.4, 0.12, 0.05, 0.04)])
    read = sensed_depth(exact, DepthSensorConfig(), np.random.default_rng(1))
    assert np.isnan(read).any()
    grasp = plan_grasp(read, CAM, WS, TABLE)
    assert grasp is not None and np.linalg.norm(grasp.target.centre - centre) < 0.015
