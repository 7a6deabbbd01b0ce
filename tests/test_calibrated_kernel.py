"""The compiled kernel of the calibrated IK (``_ur3dq_calik`` via ``ur3dq.calibrated_kernel``, issue 14).

The reference is the numpy path of ``ur3dq.calibrated`` (``_ik_batch_numpy``:
nominal seeds, fallback seeds, fast and robust refinement, singular
restarts), run on the same poses.  Poses are made by the calibrated FK at
random joints, so every generating branch has a solution.

The numpy path can report a branch of the other θ1 root as valid with the
joints of a solved branch (its wrist-flip retry checks the signs of θ3, θ5
and v_x, not θ1's root): the same solution twice.  The kernel does not, so
the comparison is between the *distinct* solutions of each pose.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ur3dq import calibrated as cm
from ur3dq import calibrated_kernel as ck
from ur3dq.calibrated import (
    calibrated_robot,
    fk_batch_calibrated,
    ik_batch_calibrated,
    perturbed_calibration,
    solve_calibrated,
)
from ur3dq.dualquat import DualQuaternion, dq_to_matrix
from ur3dq.errors import UsageError
from ur3dq.kinematics import fk_batch, pose_error, solve
from ur3dq.robots import ROBOTS, get_robot

PI = math.pi


@lru_cache(maxsize=None)
def physical(name, seed):
    return perturbed_calibration(name, seed=seed)


def real_set():
    """calibration.md §2.3's UR10 delta set 0 (d2…d4 of metres), as in test_calibrated.REAL_SETS."""
    r = get_robot("UR10")
    return calibrated_robot(r, theta=[0, -0.017, -0.037, 0.054, 0, 0], a=np.add(r.a, [0, 0.00005, 0.0019, 0.0003, 0, 0]),
                            d=np.add(r.d, [0.00066, 1.44, 0.85, -2.30, 0, 0]),
                            alpha=np.add(r.alpha, [0.0002, -0.0073, -0.0135, 0, 0, 0]))


def test_the_kernel_is_built_and_used():
    # fails when the extension did not build (setup.py marks it optional so that an install without a
    # compiler works; CI has gcc and must build it)
    import _ur3dq_calik

    assert ck.available() and ck.enabled() and cm._use_kernel()
    assert _ur3dq_calik.ABI == ck._ABI
    cal = physical("UR3", 1)
    stats = {}
    ik_batch_calibrated(fk_batch_calibrated(np.array([[0.5, -1.2, 1.1, -0.7, 0.9, 0.3]]), cal), cal, stats=stats)
    assert stats["kernel"] is True and stats["fast"] >= 1


def _distinct(sols_row, valid_row):
    out = []
    for s in sols_row[valid_row]:
        if not any(np.abs((s - o + PI) % (2 * PI) - PI).max() < 1e-9 for o in out):
            out.append(s)
    return out


def _covers(mine, theirs, tol=1e-9):
    """``mine`` has at least as many distinct solutions as ``theirs``, and has every one of them (wrapped
    joints within ``tol``) except near a fold (|sin θ3| < 0.05): there the two solutions of a stretched
    or folded elbow lie mrad apart, and each path may find the other one of the pair (the near-fold gap
    of both paths, tests below; e.g. UR3, cal seed 1, row 373 of the robust-path test: θ3 = 3.1391 here,
    3.1408 there)."""
    def found(t):
        return any(np.abs((t - o + PI) % (2 * PI) - PI).max() < tol for o in mine)
    # (nor within 0.01 of the wrist singularity: see _compare)
    return len(mine) >= len(theirs) and all(found(t) or abs(math.sin(t[2])) < 0.05 or abs(math.sin(t[4])) < 0.01
                                            for t in theirs)


