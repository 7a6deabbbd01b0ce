"""Cartesian paths between two poses: straight lines (movel) and screws (ScLERP).

Conventions
-----------
* Poses are unit dual quaternions ``rw rx ry rz dw dx dy dz`` (numpy
  ``(8,)``, batches ``(N, 8)``) of the TCP in the robot's base frame;
  positions in metres, angles in radians.
* ``s`` is the path parameter in ``[0, 1]`` (0: start pose, 1: end pose).
* ``kind`` is ``"l"`` (URScript ``movel``: TCP position linear in ``s``,
  orientation by slerp on the shorter arc) or ``"s"`` (screw motion:
  ScLERP ``σ0 ⊗ (σ0* ⊗ σ1)^s`` on the shorter screw).  Both move at
  constant speed in ``s``: the TCP position and the rotation angle change
  proportionally to ``s``.
* Signs: ``σ`` and ``−σ`` are the same pose.  The samples start with the
  start pose's sign and are sign continuous; the end pose is returned in
  the sign the path arrives with, i.e. ``end`` itself, or ``−end`` (exact
  negation, the same pose) when ``start`` and ``end`` lie in opposite
  hemispheres (``r0·r1 < 0``).  At ``s = 0`` and ``s = 1`` the inputs are
  copied bit for bit (up to that sign).

Geometry (kinematics.md, cartesian-and-files.md §3.1): a line keeps the TCP
on the chord; a screw moves it on a helix about the screw axis, which bows
off the chord by ``L/2·tan(θ/4)`` for a chord ``L`` with a rotation ``θ``
about an axis perpendicular to the motion (0.3 m with 90°: 62 mm; see
:func:`chord_deviation`).
"""

from __future__ import annotations

import math

import numpy as np

from ur3dq.errors import UsageError

__all__ = [
    "KINDS",
    "chord_deviation",
    "distance_to_path",
    "line_poses",
    "path_lengths",
    "poses",
    "sample_parameters",
    "sampled",
    "screw_poses",
    "uniform_parameters",
]

#: The Cartesian kinds of move: ``"l"`` straight line + slerp, ``"s"`` screw (ScLERP).
KINDS = ("l", "s")

#: Default sample spacing of :func:`sample_parameters`: 1 mm of TCP travel, 0.5° of rotation.
MAX_STEP = 1e-3
MAX_ANGLE = math.radians(0.5)

#: A relative rotation with ``sin(θ/2)`` at or below this is none (θ = 0): its axis, ``v / sin(θ/2)`` of
#: subnormal ``v``, would not be unit, and ``sin(sθ/2)/sin(θ/2)`` noise (hypothesis found θ = 1e-323).
_TINY_HALF = 1e-150


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------

def _pose(value, name):
    arr = np.asarray(value, dtype=float)
    if arr.shape != (8,) or not np.isfinite(arr).all():
        raise UsageError(f"{name}: expected 8 finite coefficients (rw rx ry rz dw dx dy dz), got {value!r}")
    return arr


def _parameters(s):
    arr = np.asarray(s, dtype=float).reshape(-1)
    if arr.size and not (arr.min() >= 0.0 and arr.max() <= 1.0):     # NaN fails too
        raise UsageError("s: expected path parameters in [0, 1]")
    return arr


def _kind(kind):
    if kind not in KINDS:
        raise UsageError(f"unknown kind of Cartesian move {kind!r}; known kinds: l (line), s (screw)")
    return kind


def _aligned_end(start, end):
    """``end`` or ``−end``, whichever is on the start's side (``r0·r1 >= 0``): the shorter arc/screw."""
    return -end if float(np.dot(start[:4], end[:4])) < 0.0 else end


def _position(c):
    """Translation (3,) of one unit dual quaternion (8,): ``t = 2 d ⊗ r*`` (plain floats, no array checks)."""
    rw, rx, ry, rz, dw, dx, dy, dz = c.tolist() if isinstance(c, np.ndarray) else (float(v) for v in c)
    return np.array([2.0 * (dx * rw - dw * rx - dy * rz + dz * ry),
                     2.0 * (dy * rw - dw * ry + dx * rz - dz * rx),
                     2.0 * (dz * rw - dw * rz - dx * ry + dy * rx)])


