"""Forward and inverse kinematics of UR arms with unit dual quaternions.

The mathematical contract is ``docs/kinematics.md``; this module follows
it step by step.  Conventions:

* Units: metres and radians.  Joint vectors are ``(base, shoulder, elbow,
  wrist 1, wrist 2, wrist 3)``.
* Poses are unit dual quaternions ``rw rx ry rz dw dx dy dz`` of the
  **flange** (UR's ``tool0``) in the robot's **base** frame (the frame of
  ``get_actual_tcp_pose()``), or of the TCP when a TCP offset is given:
  ``σ_tcp = σ_flange ⊗ σ_offset``.
* A TCP offset (``tcp=``) is a :class:`~ur3dq.dualquat.DualQuaternion`, 8
  coefficients, or UR's 6-vector ``x y z rx ry rz`` (m, rad) as on the
  pendant.

Forward kinematics
    :func:`forward_kinematics` (method ``"aa"``: the thesis's axis–angle
    chain; ``"dh"``: the DH matrices turned into dual quaternions) and
    :func:`fk_batch` (a vectorised closed form of the same product).

Inverse kinematics
    :func:`solve` (all solutions with singularity flags, or the reason why
    there is none), :func:`inverse_kinematics` (just the solutions),
    :func:`ik_batch` (vectorised over poses), :func:`ik_branch` (one branch
    of many poses, the fast path of following a path; :func:`ik_branch_rows`
    the same joint-major, with the distances to the singularities),
    :func:`choose` (one joint
    vector near a reference, 2π-shift aware) and :func:`configuration`
    (the shoulder/elbow/wrist branch of a joint vector).

Solution layout of the 8 IK branches (``ik_batch`` columns): index
``4·i1 + 2·i5 + i3`` where ``i1`` picks θ1 (0: ``φ + asin(d4/ρ)``, the
wrist-2 point on the ``+x`` side of the arm plane, 1: ``φ + π − asin``),
``i5`` picks the sign of θ5 (0: θ5 ∈ [0, π], 1: θ5 ∈ [−π, 0]) and ``i3``
the sign of θ3 (0: θ3 ≥ 0, 1: θ3 ≤ 0).

Singularities (kinematics.md §4) are handled with tolerances scaled to the
robot, never by snapping: the shoulder (wrist-2 point at distance d4 from
the base axis) and the elbow (arm stretched or folded) domain checks
accept ``DOMAIN_TOLERANCE · reach`` metres of rounding and clamp; at the
wrist singularity (``|sin(θ5/2)|`` or ``|cos(θ5/2)|`` below
:data:`WRIST_SINGULAR`) θ6 is taken from the reference joints when the
remaining 3R arm can reach with it, else the nearest θ6 for which it can
(the feasible arcs are computed in closed form), and the solution is
flagged singular.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from ur3dq.dualquat import (
    DualQuaternion,
    check_dual_quaternion,
    check_vector,
    dq_from_pose_vector,
    dq_from_rotation_translation,
    dq_multiply,
    dq_normalize,
    dq_conjugate,
    quat_from_matrix,
    quat_rotate,
    UNIT_TOLERANCE,
)
from ur3dq.errors import UnreachableError, UsageError
from ur3dq.robots import get_robot

__all__ = [
    "DOMAIN_TOLERANCE",
    "IKResult",
    "WRIST_SINGULAR",
    "choose",
    "configuration",
    "fk_batch",
    "forward_kinematics",
    "ik_batch",
    "ik_branch",
    "ik_branch_rows",
    "ik_regular",
    "inverse_kinematics",
    "joint_positions",
    "pose_error",
    "solve",
    "wrap_angle",
]

PI = math.pi
TWO_PI = 2.0 * math.pi
_H = math.sqrt(0.5)

#: Rotation of the flange at the zero pose: +90° about x, ``(cos 45°, sin 45°, 0, 0)``.
M_ROTATION = (_H, _H, 0.0, 0.0)

#: Domain checks (shoulder cylinder, elbow reach) accept this much rounding, × reach (m); solutions
#: that needed it (beyond MERGE_TOLERANCE) are kept only if FK reproduces the pose within VERIFY_TOLERANCE.
DOMAIN_TOLERANCE = 1e-9

#: Largest pose error (m, rad) of a solution obtained through a tolerance (domain clamp, near-singular rebuild).
VERIFY_TOLERANCE = 5e-13

#: ``|sin(θ5/2)|`` (or ``|cos(θ5/2)|``) at or below this is the wrist singularity.
WRIST_SINGULAR = 1e-13

#: Below this ``|sin(θ5/2)|`` / ``|cos(θ5/2)|`` θ234 and θ6 are ill-conditioned and the singular-family
#: member nearest the reference is tried too (kept only if it reproduces the pose within FALLBACK_TOLERANCE).
NEAR_SINGULAR = 1e-6
_NEAR_SINGULAR2 = NEAR_SINGULAR * NEAR_SINGULAR

#: ``|r|²`` within 4.5e-16 of 1 (a few ulp): the scalar IK does not renormalise it (that would only round again).
_ONE_LO = 1.0 - 4.5e-16
_ONE_HI = 1.0 + 4.5e-16

#: Near-singular family members are kept only if FK reproduces the pose this well (m and rad).
FALLBACK_TOLERANCE = 5e-13

#: Double roots: within this × reach (m) of the shoulder cylinder or of the stretched/folded elbow,
#: the two roots that rounding splits apart are merged (the pose error this causes is below it).
MERGE_TOLERANCE = 1e-14

#: A candidate within this (rad, every joint) of the reference *is* the reference (see :func:`choose`).
CHOOSE_SNAP = 1e-9

#: Joint values this little (rad) beyond a limit count as on it (and are clipped onto it).
LIMIT_SLACK = 1e-9


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------

def wrap_angle(x):
    """Angles wrapped to ``[−π, π)`` (arrays or floats).

    >>> float(wrap_angle(3 * np.pi / 2))
    -1.5707963267948966
    """
    return (np.asarray(x, dtype=float) + PI) % TWO_PI - PI


def _wrap(x):
    return (x + PI) % TWO_PI - PI


def _joints(q, name="joints"):
    q = check_vector(q, 6, name, "joint angles (rad)")
    return q


def _tcp_dq(tcp):
    """The TCP offset as 8 coefficients, or None for no offset."""
    if tcp is None:
        return None
    if isinstance(tcp, DualQuaternion):
        return tcp.coefficients
    arr = np.asarray(tcp, dtype=float)
    if arr.shape == (6,):
        arr = check_vector(arr, 6, "tcp", "numbers (x y z rx ry rz)")
        if not np.any(arr):
            return None
        return dq_from_pose_vector(arr)
    if arr.shape == (8,):
        return check_dual_quaternion(arr, name="tcp")
    raise UsageError(f"tcp: expected a DualQuaternion, 8 coefficients or 6 numbers (x y z rx ry rz), got shape {arr.shape}")


def _pose_coefficients(pose, name="pose"):
    if isinstance(pose, DualQuaternion):
        return pose.coefficients
    return check_dual_quaternion(pose, name=name)


def pose_error(a, b):
    """Position error (m) and rotation error (rad) between poses ``(..., 8)`` (sign-insensitive).

    The rotation error is the angle of ``r_a* ⊗ r_b`` (accurate for small
    angles); the position error the distance of the translations.

    >>> dp, da = pose_error(forward_kinematics([0, 0, 0, 0, 0, 0]), forward_kinematics([0, 0, 0, 0, 0, 1e-9]))
    >>> bool(dp < 1e-15), round(da, 18)
    (True, 1e-09)
    """
    from ur3dq.dualquat import dq_translation, quat_conjugate, quat_multiply

    a = a.coefficients if isinstance(a, DualQuaternion) else np.asarray(a, dtype=float)
    b = b.coefficients if isinstance(b, DualQuaternion) else np.asarray(b, dtype=float)
    dp = np.linalg.norm(dq_translation(a) - dq_translation(b), axis=-1)
    rel = quat_multiply(quat_conjugate(a[..., :4]), b[..., :4])
    ang = 2.0 * np.arctan2(np.linalg.norm(rel[..., 1:], axis=-1), np.abs(rel[..., 0]))
    if np.ndim(dp) == 0:
        return float(dp), float(ang)
    return dp, ang


# ---------------------------------------------------------------------------
# forward kinematics
# ---------------------------------------------------------------------------

def _aa_table(robot):
    """(ω_i, o_i) of kinematics.md §3, rows of the 6 joints."""
    d1, a2, a3, d4, d5, d6 = robot.d1, robot.a2, robot.a3, robot.d4, robot.d5, robot.d6
    omega = np.array([[0, 0, 1], [0, -1, 0], [0, -1, 0], [0, -1, 0], [0, 0, -1], [0, -1, 0]], dtype=float)
    link = np.array([[0, 0, d1], [a2, 0, 0], [a3, -d4, 0], [0, 0, -d5], [0, -d6, 0], [0, 0, 0]], dtype=float)
    return omega, link


def _fk_aa(q, robot):
    """Method "aa": ``Q1 ⊗ … ⊗ Q6 ⊗ M`` with ``Q_i = (q_i, q_i o_i q_i*)`` (pair form)."""
    omega, link = _aa_table(robot)
    half = 0.5 * q
    out = None
    for i in range(6):
        qi = np.empty(q.shape[:-1] + (4,))
        qi[..., 0] = np.cos(half[..., i])
        qi[..., 1:] = np.sin(half[..., i])[..., None] * omega[i]
        Qi = dq_from_rotation_translation(qi, quat_rotate(qi, link[i]))
        out = Qi if out is None else dq_multiply(out, Qi)
    # The link form already carries the zero-pose translation (Σ o_i equals
    # M's translation in kinematics.md), so only M's rotation is applied.
    return dq_multiply(out, np.array(M_ROTATION + (0.0, 0.0, 0.0, 0.0)))


def _dh_matrices(q, robot):
    """The six DH matrices ``Rz(θ)·Tz(d)·Tx(a)·Rx(α)``, shape (..., 6, 4, 4)."""
    d = np.array(robot.d)
    a = np.array(robot.a)
    al = np.array(robot.alpha)
    ct, st = np.cos(q), np.sin(q)
    ca, sa = np.cos(al), np.sin(al)
    m = np.zeros(q.shape + (4, 4))
    m[..., 0, 0] = ct
    m[..., 0, 1] = -st * ca
    m[..., 0, 2] = st * sa
    m[..., 0, 3] = a * ct
    m[..., 1, 0] = st
    m[..., 1, 1] = ct * ca
    m[..., 1, 2] = -ct * sa
    m[..., 1, 3] = a * st
    m[..., 2, 1] = sa
    m[..., 2, 2] = ca
    m[..., 2, 3] = d
    m[..., 3, 3] = 1.0
    return m


def _fk_dh(q, robot):
    """Method "dh": each DH matrix → unit dual quaternion (Shepperd), multiplied in order."""
    m = _dh_matrices(q, robot)
    dqs = dq_from_rotation_translation(quat_from_matrix(m[..., :3, :3]), m[..., :3, 3])
    out = dqs[..., 0, :]
    for i in range(1, 6):
        out = dq_multiply(out, dqs[..., i, :])
    return out


def forward_kinematics(q, robot="UR3", method="aa", tcp=None):
    """The flange (or TCP) pose of joint angles ``q``.

    Parameters
    ----------
    q : array_like (6,)
        Joint angles, rad.
    robot : str or Robot, default "UR3"
    method : {"aa", "dh"}
        ``"aa"``: product of the joints' axis–angle dual quaternions
        (thesis §4.2); ``"dh"``: product of the DH matrices converted to dual
        quaternions.  They agree to ~1e-15.
    tcp : DualQuaternion, 8 coefficients or 6-vector ``x y z rx ry rz``, optional
        TCP offset in the flange frame; the result is ``σ_flange ⊗ σ_offset``.

    Returns
    -------
    DualQuaternion

    Examples
    --------
    The thesis's pose (everything up, wrist turned):

    >>> pose = forward_kinematics([0, -np.pi / 2, 0, -np.pi / 2, 0, 0])
    >>> np.round(pose.translation, 9) + 0.0
    array([ 0.     , -0.19425,  0.69415])
    >>> np.round(pose.rotation_vector(), 9) + 0.0
    array([ 0.        , -2.22144147,  2.22144147])
    >>> tool = forward_kinematics([0, -np.pi / 2, 0, -np.pi / 2, 0, 0], tcp=[0, 0, 0.2, 0, 0, 0])
    >>> np.round(tool.translation, 9) + 0.0
    array([ 0.     , -0.39425,  0.69415])
    """
    rob = get_robot(robot)
    qa = _joints(q)
    if qa.shape != (6,):
        raise UsageError(f"joints: expected 6 joint angles (rad), got shape {qa.shape}; use fk_batch for many")
    if method == "aa":
        c = _fk_aa(qa, rob)
    elif method == "dh":
        c = _fk_dh(qa, rob)
    else:
        raise UsageError(f"unknown forward-kinematics method {method!r}; known methods: aa, dh")
    off = _tcp_dq(tcp)
    if off is not None:
        c = dq_multiply(c, off)
    return DualQuaternion._from_array(c)


def fk_batch(q, robot="UR3", tcp=None):
    """Forward kinematics of many joint vectors at once (vectorised closed form).

    Parameters
    ----------
    q : array_like (N, 6)
        Joint angles, rad (any leading shape ``(..., 6)`` works).
    robot : str or Robot, default "UR3"
    tcp : optional TCP offset, as in :func:`forward_kinematics`.

    Returns
    -------
    ndarray (N, 8)
        Dual-quaternion coefficients ``rw rx ry rz dw dx dy dz``, equal (to
        ~1e-15, same sign) to ``forward_kinematics(q[i]).coefficients``.

    Notes
    -----
    Joints 2–4 are parallel, so ``q2 q3 q4`` is one rotation about ``−y``
    by ``θ234``; with ``A = θ234/2``, ``B = θ5/2``, ``C = θ6/2`` the rotation is
    ``q1 ⊗ (cB cos(A+C), sB sin(A−C), −cB sin(A+C), −sB cos(A−C)) ⊗ M``,
    and the translation is the planar arm rotated by θ1 (12 trigonometric
    evaluations per pose instead of 36, no 4×4 products).

    Examples
    --------
    >>> [round(float(v), 9) for v in fk_batch([[0.5, -1.2, 1.1, -0.7, 0.9, 0.3]])[0]]
    [0.857347369, 0.467875283, 0.011426061, -0.214284047, 0.108500771, -0.08531634, -0.084268806, 0.243333947]
    """
    rob = get_robot(robot)
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (6,):
        raise UsageError(f"joints: expected an array of shape (N, 6), got shape {q.shape}")
    if q.ndim == 2 and q.shape[0] > _CHUNK:
        out = np.empty((q.shape[0], 8))
        for start in range(0, q.shape[0], _CHUNK):
            out[start:start + _CHUNK] = _fk_closed(q[start:start + _CHUNK], rob)
    else:
        out = _fk_closed(q, rob)
    off = _tcp_dq(tcp)
    if off is not None:
        out = dq_multiply(out, off)
    return out


def _fk_closed(q, rob):
    """The closed form of :func:`fk_batch` for ``(..., 6)`` joints (no checks)."""
    d1, a2, a3, d4, d5, d6 = rob.d1, rob.a2, rob.a3, rob.d4, rob.d5, rob.d6
    t1, t2, t3, t4, t5, t6 = (q[..., i] for i in range(6))
    t23 = t2 + t3
    t234 = t23 + t4
    h1 = 0.5 * t1
    P = 0.5 * (t234 + t6)  # A + C
    Mm = 0.5 * (t234 - t6)  # A - C
    B = 0.5 * t5
    c1h, s1h = np.cos(h1), np.sin(h1)
    cP, sP = np.cos(P), np.sin(P)
    cM, sM = np.cos(Mm), np.sin(Mm)
    cB, sB = np.cos(B), np.sin(B)
    c2, s2 = np.cos(t2), np.sin(t2)
    c23, s23 = np.cos(t23), np.sin(t23)
    # u = q2 q3 q4 q5 q6
    uw = cB * cP
    ux = sB * sM
    uy = -cB * sP
    uz = -sB * cM
    # q = q1 ⊗ u, q1 = (c1h, 0, 0, s1h)
    qw = c1h * uw - s1h * uz
    qx = c1h * ux - s1h * uy
    qy = c1h * uy + s1h * ux
    qz = c1h * uz + s1h * uw
    # r = q ⊗ M, M = (h, h, 0, 0)
    rw = _H * (qw - qx)
    rx = _H * (qw + qx)
    ry = _H * (qy + qz)
    rz = _H * (qz - qy)
    # translation: wrist-2 point in the arm plane, rotated by θ1, minus d6 along R(q)·y
    c1 = c1h * c1h - s1h * s1h
    s1 = 2.0 * s1h * c1h
    c234 = cP * cM - sP * sM
    s234 = sP * cM + cP * sM
    c5 = cB * cB - sB * sB
    s5 = 2.0 * sB * cB
    vx = a2 * c2 + a3 * c23 + d5 * s234
    vz = a2 * s2 + a3 * s23 - d5 * c234
    wx = s5 * c234  # R(u)·y before θ1
    wy = c5
    wz = s5 * s234
    ax = vx - d6 * wx
    ay = -d4 - d6 * wy
    tx = c1 * ax - s1 * ay
    ty = s1 * ax + c1 * ay
    tz = d1 + vz - d6 * wz
    out = np.empty(q.shape[:-1] + (8,))
    out[..., 0] = rw
    out[..., 1] = rx
    out[..., 2] = ry
    out[..., 3] = rz
    # d = ½ (0, t) ⊗ r
    out[..., 4] = -0.5 * (tx * rx + ty * ry + tz * rz)
    out[..., 5] = 0.5 * (tx * rw + ty * rz - tz * ry)
    out[..., 6] = 0.5 * (-tx * rz + ty * rw + tz * rx)
    out[..., 7] = 0.5 * (tx * ry - ty * rx + tz * rw)
    return out


def joint_positions(q, robot="UR3"):
    """Points of the arm for drawing it: the base origin and the DH frame origins.

    Row 0 is the base origin ``(0, 0, 0)``; row ``i`` (1…6) the origin of DH
    frame ``i`` (after ``A_1 ⋯ A_i``): 1 the shoulder centre (base axis ∩
    shoulder axis, height d1), 2 on the elbow axis, 3 on the wrist-1 axis
    (in the plane of the upper arm), 4 wrist-1 axis ∩ wrist-2 axis, 5
    wrist-2 axis ∩ wrist-3 axis (the "wrist-2 point" ``p5`` of
    kinematics.md §4, d6 behind the flange), 6 the flange origin.  Base
    frame, metres, shape (7, 3).

    >>> joint_positions([0, -np.pi / 2, 0, -np.pi / 2, 0, 0]).round(5) + 0.0
    array([[ 0.     ,  0.     ,  0.     ],
           [ 0.     ,  0.     ,  0.1519 ],
           [ 0.     ,  0.     ,  0.39555],
           [ 0.     ,  0.     ,  0.6088 ],
           [ 0.     , -0.11235,  0.6088 ],
           [ 0.     , -0.11235,  0.69415],
           [ 0.     , -0.19425,  0.69415]])
    """
    rob = get_robot(robot)
    qa = _joints(q)
    m = _dh_matrices(qa, rob)
    pts = np.zeros((7, 3))
    acc = np.eye(4)
    for i in range(6):
        acc = acc @ m[i]
        pts[i + 1] = acc[:3, 3]
    return pts


# ---------------------------------------------------------------------------
# inverse kinematics: scalar core (one pose, math module)
# ---------------------------------------------------------------------------

class _Geometry:
    """Per-robot constants of the IK, precomputed once."""

    __slots__ = ("d1", "a2", "a3", "d4", "d5", "d6", "S", "D", "S2", "D2", "a2a3_2", "a22a32", "tol", "merge", "limits",
                 "robot", "fast")

    def __init__(self, rob):
        self.robot = rob
        self.d1, self.a2, self.a3, self.d4, self.d5, self.d6 = rob.d1, rob.a2, rob.a3, rob.d4, rob.d5, rob.d6
        self.S = abs(self.a2) + abs(self.a3)
        self.D = abs(abs(self.a2) - abs(self.a3))
        self.S2 = self.S * self.S
        self.D2 = self.D * self.D
        self.a2a3_2 = 2.0 * self.a2 * self.a3
        self.a22a32 = self.a2 * self.a2 + self.a3 * self.a3
        self.tol = DOMAIN_TOLERANCE * rob.reach
        self.merge = MERGE_TOLERANCE * rob.reach
        # for the regular path of _ik_core: |2 a2 a3| (cos θ3, sin θ3) = (sk (L² − e0), √((S² − L²)(L² − D²)))
        sk = 1.0 if self.a2a3_2 > 0.0 else -1.0
        k3 = abs(self.a2a3_2)
        self.fast = (self.d1, self.a2, self.a3, self.d4, self.d5, 2.0 * self.d6, self.S2, self.D2, self.a22a32, sk,
                     self.a2 * k3, self.a3 * sk, (self.D + self.merge) ** 2, (self.S - self.merge) ** 2, self.tol,
                     self.merge, self.S, self.D)
        self.limits = rob.joint_limits


_GEOMETRY = {}


def _geometry(robot):
    try:
        g = _GEOMETRY.get(robot)
    except TypeError:  # unhashable
        g = None
    if g is None:
        rob = get_robot(robot)
        g = _GEOMETRY.get(rob)
        if g is None:
            g = _GEOMETRY[rob] = _Geometry(rob)
        if isinstance(robot, str):
            _GEOMETRY[robot] = g
    return g


#: Inside these bounds ``|r|² `` and ``r·d`` certainly pass :func:`check_dual_quaternion` (the pre-check of
#: :func:`_coefficient_list`; near the bounds the full check decides).
_UNIT_N2_LO = (1.0 - UNIT_TOLERANCE) ** 2 + 1e-12
_UNIT_N2_HI = (1.0 + UNIT_TOLERANCE) ** 2 - 1e-12
_UNIT_DOT = UNIT_TOLERANCE - 1e-12


def _coefficient_list(pose):
    """The 8 coefficients of a pose as a list of floats, validated (fast path of :func:`check_dual_quaternion`).

    The pre-check needs no ``isfinite``: a NaN or infinite coefficient makes
    ``|r|²`` or ``r·d`` NaN or infinite, which fails the range comparisons.
    """
    if type(pose) is DualQuaternion:
        lst = pose._c.tolist()
    else:
        arr = np.asarray(pose, dtype=float) if not isinstance(pose, DualQuaternion) else pose.coefficients
        if arr.shape != (8,):
            check_dual_quaternion(arr)  # raises for a wrong shape or bad values
            raise UsageError(f"pose: expected 8 coefficients, got shape {arr.shape}; use ik_batch for many")
        lst = arr.tolist()
    rw, rx, ry, rz, dw, dx, dy, dz = lst
    if not (_UNIT_N2_LO <= rw * rw + rx * rx + ry * ry + rz * rz <= _UNIT_N2_HI
            and -_UNIT_DOT <= rw * dw + rx * dx + ry * dy + rz * dz <= _UNIT_DOT):
        check_dual_quaternion(lst)  # raises with the precise message (or accepts a value at the bounds)
    return lst


def _flange_coefficients(pose, tcp):
    c = _pose_coefficients(pose)
    if c.shape != (8,):
        raise UsageError(f"pose: expected 8 coefficients, got shape {c.shape}; use ik_batch for many")
    off = _tcp_dq(tcp)
    if off is not None:
        c = dq_multiply(c, dq_conjugate(dq_normalize(off)))
    return c


def _nearest_on_arcs(x, arcs):
    """The point of the union of arcs (pairs lo ≤ hi, radians) nearest to ``x`` modulo 2π."""
    best = None
    best_d = math.inf
    for lo, hi in arcs:
        # shift x into [lo, lo + 2π)
        y = lo + (x - lo) % TWO_PI
        if y <= hi:
            return x  # inside: x itself (no change)
        d_hi = y - hi
        d_lo = lo + TWO_PI - y
        if d_hi < best_d:
            best_d, best = d_hi, x - d_hi
        if d_lo < best_d:
            best_d, best = d_lo, x + d_lo
    return best


def _feasible_arcs(g, vx, vz):
    """Arcs of θ234 for which the planar 3R arm reaches the wrist-2 point ``(vx, vz)``.

    ``x4² + z4² = R² + d5² − 2 d5 R sin(θ234 − ψ)`` must lie in
    ``[D², S²]`` (with the domain tolerance).  Returns (arcs, violation):
    ``arcs`` a list of ``(lo, hi)`` in θ234, or ``[]`` and the smallest
    violation ``(kind, metres)`` with kind ``"far"`` or ``"near"``.
    """
    R = math.hypot(vx, vz)
    d5 = g.d5
    lmin = abs(R - d5)  # smallest / largest wrist-1 distance over θ234
    lmax = R + d5
    if lmin > g.S + g.tol:
        return [], ("far", lmin - g.S)
    if lmax < g.D - g.tol:
        return [], ("near", g.D - lmax)
    if R == 0.0:
        return [(-PI, PI)], None
    psi = math.atan2(vz, vx)
    k = 2.0 * d5 * R
    s_lo = (R * R + d5 * d5 - g.S2) / k
    s_hi = (R * R + d5 * d5 - g.D2) / k
    lo = math.asin(max(-1.0, min(1.0, s_lo)))
    hi = math.asin(max(-1.0, min(1.0, s_hi)))
    if s_hi >= 1.0:
        arcs = [(lo, PI - lo)]
    elif s_lo <= -1.0:
        arcs = [(PI - hi, TWO_PI + hi)]
    else:
        arcs = [(lo, hi), (PI - hi, PI - lo)]
    return [(a + psi, b + psi) for a, b in arcs], None


def _planar(g, vx, vz, t234):
    """The planar 2R part for a given θ234: ``(c3, s3, x4, z4)`` with ``s3 ≥ 0``.

    Returns ``(None, violation)`` when the wrist-1 point is out of the
    elbow's range by more than the domain tolerance.  Within
    ``MERGE_TOLERANCE · reach`` of the stretched or folded elbow the two θ3
    roots (which rounding alone splits by ~1e-8 rad) are merged (``s3 = 0``).
    """
    s234 = math.sin(t234)
    c234 = math.cos(t234)
    x4 = vx - g.d5 * s234
    z4 = vz + g.d5 * c234
    L2 = x4 * x4 + z4 * z4
    L = math.sqrt(L2)
    if L > g.S + g.tol:
        return None, ("far", L - g.S)
    if L < g.D - g.tol:
        return None, ("near", g.D - L)
    # 1 − c3 = (S² − L²)/(2 a2 a3), 1 + c3 = (L² − D²)/(2 a2 a3): no cancellation in c3 itself
    one_minus = (g.S2 - L2) / g.a2a3_2
    one_plus = (L2 - g.D2) / g.a2a3_2
    clamped = L - g.S > g.merge or g.D - L > g.merge
    if g.S - L <= g.merge:
        one_minus = 0.0
    if L - g.D <= g.merge:
        one_plus = 0.0
    c3 = (one_plus - one_minus) * 0.5
    s3 = math.sqrt(one_minus * one_plus)
    return (c3, s3, x4, z4, clamped), None


def _arm(g, t1, t234, t5, t6, res):
    """The two θ3 branches as joint tuples for one (θ1, θ234, θ5, θ6)."""
    c3, s3, x4, z4, _ = res
    phi4 = math.atan2(z4, x4)
    out = []
    for s3i in (s3, -s3):
        t3 = math.atan2(s3i, c3)
        t2 = phi4 - math.atan2(g.a3 * s3i, g.a2 + g.a3 * c3)
        out.append((t1, _wrap(t2), t3, _wrap(t234 - t2 - t3), t5, t6))
    return out


def _family(g, vx, vz, fixed, t6_want, near_zero):
    """A wrist-singular solution: θ234 on the feasible arcs, θ6 nearest ``t6_want``.

    ``fixed`` is ``2(A+C)`` (θ5 ≈ 0: ``θ234 + θ6 = fixed``) or ``2(A−C)``
    (θ5 ≈ ±π: ``θ234 − θ6 = fixed``).  Returns (θ234, θ6, planar result) or
    (None, None, violation).
    """
    arcs, v = _feasible_arcs(g, vx, vz)
    if not arcs:
        return None, None, v
    if near_zero:
        want = fixed - t6_want
        t234 = _nearest_on_arcs(want, arcs)
        t6 = t6_want - (t234 - want)
    else:
        want = fixed + t6_want
        t234 = _nearest_on_arcs(want, arcs)
        t6 = t6_want + (t234 - want)
    res, v = _planar(g, vx, vz, t234)
    if res is None:
        return None, None, v
    return t234, t6, res


def _branch_general(g, c, ref6, i1, i5, t1, vx, vz, P, Mm, B, sB, cB, un, rho, shoulder_clamped, sols, sing, viol):
    """One (θ1, θ5-sign) branch with every special case: singular wrist, near-singular, domain clamps, merges."""
    near_zero = sB < cB
    singular = min(sB, cB) <= WRIST_SINGULAR * un
    nearsing = min(sB, cB) < NEAR_SINGULAR * un
    t5 = 2.0 * B if i5 == 0 else -2.0 * B
    Mi = Mm if i5 == 0 else Mm + PI
    base = 4 * i1 + 2 * i5
    fixed = 2.0 * P if near_zero else 2.0 * Mi
    found = None
    if singular:
        t234, t6, res = _family(g, vx, vz, fixed, 0.0 if ref6 is None else ref6, near_zero)
        if t234 is None:
            viol.append(res)
            return
        found = (_arm(g, t1, t234, t5, t6 if ref6 is not None else _wrap(t6), res), True, res[4])
    else:
        t234 = P + Mi
        t6 = _wrap(P - Mi)
        res, v = _planar(g, vx, vz, t234)
        if res is not None:
            found = (_arm(g, t1, t234, t5, t6, res), False, res[4])
        clamped = res is not None and res[4]
        if (nearsing and (ref6 is not None or res is None)) or clamped:
            # θ234, θ6 are ill-conditioned here (or the elbow check passed only by its tolerance,
            # e.g. a stretched arm near the wrist singularity, where a rounding error in A − C
            # moves the wrist-1 point): try the member of the (almost) singular family nearest
            # the reference θ6 (or the feasible θ234 nearest the computed one); keep it only if
            # it reproduces the pose within FALLBACK_TOLERANCE.
            if ref6 is not None and nearsing:
                t6w = ref6
            elif near_zero:
                t6w = fixed - t234
            else:
                t6w = t234 - fixed
            ft234, ft6, fres = _family(g, vx, vz, fixed, t6w, near_zero)
            if ft234 is not None:
                cand = _arm(g, t1, ft234, t5, ft6 if ref6 is not None else _wrap(ft6), fres)
                if all(_fk_error(g, s_, c) <= FALLBACK_TOLERANCE for s_ in cand):
                    found = (cand, nearsing, False)  # verified just now
        if found is None:
            viol.append(v)
            return
    pair, flag, clamped = found
    if shoulder_clamped or clamped:
        # a domain check was passed only thanks to its tolerance: keep what reproduces the pose
        errs = [_fk_error(g, s_, c) for s_ in pair]
        if max(errs) > VERIFY_TOLERANCE:
            viol.append(("cylinder", rho) if shoulder_clamped else ("far", max(errs)))
            return
    sols[base], sols[base + 1] = pair
    sing[base] = sing[base + 1] = flag


def _wrist_halves(rw, rx, ry, rz, c1, s1, sqrt=math.sqrt, atan2=math.atan2):
    """``(P, Mm, sB², cB²)`` of ``u = q1⁻¹ ⊗ q`` (kinematics.md steps 3–5) for θ1 given by ``(cos θ1, sin θ1)``.

    ``P = A + C``, ``Mm = A − C`` (θ5 ≥ 0 branch), ``B = θ5/2``: the half-angle
    form the special cases (:func:`_branch_general`) work with.
    """
    # q = r ⊗ M⁻¹, M⁻¹ = (h, −h, 0, 0)
    qw = _H * (rw + rx)
    qx = _H * (rx - rw)
    qy = _H * (ry - rz)
    qz = _H * (ry + rz)
    # half angles of θ1 (either sign of q1 will do)
    if c1 >= 0.0:
        ch = sqrt(0.5 * (1.0 + c1))
        sh = 0.5 * s1 / ch
    else:
        sh = sqrt(0.5 * (1.0 - c1))
        ch = 0.5 * s1 / sh
    uw = ch * qw + sh * qz
    ux = ch * qx + sh * qy
    uy = ch * qy - sh * qx
    uz = ch * qz - sh * qw
    return atan2(-uy, uw), atan2(ux, -uz), ux * ux + uz * uz, uw * uw + uy * uy


def _special_branch(g, c, ref6, i1, i5, t1, sw, vz, wrist, rho, shoulder_clamped, sols, sing, viol, sqrt=math.sqrt):
    """:func:`_branch_general` for one (θ1, θ5-sign) branch, given ``wrist`` from :func:`_wrist_halves`."""
    P, Mm, sB2, cB2 = wrist
    sB = sqrt(sB2)
    cB = sqrt(cB2)
    _branch_general(g, c, ref6, i1, i5, t1, sw, vz, P, Mm, math.atan2(sB, cB), sB, cB, sqrt(sB2 + cB2), rho,
                    shoulder_clamped, sols, sing, viol)


def _ik_core(g, c, ref, need_sols=True, check=False, sqrt=math.sqrt, atan2=math.atan2):
    """All 8 IK branches of one flange pose (8 floats).  See the module docstring for the layout.

    Returns (solutions, singular, violations, rho, flat, special):
    ``solutions`` a list of 8 tuples or None, ``singular`` a list of 8
    bools, ``violations`` the reasons of infeasible branches; ``flat`` the
    regular solutions' angles in one list and ``special`` False when every
    branch took the regular path (then ``flat`` holds all solutions, none
    repeated).  Every returned solution reproduces the pose (regular ones
    by construction; the others are checked).  With ``need_sols`` False
    ``solutions`` and ``singular`` are None (``flat`` has everything) and the
    computation stops as soon as a special case appears (``special`` True,
    the other results incomplete: ask again with ``need_sols``).  With
    ``check`` the coefficients are validated first, as by
    :func:`_coefficient_list`.

    Plain ``math`` on floats: the regular case is inlined for speed and
    written with the rotation matrix ``R(r)`` (each quantity of
    kinematics.md steps 3–5 is a ratio of its elements, so θ1's half angles
    and sin/cos of θ234 are never needed); every special case goes through
    :func:`_branch_general` (the half-angle form).
    """
    rw, rx, ry, rz, dw, dx, dy, dz = c
    n2 = rw * rw + rx * rx + ry * ry + rz * rz
    if check and not (_UNIT_N2_LO <= n2 <= _UNIT_N2_HI
                      and -_UNIT_DOT <= rw * dw + rx * dx + ry * dy + rz * dz <= _UNIT_DOT):
        check_dual_quaternion(c)  # raises with the precise message (or accepts a value at the bounds)
    if not (_ONE_LO <= n2 <= _ONE_HI):  # renormalising within 2 ulp of 1 would change nothing but rounding
        inv = 1.0 / sqrt(n2)
        rw *= inv
        rx *= inv
        ry *= inv
        rz *= inv
        two = 2.0 * inv
    else:
        two = 2.0
    # translation t = 2 d ⊗ r* (vector part), d normalised with r
    tx = two * (dx * rw - dw * rx - dy * rz + dz * ry)
    ty = two * (dy * rw - dw * ry + dx * rz - dz * rx)
    tz = two * (dz * rw - dw * rz - dx * ry + dy * rx)
    # half the elements of R(r) that the IK uses: hij = R[i, j] / 2
    xx = rx * rx
    yy = ry * ry
    zz = rz * rz
    xy = rx * ry
    xz = rx * rz
    yz = ry * rz
    wx = rw * rx
    wy = rw * ry
    wz = rw * rz
    h02 = xz + wy
    h12 = yz - wx
    h22 = 0.5 - xx - yy
    d1, a2, a3, d4, d5, d6x2, S2, D2, e0, sk, A2, a3s, L_lo2, L_hi2, tol, merge, S, D = g.fast
    # step 1: wrist-2 point p5 = t − d6 · R(r)·z (the flange z axis; = t + d6 · R(q)·y)
    p5x = tx - d6x2 * h02
    p5y = ty - d6x2 * h12
    p5z = tz - d6x2 * h22
    if need_sols:
        sols = [None] * 8
        sing = [False] * 8
        bases = []  # the branch of each regular pair in flat
    else:
        sols = sing = bases = None
    viol = []
    flat = []
    # step 2: θ1
    rho2 = p5x * p5x + p5y * p5y
    rho = sqrt(rho2)
    if rho < d4 - tol:
        return sols, sing, [("cylinder", rho)], rho, flat, False
    # within MERGE_TOLERANCE of the cylinder the two θ1 roots are one (double root)
    w = sqrt((rho - d4) * (rho + d4)) if rho - d4 > merge else 0.0
    shoulder_clamped = d4 - rho > merge
    special = w == 0.0
    if special and not need_sols:
        return sols, sing, viol, rho, flat, True  # the caller asks again with need_sols
    vz = p5z - d1
    ref6 = None if ref is None else ref[5]
    ir = 1.0 / rho2
    px = p5x * ir
    py = p5y * ir
    pxd = px * d4
    pyd = py * d4
    h00 = 0.5 - yy - zz
    h01 = xy - wz
    h10 = xy + wz
    h11 = 0.5 - xx - zz
    h20 = xz - wy
    h21 = yz + wx
    for i1 in (0, 1):
        if i1:
            if w == 0.0:
                break  # double root: the second θ1 is the first (copied below)
            sw = -w
        else:
            sw = w
        # θ1 = φ + atan2(d4, sw): c1, s1 without trigonometry
        c1 = px * sw - pyd
        s1 = py * sw + pxd
        t1 = atan2(s1, c1)
        # step 3–5 with u = q1⁻¹ ⊗ q = (cB cos P, sB sin Mm, −cB sin P, −sB cos Mm), A ± C = P, Mm:
        # sB cB (sin θ234, cos θ234) = −(h22, ax), sB cB = ½ sin θ5, cos θ5 = cB² − sB² = 2 (s1 h02 − c1 h12),
        # cB² (sin, cos)(θ234 + θ6) = (h20 − c1 h01 − s1 h11, h21 + c1 h00 + s1 h10),
        # sB² (sin, cos)(θ234 − θ6) = (−h20 − c1 h01 − s1 h11, h21 − c1 h00 − s1 h10)
        ax = c1 * h02 + s1 * h12
        hyp2 = ax * ax + h22 * h22  # (sB cB)²; min(sB, cB) < NEAR_SINGULAR implies hyp2 < NEAR_SINGULAR²
        if shoulder_clamped or hyp2 < _NEAR_SINGULAR2:
            if not need_sols:
                return sols, sing, viol, rho, flat, True
            special = True
            wrist = _wrist_halves(rw, rx, ry, rz, c1, s1)
            for i5 in (0, 1):
                _special_branch(g, c, ref6, i1, i5, t1, sw, vz, wrist, rho, shoulder_clamped, sols, sing, viol)
            continue
        hyp = sqrt(hyp2)
        t234 = atan2(-h22, -ax)
        c5 = s1 * h02 - c1 * h12
        t5 = atan2(hyp, c5)  # accurate at 0 and π alike
        # θ234 and θ6 are ill-conditioned near the wrist singularity, but the combination the pose depends
        # on there (θ234 + θ6 at θ5 ≈ 0, θ234 − θ6 at θ5 ≈ ±π) is not: θ6 is taken from it, so that the
        # rounding errors of θ234 and θ6 cancel in the pose
        e1 = c1 * h01 + s1 * h11
        e2 = c1 * h00 + s1 * h10
        if c5 >= 0.0:
            t6 = atan2(h20 - e1, h21 + e2) - t234
        else:
            t6 = t234 - atan2(-h20 - e1, h21 - e2)
        if t6 >= PI:
            t6 -= TWO_PI
        elif t6 < -PI:
            t6 += TWO_PI
        k = d5 / hyp
        ds = k * h22  # −d5 sin θ234
        dc = k * ax  # −d5 cos θ234
        for i5 in (0, 1):
            if i5:
                ds = -ds
                dc = -dc
                t234 = t234 - PI if t234 >= 0.0 else t234 + PI
                t6 = t6 - PI if t6 >= 0.0 else t6 + PI
                t5 = -t5
            x4 = sw + ds
            z4 = vz - dc
            L2 = x4 * x4 + z4 * z4
            if not (L_lo2 < L2 < L_hi2):
                L = sqrt(L2)
                if L > S + tol:
                    viol.append(("far", L - S))
                    continue
                if L < D - tol:
                    viol.append(("near", D - L))
                    continue
                if not need_sols:
                    return sols, sing, viol, rho, flat, True
                special = True
                _special_branch(g, c, ref6, i1, i5, t1, sw, vz, _wrist_halves(rw, rx, ry, rz, c1, s1), rho, False,
                                sols, sing, viol)
                continue
            # |2 a2 a3| (cos θ3, sin θ3) = (sk X, Y): (S² − L²)(L² − D²) has no cancellation near ±1
            X = L2 - e0
            Y = sqrt((S2 - L2) * (L2 - D2))
            t3 = atan2(Y, sk * X)
            # θ2 = atan2(z4, x4) − atan2(yb, xb) as one atan2 (the difference of the two angles)
            xb = A2 + a3s * X
            yb = a3 * Y
            zx = z4 * xb
            xy4 = x4 * yb
            xx4 = x4 * xb
            zy = z4 * yb
            t2a = atan2(zx - xy4, xx4 + zy)
            t2b = atan2(zx + xy4, xx4 - zy)
            # θ234 ∈ [−π, π], θ2 ∈ [−π, π], θ3 ∈ [0, π]: θ4 ∈ [−3π, 3π], at most two turns to wrap
            t4a = t234 - t2a - t3
            if t4a < -PI:
                t4a += TWO_PI
                if t4a < -PI:
                    t4a += TWO_PI
            elif t4a >= PI:
                t4a -= TWO_PI
            t4b = t234 - t2b + t3
            if t4b >= PI:
                t4b -= TWO_PI
                if t4b >= PI:
                    t4b -= TWO_PI
            elif t4b < -PI:
                t4b += TWO_PI
            flat += (t1, t2a, t3, t4a, t5, t6, t1, t2b, -t3, t4b, t5, t6)
            if need_sols:
                bases.append(4 * i1 + 2 * i5)
    if need_sols:
        for j, base in enumerate(bases):
            sols[base] = tuple(flat[12 * j:12 * j + 6])
            sols[base + 1] = tuple(flat[12 * j + 6:12 * j + 12])
        if w == 0.0:
            sols[4:8] = sols[0:4]
            sing[4:8] = sing[0:4]
    return sols, sing, viol, rho, flat, special


def _reason(g, viol, rho):
    """One phrase saying why a pose has no solution."""
    for kind, value in viol:
        if kind == "cylinder":
            return (f"the wrist point is {value:.3f} m from the base axis, "
                    f"inside the {g.d4:.3f} m cylinder around it")
    far = [m for kind, m in viol if kind == "far"]
    near = [m for kind, m in viol if kind == "near"]
    if far and (not near or min(far) <= min(near)):
        return f"beyond reach by {min(far):.3f} m"
    if near:
        return f"the wrist is {min(near):.3f} m too close to the shoulder (the elbow cannot fold that far)"
    return "no branch of the inverse kinematics reproduces the pose"


def _fk_error(g, sol, c):
    """Largest of position (m) and rotation (rad) error of one solution (only near singularities)."""
    f = fk_batch(np.array(sol), g.robot)
    dp, da = pose_error(f, np.asarray(c, dtype=float))
    return max(dp, da)


# ---------------------------------------------------------------------------
# inverse kinematics: public, one pose
# ---------------------------------------------------------------------------

@dataclass
class IKResult:
    """Every inverse-kinematics solution of one pose.

    Attributes
    ----------
    solutions : ndarray (k, 6)
        The joint vectors (rad), k ≤ 8; each reproduces the pose.
    singular : ndarray (k,) of bool
        True where the solution lies at a wrist singularity (θ6 taken from
        the reference, or the nearest feasible value).
    reason : str or None
        Why there is no solution, when k == 0.
    """

    solutions: np.ndarray
    singular: np.ndarray
    reason: str | None = None

    def __len__(self):
        return len(self.solutions)


def solve(pose, robot="UR3", reference=None, tcp=None):
    """All IK solutions of a pose, with singularity flags, or the reason there are none.

    Parameters
    ----------
    pose : DualQuaternion or array_like (8,)
        TCP pose in the base frame (the flange pose when ``tcp`` is None).
    robot : str or Robot, default "UR3"
    reference : array_like (6,), optional
        Reference joints (rad): at a wrist singularity θ6 is taken from
        them when feasible; the solutions are sorted by distance to them
        (each solution shifted by multiples of 2π within the joint limits
        to be nearest).  Without a reference, angles are wrapped to
        ``[−π, π]`` and a singular θ6 is the feasible value nearest 0.
    tcp : optional TCP offset (see :func:`forward_kinematics`).

    Returns
    -------
    IKResult

    Examples
    --------
    >>> q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
    >>> res = solve(forward_kinematics(q))
    >>> len(res.solutions), bool(res.singular.any()), res.reason
    (8, False, None)
    >>> bool(np.any(np.all(np.abs(res.solutions - q) < 1e-12, axis=1)))
    True
    >>> solve(DualQuaternion.from_pose_vector([0.05, 0, 0.3, np.pi / 2, 0, 0])).reason
    'the wrist point is 0.096 m from the base axis, inside the 0.112 m cylinder around it'
    >>> solve(DualQuaternion.from_pose_vector([1.0, 0, 0.3, 0, 0, 0])).reason
    'beyond reach by 0.454 m'
    """
    g = _geometry(robot)
    c = _coefficient_list(pose) if tcp is None else _flange_coefficients(pose, tcp).tolist()
    ref = None if reference is None else _joints(reference, "reference")
    return _solve_core(g, c, ref)


def _solve_core(g, c, ref):
    if ref is None:
        sols, sing, viol, rho, flat, special = _ik_core(g, c, None, False)
        if not special:
            k = len(flat) // 6
            return IKResult(_as_solutions(flat), np.zeros(k, dtype=bool), None if k else _reason(g, viol, rho))
        sols, sing, viol, rho, flat, special = _ik_core(g, c, None)
    else:
        sols, sing, viol, rho, flat, special = _ik_core(g, c, tuple(ref.tolist()))
    rows = []
    flags = []
    seen = set()
    for s, f in zip(sols, sing):
        if s is None:
            continue
        key = tuple(round(v, 12) for v in s)
        if key in seen:
            continue
        seen.add(key)
        rows.append(s)
        flags.append(f)
    if not rows:
        return IKResult(np.zeros((0, 6)), np.zeros(0, dtype=bool), _reason(g, viol, rho))
    sol = np.array(rows)
    flg = np.array(flags, dtype=bool)
    if ref is not None:
        sol = _shift_near(sol, ref, g.limits)
        order = np.argsort(np.linalg.norm(sol - ref, axis=1), kind="stable")
        sol, flg = sol[order], flg[order]
    return IKResult(sol, flg, None)


#: ``struct`` packers of k joint vectors (k ≤ 8), by number of floats: packing the floats into a
#: bytearray viewed by numpy is the cheapest way from a list of floats to a fresh writable array.
_PACK = {6 * k: struct.Struct(f"{6 * k}d").pack for k in range(9)}
_ROW6 = np.dtype((np.float64, (6,)))  # numpy expands the sub-array: frombuffer gives shape (k, 6)
_frombuffer = np.frombuffer


def _as_solutions(flat):
    """A flat list of 6k floats as a writable ndarray (k, 6)."""
    return _frombuffer(bytearray(_PACK[len(flat)](*flat)), _ROW6)


def _shift_near(sol, ref, limits):
    """Each joint shifted by a multiple of 2π to be nearest ``ref`` while staying inside ``limits`` (when possible)."""
    k = np.round((ref - sol) / TWO_PI)
    out = sol + k * TWO_PI
    lo, hi = limits[:, 0], limits[:, 1]
    out = np.where(out > hi, out - TWO_PI, out)
    out = np.where(out < lo, out + TWO_PI, out)
    bad = (out < lo) | (out > hi)
    return np.where(bad, sol, out)


def inverse_kinematics(pose, robot="UR3", near=None, tcp=None):
    """Every joint vector reaching a pose: ndarray (k, 6), k ≤ 8 (k = 0 when unreachable).

    Parameters
    ----------
    pose : DualQuaternion or array_like (8,)
    robot : str or Robot, default "UR3"
    near : array_like (6,), optional
        Reference joints: solutions are sorted by distance to them, shifted
        by 2π multiples to be nearest, and a singular θ6 is taken from them
        (see :func:`solve`).
    tcp : optional TCP offset.

    Examples
    --------
    >>> q = np.array([0.5, -1.2, 1.1, -0.7, 0.9, 0.3])
    >>> sols = inverse_kinematics(forward_kinematics(q), near=q)
    >>> sols.shape, bool(np.abs(sols[0] - q).max() < 1e-12)
    ((8, 6), True)
    """
    if near is None and tcp is None:
        # the fast path: plain floats all the way, one array at the end
        try:
            g = _GEOMETRY[robot]
        except (KeyError, TypeError):
            g = _geometry(robot)
        if type(pose) is DualQuaternion:
            c = pose._c.tolist()
            flat = _ik_core(g, c, None, False, True)  # checks c (unchecked DualQuaternions exist)
        else:
            c = _coefficient_list(pose)
            flat = _ik_core(g, c, None, False)
        if not flat[5]:
            flat = flat[4]
            return _frombuffer(bytearray(_PACK[len(flat)](*flat)), _ROW6)
        return _solve_core(g, c, None).solutions
    return solve(pose, robot, reference=near, tcp=tcp).solutions


# ---------------------------------------------------------------------------
# inverse kinematics: batch (numpy)
# ---------------------------------------------------------------------------

def _flange_poses(poses, tcp):
    """``poses`` (N, 8) as flange poses: checked for shape, the TCP offset taken off (``σ ⊗ tcp*``)."""
    c = np.asarray(poses, dtype=float)
    if c.ndim != 2 or c.shape[1] != 8:
        raise UsageError(f"poses: expected an array of shape (N, 8), got shape {c.shape}")
    off = _tcp_dq(tcp)
    if off is not None:
        c = dq_multiply(c, dq_conjugate(dq_normalize(off)))
    return c


def ik_batch(poses, robot="UR3", tcp=None, reference=None):
    """Inverse kinematics of many poses at once (vectorised numpy).

    Parameters
    ----------
    poses : array_like (N, 8)
        Dual-quaternion coefficients (flange poses, or TCP poses with ``tcp``).
    robot : str or Robot, default "UR3"
    tcp : optional TCP offset.
    reference : array_like (6,) or (N, 6), optional
        Reference joints for wrist-singular poses (θ6 taken from them).

    Returns
    -------
    solutions : ndarray (N, 8, 6)
        The 8 branches (layout in the module docstring), angles in
        ``[−π, π]``; rows where ``valid`` is False hold NaN.
    valid : ndarray (N, 8) of bool

    Notes
    -----
    The regular case is computed for all poses with array operations; poses
    at or near a wrist singularity (and only those) are re-solved one by one
    with the scalar solver, which handles the singular family.

    Examples
    --------
    >>> q = np.array([[0.5, -1.2, 1.1, -0.7, 0.9, 0.3], [0.1, -2.0, 1.5, 0.3, -0.4, 2.0]])
    >>> sols, valid = ik_batch(fk_batch(q))
    >>> valid.sum(axis=1)
    array([8, 8])
    >>> bool(np.abs(fk_batch(sols[valid]) * np.sign(fk_batch(sols[valid])[:, :1]) - np.repeat(fk_batch(q) * np.sign(fk_batch(q)[:, :1]), 8, axis=0)).max() < 1e-12)
    True
    """
    g = _geometry(robot)
    c = _flange_poses(poses, tcp)
    N = c.shape[0]
    ref = None if reference is None else np.broadcast_to(np.asarray(reference, dtype=float), (N, 6))
    sols = np.empty((N, 8, 6))
    valid = np.empty((N, 8), dtype=bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        for start in range(0, N, _CHUNK):
            stop = min(N, start + _CHUNK)
            _ik_chunk(g, c[start:stop], None if ref is None else ref[start:stop],
                      sols[start:stop], valid[start:stop])
    return sols, valid


#: Poses per chunk in the batch kernels: the temporaries stay in the CPU cache.
_CHUNK = 2048
_SIGN2 = np.array([1.0, -1.0])
_ONES6 = np.ones(6)
_SHIFT2 = np.array([0.0, PI])


def _wrap_array(x):
    """Angles wrapped to ``[−π, π]`` (round to the nearest turn)."""
    return x - TWO_PI * np.round(x * (1.0 / TWO_PI))


def _wrist_point(c, d6):
    """The batch kernels' first step: normalised poses, the rotation composed with the fixed quarter
    turn the kernels work in (``q``, a quaternion per pose) and the wrist point p5 (the flange
    position moved d6 back along the wrist-3 axis).

    Returns ``(|r| (n,), normalised coefficients (n, 8), (qw, qx, qy, qz), (p5x, p5y, p5z))``.
    """
    rows = c.T.copy()                                       # contiguous rows: each operation below is faster
    nr = np.sqrt(rows[0] * rows[0] + rows[1] * rows[1] + rows[2] * rows[2] + rows[3] * rows[3])
    rows /= nr
    cn = rows.T
    rw, rx, ry, rz, dw, dx, dy, dz = rows
    tx = 2.0 * (dx * rw - dw * rx - dy * rz + dz * ry)
    ty = 2.0 * (dy * rw - dw * ry + dx * rz - dz * rx)
    tz = 2.0 * (dz * rw - dw * rz - dx * ry + dy * rx)
    qw = _H * (rw + rx)
    qx = _H * (rx - rw)
    qy = _H * (ry - rz)
    qz = _H * (ry + rz)
    p5x = tx + (2.0 * d6) * (qx * qy - qw * qz)
    p5y = ty + d6 * (1.0 - 2.0 * (qx * qx + qz * qz))
    p5z = tz + (2.0 * d6) * (qy * qz + qw * qx)
    return nr, cn, (qw, qx, qy, qz), (p5x, p5y, p5z)


def _wrist_angles(t1, qw, qx, qy, qz):
    """Half of θ5 (``B``), and ``P``, ``Mm`` (θ234 = P + Mm, θ6 = P − Mm) once θ1 is known, with
    ``sin²B``, ``cos²B`` (for the singularity tests); arrays broadcast (one θ1 per pose, or two)."""
    h = 0.5 * t1
    (uw, ux, uy, uz), sB2, cB2, B = _wrist_half(np.cos(h), np.sin(h), qw, qx, qy, qz)
    P = np.arctan2(-uy, uw)
    Mm = np.arctan2(ux, -uz)
    return B, P, Mm, sB2, cB2


def _wrist_half(ch, sh, qw, qx, qy, qz):
    """``u`` = q turned back by θ1 about the base axis, from ``(ch, sh)`` ∝ ``(cos θ1/2, sin θ1/2)``, and
    ``sin²B``, ``cos²B``, ``B = θ5/2`` (``B`` does not depend on the length of ``(ch, sh)``).

    Returns ``((uw, ux, uy, uz), sB2, cB2, B)``.
    """
    uw = ch * qw + sh * qz
    ux = ch * qx + sh * qy
    uy = ch * qy - sh * qx
    uz = ch * qz - sh * qw
    sB2 = ux * ux + uz * uz
    cB2 = uw * uw + uy * uy
    return (uw, ux, uy, uz), sB2, cB2, np.arctan2(np.sqrt(sB2), np.sqrt(cB2))


def _ik_chunk(g, c, ref, out_sols, out_valid):
    """:func:`ik_batch` for one chunk; writes ``out_sols`` (n, 8, 6) and ``out_valid`` (n, 8)."""
    n = c.shape[0]
    d1, a2, a3, d4, d5, d6 = g.d1, g.a2, g.a3, g.d4, g.d5, g.d6
    nr, cn, (qw, qx, qy, qz), (p5x, p5y, p5z) = _wrist_point(c, d6)
    rho2 = p5x * p5x + p5y * p5y
    rho = np.sqrt(rho2)
    ok_rho = rho >= d4 - g.tol
    w = np.sqrt(np.maximum((rho - d4) * (rho + d4), 0.0))
    w[rho - d4 <= g.merge] = 0.0
    vz = p5z - d1
    # θ1 level, (n, 2)
    sw = w[:, None] * _SIGN2
    inv = 1.0 / rho2
    c1 = (p5x * inv)[:, None] * sw - (p5y * (d4 * inv))[:, None]
    s1 = (p5y * inv)[:, None] * sw + (p5x * (d4 * inv))[:, None]
    t1 = np.arctan2(s1, c1)
    B, P, Mm, sB2, cB2 = _wrist_angles(t1, qw[:, None], qx[:, None], qy[:, None], qz[:, None])
    m2 = np.minimum(sB2, cB2)
    tot = sB2 + cB2
    singular = m2 <= (WRIST_SINGULAR * WRIST_SINGULAR) * tot
    nearsing = m2 < _NEAR_SINGULAR2 * tot
    t234 = _wrap_array(P + Mm)
    t6 = _wrap_array(P - Mm)
    s234, c234 = np.sin(t234), np.cos(t234)
    # θ5 level, (n, 2, 2): [i1, i5]
    x4 = sw[:, :, None] - (d5 * s234)[:, :, None] * _SIGN2
    z4 = vz[:, None, None] + (d5 * c234)[:, :, None] * _SIGN2
    L2 = x4 * x4 + z4 * z4
    L = np.sqrt(L2)
    one_minus = (g.S2 - L2) * (1.0 / g.a2a3_2)
    one_plus = (L2 - g.D2) * (1.0 / g.a2a3_2)
    one_minus[g.S - L <= g.merge] = 0.0
    one_plus[L - g.D <= g.merge] = 0.0
    ok3 = (L <= g.S + g.tol) & (L >= g.D - g.tol)
    clamped = ok3 & ((L - g.S > g.merge) | (g.D - L > g.merge) | (d4 - rho > g.merge)[:, None, None])
    c3 = 0.5 * (one_plus - one_minus)
    s3 = np.sqrt(one_minus * one_plus)
    t3 = np.arctan2(s3, c3)
    phi4 = np.arctan2(z4, x4)
    beta = np.arctan2(a3 * s3, a2 + a3 * c3)
    t234b = t234[:, :, None] + _SHIFT2
    # output (n, 2, 2, 2, 6): [i1, i5, i3, joint]
    out = out_sols.reshape(n, 2, 2, 2, 6)
    out[..., 0] = t1[:, :, None, None]
    t2a = _wrap_array(phi4 - beta)
    t2b = _wrap_array(phi4 + beta)
    out[:, :, :, 0, 1] = t2a
    out[:, :, :, 1, 1] = t2b
    out[:, :, :, 0, 2] = t3
    out[:, :, :, 1, 2] = -t3
    out[:, :, :, 0, 3] = _wrap_array(t234b - t2a - t3)
    out[:, :, :, 1, 3] = _wrap_array(t234b - t2b + t3)
    out[..., 4] = ((2.0 * B)[:, :, None] * _SIGN2)[..., None]
    out[..., 5] = _wrap_array(t6[:, :, None] - _SHIFT2)[..., None]
    ok = ok3 & ok_rho[:, None, None] & ~singular[:, :, None]
    vout = out_valid.reshape(n, 2, 2, 2)
    vout[...] = ok[..., None]
    if np.any(clamped & ok):
        # passed a domain check only thanks to its tolerance: keep what reproduces the pose
        check = np.broadcast_to(clamped[..., None], (n, 2, 2, 2)).reshape(n, 8) & out_valid
        rows, cols = np.nonzero(check)
        dp, da = pose_error(fk_batch(out_sols[rows, cols], g.robot), cn[rows])
        bad = np.maximum(dp, da) > VERIFY_TOLERANCE
        out_valid[rows[bad], cols[bad]] = False
        clamp_redo = np.zeros(n, dtype=bool)
        clamp_redo[rows[bad]] = True  # the scalar solver may still place θ234 on the feasible arc
    else:
        clamp_redo = False
    # the few poses needing the scalar treatment: singular, or near-singular with a lost branch
    lost = ~np.all(out_valid, axis=1) if ref is None else True
    redo = (np.any(singular, axis=1) | (np.any(nearsing, axis=1) & ok_rho & lost) | ~np.isfinite(nr)
            | clamp_redo)
    for i in np.flatnonzero(redo):
        ci = cn[i]
        if not np.all(np.isfinite(ci)):
            out_valid[i] = False
            continue
        r_i = None if ref is None else tuple(ref[i].tolist())
        ss = _ik_core(g, ci.tolist(), r_i)[0]
        for k in range(8):
            if ss[k] is not None:
                out_sols[i, k] = ss[k]
                out_valid[i, k] = True
            else:
                out_valid[i, k] = False
    if not out_valid.all():
        out_sols[~out_valid] = np.nan


def ik_branch(poses, branch, robot="UR3", tcp=None, margin=math.radians(2.0), wrapped=True, distances=False):
    """One IK branch of many poses (vectorised): the fast path for following a branch along a path.

    Computes only the branch ``branch`` (0…7, the column of :func:`ik_batch`:
    ``4·i1 + 2·i5 + i3``) with the geometry of :func:`ik_batch`'s regular
    path, about a fifth of its work: the sines and cosines of the
    intermediate angles are formed as products of the quantities they come
    from (half-angle and angle-sum identities), so only the six joint angles
    themselves cost an ``arctan2``.  A pose is ``clear`` when that branch
    exists and the pose is at least ``margin`` away from every singularity
    the branch could meet there: the wrist (``|sin θ5| ≥ sin margin``), the
    elbow (``|sin θ3| ≥ sin margin``) and the shoulder (the two θ1 branches
    at least ``2·margin`` apart).  There, no other branch is nearer than
    about ``2·margin`` [rad] to this one, so a follower that moves in
    smaller steps stays on it; elsewhere use :func:`ik_batch`.

    Parameters
    ----------
    poses : array_like (N, 8)
        Dual-quaternion coefficients (flange poses, or TCP poses with ``tcp``).
    branch : int
        0…7.
    robot : str or Robot, default "UR3"
    tcp : optional TCP offset.
    margin : float
        Distance from the singularities [rad] below which a pose is not clear.
    wrapped : bool
        False: θ4 and θ6 are not wrapped to ``[−π, π]`` (the same angles
        mod 2π, within ``[−4π, 4π]``, a little cheaper) for a caller that
        makes them continuous.
    distances : bool
        Also return the distances to the three singularities.

    Returns
    -------
    joints : ndarray (N, 6)
        The branch's solution, angles in ``[−π, π]`` (NaN where it does not exist).
    clear : ndarray (N,) of bool
    singular_distances : ndarray (N, 3), only with ``distances=True``
        Per pose, on this branch: the wrist point's distance outside the
        shoulder-singular cylinder (radius d4 about the base axis) [m]; the
        wrist point's distance from the stretched or folded elbow (shoulder
        to wrist-1 distance from ``|a2| + |a3|`` or ``||a2| − |a3||``) [m];
        θ5's distance from 0 mod π [rad].  NaN where the branch does not
        exist.

    Examples
    --------
    >>> q = np.array([[0.5, -1.2, 1.1, -0.7, 0.9, 0.3], [0.5, -1.2, 1.1, -0.7, 0.01, 0.3]])
    >>> sols, valid = ik_batch(fk_batch(q))
    >>> k = int(np.argmin(np.abs(sols[0] - q[0]).max(axis=1)))      # the branch of q[0]
    >>> joints, clear, dist = ik_branch(fk_batch(q), k, distances=True)
    >>> bool(np.abs(joints[0] - q[0]).max() < 1e-12), clear.tolist()   # the second: 0.6° from the wrist singularity
    (True, [True, False])
    >>> dist[1].round(4).tolist()         # 266 mm outside the shoulder cylinder, 67 mm from the stretched elbow
    [0.2664, 0.0671, 0.01]
    """
    rows, clear, dist_rows = ik_branch_rows(poses, branch, robot, tcp, margin, wrapped, distances)
    return (rows.T, clear, dist_rows.T) if distances else (rows.T, clear)


def ik_branch_rows(poses, branch, robot="UR3", tcp=None, margin=math.radians(2.0), wrapped=True, distances=False):
    """:func:`ik_branch` with joint-major results: ``(joints (6, N), clear (N,), distances (3, N) or None)``.

    The same numbers as :func:`ik_branch` (which returns the transposes),
    one row per joint: per-joint operations along a path (differences,
    cumulative sums, ranges) are several times faster on rows than on the
    columns of an ``(N, 6)`` array.

    >>> q = np.array([0.5, -1.2, 1.1, -0.7, 0.9, 0.3])
    >>> rows, clear, dist = ik_branch_rows(fk_batch(q)[None], 4, distances=True)   # the branch of q
    >>> rows.shape, bool(np.abs(rows[:, 0] - q).max() < 1e-12), clear.tolist(), dist.shape
    ((6, 1), True, [True], (3, 1))
    """
    if not (isinstance(branch, (int, np.integer)) and 0 <= int(branch) < 8):
        raise UsageError(f"branch: expected an integer 0…7, got {branch!r}")
    g = _geometry(robot)
    c = _flange_poses(poses, tcp)
    i1, i5, i3 = int(branch) >> 2, (int(branch) >> 1) & 1, int(branch) & 1
    n = c.shape[0]
    out = np.empty((6, n))
    clear = np.empty(n, dtype=bool)
    dist = np.empty((3, n)) if distances else None
    with np.errstate(invalid="ignore", divide="ignore"):
        for start in range(0, n, _CHUNK):
            stop = min(n, start + _CHUNK)
            _ik_branch_chunk(g, c[start:stop], i1, i5, i3, margin, wrapped, out[:, start:stop], clear[start:stop],
                             None if dist is None else dist[:, start:stop])
    return out, clear, dist


def _ik_branch_chunk(g, c, i1, i5, i3, margin, wrapped, out, clear, dist):
    """:func:`ik_branch_rows` for one chunk: writes ``out`` (6, n), ``clear`` (n,) and, unless None, ``dist`` (3, n).

    The geometry of :func:`_ik_chunk`'s regular path for one branch.  Where
    that takes an angle only to use its sine and cosine (θ1/2, θ234, φ4 ∓ β),
    here the sine and cosine are products of the quantities the angle came
    from, so the six ``arctan2`` are the joint angles (θ5 as twice ``B``).
    """
    d1, a2, a3, d4, d5, d6 = g.d1, g.a2, g.a3, g.d4, g.d5, g.d6
    nr, cn, (qw, qx, qy, qz), (p5x, p5y, p5z) = _wrist_point(c, d6)
    rho2 = p5x * p5x + p5y * p5y
    w2 = rho2 - d4 * d4
    w = np.sqrt(w2)                                   # NaN inside the shoulder cylinder
    vz = p5z - d1
    sw = w if i1 == 0 else -w
    inv = 1.0 / rho2
    c1 = (p5x * sw - p5y * d4) * inv
    s1 = (p5y * sw + p5x * d4) * inv
    out[0] = np.arctan2(s1, c1)
    # (cos θ1/2, sin θ1/2) times a factor: (1 + c1, s1) + sgn(s1)·(s1, 1 − c1) is that times 2(cos θ1/2 + |sin θ1/2|)
    # ≥ 2 (sums of non-negative terms: no cancellation).  Everything below is a ratio of products of two of
    # u's components, in which the factor cancels.
    sg = np.copysign(1.0, s1)
    ch = (1.0 + c1) + sg * s1
    sh = s1 + sg * (1.0 - c1)
    (uw, ux, uy, uz), sB2, cB2, B = _wrist_half(ch, sh, qw, qx, qy, qz)      # θ5 = ±2B
    # θ234 = P + M and θ6 = P − M with e^{iP} ∝ (uw, −uy), e^{iM} ∝ (−uz, ux), both products of length √(sB2·cB2)
    xy, wz, yz, wx = ux * uy, uw * uz, uy * uz, uw * ux
    c234u, s234u = xy - wz, yz + wx
    t6 = np.arctan2(yz - wx, -(wz + xy))
    m = np.sqrt(sB2 * cB2)
    inv_m = 1.0 / m
    sign5 = 1.0 if i5 == 0 else -1.0
    x4 = sw - (sign5 * d5) * (s234u * inv_m)
    z4 = vz + (sign5 * d5) * (c234u * inv_m)
    L2 = x4 * x4 + z4 * z4
    one_minus = (g.S2 - L2) * (1.0 / g.a2a3_2)
    one_plus = (L2 - g.D2) * (1.0 / g.a2a3_2)
    c3 = 0.5 * (one_plus - one_minus)
    s3 = np.sqrt(one_minus * one_plus)                # NaN beyond the stretched or folded elbow
    t3 = np.arctan2(s3, c3)
    # θ2 = φ4 ∓ β with e^{iφ4} ∝ (x4, z4), e^{iβ} ∝ (a2 + a3 c3, a3 s3)
    bx, by = a2 + a3 * c3, a3 * s3
    if i3 == 0:
        t2 = np.arctan2(z4 * bx - x4 * by, x4 * bx + z4 * by)
        out[2] = t3
    else:
        t2 = np.arctan2(z4 * bx + x4 * by, x4 * bx - z4 * by)
        out[2] = -t3
    out[1] = t2
    t4 = np.arctan2(s234u, c234u) - t2 - out[2]
    if i5:
        t4 += PI
        t6 -= PI
    out[3] = _wrap_array(t4) if wrapped else t4
    out[4] = (2.0 * sign5) * B
    out[5] = _wrap_array(t6) if wrapped else t6
    sm = math.sin(margin)
    finite = np.isfinite(_ONES6 @ out)                       # a NaN in any joint (angles are bounded: no overflow)
    sin5 = 2.0 * m / (sB2 + cB2)                             # |sin θ5| = |sin 2B|
    np.logical_and(finite, sin5 >= sm, out=clear)            # wrist
    clear &= s3 * s3 >= sm * sm * (c3 * c3 + s3 * s3)        # elbow: |sin θ3| ≥ sin margin
    clear &= w >= d4 * math.tan(margin)                      # shoulder: asin(d4/ρ) branches ≥ 2·margin apart
    if dist is not None:
        rho = np.sqrt(rho2)
        L = np.sqrt(L2)
        dist[0] = w2 / (rho + d4)                           # ρ − d4 without cancellation
        dist[1] = np.minimum((g.S2 - L2) / (g.S + L), (L2 - g.D2) / (L + g.D))
        dist[2] = np.minimum(2.0 * B, PI - 2.0 * B)
        dist[:, ~finite] = np.nan
    if not finite.all():
        out[:, ~finite] = np.nan


#: :func:`ik_regular` leaves a pose to the scalar solver when it lies within this × reach (m) of a domain
#: limit (the shoulder cylinder, the stretched or folded elbow: 10 × DOMAIN_TOLERANCE, the widest band in
#: which the scalar solver treats a pose specially), or when ``(sin θ5 / 2)²`` is below
#: ``(2 NEAR_SINGULAR)²``: far more than the rounding by which the vectorised and the scalar arithmetic differ.
REGULAR_MARGIN = 1e-8


def ik_regular(poses, robot="UR3"):
    """Which flange poses the scalar IK solves on its regular path alone, and how many solutions they have.

    A vectorised mirror of the decisions of the scalar solver (:func:`solve`)
    without its angles: for each pose, whether every branch is clear of the
    special cases (shoulder double root or clamp, wrist singular or near it,
    elbow stretched, folded or clamped) by :data:`REGULAR_MARGIN`, and the
    number of solutions (0, 2, 4, 6 or 8).  For a regular pose the scalar
    solver's solutions are exactly that many distinct regular branches, none
    singular, so a batch planner can trust the count and leave only the
    other poses to :func:`solve`.

    Parameters
    ----------
    poses : array_like (N, 8)
        Flange poses (dual-quaternion coefficients, unit within rounding).
    robot : str or Robot, default "UR3"

    Returns
    -------
    regular : ndarray (N,) of bool
    count : ndarray (N,) of int
        Meaningful where ``regular``.

    Examples
    --------
    >>> q = np.array([[0.5, -1.2, 1.1, -0.7, 0.9, 0.3], [0.5, -1.2, 1.1, -0.7, 0.0, 0.3]])
    >>> regular, count = ik_regular(fk_batch(q))
    >>> regular.tolist(), int(count[0])
    ([True, False], 8)
    """
    g = _geometry(robot)
    c = np.asarray(poses, dtype=float)
    if c.ndim != 2 or c.shape[1] != 8:
        raise UsageError(f"poses: expected an array of shape (N, 8), got shape {c.shape}")
    regular = np.empty(c.shape[0], dtype=bool)
    count = np.empty(c.shape[0], dtype=np.int64)
    with np.errstate(all="ignore"):
        for start in range(0, c.shape[0], _CHUNK):
            stop = start + _CHUNK
            regular[start:stop], count[start:stop] = _ik_regular_chunk(g, c[start:stop])
    return regular, count


def _ik_regular_chunk(g, c):
    """:func:`ik_regular` for one chunk: the quantities of :func:`_ik_core`'s regular path, vectorised."""
    d1, a2, a3, d4, d5, d6x2, S2, D2, e0, sk, A2, a3s, L_lo2, L_hi2, tol, merge, S, D = g.fast
    margin = REGULAR_MARGIN * g.robot.reach
    rw, rx, ry, rz, dw, dx, dy, dz = c.T
    inv = 1.0 / np.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    rw, rx, ry, rz = rw * inv, rx * inv, ry * inv, rz * inv
    two = 2.0 * inv
    tx = two * (dx * rw - dw * rx - dy * rz + dz * ry)
    ty = two * (dy * rw - dw * ry + dx * rz - dz * rx)
    tz = two * (dz * rw - dw * rz - dx * ry + dy * rx)
    h02 = rx * rz + rw * ry
    h12 = ry * rz - rw * rx
    h22 = 0.5 - rx * rx - ry * ry
    p5x = tx - d6x2 * h02
    p5y = ty - d6x2 * h12
    p5z = tz - d6x2 * h22
    rho2 = p5x * p5x + p5y * p5y
    rho = np.sqrt(rho2)
    regular = rho - d4 > margin                      # NaN: not regular
    w = np.sqrt((rho - d4) * (rho + d4))
    vz = p5z - d1
    px = p5x / rho2
    py = p5y / rho2
    count = np.zeros(c.shape[0], dtype=np.int64)
    lo = D + margin
    hi = S - margin
    for sw in (w, -w):
        c1 = px * sw - py * d4
        s1 = py * sw + px * d4
        ax = c1 * h02 + s1 * h12
        hyp2 = ax * ax + h22 * h22
        regular &= hyp2 >= (2.0 * NEAR_SINGULAR) ** 2
        k = d5 / np.sqrt(hyp2)
        ds = k * h22
        dc = k * ax
        for sign in (1.0, -1.0):
            x4 = sw + sign * ds
            z4 = vz - sign * dc
            L = np.sqrt(x4 * x4 + z4 * z4)
            inside = (L > lo) & (L < hi)
            regular &= inside | (L > S + margin) | (L < D - margin)
            count += 2 * inside
    return regular, count