def _compare(cal, q):
    """Kernel (ik_batch_calibrated) against the numpy path on poses made by the calibrated FK at q."""
    poses = fk_batch_calibrated(q, cal)
    stats = {}
    sols, valid, res = ik_batch_calibrated(poses, cal, residuals=True, stats=stats)
    ref_sols, ref_valid, _ = cm._ik_batch_numpy(poses, cal, None, True)
    # every returned branch reproduces the pose to 1e-12 and has the branch layout
    vp, vb = np.nonzero(valid)
    dp, da = pose_error(fk_batch_calibrated(sols[vp, vb], cal), poses[vp])
    assert max(dp.max(initial=0.0), da.max(initial=0.0)) <= 1e-12
    assert np.all(cm._layout_ok(sols[vp, vb], vb))
    assert np.all(np.isnan(sols[~valid])) and np.all(res[valid] <= 1e-12)
    # where both solve a branch they give the same joints (the same seed, refined to 1e-13)
    # (not within 0.01 of the wrist singularity: there an FK error of 1e-13 moves the joints by ~1e-9
    # along the near-null direction, and the calibrated chain, a general 6R chain with up to 16 solutions,
    # has solutions mrad to a radian apart near the nominal singular family; either path may find any of
    # them in a column, e.g. UR5, cal seed 0 and 2, hypothesis seed 25141, at |sin θ5| = 0.001)
    both = valid & ref_valid & (np.abs(np.sin(ref_sols[..., 4])) >= 0.01)
    diff = np.abs((sols[both] - ref_sols[both] + PI) % (2 * PI) - PI)
    assert diff.max(initial=0.0) <= 1e-9
    # every distinct solution of the numpy path is found.  The kernel may find more: near a singularity
    # the last bits of a refinement decide whether a stalled branch still converges (e.g. UR3, cal seed 0,
    # hypothesis seed 54192: the generating joints at θ5 = -0.005, which numpy's branch misses by 1e-4);
    # what it returns is exact and on its column's layout (checked above)
    for i in np.nonzero((ref_valid != valid).any(axis=1))[0]:
        mine, theirs = _distinct(sols[i], valid[i]), _distinct(ref_sols[i], ref_valid[i])
        assert _covers(mine, theirs), (i, q[i], np.nonzero(ref_valid[i] & ~valid[i]))
    # the generating joints are among the solutions away from the singularities (the promise of
    # tests/test_calibrated.py: not within 2 cm of the shoulder singularity, |v_x| > 0.02 m, where a
    # stalled near-singular branch of a pose with other solutions is not traced; e.g. UR5, cal seed 0,
    # hypothesis seed 34998, v_x = 12 mm)
    rob = cal.robot
    vx = rob.a2 * np.cos(q[:, 1]) + rob.a3 * np.cos(q[:, 1] + q[:, 2]) + rob.d5 * np.sin(q[:, 1:4].sum(axis=1))
    regular = (np.abs(np.sin(q[:, 4])) > 0.05) & (np.abs(np.sin(q[:, 2])) > 0.2) & (np.abs(vx) > 0.02)
    for i in np.nonzero(regular)[0]:
        assert np.abs((sols[i][valid[i]] - q[i] + PI) % (2 * PI) - PI).max(axis=1).min() < 1e-6
    return stats


@pytest.mark.parametrize("name, cal_seed", [("UR3", 1), ("UR10", 1), ("UR5e", 3), ("UR16e", 0)])
def test_kernel_gives_the_numpy_path_solutions(name, cal_seed):
    q = np.random.default_rng(5).uniform(-PI, PI, (40, 6))
    stats = _compare(physical(name, cal_seed), q)
    # the kernel decided most poses itself, and the early verdict was used
    assert stats["handoff"] < 0.5 * len(q) and stats["verdict"] > 0, stats


@pytest.mark.parametrize("name, cal_seed", [("UR3", 1), ("UR10", 2)])
def test_branches_the_kernel_decides_by_its_robust_path_are_the_numpy_paths(name, cal_seed):
    """A branch whose Newton steps fail gets the kernel's damped path (the port of ``calibrated._refine``),
    and a failed branch whose wrist-flipped partner is solved gets it from the partner, flipped; the
    kernel hands a pose off only where numpy would do more (singular family, polish, trace, last
    resort).  On the poses it decides, every branch must be the numpy path's: the same distinct
    solutions, and a branch it gives up after its robust path has no solution of numpy's."""
    import _ur3dq_calik

    cal = physical(name, cal_seed)
    q = np.random.default_rng(11).uniform(-PI, PI, (1500, 6))
    poses = fk_batch_calibrated(q, cal)
    n = len(poses)
    sols, status, res = np.empty((n, 8, 6)), np.empty((n, 8), dtype=np.int8), np.empty((n, 8))
    handed, counts = _ur3dq_calik.solve(cm._kernel_params(cal), poses, sols, status, res)
    robust = counts[4]
    gave_up = (status == 1) & np.isfinite(res)           # refined (Newton, then the damped path) and failed
    decided = np.nonzero(status[:, 0] != 2)[0]
    assert robust > 0 and gave_up[decided].sum() > 20 and handed < 0.2 * n, (counts, handed)
    ref_sols, ref_valid, _ = cm._ik_batch_numpy(poses[decided], cal, None, True)
    vp, vb = np.nonzero(status == 0)
    dp, da = pose_error(fk_batch_calibrated(sols[vp, vb], cal), poses[vp])
    assert max(dp.max(initial=0.0), da.max(initial=0.0)) <= 1e-12
    for k, i in enumerate(decided):
        mine, theirs = _distinct(sols[i], status[i] == 0), _distinct(ref_sols[k], ref_valid[k])
        assert _covers(mine, theirs), (i, counts)
        for b in np.nonzero(gave_up[i] & ref_valid[k])[0]:       # numpy's "solution" there is another branch's
            assert any(np.abs((ref_sols[k, b] - o + PI) % (2 * PI) - PI).max() < 1e-9 for o in mine), (i, b)


def _singular_joints(robot, n, rng, where):
    """Joint vectors at the shoulder singularity (v_x = 0) or the wrist singularity (θ5 = 0)."""
    r = get_robot(robot)
    q = rng.uniform(-PI, PI, size=(4 * n, 6))
    if where == "wrist":
        q = q[:n]
        q[:, 4] = 0.0
        return q
    a = r.a2 * np.cos(q[:, 1]) + r.a3 * np.cos(q[:, 1] + q[:, 2])
    ok = np.abs(a) < r.d5
    q = q[ok][:n]
    q[:, 3] = np.arcsin(-a[ok][:n] / r.d5) - q[:, 1] - q[:, 2]
    return q


