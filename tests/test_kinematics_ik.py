"""Inverse kinematics: accuracy, completeness, singularities, unreachable poses (kinematics.md §4, §6).

Accuracy is checked against the independent DH matrix product of
``helpers_dq``: every returned solution must reproduce the pose to 1e-12 m
and 1e-12 rad.  Completeness: the joints that generated a pose are among
the solutions modulo 2π.  Near the shoulder and elbow singularities the
joints are determined only to ~sqrt(machine epsilon) (the pose depends on
them quadratically), so completeness is checked to 1e-5 rad there and to
1e-9 rad elsewhere.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers_dq import dh_forward_batch, wrapped_distance
from ur3dq.dualquat import DualQuaternion, dq_to_matrix
from ur3dq.errors import UnreachableError, UsageError
from ur3dq.kinematics import (
    IKResult,
    choose,
    configuration,
    fk_batch,
    forward_kinematics,
    ik_batch,
    inverse_kinematics,
    solve,
)
from ur3dq.robots import ROBOTS

PI = math.pi
MODELS = list(ROBOTS)


def fk_errors(q, poses, name):
    """Position (m) and rotation-matrix (≈ rad) errors of joint vectors against poses, via the independent DH product."""
    r = ROBOTS[name]
    m = dh_forward_batch(np.atleast_2d(q), r.d, r.a, r.alpha)
    target = dq_to_matrix(np.atleast_2d(poses))
    dp = np.linalg.norm(m[:, :3, 3] - target[:, :3, 3], axis=1)
    dr = np.abs(m[:, :3, :3] - target[:, :3, :3]).max(axis=(1, 2))
    return dp, dr


def assert_all_solutions_exact(sol, pose, name, tol=1e-12):
    sol = np.atleast_2d(sol)
    assert len(sol) > 0, "no solution"
    dp, dr = fk_errors(sol, np.repeat(np.atleast_2d(pose), len(sol), axis=0), name)
    assert dp.max() <= tol and dr.max() <= tol, (dp.max(), dr.max())


def wrist_point_distance(q, name):
    """ρ: distance of the wrist-2 point from the base axis (independent: DH frame 4's origin)."""
    r = ROBOTS[name]
    m = dh_forward_batch(np.atleast_2d(q), r.d, r.a, r.alpha)
    p5 = m[:, :3, 3] - r.d6 * m[:, :3, 2]
    return np.hypot(p5[:, 0], p5[:, 1])


# --- random poses, every model -------------------------------------------------

@pytest.mark.parametrize("name", MODELS)
def test_batch_fk_of_ik_and_completeness_thousands(name):
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    q = rng.uniform(-PI, PI, size=(4000, 6))
    poses = fk_batch(q, name)
    sols, valid = ik_batch(poses, name)
    assert sols.shape == (4000, 8, 6) and valid.shape == (4000, 8)
    assert valid.any(axis=1).all(), "a pose made by FK was declared unreachable"
    rep = np.repeat(poses, 8, axis=0)[valid.ravel()]
    dp, dr = fk_errors(sols[valid], rep, name)
    assert dp.max() <= 1e-12 and dr.max() <= 1e-12
    assert np.isnan(sols[~valid]).all()
    assert np.abs(sols[valid]).max() <= PI  # wrapped
    # completeness modulo 2π
    d = np.nanmin(np.where(valid, wrapped_distance(sols, q[:, None, :]), np.inf), axis=1)
    assert np.mean(d <= 1e-9) >= 0.999 and d.max() <= 1e-5
    # generic poses have all 8 solutions
    assert np.median(valid.sum(axis=1)) == 8 or valid.mean() > 0.8


@pytest.mark.parametrize("name", MODELS)
def test_solve_matches_batch_and_finds_the_generator(name):
    rng = np.random.default_rng(7)
    q = rng.uniform(-PI, PI, size=(150, 6))
    poses = fk_batch(q, name)
    sols, valid = ik_batch(poses, name)
    for i in range(len(q)):
        res = solve(poses[i], name)
        assert isinstance(res, IKResult) and res.reason is None
        assert np.abs(res.solutions).max() <= PI
        assert np.array_equal(inverse_kinematics(poses[i], name), res.solutions)
        assert_all_solutions_exact(res.solutions, poses[i], name)
        assert wrapped_distance(res.solutions, q[i]).min() <= 1e-9
        # the same set as ik_batch's valid rows
        b = sols[i][valid[i]]
        assert len(res.solutions) == len(b)
        assert all(wrapped_distance(b, s).min() <= 1e-9 for s in res.solutions)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(-2 * PI, 2 * PI), min_size=6, max_size=6), st.sampled_from(MODELS))
