"""Evaluation protocols: sessions and seeds, failure counting with injected outcomes,
removal without replacement, Wilson intervals, the report, the perturbation wrapper, and
a tiny end-to-end evaluation in the simulated cell."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fakes import FakeRobot

from handeye.cli import main
from handeye.config import ConfigError
from handeye.evaluate import (
    ConditionsConfig,
    EvaluationConfig,
    Outcome,
    Rate,
    comparison_table,
    differences,
    evaluate,
    evaluation_config,
    failure_rates,
    markdown_table,
    newcombe_interval,
    plan_sessions,
    run_session,
    wilson_interval,
)
from handeye.evaluate.conditions import PushDuringGrasp
from handeye.evaluate.config import PushConfig, stored_evaluation
from handeye.evaluate.protocols import AttemptResult, Job, Session
from handeye.model import GraspPredictor
from handeye.rollout.policy import Action, Decision, RandomPolicy

CATALOGUE = [f"obj-{i:02d}" for i in range(20)]


@dataclass
class FakeBin:
    """A :class:`handeye.robot.Bin` that remembers what was filled and removed."""

    names: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    fills: int = 0

    def object_names(self) -> list[str]:
        return sorted(self.names)

    def held_object(self) -> str | None:
        return None

    def remove_object(self, name: str) -> None:
        self.names.remove(name)
        self.removed.append(name)

    def fill(self, names: list[str], seed: int) -> None:
        self.names, self.fills = list(names), self.fills + 1

    # the perturbation's needs
    pushed: list[tuple[str, np.ndarray]] = field(default_factory=list)

    def object_position(self, name: str) -> np.ndarray:
        return np.array([0.3 + 0.02 * CATALOGUE.index(name), 0.0, 0.0])

    def push_object(self, name: str, velocity: np.ndarray) -> None:
        self.pushed.append((name, np.asarray(velocity)))


def small_config(**overrides: object) -> EvaluationConfig:
    base: dict[str, object] = {
        "methods": ["random", "hand-engineered"],
        "with_replacement.attempts": 25,
        "with_replacement.session_attempts": 10,
        "with_replacement.objects": 5,
        "without_replacement.repetitions": 2,
        "without_replacement.attempts": 6,
        "without_replacement.objects": 4,
        "without_replacement.windows": [2, 6],
        "robots": 3,
    }
    base.update(overrides)
    return evaluation_config(**base)


def test_wilson_interval_matches_statsmodels() -> None:
    # statsmodels.stats.proportion.proportion_confint(k, n, method="wilson")
    assert wilson_interval(7, 10) == pytest.approx((0.3967781474611455, 0.8922087325936985))
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775327998628892), abs=1e-12)
    assert wilson_interval(35, 100) == pytest.approx((0.2636424824309753, 0.4474555670311203))
    # the ends are exact, so whiskers (rate - low, high - rate) are never negative
    for n in range(1, 50):
        assert wilson_interval(0, n)[0] == 0.0 and wilson_interval(n, n)[1] == 1.0
    with pytest.raises(ValueError, match="0 <= k <= n"):
        wilson_interval(3, 2)


def test_newcombe_interval_matches_statsmodels() -> None:
    # statsmodels.stats.proportion.confint_proportions_2indep(..., method="newcomb"); the
    # first is Newcombe's (1998) own example, 0.0524 to 0.3339
    assert newcombe_interval(56, 70, 48, 80) == pytest.approx((0.0524314724, 0.3338726540))
    assert newcombe_interval(112, 300, 110, 300) == pytest.approx((-0.0702305720, 0.0834532825))
    assert newcombe_interval(10, 10, 0, 20) == pytest.approx((0.6790860371, 1.0))


def test_the_servo_is_compared_with_each_baseline() -> None:
    rates = [
        Rate("servo", "with replacement", 20, 100),
        Rate("open-loop", "with replacement", 43, 100),
        Rate("random", "with replacement", 69, 100),
        Rate("random", "first 10", 27, 40),  # no servo in this column: nothing to compare
    ]
    found = differences(rates)
    assert [(d.against, d.column) for d in found] == [
        ("open-loop", "with replacement"),
        ("random", "with replacement"),
    ]
    assert found[0].difference == pytest.approx(-0.23)
    assert found[0].high < 0  # the servo fails less often, beyond the noise
    lo, hi = newcombe_interval(20, 100, 69, 100)
    table = comparison_table(rates)
    assert f"| random | -49.0 [{100 * lo:+.1f}, {100 * hi:+.1f}] |" in table
    assert comparison_table([r for r in rates if r.method != "servo"]) == ""


def test_sessions_are_method_independent_and_split_evenly() -> None:
    cfg = small_config()
    sessions = plan_sessions(cfg, CATALOGUE)
    again = plan_sessions(small_config(methods=["random"], workers=2), CATALOGUE)
    assert sessions == again  # methods and workers change nothing
    with_ = [s for s in sessions if s.protocol == "with"]
    without = [s for s in sessions if s.protocol == "without"]
    assert [len(s.attempt_seeds) for s in with_] == [10, 10, 5]
    # robots held out of every training fleet by default; first_robot 0: the fleet's
    assert [s.robot_id for s in with_] == [100, 101, 102]
    fleet = plan_sessions(small_config(first_robot=0), CATALOGUE)
    assert [s.robot_id for s in fleet if s.protocol == "with"] == [0, 1, 2]
    assert len(without) == 2 and all(len(s.objects) == 4 for s in without)
    assert all(len(set(s.objects)) == len(s.objects) for s in sessions)
    seeds = [x for s in sessions for x in s.attempt_seeds]
    assert len(set(seeds)) == len(seeds)
    assert plan_sessions(small_config(seed=1), CATALOGUE) != sessions


def scripted(outcomes: list[bool], bin: FakeBin) -> tuple[list[int], object]:
    """An attempt callable that succeeds as scripted, lifting the bin's first object."""
    calls: list[int] = []

    def attempt(rng: np.random.Generator) -> Outcome:
        ok = outcomes[len(calls)]
        calls.append(int(rng.integers(1 << 30)))
        held = bin.object_names()[0] if ok and bin.names else None
        return Outcome(detected=ok, truth=held is not None, held_name=held)

    return calls, attempt