@pytest.mark.parametrize("where", ["wrist", "shoulder"])
@pytest.mark.parametrize("name, cal_seed", [("UR3", 1), ("UR10e", 4)])
def test_kernel_at_the_singularities_finds_what_the_numpy_path_finds(name, cal_seed, where):
    """At θ5 = 0 and at the shoulder singularity the kernel's singular-family seeds and restarts, its
    damped path and its polish decide the poses (the numpy path is not called for them).  No pose made
    by FK is unreachable, every solution is exact and of its branch's layout, and a branch the numpy
    path solves is solved by the kernel too (at most 1 % missing).  Not the same joints: near these
    singularities a branch can hold two nearby exact solutions, and the two paths' different Newton
    steps (8 undamped LU steps, 4 on the normal equations) reach either (measured, 300 wrist-singular
    poses: the kernel solves 1836 branches of UR3 where numpy solves 1784, and misses 2 of numpy's)."""
    cal = physical(name, cal_seed)
    q = _singular_joints(name, 150, np.random.default_rng(cal_seed + 7), where)
    poses = fk_batch_calibrated(q, cal)
    stats = {}
    sols, valid, res = ik_batch_calibrated(poses, cal, residuals=True, stats=stats)
    ref_sols, ref_valid, _ = cm._ik_batch_numpy(poses, cal, None, True)
    assert stats["robust"] > 0 and stats["handoff"] <= 0.05 * len(q), stats
    assert valid.any(axis=1).all()
    vp, vb = np.nonzero(valid)
    dp, da = pose_error(fk_batch_calibrated(sols[vp, vb], cal), poses[vp])
    assert max(dp.max(), da.max()) <= 1e-12 and np.all(cm._layout_ok(sols[vp, vb], vb))
    missing = int((ref_valid & ~valid).sum())
    assert missing <= 0.01 * ref_valid.sum(), (missing, int(ref_valid.sum()))


def test_the_batch_gives_the_same_bits_on_any_number_of_threads():
    """The kernel splits a batch over threads in blocks; every pose is solved alone, so one thread and
    several give bit-identical solutions, statuses, residuals and counts."""
    import _ur3dq_calik

    cal = physical("UR10", 1)
    poses = fk_batch_calibrated(np.random.default_rng(3).uniform(-PI, PI, (700, 6)), cal)
    p = cm._kernel_params(cal)
    out = []
    for threads in (1, 2, 3):
        n = len(poses)
        sols, status, res = np.empty((n, 8, 6)), np.empty((n, 8), dtype=np.int8), np.empty((n, 8))
        counts = _ur3dq_calik.solve(p, poses, sols, status, res, None, threads)
        out.append((sols, status, res, counts))
    for sols, status, res, counts in out[1:]:
        assert counts == out[0][3]
        assert np.array_equal(status, out[0][1])
        assert np.array_equal(sols, out[0][0], equal_nan=True) and np.array_equal(res, out[0][2])
    assert (out[0][1] == 0).sum() > 700      # (most poses solved: the comparison is not of empty arrays)


@pytest.mark.parametrize("name, cal_seed", [("UR3", 1), ("UR10e", 4), ("UR16e", 2)])
def test_newton_on_four_seeds_at_once_gives_the_bits_of_one_at_a_time(monkeypatch, name, cal_seed):
    """refine_lanes runs the Newton steps of four seeds in four-double vectors, and lm_lanes the robust
    path (Levenberg–Marquardt) of four starts, of the seeds Newton did not finish and of the wrist-flip
    retries (stopped lanes take zero steps); they must give exactly what one at a time gives (LANES = 1):
    solutions, statuses, residuals and counts, on random poses and on the shoulder and wrist
    singularities (many branches there go through the robust path), with and without references."""
    import _ur3dq_calik

    cal = physical(name, cal_seed)
    rng = np.random.default_rng(cal_seed)
    q = np.concatenate([rng.uniform(-PI, PI, (900, 6)), _singular_joints(name, 150, rng, "wrist"),
                        _singular_joints(name, 150, rng, "shoulder")])
    poses = fk_batch_calibrated(q, cal)
    refs = rng.uniform(-PI, PI, (len(q), 6))
    out = []
    for lanes in (4, 1):
        monkeypatch.setattr(ck, "LANES", lanes)
        stats = {}
        got = ik_batch_calibrated(poses, cal, residuals=True, stats=stats)
        with_refs = ik_batch_calibrated(poses, cal, reference=refs, residuals=True)
        out.append((got, with_refs, stats))
    (a, ar, sa), (b, br, sb) = out
    for x, y in ((a, b), (ar, br)):
        assert np.array_equal(x[1], y[1])
        assert np.array_equal(x[0], y[0], equal_nan=True) and np.array_equal(x[2], y[2])
    # the two ran the two ways: where the kernel has the four-lane code (x86-64 with AVX2), every seed but
    # a pose's lone one went four at a time; elsewhere none did
    lanes_a, lanes_b = sa.pop("lanes"), sb.pop("lanes")
    assert lanes_b == 0
    if _ur3dq_calik.LANES_AVAILABLE:
        assert 0.9 * sa["rows"] < lanes_a <= sa["rows"], (lanes_a, sa["rows"])
    else:
        assert lanes_a == 0
    assert sa == sb and a[1].sum() > 900


def test_threads_come_from_the_environment(monkeypatch):
    for value, want in (("3", 3), ("", 0), (" 2 ", 2), ("many", 0), ("-2", 0)):
        monkeypatch.setenv("UR3DQ_THREADS", value)
        assert ck._threads_from_environment() == want, value
    monkeypatch.delenv("UR3DQ_THREADS")
    assert ck._threads_from_environment() == 0
    assert ck.THREADS == 1            # tests/conftest.py: one per xdist worker