def test_property_generator_found_with_reference(q, name):
    q = np.array(q)
    pose = forward_kinematics(q, name)
    sols = inverse_kinematics(pose, name, near=q)
    assert 1 <= len(sols) <= 8
    assert_all_solutions_exact(sols, pose.coefficients, name)
    # sorted by distance to the reference
    dist = np.linalg.norm(sols - q, axis=1)
    assert np.all(np.diff(dist) >= -1e-15)
    chosen = choose(sols, q, ROBOTS[name].joint_limits)
    assert np.all(np.abs(chosen) <= 2 * PI)
    # (choose clips values up to LIMIT_SLACK = 1e-9 rad past a limit onto it)
    assert_all_solutions_exact(chosen, pose.coefficients, name, tol=1e-8)
    if _near_singularities(q, name) >= 2:
        return  # two singularities at once: completeness is not defined to better than rounding (see _away)
    # the generator is among the solutions, and choose brings back the recorded joints ...
    assert wrapped_distance(sols, q).min() <= 1e-5
    if np.all(2 * PI - np.abs(q) > 1e-6):
        # ... unless a joint sits on a limit, where the solution ~1e-8 past it is not allowed
        assert np.max(np.abs(chosen - q)) <= 1e-5


def test_recorded_pose_replays_to_exactly_the_recorded_joints():
    rng = np.random.default_rng(5)
    for q in rng.uniform(-2 * PI, 2 * PI, size=(300, 6)):
        pose = forward_kinematics(q)
        chosen = choose(inverse_kinematics(pose, near=q), q, ROBOTS["UR3"].joint_limits)
        assert np.array_equal(chosen, q)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-PI, PI), min_size=6, max_size=6), st.lists(st.floats(-0.2, 0.2), min_size=6, max_size=6))
def test_tcp_offset_is_removed_before_solving(q, offset):
    q = np.array(q)
    tool = forward_kinematics(q, "UR5e", tcp=offset)
    sols = inverse_kinematics(tool, "UR5e", near=q, tcp=offset)
    flange = forward_kinematics(q, "UR5e")
    assert_all_solutions_exact(sols, flange.coefficients, "UR5e")
    assert wrapped_distance(sols, q).min() <= 1e-5
    bs, bv = ik_batch(tool.coefficients[None], "UR5e", tcp=offset, reference=q)
    rows = bs[0][bv[0]]
    # (near singularities the two may pick different, equally exact members: compare each with the pose)
    assert_all_solutions_exact(rows, flange.coefficients, "UR5e")
    assert wrapped_distance(rows, q).min() <= 1e-5


# --- singularities ------------------------------------------------------------

def _away(q, name, shoulder=True, elbow=True, wrist=True):
    """Keep joint vectors away from the *other* singularities (compound cases are tested separately).

    Where two singularities meet, joint vectors a rounding error apart
    reproduce the same pose (e.g. θ1 is determined only to ~1e-11 within
    1e-8 m of the shoulder cylinder, and that error leaks into θ5), so
    completeness can only be asked of each singularity on its own.
    """
    r = ROBOTS[name]
    keep = np.ones(len(q), dtype=bool)
    if shoulder:
        keep &= wrist_point_distance(q, name) - r.d4 > 1e-4
    if elbow:
        keep &= np.abs(np.sin(q[:, 2])) > 0.05
    if wrist:
        keep &= np.abs(np.sin(q[:, 4])) > 0.05
    return q[keep]


