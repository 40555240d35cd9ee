"""Diagnostic: Table 1's with-replacement sessions of one method, every attempt traced.

Runs the sessions ``handeye evaluate --protocol with`` runs for one method and seed (the
same attempts: the figures equal the evaluation's), and records for every attempt where
the gripper closed, how far that is from the nearest object's centre (the simulator's
ground truth, taken with the last image) and, for the servo, each decision's branch and
its two scores; and how many centimetres of the table a pixel covers on each robot.
Prints one JSON document: successes, the attempts grouped by how many moves came before
the close, success by closing distance, and how often CEM's best
score sits at the network's highest output; ``--out`` keeps the rows.

    .venv/bin/python benchmarks/diagnostics/servo_trace.py [--method servo]
        [--checkpoint models/handeye-cpu.pt] [--objects train|novel] [--seed 1]
        [--attempts 100] [--model KEY=VALUE] [--ties first|latest] [--random-yaw]
        [--planner-pick highest|random|lowest]
        [--move-first] [--servo-yaw network|random|planner] [--oracle-pixels]
        [--oracle-head [--oracle-target centres|planner]] [--condition NAME]
        [--push-speed M/S]
        [--set KEY=VALUE] [--out ROWS.json]

``--model`` sets network config keys at inference (e.g. ``dense_tiebreak=0``);
``--ties latest`` makes CEM's latest iteration win ties at the best score (its argmax
takes the first otherwise); ``--random-yaw`` replaces the hand-engineered grasp's yaw
by a uniform one (how much the yaw buys); ``--planner-pick`` makes the planner grasp a
uniformly drawn graspable object, or the lowest, instead of the highest (how much its
choice of object buys); ``--move-first`` makes the servo execute v*
where its first decision would close from the start pose; ``--servo-yaw`` replaces the
yaw of every servo target by a uniform one or by the planner's grasp yaw for the object
segmented in I_0's depth nearest the target (how much a yaw-aware head could buy);
``--oracle-pixels`` replaces
the pointer network's forward model by the camera calibration (the true pixel of every
command), what a perfect forward model would buy; ``--oracle-head`` replaces the whole
network by the simulator's ground truth (a command scores by how near its end's table
point lies to an object's centre), what a perfect head would buy the servo and open loop;
with ``--oracle-target planner`` to the planner's grasp point instead, what closing the
loop buys a grasp chosen as the planner chooses.
``--condition`` applies one of ``handeye evaluate``'s conditions (``camera``, ``push``,
``actuation``), as it does; ``--push-speed`` sets the push's speed; ``--set`` sets any
key of the evaluation's config (``EvaluationConfig``), e.g. ``servo.close_ratio=0.95`` or
``cell.variation.kinematic_error_xy=0`` (the arm's kinematic error, which it cannot
sense). Closing distances and the oracles use where the gripper truly is.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from handeye.baselines.handeng import (
    GraspObject,
    HandEngConfig,
    find_objects,
    grasp_pose,
    graspable_objects,
    plan_grasp,
    scene_points,
)
from handeye.baselines.policies import METHODS, HandEngineeredPolicy, depth_out_of_view
from handeye.config import ConfigError, config_over, parse_overrides
from handeye.data.dataset import pose_pixels
from handeye.evaluate.conditions import PushDuringGrasp
from handeye.evaluate.config import CONDITIONS, ConditionsConfig, EvaluationConfig
from handeye.evaluate.protocols import (
    Outcome,
    Session,
    evaluated_policy,
    plan_sessions,
    run_session,
)
from handeye.geometry import apply_motion, decode_motion, project
from handeye.model.checkpoint import resolve_checkpoint
from handeye.model.predictor import GraspPredictor
from handeye.robot import Robot
from handeye.rollout.episode import run_attempt
from handeye.rollout.policy import Action, Policy
from handeye.servo.servo import ServoPolicy, ServoStep
from handeye.sim.cell import SimCell
from handeye.sim.objects import object_name, object_set

DISTANCE_BINS = (0.0, 0.02, 0.03, 0.05, np.inf)


class LatestWinsTies:
    """A scorer whose later calls win exact ties: CEM scores one iteration per call."""

    def __init__(self, scorer: GraspPredictor) -> None:
        self.scorer, self.calls = scorer, 0

    def score(
        self, i0: NDArray[np.uint8], it: NDArray[np.uint8], motions: NDArray[np.float32]
    ) -> NDArray[np.floating]:
        self.calls += 1
        return np.asarray(self.scorer.score(i0, it, motions), np.float64) + 1e-9 * self.calls


@dataclass
class MoveFirst:
    """The servo, but its first decision never closes: it executes v* instead."""

    servo: ServoPolicy

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action:
        action = self.servo.act(robot, i0, it, step, rng)
        info = action.info
        if step or not action.close or not isinstance(info, ServoStep) or info.cem is None:
            return action
        target = apply_motion(info.pose, info.cem.best_motion)
        return Action(target, False, dataclasses.replace(info, branch="move", target=target))


@dataclass
class OraclePixels:
    """Any policy on the pointer network, with the network's forward model replaced by
    the camera calibration before each decision: the true pixel of every command (an
    upper bound on what a better forward model buys; the simulator's labels, never an
    input of the network itself)."""

    policy: Policy
    scorer: GraspPredictor

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action:
        extra = robot.calibration().to_extra()
        pose = getattr(robot, "true_pose", robot.pose)()  # where the camera sees it

        def locate(features: object, motions: torch.Tensor) -> torch.Tensor:
            goals = apply_motion(pose, decode_motion(motions[0].float().cpu().numpy()))
            uv = np.nan_to_num(pose_pixels(goals, extra) * 2 - 1)
            return torch.from_numpy(uv).to(motions)[None]

        self.scorer.net.locate = locate  # type: ignore[method-assign]
        return self.policy.act(robot, i0, it, step, rng)


class OracleHead:
    """A scorer from the simulator's ground truth, not a network: each command scores
    ``0.05 + 0.9 exp(-(d / scale)^2)``, ``d`` the horizontal distance from its end to the
    nearest object's centre now. Its policy must set ``robot`` before each decision
    (:class:`WithRobot`), and each session its ``cell``, whose objects it reads."""

    def __init__(self, scale: float = 0.02) -> None:
        self.scale = scale
        self.robot: Any = None
        self.cell: SimCell | None = None

    def look(self, robot: Robot, step: int) -> None:
        """Told the robot before each decision (nothing to do for the centres)."""

    def score(
        self, i0: NDArray[np.uint8], it: NDArray[np.uint8], motions: NDArray[np.float32]
    ) -> NDArray[np.floating]:
        assert self.robot is not None and self.cell is not None
        here = self.cell.true_pose()  # as the camera sees it
        goals = apply_motion(here, decode_motion(motions))
        objects = np.array(list(self.cell.object_positions().values())).reshape(-1, 3)
        d = np.linalg.norm(goals[:, None, :2] - objects[None, :, :2], axis=2).min(axis=1)
        return 0.05 + 0.9 * np.exp(-((d / self.scale) ** 2))


class PlannerOracle(OracleHead):
    """:class:`OracleHead` aimed at the hand-engineered planner's grasp point instead of
    every object's centre: ``d`` the distance from a command's end to the centre of the
    footprint the planner would grasp, planned once on I_0's depth (the calibration
    known). What the servo's closed loop buys a grasp chosen as the planner chooses.
    Its robot must be a :class:`FirstDepth`; with no graspable object, every command
    scores alike."""

    def __init__(self, config: HandEngConfig, scale: float = 0.02) -> None:
        super().__init__(scale)
        self.config = config
        self.goal: NDArray[np.float64] | None = None

    def look(self, robot: Robot, step: int) -> None:
        if step == 0:
            assert isinstance(robot, FirstDepth) and robot.depth is not None
            ws, table = robot.workspace, robot.table_height
            g = plan_grasp(robot.depth, robot.calibration(), ws, table, self.config)
            self.goal = None if g is None else g.pose[:2].copy()

    def score(
        self, i0: NDArray[np.uint8], it: NDArray[np.uint8], motions: NDArray[np.float32]
    ) -> NDArray[np.floating]:
        assert self.cell is not None
        if self.goal is None:
            return np.full(len(motions), 0.5)
        goals = apply_motion(self.cell.true_pose(), decode_motion(motions))
        d = np.linalg.norm(goals[:, :2] - self.goal[None], axis=1)
        return 0.05 + 0.9 * np.exp(-((d / self.scale) ** 2))


@dataclass
class WithRobot:
    """Any policy whose :class:`OracleHead` is told the robot before each decision."""

    policy: Policy
    oracle: OracleHead

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action:
        self.oracle.robot = robot
        self.oracle.look(robot, step)
        return self.policy.act(robot, i0, it, step, rng)


class FirstDepth:
    """A cell as a :class:`Robot`, every call forwarded to it; keeps the first depth image
    it is asked for (I_0's, taken with the arm out of view)."""

    def __init__(self, cell: SimCell) -> None:
        self.cell = cell
        self.depth: NDArray[np.floating] | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.cell, name)

    def observe(self, depth: bool = False) -> Any:
        obs = self.cell.observe(depth)
        if depth and self.depth is None:
            self.depth = obs.depth
        return obs


