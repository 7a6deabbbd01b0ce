"""Planning in an arm's calibrated model (issue 14, item 4): ``runner.plan(..., calibration=)`` and
``check.check_poses(..., calibration=)``, offline, against independently computed calibrated FK.

Files are made the way ``record`` makes them on arm A: the pose is A's calibrated FK of the taught joints,
and the header names A's checksums.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ur3dq import check, posefile, runner
from ur3dq.calibrated import fk_batch_calibrated, inverse_kinematics_calibrated, perturbed_calibration
from ur3dq.dualquat import DualQuaternion
from ur3dq.errors import UnreachableError, UsageError
from ur3dq.kinematics import forward_kinematics, pose_error

A = perturbed_calibration("UR3", seed=4, position_error=1.5e-3, angle_error=1.5e-3, checksums=[1, 2, 3, 4, 5, 6])
B = perturbed_calibration("UR3", seed=7, position_error=1.5e-3, angle_error=1.5e-3, checksums=[7, 8, 9, 10, 11, 12])
TAUGHT = [(0.3, -1.2, 1.1, -1.4, -1.3, 0.4), (0.5, -1.0, 0.9, -1.5, -1.2, 0.6), (0.2, -1.3, 1.3, -1.6, -1.4, 0.2)]


def _pose(q, cal):
    return DualQuaternion.from_coefficients(fk_batch_calibrated(np.asarray([q], dtype=float), cal)[0])


def _file(tmp_path, cal=A, taught=TAUGHT, moves=None, joints=True):
    header = "# ur3dq poses v2\n# robot: UR3\n"
    if cal is not None:
        header += "# kinematics: " + posefile.kinematics_text(cal.checksums) + "\n"
    body = ""
    for k, q in enumerate(taught):
        pose = _pose(q, cal) if cal is not None else forward_kinematics(q)
        body += posefile.format_pose_line(f"p{k}", pose, joints=q if joints else None,
                                          move=(moves or ["j"] * len(taught))[k])
    path = tmp_path / "taught.ur3dq"
    path.write_text(header + body)
    return posefile.read(path)


def _miss(q, pose, cal):
    return pose_error(_pose(q, cal), pose)


def test_the_same_calibration_replays_the_recorded_joints_bit_for_bit(tmp_path):
    pf = _file(tmp_path)
    plan = runner.plan(pf, reference=TAUGHT[0], calibration=A)
    assert plan.model is A and plan.model_note is None
    assert [step.target.tobytes() for step in plan.steps] == [np.asarray(q).tobytes() for q in TAUGHT]


def test_another_calibration_re_solves_every_pose_to_the_same_tcp(tmp_path):
    pf = _file(tmp_path)
    plan = runner.plan(pf, reference=TAUGHT[0], calibration=B)
    assert plan.model is B and "recorded joints are not replayed" in plan.model_note
    for step, q in zip(plan.steps, TAUGHT):
        dp, dr = _miss(step.target, step.pose, B)
        replayed = _miss(q, step.pose, B)[0]
        assert dp <= 1e-12 and dr <= 1e-12
        assert replayed > 1e-3                                   # the recorded joints: millimetres off on B
        assert np.abs(step.target - q).max() < 0.05              # the same branch, near the recorded joints
    # the moves follow the new targets
    assert plan.steps[1].start.tobytes() == plan.steps[0].target.tobytes()
    assert plan.steps[1].largest_move == pytest.approx(np.abs(plan.steps[1].target - plan.steps[0].target).max())


def test_a_nominal_file_on_a_calibrated_arm_is_planned_nominally(tmp_path):
    pf = _file(tmp_path, cal=None)
    plan = runner.plan(pf, reference=TAUGHT[0], calibration=B)
    assert plan.model is None and "planned in the nominal model" in plan.model_note
    assert [step.target.tolist() for step in plan.steps] == [list(q) for q in TAUGHT]
    assert runner.plan(pf, reference=TAUGHT[0]).model_note is None


def test_a_calibrated_file_on_a_nominal_arm_is_re_solved_nominally(tmp_path):
    pf = _file(tmp_path)
    plan = runner.plan(pf, reference=TAUGHT[0])
    assert plan.model is None and "re-solved in the nominal model" in plan.model_note
    for step in plan.steps:
        dp, dr = pose_error(forward_kinematics(step.target), step.pose)
        assert dp <= 1e-9 and dr <= 1e-9


def test_straight_lines_are_followed_in_the_arms_model(tmp_path):
    pf = _file(tmp_path, moves=["j", "l", "l"])
    plan = runner.plan(pf, reference=TAUGHT[0], calibration=B)
    for step in plan.steps[1:]:
        seg = step.segment
        assert step.move == "l" and seg is not None and seg.ok
        fk = fk_batch_calibrated(np.asarray(seg.joints), B)
        dp, dr = pose_error(fk, np.asarray(seg.poses))
        assert dp.max() <= 1e-12 and dr.max() <= 1e-12         # every sample's joints are B's solution
        assert seg.joints[-1].tobytes() == step.target.tobytes()
        assert np.abs(np.diff(seg.joints, axis=0)).max() < 0.05  # one branch, no jumps between samples


def test_a_calibration_of_another_model_is_refused(tmp_path):
    pf = _file(tmp_path)
    other = perturbed_calibration("UR5", seed=1)
    with pytest.raises(UsageError, match="calibration is a UR5's"):
        runner.plan(pf, calibration=other)
    with pytest.raises(UsageError, match="calibration is a UR5's"):
        check.check_poses(pf, calibration=other)


def test_check_reports_the_calibrated_solutions(tmp_path):
    pf = _file(tmp_path)
    report = check.check_poses(pf, calibration=B)
    data = report.to_dict()
    assert data["kinematics"].startswith("calibrated 00000007") and "re-solved" in data["kinematics_note"]
    for c, pose in zip(report.poses, pf.poses):
        dp, dr = _miss(c.joints, pose.pose, B)
        assert c.reachable and dp <= 1e-12 and dr <= 1e-12
    same = check.check_poses(pf, calibration=A)
    assert [c.joints.tolist() for c in same.poses] == [list(q) for q in TAUGHT] and same.model_note is None


@settings(max_examples=15, deadline=None)
@example([0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, False)   # elbow stretched: the nominal choice fails, the model's does not
@example([0.0, 0.0, 0.0, 2.0, 0.0, 0.0], 1.0, False)   # (found by hypothesis: a nominal wrist-3 jump of 180°)
@example([0.0, 0.0, 0.0, 3.0, 0.0, 0.0], 1.5, True)    # stretched, 3 mm beyond B's reach: decided at once, said so
@given(st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6), st.floats(0.2, 2.9), st.booleans())
def test_any_taught_pose_is_reached_on_another_calibration(q, q5, flip):
    q = np.array(q)
    q[4] = -q5 if flip else q5                   # keep clear of the wrist singularity: its θ4/θ6 split is free
    pf = posefile.PoseFile("mem.ur3dq", A.robot, poses=[posefile.Pose("p", _pose(q, A), q, 4)], version=2,
                           kinematics=A.checksums)
    try:
        plan = runner.plan(pf, reference=q, calibration=B)
    except UnreachableError as exc:              # allowed only where B's arm truly cannot reach A's pose
        assert "calibrated model" in str(exc)
        found = inverse_kinematics_calibrated(pf.poses[0].pose, B)
        limits = np.asarray(B.joint_limits)
        assert not np.any(np.all((found >= limits[:, 0]) & (found <= limits[:, 1]), axis=1)), (str(exc), found)
        return
    dp, dr = _miss(plan.steps[0].target, pf.poses[0].pose, B)
    assert dp <= 1e-12 and dr <= 1e-12
