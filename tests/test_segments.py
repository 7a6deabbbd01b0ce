"""ur3dq.segments: one Cartesian segment checked before motion (branch, workspace, limits, speeds)."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from ur3dq import paths, segments
from ur3dq.dualquat import dq_from_rotation_translation, dq_translation, quat_multiply
from ur3dq.errors import UsageError
from ur3dq.kinematics import choose, fk_batch, ik_batch, pose_error
from ur3dq.mock.motion import Trapezoid
from ur3dq.robots import get_robot

pytestmark = pytest.mark.timeout(120)

NORMAL = np.array([0.5, -1.2, 1.1, -1.5, -1.6, 0.3])


def moved(pose, dt, rotation=None):
    """``pose`` translated by ``dt`` (base frame) and, optionally, pre-rotated by the quaternion ``rotation``."""
    r = pose[:4] if rotation is None else quat_multiply(rotation, pose[:4])
    return dq_from_rotation_translation(r, dq_translation(pose) + np.asarray(dt, dtype=float))


def start_joints(pose, near):
    sols, valid = ik_batch(pose[None])
    return choose(sols[0][valid[0]], near)


def assert_fk_reproduces(check, tol=1e-9):
    dp, da = pose_error(fk_batch(check.joints), check.poses)
    assert dp.max() <= tol and da.max() <= tol


def wrist_case(tilt_deg):
    """A 10 cm line along y whose constant orientation is ``tilt_deg`` off the wrist-singular one (θ5 = 0)."""
    qm = np.array([0.3, -1.4, 1.3, -1.5, 0.0, 0.2])
    pm = fk_batch(qm)
    h = math.radians(tilt_deg) / 2
    tilt = np.array([math.cos(h), math.sin(h), 0.0, 0.0])
    a = moved(pm, [0, -0.05, 0], tilt)
    b = moved(pm, [0, 0.05, 0], tilt)
    return a, b, start_joints(a, qm)


def test_vertical_descent_of_5_cm_passes():
    p0 = fk_batch(NORMAL)
    p1 = moved(p0, [0, 0, -0.05])
    c = segments.check_segment(p0, p1, NORMAL, "l", 0.25, 1.2, names=("above_pick", "pick"))
    assert c.ok and c.problem is None and not c.path_problem
    assert c.s.size == 51 and c.length == pytest.approx(0.05, abs=1e-12) and c.angle == pytest.approx(0, abs=1e-12)
    assert np.array_equal(c.joints[0], NORMAL)
    assert_fk_reproduces(c)
    dp, da = pose_error(fk_batch(c.final_joints), p1)
    assert dp <= 1e-9 and da <= 1e-9
    # the TCP positions (by FK of the followed joints) lie on the straight line
    tcp = dq_translation(fk_batch(c.joints))
    assert paths.distance_to_path(tcp, dq_translation(np.stack([p0, p1]))).max() <= 1e-9
    assert c.duration == pytest.approx(2 * math.sqrt(0.05 / 1.2))     # a triangle: D < v²/a
    assert np.all(c.peak_joint_speed <= get_robot("UR3").max_joint_speed)
    assert c.max_speed == math.inf


@pytest.mark.parametrize("kind", ["l", "s"])
def test_turning_segment_followed_and_reproduced(kind):
    p0 = fk_batch(NORMAL)
    turn = np.array([math.cos(0.3), 0.0, 0.0, math.sin(0.3)])       # 34° about the base z
    p1 = moved(p0, [0.04, 0.03, -0.02], turn)
    c = segments.check_segment(p0, p1, NORMAL, kind, 0.1, 1.2)
    assert c.ok, c.problem
    assert_fk_reproduces(c)
    steps = np.abs(np.diff(c.joints, axis=0)).max()
    assert steps < segments.JUMP_FLOOR                                # one smooth branch
    if kind == "s":
        assert c.length > np.linalg.norm(dq_translation(p1) - dq_translation(p0))   # the helix is longer than the chord


def test_peak_joint_speeds_match_a_time_simulation_of_the_trapezoid():
    """Independent of the finite differences in D: play the trapezoid in time, interpolate the joints, differentiate."""
    p0 = fk_batch(NORMAL)
    p1 = moved(p0, [0.15, 0.1, -0.05])
    v, a = 0.2, 0.8
    c = segments.check_segment(p0, p1, NORMAL, "l", v, a)
    prof = Trapezoid.plan(c.distance, a, v)
    assert c.duration == pytest.approx(prof.duration, rel=1e-12)
    t = np.linspace(0, prof.duration, 20001)
    x = np.array([prof.position(float(u)) for u in t])
    q = np.stack([np.interp(x, c.distance * c.s, c.joints[:, j]) for j in range(6)], axis=1)
    qd = np.abs(np.diff(q, axis=0) / np.diff(t)[:, None]).max(axis=0)
    assert np.allclose(c.peak_joint_speed, qd, rtol=0.03, atol=1e-3)


def test_line_near_the_wrist_singularity_is_refused_with_the_largest_feasible_speed():
    a, b, q0 = wrist_case(2.0)
    c = segments.check_segment(a, b, q0, "l", 0.25, 1.2, names=("lift", "place"))
    assert not c.ok and not c.path_problem
    assert c.closest["wrist"][0] < 2.0 and 0.3 < c.closest["wrist"][1] < 0.7
    assert c.problem.startswith("segment lift→place passes ")
    assert "from the wrist singularity" in c.problem and "or use move=j" in c.problem
    suggested = float(re.search(r"at most v=([0-9.]+) m/s", c.problem).group(1))
    assert 0 < suggested <= c.max_speed < 0.25
    rob = get_robot("UR3")
    for v in (c.max_speed, suggested):
        again = segments.check_segment(a, b, q0, "l", v, 1.2, names=("lift", "place"))
        assert again.ok, again.problem
        assert np.all(again.peak_joint_speed <= segments.SPEED_MARGIN * rob.max_joint_speed * (1 + 1e-9))
        assert np.all(again.peak_joint_acc <= segments.SPEED_MARGIN * rob.max_joint_acc * (1 + 1e-9))
    # and it is the largest: a fifth faster is refused again
    assert not segments.check_segment(a, b, q0, "l", 1.2 * c.max_speed, 1.2).ok


@settings(max_examples=15, deadline=None)
@given(st.floats(1.5, 8.0), st.floats(0.05, 0.5), st.floats(0.3, 3.0))
def test_max_speed_passes_whatever_the_requested_speed(tilt, v, a):
    start, end, q0 = wrist_case(tilt)
    c = segments.check_segment(start, end, q0, "l", v, a)
    if c.path_problem or c.max_speed in (0.0, math.inf):
        return
    assert segments.check_segment(start, end, q0, "l", c.max_speed, a).ok
    if v <= c.max_speed:
        assert c.ok, c.problem                      # monotone: slower than a feasible speed is feasible
    slower = segments.check_segment(start, end, q0, "l", 0.5 * c.max_speed, a)
    assert slower.ok and slower.max_speed == pytest.approx(c.max_speed, rel=1e-12)   # max_speed does not depend on v


def test_line_that_leaves_the_workspace_is_refused_with_where():
    p0 = fk_batch(NORMAL)
    p1 = moved(p0, [-0.5, 0, 0])
    c = segments.check_segment(p0, p1, NORMAL, "l", 0.25, 1.2, names=("a", "far"))
    assert not c.ok and c.path_problem and c.max_speed == 0.0
    m = re.search(r"segment a→far leaves the workspace at (\d+) % \(x=(-?[0-9.]+) y=(-?[0-9.]+) z=(-?[0-9.]+) mm\)",
                  c.problem)
    assert m, c.problem
    # independently: the first sample with no IK solution at all
    sols, valid = ik_batch(c.poses)
    first = int(np.argmax(~valid.any(axis=1)))
    assert not valid[first].any()
    assert int(m.group(1)) == pytest.approx(100 * c.s[first], abs=1.0)
    xyz = np.array([float(m.group(i)) for i in (2, 3, 4)]) / 1000
    assert np.abs(xyz - dq_translation(c.poses[first])).max() <= 1e-4
    assert np.all(np.isnan(c.joints[first:])) and np.all(np.isfinite(c.joints[:first]))


def test_branch_flip_is_refused():
    a, b, q0 = wrist_case(0.5)
    c = segments.check_segment(a, b, q0, "l", 0.25, 1.2, names=("lift", "place"))
    assert not c.ok and c.path_problem and c.max_speed == 0.0
    assert "cannot stay on one IK branch" in c.problem and "use move=j" in c.problem
    # refused whatever the speed: the path itself cannot be followed
    assert segments.check_segment(a, b, q0, "l", 0.001, 1.2).path_problem


def test_shoulder_singularity_tangent_line_passes_and_near_miss_is_slowed():
    rob = get_robot("UR3")
    t2, t3 = -1.2, -0.8
    t234 = math.asin(-(rob.a2 * math.cos(t2) + rob.a3 * math.cos(t2 + t3)) / rob.d5)
    q = np.array([0.0, t2, t3, t234 - t2 - t3, 1.0, 0.3])              # wrist point on the singular cylinder
    p = fk_batch(q)
    tangent = segments.check_segment(moved(p, [-0.03, 0, 0]), moved(p, [0.03, 0, 0]),
                                     start_joints(moved(p, [-0.03, 0, 0]), q), "l", 0.25, 1.2)
    assert tangent.ok, tangent.problem
    assert tangent.closest["shoulder"][0] < 1e-6 and tangent.closest["shoulder"][1] == pytest.approx(0.5)
    assert_fk_reproduces(tangent)
    a, b = moved(p, [-0.03, -0.0005, 0]), moved(p, [0.03, -0.0005, 0])
    near = segments.check_segment(a, b, start_joints(a, q), "l", 0.25, 1.2)
    assert not near.ok and not near.path_problem
    assert near.closest["shoulder"][0] == pytest.approx(0.5, abs=1e-6)
    assert "from the shoulder singularity" in near.problem
    assert segments.check_segment(a, b, start_joints(a, q), "l", near.max_speed, 1.2).ok


def test_joint_limit_is_refused():
    q = NORMAL.copy()
    q[5] = 6.1                                                          # wrist 3 near its +2π limit
    p0 = fk_batch(q)
    # turn about the tool axis (flange z) by +0.5 rad: wrist 3 would go to ~6.6 rad
    r = quat_multiply(p0[:4], [math.cos(0.25), 0, 0, math.sin(0.25)])
    p1 = dq_from_rotation_translation(r, dq_translation(p0))
    c = segments.check_segment(p0, p1, q, "l", 0.25, 1.2)
    assert not c.ok and c.path_problem
    assert "takes wrist 3 to" in c.problem and "outside its joint limits" in c.problem
    # the other way round is fine
    r = quat_multiply(p0[:4], [math.cos(0.25), 0, 0, -math.sin(0.25)])
    back = segments.check_segment(p0, dq_from_rotation_translation(r, dq_translation(p0)), q, "l", 0.25, 1.2)
    assert back.ok, back.problem
    assert back.final_joints[5] == pytest.approx(5.6, abs=1e-9)


def test_start_joints_must_match_the_start_pose():
    p0 = fk_batch(NORMAL)
    other = NORMAL + [0.1, 0, 0, 0, 0, 0]
    c = segments.check_segment(p0, moved(p0, [0, 0, -0.05]), other, "l", 0.25, 1.2)
    assert not c.ok and c.path_problem and "start joints do not reach the start pose" in c.problem


def test_to_dict_is_json():
    a, b, q0 = wrist_case(2.0)
    for c in (segments.check_segment(a, b, q0, "l", 0.25, 1.2),
              segments.check_segment(fk_batch(NORMAL), moved(fk_batch(NORMAL), [0, 0, -0.05]), NORMAL, "s", 0.25, 1.2)):
        d = json.loads(json.dumps(c.to_dict(), allow_nan=False))
        assert d["ok"] == c.ok and d["problem"] == c.problem and d["samples"] == c.s.size
        assert d["closest"]["wrist"]["distance_deg"] == pytest.approx(c.closest["wrist"][0])
        assert d["closest"]["shoulder"]["distance_mm"] == pytest.approx(c.closest["shoulder"][0])
        assert d["final_joints_rad"] == pytest.approx(c.joints[-1].tolist())


def test_bad_arguments_are_usage_errors():
    p0 = fk_batch(NORMAL)
    with pytest.raises(UsageError, match="unknown kind"):
        segments.check_segment(p0, p0, NORMAL, "j", 0.25, 1.2)
    with pytest.raises(UsageError, match="TCP speed"):
        segments.check_segment(p0, p0, NORMAL, "l", 0.0, 1.2)
    with pytest.raises(UsageError, match="TCP acceleration"):
        segments.check_segment(p0, p0, NORMAL, "l", 0.25, float("nan"))


def test_zero_length_segment():
    p0 = fk_batch(NORMAL)
    c = segments.check_segment(p0, p0, NORMAL, "s", 0.25, 1.2)
    assert c.ok and c.duration == 0.0 and c.max_speed == math.inf and c.s.size == 2
    assert np.abs(c.final_joints - NORMAL).max() <= 1e-12


def naive_follow(solutions, valid, start):
    """The rule written as a plain loop: at each sample the nearest valid solution, shifted by 2π towards the
    previous; on a tie (within 1e-9 relative, the follower's own rule) the branch it is on stays."""
    out = np.full((solutions.shape[0], 6), np.nan)
    prev = np.asarray(start, dtype=float)
    on = None
    for i in range(solutions.shape[0]):
        if not valid[i].any():
            return out, i
        shifted = solutions[i] + 2 * np.pi * np.round((prev - solutions[i]) / (2 * np.pi))
        d2 = np.where(valid[i], np.sum((shifted - prev) ** 2, axis=1), np.inf)
        best = int(np.argmin(d2))
        if on is not None and valid[i, on] and d2[on] <= d2[best] * (1 + 1e-9) + segments._SAME ** 2:
            best = on
        prev = shifted[best]
        on = best
        out[i] = prev
    return out, solutions.shape[0]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6), st.lists(st.floats(-0.6, 0.6), min_size=6, max_size=6),
       st.integers(2, 1500))
