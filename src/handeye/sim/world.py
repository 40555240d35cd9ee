"""The cell's scene: the ground, the table, the sloped bin fitted by ray casts, and the
objects dropped into it, kept in it and put to sleep when they rest.

:func:`load_scene` and :func:`measure_bin` build the world a cell's arm stands in;
:func:`box_bin_collision` replaces the tray's mesh collision by boxes; :class:`World` is
the objects in the bin, :class:`ObjectLibrary` the object set they are drawn from.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
from numpy.typing import ArrayLike, NDArray
from pybullet_utils.bullet_client import BulletClient

from handeye.geometry import FloatArray, Workspace
from handeye.sim.config import CellConfig, ObjectsConfig
from handeye.sim.objects import object_name, object_set
from handeye.sim.physics import Physics, SimulationError
from handeye.sim.variation import RobotVariation

TABLE_POS = (0.60, 0.0, -0.89)
BIN_POS = (0.74, 0.075, -0.26)

# heights above the bin floor (m)
GRASP_HEIGHT = 0.008  # the workspace's lowest gripper point: the table height
HELD_HEIGHT = 0.05  # an object touching the gripper and this high is held
FLOOR_RAY_HEIGHT = 0.01  # ray casts that find the floor's edges
REACH_RAY_HEIGHT = 0.04  # ... and how far the gripper may work over the lower slopes
SLOPE_RAY_HEIGHT = 0.1  # ... and, with the floor's, each wall's slope
SLOPE_RAY_SPAN = 0.09  # SLOPE_RAY_HEIGHT - FLOOR_RAY_HEIGHT
BOX_HALF_THICKNESS = 0.03  # of the boxes that stand in for the tray's mesh
# objects: where they are dropped (first height, spacing per object, return height)
DROP_HEIGHT, DROP_SPACING, RETURN_HEIGHT = 0.12, 0.06, 0.15
DROP_MARGIN, DROP_MIN_HALF = 0.08, 0.02  # drop points this far inside the floor's edge
IN_BIN_SLACK = 0.02  # an object this far past the floor's edge is still in the bin
CCD_RADIUS = 0.004  # continuous collision: fast drops do not tunnel
# physics steps per check, and the speeds that count as stopped
WAIT_CHUNK, SETTLE_CHUNK = 6, 24
REST_LINEAR, REST_ANGULAR = 5e-3, 5e-2  # m/s, rad/s: the bin at rest
SETTLE_MIN_STEPS, SETTLE_MAX_STEPS, SETTLED_SPEED = 96, 480, 0.02

Quaternion = tuple[float, float, float, float]


@dataclass(frozen=True)
class Tray:
    """The tray as loaded: its body, where it was placed, and its orientation."""

    body: int
    position: tuple[float, float, float]
    orientation: Quaternion


@dataclass(frozen=True)
class Scene:
    """What :func:`load_scene` loaded: the tray, and the bodies of the scene, none of
    which moves (the tray, the table, the ground)."""

    tray: Tray
    bodies: tuple[int, ...]


@dataclass(frozen=True)
class ObjectInfo:
    """A loaded object's fixed properties (the same object every time it is loaded)."""

    name: str
    path: Path
    scale: float
    mass: float
    friction: float


class ObjectLibrary:
    """The object set a cell draws from, and each object's properties, measured once (the
    cache outlives the cell's rebuilds)."""

    def __init__(self, config: ObjectsConfig) -> None:
        self.config = config
        self.paths = object_set(config.set)
        self._info: dict[Path, ObjectInfo] = {}

    def sample(self, rng: np.random.Generator, n: int | None = None) -> list[str]:
        """Draw ``n`` distinct objects (default: objects.per_bin) from the object set."""
        k = self.config.per_bin if n is None else n
        idx = rng.choice(len(self.paths), size=min(k, len(self.paths)), replace=False)
        return [object_name(self.paths[int(i)]) for i in idx]

    def by_name(self) -> dict[str, Path]:
        return {object_name(path): path for path in self.paths}

    def info(self, client: BulletClient, path: Path) -> ObjectInfo:
        """Scale, mass and friction of an object, drawn once from its name (stable)."""
        if path in self._info:
            return self._info[path]
        cfg = self.config
        name = object_name(path)
        rng = np.random.default_rng(zlib.crc32(name.encode()))
        body = client.loadURDF(str(path))
        lo, hi = (np.array(a) for a in client.getAABB(body))
        client.removeBody(body)
        size = np.maximum(hi - lo, 1e-4)
        scale = rng.uniform(*cfg.longest_axis) / float(size.max())
        volume = float(np.prod(size * scale)) * cfg.fill_fraction
        mass = float(np.clip(volume * rng.uniform(*cfg.density), *cfg.mass_limits))
        info = ObjectInfo(name, path, scale, mass, float(rng.uniform(*cfg.lateral_friction)))
        self._info[path] = info
        return info