def _near_singularities(q, name):
    """How many of the shoulder, elbow and wrist singularities ``q`` (6,) is close to (as in ``_away``)."""
    q = np.atleast_2d(q)
    return sum(len(_away(q, name, **{k: False for k in ("shoulder", "elbow", "wrist") if k != keep})) == 0
               for keep in ("shoulder", "elbow", "wrist"))


def _sweep(q, name, reference=True, complete_tol=1e-9, fraction=1.0):
    """Solve every FK pose of q (N, 6) one by one and in batch: never unreachable, every solution exact.

    With ``reference`` (the generating joints), the generator must be among
    the solutions within ``complete_tol`` for at least ``fraction`` of them.
    """
    assert len(q) >= 10
    poses = fk_batch(q, name)
    dist = []
    for i in range(len(q)):
        res = solve(poses[i], name, reference=q[i] if reference else None)
        assert len(res.solutions) > 0, f"pose {q[i]} declared unreachable: {res.reason}"
        assert_all_solutions_exact(res.solutions, poses[i], name)
        dist.append(float(wrapped_distance(res.solutions, q[i]).min()))
    sols, valid = ik_batch(poses, name, reference=q if reference else None)
    assert valid.any(axis=1).all()
    rep = np.repeat(poses, 8, axis=0)[valid.ravel()]
    dp, dr = fk_errors(sols[valid], rep, name)
    assert dp.max() <= 1e-12 and dr.max() <= 1e-12
    dist = np.array(dist)
    if reference:
        assert np.mean(dist <= complete_tol) >= fraction, (np.sort(dist)[-5:], complete_tol)
    return dist


@pytest.mark.parametrize("k", list(range(1, 16)) + [20, None])
def test_wrist_sweep_theta5_to_zero(k):
    rng = np.random.default_rng(100 + (k or 0))
    q = rng.uniform(-PI, PI, size=(80, 6))
    q[:, 4] = 0.0 if k is None else rng.choice([-1.0, 1.0], 80) * 10.0 ** -k
    _sweep(_away(q, "UR3", wrist=False), "UR3", complete_tol=1e-8)


@pytest.mark.parametrize("k", [1, 4, 8, 12, 15, None])
def test_wrist_sweep_theta5_to_pi(k):
    rng = np.random.default_rng(200 + (k or 0))
    q = rng.uniform(-PI, PI, size=(60, 6))
    q[:, 4] = PI - (0.0 if k is None else 10.0 ** -k)
    _sweep(_away(q, "UR5", wrist=False), "UR5", complete_tol=1e-8)


@pytest.mark.parametrize("k", [4, 8, 12, 14, None])
def test_wrist_sweep_compound(k):
    """Anywhere (also near the shoulder and elbow singularities): never unreachable, always exact."""
    rng = np.random.default_rng(400 + (k or 0))
    q = rng.uniform(-PI, PI, size=(80, 6))
    q[:, 4] = 0.0 if k is None else 10.0 ** -k
    q[:40, 2] = rng.choice([0.0, PI, 1e-9], 40)
    _sweep(q, "UR3e", complete_tol=1e-3, fraction=0.95)


