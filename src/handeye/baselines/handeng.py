"""The hand-engineered grasping baseline's perception (paper App. C), as pure functions.

depth image + calibration -> point cloud (robot frame) -> crop to the workspace above the
table -> voxel map (occupancy grid) -> 3-D graph over occupied voxels (26-neighbourhood)
segmented into clusters -> each cluster split top to bottom into graspable objects ->
per object, the minimum-area rectangle of its x-y footprint -> a grasp centred on the
rectangle with the fingers along its longer edges (closing across the short side).

Segmentation: on a graph whose edges join touching voxels, graph-based segmentation with
uniform edge weights reduces to connected components, so we label the 26-connected
components of the occupancy grid with ``scipy.ndimage.label``: of scikit-image's
``measure.label`` and networkx (building the graph, then ``connected_components``), which
find the same components, it was the fastest (docs/notes/speed-history.md, "Moved from
docstrings").

Top-to-bottom split: within a cluster, each x-y column keeps its highest occupied voxel
(a height map); neighbouring columns (8-neighbourhood) belong to the same object when their
heights differ by at most ``height_step``. An object on top of, or leaning against,
another therefore separates from it. Objects whose footprint's short side exceeds the
gripper's maximum opening are not graspable and are dropped.

Yaw convention: ``yaw_offset`` is the gripper yaw at which the fingers close along the
robot's x axis; at gripper yaw ``t`` they close along the direction ``t - yaw_offset``.
The grasp yaw makes that direction the rectangle's short axis, reduced to [-pi/2, pi/2)
(a parallel gripper is symmetric under a half turn).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import Field
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull

from handeye.config import Config
from handeye.geometry import FloatArray, Workspace, unproject, wrap_angle
from handeye.robot import Calibration

IntArray = NDArray[np.int64]


class DepthSensorConfig(Config):
    """The errors of a structured-light depth camera such as the Kinect, for the planner's
    depth as a named condition beside the simulator's exact one (:func:`sensed_depth`):
    axial noise whose deviation grows with distance, ``noise_a + noise_b (z - noise_z0)^2``
    (Nguyen, Izadi and Lovell 2012, the Kinect at 0.5-3 m: 1.9 mm at 1 m, where the cell's
    camera stands); readings lost where the depth jumps between neighbouring pixels (an
    object's edge, in the projector's shadow) and at random, more often far away."""

    noise_a: float = Field(default=0.0012, ge=0.0)
    noise_b: float = Field(default=0.0019, ge=0.0)
    noise_z0: float = 0.4
    #: neighbouring pixels this far apart in depth (metres) make an edge...
    edge_jump: float = Field(default=0.02, gt=0.0)
    #: ...where a pixel reads nothing with this chance
    edge_loss: float = Field(default=0.5, ge=0.0, le=1.0)
    #: the chance that any pixel reads nothing at 1 m; it grows as the distance squared
    loss_at_1m: float = Field(default=0.02, ge=0.0, le=1.0)


def sensed_depth(
    depth: NDArray[np.floating], config: DepthSensorConfig, rng: np.random.Generator
) -> NDArray[np.float32]:
    """An exact depth image ``(H, W)`` (metres) as the sensor of ``config`` reads it: noisy,
    with NaN where it reads nothing (the planner drops those points)."""
    z = np.asarray(depth, dtype=np.float64)
    sigma = config.noise_a + config.noise_b * (z - config.noise_z0) ** 2
    out = z + sigma * rng.standard_normal(z.shape)
    jump = np.zeros(z.shape, dtype=bool)
    dx, dy = (
        np.abs(np.diff(z, axis=1)) > config.edge_jump,
        np.abs(np.diff(z, axis=0)) > config.edge_jump,
    )
    jump[:, 1:] |= dx
    jump[:, :-1] |= dx
    jump[1:] |= dy
    jump[:-1] |= dy
    lost = (jump & (rng.random(z.shape) < config.edge_loss)) | (
        rng.random(z.shape) < np.clip(config.loss_at_1m * z**2, 0.0, 1.0)
    )
    out[lost] = np.nan
    return out.astype(np.float32)


class HandEngConfig(Config):
    """Settings of the hand-engineered baseline (metres and radians)."""

    voxel_size: float = Field(default=0.01, gt=0.0)
    """About the depth camera's point spacing on the bin, or coarser: finer voxels break an
    object's surface into rows of points that no longer touch, and one box into pieces."""
    min_height: float = Field(default=0.008, ge=0.0)
    """Points less than this above the table are the bin floor and are dropped."""
    max_height: float = Field(default=0.3, gt=0.0)
    crop_margin: float = Field(default=0.02, ge=0.0)
    """Points within this of the workspace's x-y edges are dropped: a workspace set at the
    bin floor's edges meets the sloped walls there (in the sim cell they rise 1-4 cm
    within its last 1.5 cm and were found as thin objects)."""
    min_object_voxels: int = Field(default=4, ge=1)
    height_step: float = Field(default=0.02, gt=0.0)
    """Adjacent columns whose top heights differ by more belong to different objects."""
    gripper_max_opening: float = Field(default=0.08, gt=0.0)
    finger_depth: float = Field(default=0.02, ge=0.0)
    """How far below an object's top the fingers close (never below the table)."""
    yaw_offset: float = 0.0
    """A physical constant of the gripper (0 for the simulated Kuka's): the yaw at which its
    fingers close along the robot's x axis; another arm's gripper sets its own."""
    sensor: DepthSensorConfig | None = None
    """The depth camera's errors (:func:`sensed_depth`); None: the simulator's exact depth."""