@dataclass
class YawOverride:
    """Any policy with the yaw of every target replaced: ``random``, uniform (from a
    generator of its own, so that the policy's draws stay as they were); ``planner``, the
    hand-engineered grasp's yaw for the object segmented in I_0's depth (the calibration
    known) whose footprint centre lies nearest the target, where one lies within 5 cm.
    Its robot must be a :class:`FirstDepth`."""

    policy: Policy
    mode: str
    config: HandEngConfig
    seed: int = 0

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng([self.seed, 0x9A3])
        self.objects: list[GraspObject] = []

    def act(
        self,
        robot: Robot,
        i0: NDArray[np.uint8],
        it: NDArray[np.uint8],
        step: int,
        rng: np.random.Generator,
    ) -> Action:
        action = self.policy.act(robot, i0, it, step, rng)
        target = np.array(action.target, np.float64)
        if self.mode == "random":
            target[3] = self.rng.uniform(-np.pi, np.pi)
        else:
            if step == 0:
                assert isinstance(robot, FirstDepth) and robot.depth is not None
                args = (robot.workspace, robot.table_height, self.config)
                points = scene_points(robot.depth, robot.calibration(), *args)
                self.objects = find_objects(points, *args)
            near = [o for o in self.objects if np.hypot(*(o.centre - target[:2])) < 0.05]
            if near:
                obj = min(near, key=lambda o: float(np.hypot(*(o.centre - target[:2]))))
                target[3] = grasp_pose(obj, robot.workspace, robot.table_height, self.config)[3]
        return Action(target, action.close, action.info)