def test_vectorised_branch_following_equals_the_plain_loop(q_start, q_move, n):
    """Joint-space lines (crossing singularities, 2π wraps, branch changes) through FK and ik_batch."""
    q0 = np.asarray(q_start)
    path = q0 + np.linspace(0, 1, n)[:, None] * np.asarray(q_move) * 4
    sols, valid = ik_batch(fk_batch(path))
    got, stop = segments.follow_branch(sols, valid, q0)
    want, want_stop = naive_follow(sols, valid, q0)
    assert stop == want_stop
    assert np.array_equal(np.isnan(got), np.isnan(want))
    assert np.nanmax(np.abs(got - want)) <= 1e-12


def test_peaks_between_coarse_samples_near_the_wrist_singularity_are_not_missed():
    # θ5 from +0.35 to −0.35 rad: the line passes 0.9° from the wrist singularity, where the wrist
    # swings by up to 0.5 rad between the 0.5° samples.  The peak elbow speed must agree with a
    # path sampled 40 times finer (and with what the mock controller measures on its own table).
    from ur3dq.kinematics import ik_batch

    qa = np.array([0.3, -1.5, 1.6, -1.6, 0.35, 0.2])
    a = fk_batch(qa)
    b = fk_batch(np.array([0.3, -1.5, 1.6, -1.6, -0.35, 0.2]))
    c = segments.check_segment(a, b, qa, "l", 0.08, 1.2)
    assert c.ok, c.problem
    s = np.linspace(0, 1, 40 * (c.s.size - 1) + 1)
    sols, valid = ik_batch(paths.line_poses(a, b, s), "UR3", reference=qa)
    fine, stop = segments.follow_branch(sols, valid, qa)
    assert stop == s.size
    d = c.distance
    dq = np.abs(np.gradient(fine, d * s, axis=0))
    peak_fine = dq.max(axis=0) * c.v                # the cruise speed holds at the middle of the line
    assert np.allclose(c.peak_joint_speed[1:4], peak_fine[1:4], rtol=0.03), (c.peak_joint_speed, peak_fine)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3.1, 3.1), min_size=6, max_size=6), st.sampled_from(["UR3", "UR5e", "UR10"]))