def _quat_product(a, b):
    """Hamilton product ``a ⊗ b`` (4,) of two quaternions (plain floats)."""
    aw, ax, ay, az = a.tolist() if isinstance(a, np.ndarray) else (float(v) for v in a)
    bw, bx, by, bz = b.tolist() if isinstance(b, np.ndarray) else (float(v) for v in b)
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def _relative_rotation(r0, r1):
    """``r0* ⊗ r1`` (4,) of two quaternions (plain floats)."""
    w, x, y, z = r0.tolist() if isinstance(r0, np.ndarray) else (float(v) for v in r0)
    return _quat_product((w, -x, -y, -z), r1)


def _rotation_parts(rel_r):
    """Angle θ ∈ [0, π] and unit axis (3,) of a relative rotation with ``w >= 0`` (axis x for θ = 0)."""
    v = rel_r[1:]
    sin_half = math.hypot(*v.tolist())          # no underflow for tiny angles (a plain √(v·v) loses digits below 1e-154)
    if sin_half <= _TINY_HALF:
        return 0.0, 0.0, np.array([1.0, 0.0, 0.0])
    theta = 2.0 * math.atan2(sin_half, rel_r[0])
    return theta, sin_half, v / sin_half


def _half_ratio(s, theta, sin_half):
    """``sin(sθ/2) / sin(θ/2)`` (→ ``s`` as θ → 0), arrays of ``s``."""
    if sin_half == 0.0:
        return s.copy()
    return np.sin(0.5 * theta * s) / sin_half


def _combination(basis, theta, s, start, end, sin_half=None, uniform=False):
    """Poses (N, 8) ``[c, sn, s·c, s·sn] @ basis`` with ``c, sn = cos, sin(sθ/2)``; the ends copied exactly.

    Both kinds of path are such a combination: one ``(N, 4) @ (4, 8)``
    product; a screw (``basis`` (5, 8), ``sin_half`` given) adds the term
    ``sin(sθ/2) / sin(θ/2)``.  ``uniform``: ``s`` is from
    :func:`uniform_parameters` (0 first, 1 last, and only there).
    """
    half = (0.5 * theta) * s
    terms = np.empty((s.size, basis.shape[0]))
    np.cos(half, out=terms[:, 0])
    np.sin(half, out=terms[:, 1])
    np.multiply(s, terms[:, 0], out=terms[:, 2])
    np.multiply(s, terms[:, 1], out=terms[:, 3])
    if sin_half is not None:
        terms[:, 4] = terms[:, 1] / sin_half if sin_half > 0.0 else s
    out = terms @ basis
    if uniform:
        out[0], out[-1] = start, end
        return out
    return _copy_ends(out, s, start, end)


def _copy_ends(out, s, start, end):
    out[s == 0.0] = start
    out[s == 1.0] = end
    return out


# ---------------------------------------------------------------------------
# interpolation
# ---------------------------------------------------------------------------

def line_poses(start, end, s):
    """Poses of a URScript ``movel``: TCP position linear in ``s``, orientation by slerp.

    Parameters
    ----------
    start, end : array_like (8,)
        Unit dual quaternions of the TCP in the base frame.
    s : array_like (N,)
        Path parameters in ``[0, 1]``.

    Returns
    -------
    ndarray (N, 8)
        ``p(s) = p0 + s (p1 − p0)``, ``r(s) = r0 ⊗ (r0* ⊗ r1)^s`` on the
        shorter arc; unit to rounding, sign continuous from ``start``.  At
        ``s = 0``/``1`` exactly ``start``/``end`` (``−end`` if ``r0·r1 < 0``).

    Examples
    --------
    A 0.2 m move along x with a 90° turn about z, halfway:

    >>> from ur3dq.dualquat import dq_from_pose_vector, dq_to_pose_vector
    >>> a = dq_from_pose_vector([0, 0, 0, 0, 0, 0])
    >>> b = dq_from_pose_vector([0.2, 0, 0, 0, 0, np.pi / 2])
    >>> [round(float(x), 9) + 0.0 for x in dq_to_pose_vector(line_poses(a, b, [0.5])[0])]
    [0.1, 0.0, 0.0, 0.0, 0.0, 0.785398163]
    """
    start, end = _ends(start, end)
    return _line_poses(start, end, _parameters(s), _line_rotation(start, end))


