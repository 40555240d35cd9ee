"""The simulated grasping cell: scene, reaching, cameras, grasps, detector, upkeep, env."""

from __future__ import annotations

import gc
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pybullet
import pybullet_data
import pytest
from conftest import NO_ACTUATION_ERROR, small_config

from handeye.geometry import WorkspaceError, wrap_angle
from handeye.rollout.episode import Attempt, AttemptConfig, run_attempt
from handeye.rollout.policy import RandomPolicy
from handeye.rollout.success import Detection, close_lift_and_detect
from handeye.sim.cell import SimCell
from handeye.sim.config import CellConfig
from handeye.sim.physics import Client

pytestmark = pytest.mark.sim

#: reach tolerances: exact actuation, and with the default per-robot bias and noise
REACH_POS, REACH_YAW = 0.005, 0.05
NOISY_REACH_POS, NOISY_REACH_YAW = 0.02, 0.12
#: the gripper opens about 8 cm; objects narrower than this fit between the fingers
GRASPABLE_WIDTH = 0.07


def reach_errors(cell: SimCell, n: int, seed: int) -> np.ndarray:
    """(m, 2) position (m) and yaw (rad) errors over ``n`` random targets in the workspace,
    leaving out the moves that end with the arm touching the bin (low corners of the
    workspace, where the open fingers meet the slopes): those are blocked, not inexact.
    At most one in ten moves may be blocked."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        target = cell.workspace.sample(rng)
        reached = cell.move_to(target)
        if cell.client.getContactPoints(cell.arm.body):
            continue
        out.append(
            (
                np.linalg.norm(reached[:3] - target[:3]),
                abs(float(wrap_angle(reached[3] - target[3]))),
            )
        )
    assert len(out) >= 0.9 * n, f"{n - len(out)} of {n} moves blocked by the bin"
    return np.array(out)


def grasp_pose(cell: SimCell, name: str) -> tuple[np.ndarray, float]:
    """A top-down grasp (4,) centred on an object's footprint, closing across its narrowest
    horizontal width (from the ground-truth mesh); returns the pose and that width."""
    c = cell.client
    body = cell.world.body(name)  # ground truth: tests only
    vertices = np.array(c.getMeshData(body)[1])
    pos, orn = c.getBasePositionAndOrientation(body)
    rot = np.array(c.getMatrixFromQuaternion(orn)).reshape(3, 3)
    xy = (vertices @ rot.T + np.array(pos))[:, :2]
    best: tuple[float, float, np.ndarray] | None = None
    for yaw in np.linspace(0.0, np.pi, 90, endpoint=False):
        d = np.array([np.cos(yaw), np.sin(yaw)])
        q = np.array([-d[1], d[0]])
        a, b = xy @ d, xy @ q
        width = float(a.max() - a.min())
        if best is None or width < best[0]:
            centre = d * (a.max() + a.min()) / 2 + q * (b.max() + b.min()) / 2
            best = (width, float(yaw), centre)
    assert best is not None
    width, yaw, centre = best
    return cell.workspace.clip(np.array([*centre, cell.table_height, yaw])), width


def scripted_grasp(cell: SimCell, target: np.ndarray) -> Detection:
    """Open, move 15 cm above ``target``, descend, close, lift, detect."""
    cell.open_gripper()
    above = target.copy()
    above[2] += 0.15
    cell.move_to(cell.workspace.clip(above))
    cell.move_to(target)
    return close_lift_and_detect(cell, held_object=cell.held_object)


# ---------------------------------------------------------------- scene


def test_scene_loads_with_robot_bin_objects_and_a_sane_workspace(small_cell: SimCell) -> None:
    cell = small_cell
    assert cell.client.getNumJoints(cell.arm.body) >= 14  # 7 arm + gripper joints
    names = cell.object_names()
    assert len(names) == 5 and all(n.startswith("proc-") for n in names)
    ws = cell.workspace
    size = np.array(ws.high) - np.array(ws.low)
    assert 0.15 < size[0] < 0.5 and 0.15 < size[1] < 0.5, size  # the bin floor and slopes
    assert size[2] == pytest.approx(cell.config.workspace_height)
    assert cell.table_height == ws.low[2]
    assert -0.5 < cell.table_height < 0.0  # the bin stands below the robot's base
    for name in names:  # settled inside the bin, on or near its floor
        x, y, z = cell.object_position(name)
        assert ws.low[0] - 0.05 < x < ws.high[0] + 0.05
        assert ws.low[1] - 0.05 < y < ws.high[1] + 0.05
        assert cell.table_height - 0.03 < z < cell.table_height + 0.15


def test_gripper_reaches_random_targets_without_actuation_error(make_cell: Any) -> None:
    cell = make_cell(0, objects={"per_bin": 0}, variation=NO_ACTUATION_ERROR)
    errors = reach_errors(cell, 20, seed=1)
    print(
        f"exact actuation: max position error {errors[:, 0].max() * 1000:.1f} mm, "
        f"max yaw error {errors[:, 1].max():.3f} rad"
    )
    assert errors[:, 0].max() < REACH_POS
    assert errors[:, 1].max() < REACH_YAW


def test_gripper_reaches_random_targets_with_default_actuation_error(make_cell: Any) -> None:
    cell = make_cell(3, objects={"per_bin": 0})
    errors = reach_errors(cell, 20, seed=2)
    print(
        f"default actuation error: max position error {errors[:, 0].max() * 1000:.1f} mm, "
        f"max yaw error {errors[:, 1].max():.3f} rad"
    )
    assert errors[:, 0].max() < NOISY_REACH_POS
    assert errors[:, 1].max() < NOISY_REACH_YAW


def test_the_arm_reads_its_pose_off_by_a_kinematic_error_it_cannot_sense(make_cell: Any) -> None:
    cell = make_cell(2, objects={"per_bin": 0}, variation={**NO_ACTUATION_ERROR})
    off = make_cell(2, objects={"per_bin": 0}, variation={"kinematic_error_xy": 0.03})
    error = off.variation.kinematic_error
    ws = off.workspace
    target = np.array([*((np.array(ws.low) + np.array(ws.high)) / 2)[:3], 0.2])
    target[:2] += [0.03, -0.02]
    reached = off.move_to(target)
    # the arm believes itself at the target, as a miscalibrated arm does
    assert np.linalg.norm(reached[:2] - target[:2]) < NOISY_REACH_POS
    truly = off.true_pose()
    assert 0.001 < np.linalg.norm(truly[:2] - reached[:2]) <= 0.03 * np.sqrt(2) + 1e-9
    np.testing.assert_allclose(error.reading(truly), off.pose()[:2], atol=1e-9)
    np.testing.assert_allclose(error.truth_of(error.reading(truly)), truly[:2], atol=1e-6)
    assert abs(truly[2] - reached[2]) < 1e-9  # the height reads true
    moved = off.move_by([0.0, 0.0, 0.05, 0.0])  # the image sees the true gripper
    assert np.linalg.norm(moved[:2] - reached[:2]) < NOISY_REACH_POS
    assert cell.variation.kinematic_error.amplitude == 0
    np.testing.assert_allclose(cell.move_to(target)[:2], cell.true_pose()[:2])


def test_out_of_view_resets_the_arm_posture_and_unwinds_the_gripper_joint(make_cell: Any) -> None:
    """IK's redundancy lets the arm's posture drift over moves and the gripper joint wind
    (each move turns the shortest way); with a gripper that holds nothing, open or closed,
    move_out_of_view ends in one fixed joint configuration, with the gripper joint within
    a turn of its own."""
    cell = make_cell(3, objects={"per_bin": 0})
    arm = list(range(8))
    cell.move_out_of_view()
    park = np.array([s[0] for s in cell.client.getJointStates(cell.arm.body, arm)])
    rng = np.random.default_rng(4)
    for round in range(4):
        for yaw in (3.0, -0.2, 2.8, -0.4, 2.6, -0.6, 2.4):  # winds the gripper joint
            target = cell.workspace.sample(rng)
            target[3] = yaw
            cell.move_to(target)
        cell.arm.drive(cell.arm.park_pose, noisy=False)  # there in task space: the posture drifted
        q = np.array([s[0] for s in cell.client.getJointStates(cell.arm.body, arm)])
        assert np.abs(q - park)[:7].max() > 0.02 or abs(q[7] - park[7]) > 2 * np.pi
        if round % 2:
            cell.close_gripper()  # on nothing: nothing to carry slowly
        cell.move_out_of_view()
        cell.open_gripper()
        q = np.array([s[0] for s in cell.client.getJointStates(cell.arm.body, arm)])
        np.testing.assert_allclose(q[:7], park[:7], atol=0.02)
        assert abs(q[7]) <= 2 * np.pi + 0.1
        assert abs(((q[7] - park[7]) + np.pi) % (2 * np.pi) - np.pi) < 0.02


def test_an_image_of_an_unchanged_scene_is_reused_and_identical(make_cell: Any) -> None:
    """No physics step since the last image: observe() returns that image (the drop
    test's last image is the next attempt's I_0), the same as a fresh render."""
    cell = make_cell(1)
    cell.move_out_of_view()
    first = cell.observe(depth=True)
    again = cell.observe(depth=True)
    fresh, _ = cell.camera.draw(cell.arm.parked)
    np.testing.assert_array_equal(again.rgb, fresh)
    np.testing.assert_array_equal(again.rgb, first.rgb)
    assert again.depth is not None and first.depth is not None
    np.testing.assert_array_equal(again.depth, first.depth)
    again.rgb[:] = 0  # a caller's copy, not the cache
    np.testing.assert_array_equal(cell.observe().rgb, fresh)


def test_a_target_outside_the_workspace_raises(small_cell: SimCell) -> None:
    outside = np.array([small_cell.workspace.high[0] + 0.1, 0.0, small_cell.table_height, 0.0])
    with pytest.raises(WorkspaceError, match="outside the workspace"):
        small_cell.move_to(outside)
    with pytest.raises(ValueError, match="finite"):
        small_cell.move_to([np.nan, 0.0, 0.0, 0.0])


# ---------------------------------------------------------------- cameras


def test_robot_ids_give_different_images_and_one_id_the_same(make_cell: Any) -> None:
    a, b, a_again = make_cell(0), make_cell(1), make_cell(0)
    ia, ib, ia2 = (c.observe().rgb for c in (a, b, a_again))
    assert ia.shape == (48, 48, 3) and ia.dtype == np.uint8
    assert np.abs(ia.astype(int) - ib.astype(int)).mean() > 5
    np.testing.assert_array_equal(ia, ia2)


def test_the_arm_leaves_the_view_for_i0_on_every_robot(make_cell: Any) -> None:
    for robot in range(14):
        cell = make_cell(robot, objects={"per_bin": 0})
        cell.move_to(
            np.array(
                [
                    *np.mean([cell.workspace.low, cell.workspace.high], 0)[:2],
                    cell.table_height + 0.1,
                    0.0,
                ]
            )
        )
        assert cell.arm_pixels() > 20, f"robot {robot}: the gripper should be in view"
        cell.move_out_of_view()
        assert cell.arm_pixels() == 0, f"robot {robot}: arm visible in I_0"


def test_leaving_the_parked_arm_out_of_the_render_changes_no_image(make_cell: Any) -> None:
    """The renderer skips the parked arm once it has checked that this changes no pixel;
    an identical cell that never skips it sees the same images, parked and after."""
    fast, full = make_cell(1), make_cell(1)
    full.camera.hide_parked_arm = False
    centre = np.mean([fast.workspace.low, fast.workspace.high], 0)[:2]
    target = np.array([*centre, fast.table_height + 0.1, 0.5])
    for cell in (fast, full):
        cell.move_out_of_view()
    np.testing.assert_array_equal(fast.observe().rgb, full.observe().rgb)
    assert fast.camera.hide_parked_arm is True
    for cell in (fast, full):
        cell.move_to(target)
    assert fast.arm_pixels() > 20
    np.testing.assert_array_equal(fast.observe().rgb, full.observe().rgb)


def test_a_hidden_body_left_by_a_signal_is_not_restored_in_a_world_already_gone() -> None:
    """A signal between ``left_out``'s yield and its with-block leaves the generator for
    the garbage collector, which may close it after the cell's client disconnected:
    closing it then raises nothing (an interrupted command printed a traceback)."""
    cell = SimCell(1, small_config())
    hiding = cell.camera.left_out(cell.world.objects.values())
    hiding.__enter__()
    cell.close()
    hiding.gen.close()


def test_a_client_whose_connect_a_signal_interrupted_is_collected_quietly(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A signal inside ``pybullet.connect`` leaves a client that never got its id: the
    garbage collector's ``__del__`` on it reports nothing (an interrupted command printed
    a traceback)."""
    reported: list[Any] = []
    monkeypatch.setattr(sys, "unraisablehook", reported.append)
    client = Client.__new__(Client)  # as left by an __init__ cut short
    del client
    gc.collect()
    assert reported == []