def test_without_replacement_removes_exactly_the_grasped_objects() -> None:
    session = Session("without", 0, 0, ("a", "b", "c", "d"), 1, (11, 12, 13, 14, 15, 16))
    bin = FakeBin()
    _, attempt = scripted([True, False, True, False, True, True], bin)
    upkeep: list[int] = []
    results = run_session("m", session, bin, attempt, upkeep=lambda: upkeep.append(1))  # type: ignore[arg-type]
    assert bin.removed == ["a", "b", "c", "d"] and bin.names == []  # the 6th grasp cleared it
    assert [r.removed for r in results] == ["a", None, "b", None, "c", "d"]
    assert [r.objects_before for r in results] == [4, 3, 3, 2, 2, 1]
    assert [r.success for r in results] == [True, False, True, False, True, True]
    assert len(upkeep) == 6 and bin.fills == 1


def test_with_replacement_removes_nothing_and_seeds_are_the_sessions() -> None:
    session = Session("with", 0, 0, ("a", "b"), 1, (5, 6, 7))
    bin = FakeBin()
    calls, attempt = scripted([True, True, False], bin)
    results = run_session("m", session, bin, attempt)  # type: ignore[arg-type]
    assert bin.removed == [] and bin.names == ["a", "b"]
    assert calls == [int(np.random.default_rng(s).integers(1 << 30)) for s in (5, 6, 7)]
    assert [r.seed for r in results] == [5, 6, 7]


def test_success_counts_truth_or_detector() -> None:
    session = Session("with", 0, 0, ("a",), 1, (5,))

    def fooled(rng: np.random.Generator) -> Outcome:
        return Outcome(detected=True, truth=False, held_name=None)

    (truth,) = run_session("m", session, FakeBin(), fooled, "truth")
    (detector,) = run_session("m", session, FakeBin(), fooled, "detector")
    assert not truth.success and detector.success
    with pytest.raises(ValueError, match="ground truth"):
        run_session("m", session, FakeBin(), lambda rng: Outcome(True, None, None), "truth")


def result(
    method: str, protocol: str, attempt: int, success: bool, session: int = 0
) -> AttemptResult:
    return AttemptResult(method, protocol, session, attempt, 0, 0, success, success, success,
                         None, None, 0, 0.0)  # fmt: skip


def test_failure_rates_over_windows_and_replacement() -> None:
    cfg = small_config()
    results = [
        # without: two repetitions of 6; failures at attempts 0, 3 (rep 0) and 1, 4, 5 (rep 1)
        *(result("random", "without", k, k not in (0, 3), 0) for k in range(6)),
        *(result("random", "without", k, k not in (1, 4, 5), 1) for k in range(6)),
        *(result("random", "with", k, k % 4 != 0) for k in range(25)),
    ]
    rates = {r.column: r for r in failure_rates(results, cfg)}
    assert (
        rates["without replacement, first 2"].failures,
        rates["without replacement, first 2"].n,
    ) == (2, 4)
    assert (
        rates["without replacement, first 6"].failures,
        rates["without replacement, first 6"].n,
    ) == (5, 12)
    assert (rates["with replacement"].failures, rates["with replacement"].n) == (7, 25)


