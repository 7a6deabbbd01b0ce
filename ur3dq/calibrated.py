"""Kinematics in a robot's own calibrated model (issue 14, the math core).

A UR controller reports its factory calibration as KinematicsInfo: the
**full** calibrated DH table ``θ, a, d, α`` (six values each, nominal plus
delta) with ``A_i = Rz(q_i + θ_i) · Tz(d_i) · Tx(a_i) · Rx(α_i)`` and six
checksums.  This module gives that table a model and computes with it:

Model
    :class:`CalibratedRobot` (:func:`calibrated_robot` builds one from the
    KinematicsInfo values, :func:`nominal_calibration` the table of a
    nominal :class:`~ur3dq.robots.Robot`), identified by its checksums or,
    without them, by a hash of the 24 values (:attr:`CalibratedRobot.identity`).
    :func:`perturbed_calibration` makes realistic calibrations for tests and
    the mock: small physical joint-axis errors (sub-mm, sub-mrad) turned
    into DH form, so that the nearly parallel axes 2–4 give the large,
    compensating ``d2, d3, d4`` (metres to hundreds of metres) and θ offsets
    of real robots.

Forward kinematics
    :func:`forward_kinematics_calibrated` (methods ``"aa"`` and ``"dh"`` as in
    :mod:`ur3dq.kinematics`) and :func:`fk_batch_calibrated` ``(N, 6) → (N, 8)``.

Inverse kinematics
    :func:`ik_batch_calibrated` (all N × 8 branches at once),
    :func:`solve_calibrated` / :func:`inverse_kinematics_calibrated` (one pose).

How the ill-conditioned table is kept exact (the decision)
----------------------------------------------------------
Evaluating the DH product as given multiplies translations of hundreds of
metres along nearly parallel axes that cancel to a fraction of a metre; each
rounding of such a term costs ~1e-14 m and the joint rotations are applied to
them, so a plain float64 product carries errors of 1e-14…1e-13 m that grow
with the d values.  ur3dq **corrects the chain once, when the model is
built**, in the spirit of ROS ``ur_calibration``'s ``correctChain`` but
exactly (no approximation):

* the zero-pose DH frames are computed in ``np.longdouble`` (80-bit on
  x86-64: 64-bit mantissa, 2048× finer than float64);
* every joint axis ``i`` gets a new anchor point ``p_i``: the projection of
  the previous anchor onto the axis (``p_0`` = base origin; the flange
  origin stays).  Anchors are then at most arm-length apart, never hundreds
  of metres: sliding a frame along its own joint axis commutes with the
  joint's rotation, so the chain is unchanged mathematically;
* the result is rounded to float64 once: axis directions ``ω_i``, links
  ``o_i = p_{i+1} − p_i`` and the zero-pose flange rotation ``M`` (method
  ``"aa"``, the product of exponentials of kinematics.md §3), and the
  re-anchored fixed transforms ``F'_i = Tz(−s_{i−1}) · Rz(θ_i)Tz(d_i)Tx(a_i)Rx(α_i) · Tz(s_i)``
  (method ``"dh"``: ``Π Rz(q_i)·F'_i`` as 4×4 matrices → dual quaternions).

Unlike ``correctChain`` (which changes joints 2 and 3 and keeps a DH-like
form), every joint is re-anchored and no DH form is kept: the evaluation
needs none, and the two methods are independent in the way they compose.
The tests compare both with a 4×4 product of the *raw* table in long double.
On a platform whose long double is float64 the setup loses that margin
(errors ~1e-13 m for d of hundreds of metres, still below 1e-12).

An exactly nominal table (all θ zero, ``a, d, α`` equal to the model's) is
evaluated by :mod:`ur3dq.kinematics` itself, so a nominal "calibration" gives
bit-for-bit today's results.

IK (the decision)
-----------------
Joints 2–4 are not parallel after calibration, so no closed form exists.
Each of the 8 branches is seeded by the nominal closed form
(:func:`ur3dq.kinematics.ik_batch`, with its singular-pose handling) and
refined by Gauss–Newton / Levenberg–Marquardt on the 6-vector pose error
(position, and the rotation vector of ``r_target ⊗ r*``, both in the base
frame) with the analytic spatial Jacobian of the product of exponentials.
**Fast path** first: all seeded rows take :data:`FAST_STEPS` (4) undamped
Gauss–Newton steps at once, in struct-of-arrays column form
(:func:`_newton_fast`: the normal equations by a column-wise Cholesky, no
per-row Python or LAPACK call); a row is done when its error is at
:data:`STOP` and it keeps the seed's branch and the layout.  Only the other
rows are refined again, from their seeds, by the **robust path**: a step is
accepted only when it lowers the error, otherwise the row's damping grows
(this is what keeps singular poses solvable).  Branches
the nominal model cannot reach (a calibrated pose a fraction of a mm beyond
the nominal reach, or inside the nominal shoulder cylinder) are seeded from
the nominal IK of the pose with its translation scaled about the shoulder
centre (0.99, 1.01, 0.97, 1.03) or pushed 2, 5, 20 mm away from the base
axis, or rotated so that the nominal wrist is exactly singular
(:data:`_FALLBACKS`).  A near-wrist-singular branch that fails is restarted
from the best of :data:`_FAMILY_SAMPLES` members of the nominal singular
family through its seed (the calibrated error varies slowly along it and
damped steps crawl).  A branch that still fails while the branch with
the other wrist sign succeeded is retried from that solution flipped
(``θ4 + π, −θ5, θ6 + π``), which near the wrist singularity (shifted by
mrad by the calibration) lands in the right basin.  What still fails is **finished**
(:func:`_finish`): a branch that stalled close to a solution (error ≤ 1e-6) and every
branch of a pose without any solution get non-monotone Gauss–Newton steps
(:func:`_polish`: at a fold the first full step raises the error, which the damped path
refuses, and it crawls).  The two elbow solutions of a branch exist together, and near a
stretched or folded elbow the seeds of both can lead to one of them, or cross: an exact result
of the branch's arm and wrist on the other elbow goes in the other elbow's column when neither
is solved (:func:`_place_elbow`), and a failed branch whose elbow partner is solved is refined
from the partner's solution mirrored through the arm's line (:func:`_refine_mirrored`; measured on
120,000 random poses of four models: 76 more distinct solutions, ~2 % of the time).  A pose still without a solution is seeded once more from
compositions of the fallbacks (:data:`_LAST_RESORT`: at the shoulder cylinder *and* at full
reach, or a near-singular wrist at full reach), refined and polished the same way.  Only the
branches of a pose without a solution even then are **traced**
along their valley (:func:`_traced`, tens of milliseconds a pose; the stalled branches of the
first refinement, then the last-resort seeds again, traced too): near a singularity the pose pins all joints but one
combination only weakly, so that joint (θ6 near the wrist singularity, the parameter of
the nominal singular family; else the largest share of the weakest singular vector of the
Jacobian) is held and stepped over the turn while the other five follow at their
least-squares point (well conditioned); the signed residual along the valley changes sign
across each exact solution, which is bracketed (Illinois regula falsi) and finished on all
six joints.  (Until 2026-12 the tracing came before the last-resort seeds; these solve most
such poses in a fraction of the time, so they now come first.)  An exact result
on another configuration than its seed's, for a pose that has no solution otherwise, is put in
the column of its own configuration (:func:`_place_exact`).  A refinement is accepted when FK
reproduces the pose to :data:`ACCURACY` (1e-12 m and rad) **and** the
result has the seed's configuration (signs of θ3, θ5 and of the wrist-point
offset ``v_x``, see :func:`ur3dq.kinematics.configuration`), except where
the seed or the result lies within :data:`BRANCH_BAND` of the singularity
that separates the two labels.  Otherwise the branch is invalid, and the
residual is returned (``ik_batch_calibrated``) or named in the reason
(``solve_calibrated``).  The compiled kernel (:mod:`ur3dq.calibrated_kernel`)
does the same per pose (Newton instead of the fixed FAST_STEPS, with the
same stop and acceptance, and everything after it, valley tracing included) and
declares a branch unreachable at once when
the nominal seed misses the nominal domain by more than the calibration can
move the arm (a bound derived from the chain, stated there); a pose it does
not decide (a seed numpy verifies by its FK, a polish at a singular Jacobian)
goes to this numpy path whole.

Status and known gaps (measured; see ``benchmarks/bench_kinematics.py --no-baselines``)
---------------------------------------------------------------------------------------
* Accuracy: every returned branch reproduces the pose to 1e-12 (checked again at
  the end of :func:`ik_batch_calibrated`); FK on the real delta sets and the
  generated ones equals the long-double raw-DH product to ~1e-15.
* Singular poses (issue 14 item 3): every pose made by the calibrated FK at the
  nominal shoulder singularity (v_x = 0) and wrist singularity (θ5 = 0) is reached.
  ``bench_kinematics.py --no-baselines --n-cal 2000 --single-cal 20 --no-robust-row``
  sets (poses of ``--seed 1``), shoulder / wrist unreachable for
  ``perturbed_calibration`` seed 1 and seed 2, before → now: UR3 8/6 and 10/4 → 0/0
  and 0/0; UR10 3/3 and 3/4 → 0/0; UR5e 4/3 and 6/5 → 0/0 (of 2000 wrist poses and
  2000 shoulder ones, UR10 1,421, UR5e 1,723: rows with ``|a| < d5``; also 0/0 with
  ``--seed 2 --robot UR3|UR10|UR5e``, poses and calibration of seed 2).  Why they
  failed: (a) no seed at all (the pose both inside the nominal shoulder cylinder and
  beyond the nominal reach, or a near-singular wrist at full reach: one fallback alone
  does not bring it into the nominal domain); (b) at the wrist singularity the seeds lie
  0.5–2 rad away along the singular family and the damped steps crawl along the valley
  (200 iterations end at 1e-5…1e-10; thousands reach a solution) or stop in a local
  minimum of the error 1e-5…1e-3 a few hundredths of a radian beside it; (c) at a
  shoulder fold the damped path stalls at ~1e-9, refusing the Gauss–Newton step that
  first raises the error (1.2e-9 → 7.9e-9 → 1.2e-9 → 5.9e-11 → 1.7e-13); at a triple
  singularity (shoulder, folded elbow, wrist) convergence is linear (up to 30 steps).
  Random poses too: every pose gets a branch (hypothesis tests over random joints and
  over exactly singular ones: θ5 = 0 or π, v_x = 0, θ3 = 0 or π, and combinations).
  The real-magnitude tables of the tests, 100 shoulder / wrist / random poses: "UR10
  set 0" and "forum" 0/0/0 (before too); "urp UR10e" 0/1/0 (before 1/7/4); "UR10 set 1"
  6/26/22 (before 7/28/22): its FK is metres from nominal, the nominal seeds do not
  reach (likewise "urp UR10e", 0.7 m: its remaining pose has seeds only 0.1 off).
* Known gaps near singularities: within 0.02 rad of the wrist singularity a branch can
  hold several exact solutions far apart in θ4/θ6 (the calibrated axes 4 and 6 are
  nearly, not exactly, collinear); the one returned need not be the generating joints.
  Within millimetres of the shoulder cylinder or of full reach the calibrated pose can
  have fewer branches than the nominal pose at the same joints (the boundaries move by
  mm); branches the nominal model has for both poses away from those boundaries are
  found.  Valley tracing (tens of milliseconds a pose) runs only for poses that would
  otherwise have no solution, so a stalled near-singular branch of a pose with other
  solutions can be missing (seen: v_x = −15 mm with θ5 = −0.03, the generating branch).
  Cost: random-pose throughput unchanged (A/B in one run, UR3, 2,000 poses, loaded
  machine: 1,102 vs 1,121 poses/s batch, 118 vs 114 ms single pose).
* Speed: **the compiled kernel** (:mod:`ur3dq.calibrated_kernel`, the top-level C
  extension ``_ur3dq_calik`` built by ``setup.py``) does every step above per pose, on
  one thread per CPU; without the extension everything takes this numpy path (~2,000
  poses/s, tens of milliseconds a pose alone, up to a second for a pose it traces).
  Before any refinement, a branch the nominal model misses is declared unreachable where
  the calibrated chain's exact elbow geometry shows it (:func:`calibrated_kernel.elbow_geometry`:
  within 0.04 mm of the reach on a UR3, where the first-order bound's margin is ~30 mm).
  Newton and the damped path run on four branches at a time in AVX2 vectors where the CPU
  has them (:data:`calibrated_kernel.LANES`; the same bits as one at a time).  Measured
  2026-12-18 on the shared 2-core machine (its speed varies by up to 2× within minutes:
  compare rows of one run), ``python benchmarks/bench_kinematics.py``, the benchmark's
  20,000 poses of ``perturbed_calibration(seed=1)``, ``ik_batch_calibrated``: UR3
  300,000–319,000 poses/s (0.40–0.46 × the nominal ``ik_batch`` of the same run; one
  unlucky run of the session 150,000), UR10 401,000, UR5e 346,000; no pose handed to
  numpy.  Single pose: mean 8.3–8.9 µs, median 6.2–6.6 µs, the slowest of 300 poses
  ~0.07 ms; a pose 2 mm beyond reach (no solution, its valleys traced) 1.2 ms, the numpy
  path 0.28 s.  **Met**: both targets (40 µs a pose, 200,000 poses/s).  Where the time
  goes (UR3, one thread, 6.2 µs a pose): the poses whose branches are all solved or
  declared unreachable at once take ~4 µs each; the 7 % with branches that end unsolved
  near the shoulder cylinder, the shoulder or the wrist singularity (where no verdict can
  tell the branches apart) take ~34 µs each, 40 % of the time, nearly all in the damped
  path and its wrist-flip retries.  Tried and measured without gain: a UR-shaped model
  fitted to the calibration as the seed (the seeds' error only drops from 1.3e-3 to
  1.0e-3, the rest is the axes' tilts); a chord step (the previous Jacobian); Newton on
  the SE(3) log error (the same convergence).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from ur3dq import calibrated_kernel
from ur3dq import kinematics as nk
from ur3dq.dualquat import DualQuaternion, dq_multiply, quat_from_matrix, dq_from_rotation_translation
from ur3dq.errors import UsageError
from ur3dq.robots import Robot, get_robot

__all__ = [
    "ACCURACY",
    "BRANCH_BAND",
    "CalibratedRobot",
    "calibrated_robot",
    "fk_batch_calibrated",
    "forward_kinematics_calibrated",
    "ik_batch_calibrated",
    "inverse_kinematics_calibrated",
    "nominal_calibration",
    "perturbed_calibration",
    "solve_calibrated",
]

PI = math.pi
TWO_PI = 2.0 * PI
_LD = np.longdouble

#: FK of every returned IK solution reproduces the pose to this (m and rad).
ACCURACY = 1e-12

#: The refinement stops when the pose error is below this (m and rad).
STOP = 1e-13

#: At most this many refinement iterations per branch and stage (0: the seeds are not refined at all).
MAX_ITERATIONS = 200

#: Undamped Gauss–Newton steps of the fast path on every seeded branch (at most MAX_ITERATIONS; 0 turns
#: the fast path off).  From the nominal seeds (error ~1e-3) the error drops ~1e-3 → ~1e-6 → ~1e-10 →
#: ~1e-16: after 3 steps ~88–93 % of the nominally seeded rows of random poses are at STOP, after 4 ~97.5–98.6 %
#: (UR3, UR10, UR5e, perturbed_calibration(seed=1)).  Throughput measured the same within noise for 3, 4, 5
#: steps (UR3, 20,000 poses: 3,130 / 3,146 / 3,019 poses/s; robust-path rows 25.9 / 17.8 / 15.6 %).
FAST_STEPS = 4

#: Below this many rows the fast path solves its steps in the stacked (n, 6, 6) form (fewer numpy calls).
_COLUMN_ROWS = 256

#: Levenberg–Marquardt damping μ (added to the diagonal of JᵀJ): first value after a rejected step,
#: factor after a rejection, factor after an accepted step.
_MU_FIRST = 1e-8
_MU_UP = 5.0
_MU_DOWN = 0.3

#: Every this many iterations, rows whose error has not dropped below _STALL_RATIO × its value
#: at the previous check are given up.
_STALL_EVERY = 20
_STALL_RATIO = 0.9

#: Configuration labels may differ from the seed's only this close to the separating singularity
#: (rad for θ3 and θ5, × reach in metres for v_x): calibration moves the singularities by ~mrad / ~mm.
BRANCH_BAND = 1e-2

#: Members of the nominal singular wrist family tried for a failed near-wrist-singular branch.
_FAMILY_SAMPLES = 24

#: Undamped Gauss–Newton steps (non-monotone, best kept) that finish a failed branch (:func:`_polish`),
#: and the largest error (m, rad) of a failed branch of a pose with other solutions that is finished so.
_POLISH_STEPS = 30
_POLISH_RESIDUAL = 1e-6

#: Valley tracing of a branch still failing (:func:`_traced`): held-joint steps per turn, LM
#: iterations on the other five joints per step, root-bracketing iterations, and the largest
#: error (m, rad) of a failed branch, and of the points along its valley, that is traced.
_TRACE_STEPS = 40
_TRACE_INNER = 4
_TRACE_ROOT = 30
_TRACE_RESIDUAL = 1e-2

#: |sin θ5| below which the traced joint is θ6 (the parameter of the nominal singular wrist family).
_WRIST_NEAR = 0.1

#: Fixed-point iterations of the snapped wrist (:func:`_snapped_poses`).
_SNAP_ITERATIONS = 6

#: Fallback seeds, in this order: the translation scaled about the shoulder centre (elbow stretched or
#: folded), or pushed away from the base axis by so many metres (shoulder cylinder), or the nominal wrist
#: snapped to its singularity on θ1 branch 0 or 1.
_FALLBACKS = (("scale", 0.99), ("scale", 1.01), ("push", 0.002), ("push", 0.005), ("scale", 0.97),
              ("scale", 1.03), ("push", 0.02), ("snap", 0), ("snap", 1))

#: Last-resort seeds for a pose that has no solution after everything else (:func:`_last_resort`):
#: compositions ("a+b", (value a, value b)) of the fallbacks, a first: a pose both at the shoulder
#: cylinder and at full reach, or a near-singular wrist at full reach.
_LAST_RESORT = (("push+scale", (0.005, 0.995)), ("push+scale", (0.005, 0.98)),
                ("scale+snap", (0.995, 0)), ("scale+snap", (0.995, 1)))


# ---------------------------------------------------------------------------
# the model
# ---------------------------------------------------------------------------

def _dh_ld(theta, d, a, alpha):
    """One DH matrix ``Rz(θ)·Tz(d)·Tx(a)·Rx(α)`` in long double (4, 4)."""
    theta, d, a, alpha = (_LD(v) for v in (theta, d, a, alpha))
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    one, zero = _LD(1), _LD(0)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [zero, sa, ca, d],
                     [zero, zero, zero, one]], dtype=_LD)


def _tz_ld(s):
    m = np.eye(4, dtype=_LD)
    m[2, 3] = s
    return m


class _Chain:
    """The re-anchored chain of a DH table (see the module docstring), float64 arrays."""

    __slots__ = ("omega", "link", "m_rot", "fixed")

    def __init__(self, theta, a, d, alpha):
        frames = [np.eye(4, dtype=_LD)]
        for i in range(6):
            frames.append(frames[-1] @ _dh_ld(theta[i], d[i], a[i], alpha[i]))
        points = [np.zeros(3, dtype=_LD)]
        shifts = [_LD(0)]
        for i in range(1, 6):
            o, z = frames[i][:3, 3], frames[i][:3, 2]
            s = np.dot(points[-1] - o, z)
            shifts.append(s)
            points.append(o + s * z)
        shifts.append(_LD(0))
        points.append(frames[6][:3, 3])
        self.omega = np.array([frames[i][:3, 2] for i in range(6)], dtype=float)
        self.link = np.array([points[i + 1] - points[i] for i in range(6)], dtype=float)
        self.m_rot = quat_from_matrix(np.array(frames[6][:3, :3], dtype=float))
        fixed = []
        for i in range(6):
            f = _tz_ld(-shifts[i]) @ _dh_ld(theta[i], d[i], a[i], alpha[i]) @ _tz_ld(shifts[i + 1])
            fixed.append(np.array(f, dtype=float))
        self.fixed = np.array(fixed)  # (6, 4, 4)


@dataclass(frozen=True, eq=False)
class CalibratedRobot:
    """A nominal model plus its full calibrated DH table (immutable).

    Attributes
    ----------
    robot : Robot
        The nominal model (joint limits, speeds, the closed-form IK seeds).
    theta, a, d, alpha : tuple of 6 float
        The full calibrated DH values (rad, m, m, rad), as KinematicsInfo
        carries them: ``A_i = Rz(q_i + θ_i)·Tz(d_i)·Tx(a_i)·Rx(α_i)``.
    checksums : tuple of 6 int or None
        KinematicsInfo's joint checksums (uint32), when known.
    status : int or None
        KinematicsInfo's calibration_status (calibration.conf: 0
        notInitialized, 1 notLinearised, 2 Linearised), when known.

    Examples
    --------
    >>> cal = nominal_calibration("UR3")
    >>> cal.is_nominal, cal.identity
    (True, 'nominal:UR3')
    >>> c2 = calibrated_robot("UR3", theta=[0] * 6, a=cal.a, d=cal.d, alpha=cal.alpha, checksums=[1, 2, 3, 4, 5, 0xFFFFFFFF])
    >>> c2.identity
    'checksums:00000001-00000002-00000003-00000004-00000005-ffffffff'
    """

    robot: Robot
    theta: tuple
    a: tuple
    d: tuple
    alpha: tuple
    checksums: tuple | None = None
    status: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "robot", get_robot(self.robot))
        for attr in ("theta", "a", "d", "alpha"):
            value = tuple(float(v) for v in np.asarray(getattr(self, attr), dtype=float).reshape(-1))
            if len(value) != 6 or not all(math.isfinite(v) for v in value):
                raise UsageError(f"calibration {attr}: expected 6 finite numbers, got {getattr(self, attr)!r}")
            object.__setattr__(self, attr, value)
        if self.checksums is not None:
            cs = tuple(int(v) & 0xFFFFFFFF for v in self.checksums)
            if len(cs) != 6:
                raise UsageError(f"calibration checksums: expected 6, got {len(cs)}")
            object.__setattr__(self, "checksums", cs)
        object.__setattr__(self, "_chain", None if self.is_nominal else _Chain(self.theta, self.a, self.d, self.alpha))

    @property
    def name(self):
        return self.robot.name

    @property
    def joint_limits(self):
        return self.robot.joint_limits

    @property
    def is_nominal(self):
        """True when the table is exactly the nominal one (θ all zero): the nominal code is used."""
        r = self.robot
        return self.theta == (0.0,) * 6 and self.a == r.a and self.d == r.d and self.alpha == r.alpha

    @property
    def identity(self):
        """``"checksums:…"`` (the six checksums), else ``"nominal:MODEL"``, else ``"sha256:"`` + 16 hex of the values."""
        if self.checksums is not None:
            return "checksums:" + "-".join(f"{c:08x}" for c in self.checksums)
        if self.is_nominal:
            return f"nominal:{self.robot.name}"
        text = ";".join(",".join(repr(v) for v in getattr(self, k)) for k in ("theta", "a", "d", "alpha"))
        return "sha256:" + hashlib.sha256(text.encode()).hexdigest()[:16]

    def delta(self):
        """The calibration as deltas from the nominal table: dict of ``theta, a, d, alpha`` → ndarray (6,)."""
        r = self.robot
        return {"theta": np.array(self.theta), "a": np.array(self.a) - r.a, "d": np.array(self.d) - r.d,
                "alpha": np.array(self.alpha) - r.alpha}

    def __eq__(self, other):
        if not isinstance(other, CalibratedRobot):
            return NotImplemented
        return (self.robot, self.theta, self.a, self.d, self.alpha, self.checksums) == (
            other.robot, other.theta, other.a, other.d, other.alpha, other.checksums)

    def __hash__(self):
        return hash((self.robot, self.theta, self.a, self.d, self.alpha, self.checksums))

    def __repr__(self):
        return f"CalibratedRobot({self.robot.name!r}, {self.identity!r})"


def calibrated_robot(robot, theta, a, d, alpha, checksums=None, status=None):
    """A :class:`CalibratedRobot` from KinematicsInfo's full DH values (6 each), optional checksums and status."""
    return CalibratedRobot(get_robot(robot), theta, a, d, alpha, None if checksums is None else tuple(checksums),
                           None if status is None else int(status))