def load_scene(client: BulletClient, config: CellConfig, variation: RobotVariation) -> Scene:
    """Reset ``client``'s world and load the tray (placed by the robot's variation), the
    table and the ground."""
    c, ctl = client, config.control
    c.resetSimulation()
    c.setAdditionalSearchPath(pybullet_data.getDataPath())
    c.setGravity(0, 0, -9.81)
    c.setPhysicsEngineParameter(
        fixedTimeStep=ctl.time_step,
        numSolverIterations=ctl.solver_iterations,
        enableConeFriction=int(ctl.cone_friction),
    )
    v = variation
    pos = (BIN_POS[0] + v.bin_offset_xy[0], BIN_POS[1] + v.bin_offset_xy[1], BIN_POS[2])
    orn = p.getQuaternionFromEuler((0, 0, math.pi + math.radians(v.bin_yaw_deg)))
    tray = Tray(int(c.loadURDF("tray/tray.urdf", pos, orn, useFixedBase=True)), pos, orn)
    # TinyRenderer draws the bodies in the order they were loaded and shades a fragment
    # only if it passes the depth test: the nearest first leaves the most unshaded
    table = c.loadURDF("table/table.urdf", TABLE_POS)
    ground = c.loadURDF("plane.urdf", (0, 0, TABLE_POS[2]))
    return Scene(tray, (tray.body, int(table), int(ground)))


@dataclass(frozen=True)
class BinGeometry:
    """The bin as ray casts found it: its body, floor height, floor centre (2,) and half
    extents (2,) along the world axes, and the gripper's workspace above it."""

    body: int
    floor: float
    center: NDArray[np.float64]
    half: NDArray[np.float64]
    workspace: Workspace


def measure_bin(client: BulletClient, tray: Tray, config: CellConfig) -> BinGeometry:
    """Find the bin floor, its centre and its inner extents by ray casts (any tray mesh)."""
    c = client
    origin = np.array(tray.position[:2])
    ox, oy = origin
    hit = c.rayTest((ox, oy, 0.5), (ox, oy, -1.0))[0]
    if hit[0] != tray.body:
        raise SimulationError("could not find the bin floor below the bin's origin")
    floor = float(hit[3][2])

    def walls(centre: NDArray[np.float64], height: float) -> NDArray[np.float64]:
        """Distances to the walls in +x, -x, +y, -y at ``height`` above the floor."""
        z = floor + height
        out = []
        for d in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            end = (centre[0] + d[0], centre[1] + d[1], z)
            out.append(c.rayTest((centre[0], centre[1], z), end)[0][2])
        return np.array(out)

    w = walls(origin, FLOOR_RAY_HEIGHT)
    center = origin + np.array([w[0] - w[1], w[2] - w[3]]) / 2
    floor_walls = walls(center, FLOOR_RAY_HEIGHT)
    half_floor = np.array(
        [min(floor_walls[0], floor_walls[1]), min(floor_walls[2], floor_walls[3])]
    )
    reach = walls(center, REACH_RAY_HEIGHT)
    half = np.array([min(reach[0], reach[1]), min(reach[2], reach[3])]) - config.workspace_margin
    cx, cy = center
    grasp_z = floor + GRASP_HEIGHT
    workspace = Workspace(
        low=(cx - half[0], cy - half[1], grasp_z),
        high=(cx + half[0], cy + half[1], grasp_z + config.workspace_height),
    )
    return BinGeometry(tray.body, floor, center, half_floor, workspace)