def test_markdown_table_cells() -> None:
    rates = [
        Rate("random", "with replacement", 69, 100),
        Rate("servo", "with replacement", 20, 100),
    ]
    table = markdown_table(rates)
    lo, hi = wilson_interval(69, 100)
    assert f"| random | 69.0% [{100 * lo:.1f}, {100 * hi:.1f}] |" in table
    assert "| servo | 20.0% [" in table
    assert "with replacement (N = 100)" in table.splitlines()[0]


def test_conditions_change_the_cell() -> None:
    plain = small_config().cell_config()
    cfg = small_config(**{
        f"conditions.{k}": v
        for k, v in ConditionsConfig.from_names(["camera", "actuation"]).model_dump().items()
    })  # fmt: skip
    cell = cfg.cell_config()
    assert cell.variation.actuation_noise_xy == 2 * plain.variation.actuation_noise_xy
    assert cell.variation.actuation_bias_xy == 2 * plain.variation.actuation_bias_xy
    train = plain.variation.camera_position
    for (lo, _), (_, train_hi) in zip(cell.variation.camera_position, train, strict=True):
        assert lo >= train_hi  # outside the training variation
    assert cell.objects.per_bin == 0 and cell.objects.swap_every == 0
    assert evaluation_config(**{"cell.camera.width": 48}).cell.objects.set == "novel"
    assert evaluation_config(**{"cell.objects.set": "train"}).cell.objects.set == "train"
    with pytest.raises(ValueError, match="condition"):
        ConditionsConfig.from_names(["wind"])  # type: ignore[list-item]


def test_the_depth_sensor_condition_reaches_the_planner_alone() -> None:
    """``--condition depth-sensor``: the hand-engineered policy reads depth through the
    sensor's errors, the condition's names (the table title's) list it, and the cell is
    unchanged."""
    from handeye.baselines.handeng import DepthSensorConfig
    from handeye.baselines.policies import HandEngineeredPolicy
    from handeye.evaluate.protocols import evaluated_policy

    conditions = ConditionsConfig.from_names(["depth-sensor"])
    assert conditions.depth_sensor == DepthSensorConfig()
    assert conditions.names() == ["depth-sensor"]
    cfg = small_config(**{"conditions.depth_sensor": {}})
    policy = evaluated_policy("hand-engineered", None, cfg)
    assert isinstance(policy, HandEngineeredPolicy)
    assert policy.config.sensor == DepthSensorConfig()
    plain = evaluated_policy("hand-engineered", None, small_config())
    assert isinstance(plain, HandEngineeredPolicy) and plain.config.sensor is None
    assert cfg.cell_config() == small_config().cell_config()


def test_push_wrapper_pushes_the_nearest_object_at_its_step() -> None:
    bin = FakeBin(names=["obj-00", "obj-05", "obj-10"])  # x = 0.30, 0.40, 0.50
    robot = FakeRobot()
    robot.move_to([0.41, 0.0, 0.1, 0.0])
    policy = PushDuringGrasp(RandomPolicy(), bin, PushConfig(at_step=1, speed=0.5))
    img = np.zeros((4, 4, 3), np.uint8)
    rng = np.random.default_rng(0)
    policy.act(robot, img, img, 0, rng)
    assert bin.pushed == []
    policy.act(robot, img, img, 1, rng)
    ((name, v),) = bin.pushed
    assert name == "obj-05" and np.linalg.norm(v) == pytest.approx(0.5) and v[2] == 0


def test_push_wrapper_pushes_an_attempt_that_closes_before_its_step() -> None:
    """A policy that closes at decision 0 meets the push before its close executes."""
    bin = FakeBin(names=["obj-00", "obj-05", "obj-10"])
    robot = FakeRobot()
    robot.move_to([0.31, 0.0, 0.1, 0.0])

    class CloseNow:
        def act(self, robot: Any, i0: Any, it: Any, step: int, rng: Any) -> Action:
            return Action(robot.pose(), True, Decision(step, "close", robot.pose(), robot.pose()))

    policy = PushDuringGrasp(CloseNow(), bin, PushConfig(at_step=1))
    img = np.zeros((4, 4, 3), np.uint8)
    assert policy.act(robot, img, img, 0, np.random.default_rng(0)).close
    ((name, _),) = bin.pushed
    assert name == "obj-00"