def nominal_calibration(robot="UR3"):
    """The nominal table of a model as a :class:`CalibratedRobot` (what the mock reports by default)."""
    r = get_robot(robot)
    return CalibratedRobot(r, (0.0,) * 6, r.a, r.d, r.alpha)


def _as_model(model):
    if isinstance(model, CalibratedRobot):
        return model
    if isinstance(model, (str, Robot)) or model is None:
        return nominal_calibration(model)
    raise UsageError(f"expected a CalibratedRobot or a model name, got {type(model).__name__}")


def _small_rotation(v):
    """Rotation matrix of a rotation vector (Rodrigues), float64."""
    ang = float(np.linalg.norm(v))
    if ang == 0.0:
        return np.eye(3)
    k = np.asarray(v) / ang
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K


#: Axes 2–4 (along ±y at the zero pose, the arm along x) tilt about base z (towards the arm, which
#: changes the DH ``a`` along the common normal) this much less than about x: with isotropic tilts
#: the DH a2, a3 would differ from nominal by up to half their length, unlike real calibrations
#: (``a`` within millimetres, θ offsets of tens to hundreds of mrad, d of metres to hundreds).
_IN_PLANE_TILT = 0.1


def perturbed_calibration(robot="UR3", seed=0, position_error=5e-4, angle_error=5e-4, checksums=None):
    """A realistic calibration: physical joint-axis errors turned into the full DH table.

    The zero-pose joint axes 2–6 of the nominal model (lines in the base
    frame; axis 1 *is* the base z axis by definition of the base frame) are
    tilted by random rotations of up to ``angle_error`` rad and shifted by
    up to ``position_error`` m; joint zero offsets of up to ``angle_error``
    are added to θ, and the flange gets its own small ``a6, α6, d6`` errors.
    Axes 2–4 tilt mostly about the arm's direction (the component towards
    the arm is 10× smaller, :data:`_IN_PLANE_TILT`, and axes 3, 4 tilt by at
    least 0.3 × ``angle_error`` against the previous one), so ``a2, a3`` stay
    within millimetres to a few centimetres of nominal and θ offsets within
    a few tenths of a radian; real tables (``calibration.md`` §2.3) have ``a``
    within a mm with θ offsets up to ~0.9 rad, which this generator does
    not reproduce (the real sets are used as they are in the tests).
    The lines are then written in DH form (common normals): for the nearly
    parallel axes 2–4 the common normal lies far along the axes, so
    ``d2, d3, d4`` become large and compensating, with θ offsets of up to
    ~1 rad, as on real robots (``calibration.md`` §2.3).

    Parameters
    ----------
    robot : str or Robot
    seed : int
        Seed of the random errors (the same seed gives the same table).
    position_error, angle_error : float
        Scale of the errors (m, rad); each component uniform in ``±scale``.
    checksums : 6 ints, optional

    Returns
    -------
    CalibratedRobot

    Examples
    --------
    >>> cal = perturbed_calibration("UR10", seed=3)
    >>> bool(np.abs(cal.d[1:4]).max() > 0.5), bool(abs(sum(cal.d[1:4])) < 0.5)
    (True, True)
    >>> bool(abs(cal.a[1] - get_robot("UR10").a2) < 0.01)
    True
    """
    r = get_robot(robot)
    rng = np.random.default_rng(seed)
    # nominal zero-pose frames (float64 is fine: these only define the random robot)
    frames = [np.eye(4)]
    for i in range(6):
        frames.append(frames[-1] @ np.array(_dh_ld(0.0, r.d[i], r.a[i], r.alpha[i]), dtype=float))
    lines = [(np.zeros(3), np.array([0.0, 0.0, 1.0]))]
    prev_x = 0.0
    for i in range(1, 6):
        o, z = frames[i][:3, 3], frames[i][:3, 2]
        tilt = rng.uniform(-angle_error, angle_error, 3)
        if i in (1, 2, 3):
            tilt[2] *= _IN_PLANE_TILT  # axes 2-4: the tilt that would change a by centimetres is smaller
            if i > 1:  # and each tilts against the previous one by at least 0.3 × angle_error about x
                tilt[0] = prev_x + rng.choice((-1.0, 1.0)) * rng.uniform(0.3, 1.0) * angle_error
            prev_x = tilt[0]
        rot = _small_rotation(tilt)
        lines.append((o + rng.uniform(-position_error, position_error, 3), rot @ z))
    theta, a, d, alpha = [], [], [], []
    frame = np.eye(4)
    for i in range(5):
        O, x_prev, z = frame[:3, 3], frame[:3, 0], frame[:3, 2]
        P, w = lines[i + 1]
        w = w / np.linalg.norm(w)
        n = np.cross(z, w)
        x = n / np.linalg.norm(n)
        x_nom = frames[i + 1][:3, 0]
        if np.dot(x, x_nom) < 0:
            x = -x
        # feet of the common normal: O + s z and P + t w with (O + s z) − (P + t w) ∥ x
        A = np.array([[np.dot(z, z), -np.dot(z, w)], [np.dot(z, w), -np.dot(w, w)]])
        b = np.array([np.dot(P - O, z), np.dot(P - O, w)])
        s, t = np.linalg.solve(A, b)
        foot = P + t * w
        d.append(float(s))
        a.append(float(np.dot(foot - (O + s * z), x)))
        theta.append(float(math.atan2(np.dot(np.cross(x_prev, x), z), np.dot(x_prev, x))))
        alpha.append(float(math.atan2(np.dot(np.cross(z, w), x), np.dot(z, w))))
        y = np.cross(w, x)
        frame = np.eye(4)
        frame[:3, 0], frame[:3, 1], frame[:3, 2], frame[:3, 3] = x, y, w, foot
    # the flange: nominal d6 plus small errors, small a6 / α6
    theta.append(0.0)
    d.append(r.d6 + float(rng.uniform(-position_error, position_error)))
    a.append(float(rng.uniform(-position_error, position_error)))
    alpha.append(float(rng.uniform(-angle_error, angle_error)))
    offsets = rng.uniform(-angle_error, angle_error, 6)
    theta = [t + o for t, o in zip(theta, offsets)]
    return CalibratedRobot(r, theta, a, d, alpha, None if checksums is None else tuple(checksums))