def test_an_unshadowed_image_is_what_moves_over_the_scenery_and_the_full_render(
    make_cell: Any,
) -> None:
    """Without shadows the camera draws only what moves, over the scenery's image drawn
    once, by depth: pixel for pixel the full render, gripper in view, on the table among
    the objects, and parked."""
    import pybullet as p

    flags = p.ER_NO_SEGMENTATION_MASK
    robots = 0
    for robot in range(14):
        cell = make_cell(robot, camera={"width": 72, "height": 72})
        if cell.variation.shadow:
            continue
        robots += 1
        rng = np.random.default_rng(robot)
        for k in range(5):
            parked = k == 4
            if parked:
                cell.move_out_of_view()
            else:
                x, y = rng.uniform(cell.workspace.low, cell.workspace.high)[:2]
                z = cell.table_height + (0.0 if k % 2 else 0.1)
                cell.move_to(np.array([x, y, z, rng.uniform(-np.pi, np.pi)]))
            rgb, z = cell.camera.draw(parked)
            full_rgb, full_z, _ = cell.camera.image(flags)
            np.testing.assert_array_equal(rgb, full_rgb, err_msg=f"robot {robot}, pose {k}")
            np.testing.assert_array_equal(z, full_z, err_msg=f"robot {robot}, pose {k}")
    assert robots >= 3  # robots 0, 2, 3 and 9 have no shadows


