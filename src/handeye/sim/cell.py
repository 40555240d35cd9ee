"""A simulated grasping cell: Kuka iiwa with its two-finger gripper, a sloped bin,
procedural objects and an over-the-shoulder camera, in its own PyBullet client.

:class:`SimCell` implements :class:`handeye.robot.Robot` and :class:`handeye.robot.Bin`.
The robot's base frame is the simulation's world frame. The gripper pose is the point
between the fingertips (x, y, z) and the yaw of the line the fingers close along.
"""

from __future__ import annotations

import contextlib
import math
import zlib
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
from numpy.typing import ArrayLike, NDArray
from pybullet_utils.bullet_client import BulletClient

from handeye.errors import HandeyeError
from handeye.geometry import FloatArray, Workspace, as_pose, wrap_angle
from handeye.robot import Calibration, Observation
from handeye.sim.config import CellConfig
from handeye.sim.objects import object_name, object_set
from handeye.sim.variation import RobotVariation, sample_variation

# Kuka iiwa with gripper (pybullet_data/kuka_iiwa/kuka_with_gripper2.sdf)
_ARM_JOINTS = tuple(range(8))  # 7 arm joints + the gripper's yaw joint
_GRIPPER_LINK = 7
_FINGERS = (8, 11)  # left, right finger joints: -a / +a opens by a
_TIPS = (10, 13)
_FINGER_LINKS = (8, 10, 11, 13)
_OPEN_ANGLE = 0.3
_HOME = (0.0, 0.41, 0.0, -1.59, 0.0, 1.14, 0.0, 0.0)
_ROBOT_BASE_Z = 0.0
_TABLE_POS = (0.60, 0.0, -0.89)
_BIN_POS = (0.74, 0.075, -0.26)

# heights above the bin floor (m)
_GRASP_HEIGHT = 0.008  # the workspace's lowest gripper point: the table height
_MIN_GOAL_HEIGHT = 0.004  # no move aims lower
_SAFE_HEIGHT = 0.18  # clear of the bin before travelling out of view
_HELD_HEIGHT = 0.05  # an object touching the gripper and this high is held
_FLOOR_RAY_HEIGHT = 0.01  # ray casts that find the floor's edges
_REACH_RAY_HEIGHT = 0.04  # ... and how far the gripper may work over the lower slopes
_SLOPE_RAY_HEIGHT = 0.1  # ... and, with the floor's, each wall's slope
_SLOPE_RAY_SPAN = 0.09  # _SLOPE_RAY_HEIGHT - _FLOOR_RAY_HEIGHT
_BOX_HALF_THICKNESS = 0.03  # of the boxes that stand in for the tray's mesh
# objects: where they are dropped (first height, spacing per object, return height)
_DROP_HEIGHT, _DROP_SPACING, _RETURN_HEIGHT = 0.12, 0.06, 0.15
_DROP_MARGIN, _DROP_MIN_HALF = 0.08, 0.02  # drop points this far inside the floor's edge
_IN_BIN_SLACK = 0.02  # an object this far past the floor's edge is still in the bin
_CCD_RADIUS = 0.004  # continuous collision: fast drops do not tunnel
# physics steps per check, and the speeds that count as stopped
_WAIT_CHUNK, _CLOSE_CHUNK, _ARM_CHUNK, _SETTLE_CHUNK = 6, 4, 3, 24
_REST_LINEAR, _REST_ANGULAR = 5e-3, 5e-2  # m/s, rad/s: the bin at rest
_FINGERS_STOPPED = 0.05  # rad/s
_SETTLE_MIN_STEPS, _SETTLE_MAX_STEPS, _SETTLED_SPEED = 96, 480, 0.02
# the arm: joint errors (rad) reached, steady, stopped (rad/s); the goal's tolerance (m)
_JOINTS_REACHED, _JOINTS_STEADY, _JOINTS_STOPPED = 2e-3, 1e-2, 1e-3
_GOAL_TOLERANCE, _IK_CORRECTIONS, _IK_RESIDUAL = 0.002, 3, 1e-5
_PARK_TOLERANCE = 0.02  # rad: the arm is in its park posture
# TinyRenderer's lighting besides the per-robot light (direction, colour, ambient)
_LIGHT_DIFFUSE, _LIGHT_SPECULAR = 0.6, 0.1


#: what a cell calls around each batch of physics steps (``("physics", n)``) and each
#: render (``("render", 1)``); the context manager it returns is entered for the call's
#: length. Benchmarks set :attr:`SimCell.probe` to time and count these calls.
Probe = Callable[[str, int], AbstractContextManager[object]]


def no_probe(phase: str, n: int) -> AbstractContextManager[object]:
    """The default :data:`Probe`: nothing measured."""
    return contextlib.nullcontext()


class SimulationError(RuntimeError, HandeyeError):
    """The simulation could not be brought back to a valid state."""


@dataclass(frozen=True)
class ObjectInfo:
    """A loaded object's fixed properties (the same object every time it is loaded)."""

    name: str
    path: Path
    scale: float
    mass: float
    friction: float