def test_kernel_on_a_real_delta_set():
    # metres of d2..d4 and a flange centimetres from nominal: a large deviation bound, few verdicts
    _compare(real_set(), np.random.default_rng(9).uniform(-PI, PI, (25, 6)))


@settings(max_examples=6, deadline=None)
@given(st.sampled_from(list(ROBOTS)), st.integers(0, 5), st.integers(0, 2**32 - 1))
@example("UR5", 0, 34998)      # v_x = 12 mm: a pose whose generating branch stalls near the shoulder (CI run)
@example("UR3", 0, 54192)      # θ5 = -0.005: the kernel finds the generating joints, numpy's branch stalls
@example("UR5", 0, 25141)      # |sin θ5| = 0.001: the two paths' joints 2e-9 apart
@example("UR5", 2, 25141)      # |sin θ5| = 0.001: the two paths find different solutions 0.77 rad apart
def test_kernel_gives_the_numpy_path_solutions_random(name, cal_seed, seed):
    _compare(physical(name, cal_seed), np.random.default_rng(seed).uniform(-PI, PI, (8, 6)))


@pytest.mark.parametrize("cal", [physical("UR3", 1), physical("UR10e", 4), real_set()], ids=["UR3", "UR10e", "real"])
def test_deviation_bound_holds(cal):
    # the bound behind the early verdict: calibrated FK within (δp, δq) of the nominal FK at any joints
    dp, dq = ck.deviation_bound(cal._chain, cm._nominal_chain(cal.robot))
    q = np.random.default_rng(2).uniform(-2 * PI, 2 * PI, (3000, 6))
    ep, ea = pose_error(fk_batch_calibrated(q, cal), fk_batch(q, cal.robot))
    assert ep.max() <= dp and ea.max() <= 4 * math.asin(dq / 2)
    # and it is not vacuous: within a factor 4 of what the samples show
    assert dp <= 4 * ep.max()


def _elbow_relations(cal, q):
    """The three quantities of the exact elbow verdict at the calibrated FK pose of joints q (n, 6): the
    wrist slab f = (G(Z) − c1)·n1(θ1), the plane C = (X(θ6) − c1)·n1(θ1) and the elbow E = |X(θ6) − c1|,
    computed here from the flange pose with 3×3 matrices (not the kernel's code)."""
    g = ck.elbow_geometry(cal._chain)
    pose = fk_batch_calibrated(q, cal)
    mats = dq_to_matrix(pose)
    R, t = mats[:, :3, :3], mats[:, :3, 3]
    th1, th6 = q[:, 0], q[:, 5]
    w1, w2 = g["w1"], g["w2"]
    n1 = (np.cos(th1)[:, None] * w2 + np.sin(th1)[:, None] * np.cross(w1, w2)
          + (1.0 - np.cos(th1))[:, None] * (w1 @ w2) * w1)
    wrist = R @ g["z"] + t
    x_f = g["xc"] + g["rho6"] * (np.cos(th6)[:, None] * g["a"] - np.sin(th6)[:, None] * g["b"])
    X = np.einsum("nij,nj->ni", R, x_f) + t
    f = np.einsum("ni,ni->n", wrist - g["c1"], n1)
    C = np.einsum("ni,ni->n", X - g["c1"], n1)
    E = np.linalg.norm(X - g["c1"], axis=1)
    return g, f, C, E


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(["UR3", "UR5", "UR10", "UR3e", "UR10e", "UR16e"]), cal_seed=st.integers(0, 9),
       q=st.lists(st.floats(-2 * PI, 2 * PI), min_size=6, max_size=6))
def test_the_exact_elbow_geometry_holds_at_every_joint_vector(name, cal_seed, q):
    # the relations behind the exact elbow verdict hold for any joints of a calibrated model with
    # ill-conditioned d2…d4 (so a pose missing them has no solution)
    g, f, C, E = _elbow_relations(physical(name, cal_seed), np.array([q]))
    tol = 1e-12
    assert g["g5lo"] - tol <= f[0] <= g["g5hi"] + tol
    assert g["glo"] - tol <= C[0] <= g["ghi"] + tol
    assert g["hlo"] - tol <= E[0] <= g["hhi"] + tol


def test_the_nearest_points_of_two_axes():
    # the feet of the common normal (perpendicular to both lines); parallel axes give NaN (the kernel makes
    # no exact elbow verdict from NaN constants)
    p, q = ck._closest_points(np.array([0.0, 0, 0]), np.array([0.0, 0, 1]), np.array([1.0, 2, 3]),
                              np.array([1.0, 0, 0]))
    assert np.allclose(p, [0, 0, 3]) and np.allclose(q, [0, 2, 3])
    p, q = ck._closest_points(np.array([0.0, 0, 0]), np.array([0.0, 0, 1]), np.array([1.0, 0, 0]),
                              np.array([0.0, 0, 1]))
    assert np.isnan(p).all() and np.isnan(q).all()