def _line_rotation(start, end):
    """(θ, sin(θ/2), axis) of the relative rotation ``r0* ⊗ r1`` of a line (ends from :func:`_ends`)."""
    return _rotation_parts(_relative_rotation(start[:4], end[:4]))


def _line_poses(start, end, s, rotation, uniform=False):
    """:func:`line_poses` of checked ends and parameters, ``rotation`` from :func:`_line_rotation`."""
    theta, sin_half, axis = rotation
    r0 = start[:4]
    p0, p1 = _position(start), _position(end)
    # r(s) = cos(sθ/2)·r0 + sin(sθ/2)·(r0 ⊗ n) and p(s) = p0 + s·Δp: d(s) = ½ p(s) ⊗ r(s)
    rn = _quat_product(r0, np.array([0.0, *axis]))
    q0 = np.array([0.0, *p0])
    dq = np.array([0.0, *(p1 - p0)])
    basis = np.zeros((4, 8))
    basis[0, :4], basis[1, :4] = r0, rn
    basis[0, 4:] = 0.5 * _quat_product(q0, r0)
    basis[1, 4:] = 0.5 * _quat_product(q0, rn)
    basis[2, 4:] = 0.5 * _quat_product(dq, r0)
    basis[3, 4:] = 0.5 * _quat_product(dq, rn)
    return _combination(basis, theta, s, start, end, uniform=uniform)


def _screw_relative(start, end):
    """(θ, sin(θ/2), axis n, t_par (3,), t_perp (3,)) of ``σ0* ⊗ σ1`` on the shorter screw (relative frame)."""
    rw, rx, ry, rz, dw, dx, dy, dz = start.tolist()
    rel = np.empty(8)                           # (r0*, d0*) ⊗ (r1, d1) = (r0* ⊗ r1, r0* ⊗ d1 + d0* ⊗ r1), plain floats
    rel[:4] = _quat_product((rw, -rx, -ry, -rz), end[:4])
    rel[4:] = _quat_product((rw, -rx, -ry, -rz), end[4:]) + _quat_product((dw, -dx, -dy, -dz), end[:4])
    if rel[0] < 0.0:
        rel = -rel
    theta, sin_half, axis = _rotation_parts(rel[:4])
    t = _position(rel)
    t_par = float(np.dot(t, axis)) * axis
    return theta, sin_half, axis, t_par, t - t_par


def _screw_translations(s, theta, sin_half, axis, t_par, t_perp):
    """Translations ``(N, 3)`` of ``(σ0* ⊗ σ1)^s`` in the start frame.

    The perpendicular part is ``(I − R(sθ))(I − R(θ))⁻¹ t⊥``; in the plane
    ⟂ n that is ``sin(sθ/2)/sin(θ/2)`` times ``t⊥`` turned by ``(s − 1)θ/2``:
    no cotangent, exact and stable for pure translations and tiny angles.
    """
    k = _half_ratio(s, theta, sin_half)
    phi = 0.5 * (s - 1.0) * theta
    n_x_t = np.cross(axis, t_perp)
    perp = k[:, None] * (np.cos(phi)[:, None] * t_perp + np.sin(phi)[:, None] * n_x_t)
    return s[:, None] * t_par + perp


def screw_poses(start, end, s):
    """Poses of the screw motion (ScLERP) ``σ0 ⊗ (σ0* ⊗ σ1)^s``.

    Parameters
    ----------
    start, end : array_like (8,)
        Unit dual quaternions of the TCP in the base frame.
    s : array_like (N,)
        Path parameters in ``[0, 1]``.

    Returns
    -------
    ndarray (N, 8)
        Constant screw: rotation angle ``sθ`` about a fixed axis, translation
        along it ``s·d``; the TCP moves on a helix (a line for a pure
        translation).  Shorter screw (``σ0* ⊗ σ1`` taken with ``w >= 0``);
        unit to rounding, sign continuous; ends as in :func:`line_poses`.

    Examples
    --------
    0.3 m along x with 90° about z: halfway the TCP is 62 mm off the chord
    (``0.15·tan 22.5°``), turned 45°:

    >>> from ur3dq.dualquat import dq_from_pose_vector, dq_to_pose_vector
    >>> a = dq_from_pose_vector([0, 0, 0, 0, 0, 0])
    >>> b = dq_from_pose_vector([0.3, 0, 0, 0, 0, np.pi / 2])
    >>> np.round(dq_to_pose_vector(screw_poses(a, b, [0.5])[0]), 6) + 0.0
    array([ 0.15    , -0.062132,  0.      ,  0.      ,  0.      ,  0.785398])
    """
    start, end = _ends(start, end)
    return _screw_poses(start, end, _parameters(s), _screw_relative(start, end))