def test_wrist_singular_is_flagged_and_theta6_comes_from_the_reference():
    rng = np.random.default_rng(9)
    qs = rng.uniform(-PI, PI, size=(300, 6))
    qs[:, 4] = 0.0
    for q in _away(qs, "UR3", wrist=False)[:100]:
        pose = forward_kinematics(q)
        res = solve(pose, reference=q)
        best = int(np.argmin(wrapped_distance(res.solutions, q)))
        assert res.singular[best]
        # exactly the solutions at θ5 ≈ 0 are flagged
        assert np.array_equal(res.singular, np.abs(np.sin(res.solutions[:, 4])) < 1e-9)
        assert abs(res.solutions[best][5] - q[5]) <= 1e-12
        # another reference θ6 gives another member of the family, same pose
        ref2 = q.copy()
        ref2[5] += 0.3
        res2 = solve(pose, reference=ref2)
        assert_all_solutions_exact(res2.solutions, pose.coefficients, "UR3")
        assert res2.singular.any()
        # without a reference the free θ6 is the feasible value nearest 0
        res0 = solve(pose)
        assert res0.singular.any()
        assert_all_solutions_exact(res0.solutions, pose.coefficients, "UR3")


def _feasible_theta6(q, name, grid):
    """Brute force: for θ5 = 0 and θ234 + θ6 fixed, which θ6 in ``grid`` let the planar arm reach?"""
    r = ROBOTS[name]
    t2, t3, t4, t6 = q[1], q[2], q[3], q[5]
    s = t2 + t3 + t4 + t6
    # wrist-2 point in the arm plane (independent of θ234 split), from the generating joints
    t234 = t2 + t3 + t4
    vx = r.a2 * math.cos(t2) + r.a3 * math.cos(t2 + t3) + r.d5 * math.sin(t234)
    vz = r.a2 * math.sin(t2) + r.a3 * math.sin(t2 + t3) - r.d5 * math.cos(t234)
    t234g = s - grid
    x4 = vx - r.d5 * np.sin(t234g)
    z4 = vz + r.d5 * np.cos(t234g)
    L = np.hypot(x4, z4)
    S = abs(r.a2) + abs(r.a3)
    D = abs(abs(r.a2) - abs(r.a3))
    return (L <= S) & (L >= D)


def test_wrist_singular_theta6_nearest_feasible_when_the_reference_is_not():
    """θ5 = 0, arm nearly stretched: only an arc of θ6 works; a reference outside it gives the nearest end."""
    checked = 0
    rng = np.random.default_rng(21)
    for _ in range(200):
        q = rng.uniform(-PI, PI, 6)
        q[4] = 0.0
        q[2] = rng.uniform(0.05, 0.4)  # close to stretched: narrow feasible arc
        ref = q.copy()
        ref[5] = q[5] + rng.uniform(1.0, 2.5) * rng.choice([-1, 1])
        grid = ref[5] + np.linspace(-PI, PI, 200001)
        ok = _feasible_theta6(q, "UR3", grid)
        if ok[100000]:
            continue  # the reference is feasible here; not this test's case
        nearest = grid[ok][np.argmin(np.abs(grid[ok] - ref[5]))]
        res = solve(forward_kinematics(q), reference=ref)
        assert len(res.solutions) > 0
        assert_all_solutions_exact(res.solutions, forward_kinematics(q).coefficients, "UR3")
        # the members of q's own θ1 branch (same θ1, θ5 = ±0) are the singular ones
        mine = res.singular & (wrapped_distance(res.solutions[:, :1], q[:1]) < 1e-9)
        assert mine.any()
        got = res.solutions[mine, 5:6]
        step = 2 * PI / 200000
        assert wrapped_distance(got, [nearest]).min() <= step + 1e-12
        assert np.all(wrapped_distance(got, [ref[5]]) >= abs(nearest - ref[5]) - step)
        checked += 1
    assert checked >= 20


@pytest.mark.parametrize("t3", [0.0, 1e-15, 1e-12, 1e-9, 1e-6, -1e-9, PI, PI - 1e-9])
def test_elbow_stretched_and_folded(t3):
    rng = np.random.default_rng(300)
    q = rng.uniform(-PI, PI, size=(80, 6))
    q[:, 2] = t3
    _sweep(_away(q, "UR3", elbow=False), "UR3", complete_tol=1e-5)
    _sweep(q, "UR3", complete_tol=1e-3, fraction=0.95)