# ---------------------------------------------------------------------------
# choosing one solution, configurations
# ---------------------------------------------------------------------------

def choose(solutions, reference, limits=None, snap=CHOOSE_SNAP):
    """The joint vector closest to ``reference`` among the solutions and their 2π-shifted equivalents within the limits.

    Parameters
    ----------
    solutions : array_like (k, 6)
    reference : array_like (6,)
        E.g. the joints recorded with the pose, or the previous pose's joints.
    limits : array_like (6, 2), Robot or model name, optional
        Joint limits ``[lower, upper]`` (rad); default ±2π.
    snap : float
        Candidates up to :data:`LIMIT_SLACK` beyond a limit are clipped onto
        it.  If the best candidate is within ``snap`` rad (every joint) of the
        reference, the reference itself is returned, so that a pose recorded
        and replayed unchanged comes back to exactly the recorded joints.

    Returns
    -------
    ndarray (6,)

    Raises
    ------
    UnreachableError
        With reason ``"outside the joint limits"`` when no candidate fits.

    Examples
    --------
    >>> choose([[3.0, 0, 0, 0, 0, 0], [0.1, 0, 0, 0, 0, 0]], [-6.0, 0, 0, 0, 0, 0]).round(6) + 0.0
    array([-6.183185,  0.      ,  0.      ,  0.      ,  0.      ,  0.      ])
    >>> choose([[0.1, 0, 0, 0, 0, 0]], [0, 0, 0, 0, 0, 0], limits=[[-0.05, 0.05]] * 6)
    Traceback (most recent call last):
    ...
    ur3dq.errors.UnreachableError: no inverse-kinematics solution lies within the joint limits
    """
    sol = np.asarray(solutions, dtype=float).reshape(-1, 6)
    ref = _joints(reference, "reference")
    if limits is None:
        lim = np.array([[-TWO_PI, TWO_PI]] * 6)
    elif isinstance(limits, str) or hasattr(limits, "joint_limits"):
        lim = get_robot(limits).joint_limits
    else:
        lim = np.asarray(limits, dtype=float).reshape(6, 2)
    lo, hi = lim[:, 0], lim[:, 1]
    eps = LIMIT_SLACK
    best = None
    best_d = math.inf
    for s in sol:
        if not np.all(np.isfinite(s)):
            continue
        # per joint: the shift nearest to the reference that lies within the limits (separable)
        k = np.round((ref - s) / TWO_PI)
        cands = s + (k[None, :] + np.array([-1.0, 0.0, 1.0])[:, None]) * TWO_PI  # (3, 6)
        inside = (cands >= lo - eps) & (cands <= hi + eps)
        dist = np.where(inside, np.abs(cands - ref), np.inf)
        j = np.argmin(dist, axis=0)
        dj = dist[j, np.arange(6)]
        if not np.all(np.isfinite(dj)):
            # the nearest shifts were outside; try any shift that fits
            m_lo = np.ceil((lo - eps - s) / TWO_PI)
            m_hi = np.floor((hi + eps - s) / TWO_PI)
            if np.any(m_lo > m_hi):
                continue
            cand = s + np.clip(k, m_lo, m_hi) * TWO_PI
        else:
            cand = cands[j, np.arange(6)]
        cand = np.clip(cand, lo, hi)
        d = float(np.linalg.norm(cand - ref))
        if d < best_d:
            best_d, best = d, cand
    if best is None:
        raise UnreachableError("no inverse-kinematics solution lies within the joint limits",
                               reason="outside the joint limits")
    if np.max(np.abs(best - ref)) <= snap:
        return ref.copy()
    return best