@pytest.mark.parametrize("cal", [physical("UR3", 1), physical("UR10", 2), real_set()], ids=["UR3", "UR10", "real"])
def test_the_exact_elbow_geometry_is_sharp(cal):
    # the elbow bound is within 0.2 mm of the reach random joints show (the first-order verdict's margin is
    # tens of mm), and the wrist slab (θ1's) and the arm plane's within 3 times the widths they show
    g, f, C, E = _elbow_relations(cal, np.random.default_rng(3).uniform(-PI, PI, (20000, 6)))
    assert g["g5lo"] <= f.min() and f.max() <= g["g5hi"] and g["glo"] <= C.min() and C.max() <= g["ghi"]
    assert g["hlo"] <= E.min() and E.max() <= g["hhi"]
    assert g["hhi"] - E.max() < 2e-4 and E.min() - g["hlo"] < 2e-3
    assert g["g5hi"] - g["g5lo"] < 3 * (f.max() - f.min()) and g["ghi"] - g["glo"] < 3 * (C.max() - C.min())


@pytest.mark.parametrize("name, cal_seed", [("UR3", 1), ("UR10e", 4), ("UR16e", 0)])
def test_kernel_gives_the_numpy_path_solutions_at_a_stretched_elbow(name, cal_seed):
    # where the exact elbow verdict decides most: poses of a nearly stretched elbow (|θ3| < 0.1), whose
    # other branches miss the reach by millimetres.  The kernel declares them unreachable at once and
    # still finds every distinct solution the numpy path finds
    q = np.random.default_rng(11).uniform(-PI, PI, (30, 6))
    q[:, 2] = np.random.default_rng(12).uniform(-0.1, 0.1, 30)
    stats = _compare(physical(name, cal_seed), q)
    assert 0 < stats["verdict_exact"] <= stats["verdict"] and stats["handoff"] == 0, stats


def test_early_verdict_drops_no_solution_the_numpy_path_finds():
    # the branches the kernel declares unreachable at once (status 3) have no distinct numpy solution,
    # and far-out branches are declared so (no fallback seeds for them)
    import _ur3dq_calik

    verdicts = 0
    for name, seed in (("UR3", 1), ("UR5", 2), ("UR10e", 5)):
        cal = physical(name, seed)
        q = np.random.default_rng(seed).uniform(-PI, PI, (50, 6))
        poses = fk_batch_calibrated(q, cal)
        n = len(poses)
        sols, status, res = np.empty((n, 8, 6)), np.empty((n, 8), dtype=np.int8), np.empty((n, 8))
        handed, counts = _ur3dq_calik.solve(cm._kernel_params(cal), poses, sols, status, res)
        verdicts += counts[2]
        assert counts[2] == np.sum(status == 3)
        ref_sols, ref_valid, _ = cm._ik_batch_numpy(poses, cal, None, True)
        for i, b in zip(*np.nonzero((status == 3) & ref_valid)):
            others = ref_sols[i][ref_valid[i] & (np.arange(8) != b)]
            assert np.any(np.abs((others - ref_sols[i, b] + PI) % (2 * PI) - PI).max(axis=1) < 1e-9), (name, i, b)
        assert np.all(np.isinf(res[status == 3]))
    assert verdicts > 0


#: Rows of the benchmark's joints (``bench_kinematics.py``: ``default_rng(1)``, 100,000 rows; UR3 with
#: ``perturbed_calibration(seed=1)`` on the first 20,000) whose poses only the last-resort seeds solve: near the
#: shoulder singularity (|v_x| of 1-16 mm) or a near-singular wrist at a stretched elbow.  The kernel handed
#: exactly these four of the 20,000 to the numpy path before it had the last resort (~1 s of numpy time).
LAST_RESORT_ROWS = (9297, 14086, 16658, 17854)


def _bench_joints(rows):
    return np.random.default_rng(1).uniform(-PI, PI, (100_000, 6))[list(rows)]


def test_poses_only_the_last_resort_solves_are_decided_by_the_kernel(monkeypatch):
    cal = physical("UR3", 1)
    q = _bench_joints(LAST_RESORT_ROWS)
    stats = _compare(cal, q)  # exact solutions, the numpy path's
    assert stats["handoff"] == 0, stats
    assert ik_batch_calibrated(fk_batch_calibrated(q, cal), cal)[1].any(axis=1).all()
    # the last resort is what solves them: without it neither path finds a solution for three of them (the
    # fourth has branches that stalled close to a solution at the elbow singularity, θ3 = -0.001, which both
    # trace; where the undamped polish of the two paths ends there differs by rounding, so does the result)
    monkeypatch.setattr(cm, "_LAST_RESORT", ())
    stats = {}
    poses = fk_batch_calibrated(q, cal)
    _, valid = ik_batch_calibrated(poses, cal, stats=stats)
    _, ref_valid, _ = cm._ik_batch_numpy(poses, cal, None, True)
    assert ref_valid.any(axis=1).tolist() == [False, False, True, False]
    assert not valid[[0, 1, 3]].any() and stats["handoff"] == 0, stats


def _pushed_out(cal, q, metres):
    """The calibrated FK pose of joints q (1, 6), translated ``metres`` away from the shoulder centre."""
    p = fk_batch_calibrated(q, cal)
    (rw, rx, ry, rz), (tx, ty, tz) = cm._target_cols(p)
    v = np.array([tx[0], ty[0], tz[0] - cal.robot.d1])
    t = np.array([tx[0], ty[0], tz[0]]) + metres * v / np.linalg.norm(v)
    return cm._dq_cols((rw, rx, ry, rz), tuple(np.array([x]) for x in t))