def _shoulder_singular(name, n, seed):
    """Joint vectors whose wrist-2 point is exactly on the d4 cylinder (v_x = 0)."""
    r = ROBOTS[name]
    rng = np.random.default_rng(seed)
    q = rng.uniform(-PI, PI, size=(4 * n, 6))
    a = r.a2 * np.cos(q[:, 1]) + r.a3 * np.cos(q[:, 1] + q[:, 2])
    ok = np.abs(a) < r.d5
    q, a = q[ok][:n], a[ok][:n]
    q[:, 3] = np.arcsin(-a / r.d5) - q[:, 1] - q[:, 2]
    return q


@pytest.mark.parametrize("name", ["UR3", "UR10e"])
def test_shoulder_singular_exactly(name):
    q = _shoulder_singular(name, 120, 1)
    assert np.abs(wrist_point_distance(q, name) - ROBOTS[name].d4).max() < 1e-15
    _sweep(_away(q, name, shoulder=False), name, complete_tol=1e-5)
    q[:, 4] = 0.0  # and the wrist singular at the same time
    _sweep(_away(q, name, shoulder=False, wrist=False), name, complete_tol=1e-5)
    _sweep(q, name, complete_tol=1e-3, fraction=0.95)


@pytest.mark.parametrize("eps", [1e-15, 1e-13, 1e-11, 1e-9, 1e-7, 1e-6])
def test_shoulder_sweep(eps):
    q = _shoulder_singular("UR3", 100, 2)
    q[:, 3] += eps * np.random.default_rng(3).choice([-1.0, 1.0], len(q))
    _sweep(_away(q, "UR3", shoulder=False), "UR3", complete_tol=1e-5)
    _sweep(q, "UR3", complete_tol=1e-3, fraction=0.95)


def test_thesis_pose_all_three_singularities():
    q = np.array([0, -PI / 2, 0, -PI / 2, 0, 0])
    pose = forward_kinematics(q)
    res = solve(pose, reference=q)
    assert_all_solutions_exact(res.solutions, pose.coefficients, "UR3")
    assert res.singular.any()
    assert wrapped_distance(res.solutions, q).min() <= 1e-12
    assert np.array_equal(choose(res.solutions, q, ROBOTS["UR3"].joint_limits), q)
    # the double roots are merged: 2 θ5 signs × (θ1, θ3 single) at most, never 8 copies
    assert len(res.solutions) <= 4
    res0 = solve(pose)
    assert len(res0.solutions) > 0 and res0.singular.any()


# --- unreachable --------------------------------------------------------------

def test_beyond_reach():
    pose = DualQuaternion.from_pose_vector([0.0, -0.8, 0.3, 0, 0, 0])
    res = solve(pose)
    assert len(res.solutions) == 0 and res.solutions.shape == (0, 6)
    assert res.reason.startswith("beyond reach by ") and res.reason.endswith(" m")
    assert float(res.reason.split()[3]) > 0.05
    assert inverse_kinematics(pose).shape == (0, 6)
    sols, valid = ik_batch(pose.coefficients[None])
    assert not valid.any() and np.isnan(sols).all()


def test_inside_the_d4_cylinder_reason_gives_the_distances():
    # flange at the zero-pose orientation, wrist-2 point 0.05 m from the base axis
    pose = DualQuaternion.from_pose_vector([0.05, -0.0819, 0.3, PI / 2, 0, 0])
    rho = float(np.hypot(*(pose.translation - 0.0819 * pose.as_matrix()[:3, 2])[:2]))
    assert rho == pytest.approx(0.05)
    res = solve(pose)
    assert len(res.solutions) == 0
    assert res.reason == "the wrist point is 0.050 m from the base axis, inside the 0.112 m cylinder around it"