def test_evaluate_with_injected_jobs_writes_the_report(tmp_path: Path) -> None:
    cfg = small_config()

    def runner(job: Job) -> list[AttemptResult]:
        ok = job.method == "hand-engineered"
        return [result(job.method, job.session.protocol, k, ok and k % 2 == 0, job.session.index)
                for k in range(len(job.session.attempt_seeds))]  # fmt: skip

    res = evaluate(cfg, None, tmp_path, runner=runner)
    by = {(r.method, r.column): r for r in res.rates}
    assert by["random", "with replacement"].failures == 25
    assert by["hand-engineered", "with replacement"].failures == 12  # 5 + 5 + 2 odd attempts
    data = json.loads((tmp_path / "evaluation.json").read_text())
    assert data["config"]["methods"] == ["random", "hand-engineered"]
    assert len(data["sessions"]) == 5 and all("attempt_seeds" in s for s in data["sessions"])
    rows = list(csv.reader((tmp_path / "table1.csv").open()))
    assert [r[0] for r in rows] == ["method", "random", "hand-engineered"]
    assert rows[0][1:] == [
        "without replacement, first 2 (N = 4)",
        "without replacement, first 6 (N = 12)",
        "with replacement (N = 25)",
    ]


def test_an_interrupted_evaluation_goes_on_where_it_stopped(tmp_path: Path) -> None:
    cfg, ran, crash = small_config(), [], {"at": 4}

    def runner(job: Job) -> list[AttemptResult]:
        ran.append(job.key)
        if len(ran) == crash["at"]:
            raise RuntimeError("worker died")
        n = len(job.session.attempt_seeds)
        return [result(job.method, job.session.protocol, k, k == 0, job.session.index)
                for k in range(n)]  # fmt: skip

    with pytest.raises(RuntimeError, match="worker died"):
        evaluate(cfg, None, tmp_path, runner=runner)
    finished = ran[:3]
    with (tmp_path / "jobs.jsonl").open("a") as f:
        f.write('{"fingerprint": "cut short')  # what a crash mid-write leaves
    crash["at"], ran[:] = 0, []
    resumed = evaluate(cfg, None, tmp_path, runner=runner)
    assert len(ran) == 10 - 3 and not set(ran) & set(finished)  # 5 sessions x 2 methods
    fresh = evaluate(cfg, None, tmp_path / "fresh", runner=runner)
    assert [r.to_dict() for r in resumed.rates] == [r.to_dict() for r in fresh.rates]
    # another configuration does not reuse the journal
    ran[:] = []
    evaluate(small_config(seed=1), None, tmp_path, runner=runner)
    assert len(ran) == 10


def test_a_stored_evaluation_drops_removed_switches_that_held_what_remains() -> None:
    """An earlier run's evaluation.json with a removed switch at the behaviour that remains
    loads; one that asked for the removed behaviour is refused, naming the key."""
    stored = {"servo": {"refine_scale": None, "move_clearance": None, "close_ratio": 0.8}}
    assert stored_evaluation(stored, "evaluation.json").servo.close_ratio == 0.8
    for key, value in [("refine_scale", 0.3), ("move_clearance", 0.06)]:
        with pytest.raises(ConfigError, match=f"evaluation.json: servo: {key}=.*removed"):
            stored_evaluation({"servo": {key: value}}, "evaluation.json")