def test_the_decimated_arm_moves_as_the_original_and_looks_nearly_the_same(
    make_cell: Any,
) -> None:
    """The ``decimated`` arm meshes change what is drawn, not what collides: the same
    collision shapes, the same poses after the same moves, and the images differ only
    along the arm's outline."""
    new, old = make_cell(1, arm_meshes="decimated"), make_cell(1, arm_meshes="original")

    def collision(cell: SimCell) -> list[tuple[Any, ...]]:
        links = range(-1, cell.client.getNumJoints(cell.arm.body))
        data = [d for k in links for d in cell.client.getCollisionShapeData(cell.arm.body, k)]
        return [(*d[:4], os.path.normpath(d[4].decode()), *d[5:]) for d in data]

    assert collision(new) == collision(old)
    visuals = [{d[4].decode() for d in c.client.getVisualShapeData(c.arm.body)} for c in (new, old)]
    assert visuals[0] != visuals[1] and any("assets" in f for f in visuals[0])
    centre = np.mean([new.workspace.low, new.workspace.high], 0)[:2]
    target = np.array([*centre, new.table_height + 0.1, 0.5])
    poses = [c.move_to(target) for c in (new, old)]
    np.testing.assert_array_equal(poses[0], poses[1])
    assert new.arm_pixels() > 20
    a, b = (c.observe().rgb.astype(np.int16) for c in (new, old))
    changed = np.abs(a - b).max(-1) > 16
    assert 0 < changed.mean() < 0.02