def test_many_unreachable_poses_get_no_solution():
    rng = np.random.default_rng(4)
    r = ROBOTS["UR3"]
    dirs = rng.normal(size=(500, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    far = dirs * (r.reach + 0.05) + [0, 0, r.d1]
    rot = rng.normal(size=(500, 4))
    rot /= np.linalg.norm(rot, axis=1, keepdims=True)
    from ur3dq.dualquat import dq_from_rotation_translation

    poses = dq_from_rotation_translation(rot, far)
    sols, valid = ik_batch(poses)
    assert not valid.any()
    for p in poses[:50]:
        res = solve(p)
        assert len(res.solutions) == 0 and res.reason


def test_invalid_pose_is_a_usage_error():
    with pytest.raises(UsageError, match="unit real part"):
        solve([2, 0, 0, 0, 0, 0, 0, 0])
    with pytest.raises(UsageError, match="shape"):
        inverse_kinematics([1, 0, 0, 0])
    with pytest.raises(UsageError, match=r"shape \(N, 8\)"):
        ik_batch(np.zeros((3, 7)))


# --- choose ----------------------------------------------------------------------

@settings(max_examples=100, deadline=None)
@given(st.lists(st.lists(st.floats(-PI, PI), min_size=6, max_size=6), min_size=1, max_size=8),
       st.lists(st.floats(-7.0, 7.0), min_size=6, max_size=6))
def test_choose_is_the_brute_force_minimum(sols, ref):
    sols = np.array(sols)
    ref = np.array(ref)
    limits = np.array([[-2 * PI, 2 * PI]] * 6)
    best, best_d = None, math.inf
    for s in sols:  # brute force over 5 shifts per joint (separable per joint, so per-joint minimum)
        cand = s[None, :] + np.arange(-2, 3)[:, None] * 2 * PI
        inside = (cand >= -2 * PI - 1e-9) & (cand <= 2 * PI + 1e-9)  # choose clips within 1e-9 of a limit
        dist = np.where(inside, np.abs(cand - ref), np.inf)
        pick = cand[np.argmin(dist, axis=0), np.arange(6)]
        d = np.linalg.norm(pick - ref)
        if d < best_d:
            best, best_d = pick, d
    got = choose(sols, ref, limits)
    assert np.linalg.norm(got - ref) == pytest.approx(best_d, abs=1e-8)
    assert np.all(got >= -2 * PI) and np.all(got <= 2 * PI)
    assert wrapped_distance(got[None], sols).min() <= 1.5e-9  # a 2π shift of a solution (or the reference, within the 1e-9 snap)


def test_choose_outside_the_limits():
    with pytest.raises(UnreachableError) as info:
        choose([[0.5, 0, 0, 0, 0, 0]], [0.0] * 6, [[-0.1, 0.1]] * 6)
    assert info.value.reason == "outside the joint limits"
    assert info.value.exit_code == 3
    # a 2π shift that fits is used
    got = choose([[0.5, 0, 0, 0, 0, 0]], [0.0] * 6, [[5.0, 7.0]] + [[-1, 1]] * 5)
    assert got[0] == pytest.approx(0.5 + 2 * PI)


def test_choose_accepts_robot_names():
    assert np.allclose(choose([[3.0, 0, 0, 0, 0, 0]], [-3.0, 0, 0, 0, 0, 0], "UR3"), [3.0 - 2 * PI, 0, 0, 0, 0, 0])


# --- configuration ------------------------------------------------------------------

def test_configuration_of_each_branch_is_distinct():
    q = np.array([0.5, -1.2, 1.1, -0.7, 0.9, 0.3])
    sols, valid = ik_batch(fk_batch(q[None]))
    assert valid.all()
    configs = [tuple(configuration(s).values()) for s in sols[0]]
    assert len(set(configs)) == 8
    assert configuration(q) == {"shoulder": "left", "elbow": "up", "wrist": "not flipped"}
    # layout: i5 = 1 (θ5 < 0) is the flipped wrist
    assert [configuration(s)["wrist"] for s in sols[0]] == ["not flipped"] * 2 + ["flipped"] * 2 + ["not flipped"] * 2 + ["flipped"] * 2
