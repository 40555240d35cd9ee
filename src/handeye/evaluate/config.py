"""Typed configuration of an evaluation: methods, protocols, conditions, seeds.

Everything that changes a result is here and is written next to it (``evaluation.json``);
``workers`` and ``ray_address`` only change where the work runs, never what it computes.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from handeye.baselines.handeng import RETIRED_KEYS as HANDENG_RETIRED
from handeye.baselines.handeng import DepthSensorConfig, HandEngConfig
from handeye.baselines.open_loop import OpenLoopConfig
from handeye.baselines.policies import METHODS, Method
from handeye.config import Config, config_over, drop_retired, load_config
from handeye.model.config import Inference
from handeye.rollout.episode import AttemptConfig
from handeye.servo.servo import RETIRED_KEYS as SERVO_RETIRED
from handeye.servo.servo import ServoConfig
from handeye.sim.config import CellConfig, ObjectsConfig, Range

Protocol = Literal["without", "with"]
PROTOCOLS: tuple[Protocol, ...] = ("without", "with")
Condition = Literal["camera", "push", "actuation", "depth-sensor"]
CONDITIONS: tuple[Condition, ...] = ("camera", "push", "actuation", "depth-sensor")

EVALUATION_FORMAT_VERSION = 1

#: the first robot id of an evaluation by default: robots 100.. are in no recipe's
#: training fleet (fleets use ids 0..R-1, 14 at most), so a headline figure measures
#: cameras, lighting, bins and kinematic errors the network never saw
HELD_OUT_FIRST_ROBOT = 100
#: evaluation seeds: design seeds (0..99) for tuning and diagnostics; report seeds, fixed
#: before the changes they judge, for the README's and BENCHMARKS.md's headline figures
#: alone (``make demo`` runs the first)
REPORT_SEEDS: tuple[int, ...] = (1000, 1001, 1002)


class WithReplacementConfig(Config):
    """Grasping with replacement: a grasped object is dropped back into the bin."""

    attempts: int = Field(100, ge=1)
    #: the attempts are split into sessions of this many, each a fresh bin fill on the
    #: next robot, so they can run in parallel (the split never depends on the workers)
    session_attempts: int = Field(10, ge=1)
    objects: int = Field(15, ge=1, le=40)


class WithoutReplacementConfig(Config):
    """Grasping without replacement: grasped objects are taken out of the bin.

    15 objects per bin: 30 attempts can clear it (a method that fails a third of the time
    empties it around attempt 23); 25 (about what the paper's bin held: its servo cleared
    it in 30 attempts with 17.5% failures) no longer fit in the simulated tray.
    """

    repetitions: int = Field(4, ge=1)
    attempts: int = Field(30, ge=1)
    objects: int = Field(15, ge=1, le=40)
    #: failure rates over the first N attempts of every repetition
    windows: tuple[int, ...] = (10, 20, 30)

    @model_validator(mode="after")
    def _windows(self) -> WithoutReplacementConfig:
        w = self.windows
        if not w or list(w) != sorted(set(w)) or w[0] < 1 or w[-1] > self.attempts:
            raise ValueError(
                f"without_replacement.windows: expected increasing values in 1..{self.attempts}"
                f" (attempts), got {w}"
            )
        return self


class PushConfig(Config):
    """Objects pushed during the grasp: before decision ``at_step`` an object in the bin
    gets a horizontal velocity in a random direction (1 m/s moves one 1-5 cm); an attempt
    that closes earlier is pushed before its close executes."""

    at_step: int = Field(1, ge=0)
    speed: float = Field(1.0, gt=0.0)
    target: Literal["nearest", "random"] = "nearest"


class CameraShiftConfig(Config):
    """Camera poses outside the training variation: position offsets drawn from these
    ranges, beyond the training ranges' upper ends on every axis (defaults: training
    ranges (-0.08, 0.08), (-0.10, 0.10), (-0.06, 0.06))."""

    camera_position: tuple[Range, Range, Range] = ((0.08, 0.14), (0.10, 0.18), (0.06, 0.10))


class ConditionsConfig(Config):
    """Conditions beyond the paper; the defaults are the paper's (none)."""

    camera: CameraShiftConfig | None = None
    push: PushConfig | None = None
    #: multiplies the per-robot actuation bias, the per-move noise and the kinematic
    #: error the arm cannot sense ("actuation": 2)
    actuation_scale: float = Field(1.0, gt=0.0)
    #: the hand-engineered planner reads its depth through this sensor's errors instead of
    #: the simulator's exact depth ("depth-sensor"; the other methods see RGB only)
    depth_sensor: DepthSensorConfig | None = None

    @classmethod
    def from_names(cls, names: list[Condition]) -> ConditionsConfig:
        """The conditions named on the command line, each with its default setting."""
        unknown = [n for n in names if n not in CONDITIONS]
        if unknown:
            raise ValueError(f"condition: expected some of {list(CONDITIONS)}, got {unknown}")
        return cls(
            camera=CameraShiftConfig() if "camera" in names else None,
            push=PushConfig() if "push" in names else None,
            actuation_scale=2.0 if "actuation" in names else 1.0,
            depth_sensor=DepthSensorConfig() if "depth-sensor" in names else None,
        )

    def names(self) -> list[str]:
        out = [n for n in ("camera", "push") if getattr(self, n) is not None]
        out += ["depth-sensor"] if self.depth_sensor is not None else []
        return out + ([f"actuation x{self.actuation_scale:g}"] if self.actuation_scale != 1 else [])