def test_an_evaluation_reads_its_checkpoint_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``handeye evaluate`` (its --out check, then every job) reads the file once; each job
    gets the loaded network, with the inference options set, to make its scorer of."""
    import handeye.evaluate.protocols as protocols
    import handeye.model.checkpoint as checkpoints
    from handeye.model import build_model, save_checkpoint
    from handeye.pipelines.recipes import train_config

    path = save_checkpoint(tmp_path / "cpu.pt", build_model(train_config("cpu").model))
    reads: list[object] = []
    real = checkpoints.load_checkpoint

    def counted(*args: Any, **kwargs: Any) -> checkpoints.Checkpoint:
        reads.append(args[0])
        return real(*args, **kwargs)

    networks: list[protocols.Network | None] = []

    def job(job: Job, config: EvaluationConfig, network: protocols.Network | None) -> list:
        networks.append(network)
        return [result(job.method, job.session.protocol, k, True, job.session.index)
                for k in range(len(job.session.attempt_seeds))]  # fmt: skip

    monkeypatch.setattr(checkpoints, "load_checkpoint", counted)
    monkeypatch.setattr(protocols, "run_job", job)
    argv = ["evaluate", "--checkpoint", str(path), "--methods", "servo,random"]
    argv += ["--protocol", "with", "--attempts", "4", "--robots", "2", "--model"]
    argv += ["dense_tiebreak=0", "--out", str(tmp_path / "out")]
    assert main(argv) == 0
    assert reads == [path] and len(networks) == 2  # one session, two methods: one read
    assert networks[0] is networks[1]
    network = networks[0]
    reads[:] = []
    assert main(argv) == 0  # the --out check reads the first's report: still one read
    assert reads == [path] and len(networks) == 2  # its sessions are reused
    assert network is not None and network.model.config.dense_tiebreak == 0.0
    assert network.version.endswith("+dense_tiebreak=0")
    assert isinstance(network.scorer(), GraspPredictor)
    assert network.scorer("fp32").inference == "fp32"
    report = json.loads((tmp_path / "out" / "evaluation.json").read_text())
    assert report["config"]["inference"] == "auto" and report["inference"] in ("fp32", "bf16")
    argv[argv.index("--out") + 1] = str(tmp_path / "fp32")
    assert main([*argv, "--inference", "fp32"]) == 0
    report = json.loads((tmp_path / "fp32" / "evaluation.json").read_text())
    assert report["config"]["inference"] == report["inference"] == "fp32"


def test_network_methods_need_a_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="need a trained network"):
        evaluate(small_config(methods=["servo"]), None, tmp_path)
    with pytest.raises(SystemExit):
        main(["evaluate", "--methods", "open-loop", "--out", str(tmp_path)])


@pytest.mark.sim
def test_tiny_evaluation_in_the_cell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    overrides = [
        "--config", str(tmp_path / "tiny.yaml"), "--protocol", "with", "--attempts", "2",
        "--steps", "3", "--workers", "0", "--out", str(tmp_path / "out"), "--json",
        "--condition", "actuation",  # doubles the arm's errors, the unsensed one too
    ]  # fmt: skip
    (tmp_path / "tiny.yaml").write_text(
        "cell: {camera: {width: 48, height: 48}}\n"
        "with_replacement: {session_attempts: 2, objects: 3}\n"
    )
    assert main(["evaluate", "--methods", "random,hand-engineered", *overrides]) == 0
    printed = json.loads(capsys.readouterr().out)  # stdout holds the JSON document alone
    assert {r["method"] for r in printed["rates"]} == {"random", "hand-engineered"}
    assert printed["differences"] == []  # no servo to compare
    assert all(r["n"] == 2 for r in printed["rates"])
    out = tmp_path / "out"
    for name in ("table1.md", "table1.csv", "failure_rates.png", "evaluation.json"):
        assert (out / name).stat().st_size > 0
    data = json.loads((out / "evaluation.json").read_text())
    assert len(data["attempts"]) == 4 and data["cell"]["camera"]["width"] == 48
    assert data["config"]["conditions"]["actuation_scale"] == 2.0
    assert data["cell"]["variation"]["kinematic_error_xy"] == 0.04
    assert data["cell"]["objects"]["set"] == "novel"


@pytest.mark.sim
@pytest.mark.ray
@pytest.mark.slow  # Ray's start: ~5 s idle, over a minute on a loaded 2-core machine
def test_ray_workers_give_the_same_sessions_as_in_process(tmp_path: Path) -> None:
    cfg = small_config(**{
        "methods": ["random"], "protocols": ["with"], "attempt.steps": 2,
        "with_replacement.attempts": 2, "with_replacement.session_attempts": 1,
        "with_replacement.objects": 2, "cell.camera.width": 48, "cell.camera.height": 48,
    })  # fmt: skip
    local = evaluate(cfg, None, tmp_path / "local")
    parallel = evaluate(cfg.model_copy(update={"workers": 2}), None, tmp_path / "ray")
    key = [(a.session, a.attempt, a.robot_id, a.seed) for a in local.attempts]
    assert [(a.session, a.attempt, a.robot_id, a.seed) for a in parallel.attempts] == key
    assert {a.robot_id for a in parallel.attempts} == {100, 101}


def test_the_command_line_help_renders() -> None:
    from handeye.cli import build_parser

    assert "evaluate" in build_parser().format_help()
    with pytest.raises(SystemExit) as exit_:
        main(["evaluate", "--help"])
    assert exit_.value.code == 0