@dataclass
class PlannerVariant(HandEngineeredPolicy):
    """The hand-engineered planner with its choices changed: ``pick`` which graspable
    object (``highest``, the planner's; ``random``, uniform among those it segments;
    ``lowest``); ``random_yaw``, the grasp at a uniform yaw instead of across the short
    side. How much each of the planner's choices buys."""

    pick: str = "highest"
    random_yaw: bool = False

    def plan(
        self, robot: Robot, i0: NDArray[np.uint8], it: NDArray[np.uint8], rng: np.random.Generator
    ) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        if self.pick == "highest":
            grasp, scores = super().plan(robot, i0, it, rng)
        else:
            depth = depth_out_of_view(robot, "PlannerVariant")
            ws, table = robot.workspace, robot.table_height
            objects = graspable_objects(depth, robot.calibration(), ws, table, self.config)
            grasp, scores = None, None
            if objects:
                if self.pick == "lowest":
                    chosen = min(objects, key=lambda o: o.top)
                else:
                    chosen = objects[int(rng.integers(len(objects)))]
                grasp = grasp_pose(chosen, ws, table, self.config)
        if grasp is not None and self.random_yaw:
            grasp = grasp.copy()
            grasp[3] = rng.uniform(-np.pi, np.pi)
        return grasp, scores


def summary(rows: list[dict[str, Any]], ceiling: float | None) -> dict[str, Any]:
    ok = np.array([r["success"] for r in rows], bool)
    dist = np.array([r["distance"] for r in rows])
    moves = Counter(r["moves_before_close"] for r in rows)
    out: dict[str, Any] = {
        "successes": int(ok.sum()),
        "attempts": len(rows),
        "median_distance_m": float(np.median(dist)),
        "by_moves_before_close": {
            str(k): {
                "attempts": n,
                "success": float(ok[[r["moves_before_close"] == k for r in rows]].mean()),
            }
            for k, n in sorted(moves.items())
        },
        "by_distance_m": {},
    }
    for lo, hi in itertools.pairwise(DISTANCE_BINS):
        m = (dist >= lo) & (dist < hi)
        out["by_distance_m"][f"[{lo}, {hi})"] = {
            "attempts": int(m.sum()),
            "success": float(ok[m].mean()) if m.any() else None,
        }
    best = [d["score_best"] for r in rows for d in r["decisions"] if d["score_best"] is not None]
    if best and ceiling is not None:
        out["score_best_at_ceiling"] = float(np.mean(np.isclose(best, ceiling, rtol=0, atol=1e-6)))
        out["ceiling"] = ceiling
    return out


def head_ceiling(scorer: GraspPredictor) -> float | None:
    """A pointer network's ReLU head: sigmoid of the success MLP's output bias, its
    output with every hidden unit off (None for other networks)."""
    success = getattr(scorer.model, "success", None)
    if success is None:
        return None
    return float(torch.sigmoid(success[-1].bias.detach()))


