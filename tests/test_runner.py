"""ur3dq.runner: planning (IK choice, limits, refusals, durations) and execution.

Execution is tested here against a small fake link whose behaviour each
test controls (arrives, stops short, loses the robot, Ctrl-C); the real
mock controller is used by tests/test_e2e_*.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ur3dq import posefile, runner
from ur3dq.errors import ConnectionFailure, Interrupted, RobotNotReady, UnreachableError, UsageError
from ur3dq.kinematics import forward_kinematics
from ur3dq.robots import get_robot

UR3 = get_robot("UR3")
Q_A = np.array([0.3, -1.2, 1.1, -1.4, -1.3, 0.4])
Q_B = np.array([-0.5, -1.6, 1.4, -1.2, -1.6, -0.2])
Q_C = np.array([0.9, -1.0, 0.8, -1.5, -1.4, 1.0])


def make_file(tmp_path, joint_list, names=None, with_joints=True, robot="UR3", tcp=None, filename="path.ur3dq"):
    path = tmp_path / filename
    for k, q in enumerate(joint_list):
        name = names[k] if names else f"p{k + 1}"
        pose = forward_kinematics(q, robot=robot, tcp=tcp)
        posefile.append(path, pose, name=name, joints=q if with_joints else None, robot=robot, tcp=tcp)
    return path


def trapezoid(distance, v, a):
    """Independent trapezoid duration (written here from the URScript definition)."""
    if distance == 0:
        return 0.0
    t_ramp = v / a
    d_ramp = 0.5 * a * t_ramp ** 2
    if 2 * d_ramp <= distance:
        return 2 * t_ramp + (distance - 2 * d_ramp) / v
    return 2 * math.sqrt(distance / a)


# -------------------------------------------------------------------- plan


def test_recorded_joints_come_back_exactly(tmp_path):
    path = make_file(tmp_path, [Q_A, Q_B, Q_C])
    plan = runner.plan(path, reference=Q_C, speed=1.0, acc=2.0)
    assert [s.name for s in plan.steps] == ["p1", "p2", "p3"]
    for step, q in zip(plan.steps, [Q_A, Q_B, Q_C]):
        assert np.array_equal(step.target, q), (step.name, step.target - q)
        assert step.reference == "recorded"
    assert [s.line for s in plan.steps] == [7, 8, 9]


joint = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(joint, joint, joint, joint, joint, joint), min_size=1, max_size=4))
def test_recorded_joints_property(tmp_path_factory, joint_lists):
    tmp = tmp_path_factory.mktemp("prop")
    qs = [np.array(q) for q in joint_lists]
    path = make_file(tmp, qs)
    plan = runner.plan(path, reference=qs[0], max_joint_move=4 * math.pi, speed=1.0, acc=2.0)
    for step, q in zip(plan.steps, qs):
        assert np.array_equal(step.target, q)


def test_without_recorded_joints_the_previous_choice_is_the_reference(tmp_path):
    # Poses made from Q_A, Q_B; no joints stored.  Starting near Q_A, each
    # choice must be the generating branch (the one nearest the previous).
    path = make_file(tmp_path, [Q_A, Q_B], with_joints=False)
    plan = runner.plan(path, reference=Q_A + 0.01, speed=1.0, acc=2.0)
    assert plan.steps[0].reference == "current"
    assert plan.steps[1].reference == "previous"
    assert np.allclose(plan.steps[0].target, Q_A, atol=1e-9)
    assert np.allclose(plan.steps[1].target, Q_B, atol=1e-9)
    assert np.allclose(plan.steps[1].start, plan.steps[0].target)


def test_reference_picks_another_branch_that_reaches_the_same_pose(tmp_path):
    from ur3dq.kinematics import inverse_kinematics

    pose = forward_kinematics(Q_A)
    others = [s for s in inverse_kinematics(pose) if np.max(np.abs(s - Q_A)) > 0.5]
    assert others, "test pose should have several IK branches"
    other = others[0]
    path = make_file(tmp_path, [Q_A], with_joints=False)
    plan = runner.plan(path, reference=other + 0.001, max_joint_move=2 * math.pi, speed=1.0, acc=2.0)
    target = plan.steps[0].target
    assert np.allclose(target, other, atol=1e-9)
    dp, dr = runner.pose_error(forward_kinematics(target), pose)
    assert dp < 1e-12 and dr < 1e-9


def test_offline_plan_starts_from_home(tmp_path):
    path = make_file(tmp_path, [Q_A])
    plan = runner.plan(path, speed=1.0, acc=2.0)
    assert plan.start_joints is None
    assert np.array_equal(plan.steps[0].start, np.array(runner.HOME))
    assert plan.steps[0].largest_move == pytest.approx(np.max(np.abs(Q_A - np.array(runner.HOME))))


def test_unreachable_pose_names_the_pose_and_line(tmp_path):
    path = make_file(tmp_path, [Q_A])
    from ur3dq.dualquat import DualQuaternion

    far = DualQuaternion.from_pose_vector([1.5, 0.2, 0.3, 0.0, 3.0, 0.0])
    posefile.append(path, far, name="too_far")
    with pytest.raises(UnreachableError) as info:
        runner.plan(path, reference=Q_A)
    err = info.value
    assert err.exit_code == 3
    assert err.pose_name == "too_far"
    assert f"{path}:8" in str(err) and "too_far" in str(err)
    assert err.reason and err.reason in str(err)


def test_unreachable_pose_before_start_at_is_still_refused(tmp_path):
    from ur3dq.dualquat import DualQuaternion

    path = tmp_path / "f.ur3dq"
    posefile.append(path, DualQuaternion.from_pose_vector([0, 0, 2.0, 0, 0, 0]), name="bad")
    posefile.append(path, forward_kinematics(Q_A), name="good", joints=Q_A)
    with pytest.raises(UnreachableError, match="bad"):
        runner.plan(path, reference=Q_A, start_at="good")


def test_large_joint_move_is_refused(tmp_path):
    q2 = Q_A.copy()
    q2[5] += 3.5                                   # wrist 3 spins 200°
    path = make_file(tmp_path, [Q_A, q2])
    with pytest.raises(runner.MoveTooLarge) as info:
        runner.plan(path, reference=Q_A)
    err = info.value
    assert err.exit_code == 2 and isinstance(err, UsageError)
    assert "p2" in str(err) and "wrist 3" in str(err) and "200.5°" in str(err)
    plan = runner.plan(path, reference=Q_A, max_joint_move=3.6)
    assert plan.steps[1].largest_move == pytest.approx(3.5)
    assert runner.JOINT_NAMES[plan.steps[1].leading_joint] == "wrist 3"


def test_first_move_from_current_joints_is_checked(tmp_path):
    path = make_file(tmp_path, [Q_A])
    far_away = Q_A.copy()
    far_away[0] -= 3.3
    with pytest.raises(runner.MoveTooLarge, match="current joints"):
        runner.plan(path, reference=far_away)


def test_loop_repeats_and_checks_the_way_back(tmp_path):
    path = make_file(tmp_path, [Q_A, Q_B, Q_C])
    plan = runner.plan(path, reference=Q_A, loop=2, speed=1.0, acc=2.0)
    assert [s.name for s in plan.steps] == ["p1", "p2", "p3"] * 2
    assert [s.pass_number for s in plan.steps] == [1, 1, 1, 2, 2, 2]
    assert np.array_equal(plan.steps[3].start, Q_C)
    assert plan.steps[3].largest_move == pytest.approx(np.max(np.abs(Q_A - Q_C)))
    q_far = Q_A.copy()
    q_far[3] += 3.2                               # last pose: wrist 1 far from the first pose
    path2 = make_file(tmp_path, [Q_A, Q_A + 0.1 * (q_far - Q_A), q_far], filename="loop2.ur3dq")
    runner.plan(path2, reference=Q_A, loop=1)     # one pass: fine
    with pytest.raises(runner.MoveTooLarge, match="from pose 'p3'"):
        runner.plan(path2, reference=Q_A, loop=2)
    with pytest.raises(UsageError, match="--loop"):
        runner.plan(path, reference=Q_A, loop=0)


def test_start_at(tmp_path):
    path = make_file(tmp_path, [Q_A, Q_B, Q_C], names=["home", "pick", "place"])
    plan = runner.plan(path, reference=Q_B, start_at="pick", loop=2)
    assert [s.name for s in plan.steps] == ["pick", "place", "pick", "place"]
    assert plan.steps[0].largest_move == 0.0
    with pytest.raises(UsageError, match="home, pick, place"):
        runner.plan(path, start_at="nowhere")


@pytest.mark.parametrize("speed,acc,fragment", [
    (3.2, 1.0, "speed 3.2 rad/s is above the UR3's limit of 3.14159"),
    (0.0, 1.0, "positive"),
    (-1.0, 1.0, "positive"),
    (float("nan"), 1.0, "positive"),
    (1.0, 40.5, "acceleration 40.5 rad/s² is above"),
    (1.0, 0.0, "positive"),
])
def test_speed_and_acceleration_limits(tmp_path, speed, acc, fragment):
    path = make_file(tmp_path, [Q_A])
    with pytest.raises(UsageError) as info:
        runner.plan(path, reference=Q_A, speed=speed, acc=acc)
    assert fragment in str(info.value)
    assert info.value.exit_code == 2


def test_fastest_allowed_speed_is_accepted(tmp_path):
    path = make_file(tmp_path, [Q_A])
    plan = runner.plan(path, reference=Q_A, speed=math.pi, acc=40.0)
    assert plan.speed == math.pi and plan.acc == 40.0


def test_defaults_are_no_faster_than_the_pendant():
    assert runner.DEFAULT_SPEED <= 1.05 and runner.DEFAULT_ACC <= 1.4
    assert runner.PENDANT_SPEED == pytest.approx(1.0471975511965976)
    assert runner.PENDANT_ACC == pytest.approx(1.3962634015954636)


def test_robot_mismatch_is_refused(tmp_path):
    path = make_file(tmp_path, [Q_A])
    with pytest.raises(UsageError, match="UR3, not a UR5"):
        runner.plan(path, robot="UR5", reference=Q_A)
    assert runner.plan(path, robot="ur3", reference=Q_A).robot.name == "UR3"


@pytest.mark.parametrize("speed,acc", [(1.0, 2.0), (0.5, 1.0), (3.0, 0.5), (0.2, 40.0)])
def test_durations_are_trapezoids(tmp_path, speed, acc):
    path = make_file(tmp_path, [Q_A, Q_B, Q_A + 0.01])
    plan = runner.plan(path, reference=Q_C, speed=speed, acc=acc)
    for step in plan.steps:
        assert step.duration == pytest.approx(trapezoid(step.largest_move, speed, acc), rel=1e-12)
    assert plan.total_duration == pytest.approx(sum(s.duration for s in plan.steps))


def test_move_duration_both_shapes():
    assert runner.move_duration(2.0, 1.0, 1.0) == pytest.approx(3.0)       # 1 s up, 1 s cruise, 1 s down
    assert runner.move_duration(0.25, 1.0, 1.0) == pytest.approx(1.0)      # triangle: 2·√0.25
    assert runner.move_duration(1.0, 1.0, 1.0) == pytest.approx(2.0)       # exactly at the boundary


def test_tcp_poses(tmp_path):
    tcp = [0.0, 0.0, 0.12, 0.0, 0.0, 0.3]
    path = make_file(tmp_path, [Q_A, Q_B], tcp=tcp, with_joints=False)
    plan = runner.plan(path, reference=Q_A + 0.01)
    assert np.allclose(plan.tcp, tcp)
    assert np.allclose(plan.steps[1].target, Q_B, atol=1e-9)
    # the same file read as flange poses lands elsewhere
    flange = runner.plan(path, reference=Q_A + 0.01, tcp=[0] * 6)
    assert not np.allclose(flange.steps[1].target, Q_B, atol=1e-3)


def test_plan_to_dict_is_json_ready(tmp_path):
    import json

    path = make_file(tmp_path, [Q_A, Q_B])
    data = json.loads(json.dumps(runner.plan(path, reference=Q_A).to_dict()))
    assert [s["name"] for s in data["steps"]] == ["p1", "p2"]
    assert data["steps"][1]["target_rad"] == Q_B.tolist()


def test_singular_flag_on_a_wrist_singular_pose(tmp_path):
    q_singular = np.array([0.2, -1.3, 1.2, -1.5, 0.0, 0.7])
    path = make_file(tmp_path, [Q_A, q_singular])
    plan = runner.plan(path, reference=Q_A)
    assert [s.singular for s in plan.steps] == [False, True]
    assert np.array_equal(plan.steps[1].target, q_singular)


# ----------------------------------------------------------------- execute


class FakeLink:
    """Moves instantly to each target (or misbehaves on request)."""

    def __init__(self, joints, fail_at=None, failure=None, short_by=0.0):
        self.q = np.array(joints, dtype=float)
        self.fail_at = fail_at
        self.failure = failure
        self.short_by = short_by
        self.moves = []
        self.stops = 0
        self.checks = 0
        self.waits = 0

    def check_ready(self):
        self.checks += 1

    def joints(self):
        return self.q.copy()

    def movej(self, q, acc, vel, timeout=None, on_progress=None):
        self.moves.append((np.array(q), acc, vel))
        if self.fail_at is not None and len(self.moves) == self.fail_at:
            raise self.failure
        start = self.q.copy()
        if on_progress is not None:
            on_progress(0.5, start + 0.5 * (np.asarray(q) - start))
        self.q = np.array(q, dtype=float)
        self.q[1] += self.short_by
        return self.q.copy()

    def wait_still(self, timeout=5.0):
        self.waits += 1
        return self.q.copy()

    def stopj(self, acc=2.0):
        self.stops += 1


def test_execute_reaches_every_pose_and_reports_progress(tmp_path):
    path = make_file(tmp_path, [Q_A, Q_B, Q_C])
    plan = runner.plan(path, reference=Q_A, speed=1.2, acc=2.5)
    link = FakeLink(Q_A)
    events = []
    results = runner.execute(plan, link, on_progress=events.append)
    assert [r.step.name for r in results] == ["p1", "p2", "p3"]
    assert all(r.reached and r.position_error < 1e-12 for r in results)
    assert [(m[1], m[2]) for m in link.moves] == [(2.5, 1.2)] * 3
    assert all(np.array_equal(m[0], q) for m, q in zip(link.moves, [Q_A, Q_B, Q_C]))
    kinds = [(e.kind, e.step.name) for e in events]
    assert kinds[:3] == [("start", "p1"), ("moving", "p1"), ("arrived", "p1")]
    assert len(kinds) == 9
    moving = [e for e in events if e.kind == "moving" and e.step.name == "p2"][0]
    assert moving.fraction == pytest.approx(0.5)
    assert link.stops == 0
    assert link.checks >= 4                       # before the run and before every move
    assert link.waits == 3                        # every arrival verified at rest


def test_arrival_short_of_the_target_stops_and_raises(tmp_path):
    path = make_file(tmp_path, [Q_A, Q_B])
    plan = runner.plan(path, reference=Q_A)
    link = FakeLink(Q_A, short_by=0.002)          # 0.11° short on the shoulder
    with pytest.raises(runner.NotArrived) as info:
        runner.execute(plan, link)
    assert info.value.exit_code == 1
    assert "p1" in str(info.value) and info.value.last_pose is None
    assert link.stops == 1 and len(link.moves) == 1


def test_small_errors_within_tolerance_count_as_reached(tmp_path):
    path = make_file(tmp_path, [Q_A])
    plan = runner.plan(path, reference=Q_A)
    results = runner.execute(plan, FakeLink(Q_A, short_by=1e-7))
    assert results[0].reached and 0 < results[0].position_error < 1e-4


@pytest.mark.parametrize("failure,kind,code", [
    (RobotNotReady("The robot is in a protective stop.", state="PROTECTIVE_STOP"), RobotNotReady, 4),
    (ConnectionFailure("The connection to 127.0.0.9 was lost."), ConnectionFailure, 1),
])
def test_failure_mid_run_stops_and_names_the_last_pose(tmp_path, failure, kind, code):
    path = make_file(tmp_path, [Q_A, Q_B, Q_C])
    plan = runner.plan(path, reference=Q_A)
    link = FakeLink(Q_A, fail_at=3, failure=failure)
    with pytest.raises(kind) as info:
        runner.execute(plan, link)
    err = info.value
    assert err.exit_code == code
    assert err.last_pose == "p2"
    assert "last pose reached was 'p2'" in str(err) and "'p3'" in str(err)
    assert link.stops == 1
    if kind is RobotNotReady:
        assert err.state == "PROTECTIVE_STOP"


def test_ctrl_c_sends_stopj_and_raises_interrupted(tmp_path):
    path = make_file(tmp_path, [Q_A, Q_B])
    plan = runner.plan(path, reference=Q_A)
    link = FakeLink(Q_A, fail_at=2, failure=KeyboardInterrupt())
    with pytest.raises(Interrupted) as info:
        runner.execute(plan, link)
    assert info.value.exit_code == 130 and info.value.last_pose == "p1"
    assert link.stops == 1


def test_an_exception_in_the_progress_callback_stops_the_robot(tmp_path):
    path = make_file(tmp_path, [Q_A, Q_B])
    plan = runner.plan(path, reference=Q_A)
    link = FakeLink(Q_A)

    def broken(event):
        if event.kind == "moving":
            raise RuntimeError("display broke")

    with pytest.raises(RuntimeError):
        runner.execute(plan, link, on_progress=broken)
    assert link.stops == 1


def test_robot_moved_since_planning_is_rechecked(tmp_path):
    path = make_file(tmp_path, [Q_A])
    plan = runner.plan(path, reference=Q_A)
    moved = Q_A.copy()
    moved[0] += 3.3
    link = FakeLink(moved)
    with pytest.raises(runner.MoveTooLarge, match="current joints"):
        runner.execute(plan, link)
    assert link.moves == []


def test_pose_error_is_sign_insensitive():
    a = forward_kinematics(Q_A)
    from ur3dq.dualquat import DualQuaternion

    minus = DualQuaternion.from_coefficients(-np.asarray(a.coefficients))
    assert runner.pose_error(a, minus) == pytest.approx((0.0, 0.0), abs=1e-12)
    b = forward_kinematics(Q_A + np.array([0, 0, 0, 0, 0, 0.01]))   # wrist 3 only turns the flange
    dp, dr = runner.pose_error(a, b)
    assert dp < 1e-12 and dr == pytest.approx(0.01, rel=1e-9)


def test_arm_not_at_rest_after_the_move_stops_and_raises(tmp_path):
    path = make_file(tmp_path, [Q_A, Q_B])
    plan = runner.plan(path, reference=Q_A)
    link = FakeLink(Q_A)

    def never_still(timeout=5.0):
        raise RobotNotReady("The robot did not come to rest within 2 s.", state="MOVING")

    link.wait_still = never_still
    with pytest.raises(RobotNotReady) as info:
        runner.execute(plan, link)
    assert info.value.state == "MOVING" and info.value.exit_code == 4
    assert "'p1'" in str(info.value) and link.stops == 1 and len(link.moves) == 1


def test_hand_rounded_coefficients_are_planned_on_the_nearest_rigid_pose(tmp_path):
    """A file accepts |r| = 1 and r·d = 0 within 1e-6 (numbers rounded by hand).

    Such a pose is not exactly rigid; the plan must solve the nearest rigid
    pose (and reach it) instead of calling the pose unreachable because no
    joint vector reproduces the raw coefficients to 1e-9.
    """
    exact = forward_kinematics(Q_A).coefficients
    rounded = [float(f"{c:.7f}") for c in exact]           # what a person typing 7 decimals writes
    raw = np.array(rounded)
    assert 1e-9 < abs(np.linalg.norm(raw[:4]) - 1) or 1e-9 < abs(raw[:4] @ raw[4:])   # really not rigid
    path = tmp_path / "rounded.ur3dq"
    path.write_text("# ur3dq poses v1\n# robot: UR3\nrounded " + " ".join(map(repr, rounded)) + "\n")
    plan = runner.plan(path, reference=Q_A)
    (step,) = plan.steps
    dp, dr = runner.pose_error(forward_kinematics(step.target), raw)
    assert dp < 1e-6 and dr < 1e-6                          # lands on the written pose to its own precision
    assert np.max(np.abs(step.target - Q_A)) < 1e-5         # on the taught branch