# ---------------------------------------------------------------------------
# forward kinematics
# ---------------------------------------------------------------------------

def _rotate_cols(rw, rx, ry, rz, vx, vy, vz):
    """Vectors rotated by quaternions, column form: ``v + 2w(u×v) + 2u×(u×v)``."""
    cx = ry * vz - rz * vy
    cy = rz * vx - rx * vz
    cz = rx * vy - ry * vx
    cx2 = ry * cz - rz * cy
    cy2 = rz * cx - rx * cz
    cz2 = rx * cy - ry * cx
    return (vx + 2.0 * (rw * cx + cx2), vy + 2.0 * (rw * cy + cy2), vz + 2.0 * (rw * cz + cz2))


def _poe(q, chain, jacobian=False):
    """Product of exponentials on joints ``q (n, 6)``, column form.

    Returns ``(r, t)`` with ``r`` the 4 rotation columns, ``t`` the 3 translation
    columns of the flange, and with ``jacobian`` also the joint axes
    ``(6, 3, n)`` and the anchor points ``(6, 3, n)`` in the current pose.
    """
    n = q.shape[0]
    om, ln = chain.omega, chain.link
    half = 0.5 * q
    c = np.cos(half)
    s = np.sin(half)
    axes = np.empty((6, 3, n)) if jacobian else None
    pts = np.empty((6, 3, n)) if jacobian else None
    # joint 1 from the identity
    c0, s0 = c[:, 0], s[:, 0]
    rw, rx, ry, rz = c0, s0 * om[0, 0], s0 * om[0, 1], s0 * om[0, 2]
    if jacobian:
        axes[0] = om[0][:, None]
        pts[0] = 0.0
    tx, ty, tz = _rotate_cols(rw, rx, ry, rz, ln[0, 0], ln[0, 1], ln[0, 2])
    for i in range(1, 6):
        wx, wy, wz = om[i]
        if jacobian:
            axes[i] = _rotate_cols(rw, rx, ry, rz, wx, wy, wz)
            pts[i, 0], pts[i, 1], pts[i, 2] = tx, ty, tz
        ci, si = c[:, i], s[:, i]
        bx, by, bz = si * wx, si * wy, si * wz
        rw, rx, ry, rz = (rw * ci - rx * bx - ry * by - rz * bz,
                          rw * bx + rx * ci + ry * bz - rz * by,
                          rw * by - rx * bz + ry * ci + rz * bx,
                          rw * bz + rx * by - ry * bx + rz * ci)
        lx, ly, lz = ln[i]
        if lx or ly or lz:
            ux, uy, uz = _rotate_cols(rw, rx, ry, rz, lx, ly, lz)
            tx, ty, tz = tx + ux, ty + uy, tz + uz
    mw, mx, my, mz = chain.m_rot
    r = (rw * mw - rx * mx - ry * my - rz * mz,
         rw * mx + rx * mw + ry * mz - rz * my,
         rw * my - rx * mz + ry * mw + rz * mx,
         rw * mz + rx * my - ry * mx + rz * mw)
    return r, (tx, ty, tz), axes, pts


