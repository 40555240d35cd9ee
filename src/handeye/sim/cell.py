"""A simulated grasping cell: Kuka iiwa with its two-finger gripper, a sloped bin,
procedural objects and an over-the-shoulder camera, in its own PyBullet client.

:class:`SimCell` implements :class:`handeye.robot.Robot` and :class:`handeye.robot.Bin`
by composing its pieces, all on the cell's one client: the scene and the objects in the
bin (:mod:`handeye.sim.world`), the arm (:mod:`handeye.sim.arm`), the camera
(:mod:`handeye.sim.render`) and the counted, probed physics steps
(:mod:`handeye.sim.physics`). The robot's base frame is the simulation's world frame.
The gripper pose is the point between the fingertips (x, y, z) and the yaw of the line
the fingers close along, as the arm reads it: off the true one by the robot's kinematic
error (:class:`handeye.sim.variation.KinematicError`), which the arm cannot sense.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from handeye.geometry import FloatArray, Workspace, as_pose, wrap_angle
from handeye.robot import Calibration, Observation
from handeye.sim.arm import Arm, load_arm
from handeye.sim.config import CellConfig
from handeye.sim.physics import Client, Physics, Probe, SimulationError, no_probe
from handeye.sim.render import Camera
from handeye.sim.variation import RobotVariation, sample_variation
from handeye.sim.world import ObjectLibrary, World, box_bin_collision, load_scene, measure_bin

__all__ = ["Probe", "SimCell", "SimulationError", "no_probe"]


class SimCell:
    """One robot cell in a private PyBullet client (DIRECT mode, TinyRenderer images).

    Its pieces, for simulation-side tools and tests (a controller uses the Robot
    protocol): :attr:`physics`, :attr:`world`, :attr:`arm`, :attr:`camera`; a rebuild
    after a blow-up replaces the last three."""

    def __init__(self, robot_id: int = 0, config: CellConfig | None = None) -> None:
        self.config = config or CellConfig()
        self._id = int(robot_id)
        self.variation: RobotVariation = sample_variation(self._id, self.config)
        self._library = ObjectLibrary(self.config.objects)
        self._rng = np.random.default_rng([self.config.seed, self._id, 0xAC7])
        self._attempts = 0
        self._fill_seed = 0
        self._client = Client()
        self.physics = Physics(self._client)
        self._build()
        self.fill(self.sample_object_names(self._rng), seed=int(self._rng.integers(2**31)))

    def _build(self) -> None:
        """(Re)build the world in the cell's client, in this order: the scene, the arm,
        the bin measured by ray casts, the arm's park posture above it, the bin's box
        collision, an empty bin and the camera."""
        c, cfg = self._client, self.config
        #: the arm's motor state of each saved simulation state (save_state); a rebuilt
        #: world has none
        self._saved: dict[int, tuple[NDArray[np.float64], float, bool]] = {}
        scene = load_scene(c, cfg, self.variation)
        model = load_arm(c, cfg, self.variation)
        bin = measure_bin(c, scene.tray, cfg)
        self.arm = Arm(self.physics, cfg, self.variation, model, bin, self._rng)
        box_bin_collision(c, bin, scene.tray.orientation)
        self.world = World(self.physics, cfg, bin, self._library, model.body)
        self.camera = Camera(
            self.physics, cfg.camera, self.variation, bin, model.body, scene.bodies
        )

    # ------------------------------------------------------------------ benchmarks

    @property
    def probe(self) -> Probe:
        """Called around every batch of physics steps and every render (benchmarks)."""
        return self.physics.probe

    @probe.setter
    def probe(self, probe: Probe) -> None:
        self.physics.probe = probe

    @property
    def physics_steps(self) -> int:
        """Physics steps taken since the cell was made (benchmarks)."""
        return self.physics.steps

    # ------------------------------------------------------------------ Robot protocol

    @property
    def robot_id(self) -> int:
        return self._id

    @property
    def workspace(self) -> Workspace:
        return self.world.bin.workspace

    @property
    def table_height(self) -> float:
        return self.workspace.low[2]

    @property
    def client(self) -> Client:
        """The cell's PyBullet client (simulation-side tools and tests only)."""
        return self._client

    def pose(self) -> FloatArray:
        """The pose the arm reads: the true one off by its kinematic error."""
        out = self.arm.pose()
        out[:2] = self.variation.kinematic_error.reading(out)
        return out

    def true_pose(self) -> FloatArray:
        """Where the gripper truly is, what the camera sees (simulator ground truth)."""
        return self.arm.pose()

    def move_to(self, target: ArrayLike) -> FloatArray:
        goal = self.workspace.check(target, "move_to target").copy()
        goal[:2] = self.variation.kinematic_error.truth_of(goal)
        self.arm.drive(goal, noisy=True)
        return self.pose()

    def place_gripper(self, target: ArrayLike) -> FloatArray:
        """Put the gripper at ``target`` (the arm's reading, as for :meth:`move_to`) at
        once, without physics. Simulation only, not in the Robot API: counterfactual
        grasps from a saved state start this way."""
        goal = self.workspace.check(target, "place_gripper target").copy()
        goal[:2] = self.variation.kinematic_error.truth_of(goal)
        self.arm.place(goal)
        return self.pose()

    def save_state(self) -> int:
        """Save the simulation as it is now; :meth:`restore_state` returns to it.
        Simulation only, not in the Robot API (counterfactual grasps from one scene).
        Bullet leaves the objects' sleeping states out, so what follows a restore may
        drift slightly from what followed the save."""
        state = self._client.saveState()
        self._saved[state] = self.arm.motors()
        return int(state)

    def restore_state(self, state: int) -> None:
        """Return to a state of :meth:`save_state`: bodies, joints and the arm's motors."""
        if state not in self._saved:
            raise KeyError(f"restore_state: no saved state {state} in this cell")
        self._client.restoreState(stateId=state)
        self.arm.set_motors(self._saved[state])

    def forget_state(self, state: int) -> None:
        """Free a state of :meth:`save_state`."""
        if self._saved.pop(state, None) is not None:
            self._client.removeState(state)

    def move_by(self, motion: ArrayLike) -> FloatArray:
        delta = as_pose(motion, "move_by motion")
        goal = self.pose() + delta
        goal[3] = wrap_angle(goal[3])
        return self.move_to(goal)

    def lift(self, height: float) -> FloatArray:
        goal = self.arm.pose()
        goal[2] += float(height)
        self.arm.drive(goal, noisy=False, spacing=self._carry_spacing())
        return self.pose()

    def move_out_of_view(self) -> None:
        """Raise the gripper clear of the bin and take it above the bin, out of the
        camera's view, ending in the arm's park posture, a fixed joint configuration, as
        a real arm's "out of view" is: IK's redundancy lets the posture drift from move
        to move (and the gripper joint wind), and a drifted posture reaches worse. A
        gripper that holds something goes in task space instead, kept vertical, slowly;
        the next call resets the posture."""
        self.arm.move_out_of_view(self._carry_spacing())

    def _carry_spacing(self) -> float | None:
        """The waypoint spacing for a move of the gripper as it is now: close waypoints
        (slow) when it is closed on an object, which must not slip out; the default when
        it is open or touches no object, so that it has nothing to drop. (A simulation
        shortcut: a real arm would not know, and would always go slowly; here the slow
        move would end the same.)"""
        world = self.world
        if not self.arm.closing or not any(map(world.touches, world.objects.values())):
            return None
        return self.config.control.lift_spacing

    def wait(self, seconds: float) -> None:
        """Let the world run for ``seconds`` (skipping the rest once nothing moves; see
        :meth:`handeye.sim.world.World.wait`)."""
        self.world.wait(seconds)

    def open_gripper(self) -> None:
        self.arm.open()

    def close_gripper(self) -> None:
        """Close until the fingers stop (on an object or fully closed), at most
        ``close_steps`` physics steps."""
        self.arm.close()

    def gripper_opening(self) -> float:
        return self.arm.opening()

    def observe(self, depth: bool = False) -> Observation:
        rgb, z = self.camera.observe(self.world.objects, self.arm.parked, depth)
        return Observation(rgb=rgb, depth=z)

    def calibration(self) -> Calibration:
        return self.camera.calibration()

    # ------------------------------------------------------------------ Bin protocol

    def object_names(self) -> list[str]:
        return self.world.names()

    def held_object(self) -> str | None:
        """Ground truth: an object touching the gripper and clear of the bin floor."""
        return self.world.held_object()

    def remove_object(self, name: str) -> None:
        self.world.remove(name)

    def fill(self, names: list[str], seed: int) -> None:
        """Empty the bin and drop ``names`` into it at random poses, then let them settle."""
        self._fill_seed = int(seed)
        self.world.fill(names, seed)

    # ------------------------------------------------------------------ cell upkeep

    def sample_object_names(self, rng: np.random.Generator, n: int | None = None) -> list[str]:
        """Draw ``n`` distinct objects (default: objects.per_bin) from the object set."""
        return self._library.sample(rng, n)

    def maintain(self) -> list[str]:
        """Run between attempts: swap objects every K attempts, refill an empty bin, return
        escaped objects to the bin, and repair a blown-up simulation. Returns what it did."""
        done = self.repair()
        self._attempts += 1
        k = self.config.objects.swap_every
        objects = self.world.objects
        if (k and self._attempts % k == 0) or (not objects and self.config.objects.per_bin):
            done.append("swap" if objects else "refill")
            self.move_out_of_view()
            self.fill(self.sample_object_names(self._rng), seed=int(self._rng.integers(2**31)))
        return done

    def repair(self) -> list[str]:
        """Detect a blown-up simulation (NaN or exploding speeds) or objects outside the bin,
        and put things right. Returns the repairs made (empty when all was well)."""
        done: list[str] = []
        if not self._is_stable():
            names = self.object_names()
            self._build()
            self.fill(names, seed=self._fill_seed + 1)
            done.append("rebuilt")
            if not self._is_stable():
                raise SimulationError(f"robot {self._id}: simulation unstable after a rebuild")
        stuck = self.held_object()  # wedged in the gripper after the drop
        escaped = [n for n in self.object_names() if n == stuck or not self.world.in_bin(n)]
        if escaped:
            rng = np.random.default_rng([self._fill_seed, self._attempts])
            self.world.return_escaped(escaped, rng)
            done.append(f"returned {len(escaped)}")
        return done

    def _is_stable(self) -> bool:
        return self.world.is_stable() and self.arm.is_finite()

    def object_positions(self) -> dict[str, list[float]]:
        """Ground truth: every object's position (x, y, z) in the robot's frame, by name
        (recorded with the images as a training aid, see ``run_attempt``)."""
        return self.world.positions()

    def object_position(self, name: str) -> FloatArray:
        """Ground truth position of an object (tests and visualisation only)."""
        return self.world.position(name)

    def push_object(self, name: str, velocity: ArrayLike) -> None:
        """Give an object a linear velocity (m/s, (3,)): the evaluation's perturbation
        condition (objects moving during a grasp). Simulation only, not in the Robot API."""
        self.world.push(name, velocity)

    def arm_pixels(self) -> int:
        """How many pixels of the camera image show the moving arm (tests: is it out of
        view?). The fixed base (link -1) is left out: it is the same in every image."""
        return self.camera.arm_pixels()

    def close(self) -> None:
        self._client.disconnect()