def _screw_poses(start, end, s, screw, uniform=False):
    """:func:`screw_poses` of checked ends and parameters, ``screw`` from :func:`_screw_relative`."""
    theta, sin_half, axis, t_par, t_perp = screw
    # (σ0* ⊗ σ1)^s = (c + sn·n, k·W + ½ s·c·t∥ − ½ s·sn·d) with c, sn = cos, sin(sθ/2), k = sn / sin(θ/2)
    # (→ s as θ → 0), d = t·n and W = ½ (cos(θ/2)·t⊥ + sin(θ/2)·t × n) (sin(θ/2) times the screw's moment):
    # σ0 ⊗ (σ0* ⊗ σ1)^s is a fixed combination of c, sn, s·c, s·sn and k, none of them large
    r0, d0 = start[:4], start[4:]
    n = np.array([0.0, *axis])
    rn = _quat_product(r0, n)
    d = float(np.dot(t_par, axis))
    tx, ty, tz = (t_par + t_perp).tolist()
    nx, ny, nz = axis.tolist()
    t_cross_n = np.array([ty * nz - tz * ny, tz * nx - tx * nz, tx * ny - ty * nx])
    moment = 0.5 * (math.cos(0.5 * theta) * t_perp + sin_half * t_cross_n)
    basis = np.zeros((5, 8))
    basis[0, :4], basis[0, 4:] = r0, d0
    basis[1, :4], basis[1, 4:] = rn, _quat_product(d0, n)
    basis[2, 4:] = (0.5 * d) * rn
    basis[3, 4:] = (-0.5 * d) * r0
    basis[4, 4:] = _quat_product(r0, np.array([0.0, *moment]))
    return _combination(basis, theta, s, start, end, sin_half, uniform)


def poses(start, end, s, kind):
    """:func:`line_poses` (``kind="l"``) or :func:`screw_poses` (``kind="s"``): ndarray (N, 8).

    >>> poses([1, 0, 0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0.05, 0, 0], [0.5], "s")[0].round(12) + 0.0
    array([1.   , 0.   , 0.   , 0.   , 0.   , 0.025, 0.   , 0.   ])
    """
    return line_poses(start, end, s) if _kind(kind) == "l" else screw_poses(start, end, s)


# ---------------------------------------------------------------------------
# lengths, sampling, deviation
# ---------------------------------------------------------------------------

def path_lengths(start, end, kind):
    """TCP path length [m] and rotation angle [rad] of a segment.

    Parameters
    ----------
    start, end : array_like (8,)
    kind : {"l", "s"}

    Returns
    -------
    (float, float)
        ``"l"``: ``|p1 − p0|`` and the slerp angle.  ``"s"``: the TCP's arc
        length along the helix, ``√(|t∥|² + (|t⊥|·(θ/2)/sin(θ/2))²)`` (every
        point of the body moves at constant speed), and the screw angle θ.
        Exactly ``(0.0, 0.0)`` for the same pose.

    Examples
    --------
    A quarter circle of chord 0.3 m is ``0.3·(π/4)/sin(π/4)`` = 0.3332 m long:

    >>> from ur3dq.dualquat import dq_from_pose_vector
    >>> a = dq_from_pose_vector([0, 0, 0, 0, 0, 0])
    >>> b = dq_from_pose_vector([0.3, 0, 0, 0, 0, np.pi / 2])
    >>> [round(x, 6) for x in path_lengths(a, b, "l")], [round(x, 6) for x in path_lengths(a, b, "s")]
    ([0.3, 1.570796], [0.333216, 1.570796])
    """
    start, end = _ends(start, end)
    return _lengths(start, end, _kind(kind), _relative(start, end, kind))