def _dq_cols(r, t):
    """(n, 8) dual quaternions from rotation and translation columns, ``d = ½ (0, t) ⊗ r``."""
    rw, rx, ry, rz = r
    tx, ty, tz = t
    out = np.empty((np.shape(rw)[0], 8))
    out[:, 0], out[:, 1], out[:, 2], out[:, 3] = rw, rx, ry, rz
    out[:, 4] = -0.5 * (tx * rx + ty * ry + tz * rz)
    out[:, 5] = 0.5 * (tx * rw + ty * rz - tz * ry)
    out[:, 6] = 0.5 * (-tx * rz + ty * rw + tz * rx)
    out[:, 7] = 0.5 * (tx * ry - ty * rx + tz * rw)
    return out


def _fk_dh(q, chain):
    """Method "dh": ``Π Rz(q_i)·F'_i`` as 4×4 matrices, each → dual quaternion (Shepperd), multiplied. q (n, 6)."""
    n = q.shape[0]
    out = None
    for i in range(6):
        ct, st = np.cos(q[:, i]), np.sin(q[:, i])
        rz = np.zeros((n, 4, 4))
        rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1] = ct, -st, st, ct
        rz[:, 2, 2] = rz[:, 3, 3] = 1.0
        m = rz @ chain.fixed[i]
        dq = dq_from_rotation_translation(quat_from_matrix(m[:, :3, :3]), m[:, :3, 3])
        out = dq if out is None else dq_multiply(out, dq)
    return out


def _joint_array(q):
    arr = np.asarray(q, dtype=float)
    if arr.shape[-1:] != (6,) or not np.all(np.isfinite(arr)):
        raise UsageError(f"joints: expected finite joint angles (rad) of shape (..., 6), got shape {arr.shape}")
    return arr


def fk_batch_calibrated(q, model, method="aa", tcp=None):
    """Forward kinematics of many joint vectors on a calibrated model.

    Parameters
    ----------
    q : array_like (N, 6)
        Joint angles, rad (any leading shape ``(..., 6)``).
    model : CalibratedRobot, Robot or model name
    method : {"aa", "dh"}
        ``"aa"``: product of exponentials of the re-anchored axes; ``"dh"``:
        product of the re-anchored DH-style 4×4 matrices as dual quaternions.
    tcp : optional TCP offset (as in :func:`ur3dq.kinematics.forward_kinematics`).

    Returns
    -------
    ndarray (N, 8)

    Examples
    --------
    A UR10 with one of the real delta sets of ``calibration.md`` (d2…d4 of
    metres): the two methods agree to ~1e-15.

    >>> r = get_robot("UR10")
    >>> cal = calibrated_robot(r, theta=[0, -0.017, -0.037, 0.054, 0, 0], a=r.a,
    ...                        d=np.add(r.d, [0, 1.44, 0.85, -2.30, 0, 0]), alpha=np.add(r.alpha, [0, -0.0073, -0.0135, 0, 0, 0]))
    >>> q = [[0.5, -1.2, 1.1, -0.7, 0.9, 0.3]]
    >>> bool(np.abs(fk_batch_calibrated(q, cal) - fk_batch_calibrated(q, cal, method="dh")).max() < 1e-14)
    True
    """
    m = _as_model(model)
    arr = _joint_array(q)
    lead = arr.shape[:-1]
    flat = arr.reshape(-1, 6)
    if m._chain is None:
        if method == "aa":
            out = nk.fk_batch(flat, m.robot)
        elif method == "dh":
            out = np.array([nk.forward_kinematics(x, m.robot, method="dh").coefficients for x in flat]).reshape(-1, 8)
        else:
            raise UsageError(f"unknown forward-kinematics method {method!r}; known methods: aa, dh")
    elif method == "aa":
        r, t, _, _ = _poe(flat, m._chain)
        out = _dq_cols(r, t)
    elif method == "dh":
        out = _fk_dh(flat, m._chain)
    else:
        raise UsageError(f"unknown forward-kinematics method {method!r}; known methods: aa, dh")
    off = nk._tcp_dq(tcp)
    if off is not None:
        out = dq_multiply(out, off)
    return out.reshape(lead + (8,))


def forward_kinematics_calibrated(q, model, method="aa", tcp=None):
    """The flange (or TCP) pose of joints ``q (6,)`` on a calibrated model, as a DualQuaternion.

    >>> pose = forward_kinematics_calibrated([0, -np.pi / 2, 0, -np.pi / 2, 0, 0], nominal_calibration("UR3"))
    >>> np.round(pose.translation, 9) + 0.0
    array([ 0.     , -0.19425,  0.69415])
    """
    m = _as_model(model)
    qa = _joint_array(q)
    if qa.shape != (6,):
        raise UsageError(f"joints: expected 6 joint angles (rad), got shape {qa.shape}; use fk_batch_calibrated for many")
    if m._chain is None:
        return nk.forward_kinematics(qa, m.robot, method=method, tcp=tcp)
    return DualQuaternion._from_array(fk_batch_calibrated(qa[None, :], m, method, tcp)[0])


# ---------------------------------------------------------------------------
# inverse kinematics
# ---------------------------------------------------------------------------

def _target_cols(c):
    """Rotation columns (sign w ≥ 0 not needed) and translation columns of normalised poses (n, 8)."""
    r = c[:, :4]
    nrm = np.linalg.norm(r, axis=1)
    r = r / nrm[:, None]
    dd = c[:, 4:] / nrm[:, None]
    rw, rx, ry, rz = r.T
    dw, dx, dy, dz = dd.T
    # t = 2 d ⊗ r*
    tx = 2.0 * (-dw * rx + dx * rw - dy * rz + dz * ry)
    ty = 2.0 * (-dw * ry + dx * rz + dy * rw - dz * rx)
    tz = 2.0 * (-dw * rz - dx * ry + dy * rx + dz * rw)
    return (rw, rx, ry, rz), (tx, ty, tz)


def _error(rt, tt, r, t):
    """6-vector pose error (n, 6) — position, rotation vector of ``r_t ⊗ r*`` — and its size max(m, rad)."""
    aw, ax, ay, az = rt
    bw, bx, by, bz = r
    # e = r_t ⊗ conj(r)
    ew = aw * bw + ax * bx + ay * by + az * bz
    ex = -aw * bx + ax * bw - ay * bz + az * by
    ey = -aw * by + ax * bz + ay * bw - az * bx
    ez = -aw * bz - ax * by + ay * bx + az * bw
    sgn = np.where(ew < 0.0, -1.0, 1.0)
    vn = np.sqrt(ex * ex + ey * ey + ez * ez)
    ang = 2.0 * np.arctan2(vn, np.abs(ew))
    scale = np.where(vn > 1e-300, ang / np.where(vn > 1e-300, vn, 1.0), 2.0) * sgn
    # stored as (6, n) and returned transposed: each component e[:, k] is a contiguous column
    et = np.empty((6, aw.shape[0]))
    et[0] = tt[0] - t[0]
    et[1] = tt[1] - t[1]
    et[2] = tt[2] - t[2]
    et[3] = scale * ex
    et[4] = scale * ey
    et[5] = scale * ez
    size = np.maximum(np.sqrt(et[0] * et[0] + et[1] * et[1] + et[2] * et[2]), ang)
    return et.T, size


def _jacobian(t, axes, pts):
    """Spatial Jacobian (n, 6, 6): rows position then rotation, columns joints."""
    n = axes.shape[2]
    J = np.empty((n, 6, 6))
    for i in range(6):
        wx, wy, wz = axes[i]
        px, py, pz = t[0] - pts[i, 0], t[1] - pts[i, 1], t[2] - pts[i, 2]
        J[:, 0, i] = wy * pz - wz * py
        J[:, 1, i] = wz * px - wx * pz
        J[:, 2, i] = wx * py - wy * px
        J[:, 3, i] = wx
        J[:, 4, i] = wy
        J[:, 5, i] = wz
    return J


def _cholesky_solve(A, b):
    """Solve ``A x = b`` for symmetric positive definite ``A (n, 6, 6)``, vectorised over rows (Cholesky).

    A row whose ``A`` is not positive definite gets NaN (the caller rejects such steps).
    See :func:`_cholesky_cols` (this is its (n, 6, 6) wrapper).
    """
    a = [[A[:, i, j] for j in range(6)] for i in range(6)]
    return np.stack(_cholesky_cols(a, [b[:, i] for i in range(6)]), axis=1)


def _cholesky_cols(a, b):
    """Column-form Cholesky solve: ``a[i][j]`` (i ≥ j, the lower triangle) and ``b[i]`` are (n,) arrays.

    Written entry by entry with numpy so that all n systems advance together
    (LAPACK's stacked solve handles them one by one, ~1 µs each).  Returns
    the list of the 6 solution columns; NaN where not positive definite.
    """
    L = [[None] * 6 for _ in range(6)]
    inv = [None] * 6
    with np.errstate(invalid="ignore", divide="ignore"):
        for j in range(6):
            s = a[j][j]
            for k in range(j):
                s = s - L[j][k] * L[j][k]
            d = np.sqrt(s)
            inv[j] = 1.0 / d
            for i in range(j + 1, 6):
                t = a[i][j]
                for k in range(j):
                    t = t - L[i][k] * L[j][k]
                L[i][j] = t * inv[j]
        y = [None] * 6
        for i in range(6):
            t = b[i]
            for k in range(i):
                t = t - L[i][k] * y[k]
            y[i] = t * inv[i]
        x = [None] * 6
        for i in range(5, -1, -1):
            t = y[i]
            for k in range(i + 1, 6):
                t = t - L[k][i] * x[k]
            x[i] = t * inv[i]
    return x


def _newton_fast(q0, rt, tt, chain, steps):
    """The fast path: ``steps`` undamped Gauss–Newton steps on every row, then the error once.

    Struct-of-arrays throughout: the joints are held as (6, n) (each ``q_i``
    a contiguous column), the Jacobian as its columns ``(v_i, ω_i)`` with
    ``v_i = ω_i × (t − p_i)``, and the step solves the normal equations
    ``JᵀJ Δ = Jᵀe`` by :func:`_cholesky_cols` (no per-row Python, no fancy
    indexing, no per-matrix LAPACK call).  No step is checked: the caller
    keeps a row only if the final error is at :data:`STOP` and its branch is
    the seed's; a step that diverges or meets a singular ``JᵀJ`` (NaN) just
    sends its row to the robust path.  Returns ``q (n, 6)`` and the error size.
    """
    qt = np.array(q0.T, dtype=float, order="C")  # (6, n)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(steps):
            r, t, axes, pts = _poe(qt.T, chain, jacobian=True)
            e, _ = _error(rt, tt, r, t)
            if qt.shape[1] < _COLUMN_ROWS:
                # few rows (one pose): numpy's per-call overhead dominates, the stacked form needs fewer calls
                try:
                    qt += _solve_steps(_jacobian(t, axes, pts), e, np.zeros(qt.shape[1])).T
                except np.linalg.LinAlgError:  # non-finite rows (lstsq refuses them): the robust path takes over
                    qt[:] = np.nan
                continue
            ep = (e[:, 0], e[:, 1], e[:, 2])
            er = (e[:, 3], e[:, 4], e[:, 5])
            v, w = [], []
            for i in range(6):
                wx, wy, wz = axes[i]
                px, py, pz = t[0] - pts[i, 0], t[1] - pts[i, 1], t[2] - pts[i, 2]
                v.append((wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px))
                w.append((wx, wy, wz))
            a = [[None] * 6 for _ in range(6)]
            for i in range(6):
                vi, wi = v[i], w[i]
                for j in range(i + 1):
                    vj, wj = v[j], w[j]
                    a[i][j] = (vi[0] * vj[0] + vi[1] * vj[1] + vi[2] * vj[2]
                               + wi[0] * wj[0] + wi[1] * wj[1] + wi[2] * wj[2])
            b = [v[i][0] * ep[0] + v[i][1] * ep[1] + v[i][2] * ep[2]
                 + w[i][0] * er[0] + w[i][1] * er[1] + w[i][2] * er[2] for i in range(6)]
            x = _cholesky_cols(a, b)
            for i in range(6):
                qt[i] += x[i]
        r, t, _, _ = _poe(qt.T, chain)
        _, size = _error(rt, tt, r, t)
    size = np.where(np.isfinite(size), size, np.inf)
    return qt.T, size


