"""The cell's Kuka iiwa with its two-finger gripper: loading and measuring it, IK, driving
the gripper to a pose, opening and closing it, and parking the arm out of view.

:func:`load_arm` loads and measures the arm in a client; :class:`Arm` drives it. The
gripper pose is the point between the fingertips (x, y, z) and the yaw of the line the
fingers close along, in the world frame (the robot's base frame).
"""

from __future__ import annotations

import math
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
from numpy.typing import NDArray
from pybullet_utils.bullet_client import BulletClient

from handeye.geometry import FloatArray, wrap_angle
from handeye.sim.config import CellConfig, ControlConfig
from handeye.sim.physics import Physics
from handeye.sim.variation import RobotVariation
from handeye.sim.world import BinGeometry

# Kuka iiwa with gripper (pybullet_data/kuka_iiwa/kuka_with_gripper2.sdf)
ARM_SDF = "kuka_iiwa/kuka_with_gripper2.sdf"
#: the arm's visual link meshes decimated (scripts/make_arm_meshes.py)
DECIMATED_MESHES = Path(__file__).parent / "assets" / "kuka_iiwa"
ARM_JOINTS = tuple(range(8))  # 7 arm joints + the gripper's yaw joint
GRIPPER_LINK = 7
FINGERS = (8, 11)  # left, right finger joints: -a / +a opens by a
TIPS = (10, 13)
FINGER_LINKS = (8, 10, 11, 13)
OPEN_ANGLE = 0.3
HOME = (0.0, 0.41, 0.0, -1.59, 0.0, 1.14, 0.0, 0.0)
ROBOT_BASE_Z = 0.0

# heights above the bin floor (m)
MIN_GOAL_HEIGHT = 0.004  # no move aims lower
SAFE_HEIGHT = 0.18  # clear of the bin before travelling out of view
# physics steps per check, and the speeds that count as stopped
CLOSE_CHUNK, ARM_CHUNK = 4, 3
FINGERS_STOPPED = 0.05  # rad/s
# the arm: joint errors (rad) reached, steady, stopped (rad/s); the goal's tolerance (m)
JOINTS_REACHED, JOINTS_STEADY, JOINTS_STOPPED = 2e-3, 1e-2, 1e-3
GOAL_TOLERANCE, IK_CORRECTIONS, IK_RESIDUAL = 0.002, 3, 1e-5
PARK_TOLERANCE = 0.02  # rad: the arm is in its park posture

#: joint limits and rest poses for null-space IK: lower, upper, ranges, rest
IKLimits = tuple[list[float], list[float], list[float], list[float]]


@dataclass(frozen=True)
class ArmModel:
    """A loaded arm as measured: its body, its IK limits, the fingertip point in the
    gripper link's frame (3,) and the distance between the tips when closed (m)."""

    body: int
    ik_limits: IKLimits
    tcp_local: NDArray[np.float64]
    closed_distance: float


def load_arm(client: BulletClient, config: CellConfig, variation: RobotVariation) -> ArmModel:
    """Load the arm at home with open fingers, its finger pads' friction set, and measure
    it."""
    c = client
    body = _load_sdf(c, config.arm_meshes)
    c.resetBasePositionAndOrientation(body, (0, 0, ROBOT_BASE_Z), (0, 0, 0, 1))
    for j, q in zip(ARM_JOINTS, HOME, strict=True):
        c.resetJointState(body, j, q)
    for j, sign in zip(FINGERS, (-1, 1), strict=True):
        c.resetJointState(body, j, sign * OPEN_ANGLE)
    for j in TIPS:
        c.resetJointState(body, j, 0.0)
    apply_motors(c, body, config.control, variation, np.array(HOME), OPEN_ANGLE)
    for link in FINGER_LINKS:  # rubber pads: friction anchors keep a pinch from creeping
        c.changeDynamics(
            body,
            link,
            lateralFriction=variation.finger_friction,
            spinningFriction=config.control.contact_spinning_friction,
            frictionAnchor=1,
        )
    limits = _null_space(c, body)
    tcp_local, closed_distance = _measure_gripper(c, body)
    return ArmModel(body, limits, tcp_local, closed_distance)