def box_bin_collision(client: BulletClient, bin: BinGeometry, orientation: Quaternion) -> int:
    """Replace the tray's triangle-mesh collision by boxes fitted to it by ray casts
    (a floor and four sloped walls); the mesh stays as the visual. Box contacts are
    convex; a concave mesh's are per thin triangle. Returns the boxes' body."""
    c, t = client, BOX_HALF_THICKNESS
    yaw = p.getEulerFromQuaternion(orientation)[2]
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    top = c.getAABB(bin.body)[1][2] - bin.floor

    def distance(d: NDArray[np.float64], height: float) -> float:
        z = bin.floor + height
        start = (*bin.center, z)
        end = (*(bin.center + rot @ d), z)
        return float(c.rayTest(start, end)[0][2])

    # the floor's half extents along the bin's own axes, then one box per wall
    half = [max(distance(d, FLOOR_RAY_HEIGHT), distance(-d, FLOOR_RAY_HEIGHT)) for d in np.eye(2)]
    boxes: list[tuple[list[float], list[float], tuple[float, ...]]] = [
        ([half[0] + t, half[1] + t, t], [0.0, 0.0, -t], (0, 0, 0, 1))
    ]
    for axis in (0, 1):
        for sign in (1.0, -1.0):
            d = sign * np.eye(2)[axis]
            low, high = distance(d, FLOOR_RAY_HEIGHT), distance(d, SLOPE_RAY_HEIGHT)
            slope = (high - low) / SLOPE_RAY_SPAN  # outwards per unit height
            tilt = math.atan(slope)
            span = half[1 - axis] + slope * top + t
            normal = np.array([math.cos(tilt), -math.sin(tilt)])  # outwards, in (d, z)
            mid = np.array([low - FLOOR_RAY_HEIGHT * slope + slope * top / 2, top / 2]) + t * normal
            centre = [0.0, 0.0, float(mid[1])]
            centre[axis] = sign * float(mid[0])
            length = top / math.cos(tilt) / 2
            extents = [t, span, length] if axis == 0 else [span, t, length]
            euler = (0.0, sign * tilt, 0.0) if axis == 0 else (-sign * tilt, 0.0, 0.0)
            boxes.append((extents, centre, p.getQuaternionFromEuler(euler)))
    shape = c.createCollisionShapeArray(
        [p.GEOM_BOX] * len(boxes),
        halfExtents=[b[0] for b in boxes],
        collisionFramePositions=[b[1] for b in boxes],
        collisionFrameOrientations=[b[2] for b in boxes],
    )
    base = (*bin.center, bin.floor)
    body = c.createMultiBody(0, shape, -1, base, p.getQuaternionFromEuler((0, 0, yaw)))
    c.setCollisionFilterGroupMask(bin.body, -1, 0, 0)
    # a body without visual shapes is drawn from its collision shapes: keep the boxes
    # out of the images, which show the tray's own mesh
    c.changeVisualShape(body, -1, rgbaColor=(1.0, 1.0, 1.0, 0.0))
    return int(body)


def random_orientation(rng: np.random.Generator) -> Quaternion:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