#: switches removed after their experiments were measured, each with the stored value whose
#: behaviour remains (:func:`handeye.config.drop_retired`)
RETIRED_KEYS: dict[str, Any] = {"choose": "highest"}


@dataclass(frozen=True)
class GraspObject:
    """A graspable object: footprint rectangle ``centre`` (2,) x, y; ``long_axis`` angle
    of its longer side from the robot's x axis in [-pi/2, pi/2); ``length`` >= ``width``;
    ``top``: its highest point's z; ``num_points``: how many cloud points it holds."""

    centre: FloatArray
    long_axis: float
    length: float
    width: float
    top: float
    num_points: int


@dataclass(frozen=True)
class HandEngGrasp:
    """The chosen grasp: ``pose`` (4,) x, y, z, yaw for the task-space controller."""

    pose: FloatArray
    target: GraspObject
    objects: list[GraspObject]


def scene_points(
    depth: NDArray[np.floating],
    calibration: Calibration,
    workspace: Workspace,
    table_height: float,
    config: HandEngConfig,
) -> FloatArray:
    """Depth ``(H, W)`` -> robot-frame points ``(P, 3)`` above the table inside the
    workspace's x-y extent."""
    if depth.shape != (calibration.height, calibration.width):
        raise ValueError(
            f"depth: expected shape ({calibration.height}, {calibration.width}) from the "
            f"calibration, got {depth.shape}"
        )
    pts = unproject(depth, calibration.view, calibration.intrinsics)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    m = config.crop_margin
    lo, hi = np.add(workspace.low, m), np.subtract(workspace.high, m)
    z = pts[:, 2] - table_height
    keep = (
        (pts[:, 0] >= lo[0])
        & (pts[:, 0] <= hi[0])
        & (pts[:, 1] >= lo[1])
        & (pts[:, 1] <= hi[1])
        & (z >= config.min_height)
        & (z <= config.max_height)
    )
    return pts[keep]


def voxelize(
    points: FloatArray, origin: FloatArray, voxel_size: float
) -> tuple[NDArray[np.bool_], IntArray]:
    """Points ``(P, 3)`` -> occupancy grid ``(X, Y, Z)`` with voxel 0 at ``origin`` (3,),
    and each point's voxel index ``(P, 3)``. Assumes points >= origin."""
    idx = np.floor((points - origin) / voxel_size).astype(np.int64)
    shape = tuple(int(s) for s in idx.max(axis=0) + 1) if len(idx) else (0, 0, 0)
    occ = np.zeros(shape, dtype=bool)
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return occ, idx


def segment(occupancy: NDArray[np.bool_]) -> tuple[NDArray[np.int32], int]:
    """26-connected components of the occupied voxels: labels ``(X, Y, Z)`` (0 = empty,
    1..n) and n."""
    labels, n = ndimage.label(occupancy, structure=np.ones((3, 3, 3), dtype=bool))
    return labels.astype(np.int32), int(n)


def split_top_to_bottom(cluster: NDArray[np.bool_], max_step: int) -> NDArray[np.int64]:
    """Split one cluster ``(X, Y, Z)`` by its height map: returns per-column object ids
    ``(X, Y)`` (-1 outside the cluster); adjacent columns join when their top voxels differ
    by at most ``max_step`` voxels. Ids are ordered from the highest object down."""
    occupied = cluster.any(axis=2)
    top = np.where(occupied, cluster.shape[2] - 1 - np.argmax(cluster[:, :, ::-1], axis=2), -1)
    node = np.full(occupied.shape, -1, dtype=np.int64)
    cols = np.argwhere(occupied)
    node[cols[:, 0], cols[:, 1]] = np.arange(len(cols))
    src_, dst_ = [], []
    nx, ny = occupied.shape
    col_top = top[cols[:, 0], cols[:, 1]]
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        ni, nj = cols[:, 0] + dx, cols[:, 1] + dy
        inside = np.nonzero((ni >= 0) & (ni < nx) & (nj >= 0) & (nj < ny))[0]
        dst = node[ni[inside], nj[inside]]
        ok = dst >= 0
        src, dst = inside[ok], dst[ok]
        ok = np.abs(col_top[src] - col_top[dst]) <= max_step
        src_.append(src[ok])
        dst_.append(dst[ok])
    r, c = np.concatenate(src_), np.concatenate(dst_)
    graph = coo_matrix((np.ones(len(r)), (r, c)), shape=(len(cols), len(cols)))
    n, comp = connected_components(graph, directed=False)
    heights = np.array([col_top[comp == k].max() for k in range(n)])
    rank = np.empty(n, dtype=np.int64)
    rank[np.argsort(-heights, kind="stable")] = np.arange(n)
    out = np.full(occupied.shape, -1, dtype=np.int64)
    out[cols[:, 0], cols[:, 1]] = rank[comp]
    return out