class SimCell:
    """One robot cell in a private PyBullet client (DIRECT mode, TinyRenderer images)."""

    def __init__(self, robot_id: int = 0, config: CellConfig | None = None) -> None:
        self.config = config or CellConfig()
        self._id = int(robot_id)
        self.variation: RobotVariation = sample_variation(self._id, self.config)
        self._catalogue = object_set(self.config.objects.set)
        self._info: dict[Path, ObjectInfo] = {}
        self._objects: dict[str, int] = {}  # name -> body id
        self._rng = np.random.default_rng([self.config.seed, self._id, 0xAC7])
        self._attempts = 0
        self._fill_seed = 0
        self.physics_steps = 0  # for benchmarks
        self.probe: Probe = no_probe  # for benchmarks: physics and render calls
        self._client = BulletClient(connection_mode=p.DIRECT)
        self._build_world()
        self.fill(self.sample_object_names(self._rng), seed=int(self._rng.integers(2**31)))

    # ------------------------------------------------------------------ world

    def _build_world(self) -> None:
        c, cfg = self._client, self.config
        c.resetSimulation()
        c.setAdditionalSearchPath(pybullet_data.getDataPath())
        c.setGravity(0, 0, -9.81)
        c.setPhysicsEngineParameter(
            fixedTimeStep=cfg.control.time_step,
            numSolverIterations=cfg.control.solver_iterations,
            enableConeFriction=int(cfg.control.cone_friction),
        )
        c.loadURDF("plane.urdf", (0, 0, _TABLE_POS[2]))
        c.loadURDF("table/table.urdf", _TABLE_POS)
        v = self.variation
        bin_pos = (_BIN_POS[0] + v.bin_offset_xy[0], _BIN_POS[1] + v.bin_offset_xy[1], _BIN_POS[2])
        bin_orn = p.getQuaternionFromEuler((0, 0, math.pi + math.radians(v.bin_yaw_deg)))
        self._bin = c.loadURDF("tray/tray.urdf", bin_pos, bin_orn, useFixedBase=True)
        self._bin_center = np.array(bin_pos[:2])
        self._arm = c.loadSDF("kuka_iiwa/kuka_with_gripper2.sdf")[0]
        c.resetBasePositionAndOrientation(self._arm, (0, 0, _ROBOT_BASE_Z), (0, 0, 0, 1))
        self._reset_arm()
        for link in _FINGER_LINKS:  # rubber pads: friction anchors keep a pinch from creeping
            c.changeDynamics(
                self._arm,
                link,
                lateralFriction=v.finger_friction,
                spinningFriction=cfg.control.contact_spinning_friction,
                frictionAnchor=1,
            )
        self._ik_limits = self._null_space()
        self._measure_gripper()
        self._measure_bin()
        cx, cy = self._bin_center
        self._park_pose = np.array([cx, cy, self._floor + cfg.out_of_view_height, 0.0])
        self._park = self._ik(self._park_pose, 4 * cfg.control.ik_iterations_goal)
        self._box_bin_collision(bin_orn)
        self._objects = {}
        self._arm_colors = [(d[1], d[7]) for d in c.getVisualShapeData(self._arm)]
        self._parked = False  # the arm is where move_out_of_view left it
        self._hide_parked_arm: bool | None = None  # decided on the first parked image
        self._last_image: tuple[object, NDArray[np.uint8], NDArray[np.float32]] | None = None

    def _reset_arm(self) -> None:
        c = self._client
        for j, q in zip(_ARM_JOINTS, _HOME, strict=True):
            c.resetJointState(self._arm, j, q)
        for j, sign in zip(_FINGERS, (-1, 1), strict=True):
            c.resetJointState(self._arm, j, sign * _OPEN_ANGLE)
        for j in _TIPS:
            c.resetJointState(self._arm, j, 0.0)
        self._arm_targets = np.array(_HOME)
        self._finger_target = _OPEN_ANGLE
        self._apply_motors()

    def _null_space(self) -> tuple[list[float], list[float], list[float], list[float]]:
        """Joint limits and rest poses for null-space IK: the wrist joint J6 stays near its
        rest angle (it has limits) and the unlimited gripper joint takes up the yaw."""
        c = self._client
        low, high, ranges, rest = [], [], [], []
        for j in range(c.getNumJoints(self._arm)):
            info = c.getJointInfo(self._arm, j)
            if info[2] == p.JOINT_FIXED:
                continue
            lo, hi = info[8], info[9]
            if hi <= lo:  # unlimited: the gripper joint may wind any number of turns
                lo, hi = -1e3, 1e3
            low.append(lo)
            high.append(hi)
            ranges.append(hi - lo)
            rest.append(_HOME[j] if j < len(_HOME) else 0.0)
        return low, high, ranges, rest

    def _measure_gripper(self) -> None:
        """The fingertip point in the gripper link's frame, and the closed-finger distance."""
        c = self._client
        self._set_fingers_kinematic(_OPEN_ANGLE)
        c.performCollisionDetection()  # AABBs follow joint resets only after this
        lows, centres = [], []
        for t in _TIPS:
            lo, hi = (np.array(a) for a in c.getAABB(self._arm, t))
            lows.append(lo[2])
            centres.append((lo + hi) / 2)
        tcp_world = np.array([*np.mean(centres, axis=0)[:2], min(lows)])
        pos, orn = c.getLinkState(self._arm, _GRIPPER_LINK, computeForwardKinematics=True)[4:6]
        rot = np.array(c.getMatrixFromQuaternion(orn)).reshape(3, 3)
        self._tcp_local = rot.T @ (tcp_world - np.array(pos))
        self._set_fingers_kinematic(0.0)
        self._closed_distance = self._tip_distance()
        self._set_fingers_kinematic(_OPEN_ANGLE)

    def _set_fingers_kinematic(self, angle: float) -> None:
        for j, sign in zip(_FINGERS, (-1, 1), strict=True):
            self._client.resetJointState(self._arm, j, sign * angle)

    def _tip_distance(self) -> float:
        c = self._client
        a, b = (
            np.array(c.getLinkState(self._arm, t, computeForwardKinematics=True)[4]) for t in _TIPS
        )
        return float(np.linalg.norm(a - b))

    def _measure_bin(self) -> None:
        """Find the bin floor, its centre and its inner extents by ray casts (any tray mesh)."""
        c = self._client
        ox, oy = self._bin_center
        hit = c.rayTest((ox, oy, 0.5), (ox, oy, -1.0))[0]
        if hit[0] != self._bin:
            raise SimulationError("could not find the bin floor below the bin's origin")
        self._floor = float(hit[3][2])

        def walls(centre: NDArray[np.float64], height: float) -> NDArray[np.float64]:
            """Distances to the walls in +x, -x, +y, -y at ``height`` above the floor."""
            z = self._floor + height
            out = []
            for d in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                end = (centre[0] + d[0], centre[1] + d[1], z)
                out.append(c.rayTest((centre[0], centre[1], z), end)[0][2])
            return np.array(out)

        w = walls(self._bin_center, _FLOOR_RAY_HEIGHT)
        self._bin_center = self._bin_center + np.array([w[0] - w[1], w[2] - w[3]]) / 2
        floor = walls(self._bin_center, _FLOOR_RAY_HEIGHT)
        self._bin_half = np.array([min(floor[0], floor[1]), min(floor[2], floor[3])])
        reach = walls(self._bin_center, _REACH_RAY_HEIGHT)
        margin = self.config.workspace_margin
        half = np.array([min(reach[0], reach[1]), min(reach[2], reach[3])]) - margin
        cx, cy = self._bin_center
        grasp_z = self._floor + _GRASP_HEIGHT
        self._workspace = Workspace(
            low=(cx - half[0], cy - half[1], grasp_z),
            high=(cx + half[0], cy + half[1], grasp_z + self.config.workspace_height),
        )

    def _box_bin_collision(self, orientation: tuple[float, ...]) -> None:
        """Replace the tray's triangle-mesh collision by boxes fitted to it by ray casts
        (a floor and four sloped walls); the mesh stays as the visual. Box contacts are
        convex; a concave mesh's are per thin triangle."""
        c, t = self._client, _BOX_HALF_THICKNESS
        yaw = p.getEulerFromQuaternion(orientation)[2]
        rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        top = c.getAABB(self._bin)[1][2] - self._floor

        def distance(d: NDArray[np.float64], height: float) -> float:
            z = self._floor + height
            start = (*self._bin_center, z)
            end = (*(self._bin_center + rot @ d), z)
            return float(c.rayTest(start, end)[0][2])

        # the floor's half extents along the bin's own axes, then one box per wall
        half = [
            max(distance(d, _FLOOR_RAY_HEIGHT), distance(-d, _FLOOR_RAY_HEIGHT)) for d in np.eye(2)
        ]
        boxes: list[tuple[list[float], list[float], tuple[float, ...]]] = [
            ([half[0] + t, half[1] + t, t], [0.0, 0.0, -t], (0, 0, 0, 1))
        ]
        for axis in (0, 1):
            for sign in (1.0, -1.0):
                d = sign * np.eye(2)[axis]
                low, high = distance(d, _FLOOR_RAY_HEIGHT), distance(d, _SLOPE_RAY_HEIGHT)
                slope = (high - low) / _SLOPE_RAY_SPAN  # outwards per unit height
                tilt = math.atan(slope)
                span = half[1 - axis] + slope * top + t
                normal = np.array([math.cos(tilt), -math.sin(tilt)])  # outwards, in (d, z)
                mid = (
                    np.array([low - _FLOOR_RAY_HEIGHT * slope + slope * top / 2, top / 2])
                    + t * normal
                )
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
        base = (*self._bin_center, self._floor)
        self._bin_boxes = c.createMultiBody(
            0, shape, -1, base, p.getQuaternionFromEuler((0, 0, yaw))
        )
        c.setCollisionFilterGroupMask(self._bin, -1, 0, 0)
        # a body without visual shapes is drawn from its collision shapes: keep the boxes
        # out of the images, which show the tray's own mesh
        c.changeVisualShape(self._bin_boxes, -1, rgbaColor=(1.0, 1.0, 1.0, 0.0))

    # ------------------------------------------------------------------ Robot protocol

    @property
    def robot_id(self) -> int:
        return self._id

    @property
    def workspace(self) -> Workspace:
        return self._workspace

    @property
    def table_height(self) -> float:
        return self._workspace.low[2]

    @property
    def client(self) -> BulletClient:
        """The cell's PyBullet client (simulation-side tools and tests only)."""
        return self._client

    def pose(self) -> FloatArray:
        pos, orn = self._client.getLinkState(
            self._arm, _GRIPPER_LINK, computeForwardKinematics=True
        )[4:6]
        rot = np.array(self._client.getMatrixFromQuaternion(orn)).reshape(3, 3)
        tcp = np.array(pos) + rot @ self._tcp_local
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        return np.array([tcp[0], tcp[1], tcp[2], yaw])

    def move_to(self, target: ArrayLike) -> FloatArray:
        goal = self._workspace.check(target, "move_to target")
        return self._drive(goal, noisy=True)

    def move_by(self, motion: ArrayLike) -> FloatArray:
        delta = as_pose(motion, "move_by motion")
        goal = self.pose() + delta
        goal[3] = wrap_angle(goal[3])
        return self.move_to(goal)

    def lift(self, height: float) -> FloatArray:
        goal = self.pose()
        goal[2] += float(height)
        return self._drive(goal, noisy=False, spacing=self._carry_spacing())

    def move_out_of_view(self) -> None:
        """Raise the gripper clear of the bin and take it above the bin, out of the
        camera's view, ending in the arm's park posture, a fixed joint configuration, as
        a real arm's "out of view" is: IK's redundancy lets the posture drift from move
        to move (and the gripper joint wind), and a drifted posture reaches worse. A
        gripper that holds something goes in task space instead, kept vertical, slowly;
        the next call resets the posture."""
        spacing = self._carry_spacing()
        carrying = spacing is not None
        if self._parked and (carrying or self._in_park_posture()):
            return
        here = self.pose()
        safe = self._floor + _SAFE_HEIGHT
        if here[2] < safe:
            self._drive(np.array([here[0], here[1], safe, here[3]]), noisy=False, spacing=spacing)
        if carrying:
            self._drive(self._park_pose, noisy=False, spacing=spacing)
        else:
            self._drive_joints(self._park, self._park_pose)
        self._parked = True

    def _carry_spacing(self) -> float | None:
        """The waypoint spacing for a move of the gripper as it is now: close waypoints
        (slow) when it is closed on an object, which must not slip out; the default when
        it is open or touches no object, so that it has nothing to drop. (A simulation
        shortcut: a real arm would not know, and would always go slowly; here the slow
        move would end the same.)"""
        if self._finger_target != 0.0 or not any(map(self._touches, self._objects.values())):
            return None
        return self.config.control.lift_spacing

    def _touches(self, body: int) -> bool:
        """Whether the arm (the gripper, in practice) is in contact with ``body``."""
        return bool(self._client.getContactPoints(self._arm, body))

    def _in_park_posture(self) -> bool:
        d = self._arm_joints() - self._park
        d[-1] = wrap_angle(d[-1])
        return bool(np.abs(d).max() < _PARK_TOLERANCE)

    def wait(self, seconds: float) -> None:
        """Let the world run for ``seconds``; once nothing moves any more the rest of the
        wait would change nothing, so it is skipped, and the objects that the gripper does
        not touch are put to sleep (Bullet would, after 2 s below a looser threshold): a
        sleeping object costs less to simulate, and is woken by the next contact."""
        n = max(1, round(seconds / self.config.control.time_step))
        for _ in range(0, n, _WAIT_CHUNK):
            self._step(_WAIT_CHUNK)
            if self._at_rest():
                for body in self._objects.values():
                    if not self._touches(body):
                        self._client.changeDynamics(
                            body, -1, activationState=p.ACTIVATION_STATE_SLEEP
                        )
                break

    def _at_rest(self) -> bool:
        c = self._client
        for body in self._objects.values():
            lin, ang = c.getBaseVelocity(body)
            if max(map(abs, lin)) > _REST_LINEAR or max(map(abs, ang)) > _REST_ANGULAR:
                return False
        return True

    def open_gripper(self) -> None:
        if self._finger_target == _OPEN_ANGLE:  # already opening: the fingers go on
            return
        self._finger_target = _OPEN_ANGLE
        self._apply_motors()
        self._step(self.config.control.open_steps)

    def close_gripper(self) -> None:
        """Close until the fingers stop (on an object or fully closed), at most
        ``close_steps`` physics steps."""
        self._finger_target = 0.0
        self._apply_motors()
        for _ in range(0, self.config.control.close_steps, _CLOSE_CHUNK):
            self._step(_CLOSE_CHUNK)
            speeds = [s[1] for s in self._client.getJointStates(self._arm, list(_FINGERS))]
            if max(map(abs, speeds)) < _FINGERS_STOPPED:
                break

    def gripper_opening(self) -> float:
        return max(0.0, self._tip_distance() - self._closed_distance)

    def observe(self, depth: bool = False) -> Observation:
        rgb, z = self._render(depth)
        return Observation(rgb=rgb, depth=z)

    def calibration(self) -> Calibration:
        cam = self.config.camera
        view_gl = np.array(self._view_matrix()).reshape(4, 4).T
        view_cv = np.diag([1.0, -1.0, -1.0, 1.0]) @ view_gl
        f = (cam.height / 2) / math.tan(math.radians(self.variation.fov_deg) / 2)
        k = np.array([[f, 0, cam.width / 2], [0, f, cam.height / 2], [0, 0, 1.0]])
        return Calibration(view=view_cv, intrinsics=k, width=cam.width, height=cam.height)

    # ------------------------------------------------------------------ Bin protocol

    def object_names(self) -> list[str]:
        return sorted(self._objects)

    def held_object(self) -> str | None:
        """Ground truth: an object touching the gripper and clear of the bin floor."""
        c = self._client
        for name, body in self._objects.items():
            if c.getAABB(body)[0][2] > self._floor + _HELD_HEIGHT and self._touches(body):
                return name
        return None

    def remove_object(self, name: str) -> None:
        if name not in self._objects:
            raise KeyError(
                f"remove_object: {name!r} is not in the bin (have {self.object_names()})"
            )
        self._client.removeBody(self._objects.pop(name))

    def fill(self, names: list[str], seed: int) -> None:
        """Empty the bin and drop ``names`` into it at random poses, then let them settle."""
        c = self._client
        for body in self._objects.values():
            c.removeBody(body)
        self._objects = {}
        self._fill_seed = int(seed)
        rng = np.random.default_rng(seed)
        by_name = {object_name(path): path for path in self._catalogue}
        for i, name in enumerate(names):
            if name not in by_name:
                raise KeyError(f"fill: unknown object {name!r} (not in objects.set)")
            height = _DROP_HEIGHT + _DROP_SPACING * i
            self._objects[name] = self._drop_object(by_name[name], rng, height=height)
        self._settle()

    # ------------------------------------------------------------------ cell upkeep

    def sample_object_names(self, rng: np.random.Generator, n: int | None = None) -> list[str]:
        """Draw ``n`` distinct objects (default: objects.per_bin) from the object set."""
        k = self.config.objects.per_bin if n is None else n
        idx = rng.choice(len(self._catalogue), size=min(k, len(self._catalogue)), replace=False)
        return [object_name(self._catalogue[int(i)]) for i in idx]

    def maintain(self) -> list[str]:
        """Run between attempts: swap objects every K attempts, refill an empty bin, return
        escaped objects to the bin, and repair a blown-up simulation. Returns what it did."""
        done = self.repair()
        self._attempts += 1
        k = self.config.objects.swap_every
        if (k and self._attempts % k == 0) or (not self._objects and self.config.objects.per_bin):
            done.append("swap" if self._objects else "refill")
            self.move_out_of_view()
            self.fill(self.sample_object_names(self._rng), seed=int(self._rng.integers(2**31)))
        return done

    def repair(self) -> list[str]:
        """Detect a blown-up simulation (NaN or exploding speeds) or objects outside the bin,
        and put things right. Returns the repairs made (empty when all was well)."""
        done: list[str] = []
        if not self._is_stable():
            names = self.object_names()
            self._build_world()
            self.fill(names, seed=self._fill_seed + 1)
            done.append("rebuilt")
            if not self._is_stable():
                raise SimulationError(f"robot {self._id}: simulation unstable after a rebuild")
        stuck = self.held_object()  # wedged in the gripper after the drop
        escaped = [
            n for n in self.object_names() if n == stuck or not self._in_bin(self._objects[n])
        ]
        if escaped:
            rng = np.random.default_rng([self._fill_seed, self._attempts])
            for name in escaped:
                body = self._objects[name]
                self._client.resetBasePositionAndOrientation(
                    body,
                    self._random_drop_point(rng, _RETURN_HEIGHT),
                    self._random_orientation(rng),
                )
                self._client.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0))
            self._settle()
            done.append(f"returned {len(escaped)}")
        return done

    def object_positions(self) -> dict[str, list[float]]:
        """Ground truth: every object's position (x, y, z) in the robot's frame, by name
        (recorded with the images as a training aid, see ``run_attempt``)."""
        return {k: [round(float(x), 5) for x in self.object_position(k)] for k in self._objects}

    def object_position(self, name: str) -> FloatArray:
        """Ground truth position of an object (tests and visualisation only)."""
        return np.array(self._client.getBasePositionAndOrientation(self._objects[name])[0])

    def push_object(self, name: str, velocity: ArrayLike) -> None:
        """Give an object a linear velocity (m/s, (3,)): the evaluation's perturbation
        condition (objects moving during a grasp). Simulation only, not in the Robot API."""
        if name not in self._objects:
            raise KeyError(f"push_object: {name!r} is not in the bin (have {self.object_names()})")
        body = self._objects[name]
        self._client.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_WAKE_UP)
        self._client.resetBaseVelocity(body, [float(x) for x in np.asarray(velocity)], (0, 0, 0))

    def arm_pixels(self) -> int:
        """How many pixels of the camera image show the moving arm (tests: is it out of
        view?). The fixed base (link -1) is left out: it is the same in every image."""
        _, _, seg = self._camera_image(flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX)
        body, link = seg & ((1 << 24) - 1), (seg >> 24) - 1
        return int(np.count_nonzero((body == self._arm) & (seg >= 0) & (link >= 0)))

    def close(self) -> None:
        self._client.disconnect()

    # ------------------------------------------------------------------ internals

    def _apply_motors(self) -> None:
        c, ctl = self._client, self.config.control
        for j, q in zip(_ARM_JOINTS, self._arm_targets, strict=True):
            c.setJointMotorControl2(
                self._arm,
                j,
                p.POSITION_CONTROL,
                targetPosition=float(q),
                force=ctl.arm_force,
                maxVelocity=ctl.max_wrist_velocity
                if j == _ARM_JOINTS[-1]
                else ctl.max_joint_velocity,
                positionGain=ctl.position_gain,
            )
        for j, sign in zip(_FINGERS, (-1, 1), strict=True):
            c.setJointMotorControl2(
                self._arm,
                j,
                p.POSITION_CONTROL,
                targetPosition=sign * self._finger_target,
                force=ctl.finger_force,
            )
        for j, sign in zip(_TIPS, (1, -1), strict=True):
            c.setJointMotorControl2(
                self._arm,
                j,
                p.POSITION_CONTROL,
                targetPosition=sign * self.variation.finger_tip_angle,
                force=ctl.finger_force,
            )

    def _step(self, n: int) -> None:
        with self.probe("physics", n):
            for _ in range(n):
                self._client.stepSimulation()
        self.physics_steps += n

    def _ik(self, goal: FloatArray, iterations: int) -> NDArray[np.float64]:
        orn = p.getQuaternionFromEuler((math.pi, 0.0, float(goal[3])))
        rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        link_pos = goal[:3] - rot @ self._tcp_local
        q = self._client.calculateInverseKinematics(
            self._arm,
            _GRIPPER_LINK,
            link_pos.tolist(),
            orn,
            lowerLimits=self._ik_limits[0],
            upperLimits=self._ik_limits[1],
            jointRanges=self._ik_limits[2],
            restPoses=self._ik_limits[3],
            maxNumIterations=iterations,
            residualThreshold=_IK_RESIDUAL,
        )
        return np.array(q[: len(_ARM_JOINTS)])

    def _drive(self, goal: FloatArray, noisy: bool, spacing: float | None = None) -> FloatArray:
        """Move the gripper physically along a straight task-space line to ``goal``, with
        waypoints ``spacing`` apart (default: the config's)."""
        ctl, v = self.config.control, self.config.variation
        self._parked = False
        goal = goal.copy()
        if noisy:
            goal[:2] += np.array(self.variation.actuation_bias_xy)
            goal[:2] += (
                self._rng.normal(0.0, v.actuation_noise_xy, size=2) if v.actuation_noise_xy else 0
            )
            goal[3] += (
                self._rng.normal(0.0, v.actuation_noise_yaw) if v.actuation_noise_yaw else 0.0
            )
        goal[2] = max(goal[2], self._floor + _MIN_GOAL_HEIGHT)
        start = self.pose()
        dyaw = float(wrap_angle(goal[3] - start[3]))
        yaw_per_waypoint = ctl.max_wrist_velocity * ctl.steps_per_waypoint * ctl.time_step
        n = max(
            1,
            math.ceil(
                float(np.linalg.norm(goal[:3] - start[:3])) / (spacing or ctl.waypoint_spacing)
            ),
            math.ceil(abs(dyaw) / yaw_per_waypoint),
        )
        for k in range(1, n + 1):
            a = k / n
            wp = start + a * (goal - start)
            wp[3] = start[3] + a * dyaw
            self._arm_targets = self._ik(wp, ctl.ik_iterations_path)
            self._apply_motors()
            self._step(ctl.steps_per_waypoint)
        aim = goal
        for _ in range(_IK_CORRECTIONS):  # IK from the current joints leaves a residual
            self._arm_targets = self._ik(aim, ctl.ik_iterations_goal)
            self._apply_motors()
            if not self._wait_for_arm():
                break  # blocked (by an object or the bin): stay where the arm stopped
            error = goal[:3] - self.pose()[:3]
            if np.linalg.norm(error) < _GOAL_TOLERANCE:
                break
            aim = aim.copy()
            aim[:3] += error
        return self.pose()

    def _arm_joints(self) -> NDArray[np.float64]:
        """The angles of the arm's joints and the gripper's yaw joint (radians)."""
        states = self._client.getJointStates(self._arm, list(_ARM_JOINTS))
        return np.array([s[0] for s in states])

    def _drive_joints(self, goal: NDArray[np.float64], goal_pose: FloatArray) -> None:
        """Move the arm physically to the joint configuration ``goal`` (gripper pose
        ``goal_pose``) along a straight line in joint space, no faster than
        :meth:`_drive` moves the gripper and no joint faster than its limit."""
        ctl = self.config.control
        self._parked = False
        start = self._arm_joints()
        goal = goal.copy()
        # the unlimited gripper joint: the nearest turn, unless the joint has wound more
        # than a turn either way (a wound joint makes IK reach worse): then unwind it
        nearest = start[-1] + wrap_angle(goal[-1] - start[-1])
        if abs(nearest) <= 2 * math.pi:
            goal[-1] = nearest
        distance = float(np.linalg.norm(goal_pose[:3] - self.pose()[:3]))
        per_waypoint = ctl.steps_per_waypoint * ctl.time_step
        n = max(
            1,
            math.ceil(distance / ctl.waypoint_spacing),
            math.ceil(
                float(np.abs(goal - start)[:-1].max()) / (ctl.max_joint_velocity * per_waypoint)
            ),
            math.ceil(abs(float(goal[-1] - start[-1])) / (ctl.max_wrist_velocity * per_waypoint)),
        )
        for k in range(1, n + 1):
            self._arm_targets = start + (k / n) * (goal - start)
            self._apply_motors()
            self._step(ctl.steps_per_waypoint)
        self._wait_for_arm()

    def _wait_for_arm(self) -> bool:
        """Step until the joints reach their targets (True) or stop short of them: True
        for a small steady-state offset (the caller corrects the residual), False when
        blocked by an object or the bin (stopped far off, or no closer in 9 steps); at
        most settle_steps."""
        c, ctl = self._client, self.config.control
        joints = list(_ARM_JOINTS)
        errors: list[float] = []
        for k in range(0, ctl.settle_steps, _ARM_CHUNK):
            self._step(_ARM_CHUNK)
            states = c.getJointStates(self._arm, joints)
            errors.append(float(np.abs(np.array([s[0] for s in states]) - self._arm_targets).max()))
            if errors[-1] < _JOINTS_REACHED:
                return True
            if k >= 2 * _ARM_CHUNK and max(abs(s[1]) for s in states) < _JOINTS_STOPPED:
                return errors[-1] < _JOINTS_STEADY
            if len(errors) > 3 and errors[-1] >= errors[-4]:
                return False  # no closer in 9 steps: pressing on something
        return True

    def _view_matrix(self) -> list[float]:
        v = self.variation
        cx, cy = self._bin_center
        target = (
            cx + v.camera_target_offset[0],
            cy + v.camera_target_offset[1],
            self._floor + v.camera_target_offset[2],
        )
        return list(self._client.computeViewMatrix(v.camera_position, target, (0, 0, 1)))

    def _camera_image(
        self, flags: int
    ) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.int32]]:
        with self.probe("render", 1):
            return self._camera_image_unprobed(flags)

    def _camera_image_unprobed(
        self, flags: int
    ) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.int32]]:
        cam, v = self.config.camera, self.variation
        proj = self._client.computeProjectionMatrixFOV(
            v.fov_deg, cam.width / cam.height, cam.near, cam.far
        )
        _, _, rgba, zbuf, seg = self._client.getCameraImage(
            cam.width,
            cam.height,
            viewMatrix=self._view_matrix(),
            projectionMatrix=proj,
            renderer=p.ER_TINY_RENDERER,
            lightDirection=v.light_direction,
            lightColor=v.light_color,
            lightAmbientCoeff=v.light_ambient,
            lightDiffuseCoeff=_LIGHT_DIFFUSE,
            lightSpecularCoeff=_LIGHT_SPECULAR,
            shadow=int(v.shadow),
            flags=flags,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)[..., :3]
        z = np.asarray(zbuf, dtype=np.float32).reshape(cam.height, cam.width)
        return (
            np.ascontiguousarray(rgb),
            z,
            np.asarray(seg, dtype=np.int32).reshape(cam.height, cam.width),
        )

    def _render(self, depth: bool) -> tuple[NDArray[np.uint8], NDArray[np.float32] | None]:
        # nothing drawn moved since the last image (e.g. the drop test's images of a
        # bin its gripper left alone, and the next attempt's I_0): the same image again
        key = self._scene_key()
        if self._last_image is not None and self._last_image[0] == key:
            rgb, zbuf = self._last_image[1].copy(), self._last_image[2]
        else:
            rgb, zbuf = self._draw()
            self._last_image = (key, rgb.copy(), zbuf)
        if not depth:
            return rgb, None
        near, far = self.config.camera.near, self.config.camera.far
        metres = (far * near / (far - (far - near) * zbuf)).astype(np.float32)
        return rgb, metres

    def _scene_key(self) -> tuple[object, ...]:
        """What an image shows, exactly: every object's pose, and the arm's joints unless
        the render leaves the parked arm out (asleep, a resting object does not move at
        all, so its pose compares equal)."""
        c = self._client
        poses = tuple((n, c.getBasePositionAndOrientation(b)) for n, b in self._objects.items())
        if self._parked and self._hide_parked_arm:
            return (True, poses)
        joints = c.getJointStates(self._arm, list(range(c.getNumJoints(self._arm))))
        return (False, poses, tuple(j[0] for j in joints))

    def _draw(self) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        flags = p.ER_NO_SEGMENTATION_MASK
        hide = self._parked and self._hide_parked_arm is not False
        if hide:
            self._show_arm(False)
        try:
            rgb, zbuf, _ = self._camera_image(flags)
        finally:
            if hide:
                self._show_arm(True)
        if hide and self._hide_parked_arm is None:
            # the renderer draws every triangle, seen or not: it leaves out the parked arm
            # once this cell's first parked image shows that doing so changes no pixel
            shown, zbuf, _ = self._camera_image(flags)
            self._hide_parked_arm = bool(np.array_equal(shown, rgb))
            rgb = shown
        return rgb, zbuf

    def _show_arm(self, shown: bool) -> None:
        for link, rgba in self._arm_colors:
            color = rgba if shown else (*rgba[:3], 0.0)
            self._client.changeVisualShape(self._arm, link, rgbaColor=color)

    def _object_info(self, path: Path) -> ObjectInfo:
        """Scale, mass and friction of an object, drawn once from its name (stable)."""
        if path in self._info:
            return self._info[path]
        cfg = self.config.objects
        name = object_name(path)
        rng = np.random.default_rng(zlib.crc32(name.encode()))
        body = self._client.loadURDF(str(path))
        lo, hi = (np.array(a) for a in self._client.getAABB(body))
        self._client.removeBody(body)
        size = np.maximum(hi - lo, 1e-4)
        scale = rng.uniform(*cfg.longest_axis) / float(size.max())
        volume = float(np.prod(size * scale)) * cfg.fill_fraction
        mass = float(np.clip(volume * rng.uniform(*cfg.density), *cfg.mass_limits))
        info = ObjectInfo(name, path, scale, mass, float(rng.uniform(*cfg.lateral_friction)))
        self._info[path] = info
        return info

    def _random_drop_point(
        self, rng: np.random.Generator, height: float
    ) -> tuple[float, float, float]:
        half = np.maximum(self._bin_half - _DROP_MARGIN, _DROP_MIN_HALF)
        x, y = self._bin_center + rng.uniform(-half, half)
        return (float(x), float(y), self._floor + height)

    @staticmethod
    def _random_orientation(rng: np.random.Generator) -> tuple[float, float, float, float]:
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))

    def _drop_object(self, path: Path, rng: np.random.Generator, height: float) -> int:
        info = self._object_info(path)
        body = self._client.loadURDF(
            str(path),
            self._random_drop_point(rng, height),
            self._random_orientation(rng),
            globalScaling=info.scale,
        )
        self._client.changeDynamics(
            body,
            -1,
            mass=info.mass,
            lateralFriction=info.friction,
            spinningFriction=self.config.control.contact_spinning_friction,
            frictionAnchor=1,
            ccdSweptSphereRadius=_CCD_RADIUS,
            activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING,  # resting objects cost nothing
        )
        return int(body)

    def _settle(self, max_steps: int = _SETTLE_MAX_STEPS) -> None:
        for i in range(0, max_steps, _SETTLE_CHUNK):
            self._step(_SETTLE_CHUNK)
            if i >= _SETTLE_MIN_STEPS and all(
                np.linalg.norm(self._client.getBaseVelocity(b)[0]) < _SETTLED_SPEED
                for b in self._objects.values()
            ):
                break

    def _in_bin(self, body: int) -> bool:
        pos = np.array(self._client.getBasePositionAndOrientation(body)[0])
        inside = np.all(np.abs(pos[:2] - self._bin_center) <= self._bin_half + _IN_BIN_SLACK)
        return bool(inside and self._floor - 0.05 < pos[2] < self._floor + 1.0)

    def _is_stable(self) -> bool:
        c, max_speed = self._client, self.config.control.max_object_speed
        for body in self._objects.values():
            pos = c.getBasePositionAndOrientation(body)[0]
            lin, ang = c.getBaseVelocity(body)
            values = np.array([*pos, *lin, *ang])
            if not np.all(np.isfinite(values)) or np.linalg.norm(lin) > max_speed:
                return False
        return bool(np.all(np.isfinite(self._arm_joints())))