def _solve_steps(J, e, lam):
    """``(JᵀJ + μI) Δ = Jᵀe`` for every row (μ = 0: Gauss–Newton)."""
    Jt = np.swapaxes(J, 1, 2)
    A = Jt @ J
    idx = np.arange(6)
    A[:, idx, idx] += lam[:, None]
    b = np.einsum("nij,nj->ni", Jt, e)
    try:
        return np.linalg.solve(A, b[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:
        return np.array([np.linalg.lstsq(Ai, bi, rcond=None)[0] for Ai, bi in zip(A, b)])


def _refine(q0, rt, tt, chain):
    """Damped Gauss–Newton from seeds ``q0 (n, 6)`` towards targets (columns). Returns q, error size."""
    q = q0.copy()
    n = q.shape[0]
    r, t, axes, pts = _poe(q, chain, jacobian=True)
    e, size = _error(rt, tt, r, t)
    lam = np.zeros(n)
    active = np.nonzero(size > STOP)[0]
    J = _jacobian(t, axes, pts)
    snapshot = size.copy()
    for it in range(MAX_ITERATIONS):
        if it and it % _STALL_EVERY == 0:
            # a row whose error did not drop by a tenth in the last _STALL_EVERY iterations has stalled in
            # a local minimum (an unreachable branch); rows near a singularity still converge linearly
            active = active[size[active] <= _STALL_RATIO * snapshot[active]]
            snapshot = size.copy()
        if active.size == 0:
            break
        step = _solve_steps(J[active], e[active], lam[active])
        qn = q[active] + step
        rn, tn, axn, ptn = _poe(qn, chain, jacobian=True)
        sub = tuple(x[active] for x in rt), tuple(x[active] for x in tt)
        en, sn = _error(sub[0], sub[1], rn, tn)
        better = sn < size[active]
        acc = active[better]
        q[acc] = qn[better]
        e[acc] = en[better]
        size[acc] = sn[better]
        J[acc] = _jacobian(tuple(x[better] for x in tn), axn[:, :, better], ptn[:, :, better])
        lam[acc] = np.where(lam[acc] > 1e-12, lam[acc] * _MU_DOWN, 0.0)
        rej = active[~better]
        lam[rej] = np.maximum(lam[rej] * _MU_UP, _MU_FIRST)
        keep = (size[active] > STOP) & (lam[active] < 1e3)
        active = active[keep]
    return q, size


def _polish(q0, rt, tt, chain, steps):
    """Undamped Gauss–Newton steps that may raise the error on the way; the best iterate is kept.

    At a pose near a fold (the calibrated shoulder or elbow singularity lies within µrad of the
    solution) the first full step often raises the error before the next ones converge; the
    damped, monotone :func:`_refine` rejects it and crawls (measured: 1.2e-9 → 7.9e-9 → 1.2e-9
    → 5.9e-11 → 1.7e-13 → 4e-16).  Returns the best ``q (n, 6)`` and its error size.
    """
    q = q0.copy()
    r, t, axes, pts = _poe(q, chain, jacobian=True)
    e, size = _error(rt, tt, r, t)
    best_q, best = q.copy(), size.copy()
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(steps):
            J = _jacobian(t, axes, pts)
            ok = np.all(np.isfinite(J), axis=(1, 2)) & np.all(np.isfinite(e), axis=1)
            step = np.zeros_like(q)
            # the least-squares step by the pseudo-inverse (stacked SVD): exact on rank-deficient rows
            step[ok] = np.einsum("nij,nj->ni", np.linalg.pinv(J[ok]), e[ok])
            q = q + step
            r, t, axes, pts = _poe(q, chain, jacobian=True)
            e, size = _error(rt, tt, r, t)
            size = np.where(np.isfinite(size), size, np.inf)
            better = size < best
            best_q[better], best[better] = q[better], size[better]
            if np.all(best <= STOP):
                break
    return best_q, best


def _held_lm(q0, rt, tt, chain, held, iterations):
    """Levenberg–Marquardt on five joints, joint ``held (n,)`` of each row kept at its value.

    Returns ``q (n, 6)``, the error (n, 6) and its size, and the left null vector ``u (n, 6)`` of
    the five-column Jacobian: at the least-squares point the error is ``s·u``, and ``s = u·e``,
    a signed function of the held joint, is zero exactly where the pose is reached.
    """
    n = q0.shape[0]
    rows = np.arange(n)
    q = q0.copy()
    r, t, axes, pts = _poe(q, chain, jacobian=True)
    e, size = _error(rt, tt, r, t)
    J = _jacobian(t, axes, pts)
    lam = np.full(n, 1e-10)
    e2 = np.einsum("ni,ni->n", e, e)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(iterations):
            Jh = J.copy()
            Jh[rows, :, held] = 0.0
            Jt = np.swapaxes(Jh, 1, 2)
            A = Jt @ Jh
            A[rows, held, held] += 1.0
            A[:, np.arange(6), np.arange(6)] += lam[:, None]
            b = np.einsum("nij,nj->ni", Jt, e)
            try:
                step = np.linalg.solve(A, b[:, :, None])[:, :, 0]
            except np.linalg.LinAlgError:
                step = np.array([np.linalg.lstsq(Ai, bi, rcond=None)[0] for Ai, bi in zip(A, b)])
            qn = q + np.where(np.isfinite(step), step, 0.0)
            rn, tn, axn, ptn = _poe(qn, chain, jacobian=True)
            en, sn = _error(rt, tt, rn, tn)
            en2 = np.einsum("ni,ni->n", en, en)
            better = en2 <= e2
            q[better], e[better], size[better], e2[better] = qn[better], en[better], sn[better], en2[better]
            J[better] = _jacobian(tuple(x[better] for x in tn), axn[:, :, better], ptn[:, :, better])
            lam = np.where(better, np.maximum(lam * _MU_DOWN, 1e-12), lam * 10.0)
        Jh = J.copy()
        Jh[rows, :, held] = 0.0
        u = np.linalg.svd(Jh)[0][:, :, -1]
    return q, e, size, u


def _weak_joint(q, chain):
    """The joint a row's valley is traced along: θ6 near the wrist singularity (the parameter of the
    nominal singular family), else the joint with the largest share of the weakest right singular
    vector of the Jacobian at ``q (n, 6)``."""
    r, t, axes, pts = _poe(q, chain, jacobian=True)
    with np.errstate(invalid="ignore"):
        vmin = np.linalg.svd(_jacobian(t, axes, pts))[2][:, -1, :]
    held = np.argmax(np.where(np.isfinite(vmin), np.abs(vmin), 0.0), axis=1)
    return np.where(np.abs(np.sin(q[:, 4])) < _WRIST_NEAR, 5, held)


def _traced(q0, rt, tt, chain):
    """Exact solutions along the near-singular valley through stalled rows ``q0 (n, 6)``.

    Near a singularity the pose pins all joints but one combination (at the wrist: θ4 − θ6 and
    the 4R self-motion of the nominal family; at the shoulder: θ1 with the arm) only weakly,
    and the damped steps crawl along that valley or stop in a local minimum of the error.  Here
    the weak joint (:func:`_weak_joint`) is held and stepped by 2π / :data:`_TRACE_STEPS` in both
    directions over half a turn each, the other five joints solved at every step (well
    conditioned, warm-started from the previous step: the valley is followed); the signed
    residual ``s`` (:func:`_held_lm`, the null vector oriented continuously) changes sign across
    an exact solution, which is then bracketed on the held joint (Illinois regula falsi) and
    finished on all six joints; local minima of ``|s|`` (two roots closer than a step) are
    finished directly.  Returns candidate joints ``(m, 6)``, the row each came from ``(m,)``
    and their error sizes ``(m,)``.
    """
    n0 = q0.shape[0]
    held = np.tile(_weak_joint(q0, chain), 2)
    rt2, tt2 = tuple(np.tile(x, 2) for x in rt), tuple(np.tile(x, 2) for x in tt)
    q, e, size, u = _held_lm(np.tile(q0, (2, 1)), rt2, tt2, chain, held, 3 * _TRACE_INNER)
    n = 2 * n0
    rows = np.arange(n)
    h = np.repeat([TWO_PI / _TRACE_STEPS, -TWO_PI / _TRACE_STEPS], n0)
    qs, ss, zs = [q], [np.einsum("ni,ni->n", u, e)], [size]
    for _ in range(_TRACE_STEPS // 2):
        qn = q.copy()
        qn[rows, held] += h
        q, e, size, un = _held_lm(qn, rt2, tt2, chain, held, _TRACE_INNER)
        u = np.where((np.einsum("ni,ni->n", un, u) < 0.0)[:, None], -un, un)
        qs.append(q)
        ss.append(np.einsum("ni,ni->n", u, e))
        zs.append(size)
    qs, ss, zs = np.array(qs), np.array(ss), np.array(zs)  # (k, n, ...)
    near = zs < _TRACE_RESIDUAL
    # local minima of |s| inside the trace: finished directly
    a_s = np.abs(ss)
    km, im = np.nonzero((a_s[1:-1] <= a_s[:-2]) & (a_s[1:-1] <= a_s[2:]) & near[1:-1])
    cand = [qs[km + 1, im]]
    src = [im]
    # sign changes: bracketed on the held joint
    kk, ii = np.nonzero((np.sign(ss[:-1]) != np.sign(ss[1:])) & near[:-1] & near[1:])
    if kk.size:
        a, b, sa, sb = qs[kk, ii], qs[kk + 1, ii], ss[kk, ii], ss[kk + 1, ii]
        hj = held[ii]
        m = np.arange(kk.size)
        rti, tti = tuple(x[ii] for x in rt2), tuple(x[ii] for x in tt2)
        _, ea, _, ua = _held_lm(a, rti, tti, chain, hj, 0)
        ua = np.where((np.einsum("ni,ni->n", ua, ea) * sa < 0.0)[:, None], -ua, ua)
        side = np.zeros(kk.size, dtype=int)
        qm = a.copy()
        act = m
        with np.errstate(invalid="ignore", divide="ignore"):
            for _ in range(_TRACE_ROOT):
                A_, B_, SA, SB, H = a[act], b[act], sa[act], sb[act], hj[act]
                k = np.arange(act.size)
                ta, tb = A_[k, H], B_[k, H]
                tm = ta - SA * (tb - ta) / (SB - SA)
                inside = np.isfinite(tm) & ((tm - ta) * (tm - tb) <= 0.0)
                tm = np.where(inside, tm, 0.5 * (ta + tb))
                qa = np.where((np.abs(SA) <= np.abs(SB))[:, None], A_, B_)
                qa[k, H] = tm
                sub = (tuple(x[act] for x in rti), tuple(x[act] for x in tti))
                qa, em, zm, um = _held_lm(qa, sub[0], sub[1], chain, H, _TRACE_INNER)
                flip = np.einsum("ni,ni->n", um, ua[act]) < 0.0
                sm = np.where(flip, -1.0, 1.0) * np.einsum("ni,ni->n", um, em)
                left = np.sign(sm) == np.sign(SA)
                # Illinois: halve the value kept on the side that did not move twice in a row
                SB = np.where(left & (side[act] == 1), 0.5 * SB, SB)
                SA = np.where(~left & (side[act] == -1), 0.5 * SA, SA)
                side[act] = np.where(left, 1, -1)
                a[act], sa[act] = np.where(left[:, None], qa, A_), np.where(left, sm, SA)
                b[act], sb[act] = np.where(left[:, None], B_, qa), np.where(left, SB, sm)
                qm[act] = qa
                act = act[(zm > STOP) & (np.abs(tb - ta) > 1e-15)]
                if act.size == 0:
                    break
        cand.append(qm)
        src.append(ii)
    cq, ci = np.concatenate(cand), np.concatenate(src) % n0
    if ci.size == 0:
        return cq, ci, np.zeros(0)
    rtc, ttc = tuple(x[ci] for x in rt), tuple(x[ci] for x in tt)
    cq, cz = _polish(cq, rtc, ttc, chain, _POLISH_STEPS)
    return cq, ci, cz



def _finish(c, fp, fb, q, seed, chain, rob, sols, valid, res, trace="lost"):
    """Finish failed branches ``(fp, fb)`` of poses ``c`` from their stalled joints ``q (k, 6)``.

    Non-monotone Gauss–Newton steps (:func:`_polish`), then valley tracing (:func:`_traced`) of the
    branches still failing within :data:`_TRACE_RESIDUAL`: ``trace="lost"`` those of a pose without any
    solution yet, ``"all"`` every one, ``"none"`` none (polish only).  A result counts only on its own
    branch (the configuration of ``seed (k, 6)`` and the layout); ``sols, valid, res`` are updated in
    place.  Returns the number of traced branches.
    """
    if fp.size == 0 or MAX_ITERATIONS <= 0:
        return 0
    rt, tt = _target_cols(c[fp])
    qp, sp = _polish(q, rt, tt, chain, min(_POLISH_STEPS, MAX_ITERATIONS))
    qp = nk._wrap_array(qp)
    okp = (sp <= ACCURACY) & _branch_kept(seed, qp, rob) & _layout_ok(qp, fb)
    sols[fp[okp], fb[okp]] = qp[okp]
    valid[fp[okp], fb[okp]] = True
    res[fp, fb] = np.minimum(res[fp, fb], sp)
    # traced (a few hundred numpy calls): the branches of a pose that has no solution yet
    if trace == "none":
        return 0
    stalled = ~okp & ((trace == "all") | ~valid[fp].any(axis=1)) & (sp <= _TRACE_RESIDUAL)
    fp, fb, seed, start = fp[stalled], fb[stalled], seed[stalled], qp[stalled]
    if fp.size == 0:
        return 0
    cq, ci, cz = _traced(start, tuple(x[stalled] for x in rt), tuple(x[stalled] for x in tt), chain)
    cq = nk._wrap_array(cq)
    okc = (cz <= ACCURACY) & _branch_kept(seed[ci], cq, rob) & _layout_ok(cq, fb[ci])
    if ci.size:
        np.minimum.at(res, (fp[ci], fb[ci]), cz)
    # of several exact solutions on a branch, the one nearest to where the refinement stalled
    dist = np.abs((cq - start[ci] + PI) % TWO_PI - PI).max(axis=1)
    order = np.lexsort((dist, ci))
    order = order[okc[order]]
    first = order[np.unique(ci[order], return_index=True)[1]]
    sols[fp[ci[first]], fb[ci[first]]] = cq[first]
    valid[fp[ci[first]], fb[ci[first]]] = True
    _place_exact(fp[ci], cq, cz, rob, sols, valid, res)
    return int(fp.size)



def _place_exact(fp, q, size, rob, sols, valid, res):
    """Exact results ``q (k, 6)`` (error ``size``) of poses ``fp (k,)`` that have no solution yet, put in the
    column of their own configuration (the layout of :func:`ur3dq.kinematics.ik_batch`), in place.

    Such a result reached the pose on another configuration than its seed's (near a fold, or on a
    table far from nominal, the nominal seeds lead across): the pose is not unreachable."""
    sel = np.nonzero(~valid[fp].any(axis=1) & (size <= ACCURACY))[0]
    if sel.size:
        lab = _labels(q[sel], rob)
        col = 4 * (lab[:, 2] < 0) + 2 * (lab[:, 1] < 0) + (lab[:, 0] < 0)
        sols[fp[sel], col] = q[sel]
        valid[fp[sel], col] = True
        res[fp[sel], col] = size[sel]


def _last_resort(c, rows, chain, rob, reference, sols, valid, res, trace="all"):
    """Poses ``c[rows]`` without any solution: every branch seeded again from :data:`_LAST_RESORT`,
    refined (:func:`_refine`) and finished (:func:`_finish` with ``trace``); ``sols, valid, res``
    updated in place."""
    for kind, value in _LAST_RESORT:
        rows = rows[~valid[rows].any(axis=1)]
        if rows.size == 0:
            return
        ref = None if reference is None else np.broadcast_to(np.asarray(reference, float), (c.shape[0], 6))[rows]
        fs, fv = nk.ik_batch(_fallback_poses(c[rows], rob, kind, value), rob, reference=ref)
        lp, fb = np.nonzero(fv)
        if lp.size == 0:
            continue
        fp = rows[lp]
        seed = fs[lp, fb]
        rt, tt = _target_cols(c[fp])
        q, size = _refine(seed, rt, tt, chain)
        q = nk._wrap_array(q)
        ok = (size <= ACCURACY) & _branch_kept(seed, q, rob) & _layout_ok(q, fb)
        sols[fp[ok], fb[ok]] = q[ok]
        valid[fp[ok], fb[ok]] = True
        res[fp, fb] = np.minimum(res[fp, fb], size)
        _finish(c, fp[~ok], fb[~ok], q[~ok], seed[~ok], chain, rob, sols, valid, res, trace=trace)
        _place_exact(fp, q, size, rob, sols, valid, res)


def _labels(q, rob):
    """Configuration quantities (θ3, θ5 wrapped; v_x of the nominal arm), shape (n, 3)."""
    t2, t3, t4 = q[:, 1], q[:, 2], q[:, 3]
    vx = rob.a2 * np.cos(t2) + rob.a3 * np.cos(t2 + t3) + rob.d5 * np.sin(t2 + t3 + t4)
    return np.stack([nk._wrap_array(t3), nk._wrap_array(q[:, 4]), vx], axis=1)


def _branch_kept(seed, result, rob, first=0):
    """Whether ``result`` keeps the configuration labels of ``seed`` (from label ``first`` on: 1 leaves the
    elbow out), each of shape (n, 6)."""
    ls, lr = _labels(seed, rob), _labels(result, rob)
    band = np.array([BRANCH_BAND, BRANCH_BAND, BRANCH_BAND * rob.reach])
    same = (ls >= 0) == (lr >= 0)
    near = (np.abs(ls) <= band) | (np.abs(lr) <= band)
    # θ5 = ±π is the other wrist singularity
    near[:, 1] |= (PI - np.abs(ls[:, 1]) <= BRANCH_BAND) | (PI - np.abs(lr[:, 1]) <= BRANCH_BAND)
    return np.all((same | near)[:, first:], axis=1)


def _layout_ok(q, b):
    """The branch layout of :func:`ur3dq.kinematics.ik_batch` (column ``b = 4·i1 + 2·i5 + i3``, i5 = θ5 < 0,
    i3 = θ3 < 0), required of wrapped joints ``q (n, 6)`` away from the singularities (BRANCH_BAND)."""
    t3, t5 = q[:, 2], q[:, 4]
    i5, i3 = (b >> 1) & 1, b & 1
    ok5 = ((t5 < 0) == (i5 == 1)) | (np.abs(t5) <= BRANCH_BAND) | (PI - np.abs(t5) <= BRANCH_BAND)
    ok3 = ((t3 < 0) == (i3 == 1)) | (np.abs(t3) <= BRANCH_BAND)
    return ok5 & ok3


def _fold_mirror(q, rob):
    """Joints ``q (n, 6)`` mirrored through the nominal arm's shoulder–wrist line: the other elbow solution of
    the nominal planar arm (θ3 → −θ3, θ2 + 2φ, θ4 − 2φ + 2θ3 with φ = atan2(a3 sin θ3, a2 + a3 cos θ3),
    θ2 + θ3 + θ4 kept)."""
    out = q.copy()
    t3 = q[:, 2]
    phi = np.arctan2(rob.a3 * np.sin(t3), rob.a2 + rob.a3 * np.cos(t3))
    out[:, 1] = q[:, 1] + 2.0 * phi
    out[:, 2] = -t3
    out[:, 3] = q[:, 3] - 2.0 * phi + 2.0 * t3
    return out


def _solved(sols, valid):
    """valid, without the provisional results off their column's layout (N, 8)."""
    solved = valid.copy()
    vp, vb = np.nonzero(valid)
    solved[vp, vb] = _layout_ok(sols[vp, vb], vb)
    return solved


def _place_elbow(pi_, bi_, q, size, q0, rob, sols, valid, res):
    """The elbow-crossing stage of :func:`_ik_batch_numpy` (see its comment): rows ``(pi_, bi_)`` of the first
    refinement (results ``q``, errors ``size``, seeds ``q0``); ``sols, valid, res`` in place."""
    solved = _solved(sols, valid)
    other = bi_ ^ 1
    move = (~solved[pi_, bi_] & ~solved[pi_, other] & (size <= ACCURACY) & _branch_kept(q0, q, rob, first=1)
            & ~_layout_ok(q, bi_) & _layout_ok(q, other))
    a, b = pi_[move], other[move]
    sols[a, b], valid[a, b], res[a, b] = q[move], True, size[move]


def _refine_mirrored(c, m, rob, sols, valid, res):
    """The elbow-mirror stage of :func:`_ik_batch_numpy` (see its comment), on ``sols, valid, res`` in place."""
    solved = _solved(sols, valid)                       # (a provisional result off its layout is not)
    fp, fb = np.nonzero(~solved & solved[:, np.arange(8) ^ 1])
    if fp.size == 0:
        return
    src = sols[fp, fb ^ 1]
    rt, tt = _target_cols(c[fp])
    start = _fold_mirror(src, rob)
    q, size = _refine(start, rt, tt, m._chain)
    q = nk._wrap_array(q)
    exact = (size <= ACCURACY) & _branch_kept(start, q, rob) & (np.abs(nk._wrap_array(q - src)).max(axis=1) > 1e-9)
    here = exact & _layout_ok(q, fb)
    swap = exact & ~here & _layout_ok(q, fb ^ 1) & _layout_ok(src, fb)
    a, b = fp[here], fb[here]
    sols[a, b], valid[a, b], res[a, b] = q[here], True, size[here]
    a, b = fp[swap], fb[swap]
    sols[a, b], valid[a, b], res[a, b] = src[swap], True, res[a, b ^ 1]
    sols[a, b ^ 1], res[a, b ^ 1] = q[swap], size[swap]


def _pushed_poses(c, rob, delta):
    """Poses translated by ``delta`` (m) horizontally away from the base axis, along the nominal wrist point."""
    (rw, rx, ry, rz), (tx, ty, tz) = _target_cols(c)
    h = nk._H
    qw, qx, qy, qz = h * (rw + rx), h * (rx - rw), h * (ry - rz), h * (ry + rz)
    wx, wy, _ = _rotate_cols(qw, qx, qy, qz, 0.0, 1.0, 0.0)
    px, py = tx + rob.d6 * wx, ty + rob.d6 * wy
    rho = np.hypot(px, py)
    rho = np.where(rho > 0.0, rho, 1.0)
    return _dq_cols((rw, rx, ry, rz), (tx + delta * px / rho, ty + delta * py / rho, tz))


def _snapped_poses(c, rob, i1, iterations=None):
    """Poses rotated about the flange origin so that the nominal wrist is exactly singular on θ1 branch i1.

    Near the wrist singularity the nominal split of θ234 and θ6 follows the calibration's mrad tilt
    (error / sin θ5: up to a radian), which can put the nominal 3R arm out of reach; on the snapped
    pose the nominal solver sees θ5 = 0 and picks a reachable member of the singular family.  The
    flange axis z is turned onto the shoulder axis ``±(sin θ1, −cos θ1, 0)`` (θ1 from the wrist point,
    which moves with z: a few fixed-point iterations).
    """
    (rw, rx, ry, rz), (tx, ty, tz) = _target_cols(c)
    for _ in range(_SNAP_ITERATIONS if iterations is None else iterations):
        zx, zy, zz = _rotate_cols(rw, rx, ry, rz, 0.0, 0.0, 1.0)
        px, py = tx - rob.d6 * zx, ty - rob.d6 * zy
        rho = np.hypot(px, py)
        phi = np.arctan2(py, px)
        asn = np.arcsin(np.clip(rob.d4 / np.where(rho > 0, rho, 1.0), -1.0, 1.0))
        t1 = phi + asn if i1 == 0 else phi + PI - asn
        ax, ay = np.sin(t1), -np.cos(t1)
        sgn = np.where(ax * zx + ay * zy < 0.0, -1.0, 1.0)
        ax, ay = sgn * ax, sgn * ay
        # the shortest rotation taking z onto a = (ax, ay, 0): quaternion (1 + z·a, z × a), normalised
        w = 1.0 + zx * ax + zy * ay
        ux, uy, uz = -zz * ay, zz * ax, zx * ay - zy * ax
        n = np.sqrt(w * w + ux * ux + uy * uy + uz * uz)
        w, ux, uy, uz = w / n, ux / n, uy / n, uz / n
        rw, rx, ry, rz = (w * rw - ux * rx - uy * ry - uz * rz,
                          w * rx + ux * rw + uy * rz - uz * ry,
                          w * ry - ux * rz + uy * rw + uz * rx,
                          w * rz + ux * ry - uy * rx + uz * rw)
    return _dq_cols((rw, rx, ry, rz), (tx, ty, tz))


def _fallback_poses(c, rob, kind, value):
    if "+" in kind:
        for k, v in zip(kind.split("+"), value):
            c = _fallback_poses(c, rob, k, v)
        return c
    if kind == "snap":
        return _snapped_poses(c, rob, value)
    return _scaled_poses(c, rob, value) if kind == "scale" else _pushed_poses(c, rob, value)


def _scaled_poses(c, rob, s):
    """Poses with the translation scaled by ``s`` about the shoulder centre ``(0, 0, d1)``."""
    (rw, rx, ry, rz), (tx, ty, tz) = _target_cols(c)
    t = (s * tx, s * ty, rob.d1 + s * (tz - rob.d1))
    return _dq_cols((rw, rx, ry, rz), t)


def ik_batch_calibrated(poses, model, tcp=None, reference=None, residuals=False, stats=None):
    """Inverse kinematics of many poses on a calibrated model: all N × 8 branch refinements at once.

    Parameters
    ----------
    poses : array_like (N, 8)
        Flange poses (TCP poses with ``tcp``), dual-quaternion coefficients.
    model : CalibratedRobot, Robot or model name
    tcp : optional TCP offset.
    reference : array_like (6,) or (N, 6), optional
        Reference joints of the nominal seeds (θ6 at wrist singularities).
    residuals : bool
        Also return the residual of every branch.
    stats : dict, optional
        Filled with diagnostic counts: ``"rows"`` (seeded branches refined),
        ``"fast"`` (finished by the fast path: :data:`FAST_STEPS` undamped
        Gauss–Newton steps), ``"slow"`` (refined again from their seeds by
        the robust damped path).  With the compiled kernel also
        ``"kernel"`` (True), ``"verdict"`` (branches declared unreachable
        early), ``"verdict_exact"`` (of them, by the calibrated chain's exact
        elbow geometry), ``"lanes"`` (seeded branches whose Newton steps ran
        four at a time, :data:`ur3dq.calibrated_kernel.LANES`), ``"fallback"`` (branches seeded by a fallback in the
        kernel), ``"robust"`` (branches the kernel finished by its damped
        path), ``"handoff"`` (poses handed to the numpy path) and
        ``"handoff_reasons"`` (:data:`ur3dq.calibrated_kernel.HANDOFF_REASONS`); ``"rows"`` and ``"fast"`` then count the
        kernel's rows of the poses it decided plus the numpy path's.

    Returns
    -------
    solutions : ndarray (N, 8, 6)
        Branch layout of :func:`ur3dq.kinematics.ik_batch`, angles in
        ``[−π, π]``; NaN where not valid.
    valid : ndarray (N, 8) of bool
        FK reproduces the pose to :data:`ACCURACY` and the branch is the seed's.
    residual : ndarray (N, 8), only with ``residuals=True``
        ``max(position error m, rotation error rad)`` of the refined branch
        (``inf`` where no seed existed); meaningful also where not valid.

    Examples
    --------
    >>> cal = perturbed_calibration("UR5e", seed=1)
    >>> q = np.array([[0.5, -1.2, 1.1, -0.7, 0.9, 0.3]])
    >>> sols, valid = ik_batch_calibrated(fk_batch_calibrated(q, cal), cal)
    >>> int(valid.sum()), bool(np.abs(sols[valid] - q).max(axis=1).min() < 1e-9)
    (8, True)
    """
    m = _as_model(model)
    c = nk._flange_poses(poses, tcp)
    if m._chain is not None and _use_kernel():
        # the compiled kernel (ur3dq.calibrated_kernel); the poses it hands off take the numpy path below
        ref = None if reference is None else np.broadcast_to(np.asarray(reference, float), (c.shape[0], 6))

        def numpy_path(rows, sub_stats):
            return _ik_batch_numpy(c[rows], m, None if ref is None else ref[rows], True, sub_stats)

        return calibrated_kernel.ik_batch(c, _kernel_params(m), residuals, stats, numpy_path, ref)
    return _ik_batch_numpy(c, m, reference, residuals, stats)


_NOMINAL_CHAINS = {}


def _nominal_chain(robot):
    """The re-anchored chain of a model's nominal table (computed once per model)."""
    chain = _NOMINAL_CHAINS.get(robot.name)
    if chain is None:
        chain = _NOMINAL_CHAINS[robot.name] = _Chain((0.0,) * 6, robot.a, robot.d, robot.alpha)
    return chain


def _kernel_params(m):
    """The compiled kernel's parameters of model ``m``, with this module's current constants."""
    robust = (MAX_ITERATIONS, _MU_FIRST, _MU_UP, _MU_DOWN, _STALL_EVERY, _STALL_RATIO, _POLISH_RESIDUAL,
              _TRACE_RESIDUAL, _SNAP_ITERATIONS, _FAMILY_SAMPLES, _POLISH_STEPS, _TRACE_STEPS, _TRACE_INNER,
              _TRACE_ROOT, _WRIST_NEAR)
    return calibrated_kernel.params(m, _nominal_chain(m.robot),
                                    (STOP, ACCURACY, BRANCH_BAND, _FALLBACKS, robust, _LAST_RESORT))


def _use_kernel():
    """The compiled kernel is used when it is importable and enabled, and the refinement is on
    (FAST_STEPS and MAX_ITERATIONS above 0; with either at 0, as some tests set them, numpy decides)."""
    return calibrated_kernel.enabled() and min(FAST_STEPS, MAX_ITERATIONS) > 0


def _ik_batch_numpy(c, m, reference=None, residuals=False, stats=None):
    """:func:`ik_batch_calibrated` of flange poses ``c (N, 8)`` in numpy: the reference path, and the path of
    the poses the compiled kernel hands off (near special cases, branches it does not accept)."""
    rob = m.robot
    N = c.shape[0]
    seeds, sval = nk.ik_batch(c, rob, reference=reference)
    if m._chain is None:
        out = (seeds, sval)
        if residuals:
            res = np.full((N, 8), np.inf)
            if sval.any():
                f = nk.fk_batch(seeds[sval], rob)
                dp, da = nk.pose_error(f, np.repeat(c, 8, axis=0).reshape(N, 8, 8)[sval])
                res[sval] = np.maximum(dp, da)
            out = out + (res,)
        return out
    for kind, value in _FALLBACKS:
        missing = ~sval
        rows = np.nonzero(missing.any(axis=1))[0]
        if rows.size == 0:
            break
        ref = None if reference is None else np.broadcast_to(np.asarray(reference, float), (N, 6))[rows]
        fs, fv = nk.ik_batch(_fallback_poses(c[rows], rob, kind, value), rob, reference=ref)
        take = fv & missing[rows]
        sub_seeds = seeds[rows]
        sub_seeds[take] = fs[take]
        seeds[rows] = sub_seeds
        sub_val = sval[rows]
        sub_val[take] = True
        sval[rows] = sub_val
    pi_, bi_ = np.nonzero(sval)
    q0 = seeds[pi_, bi_]
    rt, tt = _target_cols(c[pi_])
    # fast path: a few undamped Gauss-Newton steps on all rows at once; a row is done when its error is
    # at STOP and its branch is the seed's.  Only the other rows (near singularities, branches the
    # calibrated model cannot reach) are refined again, from their seeds, by the robust damped path.
    steps = max(0, min(FAST_STEPS, MAX_ITERATIONS))
    if steps:
        q, size = _newton_fast(q0, rt, tt, m._chain, steps)
        q = nk._wrap_array(q)
        # (the layout check is the final one below: a row it would reject gets the robust path instead)
        slow = ~((size <= STOP) & _branch_kept(q0, q, rob) & _layout_ok(q, bi_))
    else:
        q, size = np.empty_like(q0), np.empty(q0.shape[0])
        slow = np.ones(q0.shape[0], dtype=bool)
    if slow.any():
        si = np.nonzero(slow)[0]
        qs, ss = _refine(q0[si], tuple(x[si] for x in rt), tuple(x[si] for x in tt), m._chain)
        q[si] = nk._wrap_array(qs)
        size[si] = ss
    if stats is not None:
        stats.update(rows=int(q0.shape[0]), slow=int(slow.sum()), fast=int(q0.shape[0] - slow.sum()))
    kept = _branch_kept(q0, q, rob)
    sols = np.full((N, 8, 6), np.nan)
    valid = np.zeros((N, 8), dtype=bool)
    res = np.full((N, 8), np.inf)
    ok = (size <= ACCURACY) & kept
    sols[pi_[ok], bi_[ok]] = q[ok]
    valid[pi_[ok], bi_[ok]] = True
    res[pi_, bi_] = size
    # Near the wrist singularity the calibrated error along the nominal singular family is small but not
    # zero, and damped steps crawl along it: restart failed branches from the best of _FAMILY_SAMPLES
    # members of the family (the nominal IK of the pose snapped to the exact singularity, θ6 taken
    # from references spread over the turn; the nominal solver fits θ2…θ4 to each).
    fp, fb = np.nonzero(~valid)
    if fp.size:
        (rw_, rx_, ry_, rz_), _ = _target_cols(c[fp])
        # nominal θ5 of the pose, from the flange axis against the shoulder axis of each θ1 branch
        snapped = np.empty((fp.size, 8))
        for i1 in (0, 1):
            sel = (fb >> 2) == i1
            if sel.any():
                snapped[sel] = _snapped_poses(c[fp[sel]], rob, i1)
        dev = np.abs(np.sum(snapped[:, :4] * c[fp, :4], axis=1))
        sel = np.arccos(np.clip(dev / np.linalg.norm(c[fp, :4], axis=1), -1.0, 1.0)) * 2.0 < BRANCH_BAND
        fp, fb, snapped = fp[sel], fb[sel], snapped[sel]
    if fp.size:
        k = _FAMILY_SAMPLES
        refs = np.zeros((fp.size * k, 6))
        refs[:, 5] = np.tile(np.arange(k) * (TWO_PI / k) - PI, fp.size)
        fs, fv = nk.ik_batch(np.repeat(snapped, k, axis=0), rob, reference=refs)
        cand = fs[np.arange(fp.size * k), np.repeat(fb, k)]
        have = fv[np.arange(fp.size * k), np.repeat(fb, k)]
        cand = np.where(have[:, None], cand, 0.0)
        rtc, ttc = _target_cols(np.repeat(c[fp], k, axis=0))
        r_, t_, _, _ = _poe(cand, m._chain)
        _, sz = _error(rtc, ttc, r_, t_)
        sz = np.where(have, sz, np.inf).reshape(-1, k)
        best = np.argmin(sz, axis=1)
        okb = np.isfinite(sz[np.arange(fp.size), best])
        fp, fb = fp[okb], fb[okb]
        start = cand.reshape(-1, k, 6)[np.arange(okb.size), best][okb]
    if fp.size:
        rt3, tt3 = _target_cols(c[fp])
        q3, size3 = _refine(start, rt3, tt3, m._chain)
        q3 = nk._wrap_array(q3)
        ok3 = (size3 <= ACCURACY) & _branch_kept(start, q3, rob)
        sols[fp[ok3], fb[ok3]] = q3[ok3]
        valid[fp[ok3], fb[ok3]] = True
        res[fp, fb] = np.minimum(res[fp, fb], size3)
    # Near the wrist singularity the nominal seeds of one wrist branch can lie in another basin (the
    # calibrated singularity is mrad away from θ5 = 0): seed a failed branch from the solved branch
    # with the other wrist sign, flipped (θ4 + π, −θ5, θ6 + π is the same pose on a spherical wrist).
    fp, fb = np.nonzero(~valid & valid[:, [2, 3, 0, 1, 6, 7, 4, 5]])
    if fp.size:
        src = sols[fp, fb ^ 2].copy()
        src[:, 3] += PI
        src[:, 4] = -src[:, 4]
        src[:, 5] += PI
        src = nk._wrap_array(src)
        rt2, tt2 = _target_cols(c[fp])
        q2, size2 = _refine(src, rt2, tt2, m._chain)
        q2 = nk._wrap_array(q2)
        # (these branches are not valid: any exact result on the branch's layout is taken; comparing it
        # with the residual of the rejected one decided ties at the 1e-16 rounding level)
        ok2 = (size2 <= ACCURACY) & _branch_kept(src, q2, rob) & _layout_ok(q2, fb)
        sols[fp[ok2], fb[ok2]] = q2[ok2]
        valid[fp[ok2], fb[ok2]] = True
        res[fp, fb] = np.minimum(res[fp, fb], size2)
    # What still fails near a singularity has stalled in the valley of the weakly determined joint
    # combination (or crawls towards a solution at a fold): polish branches that stalled close to a
    # solution (error at most _POLISH_RESIDUAL; an exact result of another configuration means the
    # branch is missing, not stalled) and every branch of a pose that has no solution yet (error at
    # most _TRACE_RESIDUAL).  A pose still without one gets the last-resort seeds (refined and
    # polished), and only a pose without a solution even then is traced along its valleys (tens of
    # milliseconds a pose): the stalled branches of the first refinement, then the last-resort ones.
    none_yet = ~valid.any(axis=1)[:, None]
    fp, fb = np.nonzero(~valid & (res <= _TRACE_RESIDUAL)
                        & (((res > ACCURACY) & (res <= _POLISH_RESIDUAL)) | none_yet))
    row_of = np.full((N, 8), -1)
    row_of[pi_, bi_] = np.arange(pi_.size)
    rows_f = row_of[fp, fb]
    keep = rows_f >= 0
    fp, fb, rows_f = fp[keep], fb[keep], rows_f[keep]
    _finish(c, fp, fb, q[rows_f], q0[rows_f], m._chain, rob, sols, valid, res, trace="none")
    # The two elbow solutions of a branch exist together.  A branch whose first refinement reached an
    # exact solution of its own arm and wrist but of the other elbow (the two seeds of a nearly stretched
    # or folded elbow can cross): that solution in the other elbow's column, when that column has none.
    _place_elbow(pi_, bi_, q, size, q0, rob, sols, valid, res)
    # A failed branch whose elbow partner is solved (near a stretched or folded elbow the seeds of both can
    # lead to one solution, or a column takes its partner's within BRANCH_BAND of θ3 = 0): the robust path
    # from the partner's solution mirrored through the arm's line (θ3 → −θ3, θ2 and θ4 turned to keep the
    # wrist).  A distinct exact result goes in the failed column, or, when it is on the partner's side of
    # θ3 = 0, in the partner's column, whose solution moves to the failed one.
    _refine_mirrored(c, m, rob, sols, valid, res)
    traced = 0
    lost = np.nonzero(~valid.any(axis=1))[0]
    if lost.size and MAX_ITERATIONS > 0:
        _last_resort(c, lost, m._chain, rob, reference, sols, valid, res, trace="none")
        lost = lost[~valid[lost].any(axis=1)]
        if lost.size:
            again = np.isin(fp, lost)
            traced = _finish(c, fp[again], fb[again], q[rows_f[again]], q0[rows_f[again]], m._chain, rob, sols,
                             valid, res, trace="lost")
            lost = lost[~valid[lost].any(axis=1)]
            if lost.size:
                _last_resort(c, lost, m._chain, rob, reference, sols, valid, res, trace="all")
    if stats is not None:
        stats["traced"] = traced
    # a pose still without a solution that a refinement reached exactly on another configuration
    _place_exact(pi_, q, size, rob, sols, valid, res)
    # Final check of every valid branch: the layout (signs of θ3 and θ5 away from their singularities)
    # and FK against the pose, as the tests measure it (a dual-quaternion FK and pose_error).
    vp, vb = np.nonzero(valid)
    if vp.size:
        got = sols[vp, vb]
        dp, da = nk.pose_error(fk_batch_calibrated(got, m), c[vp] / np.linalg.norm(c[vp, :4], axis=1)[:, None])
        err = np.maximum(dp, da)
        res[vp, vb] = err
        bad = ~(_layout_ok(got, vb) & (err <= ACCURACY))
        valid[vp[bad], vb[bad]] = False
        sols[vp[bad], vb[bad]] = np.nan
        # a pose left without a solution whose dropped result is exact (a branch off its layout, kept until
        # here as the seed of its wrist-flip partner): that result, in the column of its own configuration
        off = bad & (err <= ACCURACY)
        if off.any():
            _place_exact(vp[off], got[off], err[off], rob, sols, valid, res)
    if residuals:
        return sols, valid, res
    return sols, valid


def solve_calibrated(pose, model, reference=None, tcp=None):
    """All IK solutions of one pose on a calibrated model, or the reason there are none.

    Returns an :class:`ur3dq.kinematics.IKResult`: distinct solutions
    (sorted by distance to ``reference`` and 2π-shifted near it, as
    :func:`ur3dq.kinematics.solve` does), ``singular`` flags where
    ``|sin θ5| < 1e-6``, and the reason when there is none: the nominal
    model's reason when no branch could be seeded, else the smallest
    residual of the refinement.

    >>> cal = perturbed_calibration("UR3", seed=2)
    >>> q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
    >>> res = solve_calibrated(forward_kinematics_calibrated(q, cal), cal, reference=q)
    >>> len(res), bool(np.abs(res.solutions[0] - q).max() < 1e-9)
    (8, True)
    """
    m = _as_model(model)
    if isinstance(pose, DualQuaternion):
        c = pose.coefficients
    else:
        c = nk._pose_coefficients(pose)
    if m._chain is None:
        return nk.solve(c, m.robot, reference=reference, tcp=tcp)
    ref = None if reference is None else nk._joints(reference, "reference")
    # the compiled kernel straight on the one pose (None: it hands the pose to the numpy path)
    flange = c if tcp is None else nk._flange_coefficients(c, tcp)
    kernel = calibrated_kernel.solve_one(flange, _kernel_params(m), ref) if _use_kernel() else None
    if kernel is not None:
        sol, any_singular, best = kernel  # distinct solutions (within 1e-11 rad), branch order
        sol = sol if len(sol) else None
        finite = [best] if math.isfinite(best) else []
    else:
        sols, valid, res = ik_batch_calibrated(c[None, :], m, tcp=tcp, reference=ref, residuals=True)
        finite = res[0][np.isfinite(res[0])].tolist()
        rows, seen = [], set()
        for s in sols[0][valid[0]]:
            key = tuple(round(float(v), 11) for v in s)
            if key not in seen:
                seen.add(key)
                rows.append(s)
        sol = np.array(rows) if rows else None
        any_singular = True
    if sol is None:
        if not finite:
            # every branch declared unreachable at once (the early verdicts): the nominal model's reason (its
            # figures are the nominal model's, so it says so), or, where only the calibrated model misses
            # the pose, that
            nominal = nk.solve(c, m.robot, tcp=tcp).reason
            reason = (f"{nominal} in the nominal model, and no branch of the calibrated model reaches it" if nominal
                      else "the pose is out of reach of the calibrated model (the nominal model reaches it)")
        else:
            reason = (f"the inverse kinematics on the calibrated model did not converge "
                      f"(smallest residual {min(finite):.3g} m/rad after refinement)")
        return nk.IKResult(np.zeros((0, 6)), np.zeros(0, dtype=bool), reason)
    if ref is not None:
        sol = nk._shift_near(sol, ref, m.joint_limits)
        sol = sol[np.argsort(np.linalg.norm(sol - ref, axis=1), kind="stable")]
    singular = np.abs(np.sin(sol[:, 4])) < 1e-6 if any_singular else np.zeros(sol.shape[0], dtype=bool)
    return nk.IKResult(sol, singular, None)


def inverse_kinematics_calibrated(pose, model, near=None, tcp=None):
    """Every joint vector reaching a pose on a calibrated model: ndarray (k, 6), k ≤ 8."""
    if near is None and tcp is None and type(pose) is DualQuaternion and type(model) is CalibratedRobot \
            and model._chain is not None and _use_kernel():
        # the fast path (what solve_calibrated returns without a reference): the kernel straight on the pose
        kernel = calibrated_kernel.solve_one(pose._c, _kernel_params(model))
        if kernel is not None:     # (k may be 0: what solve_calibrated would return, without its reason)
            return kernel[0]
    return solve_calibrated(pose, model, reference=near, tcp=tcp).solutions
