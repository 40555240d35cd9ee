"""Diagnostic: why grasps fail, from the simulator's ground truth, and the cell's ceiling.

Runs Table 1's with-replacement sessions (the attempts ``handeye evaluate --protocol
with`` runs; the figures equal the evaluation's) for each method, with the cell wrapped
in a :class:`Witness` that records, right after the gripper closes, which objects touch
the left and the right finger's links (the simulator's contact list), where the gripper
truly is, the table height and every object's position; and after the lift, whether an
object is held (touching the arm, clear of the bin floor: ``SimCell.held_object``). Each
failed attempt gets one cause (:func:`classify`), the first of these that fits:

- ``dropped``: objects touched both fingers at the close and one was held after the lift,
  but none once the arm was out of view and the bin had settled (lost on the way);
- ``other``: held after the lift without touching both fingers at the close, then lost;
- ``lost_at_lift``: objects touched both fingers at the close (a pinch, possibly of two
  objects), none was held after the lift (it slipped out as the fingers rose);
- ``too_high``: no pinch, and the fingers closed more than 2 cm above the table height
  (the descent was stopped: by an object under the palm, or the bin's slope);
- ``beside``: no pinch, but an object touched one finger, or an object's centre lay within
  3 cm of the closing point horizontally, in I_0 or at the close (closed beside or on
  the edge of it, or pushed it away);
- ``empty``: nothing touched the fingers and no object's centre came within 3 cm.

A finger touching an object is not a grasp (one finger often grazes an object whose
centre lies centimetres away), hence the pinch. Every attempt, success or failure, is also
flagged ``disturbed`` when the object nearest the closing point at the last image (I_T,
taken just before the close) lay more than 1 cm away horizontally in I_0: the arm moved
it before the fingers closed.

``--ceiling K``: before each attempt, K scripted grasps are tried from the cell's state
at that moment: an object's centre plus N(0, 2.5 cm) horizontally at the table height, a
uniform yaw; above it at the pregrasp height, down, close, lift, out of view, settle;
success is an object held (the simulator's truth). They are aimed with the simulator's
truth (:meth:`handeye.sim.arm.Arm.drive` takes the true goal, as ``SimCell.move_to``
passes it after undoing the kinematic error), with no actuation bias or noise: the
true gripper lands on the target, and no draw of the cell's random generator is taken.
They run on a twin of the cell (:class:`Twin`), the real cell's state restored there from
a file before each, so the real attempts are exactly those of a run without
``--ceiling``. Per method: how often any of the K succeeds (best of K), the mean single
grasp, and the ceiling's failure rate, 1 - best of K.

Prints one JSON document; ``--out`` keeps every attempt's row; the Markdown table
(a row per method: failures, then each cause) goes to stderr or to ``--table``.

    .venv/bin/python benchmarks/diagnostics/failures.py [--methods servo,random]
        [--checkpoint models/handeye-cpu.pt] [--objects train|novel] [--seed 1]
        [--attempts 100] [--ceiling K] [--set KEY=VALUE] [--out ROWS.json]
        [--table TABLE.md]

``--set`` sets any key of the evaluation's config (``EvaluationConfig``), e.g.
``first_robot=0`` (the fleet's robots instead of the held-out ones).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike
from servo_trace import add_session_arguments, session_plan

from handeye.baselines.policies import METHODS, NEEDS_NETWORK, Method
from handeye.evaluate.config import EvaluationConfig
from handeye.evaluate.protocols import Outcome, Session, derive_seed, evaluated_policy, run_session
from handeye.geometry import FloatArray
from handeye.model.checkpoint import resolve_checkpoint
from handeye.model.predictor import GraspPredictor
from handeye.report import markdown_table
from handeye.rollout.episode import run_attempt
from handeye.rollout.policy import Policy
from handeye.rollout.success import DetectorConfig
from handeye.sim.arm import FINGERS, TIPS
from handeye.sim.cell import SimCell

CAUSES = ("empty", "beside", "too_high", "lost_at_lift", "dropped", "other")
NEAR = 0.03  # m: an object's centre this near the closing point was beside it
HIGH = 0.02  # m: fingers closed this far above the table height were stopped short
MOVED = 0.01  # m: the nearest object moved this far between I_0 and the close
PROBE_SPREAD = 0.025  # m: the scripted grasps' spread about an object's centre
#: the finger links: each finger's, from its joint to its tip (the fixed base between)
LEFT_FINGER, RIGHT_FINGER = range(FINGERS[0], FINGERS[1]), range(FINGERS[1], TIPS[1] + 1)
CEILING_KEY = 3  # derive_seed's key for the scripted grasps (protocols use 1 and 2)


@dataclass
class Closing:
    """What the simulator showed when the gripper closed: the objects touching the left
    and the right finger, the true gripper pose, the table height, every object's
    position; and, once lifted, the objects still touching a finger and the one held (an
    object touching the arm, clear of the bin floor: :meth:`SimCell.held_object`)."""

    left: list[str]
    right: list[str]
    pose: list[float]
    table_height: float
    objects: dict[str, list[float]]
    after_lift: list[str] | None = None
    held_after_lift: str | None = None


class Witness:
    """A cell as a :class:`Robot`, every call forwarded to it; at the close and the lift
    it records what the simulator shows (:class:`Closing`), which the robot's readings
    and images cannot tell."""

    def __init__(self, cell: SimCell) -> None:
        self.cell = cell
        self.closing: Closing | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.cell, name)

    def close_gripper(self) -> None:
        cell = self.cell
        cell.close_gripper()
        left, right = finger_contacts(cell)
        pose = [float(x) for x in cell.true_pose()]
        self.closing = Closing(left, right, pose, cell.table_height, cell.object_positions())

    def lift(self, height: float) -> FloatArray:
        reached = self.cell.lift(height)
        closing = self.closing
        if closing is not None and closing.after_lift is None:
            closing.after_lift = sorted(set().union(*finger_contacts(self.cell)))
            closing.held_after_lift = self.cell.held_object()
        return reached


def finger_contacts(cell: SimCell) -> tuple[list[str], list[str]]:
    """The objects in contact with the left finger's links and with the right one's now
    (the simulator's contact list; :meth:`SimCell.held_object` looks at the whole arm
    and the object's height instead)."""
    names = {body: name for name, body in cell.world.objects.items()}
    points = cell.client.getContactPoints(bodyA=cell.arm.body)
    touching = [(p[3], names[p[2]]) for p in points if p[2] in names]
    return (
        sorted({name for link, name in touching if link in LEFT_FINGER}),
        sorted({name for link, name in touching if link in RIGHT_FINGER}),
    )


def classify(
    pinched: bool,
    touched: bool,
    held_after_lift: bool,
    height: float,
    nearest: float,
    success: bool = False,
) -> str | None:
    """A failed attempt's cause (None for a success), from plain values: whether objects
    touched both fingers at the close (``pinched``) or either (``touched``), whether one
    was held after the lift; how far above the table height the fingers closed (m); the
    nearest object centre's horizontal distance from the closing point (m). The rules
    are the module docstring's, in its order."""
    if success:
        return None
    if held_after_lift:
        return "dropped" if pinched else "other"
    if pinched:
        return "lost_at_lift"
    if height > HIGH:
        return "too_high"
    return "beside" if touched or nearest <= NEAR else "empty"


def nearest_distance(objects: dict[str, list[float]], point: ArrayLike) -> float:
    """The horizontal distance (m) from ``point`` to the nearest object's centre (inf
    for an empty bin)."""
    if not objects:
        return math.inf
    xy = np.array(list(objects.values()), np.float64).reshape(-1, 3)[:, :2]
    return float(np.linalg.norm(xy - np.asarray(point, np.float64)[:2], axis=1).min())


def disturbed(
    before: dict[str, list[float]], after: dict[str, list[float]], point: ArrayLike
) -> bool:
    """Whether the object nearest ``point`` in ``after`` had moved more than
    :data:`MOVED` horizontally since ``before`` (objects by name)."""
    common = [n for n in after if n in before]
    if not common:
        return False
    here = np.asarray(point, np.float64)[:2]
    name = min(common, key=lambda n: float(np.linalg.norm(np.array(after[n][:2]) - here)))
    return bool(np.linalg.norm(np.subtract(after[name][:2], before[name][:2])) > MOVED)


def scripted_grasp(
    cell: SimCell, target: FloatArray, pregrasp: float, detector: DetectorConfig
) -> bool:
    """One grasp at ``target`` (x, y, z, yaw, where the true gripper goes): above it at
    ``pregrasp``, down, close, lift, out of view, settle, as an attempt ends; success is
    an object held (the simulator's truth)."""
    above = target.copy()
    above[2] += pregrasp
    cell.open_gripper()
    cell.arm.drive(above, noisy=False)
    cell.arm.drive(target, noisy=False)
    cell.close_gripper()
    cell.lift(detector.lift_height)
    cell.move_out_of_view()
    cell.wait(detector.settle_wait)
    return cell.held_object() is not None


class Twin:
    """A second cell of the same robot, on which the scripted grasps of ``--ceiling``
    run from the real cell's state (saved to a file, restored here before each grasp),
    so the real cell is never touched. Restoring the real cell's own saved state after
    a grasp would not do: Bullet's saved state leaves out some of what its physics
    depends on (the objects' sleeping states, for one), and the attempt that follows
    would take a different course from the one it takes without the grasps."""

    def __init__(self, cell: SimCell, folder: Path) -> None:
        self.cell = cell
        self.twin = SimCell(cell.robot_id, cell.config)
        self.path = str(folder / f"robot-{cell.robot_id}.bullet")

    def synced(self) -> bool:
        """Whether the twin holds the cell's objects as the same bodies (refilled when
        the cell's objects changed), which restoring a saved state needs."""
        objects = self.cell.world.objects
        if self.twin.world.objects != objects:
            self.twin.fill(list(objects), seed=0)
        return self.twin.world.objects == objects

    def best_of(
        self, k: int, rng: np.random.Generator, config: EvaluationConfig
    ) -> list[bool] | None:
        """K scripted grasps near the cell's objects (:func:`scripted_grasp`), each from
        the cell's state now; None when the twin cannot hold that state."""
        cell, twin = self.cell, self.twin
        names = cell.object_names()
        if k <= 0 or not names:
            return []
        if not self.synced():
            return None
        centres = np.array([cell.object_position(n) for n in names])
        cell.client.saveBullet(self.path)
        out: list[bool] = []
        for _ in range(k):
            twin.client.restoreState(fileName=self.path)
            twin.arm.set_motors(cell.arm.motors())  # the arm's, not in Bullet's state
            xy = centres[rng.integers(len(names)), :2] + rng.normal(0.0, PROBE_SPREAD, 2)
            yaw = rng.uniform(-np.pi / 2, np.pi / 2)
            target = cell.workspace.clip([*xy, cell.table_height, yaw])
            pregrasp, detector = config.pregrasp_height, config.attempt.detector
            out.append(scripted_grasp(twin, target, pregrasp, detector))
        return out

    def close(self) -> None:
        self.twin.close()


def attempt_row(
    success: bool,
    closing: Closing,
    truth: list[dict[str, list[float]]],
    last_pose: FloatArray,
    held: str | None,
) -> dict[str, Any]:
    """One attempt's row: its cause and flags, and the values they come from."""
    point = closing.pose
    nearest = min(nearest_distance(truth[0], point), nearest_distance(closing.objects, point))
    height = closing.pose[2] - closing.table_height
    pinched, touched = bool(closing.left and closing.right), bool(closing.left or closing.right)
    after = closing.held_after_lift is not None
    return {
        "success": success,
        "cause": classify(pinched, touched, after, height, nearest, success),
        "disturbed": disturbed(truth[0], truth[-1], last_pose),
        "left": closing.left,
        "right": closing.right,
        "after_lift": closing.after_lift,
        "held_after_lift": closing.held_after_lift,
        "held": held,
        "closing_height": height,
        "nearest_centre": nearest,
        "closing_pose": closing.pose,
    }


def run_method(
    method: Method,
    policy: Policy,
    config: EvaluationConfig,
    sessions: list[Session],
    ceiling: int,
) -> list[dict[str, Any]]:
    """Every attempt of ``method``'s sessions, witnessed, with ``ceiling`` scripted grasps
    before each: one row an attempt."""
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as folder:
        for session in sessions:
            rows += run_witnessed(method, policy, config, session, ceiling, Path(folder))
    return rows


def run_witnessed(
    method: Method,
    policy: Policy,
    config: EvaluationConfig,
    session: Session,
    ceiling: int,
    folder: Path,
) -> list[dict[str, Any]]:
    """One session's attempts, witnessed, each after ``ceiling`` scripted grasps on a
    twin of the cell (:class:`Twin`, none without them)."""
    rows: list[dict[str, Any]] = []
    cell = SimCell(session.robot_id, config.cell_config())
    witness = Witness(cell)
    twin = Twin(cell, folder) if ceiling else None

    def attempt(rng: np.random.Generator) -> Outcome:
        k = len(rows)
        probe_rng = np.random.default_rng(derive_seed(config.seed, CEILING_KEY, session.index, k))
        tries = twin.best_of(ceiling, probe_rng, config) if twin is not None else []
        witness.closing = None
        att = run_attempt(witness, policy, rng, config.attempt, cell.held_object, cell)
        d = att.detection
        assert witness.closing is not None and att.truth is not None
        assert att.true_poses is not None
        row = attempt_row(
            bool(d.lifted_truth), witness.closing, att.truth, att.true_poses[-1], d.held_name
        )
        rows.append(
            {"method": method, "session": session.index, "attempt": k, **row, "ceiling": tries}
        )
        return Outcome(d.success, d.lifted_truth, d.held_name)

    try:
        run_session(method, session, cell, attempt, config.success, cell.maintain)
    finally:
        cell.close()
        if twin is not None:
            twin.close()
    return rows


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """A method's failures by cause, how often the nearest object was disturbed among
    successes and failures, and the ceiling's figures if grasps were scripted."""
    ok = [r for r in rows if r["success"]]
    failed = [r for r in rows if not r["success"]]
    out: dict[str, Any] = {
        "attempts": len(rows),
        "failures": len(failed),
        "by_cause": {c: sum(r["cause"] == c for r in failed) for c in CAUSES},
        "disturbed": {
            "successes": _rate([r["disturbed"] for r in ok]),
            "failures": _rate([r["disturbed"] for r in failed]),
        },
    }
    tried = [r["ceiling"] for r in rows if r["ceiling"]]
    if tried:
        out["ceiling"] = {
            "attempts": len(tried),
            "k": max(map(len, tried)),
            "best_of_k": _rate([any(t) for t in tried]),
            "single_grasp": _rate([x for t in tried for x in t]),
            "failure_rate": _rate([not any(t) for t in tried]),
            "not_tried": sum(r["ceiling"] is None for r in rows),  # the twin fell out of step
        }
    return out


def table(results: dict[str, dict[str, Any]]) -> str:
    """The Markdown table: a row per method, its failures, then each cause (and the
    ceiling's failure rate when grasps were scripted)."""
    ceiling = any("ceiling" in r for r in results.values())
    header: list[object] = ["method", "failures", *CAUSES]
    rows = [header + (["ceiling failures (best of K)"] if ceiling else [])]
    for method, r in results.items():
        row: list[object] = [method, f"{r['failures']}/{r['attempts']}"]
        row += [r["by_cause"][c] for c in CAUSES]
        if ceiling:
            c = r.get("ceiling")
            row.append(f"{c['failure_rate']:.2f} (K={c['k']})" if c else "-")
        rows.append(row)
    return markdown_table(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", default="servo", help=f"comma-separated, of {list(METHODS)}")
    add_session_arguments(ap, objects="novel")
    ap.add_argument("--ceiling", type=int, default=0, metavar="K", help="scripted grasps")
    ap.add_argument("--table", default=None, help="write the Markdown table here, not stderr")
    a = ap.parse_args()
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    if not methods or any(m not in METHODS for m in methods):
        ap.error(f"--methods: expected some of {list(METHODS)}, got {a.methods!r}")
    if a.ceiling < 0:
        ap.error("--ceiling: expected K >= 0")
    config, settings, sessions = session_plan(ap, a, methods)
    scorer = None
    if any(m in NEEDS_NETWORK for m in methods):
        scorer = GraspPredictor.from_checkpoint(resolve_checkpoint(a.checkpoint))
    rows: list[dict[str, Any]] = []
    results: dict[str, dict[str, Any]] = {}
    for name in methods:
        method = cast(Method, name)
        policy = evaluated_policy(method, scorer if method in NEEDS_NETWORK else None, config)
        found = run_method(method, policy, config, sessions, a.ceiling)
        rows += found
        results[method] = summary(found)
    if a.out:
        Path(a.out).write_text(json.dumps(rows))
    markdown = table(results)
    if a.table:
        Path(a.table).write_text(markdown)
    else:
        print(markdown, file=sys.stderr)
    result = {
        "objects": a.objects,
        "seed": a.seed,
        "set": settings,
        "first_robot": config.first_robot,
        "ceiling_k": a.ceiling,
        "methods": results,
    }
    print(json.dumps(result, indent=2))
    return 0


def _rate(flags: list[bool]) -> float | None:
    return float(np.mean(flags)) if flags else None


if __name__ == "__main__":
    raise SystemExit(main())