def _load_sdf(client: BulletClient, meshes: str) -> int:
    """Load the arm's SDF; with ``decimated`` meshes, its links' visual meshes are
    :data:`DECIMATED_MESHES`' (the collision meshes stay pybullet_data's)."""
    if meshes == "original":
        return int(client.loadSDF(ARM_SDF)[0])
    source = Path(pybullet_data.getDataPath()) / ARM_SDF

    def absolute(m: re.Match[str]) -> str:
        uri = m.group(1).lstrip("/")
        base = DECIMATED_MESHES if re.fullmatch(r"meshes/link_\d\.obj", uri) else source.parent
        return f"<uri>{base / uri}</uri>"

    text = re.sub(r"<uri>([^<]*)</uri>", absolute, source.read_text())
    with tempfile.TemporaryDirectory() as tmp:  # loadSDF reads a file
        path = Path(tmp) / source.name
        path.write_text(text)
        return int(client.loadSDF(str(path))[0])


def _null_space(client: BulletClient, body: int) -> IKLimits:
    """Joint limits and rest poses for null-space IK: the wrist joint J6 stays near its
    rest angle (it has limits) and the unlimited gripper joint takes up the yaw."""
    low, high, ranges, rest = [], [], [], []
    for j in range(client.getNumJoints(body)):
        info = client.getJointInfo(body, j)
        if info[2] == p.JOINT_FIXED:
            continue
        lo, hi = info[8], info[9]
        if hi <= lo:  # unlimited: the gripper joint may wind any number of turns
            lo, hi = -1e3, 1e3
        low.append(lo)
        high.append(hi)
        ranges.append(hi - lo)
        rest.append(HOME[j] if j < len(HOME) else 0.0)
    return low, high, ranges, rest


def _measure_gripper(client: BulletClient, body: int) -> tuple[NDArray[np.float64], float]:
    """The fingertip point in the gripper link's frame, and the closed-finger distance."""
    c = client
    _set_fingers_kinematic(c, body, OPEN_ANGLE)
    c.performCollisionDetection()  # AABBs follow joint resets only after this
    lows, centres = [], []
    for t in TIPS:
        lo, hi = (np.array(a) for a in c.getAABB(body, t))
        lows.append(lo[2])
        centres.append((lo + hi) / 2)
    tcp_world = np.array([*np.mean(centres, axis=0)[:2], min(lows)])
    pos, orn = c.getLinkState(body, GRIPPER_LINK, computeForwardKinematics=True)[4:6]
    rot = np.array(c.getMatrixFromQuaternion(orn)).reshape(3, 3)
    tcp_local = rot.T @ (tcp_world - np.array(pos))
    _set_fingers_kinematic(c, body, 0.0)
    closed_distance = tip_distance(c, body)
    _set_fingers_kinematic(c, body, OPEN_ANGLE)
    return tcp_local, closed_distance


def _set_fingers_kinematic(client: BulletClient, body: int, angle: float) -> None:
    for j, sign in zip(FINGERS, (-1, 1), strict=True):
        client.resetJointState(body, j, sign * angle)


def tip_distance(client: BulletClient, body: int) -> float:
    """The distance between the fingertips (m)."""
    a, b = (np.array(client.getLinkState(body, t, computeForwardKinematics=True)[4]) for t in TIPS)
    return float(np.linalg.norm(a - b))


def apply_motors(
    client: BulletClient,
    body: int,
    control: ControlConfig,
    variation: RobotVariation,
    targets: NDArray[np.float64],
    finger_target: float,
) -> None:
    """Set the joint motors' targets: the arm's joints ``targets`` (8,), the fingers'
    opening angle ``finger_target``, the fingertips at the robot's tip angle."""
    c, ctl = client, control
    for j, q in zip(ARM_JOINTS, targets, strict=True):
        c.setJointMotorControl2(
            body,
            j,
            p.POSITION_CONTROL,
            targetPosition=float(q),
            force=ctl.arm_force,
            maxVelocity=ctl.max_wrist_velocity if j == ARM_JOINTS[-1] else ctl.max_joint_velocity,
            positionGain=ctl.position_gain,
        )
    for j, sign in zip(FINGERS, (-1, 1), strict=True):
        c.setJointMotorControl2(
            body,
            j,
            p.POSITION_CONTROL,
            targetPosition=sign * finger_target,
            force=ctl.finger_force,
        )
    for j, sign in zip(TIPS, (1, -1), strict=True):
        c.setJointMotorControl2(
            body,
            j,
            p.POSITION_CONTROL,
            targetPosition=sign * variation.finger_tip_angle,
            force=ctl.finger_force,
        )