def configuration(q, robot="UR3"):
    """The IK branch of a joint vector: shoulder, elbow and wrist.

    Definitions (see the module docstring for the branch layout):

    * shoulder ``"left"`` when the wrist-2 point lies on the ``−x`` side of
      the arm plane (``v_x < 0``, branch i1 = 1, as at the zero pose, where
      the d4 offset is on the left looking from the base along the arm),
      ``"right"`` otherwise;
    * elbow ``"up"`` when θ3 and ``v_x`` have opposite signs (the elbow
      above the shoulder–wrist line for the usual left shoulder, θ3 > 0),
      ``"down"`` otherwise (θ3 = 0 counts as up);
    * wrist ``"not flipped"`` for θ5 ∈ [0, π] (mod 2π, branch i5 = 0),
      ``"flipped"`` otherwise.

    >>> configuration([0.5, -1.2, 1.1, -0.7, 0.9, 0.3])
    {'shoulder': 'left', 'elbow': 'up', 'wrist': 'not flipped'}
    """
    rob = get_robot(robot)
    qa = _joints(q)
    c = fk_batch(qa, rob)
    g = _geometry(rob)
    r = c[:4]
    # wrist-2 point, then v_x = c1 p5x + s1 p5y
    from ur3dq.dualquat import dq_translation

    t = dq_translation(c)
    qrot = np.array([_H * (r[0] + r[1]), _H * (r[1] - r[0]), _H * (r[2] - r[3]), _H * (r[2] + r[3])])
    p5 = t + g.d6 * quat_rotate(qrot, [0.0, 1.0, 0.0])
    vx = math.cos(qa[0]) * p5[0] + math.sin(qa[0]) * p5[1]
    t3 = float(wrap_angle(qa[2]))
    t5 = float(wrap_angle(qa[4]))
    shoulder = "left" if vx < 0 else "right"
    elbow = "up" if (t3 == 0 or (t3 > 0) == (vx < 0)) else "down"
    wrist = "not flipped" if t5 >= 0 or t5 == -PI else "flipped"
    return {"shoulder": shoulder, "elbow": elbow, "wrist": wrist}