def min_area_rectangle(xy: FloatArray) -> tuple[FloatArray, float, float, float]:
    """Minimum-area rectangle of points ``(P, 2)`` by rotating calipers over the convex
    hull: centre (2,), long-side angle in [-pi/2, pi/2), length, width (length >= width).

    OpenCV's ``minAreaRect`` and shapely's ``minimum_rotated_rectangle`` do the same; a
    dependency for these lines over scipy's hull, which the planner has anyway, is not
    worth it (tests/test_handeng.py checks the rectangle)."""
    hull = xy[ConvexHull(xy, qhull_options="QJ").vertices]
    edges = np.diff(np.vstack([hull, hull[:1]]), axis=0)
    angles = np.unique(np.mod(np.arctan2(edges[:, 1], edges[:, 0]), np.pi / 2))
    best: tuple[float, float, FloatArray, float, float] | None = None
    for a in angles:
        c, s = np.cos(a), np.sin(a)
        rot = np.array([[c, s], [-s, c]])  # world -> rectangle frame
        local = hull @ rot.T
        lo, hi = local.min(axis=0), local.max(axis=0)
        area = float(np.prod(hi - lo))
        if best is None or area < best[0]:
            dx, dy = hi - lo
            best = (area, float(a), rot.T @ ((lo + hi) / 2), float(dx), float(dy))
    assert best is not None  # a hull has at least three edges
    _, a, centre, ex, ey = best
    long_axis = a if ex >= ey else a + np.pi / 2
    half_turn = float(wrap_angle(2 * long_axis)) / 2  # a side's direction is modulo pi
    return centre, half_turn, float(max(ex, ey)), float(min(ex, ey))


def find_objects(
    points: FloatArray, workspace: Workspace, table_height: float, config: HandEngConfig
) -> list[GraspObject]:
    """Graspable objects in a cropped cloud ``(P, 3)``, highest first within each cluster."""
    if len(points) == 0:
        return []
    origin = np.array([workspace.low[0], workspace.low[1], table_height])
    occ, idx = voxelize(points, origin, config.voxel_size)
    labels, n = segment(occ)
    point_label = labels[idx[:, 0], idx[:, 1], idx[:, 2]]
    max_step = int(np.floor(config.height_step / config.voxel_size))
    objects: list[GraspObject] = []
    for lab in range(1, n + 1):
        cluster = labels == lab
        if cluster.sum() < config.min_object_voxels:
            continue
        parts = split_top_to_bottom(cluster, max_step)
        mine = point_label == lab
        part_of_point = parts[idx[mine, 0], idx[mine, 1]]
        pts = points[mine]
        for k in range(int(parts.max()) + 1):
            obj = pts[part_of_point == k]
            voxels = np.unique(np.floor((obj - origin) / config.voxel_size), axis=0)
            if len(voxels) < config.min_object_voxels:
                continue
            centre, long_axis, length, width = min_area_rectangle(obj[:, :2])
            if width > config.gripper_max_opening:
                continue
            objects.append(
                GraspObject(centre, long_axis, length, width, float(obj[:, 2].max()), len(obj))
            )
    return objects


def graspable_objects(
    depth: NDArray[np.floating],
    calibration: Calibration,
    workspace: Workspace,
    table_height: float,
    config: HandEngConfig,
) -> list[GraspObject]:
    """Depth ``(H, W)`` metres -> the graspable objects it shows (:func:`find_objects` on
    :func:`scene_points`)."""
    points = scene_points(depth, calibration, workspace, table_height, config)
    return find_objects(points, workspace, table_height, config)


def grasp_pose(
    obj: GraspObject, workspace: Workspace, table_height: float, config: HandEngConfig
) -> FloatArray:
    """The grasp (4,) for ``obj``: centred, fingers along the long edges (closing across
    the short side), ``finger_depth`` below its top but not below the table."""
    yaw = float(wrap_angle(2 * (obj.long_axis + np.pi / 2 + config.yaw_offset))) / 2
    z = max(table_height, obj.top - config.finger_depth)
    pose = np.array([obj.centre[0], obj.centre[1], z, yaw])
    return workspace.clip(pose)


def plan_grasp(
    depth: NDArray[np.floating],
    calibration: Calibration,
    workspace: Workspace,
    table_height: float,
    config: HandEngConfig | None = None,
) -> HandEngGrasp | None:
    """The whole pipeline: depth ``(H, W)`` metres -> a grasp, or None if nothing graspable
    is seen (e.g. an empty bin). Picks the highest object (the top of a pile)."""
    cfg = config or HandEngConfig()
    objects = graspable_objects(depth, calibration, workspace, table_height, cfg)
    if not objects:
        return None
    target = max(objects, key=lambda o: o.top)
    return HandEngGrasp(grasp_pose(target, workspace, table_height, cfg), target, objects)
