"""Calibrated kinematics (issue 14): FK on any DH table, IK on the calibrated model.

The oracle for forward kinematics is a 4×4 product of the *raw* DH table
(``Rz(q + θ)·Tz(d)·Tx(a)·Rx(α)``) in ``np.longdouble``, written here from the
textbook definition and independent of ``ur3dq.calibrated``'s re-anchored
chain.  Calibrations: ``perturbed_calibration`` (physical errors turned into
DH form) and the real delta sets quoted in ``shared/docs/calibration.md`` §2.3
(d2…d4 of metres to hundreds of metres, θ offsets up to 7 rad).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from ur3dq import calibrated as cm
from ur3dq.calibrated import (
    calibrated_robot,
    fk_batch_calibrated,
    forward_kinematics_calibrated,
    ik_batch_calibrated,
    inverse_kinematics_calibrated,
    nominal_calibration,
    perturbed_calibration,
    solve_calibrated,
)
from ur3dq.dualquat import DualQuaternion, dq_to_matrix
from ur3dq.kinematics import fk_batch, ik_batch, pose_error, solve
from ur3dq.robots import ROBOTS, get_robot

PI = math.pi
MODELS = list(ROBOTS)
LD = np.longdouble


def _delta_set(name, dtheta, da, dd, dalpha):
    r = get_robot(name)
    return calibrated_robot(r, theta=dtheta, a=np.add(r.a, da), d=np.add(r.d, dd), alpha=np.add(r.alpha, dalpha))


#: The real calibrations of calibration.md §2.3 (the values given there; the rest zero or small).
REAL_SETS = {
    "UR10 set 0": _delta_set("UR10", [0, -0.017, -0.037, 0.054, 0, 0], [0, 0.00005, 0.0019, 0.0003, 0, 0],
                             [0.00066, 1.44, 0.85, -2.30, 0, 0], [0.0002, -0.0073, -0.0135, 0, 0, 0]),
    "UR10 set 1": _delta_set("UR10", [0, -0.92, 7.13, 2 * PI - 6.21, 0, 0], [0, 0.0004, 0.0011, 0, 0, 0],
                             [0.0, 303.5, -309.9, 6.4, 0, 0], [0, -0.002, 0.0011, 0, 0, 0]),
    "forum": _delta_set("UR10e", [0, 0.02, -0.03, 0.01, 0, 0], [0, 0.0001, 0.0916, 0, 0, 0],
                        [0.00051, 11.2, -92.5, 81.3, -0.00021, -0.00013],
                        [-0.00032, -0.00565, -0.00379, -0.00107, 0.001, 0]),
    "urp UR10e": calibrated_robot("UR10e", theta=[0, -0.033, -0.877, 0.910, 0, 0], a=[0, -0.6118, -0.5718, 0, 0, 0],
                                  d=[0.18107, -11.99, 254.02, -241.86, 0.11979, 0.11569],
                                  alpha=[PI / 2 + 0.0019, -0.0012, 0.0008, PI / 2 - 0.0005, -PI / 2 + 0.0003, 0]),
}


@lru_cache(maxsize=None)
def physical(name, seed):
    return perturbed_calibration(name, seed=seed)


def ld_forward(q, cal):
    """Raw DH 4×4 product in long double: (n, 4, 4) long double."""
    q = np.atleast_2d(np.asarray(q, dtype=float)).astype(LD)
    n = q.shape[0]
    out = np.broadcast_to(np.eye(4, dtype=LD), (n, 4, 4)).copy()
    for i in range(6):
        th = q[:, i] + LD(cal.theta[i])
        d, a, al = LD(cal.d[i]), LD(cal.a[i]), LD(cal.alpha[i])
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        m = np.zeros((n, 4, 4), dtype=LD)
        m[:, 0, 0], m[:, 0, 1], m[:, 0, 2], m[:, 0, 3] = ct, -st * ca, st * sa, a * ct
        m[:, 1, 0], m[:, 1, 1], m[:, 1, 2], m[:, 1, 3] = st, ct * ca, -ct * sa, a * st
        m[:, 2, 1], m[:, 2, 2], m[:, 2, 3] = sa, ca, d
        m[:, 3, 3] = 1
        out = out @ m
    return out


def errors_vs_oracle(poses, q, cal):
    """Position error (m) and rotation-matrix element error (≈ rad) of poses (n, 8) against the oracle at q."""
    ref = ld_forward(q, cal)
    got = dq_to_matrix(np.atleast_2d(poses)).astype(LD)
    dp = np.linalg.norm((got[:, :3, 3] - ref[:, :3, 3]).astype(float), axis=1)
    dr = np.abs((got[:, :3, :3] - ref[:, :3, :3]).astype(float)).max(axis=(1, 2))
    return dp, dr


def test_long_double_is_wider_than_double():
    # the oracle and the model setup rely on it (x86-64 Linux: 64-bit mantissa)
    assert np.finfo(LD).eps < 1e-18


# ---------------------------------------------------------------------------
# the model
# ---------------------------------------------------------------------------

def test_physical_calibrations_are_ill_conditioned_like_real_ones():
    # nearly parallel axes 2-4: d2..d4 of metres or more that compensate, other values near nominal
    for name in MODELS:
        big = [max(abs(v) for v in physical(name, s).d[1:4]) for s in range(6)]
        assert max(big) > 1.0, (name, big)
        for s in range(6):
            cal = physical(name, s)
            delta = cal.delta()
            assert abs(delta["d"][0]) < 2e-3 and abs(delta["d"][4]) < 2e-3 and abs(delta["d"][5]) < 2e-3
            assert np.abs(delta["alpha"]).max() < 5e-3
            assert np.abs(delta["a"][[1, 2]]).max() < 1.5e-2


def test_physical_calibration_moves_the_flange_by_millimetres_not_metres():
    q = np.random.default_rng(5).uniform(-PI, PI, (200, 6))
    for name in MODELS:
        cal = physical(name, 1)
        dp = np.linalg.norm(dq_to_matrix(fk_batch_calibrated(q, cal))[:, :3, 3] - dq_to_matrix(fk_batch(q, name))[:, :3, 3], axis=1)
        assert 1e-4 < np.median(dp) < 2e-2, (name, np.median(dp))


def test_identity_checksums_hash_and_nominal():
    cal = physical("UR3", 0)
    assert cal.identity.startswith("sha256:") and len(cal.identity) == 7 + 16
    assert cal.identity == perturbed_calibration("UR3", seed=0).identity
    assert cal.identity != physical("UR3", 1).identity
    with_cs = perturbed_calibration("UR3", seed=0, checksums=[0xDEADBEEF, 1, 2, 3, 4, 5])
    assert with_cs.identity == "checksums:deadbeef-00000001-00000002-00000003-00000004-00000005"
    assert nominal_calibration("UR5").identity == "nominal:UR5" and nominal_calibration("UR5").is_nominal
    assert not cal.is_nominal
    assert cal == perturbed_calibration("UR3", seed=0) and hash(cal) == hash(perturbed_calibration("UR3", seed=0))


def test_bad_tables_are_refused():
    from ur3dq.errors import UsageError

    with pytest.raises(UsageError, match="calibration d"):
        calibrated_robot("UR3", [0] * 6, [0] * 6, [0] * 5, [0] * 6)
    with pytest.raises(UsageError, match="finite"):
        calibrated_robot("UR3", [0] * 6, [0] * 6, [math.nan] * 6, [0] * 6)


# ---------------------------------------------------------------------------
# forward kinematics
# ---------------------------------------------------------------------------

ALL_CALS = [("real", k) for k in REAL_SETS] + [("physical", (m, s)) for m in MODELS for s in (0, 1)]


def _cal(kind, key):
    return REAL_SETS[key] if kind == "real" else physical(*key)


@settings(max_examples=40, deadline=None)
@given(st.sampled_from(ALL_CALS), st.integers(0, 2**32 - 1))
def test_fk_both_methods_agree_and_equal_the_long_double_product(which, seed):
    cal = _cal(*which)
    q = np.random.default_rng(seed).uniform(-2 * PI, 2 * PI, (20, 6))
    aa = fk_batch_calibrated(q, cal)
    dh = fk_batch_calibrated(q, cal, method="dh")
    sign = np.where(np.sum(aa * dh, axis=1) < 0, -1.0, 1.0)[:, None]
    assert np.abs(aa - sign * dh).max() <= 1e-12
    for poses in (aa, dh):
        dp, dr = errors_vs_oracle(poses, q, cal)
        assert dp.max() <= 1e-12 and dr.max() <= 1e-12, (which, dp.max(), dr.max())


def test_fk_of_the_hundred_metre_set_is_far_better_than_a_plain_float_product():
    # the plain float64 product of the raw table is what the re-anchoring avoids: show the difference
    cal = REAL_SETS["UR10 set 1"]
    q = np.random.default_rng(2).uniform(-PI, PI, (300, 6))
    dp, _ = errors_vs_oracle(fk_batch_calibrated(q, cal), q, cal)
    oracle = ld_forward(q, cal)
    f = np.broadcast_to(np.eye(4), (len(q), 4, 4)).copy()
    for i in range(6):
        th = q[:, i] + cal.theta[i]
        ct, st, ca, sa = np.cos(th), np.sin(th), math.cos(cal.alpha[i]), math.sin(cal.alpha[i])
        m = np.zeros((len(q), 4, 4))
        m[:, 0, 0], m[:, 0, 1], m[:, 0, 2], m[:, 0, 3] = ct, -st * ca, st * sa, cal.a[i] * ct
        m[:, 1, 0], m[:, 1, 1], m[:, 1, 2], m[:, 1, 3] = st, ct * ca, -ct * sa, cal.a[i] * st
        m[:, 2, 1], m[:, 2, 2], m[:, 2, 3] = sa, ca, cal.d[i]
        m[:, 3, 3] = 1
        f = f @ m
    dp_plain = np.linalg.norm((f[:, :3, 3] - oracle[:, :3, 3]).astype(float), axis=1)
    print(f"\nUR10 set 1, worst position error: re-anchored {dp.max():.1e} m, plain float64 4x4 {dp_plain.max():.1e} m")
    assert dp.max() < 1e-14
    assert dp.max() < dp_plain.max()


def test_single_pose_fk_and_tcp():
    cal = physical("UR5e", 0)
    q = [0.3, -1.0, 1.2, -0.4, 1.1, 0.2]
    pose = forward_kinematics_calibrated(q, cal)
    assert isinstance(pose, DualQuaternion)
    np.testing.assert_array_equal(pose.coefficients, fk_batch_calibrated(np.array([q]), cal)[0])
    tool = forward_kinematics_calibrated(q, cal, tcp=[0, 0, 0.1, 0, 0, 0])
    m = dq_to_matrix(pose.coefficients)
    np.testing.assert_allclose(dq_to_matrix(tool.coefficients)[:3, 3], m[:3, 3] + 0.1 * m[:3, 2], atol=1e-15)


# ---------------------------------------------------------------------------
# a nominal "calibration" is today's nominal kinematics, bit for bit
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", MODELS)
def test_nominal_calibration_gives_exactly_the_nominal_results(name):
    cal = nominal_calibration(name)
    q = np.random.default_rng(3).uniform(-PI, PI, (50, 6))
    q[0, 4] = 0.0  # a wrist-singular pose too
    np.testing.assert_array_equal(fk_batch_calibrated(q, cal), fk_batch(q, name))
    poses = fk_batch(q, name)
    s1, v1 = ik_batch_calibrated(poses, cal)
    s2, v2 = ik_batch(poses, name)
    np.testing.assert_array_equal(v1, v2)
    np.testing.assert_array_equal(s1, s2)
    a, b = solve_calibrated(poses[0], cal, reference=q[0]), solve(poses[0], name, reference=q[0])
    np.testing.assert_array_equal(a.solutions, b.solutions)
    np.testing.assert_array_equal(a.singular, b.singular)


# ---------------------------------------------------------------------------
# inverse kinematics
# ---------------------------------------------------------------------------

def _check_ik(cal, q, sols, valid, tol=1e-12):
    """Every valid branch reproduces the pose (oracle) to tol; returns the wrapped distance of the nearest to q."""
    n = len(q)
    assert valid.shape == (n, 8)
    pi_, bi_ = np.nonzero(valid)
    got = sols[pi_, bi_]
    dp, dr = errors_vs_oracle(fk_batch_calibrated(q, cal)[pi_], got, cal)  # oracle at the solution vs the target
    assert dp.max(initial=0) <= tol and dr.max(initial=0) <= tol, (dp.max(initial=0), dr.max(initial=0))
    # the branch layout is kept: column 4·i1 + 2·i5 + i3 with i5 = (θ5 < 0), i3 = (θ3 < 0), away from singularities
    t3, t5 = got[:, 2], got[:, 4]
    i5, i3 = (bi_ >> 1) & 1, bi_ & 1
    far5 = (np.abs(t5) > 0.02) & (PI - np.abs(t5) > 0.02)
    far3 = np.abs(t3) > 0.02
    assert np.all(((t5 < 0) == (i5 == 1)) | ~far5)
    assert np.all(((t3 < 0) == (i3 == 1)) | ~far3)
    d = np.full(n, np.inf)
    diff = np.abs((got - q[pi_] + PI) % (2 * PI) - PI).max(axis=1)
    np.minimum.at(d, pi_, diff)
    return d


def _robust_nominal_branches(q, poses, rob):
    """Branches (n, 8) the nominal IK has both at the joints' nominal pose and at the calibrated pose, with
    the nominal solution away from the boundaries that calibration moves by millimetres or milliradians:
    the shoulder cylinder (|v_x| > 2 cm), full reach or folding (|sin θ3| > 0.35: at 0.2 a UR3's wrist
    point is only ~2.4 mm inside full reach, less than a calibration moves it, e.g. UR3, cal seed 1,
    seed 452, row 10, residual 0.3 mm), and not within 0.02 rad
    of the wrist singularity (|sin θ5| > 0.02).  That last band is a known gap of the solver, not of the
    geometry (calibrated.py, "Known gaps"): a stalled near-singular branch of a pose that has other
    solutions is not traced, e.g. UR3, cal seed 0, seed 93146, row 11 (θ5 = -0.0006) misses branches 2
    and 3, one of them the generating joints."""
    s1, v1 = ik_batch(fk_batch(q, rob), rob)
    both = v1 & ik_batch(poses, rob)[1]
    s = np.nan_to_num(s1)
    vx = rob.a2 * np.cos(s[:, :, 1]) + rob.a3 * np.cos(s[:, :, 1] + s[:, :, 2]) + rob.d5 * np.sin(s[:, :, 1:4].sum(axis=2))
    return both & (np.abs(vx) > 0.02) & (np.abs(np.sin(s[:, :, 2])) > 0.35) & (np.abs(np.sin(s[:, :, 4])) > 0.02)


@settings(max_examples=15, deadline=None)
@given(st.sampled_from(MODELS), st.integers(0, 5), st.integers(0, 2**32 - 1))
@example("UR3", 0, 93146)      # row 11 at θ5 = -0.0006: branches 2 and 3 missed (the near-singular gap)
@example("UR3", 1, 452)        # row 10 at sin θ3 = 0.206: 2.4 mm inside full reach, beyond it once calibrated
def test_ik_reproduces_every_pose_and_finds_the_generating_joints(name, cal_seed, seed):
    cal = physical(name, cal_seed)
    q = np.random.default_rng(seed).uniform(-PI, PI, (30, 6))
    poses = fk_batch_calibrated(q, cal)
    sols, valid = ik_batch_calibrated(poses, cal)
    d = _check_ik(cal, q, sols, valid)
    # every pose made by FK is reached
    assert valid.any(axis=1).all(), np.nonzero(~valid.any(axis=1))[0]
    # the generating joints are found (their branch's seed leads back to them); 1e-6 allows near-singular
    # rows.  Within 0.02 rad of the wrist singularity the calibrated axes 4 and 6 are nearly collinear
    # and a branch can hold several exact solutions far apart in θ4/θ6, and near a folded or stretched
    # elbow the nominal seeds may lead to the other elbow's solution: there only some exact solution
    # must be found (the accuracy of every returned one is checked above).  Within 2 cm of the shoulder
    # singularity combined with a near-singular wrist a branch can stall without being traced (only
    # poses with no solution at all are traced): UR10, cal seed 0, seed 3, row 29 (v_x = -15 mm,
    # θ5 = -0.03) misses its generating branch, as before the valley tracing.
    rob = cal.robot
    vx = rob.a2 * np.cos(q[:, 1]) + rob.a3 * np.cos(q[:, 1] + q[:, 2]) + rob.d5 * np.sin(q[:, 1:4].sum(axis=1))
    regular = (np.abs(np.sin(q[:, 4])) > 0.02) & (np.abs(np.sin(q[:, 2])) > 0.2) & (np.abs(vx) > 0.02)
    assert np.all(d[regular] < 1e-6), (name, cal_seed, np.sort(d[regular])[-3:])
    # every branch the nominal model has at both poses, away from the boundaries that the calibration
    # shifts, exists on the calibrated model too and is found.  (Not "as many branches as the nominal
    # model at the same joints": within millimetres of the shoulder cylinder or of full reach the
    # calibrated pose can have 4 fewer branches, e.g. UR3, cal seed 1, seed 15572: |v_x| < 9 mm.)
    robust = _robust_nominal_branches(q, poses, cal.robot)
    assert np.all(valid[robust]), np.argwhere(robust & ~valid)


@pytest.mark.parametrize("key", ["UR10 set 0", "forum"])
def test_ik_on_real_delta_sets_returns_only_exact_solutions(key):
    # REAL_SETS fill in the values calibration.md does not quote, so they are not physically consistent
    # robots: their FK is centimetres to metres from nominal, too far for nominal seeds to find every
    # branch.  What IK returns must still be exact and on its branch, and most poses are solved.
    cal = REAL_SETS[key]
    q = np.random.default_rng(11).uniform(-PI, PI, (100, 6))
    sols, valid = ik_batch_calibrated(fk_batch_calibrated(q, cal), cal)
    _check_ik(cal, q, sols, valid)
    assert valid.any(axis=1).mean() > 0.5


def _singular_joints(rob, rng, n):
    q = rng.uniform(-PI, PI, (4 * n, 6))
    a = rob.a2 * np.cos(q[:, 1]) + rob.a3 * np.cos(q[:, 1] + q[:, 2])
    ok = np.abs(a) < rob.d5
    sh = q[ok][:n].copy()
    sh[:, 3] = np.arcsin(-a[ok][:n] / rob.d5) - sh[:, 1] - sh[:, 2]  # nominal shoulder singularity (v_x = 0)
    wr = rng.uniform(-PI, PI, (n, 6))
    wr[:, 4] = 0.0  # wrist
    wr[: n // 2, 4] = PI
    el = rng.uniform(-PI, PI, (n, 6))
    el[:, 2] = 0.0  # elbow stretched
    el[: n // 2, 2] = PI  # folded
    return {"shoulder": sh, "wrist": wr, "elbow": el}


@pytest.mark.parametrize("name", MODELS)
def test_poses_at_singularities_are_solved(name):
    rng = np.random.default_rng(7)
    cal = physical(name, 2)
    for kind, q in _singular_joints(cal.robot, rng, 16).items():
        poses = fk_batch_calibrated(q, cal)
        sols, valid = ik_batch_calibrated(poses, cal)
        unsolved = np.nonzero(~valid.any(axis=1))[0]
        assert len(unsolved) == 0, (name, kind, unsolved)
        _check_ik(cal, q, sols, valid)


def _exactly_singular(rob, rng, n, wrist, shoulder, elbow):
    """Random joints (n, 6) made exactly singular for the nominal model: θ5 = ``wrist`` (0, π or None),
    θ3 = ``elbow`` (0, π or None) and, with ``shoulder``, θ4 chosen so that v_x = 0."""
    out = []
    while len(out) < n:
        q = rng.uniform(-PI, PI, 6)
        if elbow is not None:
            q[2] = elbow
        if wrist is not None:
            q[4] = wrist
        if shoulder:
            a = rob.a2 * math.cos(q[1]) + rob.a3 * math.cos(q[1] + q[2])
            if abs(a) >= rob.d5:
                continue
            q[3] = math.asin(-a / rob.d5) - q[1] - q[2]
        out.append(q)
    return np.array(out)


@settings(max_examples=6, deadline=None)
@given(st.sampled_from(MODELS), st.sampled_from([1, 2]), st.sampled_from([None, 0.0, PI]), st.booleans(),
       st.sampled_from([None, 0.0, PI]), st.integers(0, 2**32 - 1))
def test_poses_made_at_exact_singularities_are_reached(name, cal_seed, wrist, shoulder, elbow, seed):
    # the nominal model's singular joints (θ5 = 0 or π, v_x = 0, θ3 = 0 or π, and combinations) are
    # within mrad of the calibrated singularities: the calibrated FK's pose is reached, exactly
    cal = physical(name, cal_seed)
    q = _exactly_singular(cal.robot, np.random.default_rng(seed), 3, wrist, shoulder, elbow)
    sols, valid = ik_batch_calibrated(fk_batch_calibrated(q, cal), cal)
    assert valid.any(axis=1).all(), (q[~valid.any(axis=1)], wrist, shoulder, elbow)
    _check_ik(cal, q, sols, valid)


#: Joints whose calibrated pose got no solution before the finish and the last-resort seeds (issue 14
#: item 3): from the singular sets of benchmarks/bench_kinematics.py (--seed 1), three of each
#: calibration: at the shoulder singularity with a stretched elbow (no nominal seed at all), at the
#: wrist singularity (damped steps crawling along the singular family, or a local minimum beside
#: the solution), at a shoulder fold (the damped path stalled at ~1e-9), folded elbow + flipped wrist.
ONCE_UNREACHABLE = {
    ("UR3", 1): [
        [2.6684522994533557, 1.4797465310677937, 0.13701719463031914, -1.471501816018824, 0.3226179960180904, -1.704083509961104],
        [0.4763600411744582, 1.532729253790607, 0.02103110506439876, -1.401970811854655, -1.9264255488816957, -0.9314849597143993],
        [1.7010248256230431, -0.5796235807591201, -1.6695342143758969, -3.0470220301114312, 0.0, -1.9881976399471697],
    ],
    ("UR3", 2): [
        [-0.4060867538445976, 3.0909445682605465, 3.050182683946371, -6.528425530866457, -3.1117061304265534, -1.8712535752367283],
        [-0.5313125048141991, 2.5756118606992517, 2.9402791589927517, -6.173385321398521, -3.090513924932699, -2.0513413491609933],
        [0.7914490453150456, 2.3631253646665433, 3.1094142295483156, 0.4901284996763233, 0.0, -0.9724198717096271],
    ],
    ("UR10", 1): [
        [2.042049338328713, 1.588103983766385, 0.010826115556866078, -1.831714703128691, 1.486600883791385, 1.5365148239877806],
        [2.327383345726995, -2.888141400404497, -0.415808485638435, -1.674605513203259, 0.0, 1.9433552839453725],
        [0.7571080921167073, -2.5155184502168217, -0.4413217134035152, -1.841629389776714, 0.0, 2.9873294705831697],
    ],
    ("UR10", 2): [
        [-2.2976803677169997, -2.9240275370890303, -3.1005493984049477, 5.631625303280396, -3.1190159532178092, 2.610981673272885],
        [-2.290569573161496, 2.9210863163235086, 3.067493557091618, -0.1265552631174729, 0.0, -0.8024084713233357],
        [-1.3693755785471553, -2.621266240167991, 0.008946263655146947, -2.4999810025747795, 0.0, -0.8150838078465785],
    ],
    ("UR5e", 1): [
        [2.042049338328713, 1.588103983766385, 0.010826115556866078, -1.7844253085611341, 1.486600883791385, 1.5365148239877806],
        [-1.1330870250544836, -2.974473136056035, -3.0333650122563496, 5.576836905109774, 0.04490667934609949, -0.5061577589651716],
        [-2.1281998511029983, 2.9781659018263618, -0.04414896749984232, -2.0280034211582736, 0.0, 2.5101912259196357],
    ],
    ("UR5e", 2): [
        [-2.1903129300648256, 2.093509281063766, -1.3728968570526465, 0.25445931517624754, -2.8690610192022863, -1.649253911754088],
        [-1.1330870250544836, -2.974473136056035, -3.0333650122563496, 5.576836905109774, 0.04490667934609949, -0.5061577589651716],
        [0.7914490453150456, 2.3631253646665433, 3.1094142295483156, 0.4901284996763233, 0.0, -0.9724198717096271],
    ],
}


@pytest.mark.parametrize("name, cal_seed", list(ONCE_UNREACHABLE))
def test_poses_once_unreachable_at_singularities_are_reached(name, cal_seed):
    cal = physical(name, cal_seed)
    q = np.array(ONCE_UNREACHABLE[name, cal_seed])
    poses = fk_batch_calibrated(q, cal)
    sols, valid, res = ik_batch_calibrated(poses, cal, residuals=True)
    assert valid.any(axis=1).all(), (np.nonzero(~valid.any(axis=1))[0], res)
    _check_ik(cal, q, sols, valid)
    if (name, cal_seed) == ("UR3", 1):
        # the single-pose API too (a pose with no nominal seed: the last-resort seeds, then tracing)
        one = solve_calibrated(poses[0], cal)
        assert one.reason is None and len(one) >= 1
        assert errors_vs_oracle(np.repeat(poses[:1], len(one), axis=0), one.solutions, cal)[0].max() <= 1e-12


def test_single_pose_solve_sorts_by_reference_and_reports_reasons():
    cal = physical("UR3", 4)
    q = np.array([0.5, -1.2, 1.1, -0.7, 0.9, 0.3])
    pose = forward_kinematics_calibrated(q, cal)
    res = solve_calibrated(pose, cal, reference=q)
    assert len(res) == 8 and res.reason is None
    assert np.abs(res.solutions[0] - q).max() < 1e-9
    assert np.all(np.diff(np.linalg.norm(res.solutions - q, axis=1)) >= 0)
    np.testing.assert_array_equal(inverse_kinematics_calibrated(pose, cal, near=q), res.solutions)
    far = DualQuaternion.from_pose_vector([1.0, 0, 0.3, 0, 0, 0])
    assert solve_calibrated(far, cal).reason.startswith("beyond reach by")


def test_non_convergence_is_reported_with_the_residual(monkeypatch):
    cal = physical("UR3", 4)
    pose = forward_kinematics_calibrated([0.5, -1.2, 1.1, -0.7, 0.9, 0.3], cal)
    monkeypatch.setattr(cm, "MAX_ITERATIONS", 0)  # the nominal seeds alone are millimetres off
    res = solve_calibrated(pose, cal)
    assert len(res) == 0
    assert "did not converge" in res.reason and "smallest residual" in res.reason
    sols, valid, resid = ik_batch_calibrated(pose.coefficients[None, :], cal, residuals=True)
    assert not valid.any() and np.all(resid[np.isfinite(resid)] > 1e-6)


def test_tcp_offset_in_ik():
    cal = physical("UR5", 3)
    q = np.array([[0.2, -1.4, 1.0, -0.9, 0.7, -0.4]])
    tcp = [0.01, 0.0, 0.15, 0.0, 0.1, 0.0]
    sols, valid = ik_batch_calibrated(fk_batch_calibrated(q, cal, tcp=tcp), cal, tcp=tcp)
    assert _check_ik(cal, q, sols, valid)[0] < 1e-9


@pytest.mark.parametrize("name, cal_seed", [("UR3", 1), ("UR10", 1), ("UR5e", 3)])
def test_fast_path_gives_the_robust_path_solutions_and_is_taken(name, cal_seed, monkeypatch):
    # poses made by the calibrated FK away from the singularities: the fast path (FAST_STEPS undamped
    # Gauss-Newton steps on all rows) must finish most branches, and give what the robust damped path
    # alone (FAST_STEPS = 0) gives: the same valid branches, the same joints to 1e-12
    # (the numpy path's own fast path: the compiled kernel is compared with it in test_calibrated_kernel.py)
    monkeypatch.setattr(cm.calibrated_kernel, "ENABLED", False)
    cal = physical(name, cal_seed)
    q = np.random.default_rng(3).uniform(-PI, PI, (200, 6))
    q = q[(np.abs(np.sin(q[:, 4])) > 0.1) & (np.abs(np.sin(q[:, 2])) > 0.2)][:40]
    poses = fk_batch_calibrated(q, cal)
    fast_stats, slow_stats = {}, {}
    sols, valid = ik_batch_calibrated(poses, cal, stats=fast_stats)
    monkeypatch.setattr(cm, "FAST_STEPS", 0)
    ref_sols, ref_valid = ik_batch_calibrated(poses, cal, stats=slow_stats)
    assert slow_stats["slow"] == slow_stats["rows"] == fast_stats["rows"] > 0
    # the fast path was taken for nearly every branch that has a solution
    assert fast_stats["fast"] >= 0.9 * ref_valid.sum(), (fast_stats, int(ref_valid.sum()))
    np.testing.assert_array_equal(valid, ref_valid)
    # the same solutions: their poses agree to 1e-12, and the joints agree to what stopping both within
    # STOP = 1e-13 of the pose allows (the robust path stops as soon as it is there; Jacobian condition
    # numbers of ~20 give joint differences up to ~2e-12; most rows agree to 1e-13)
    dp, da = pose_error(fk_batch_calibrated(sols[valid], cal), fk_batch_calibrated(ref_sols[valid], cal))
    assert max(dp.max(), da.max()) <= 1e-12
    diff = np.abs((sols[valid] - ref_sols[valid] + PI) % (2 * PI) - PI).max(axis=1)
    assert diff.max() <= 1e-11 and np.mean(diff <= 1e-12) >= 0.95, np.sort(diff)[-5:]
    _check_ik(cal, q, sols, valid)