def _ends(start, end):
    """Checked ends (8,), ``end`` on the start's side (:func:`_aligned_end`)."""
    start = _pose(start, "start")
    return start, _aligned_end(start, _pose(end, "end"))


def _relative(start, end, kind):
    """The relative motion of a segment: :func:`_line_rotation` or :func:`_screw_relative`."""
    return _line_rotation(start, end) if kind == "l" else _screw_relative(start, end)


def _lengths(start, end, kind, relative):
    """:func:`path_lengths` of checked ends, ``relative`` from :func:`_relative`."""
    if np.array_equal(start, end):
        return 0.0, 0.0                         # the same pose: exactly 0 (the relative rotation would round)
    if kind == "l":
        return float(np.linalg.norm(_position(end) - _position(start))), relative[0]
    theta, sin_half, _, t_par, t_perp = relative
    stretch = 1.0 if sin_half == 0.0 else 0.5 * theta / sin_half
    return float(math.hypot(np.linalg.norm(t_par), np.linalg.norm(t_perp) * stretch)), theta


def sampled(start, end, kind, max_step=MAX_STEP, max_angle=MAX_ANGLE):
    """A segment sampled for checking: ``(s (N,), poses (N, 8), length, angle)`` in one pass.

    The same as :func:`sample_parameters`, :func:`poses` of them and
    :func:`path_lengths`, with the ends checked and the relative motion
    computed once (for a checker that samples many short segments).

    >>> s, samples, length, angle = sampled([1, 0, 0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0.0025, 0, 0], "l")
    >>> s.tolist(), samples[:, 5].round(12).tolist(), length, angle
    ([0.0, 0.2, 0.4, 0.6, 0.8, 1.0], [0.0, 0.0005, 0.001, 0.0015, 0.002, 0.0025], 0.005, 0.0)
    """
    start, end = _ends(start, end)
    relative = _relative(start, end, _kind(kind))
    length, angle = _lengths(start, end, kind, relative)
    s = uniform_parameters(length, angle, max_step, max_angle)
    if kind == "l":
        return s, _line_poses(start, end, s, relative, uniform=True), length, angle
    return s, _screw_poses(start, end, s, relative, uniform=True), length, angle


def sample_parameters(start, end, kind, max_step=MAX_STEP, max_angle=MAX_ANGLE):
    """Uniform path parameters ``s`` (N,) from 0 to 1, dense enough for ``max_step`` and ``max_angle``.

    ``N − 1 = max(1, ⌈length/max_step⌉, ⌈angle/max_angle⌉)`` intervals (lengths
    of :func:`path_lengths`): both kinds move at constant speed in ``s``, so
    consecutive samples are at most ``max_step`` [m] apart in TCP position
    (for ``"s"`` the chord is shorter than the arc) and ``max_angle`` [rad] in
    orientation (both to a relative 1e-12, the rounding of the division).

    Examples
    --------
    >>> a = [1, 0, 0, 0, 0, 0, 0, 0]
    >>> s = sample_parameters(a, [1, 0, 0, 0, 0, 0.0025, 0, 0], "l")   # 5 mm
    >>> s.tolist()
    [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    """
    length, angle = path_lengths(start, end, kind)
    return uniform_parameters(length, angle, max_step, max_angle)


def uniform_parameters(length, angle, max_step=MAX_STEP, max_angle=MAX_ANGLE):
    """:func:`sample_parameters` from the lengths of :func:`path_lengths` (m, rad): ndarray (N,).

    >>> uniform_parameters(0.0025, 0.0, max_step=0.001).tolist()
    [0.0, 0.3333333333333333, 0.6666666666666666, 1.0]
    """
    if not (max_step > 0 and max_angle > 0):
        raise UsageError(f"sample spacing must be positive, got max_step={max_step!r}, max_angle={max_angle!r}")
    # (1 − 1e-12): a length that is a multiple of the step up to rounding (0.005/0.001 = 5.000000000000001)
    # gets that many intervals, not one more
    intervals = max(1, math.ceil(length / max_step * (1 - 1e-12)), math.ceil(angle / max_angle * (1 - 1e-12)))
    s = np.arange(intervals + 1, dtype=float) / intervals
    s[-1] = 1.0
    return s