# ---------------------------------------------------------------- grasps and the detector


def test_the_probe_sees_every_physics_step_and_every_render(make_cell: Any) -> None:
    """Benchmarks measure a cell through its public probe, never by patching it."""
    import contextlib
    from collections import Counter

    cell = make_cell(0)
    seen: Counter[str] = Counter()

    def probe(phase: str, n: int) -> contextlib.AbstractContextManager[object]:
        seen[phase] += n
        return contextlib.nullcontext()

    cell.probe = probe
    assert cell.physics.probe is probe  # one probe for the steps and the camera
    steps = cell.physics_steps
    cell.move_out_of_view()
    cell.wait(0.1)
    cell.observe()
    cell.observe()  # the first parked image decides whether to draw the parked arm
    assert seen["physics"] == cell.physics_steps - steps > 0
    renders = seen["render"]
    assert renders >= 1
    cell.observe()  # nothing drawn moved: the last image again, no render
    assert seen["render"] == renders
    cell.arm_pixels()
    assert seen["render"] == renders + 1


def test_a_scripted_top_down_grasp_succeeds_on_a_centred_object(make_cell: Any) -> None:
    """The cell's physics: a centred grasp lifts the object (ground truth; how well the
    detector reads it is the detector test's business)."""
    successes, labels, widths = [], [], []
    for seed in range(10):
        cell = make_cell(seed, objects={"per_bin": 1}, variation=NO_ACTUATION_ERROR)
        rng = np.random.default_rng(seed)
        while True:  # an object that fits between the open fingers
            cell.fill(cell.sample_object_names(rng, 1), seed=seed)
            target, width = grasp_pose(cell, cell.object_names()[0])
            if width < GRASPABLE_WIDTH:
                break
        widths.append(width)
        detection = scripted_grasp(cell, target)
        successes.append(bool(detection.lifted_truth))
        labels.append(detection.success)
    print(
        f"scripted grasps: {sum(successes)}/10 lifted, {sum(labels)}/10 by the detector "
        f"(widths {np.round(widths, 3)})"
    )
    assert sum(successes) >= 9