class World:
    """The objects in one cell's bin (name -> body): dropping them in, letting them
    settle, putting them back when they escape, and putting them to sleep at rest.

    ``gripper``: the arm's body, whose contacts hold objects and keep them awake."""

    def __init__(
        self,
        physics: Physics,
        config: CellConfig,
        bin: BinGeometry,
        library: ObjectLibrary,
        gripper: int,
    ) -> None:
        self._physics = physics
        self._client = physics.client
        self.config = config
        self.bin = bin
        self.library = library
        self.gripper = gripper
        self.objects: dict[str, int] = {}  # name -> body id

    def names(self) -> list[str]:
        return sorted(self.objects)

    def body(self, name: str) -> int:
        """An object's body (simulation-side tools and tests only)."""
        return self.objects[name]

    def touches(self, body: int) -> bool:
        """Whether the arm (the gripper, in practice) is in contact with ``body``."""
        return bool(self._client.getContactPoints(self.gripper, body))

    def held_object(self) -> str | None:
        """Ground truth: an object touching the gripper and clear of the bin floor."""
        c = self._client
        for name, body in self.objects.items():
            if c.getAABB(body)[0][2] > self.bin.floor + HELD_HEIGHT and self.touches(body):
                return name
        return None

    def fill(self, names: list[str], seed: int) -> None:
        """Empty the bin and drop ``names`` into it at random poses, then let them settle."""
        c = self._client
        for body in self.objects.values():
            c.removeBody(body)
        self.objects = {}
        rng = np.random.default_rng(seed)
        by_name = self.library.by_name()
        for i, name in enumerate(names):
            if name not in by_name:
                raise KeyError(f"fill: unknown object {name!r} (not in objects.set)")
            height = DROP_HEIGHT + DROP_SPACING * i
            self.objects[name] = self._drop(by_name[name], rng, height=height)
        self.settle()

    def remove(self, name: str) -> None:
        if name not in self.objects:
            raise KeyError(f"remove_object: {name!r} is not in the bin (have {self.names()})")
        self._client.removeBody(self.objects.pop(name))

    def return_escaped(self, names: list[str], rng: np.random.Generator) -> None:
        """Drop ``names`` back into the bin from above, at rest, then let them settle."""
        for name in names:
            body = self.objects[name]
            self._client.resetBasePositionAndOrientation(
                body, self._drop_point(rng, RETURN_HEIGHT), random_orientation(rng)
            )
            self._client.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0))
        self.settle()

    def _drop_point(self, rng: np.random.Generator, height: float) -> tuple[float, float, float]:
        half = np.maximum(self.bin.half - DROP_MARGIN, DROP_MIN_HALF)
        x, y = self.bin.center + rng.uniform(-half, half)
        return (float(x), float(y), self.bin.floor + height)

    def _drop(self, path: Path, rng: np.random.Generator, height: float) -> int:
        info = self.library.info(self._client, path)
        body = self._client.loadURDF(
            str(path),
            self._drop_point(rng, height),
            random_orientation(rng),
            globalScaling=info.scale,
        )
        self._client.changeDynamics(
            body,
            -1,
            mass=info.mass,
            lateralFriction=info.friction,
            spinningFriction=self.config.control.contact_spinning_friction,
            frictionAnchor=1,
            ccdSweptSphereRadius=CCD_RADIUS,
            activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING,  # resting objects cost nothing
        )
        return int(body)

    def settle(self, max_steps: int = SETTLE_MAX_STEPS) -> None:
        for i in range(0, max_steps, SETTLE_CHUNK):
            self._physics.step(SETTLE_CHUNK)
            if i >= SETTLE_MIN_STEPS and all(
                np.linalg.norm(self._client.getBaseVelocity(b)[0]) < SETTLED_SPEED
                for b in self.objects.values()
            ):
                break

    def wait(self, seconds: float) -> None:
        """Let the world run for ``seconds``; once nothing moves any more the rest of the
        wait would change nothing, so it is skipped, and the objects that the gripper does
        not touch are put to sleep (Bullet would, after 2 s below a looser threshold): a
        sleeping object costs less to simulate, and is woken by the next contact."""
        n = max(1, round(seconds / self.config.control.time_step))
        for _ in range(0, n, WAIT_CHUNK):
            self._physics.step(WAIT_CHUNK)
            if self.at_rest():
                for body in self.objects.values():
                    if not self.touches(body):
                        self._client.changeDynamics(
                            body, -1, activationState=p.ACTIVATION_STATE_SLEEP
                        )
                break

    def at_rest(self) -> bool:
        """Whether every object is still (below the speeds that count as stopped)."""
        c = self._client
        for body in self.objects.values():
            lin, ang = c.getBaseVelocity(body)
            if max(map(abs, lin)) > REST_LINEAR or max(map(abs, ang)) > REST_ANGULAR:
                return False
        return True

    def in_bin(self, name: str) -> bool:
        pos = np.array(self._client.getBasePositionAndOrientation(self.objects[name])[0])
        inside = np.all(np.abs(pos[:2] - self.bin.center) <= self.bin.half + IN_BIN_SLACK)
        return bool(inside and self.bin.floor - 0.05 < pos[2] < self.bin.floor + 1.0)

    def is_stable(self) -> bool:
        """No object's pose or speed is NaN and none flies faster than max_object_speed."""
        c, max_speed = self._client, self.config.control.max_object_speed
        for body in self.objects.values():
            pos = c.getBasePositionAndOrientation(body)[0]
            lin, ang = c.getBaseVelocity(body)
            values = np.array([*pos, *lin, *ang])
            if not np.all(np.isfinite(values)) or np.linalg.norm(lin) > max_speed:
                return False
        return True

    def position(self, name: str) -> FloatArray:
        """Ground truth position of an object (tests and visualisation only)."""
        return np.array(self._client.getBasePositionAndOrientation(self.objects[name])[0])

    def positions(self) -> dict[str, list[float]]:
        return {k: [round(float(x), 5) for x in self.position(k)] for k in self.objects}

    def push(self, name: str, velocity: ArrayLike) -> None:
        """Give an object a linear velocity (m/s, (3,))."""
        if name not in self.objects:
            raise KeyError(f"push_object: {name!r} is not in the bin (have {self.names()})")
        body = self.objects[name]
        self._client.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_WAKE_UP)
        self._client.resetBaseVelocity(body, [float(x) for x in np.asarray(velocity)], (0, 0, 0))