@pytest.mark.parametrize("beyond", [0.002, 0.012])
def test_an_unreachable_pose_near_the_reach_is_decided_by_the_kernel(monkeypatch, beyond):
    # 2 or 12 mm beyond the reach of a stretched elbow.  At 2 mm, within the slack of the exact elbow verdict
    # for some branches: their refinements, last-resort seeds and polish stall away from a solution, within
    # the trace limit, so the valleys are traced, twice, as in numpy.  At 12 mm the exact elbow verdict
    # declares every branch unreachable at once (before it: half the branches refined, numpy's way).  No
    # solution either way, as the numpy path decides (which took 0.7 s and 0.1 s; the kernel 3 ms and 0.01 ms)
    cal = physical("UR3", 1)
    pose = _pushed_out(cal, np.array([[0.3, -0.5, 0.0, -1.0, 1.2, 0.4]]), beyond)
    stats = {}
    _, valid, res = ik_batch_calibrated(pose, cal, residuals=True, stats=stats)
    assert not valid.any() and stats["handoff"] == 0, stats
    if beyond < 0.01:
        assert 0 < stats["verdict"] < 8, stats
        assert np.isfinite(res).any() and np.all(res[np.isfinite(res)] > 1e-3)  # refined, far from a solution
    else:
        assert stats["verdict"] == 8 and stats["rows"] == 0 and np.all(np.isinf(res)), stats
    got = solve_calibrated(DualQuaternion.from_coefficients(pose[0], check=False), cal)
    monkeypatch.setattr(ck, "ENABLED", False)
    _, ref_valid, ref_res = cm._ik_batch_numpy(pose, cal, None, True)
    want = solve_calibrated(DualQuaternion.from_coefficients(pose[0], check=False), cal)
    assert not ref_valid.any()
    assert len(got) == len(want) == 0
    assert want.reason.startswith("the inverse kinematics on the calibrated model did not converge")
    if beyond < 0.01:
        assert got.reason.startswith("the inverse kinematics on the calibrated model did not converge")
    else:   # declared at once: the nominal model's reason (it misses the pose too, by about as much), said so
        nominal = solve(pose[0], cal.robot).reason
        assert got.reason == f"{nominal} in the nominal model, and no branch of the calibrated model reaches it"
        assert "reach" in nominal, got.reason


def test_the_kernel_traces_a_valley_as_the_numpy_path_does():
    """The kernel's port of ``calibrated._traced`` (held-joint LM, the left null vector, local minima and
    Illinois brackets, the polish of the candidates) against numpy's on the same starts: two failed rows
    0.05 rad off the generating joints of regular, near-wrist-singular and near-elbow-singular poses."""
    import _ur3dq_calik

    cases = same = exact = 0
    for name, cal_seed in (("UR3", 1), ("UR10", 2)):
        cal = physical(name, cal_seed)
        rng = np.random.default_rng(3)
        for i in range(9):
            q = rng.uniform(-PI, PI, (1, 6))
            if i % 3 == 1:
                q[0, 4] = rng.uniform(-0.02, 0.02)
            if i % 3 == 2:
                q[0, 2] = rng.uniform(-0.01, 0.01)
            pose = fk_batch_calibrated(q, cal)
            starts = q + rng.uniform(-0.05, 0.05, (2, 6))
            rt, tt = cm._target_cols(np.repeat(pose, 2, axis=0))
            cq, ci, cz = cm._traced(starts, rt, tt, cal._chain)
            out = _ur3dq_calik.trace(cm._kernel_params(cal), np.ascontiguousarray(pose[0]), starts)
            assert out is not None
            rows = np.array([r for r, _, _ in out], dtype=int)
            kq = np.array([x for _, x, _ in out]).reshape(-1, 6)
            kz = np.array([z for _, _, z in out])
            # the trace itself (which candidates, from which row, in which order) is the numpy path's
            assert np.array_equal(rows, ci), (name, i)
            cases += 1
            exact += int(np.sum(kz <= 1e-12))
            # the polish of a candidate is undamped: near a singularity its path depends on rounding, and
            # either may end on another exact solution or none (seen: 2 of 90 such cases); elsewhere the same
            diff = np.abs((kq - cq + PI) % (2 * PI) - PI).max(axis=1, initial=0.0)
            same += bool(np.array_equal(kz <= 1e-12, cz <= 1e-12) and np.all(diff[cz <= 1e-12] < 1e-9))
            assert np.all(kz[kz <= 1e-12] <= 1e-12) and np.all(np.isfinite(kq))
    print(f"traces: {cases}, the same candidates as numpy's after the polish: {same}, exact candidates: {exact}")
    assert exact >= cases and same >= cases - 1, (same, exact, cases)