def _novel_cell() -> CellConfig:
    return CellConfig(objects=ObjectsConfig(set="novel", per_bin=0, swap_every=0))


class EvaluationConfig(Config):
    """One evaluation: every method on the same sessions (robots, bin fills, seeds)."""

    methods: list[Method] = Field(default_factory=lambda: list(METHODS))
    protocols: list[Protocol] = Field(default_factory=lambda: list(PROTOCOLS))
    #: mixed into every session's bin fill and every attempt's seed
    seed: int = Field(0, ge=0)
    #: session k runs on robot ``first_robot + k mod robots``; the default robots are held
    #: out of every training fleet (:data:`HELD_OUT_FIRST_ROBOT`); 0: the fleet's first R
    robots: int = Field(4, ge=1)
    first_robot: int = Field(HELD_OUT_FIRST_ROBOT, ge=0, le=100_000)
    with_replacement: WithReplacementConfig = WithReplacementConfig()
    without_replacement: WithoutReplacementConfig = WithoutReplacementConfig()
    attempt: AttemptConfig = AttemptConfig(steps=10)
    #: objects.set is the evaluated set (novel by default); the bin's own upkeep (refills,
    #: swaps: objects.per_bin, objects.swap_every) is switched off during evaluation
    cell: CellConfig = Field(default_factory=_novel_cell)
    conditions: ConditionsConfig = ConditionsConfig()
    #: what counts as a success: the simulator's ground truth (an object lifted in the
    #: gripper) or the robot's own success detector (App. B), which can be fooled
    success: Literal["truth", "detector"] = "truth"
    servo: ServoConfig = ServoConfig()
    open_loop: OpenLoopConfig = OpenLoopConfig()
    hand_engineered: HandEngConfig = HandEngConfig()
    #: the planning baselines' pre-grasp height above the table (metres)
    pregrasp_height: float = Field(0.10, ge=0.0)
    #: network config keys set on the checkpoint's network for servo and open loop,
    #: options that act at inference only, e.g. ``{dense_tiebreak: 0}``
    model: dict[str, Any] = Field(default_factory=dict)
    #: how servo and open loop run the network (:class:`~handeye.model.GraspPredictor`):
    #: ``auto`` is bf16 where the CPU computes bfloat16 natively and fp32 elsewhere; their
    #: scores differ slightly, and with them the two methods' rates
    inference: Inference = "auto"
    #: parallel workers (Ray tasks, one cell each); 0 or 1: in this process
    workers: int = Field(0, ge=0)
    ray_address: str | None = None

    @field_validator("cell", mode="before")
    @classmethod
    def _novel_by_default(cls, value: Any) -> Any:
        """A cell given without objects.set evaluates the novel objects (not CellConfig's
        default, the training set)."""
        if isinstance(value, dict):
            value = {**value, "objects": {"set": "novel", **value.get("objects", {})}}
        return value

    @model_validator(mode="after")
    def _lists(self) -> EvaluationConfig:
        for name in ("methods", "protocols"):
            values = getattr(self, name)
            if not values or len(set(values)) != len(values):
                raise ValueError(f"{name}: expected a non-empty list without repeats, got {values}")
        return self

    def cell_config(self) -> CellConfig:
        """The cell every worker builds: the conditions applied, the bin's upkeep off."""
        data: dict[str, Any] = self.cell.model_dump()
        data["objects"].update(per_bin=0, swap_every=0)
        c = self.conditions
        if c.camera is not None:
            data["variation"]["camera_position"] = c.camera.camera_position
        for key in (
            "actuation_bias_xy",
            "actuation_noise_xy",
            "actuation_noise_yaw",
            "kinematic_error_xy",
        ):
            data["variation"][key] *= c.actuation_scale
        return CellConfig.model_validate(data)


#: the removed switches of the config's blocks (:func:`handeye.config.drop_retired`)
RETIRED_KEYS: dict[str, Any] = {"servo": SERVO_RETIRED, "hand_engineered": HANDENG_RETIRED}


def stored_evaluation(data: Mapping[str, Any], where: str) -> EvaluationConfig:
    """An evaluation config an earlier run recorded (an ``evaluation.json``'s): its
    removed switches dropped where they held the behaviour that remains, any other value
    refused (a :class:`~handeye.config.ConfigError` naming ``where`` and the key)."""
    kept = drop_retired(data, RETIRED_KEYS, where)
    return config_over(EvaluationConfig, kept, where=where)


def evaluation_config(path: str | Path | None = None, **overrides: object) -> EvaluationConfig:
    """An evaluation config from an optional YAML file plus dotted-key overrides."""
    return load_config(EvaluationConfig, path, **overrides)