def test_a_grasp_over_the_empty_floor_fails(make_cell: Any) -> None:
    cell = make_cell(0, objects={"per_bin": 0})
    ws = cell.workspace
    centre = np.array([(ws.low[0] + ws.high[0]) / 2, (ws.low[1] + ws.high[1]) / 2])
    detection = scripted_grasp(cell, np.array([*centre, cell.table_height, 0.3]))
    assert not detection.success and not detection.lifted_truth


@pytest.fixture(scope="module")
def random_attempts() -> list[Attempt]:
    """200 random attempts (T = 2) in bins of 5 training objects on 4 robots, with the
    CPU preset's camera (72x72): the drop test's resolution as collected."""
    out: list[Attempt] = []
    started = time.perf_counter()
    for robot in range(4):
        cell = SimCell(robot, CellConfig())
        rng = np.random.default_rng(robot)
        for _ in range(50):
            out.append(
                run_attempt(
                    cell, RandomPolicy(), rng, AttemptConfig(steps=2), held_object=cell.held_object
                )
            )
            cell.maintain()
        cell.close()
    print(f"\n200 random attempts in {time.perf_counter() - started:.0f} s")
    return out


@pytest.mark.slow
def test_the_success_detector_agrees_with_ground_truth(
    random_attempts: list[Attempt],
) -> None:
    labels = np.array([a.detection.success for a in random_attempts], dtype=bool)
    truth = np.array([a.detection.lifted_truth for a in random_attempts], dtype=bool)
    agreement = float(np.mean(labels == truth))
    print(
        f"detector agrees with ground truth on {agreement:.1%} of {len(labels)} attempts "
        f"({truth.sum()} lifted; {np.sum(labels & ~truth)} false positives, "
        f"{np.sum(~labels & truth)} false negatives)"
    )
    assert agreement >= 0.95


@pytest.mark.slow
def test_random_top_down_attempts_succeed_sometimes(
    random_attempts: list[Attempt],
) -> None:
    rate = float(np.mean([a.detection.success for a in random_attempts]))
    print(f"random attempts succeed {rate:.1%} of {len(random_attempts)} (detector labels)")
    assert 0.10 <= rate <= 0.40


# ---------------------------------------------------------------- upkeep


def test_a_blow_up_is_detected_and_repaired(make_cell: Any) -> None:
    cell = make_cell(0)
    pieces, steps = (cell.world, cell.arm, cell.camera), cell.physics_steps
    name = cell.object_names()[0]
    cell.client.resetBaseVelocity(cell.world.body(name), (1e4, 0, 0), (0, 0, 0))
    cell.wait(0.05)
    done = cell.repair()
    assert "rebuilt" in done
    # the world, arm and camera are built again; the physics keeps counting
    rebuilt = (cell.world, cell.arm, cell.camera)
    assert all(new is not old for new, old in zip(rebuilt, pieces, strict=True))
    assert cell.physics.client is cell.client and cell.physics_steps > steps
    assert cell.object_names() != [] and cell.repair() == []
    for n in cell.object_names():
        assert np.all(np.isfinite(cell.object_position(n)))
    assert np.all(np.isfinite(cell.pose()))