def test_single_pose_kernel_agrees_with_the_numpy_path(monkeypatch):
    cal = physical("UR5", 3)
    q = np.random.default_rng(4).uniform(-PI, PI, (10, 6))
    poses = fk_batch_calibrated(q, cal)
    got = [solve_calibrated(DualQuaternion.from_coefficients(p, check=False), cal, reference=r) for p, r in zip(poses, q)]
    decided = [ck.solve_one(p, cm._kernel_params(cal)) for p in poses]
    assert sum(d is not None for d in decided) >= len(poses) // 2
    assert all(d is None or (d[0].ndim == 2 and d[0].shape[1] == 6 and len(d[0]) >= 1) for d in decided)
    monkeypatch.setattr(ck, "ENABLED", False)
    want = [solve_calibrated(p, cal, reference=r) for p, r in zip(poses, q)]
    for g, w in zip(got, want):
        assert len(g) == len(w) and (g.reason is None) == (w.reason is None)
        if len(g):
            assert np.abs(g.solutions - w.solutions).max() < 1e-9  # the same order (by distance to the reference)


@pytest.mark.parametrize("name, cal_seed", [("UR3", 2), ("UR10", 0), ("UR5e", 2), ("UR16e", 1)])
def test_the_early_verdicts_never_drop_the_generating_joints(name, cal_seed):
    # 20,000 poses made by FK (a quarter of them at a nearly stretched elbow, where the exact elbow verdict
    # decides most): every pose has a solution, and away from the singularities the generating joints are
    # among the solutions (their branch was not declared unreachable).  (Within |sin θ3| < 0.05 of a
    # stretched or folded elbow, 1-3 of these 20,000 poses miss the generating one of the two nearby elbow
    # solutions, with the exact verdict and without it alike, and 1-6 did before the elbow stages (mirror
    # and crossing); tests/test_calibrated.py promises |sin θ3| > 0.2.)
    cal = physical(name, cal_seed)
    rng = np.random.default_rng(31 + cal_seed)
    q = rng.uniform(-PI, PI, (20000, 6))
    q[:5000, 2] = rng.uniform(-0.05, 0.05, 5000)
    poses = fk_batch_calibrated(q, cal)
    stats = {}
    sols, valid = ik_batch_calibrated(poses, cal, stats=stats)
    assert valid.any(axis=1).all() and stats["verdict_exact"] > 10000, stats
    rob = cal.robot
    vx = rob.a2 * np.cos(q[:, 1]) + rob.a3 * np.cos(q[:, 1] + q[:, 2]) + rob.d5 * np.sin(q[:, 1:4].sum(axis=1))
    regular = (np.abs(np.sin(q[:, 4])) > 0.05) & (np.abs(np.sin(q[:, 2])) > 0.05) & (np.abs(vx) > 0.02)
    gap = np.abs((sols - q[:, None, :] + PI) % (2 * PI) - PI).max(axis=2)
    gap[~valid] = np.inf
    assert regular.sum() > 12000 and np.all(gap[regular].min(axis=1) < 1e-6)


@pytest.mark.parametrize("row, col", [(852, 5), (3663, 7), (8029, 4), (18541, 4), (3891, 5), (4691, 6)])
def test_the_other_elbow_solution_is_found_near_a_fold(row, col):
    # Near a stretched (θ3 = -0.011 … 0.017) or folded elbow the two elbow solutions of a branch are close:
    # one column took its partner's solution within BRANCH_BAND of θ3 = 0, or both columns reached the same
    # one, and the generating joints had no column (the first four rows: the elbow-mirror stage seeds the
    # failed column from the partner's solution mirrored through the arm's line); or the two seeds crossed,
    # each reaching the other elbow's solution (the last two: each is placed in the other's column).  In
    # both paths.  (Rows of UR3, calibration 2, as in test_the_early_verdicts_never_drop_the_generating_joints.)
    cal = physical("UR3", 2)
    rng = np.random.default_rng(33)
    q = rng.uniform(-PI, PI, (20000, 6))
    q[:5000, 2] = rng.uniform(-0.05, 0.05, 5000)
    q = q[[row]]
    pose = fk_batch_calibrated(q, cal)
    got, valid = ik_batch_calibrated(pose, cal)
    ref, ref_valid, _ = cm._ik_batch_numpy(pose, cal, None, True)
    for s, v in ((got, valid), (ref, ref_valid)):
        assert v[0, col] and np.abs((s[0, col] - q[0] + PI) % (2 * PI) - PI).max() < 1e-9
        assert v[0, col ^ 1] and np.abs((s[0, col ^ 1] - q[0] + PI) % (2 * PI) - PI).max() > 1e-4
    dp, da = pose_error(fk_batch_calibrated(got[valid], cal), np.repeat(pose, valid.sum(), axis=0))
    assert max(dp.max(), da.max()) <= 1e-12
    # the mirror of the nominal planar arm keeps the wrist: the same nominal FK, θ3 negated
    m = cm._fold_mirror(q, cal.robot)
    dp, da = pose_error(fk_batch(m, cal.robot), fk_batch(q, cal.robot))
    assert max(dp.max(), da.max()) < 1e-12 and m[0, 2] == -q[0, 2]