def chord_deviation(start, end, kind):
    """Largest distance [m] of the TCP path from the straight chord between its ends.

    0 for ``"l"``.  For ``"s"`` the helix is symmetric about its midpoint;
    the maximum is found on a grid of 1025 points refined by golden-section
    search (accurate to ~1e-12 m).

    Examples
    --------
    0.3 m with a 90° turn about an axis perpendicular to the motion bows
    ``L/2·tan(θ/4) = 0.15·tan 22.5°`` = 62 mm off the chord:

    >>> from ur3dq.dualquat import dq_from_pose_vector
    >>> a = dq_from_pose_vector([0.3, 0.1, 0.2, 0, 0, 0])
    >>> b = dq_from_pose_vector([0.3, 0.4, 0.2, np.pi / 2, 0, 0])
    >>> round(chord_deviation(a, b, "s") * 1000, 3), round(150 * math.tan(math.pi / 8), 3)
    (62.132, 62.132)
    >>> chord_deviation(a, b, "l")
    0.0
    """
    start, end = _ends(start, end)
    if _kind(kind) == "l":
        return 0.0
    theta, sin_half, axis, t_par, t_perp = _screw_relative(start, end)
    chord = t_par + t_perp                      # the relative frame: the chord runs from 0 to t
    chord_len = float(np.linalg.norm(chord))

    def distance(s):
        pts = _screw_translations(np.atleast_1d(np.asarray(s, dtype=float)), theta, sin_half, axis, t_par, t_perp)
        if chord_len == 0.0:
            return np.linalg.norm(pts, axis=1)
        u = chord / chord_len
        along = np.clip(pts @ u, 0.0, chord_len)
        return np.linalg.norm(pts - along[:, None] * u, axis=1)

    grid = np.linspace(0.0, 1.0, 1025)
    values = distance(grid)
    i = int(np.argmax(values))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    golden = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(60):
        m1 = hi - golden * (hi - lo)
        m2 = lo + golden * (hi - lo)
        if distance(m1)[0] < distance(m2)[0]:
            lo = m1
        else:
            hi = m2
    return float(max(values[i], distance(0.5 * (lo + hi))[0]))


def distance_to_path(points, path_positions):
    """Distance [m] of each point to the polyline through ``path_positions`` (vectorised).

    Parameters
    ----------
    points : array_like (M, 3)
        E.g. TCP positions measured during a segment.
    path_positions : array_like (N, 3)
        The planned TCP positions, in order (N ≥ 1).

    Returns
    -------
    ndarray (M,)

    Examples
    --------
    >>> distance_to_path([[0.5, 0.2, 0], [2, 0, 0]], [[0, 0, 0], [1, 0, 0]])
    array([0.2, 1. ])
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    path = np.asarray(path_positions, dtype=float).reshape(-1, 3)
    if path.shape[0] == 0:
        raise UsageError("path_positions: expected at least one point")
    if path.shape[0] == 1:
        return np.linalg.norm(pts - path[0], axis=1)
    a = path[:-1]                               # (K, 3) segment starts
    ab = path[1:] - a                           # (K, 3)
    ab2 = np.einsum("ij,ij->i", ab, ab)
    inv = np.where(ab2 > 0, 1.0 / np.where(ab2 > 0, ab2, 1.0), 0.0)
    out = np.empty(pts.shape[0])
    chunk = max(1, 2_000_000 // max(1, a.shape[0]))
    for lo in range(0, pts.shape[0], chunk):
        p = pts[lo:lo + chunk]
        ap = p[:, None, :] - a[None, :, :]      # (m, K, 3)
        t = np.clip(np.einsum("mkj,kj->mk", ap, ab) * inv, 0.0, 1.0)
        diff = ap - t[:, :, None] * ab[None, :, :]
        out[lo:lo + chunk] = np.sqrt(np.min(np.einsum("mkj,mkj->mk", diff, diff), axis=1))
    return out