def test_an_object_thrown_out_of_the_bin_is_returned(make_cell: Any) -> None:
    cell = make_cell(0)
    name = cell.object_names()[0]
    cell.client.resetBasePositionAndOrientation(
        cell.world.body(name), (0.2, -0.8, 0.1), (0, 0, 0, 1)
    )
    assert cell.repair() == ["returned 1"]
    x, y, _ = cell.object_position(name)
    ws = cell.workspace
    assert ws.low[0] - 0.05 < x < ws.high[0] + 0.05 and ws.low[1] - 0.05 < y < ws.high[1] + 0.05
    assert cell.repair() == []


def test_an_object_at_rest_sleeps_and_the_gripper_still_pushes_it(make_cell: Any) -> None:
    """A wait that finds the bin at rest puts the objects to sleep: stepping the world
    moves them not at all. A sleeping object is woken by the gripper and pushed."""
    cell = make_cell(3, objects={"per_bin": 1}, variation=NO_ACTUATION_ERROR)
    name = cell.object_names()[0]
    x, y, _ = cell.object_position(name)
    ws = cell.workspace
    low = ws.low[2] + 0.01
    start = np.array([max(x - 0.12, ws.low[0]), y, low, 0.0])
    cell.move_to(start + np.array([0.0, 0.0, 0.15, 0.0]))  # clear of the object
    for _ in range(20):  # until a wait finds it at rest (it may rock for a while)
        cell.wait(0.5)
        if cell.world.at_rest():
            break
    cell.physics.step(1)  # the first step after falling asleep still applies the last velocity
    rest = cell.object_position(name)
    cell.physics.step(30)
    np.testing.assert_array_equal(cell.object_position(name), rest)  # asleep
    cell.move_to(start)
    cell.move_to(np.array([min(x + 0.12, ws.high[0]), y, low, 0.0]))
    assert np.linalg.norm(cell.object_position(name)[:2] - rest[:2]) > 0.01


def test_a_restored_state_brings_back_the_scene_and_the_arm_and_moves_alike(
    make_cell: Any,
) -> None:
    """After a move that pushes objects, a restored state has every object and the arm
    where they were, and its motors hold them there: the same move from it ends the
    same, twice. A state of a cell rebuilt since, or never saved, is refused."""
    cell = make_cell(0, variation=NO_ACTUATION_ERROR)
    cell.move_out_of_view()
    objects, pose, image = cell.object_positions(), cell.true_pose(), cell.observe().rgb
    state = cell.save_state()
    name = cell.object_names()[0]
    x, y, _ = cell.object_position(name)
    target = cell.workspace.clip(np.array([x, y, cell.table_height + 0.01, 0.3]))
    ends = []
    for _ in range(2):
        cell.restore_state(state)
        assert cell.object_positions() == objects
        np.testing.assert_allclose(cell.true_pose(), pose, atol=1e-9)
        np.testing.assert_array_equal(cell.observe().rgb, image)
        cell.physics.step(30)  # the motors hold the parked arm
        np.testing.assert_allclose(cell.true_pose()[:3], pose[:3], atol=1e-3)
        cell.move_to(target)
        ends.append((cell.true_pose(), cell.object_positions()))
    np.testing.assert_allclose(ends[0][0], ends[1][0], atol=1e-4)
    for n in objects:
        np.testing.assert_allclose(ends[0][1][n], ends[1][1][n], atol=1e-3)
    cell.forget_state(state)
    with pytest.raises(KeyError, match="no saved state"):
        cell.restore_state(state)


def test_the_gripper_placed_at_a_pose_reads_it_without_a_physics_step(make_cell: Any) -> None:
    """place_gripper takes the arm's reading, as move_to does (with the kinematic error
    the arm cannot sense), and puts the gripper there at once."""
    cell = make_cell(1)
    rng = np.random.default_rng(4)
    for _ in range(5):
        target = cell.workspace.sample(rng)
        steps = cell.physics_steps
        reached = cell.place_gripper(target)
        assert cell.physics_steps == steps
        assert np.linalg.norm(reached[:3] - target[:3]) < REACH_POS
        assert abs(wrap_angle(reached[3] - target[3])) < 0.05
        np.testing.assert_allclose(cell.pose(), reached)
        cell.physics.step(20)  # the motors hold it there
        assert np.linalg.norm(cell.pose()[:3] - target[:3]) < REACH_POS