def test_an_exact_result_off_its_layout_is_placed_when_the_pose_has_no_other():
    # At the shoulder singularity (v_x = -7e-9) with a near-singular wrist (θ5 = 0.011): the branch of the
    # generating joints is refined to them exactly, but off its column's layout (it stays "provisional", the
    # seed of its wrist-flip partner, until the final check).  The final check used to drop it and leave the
    # pose without a solution; it now puts it in the column of its own configuration, in both paths.  (The
    # only such pose in 156,860 FK-made poses at and near the shoulder and wrist singularities, 7 models,
    # calibrations 0-3.)
    cal = physical("UR10e", 3)
    q = np.array([[-0.15438249, 2.16778511, -1.04604441, -2.05509218, 0.01093262, -0.83782651]])
    pose = fk_batch_calibrated(q, cal)
    got, valid = ik_batch_calibrated(pose, cal)
    ref, ref_valid, _ = cm._ik_batch_numpy(pose, cal, None, True)
    assert np.array_equal(valid, ref_valid) and valid.sum() == 1 and valid[0, 5]
    for s in (got[0, 5], ref[0, 5]):   # (doubly singular: an FK error of 1e-13 is ~1e-8 rad of joints here)
        assert np.abs((s - q[0] + PI) % (2 * PI) - PI).max() < 1e-6
    dp, da = pose_error(fk_batch_calibrated(got[valid], cal), pose)
    assert max(dp.max(), da.max()) <= 1e-12


def test_the_single_pose_fast_path_returns_what_solve_calibrated_returns():
    # inverse_kinematics_calibrated without a reference or TCP calls the kernel straight (no IKResult):
    # the same solutions, in the same order, as solve_calibrated gives; an unreachable pose gives none
    cal = physical("UR10e", 2)
    q = np.random.default_rng(9).uniform(-PI, PI, (12, 6))
    for p in fk_batch_calibrated(q, cal):
        dq = DualQuaternion.from_coefficients(p, check=False)
        fast, full = cm.inverse_kinematics_calibrated(dq, cal), solve_calibrated(dq, cal).solutions
        assert fast.shape == full.shape and fast.shape[0] >= 1 and np.array_equal(fast, full)
    far = DualQuaternion.from_pose_vector([3.0, 0, 0.3, 0, 0, 0])
    assert cm.inverse_kinematics_calibrated(far, cal).shape == (0, 6)


def test_unreachable_single_poses_give_the_nominal_reason():
    cal = physical("UR3", 1)
    far = DualQuaternion.from_pose_vector([1.0, 0, 0.3, 0, 0, 0])
    # decided by the verdict, no refinement
    sols, singular, best = ck.solve_one(far.coefficients, cm._kernel_params(cal))
    assert sols.shape == (0, 6) and singular == 0 and best == math.inf
    assert solve_calibrated(far, cal).reason.startswith("beyond reach by")
    inside = DualQuaternion.from_pose_vector([0.02, 0.0, 0.3, PI / 2, 0, 0])
    res = solve_calibrated(inside, cal)
    assert len(res) == 0 and "cylinder" in res.reason


def test_odd_inputs_give_clean_results_or_errors():
    cal = physical("UR3", 1)
    good = fk_batch_calibrated(np.array([[0.5, -1.2, 1.1, -0.7, 0.9, 0.3]]), cal)[0]
    poses = np.array([good, [np.nan] * 8, [0.0] * 8, np.r_[good[:4], np.inf, good[5:]], good * 3.0])
    sols, valid, res = ik_batch_calibrated(poses, cal, residuals=True)
    assert valid[0].all() and not valid[1:4].any() and np.all(np.isinf(res[1:4]))
    assert valid[4].all()  # a scaled dual quaternion is normalised, as by the numpy path
    with pytest.raises(UsageError):
        ik_batch_calibrated(np.zeros((3, 7)), cal)
    with pytest.raises(UsageError):
        solve_calibrated([np.nan] * 8, cal)
    import _ur3dq_calik

    p = cm._kernel_params(cal)
    out = np.empty(48)
    with pytest.raises(ValueError):
        _ur3dq_calik.solve(p, np.zeros(8), out, np.empty(7, dtype=np.int8), np.empty(8))
    with pytest.raises(TypeError):
        _ur3dq_calik.solve_one(p, np.zeros(8, dtype=np.float32))
    with pytest.raises(ValueError):
        _ur3dq_calik.solve_one(p[:10], good)
    with pytest.raises(ValueError):
        _ur3dq_calik.solve_one(p, good[:7].copy())


@pytest.mark.parametrize("name, cal_seed", [("UR3", 1), ("UR10", 2)])
def test_kernel_and_numpy_agree_on_arbitrary_poses(name, cal_seed):
    # random rotations and translations up to the reach: most poses are unreachable or partly reachable,
    # so the early verdict decides many branches; the distinct solutions must still be the numpy path's
    from ur3dq.dualquat import dq_from_rotation_translation

    cal = physical(name, cal_seed)
    rng = np.random.default_rng(cal_seed)
    r = rng.normal(size=(80, 4))
    r /= np.linalg.norm(r, axis=1)[:, None]
    t = rng.uniform(-1, 1, (80, 3)) * cal.robot.reach + [0.0, 0.0, cal.robot.d1]
    poses = dq_from_rotation_translation(r, t)
    stats = {}
    sols, valid = ik_batch_calibrated(poses, cal, stats=stats)
    ref_sols, ref_valid, _ = cm._ik_batch_numpy(poses, cal, None, True)
    assert stats["verdict"] > 80 and ref_valid.any(axis=1).sum() > 10
    vp, vb = np.nonzero(valid)
    dp, da = pose_error(fk_batch_calibrated(sols[vp, vb], cal), poses[vp])
    assert max(dp.max(initial=0.0), da.max(initial=0.0)) <= 1e-12
    for i in range(len(poses)):
        assert _covers(_distinct(sols[i], valid[i]), _distinct(ref_sols[i], ref_valid[i])), i