def add_session_arguments(ap: argparse.ArgumentParser, objects: str) -> None:
    """The flags that pick Table 1's with-replacement sessions and the network, and keep
    the rows (``failures.py`` takes them too): --checkpoint, --objects, --seed,
    --attempts, --set, --out."""
    ap.add_argument("--checkpoint", default="models/handeye-cpu.pt")
    ap.add_argument("--objects", default=objects, choices=["train", "novel"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--attempts", type=int, default=100, help="attempts (the protocol's 100)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an evaluation config key, e.g. servo.cem.init_std_fraction=0.15 or first_robot=0",
    )
    ap.add_argument("--out", default=None, help="write every attempt's row here (JSON)")


def session_plan(
    ap: argparse.ArgumentParser,
    a: argparse.Namespace,
    methods: list[str],
    conditions: dict[str, Any] | None = None,
) -> tuple[EvaluationConfig, dict[str, Any], list[Session]]:
    """The evaluation's config from :func:`add_session_arguments`' flags (``--set`` on
    top; a bad key is ``ap.error``), the ``--set`` keys, and its with-replacement
    sessions: the attempts ``handeye evaluate --protocol with`` runs."""
    try:
        settings = parse_overrides(a.set)
    except ConfigError as e:
        ap.error(f"--set: {e}")
    base: dict[str, Any] = {
        "methods": methods,
        "protocols": ["with"],
        "seed": a.seed,
        "with_replacement": {"attempts": a.attempts},
        "workers": 1,
        "cell": {"objects": {"set": a.objects}},
    }
    if conditions is not None:
        base["conditions"] = conditions
    try:
        config = config_over(EvaluationConfig, base, None, settings, where="--set")
    except ConfigError as e:
        ap.error(str(e))
    catalogue = [object_name(p) for p in object_set(a.objects)]
    sessions = [s for s in plan_sessions(config, catalogue) if s.protocol == "with"]
    return config, settings, sessions


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--method", default="servo", choices=METHODS)
    add_session_arguments(ap, objects="train")
    ap.add_argument("--model", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--ties", default="first", choices=["first", "latest"])
    ap.add_argument("--random-yaw", action="store_true")
    ap.add_argument(
        "--planner-pick",
        default="highest",
        choices=["highest", "random", "lowest"],
        help="the graspable object the planner grasps (its own choice: the highest)",
    )
    ap.add_argument("--move-first", action="store_true", help="the servo never closes first")
    ap.add_argument(
        "--servo-yaw",
        default="network",
        choices=["network", "random", "planner"],
        help="the servo's yaw: its own, uniform, or the planner's for the object nearest",
    )
    ap.add_argument(
        "--oracle-pixels", action="store_true", help="the calibration in place of the forward model"
    )
    ap.add_argument(
        "--oracle-head", action="store_true", help="the ground truth in place of the network"
    )
    ap.add_argument(
        "--oracle-target",
        default="centres",
        choices=["centres", "planner"],
        help="what --oracle-head aims at: every object's centre, or the planner's grasp point",
    )
    ap.add_argument("--condition", action="append", default=[], choices=list(CONDITIONS))
    ap.add_argument(
        "--push-speed", type=float, default=None, help="the push's speed, m/s (PushConfig: 1)"
    )
    a = ap.parse_args()
    try:
        changes = parse_overrides(a.model)
    except ConfigError as e:
        ap.error(f"--model: {e}")
    conditions = ConditionsConfig.from_names(a.condition).model_dump()
    if a.push_speed is not None:
        if conditions["push"] is None:
            ap.error("--push-speed: only with --condition push")
        conditions["push"]["speed"] = a.push_speed
    if (a.random_yaw or a.planner_pick != "highest") and a.method != "hand-engineered":
        ap.error("--random-yaw, --planner-pick: only with --method hand-engineered")
    config, settings, sessions = session_plan(ap, a, [a.method], conditions)
    if a.oracle_head and (a.method not in ("servo", "open-loop") or a.oracle_pixels):
        ap.error("--oracle-head: only with the servo or open loop, without --oracle-pixels")
    needs = a.method in ("servo", "open-loop") and not a.oracle_head
    scorer = (
        GraspPredictor.from_checkpoint(resolve_checkpoint(a.checkpoint), options=changes)
        if needs
        else None
    )
    ceiling = head_ceiling(scorer) if scorer is not None else None
    used: Any = LatestWinsTies(scorer) if scorer is not None and a.ties == "latest" else scorer
    if a.oracle_target != "centres" and not a.oracle_head:
        ap.error("--oracle-target: only with --oracle-head")
    oracle: OracleHead | None = None
    if a.oracle_head:
        planned = a.oracle_target == "planner"
        oracle = PlannerOracle(config.hand_engineered) if planned else OracleHead()
    policy: Policy = evaluated_policy(a.method, oracle or used, config)
    if a.move_first:
        if not isinstance(policy, ServoPolicy):
            ap.error("--move-first: only with --method servo")
        policy = MoveFirst(policy)
    if a.oracle_pixels:
        cfg = scorer.config if scorer is not None else None
        if (
            scorer is None
            or cfg is None
            or cfg.architecture != "pointer"
            or cfg.crop_size != cfg.image_size
        ):
            ap.error(
                "--oracle-pixels: only with the servo or open loop on a pointer network "
                "that sees the whole image (crop_size = image_size)"
            )
        policy = OraclePixels(policy, scorer)
    if oracle is not None:
        policy = WithRobot(policy, oracle)
    if a.servo_yaw != "network":
        if a.method != "servo":
            ap.error("--servo-yaw: only with --method servo")
        policy = YawOverride(policy, a.servo_yaw, config.hand_engineered, a.seed)
    if a.random_yaw or a.planner_pick != "highest":
        policy = PlannerVariant(
            config.pregrasp_height, config.hand_engineered, a.planner_pick, a.random_yaw
        )
    rows: list[dict[str, Any]] = []
    scale: dict[str, float] = {}
    for session in sessions:
        cell = SimCell(session.robot_id, config.cell_config())
        scale[str(session.robot_id)] = cm_per_pixel(cell)
        if oracle is not None:
            oracle.cell = cell
        pushed = config.conditions.push
        acting = policy if pushed is None else PushDuringGrasp(policy, cell, pushed)

        def attempt(
            rng: np.random.Generator,
            cell: SimCell = cell,
            index: int = session.index,
            acting: Policy = acting,
        ) -> Outcome:
            first = a.servo_yaw == "planner" or a.oracle_target == "planner"
            robot = FirstDepth(cell) if first else cell
            att = run_attempt(robot, acting, rng, config.attempt, cell.held_object, cell)
            assert att.truth is not None and att.true_poses is not None
            closing = att.true_poses[-1]  # where the gripper truly was
            objects = np.array(list(att.truth[-1].values())).reshape(-1, 3)
            branches = [d.branch for d in att.decisions]
            rows.append(
                {
                    "session": index,
                    "success": bool(att.detection.lifted_truth),
                    "distance": float(np.hypot(*(objects[:, :2] - closing[:2]).T).min()),
                    "moves_before_close": sum(b != "close" for b in branches),
                    "closing_pose": closing.tolist(),
                    "decisions": [
                        {
                            "branch": d.branch,
                            "score_close": _num(d, "score_close"),
                            "score_best": _num(d, "score_best"),
                        }
                        for d in att.decisions
                    ],
                }
            )
            d = att.detection
            return Outcome(d.success, d.lifted_truth, d.held_name)

        try:
            run_session(a.method, session, cell, attempt, config.success, cell.maintain)
        finally:
            cell.close()
    if a.out:
        with open(a.out, "w") as f:
            json.dump(rows, f)
    result = {
        "method": a.method,
        "objects": a.objects,
        "seed": a.seed,
        "model": changes,
        "ties": a.ties,
        "random_yaw": a.random_yaw,
        "planner_pick": a.planner_pick,
        "move_first": a.move_first,
        "servo_yaw": a.servo_yaw,
        "oracle_pixels": a.oracle_pixels,
        "oracle_head": a.oracle_head,
        "oracle_target": a.oracle_target,
        "conditions": config.conditions.names(),
        "push_speed": None if config.conditions.push is None else config.conditions.push.speed,
        "set": settings,
        "cm_per_pixel_by_robot": scale,
        **summary(rows, ceiling),
    }
    print(json.dumps(result, indent=2))
    return 0


def cm_per_pixel(robot: Robot) -> float:
    """Centimetres of the table per image pixel at the workspace's centre (mean of x, y)."""
    cal, ws = robot.calibration(), robot.workspace
    centre = (np.asarray(ws.low) + np.asarray(ws.high)) / 2
    points = np.array(
        [
            [centre[0] + dx, centre[1] + dy, robot.table_height]
            for dx, dy in ((0, 0), (0.05, 0), (0, 0.05))
        ]
    )
    uv, _ = project(points, cal.view, cal.intrinsics)
    return float(5.0 / np.linalg.norm(uv[1:] - uv[0], axis=1).mean())


def _num(decision: object, name: str) -> float | None:
    value = getattr(decision, name, None)
    return None if value is None else float(value)


if __name__ == "__main__":
    raise SystemExit(main())