def test_several_cells_in_one_process_are_independent(make_cell: Any) -> None:
    a, b = make_cell(0, variation=NO_ACTUATION_ERROR), make_cell(0, variation=NO_ACTUATION_ERROR)
    before = b.pose()
    image = b.observe().rgb
    target = a.workspace.sample(np.random.default_rng(0))
    a.move_to(target)
    a.fill([], seed=0)
    np.testing.assert_allclose(b.pose(), before)
    np.testing.assert_array_equal(b.observe().rgb, image)
    assert a.object_names() == [] and len(b.object_names()) == 5
    assert np.linalg.norm(a.pose()[:3] - target[:3]) < REACH_POS


# ---------------------------------------------------------------- contact sheet and env


def test_the_contact_sheet_is_a_labelled_grid(tmp_path: Path) -> None:
    from PIL import Image

    from handeye.sim.sheet import grid_shape, write_contact_sheet

    path = write_contact_sheet(5, tmp_path / "sheet.png", size=32)
    rows, cols = grid_shape(5)
    assert rows * cols >= 5 and (rows - 1) * cols < 5
    with Image.open(path) as im:
        assert im.format == "PNG"
        assert im.size == (cols * 32, rows * (32 + 14))


def test_the_gym_env_passes_the_checker_and_grasps() -> None:
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import handeye.rollout.env  # noqa: F401  (registers the env)

    env = gym.make(
        "handeye/Grasp-v0", config={"cell": {"camera": {"width": 32, "height": 32}}, "max_steps": 3}
    )
    try:
        check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=3)
        assert obs["image"].shape == (32, 32, 3) and obs["pose"].shape == (4,)
        assert len(info["objects"]) == 5
        move = np.array([0.5, 0.0, -1.0, 0.0, -1.0], dtype=np.float32)
        obs, reward, terminated, truncated, _ = env.step(move)
        assert (reward, terminated, truncated) == (0.0, False, False)
        for _ in range(2):
            obs, reward, terminated, truncated, _ = env.step(move)
        assert truncated and not terminated
        env.reset()
        obs, reward, terminated, truncated, info = env.step(np.array([0, 0, 0, 0, 1], np.float32))
        assert terminated and not truncated and reward in (0.0, 1.0)
        assert reward == float(info["success"])
    finally:
        env.close()


def test_a_client_binds_each_function_once_and_nothing_past_its_disconnect() -> None:
    client = Client()
    assert client.getNumBodies() == 0
    bound = vars(client)["getNumBodies"]
    assert client.getNumBodies is bound  # the second call finds it bound
    other = Client()
    other.loadURDF(str(Path(pybullet_data.getDataPath()) / "plane.urdf"))
    assert (client.getNumBodies(), other.getNumBodies()) == (0, 1)  # each its own world
    client.disconnect()
    assert "getNumBodies" not in vars(client)
    with pytest.raises(pybullet.error, match="Not connected"):
        client.getNumBodies()
    other.disconnect()


def test_cell_overrides_parse_from_key_value_strings() -> None:
    """The benchmarks' ``--set KEY=VALUE``: dotted keys, YAML values, a clear error."""
    from handeye.config import ConfigError, parse_overrides
    from handeye.pipelines.recipes import cell_config

    overrides = parse_overrides(["control.solver_iterations=10", "control.cone_friction=false"])
    assert overrides == {"control.solver_iterations": 10, "control.cone_friction": False}
    config = cell_config("cpu", **overrides)
    assert config.control.solver_iterations == 10 and config.control.cone_friction is False
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_overrides(["control.solver_iterations"])


def test_importing_the_cell_loads_no_gymnasium_fleet_shards_or_servo() -> None:
    import subprocess
    import sys

    code = (
        "import sys, handeye.sim.cell\n"
        "heavy = ('gymnasium', 'ray', 'pyarrow', 'handeye.collect', 'handeye.data',"
        " 'handeye.servo', 'handeye.rollout')\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in heavy or m.startswith(heavy)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