class Arm:
    """Drives a loaded arm over the bin: moves the gripper along task-space lines (with
    the robot's actuation bias and noise where asked), opens and closes it, and parks
    the arm out of the camera's view in a fixed joint configuration.

    ``rng``: the cell's generator, whose draws the actuation noise shares."""

    def __init__(
        self,
        physics: Physics,
        config: CellConfig,
        variation: RobotVariation,
        model: ArmModel,
        bin: BinGeometry,
        rng: np.random.Generator,
    ) -> None:
        self._physics = physics
        self._client = physics.client
        self.config = config
        self.variation = variation
        self.model = model
        self.body = model.body
        self._rng = rng
        self._floor = bin.floor
        self.targets = np.array(HOME)  # the joint motors' targets (8,)
        self.finger_target = OPEN_ANGLE
        cx, cy = bin.center
        #: where the arm waits out of view, and its joints there
        self.park_pose = np.array([cx, cy, bin.floor + config.out_of_view_height, 0.0])
        self.park_joints = self.ik(self.park_pose, 4 * config.control.ik_iterations_goal)
        self.parked = False  # the arm is where move_out_of_view left it

    def pose(self) -> FloatArray:
        """The gripper's pose (4,)."""
        pos, orn = self._client.getLinkState(
            self.body, GRIPPER_LINK, computeForwardKinematics=True
        )[4:6]
        rot = np.array(self._client.getMatrixFromQuaternion(orn)).reshape(3, 3)
        tcp = np.array(pos) + rot @ self.model.tcp_local
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        return np.array([tcp[0], tcp[1], tcp[2], yaw])

    def joints(self) -> NDArray[np.float64]:
        """The angles of the arm's joints and the gripper's yaw joint (radians)."""
        states = self._client.getJointStates(self.body, list(ARM_JOINTS))
        return np.array([s[0] for s in states])

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.joints())))

    def apply_motors(self) -> None:
        apply_motors(
            self._client,
            self.body,
            self.config.control,
            self.variation,
            self.targets,
            self.finger_target,
        )

    def ik(self, goal: FloatArray, iterations: int) -> NDArray[np.float64]:
        """The arm's joints (8,) that put the gripper at ``goal`` (4,), from the current
        joints."""
        orn = p.getQuaternionFromEuler((math.pi, 0.0, float(goal[3])))
        rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        link_pos = goal[:3] - rot @ self.model.tcp_local
        limits = self.model.ik_limits
        q = self._client.calculateInverseKinematics(
            self.body,
            GRIPPER_LINK,
            link_pos.tolist(),
            orn,
            lowerLimits=limits[0],
            upperLimits=limits[1],
            jointRanges=limits[2],
            restPoses=limits[3],
            maxNumIterations=iterations,
            residualThreshold=IK_RESIDUAL,
        )
        return np.array(q[: len(ARM_JOINTS)])

    def _actuated(self, goal: FloatArray) -> FloatArray:
        """``goal`` as the robot's actuation reaches for it: its bias and noise added."""
        v = self.config.variation
        goal[:2] += np.array(self.variation.actuation_bias_xy)
        goal[:2] += (
            self._rng.normal(0.0, v.actuation_noise_xy, size=2) if v.actuation_noise_xy else 0
        )
        goal[3] += self._rng.normal(0.0, v.actuation_noise_yaw) if v.actuation_noise_yaw else 0.0
        return goal

    def drive(self, goal: FloatArray, noisy: bool, spacing: float | None = None) -> FloatArray:
        """Move the gripper physically along a straight task-space line to ``goal``, with
        waypoints ``spacing`` apart (default: the config's); return the pose reached."""
        ctl = self.config.control
        self.parked = False
        goal = goal.copy()
        if noisy:
            goal = self._actuated(goal)
        goal[2] = max(goal[2], self._floor + MIN_GOAL_HEIGHT)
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
            self.targets = self.ik(wp, ctl.ik_iterations_path)
            self.apply_motors()
            self._physics.step(ctl.steps_per_waypoint)
        aim = goal
        for _ in range(IK_CORRECTIONS):  # IK from the current joints leaves a residual
            self.targets = self.ik(aim, ctl.ik_iterations_goal)
            self.apply_motors()
            if not self.wait_for_joints():
                break  # blocked (by an object or the bin): stay where the arm stopped
            error = goal[:3] - self.pose()[:3]
            if np.linalg.norm(error) < GOAL_TOLERANCE:
                break
            aim = aim.copy()
            aim[:3] += error
        return self.pose()

    def motors(self) -> tuple[NDArray[np.float64], float, bool]:
        """What the arm drives toward, which Bullet's saved states leave out: the joint
        targets, the fingers' target and whether it is parked."""
        return self.targets.copy(), self.finger_target, self.parked

    def set_motors(self, motors: tuple[NDArray[np.float64], float, bool]) -> None:
        """Drive toward what :meth:`motors` gave (after restoring a saved state)."""
        targets, self.finger_target, self.parked = motors
        self.targets = targets.copy()
        self.apply_motors()

    def place(self, goal: FloatArray) -> FloatArray:
        """Put the gripper at ``goal`` (4,) at once, without physics, the fingers as they
        are (a simulator-only shortcut: counterfactual grasps start from a pose this way
        instead of driving there); return the pose reached."""
        aim = goal.copy()
        for _ in range(IK_CORRECTIONS + 1):  # IK from the current joints leaves a residual
            q = self.ik(aim, 4 * self.config.control.ik_iterations_goal)
            for j, angle in zip(ARM_JOINTS, q, strict=True):
                self._client.resetJointState(self.body, j, float(angle), 0.0)
            error = goal[:3] - self.pose()[:3]
            if np.linalg.norm(error) < GOAL_TOLERANCE:
                break
            aim = aim.copy()
            aim[:3] += error
        self.targets = q
        self.parked = False
        self.apply_motors()
        return self.pose()

    def drive_joints(self, goal: NDArray[np.float64], goal_pose: FloatArray) -> None:
        """Move the arm physically to the joint configuration ``goal`` (gripper pose
        ``goal_pose``) along a straight line in joint space, no faster than
        :meth:`drive` moves the gripper and no joint faster than its limit."""
        ctl = self.config.control
        self.parked = False
        start = self.joints()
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
            self.targets = start + (k / n) * (goal - start)
            self.apply_motors()
            self._physics.step(ctl.steps_per_waypoint)
        self.wait_for_joints()

    def wait_for_joints(self) -> bool:
        """Step until the joints reach their targets (True) or stop short of them: True
        for a small steady-state offset (the caller corrects the residual), False when
        blocked by an object or the bin (stopped far off, or no closer in 9 steps); at
        most settle_steps."""
        c, ctl = self._client, self.config.control
        joints = list(ARM_JOINTS)
        errors: list[float] = []
        for k in range(0, ctl.settle_steps, ARM_CHUNK):
            self._physics.step(ARM_CHUNK)
            states = c.getJointStates(self.body, joints)
            errors.append(float(np.abs(np.array([s[0] for s in states]) - self.targets).max()))
            if errors[-1] < JOINTS_REACHED:
                return True
            if k >= 2 * ARM_CHUNK and max(abs(s[1]) for s in states) < JOINTS_STOPPED:
                return errors[-1] < JOINTS_STEADY
            if len(errors) > 3 and errors[-1] >= errors[-4]:
                return False  # no closer in 9 steps: pressing on something
        return True

    def move_out_of_view(self, spacing: float | None) -> None:
        """Raise the gripper clear of the bin and take it to the park pose, ending in the
        park posture (a fixed joint configuration); with ``spacing`` (carrying
        something), in task space instead, kept vertical, through waypoints that close.
        See :meth:`handeye.sim.cell.SimCell.move_out_of_view`."""
        carrying = spacing is not None
        if self.parked and (carrying or self.in_park_posture()):
            return
        here = self.pose()
        safe = self._floor + SAFE_HEIGHT
        if here[2] < safe:
            self.drive(np.array([here[0], here[1], safe, here[3]]), noisy=False, spacing=spacing)
        if carrying:
            self.drive(self.park_pose, noisy=False, spacing=spacing)
        else:
            self.drive_joints(self.park_joints, self.park_pose)
        self.parked = True

    def in_park_posture(self) -> bool:
        d = self.joints() - self.park_joints
        d[-1] = wrap_angle(d[-1])
        return bool(np.abs(d).max() < PARK_TOLERANCE)

    @property
    def closing(self) -> bool:
        """Whether the fingers are driven closed (on an object or on nothing)."""
        return self.finger_target == 0.0

    def open(self) -> None:
        if self.finger_target == OPEN_ANGLE:  # already opening: the fingers go on
            return
        self.finger_target = OPEN_ANGLE
        self.apply_motors()
        self._physics.step(self.config.control.open_steps)

    def close(self) -> None:
        """Close until the fingers stop (on an object or fully closed), at most
        ``close_steps`` physics steps."""
        self.finger_target = 0.0
        self.apply_motors()
        for _ in range(0, self.config.control.close_steps, CLOSE_CHUNK):
            self._physics.step(CLOSE_CHUNK)
            speeds = [s[1] for s in self._client.getJointStates(self.body, list(FINGERS))]
            if max(map(abs, speeds)) < FINGERS_STOPPED:
                break

    def opening(self) -> float:
        """The finger opening (m, 0 = fully closed)."""
        return max(0.0, tip_distance(self._client, self.body) - self.model.closed_distance)