def test_one_branch_ik_is_the_batch_column_where_clear(q, robot):
    # ik_branch (the fast path of following a branch) equals ik_batch's column of the same branch
    from ur3dq.kinematics import ik_branch

    q = np.asarray(q)
    poses = fk_batch(np.stack([q, q + 0.01, q - 0.02]), robot)
    sols, valid = ik_batch(poses, robot)
    k = segments._branch_of(q, get_robot(robot))
    from ur3dq.check import singularities

    if not singularities(q, robot, tolerance=math.radians(2)):     # away from them the branch is well defined
        assert valid[0, k] and np.abs(segments._wrap(sols[0, k] - q)).max() < 1e-9
    for b in range(8):
        joints, clear = ik_branch(poses, b, robot)
        assert not np.any(clear & ~valid[:, b])
        if clear.any():
            diff = segments._wrap(joints[clear] - sols[clear, b])
            assert np.abs(diff).max() < 1e-9


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(-3.1, 3.1), min_size=6, max_size=6), st.sampled_from(["UR3", "UR5e", "UR10"]))
def test_singularity_distances_from_the_ik_equal_those_from_the_joints(q, robot):
    # the fast path takes the distances from ik_branch's intermediates; the slow path computes them from the
    # joints: one quantity, two formulas, equal wherever the branch exists
    from ur3dq.kinematics import ik_branch

    rob = get_robot(robot)
    q = np.asarray(q)
    poses = fk_batch(np.stack([q, q + 0.013, q - 0.021]), robot)
    for b in range(8):
        joints, clear, dist = ik_branch(poses, b, robot, distances=True)
        ok = np.isfinite(joints).all(axis=1)
        assert np.array_equal(np.isfinite(dist).all(axis=1), ok)
        if not ok.any():
            continue
        per = segments._singular_distances(joints[ok], rob)
        assert np.allclose(1000.0 * dist[ok, 0], per["shoulder"], rtol=1e-9, atol=1e-6)    # mm
        assert np.allclose(1000.0 * dist[ok, 1], per["elbow"], rtol=1e-9, atol=1e-6)
        assert np.allclose(np.degrees(dist[ok, 2]), per["wrist"], rtol=1e-9, atol=1e-6)   # degrees


def test_fast_and_full_branch_following_agree_on_a_clear_line(monkeypatch):
    p0 = fk_batch(NORMAL)
    p1 = moved(p0, [0.15, 0.1, -0.05])
    fast = segments.check_segment(p0, p1, NORMAL, "l", 0.2, 0.8)
    calls = []
    real = segments.ik_branch_rows

    def no_fast_path(poses, branch, robot, tcp=None, **kwargs):
        calls.append(branch)
        rows, clear, dist = real(poses, branch, robot, tcp=tcp, **kwargs)
        return rows, np.zeros_like(clear), dist     # never clear: the full path is taken
    monkeypatch.setattr(segments, "ik_branch_rows", no_fast_path)
    full = segments.check_segment(p0, p1, NORMAL, "l", 0.2, 0.8)
    assert calls, "the fast path was asked"
    assert np.abs(fast.joints - full.joints).max() < 1e-12
    assert np.allclose(fast.peak_joint_speed, full.peak_joint_speed, rtol=1e-9)
