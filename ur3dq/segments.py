"""Checking one Cartesian segment (``move=l`` / ``move=s``) before anything moves.

A segment runs from ``start_pose`` (where the arm is, at ``start_joints``)
to ``end_pose`` along a line or a screw (:mod:`ur3dq.paths`).
:func:`check_segment` samples it densely, solves every sample with
:func:`ur3dq.kinematics.ik_batch`, follows one IK branch from the start
joints and checks joint limits, joint speeds and joint accelerations along
the segment's timing law; the verdict is a :class:`SegmentCheck`.

Conventions
-----------
* Poses: unit dual quaternions ``rw rx ry rz dw dx dy dz`` of the TCP in
  the base frame (the flange when ``tcp`` is None); joints ``(base,
  shoulder, elbow, wrist 1, wrist 2, wrist 3)``.
* Units: m, rad, s; TCP speed ``v`` [m/s] and acceleration ``a`` [m/s²];
  joint speeds rad/s, joint accelerations rad/s².  Singularity distances:
  mm for the shoulder and the elbow, degrees for the wrist (see
  :class:`SegmentCheck`).

Timing law (the mock controller's ``movel``, ``ur3dq.mock.machine``): a
trapezoid in ``D = max(length [m], angle [rad])`` with peak ``v`` and
acceleration ``a``; position and rotation both advance by the fraction
``x/D`` of it, so at the path point ``x = D·s`` the path speed is
``Ḋ(x) = min(v, √(2ax), √(2a(D − x)))`` (a triangle when ``D < v²/a``) and
``D̈ = ±a`` on the ramps, 0 when cruising.  Joint speeds are
``|dq/dD|·Ḋ`` and joint accelerations are bounded by
``|d²q/dD²|·Ḋ² + |dq/dD|·|D̈|`` (derivatives by finite differences over the
samples).  Both grow with ``v``, so the largest feasible speed
(:attr:`SegmentCheck.max_speed`) has a closed form; it keeps every
joint within :data:`SPEED_MARGIN` (95 %) of its speed and acceleration
limits, so a segment checked again at that speed passes.

Branch following: at each sample the solution nearest (Euclidean, each
joint shifted by 2π towards the previous joints) to the previous sample's
joints is taken.  Where the branch index is stable this is done with array
operations over a whole window of samples; only at a change of the
nearest branch does a new window start.  A step of more than
:data:`JUMP_FLOOR` rad in one joint between neighbouring samples is
examined by re-sampling its interval :data:`REFINE` times finer: a
continuous motion (however fast) shrinks there, a branch flip or 2π jump
does not, and is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ur3dq import paths
from ur3dq.dualquat import DualQuaternion, check_vector, dq_translation
from ur3dq.errors import UsageError
from ur3dq.kinematics import CHOOSE_SNAP, LIMIT_SLACK, ik_batch, ik_branch_rows
from ur3dq.robots import get_robot
from ur3dq.timing import move_duration

__all__ = [
    "JUMP_FLOOR",
    "REFINE",
    "SINGULARITIES", "NEAR_SINGULARITY",
    "SPEED_MARGIN",
    "SegmentCheck",
    "check_segment",
    "follow_branch",
]

PI = math.pi
TWO_PI = 2.0 * math.pi

#: The same names as ``ur3dq.runner.JOINT_NAMES`` (not imported: the runner imports this module).
JOINT_NAMES = ("base", "shoulder", "elbow", "wrist 1", "wrist 2", "wrist 3")

#: The three singularities of :attr:`SegmentCheck.closest`, and their units.
SINGULARITIES = {"shoulder": "mm", "elbow": "mm", "wrist": "deg"}

#: :attr:`SegmentCheck.max_speed` keeps every joint within this fraction of its speed and acceleration limits.
SPEED_MARGIN = 0.95

#: A joint step [rad] above this between neighbouring samples (≤ 1 mm, ≤ 0.5° apart: ≥ 20 rad/m, 5 rad/s at
#: the default 0.25 m/s) is examined for a discontinuity; smaller steps are left to the speed check.
JUMP_FLOOR = 0.02

#: An examined step is re-sampled this many times finer; it is a jump (branch flip, 2π jump) when the
#: largest of the fine steps is still more than half the coarse one (a continuous motion shrinks ~REFINE
#: times, or √REFINE times at a square-root singularity such as a stretched elbow).
REFINE = 64

#: At most this many of the largest suspicious steps are re-sampled (a flip is the largest step near it).
MAX_REFINED = 16

#: The start joints must reach the segment's start pose within this [rad, every joint] (the arrival tolerance).
START_TOLERANCE = 1e-3

#: Two branches closer to the previous joints than this [rad] count as equally near (no switch).
_SAME = 1e-9

#: Samples per window of the vectorised branch following.
_WINDOW = 1024

#: A singularity is named in a too-fast refusal when the worst sample is within this of it (mm, mm, deg);
#: pictures mark closer approaches.
NEAR_SINGULARITY = {"shoulder": 20.0, "elbow": 20.0, "wrist": 5.0}
_NEAR = NEAR_SINGULARITY


@dataclass
class SegmentCheck:
    """The verdict on one Cartesian segment (from :func:`check_segment`).

    Attributes
    ----------
    kind : str
        ``"l"`` (line + slerp) or ``"s"`` (screw, ScLERP).
    names : tuple of 2 str
        The poses the segment runs between (start, end).
    s : ndarray (N,)
        Path parameters of the samples, 0 … 1.
    poses : ndarray (N, 8)
        The sampled TCP poses.
    joints : ndarray (N, 6)
        The followed IK branch [rad]; NaN from the first sample that could
        not be followed on.  ``joints[-1]`` is what the run verifies at arrival.
    length, angle : float
        TCP path length [m] and rotation angle [rad] (:func:`ur3dq.paths.path_lengths`).
    distance : float
        ``D = max(length, angle)``, the trapezoid's distance.
    duration : float
        ``move_duration(D, v, a)`` [s].
    v, a : float
        Requested TCP speed [m/s] and acceleration [m/s²].
    peak_joint_speed, peak_joint_acc : ndarray (6,)
        Peak joint speeds [rad/s] and (bounds of the) accelerations [rad/s²]
        at ``v``/``a``; NaN when the path could not be followed.
    max_speed : float
        Largest ``v`` [m/s] at which every joint stays within
        :data:`SPEED_MARGIN` of its limits with this ``a``; ``inf`` when no
        speed is too fast (the trapezoid never reaches it), 0 when no speed
        is slow enough or the path cannot be followed.
    closest : dict
        Per singularity, ``(distance, fraction)``: the closest approach
        along the followed path and where (``s``).  ``"shoulder"``: mm of
        the wrist point (wrist 2 ∩ wrist 3 axes) outside the singular
        cylinder of radius d4 about the base axis; ``"elbow"``: mm from
        full stretch or full fold of the arm; ``"wrist"``: degrees of
        ``|θ5|`` from 0 mod π.  ``(nan, nan)`` when nothing was followed.
    ok : bool
        Followable and within the limits at ``v``/``a``.
    problem : str or None
        One sentence saying why not.
    path_problem : bool
        The problem is the path (no solution, a jump, a joint limit: exit
        code 3), not the speed.
    at : int or None
        Index of the sample the problem is at (the first one not followed,
        or the one with the worst joint rate relative to its limit); None
        when ``ok``.
    """

    kind: str
    names: tuple
    s: np.ndarray
    poses: np.ndarray
    joints: np.ndarray
    length: float
    angle: float
    distance: float
    duration: float
    v: float
    a: float
    peak_joint_speed: np.ndarray
    peak_joint_acc: np.ndarray
    max_speed: float
    closest: dict = field(default_factory=dict)
    ok: bool = True
    problem: str | None = None
    path_problem: bool = False
    at: int | None = None

    @property
    def final_joints(self):
        """``joints[-1]`` (6,) [rad]: the joints the run verifies at arrival."""
        return self.joints[-1].copy()

    def to_dict(self):
        """A JSON-friendly dict (no NaN or inf: null; ``max_speed_m_s`` null means unlimited when ``ok``)."""
        def num(x):
            x = float(x)
            return x if math.isfinite(x) else None

        return {
            "kind": self.kind,
            "from": self.names[0],
            "to": self.names[1],
            "ok": bool(self.ok),
            "problem": self.problem,
            "path_problem": bool(self.path_problem),
            "samples": int(self.s.size),
            "length_m": num(self.length),
            "angle_rad": num(self.angle),
            "duration_s": num(self.duration),
            "v_m_s": num(self.v),
            "a_m_s2": num(self.a),
            "peak_joint_speed_rad_s": [num(x) for x in self.peak_joint_speed],
            "peak_joint_acc_rad_s2": [num(x) for x in self.peak_joint_acc],
            "max_speed_m_s": num(self.max_speed),
            "closest": {name: {f"distance_{SINGULARITIES[name]}": num(d), "at": num(f)}
                        for name, (d, f) in self.closest.items()},
            "final_joints_rad": [num(x) for x in self.joints[-1]],
        }


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------

def _wrap(x):
    """Angles to ``[−π, π]`` (nearest turn)."""
    return x - TWO_PI * np.round(x * (1.0 / TWO_PI))


def _coefficients(pose, name):
    if isinstance(pose, DualQuaternion):
        return pose.coefficients
    arr = check_vector(pose, 8, name, "numbers (rw rx ry rz dw dx dy dz)")
    if arr.shape != (8,):
        raise UsageError(f"{name}: expected 8 coefficients (rw rx ry rz dw dx dy dz), got shape {arr.shape}")
    return arr


def _positive(value, what):
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if not (x > 0 and math.isfinite(x)):
        raise UsageError(f"{what} must be a positive number, not {value!r}.")
    return x


def _fmt(x):
    """A distance or speed for a sentence: 62, 3.1, 0.52."""
    x = float(x)
    if x >= 10:
        return f"{x:.0f}"
    if x >= 1:
        return f"{x:.1f}"
    return f"{x:.2f}"


def _floor_2(x):
    """``x`` rounded down to 2 significant digits, as text (a value the user can type and that passes)."""
    e = math.floor(math.log10(x))
    q = 10.0 ** (e - 1)
    val = math.floor(x / q * (1 + 1e-12)) * q
    if val > x:
        val -= q
    return f"{val:.{max(0, 1 - e)}f}"


def _distance_text(name, distance):
    """'0.50°' for the wrist, '3.1 mm' for the shoulder and the elbow."""
    return f"{_fmt(distance)}°" if name == "wrist" else f"{_fmt(distance)} mm"


def _near_phrase(per, i):
    """'0.48° from the wrist singularity' for the singularity sample ``i`` is nearest (relative to _NEAR), or ''."""
    near = [(per[name][i] / _NEAR[name], name) for name in per if per[name][i] < _NEAR[name]]
    if not near:
        return ""
    name = min(near)[1]
    return f"{_distance_text(name, per[name][i])} from the {name} singularity"


def _where(s, pose):
    p = dq_translation(pose) * 1000.0
    return f"{100.0 * s:.0f} % (x={p[0]:.1f} y={p[1]:.1f} z={p[2]:.1f} mm)"


def follow_branch(solutions, valid, start):
    """Follow the nearest IK solution from ``start`` through the samples (vectorised by windows).

    Parameters
    ----------
    solutions : ndarray (N, 8, 6)
        IK solutions per sample (NaN where not ``valid``), as from ``ik_batch``.
    valid : ndarray (N, 8) of bool
    start : array_like (6,)
        Joints before the first sample [rad].

    Returns
    -------
    joints : ndarray (N, 6)
        At each sample the solution nearest the previous joints, each joint
        shifted by 2π towards them; NaN from ``stop`` on.
    stop : int
        The first sample without any solution (``N`` when all have one).

    Examples
    --------
    >>> sols = np.full((3, 8, 6), np.nan); valid = np.zeros((3, 8), dtype=bool)
    >>> sols[:, 0] = [[0.1] * 6, [0.2] * 6, [-3.1] * 6]; sols[:, 1] = 1.0; valid[:, :2] = True
    >>> joints, stop = follow_branch(sols, valid, [0.0] * 6)
    >>> joints[:, 0].round(6).tolist(), stop       # at the last sample 1.0 is nearer than -3.1 + 2π
    ([0.1, 0.2, 1.0], 3)
    """
    n = solutions.shape[0]
    out = np.full((n, 6), np.nan)
    prev = np.asarray(start, dtype=float)
    i = 0
    with np.errstate(invalid="ignore"):
        while i < n:
            diff = _wrap(solutions[i] - prev)
            dist = np.where(valid[i], np.sqrt(np.einsum("kj,kj->k", diff, diff)), np.inf)
            k = int(np.argmin(dist))
            if not math.isfinite(dist[k]):
                return out, i
            stop = min(n, i + _WINDOW)
            seg = solutions[i:stop, k]
            first = prev + _wrap(seg[0] - prev)
            guess = np.empty_like(seg)
            guess[0] = first
            if seg.shape[0] > 1:
                guess[1:] = first + np.cumsum(_wrap(np.diff(seg, axis=0)), axis=0)
            q = seg + TWO_PI * np.round((guess - seg) * (1.0 / TWO_PI))   # exact solutions, shifted by whole turns
            taken = seg.shape[0]
            if taken > 1 and _clearly_nearest(solutions[i + 1:stop], seg[1:], q, k):
                pass                            # branch k is the nearest at every sample of the window
            elif taken > 1:
                # squared distances of all 8 branches to the previous joints (NaN for invalid branches)
                d = solutions[i + 1:stop] - q[:-1, None, :]
                turns = np.rint(d * (1.0 / TWO_PI))
                turns *= TWO_PI
                d -= turns
                np.square(d, out=d)
                dist2 = d.sum(axis=2)
                best = np.fmin.reduce(dist2, axis=1)
                mine = dist2[:, k]
                bad = ~(mine <= best * (1.0 + 1e-9) + _SAME * _SAME)   # NaN (branch k invalid): bad
                if bad.any():
                    taken = 1 + int(np.argmax(bad))
            out[i:i + taken] = q[:taken]
            prev = q[taken - 1]
            i += taken
    return out, n


#: Branch layout of ik_batch (index 4·i1 + 2·i5 + i3): the other branches of branch k, grouped by a joint
#: in which each group differs from k: the other shoulder (θ1), the other wrist (θ5), the other elbow (θ3).
_GROUPS = tuple(
    ((tuple(k ^ 4 ^ m for m in range(4)), 0), ((k ^ 2, k ^ 2 ^ 1), 4), ((k ^ 1,), 2)) for k in range(8)
)


def _clearly_nearest(solutions, own, q, k):
    """True when branch ``k`` is provably the nearest to the previous joints at every sample of a window.

    ``own`` (m, 6) are branch k's solutions at the samples, ``q`` (m + 1, 6)
    the followed joints (``q[j]`` = ``own[j − 1]`` shifted).  Every other
    branch b differs from k in one joint of its group by at least
    ``|Δ|``; if that exceeds twice the step ``δ = |q[j] − q[j − 1]|``, then
    by the triangle inequality (on the torus) b is farther than k from
    ``q[j − 1]``.  One joint per branch instead of six: the common case
    costs a seventh of the full comparison.
    """
    if not np.isfinite(own).all():
        return False
    step = q[1:] - q[:-1]
    step = np.sqrt(np.einsum("ij,ij->i", step, step))
    bound = np.full(own.shape[0], np.inf)
    for idx, joint in _GROUPS[k]:
        diff = np.abs(_wrap(solutions[:, idx, joint] - own[:, joint, None]))
        bound = np.fmin(bound, np.fmin.reduce(diff, axis=1))
    return bool((bound > 2.0 * step + _SAME).all())


def _singular_distances(joints, robot):
    """Distances to the three singularities per sample: ``{"shoulder": mm, "elbow": mm, "wrist": deg}`` of (N,).

    From the joints (N, 6); :func:`ur3dq.kinematics.ik_branch` gives the same
    from the poses (``distances=True``, see :func:`_follow`).
    """
    a2, a3, d4, d5 = robot.a2, robot.a3, abs(robot.d4), robot.d5
    t2, t3 = joints[:, 1], joints[:, 2]
    vx = a2 * np.cos(t2) + a3 * np.cos(t2 + t3) + d5 * np.sin(t2 + t3 + joints[:, 3])
    rho = np.hypot(vx, d4)
    shoulder = 1000.0 * vx * vx / (rho + d4)                 # ρ − d4 without cancellation
    k = 4.0 * a2 * a3
    c3 = np.cos(t3)
    length = np.sqrt(a2 * a2 + a3 * a3 + 2.0 * a2 * a3 * c3)
    stretch, fold = abs(a2) + abs(a3), abs(abs(a2) - abs(a3))
    # sin²(θ3/2) = (1 − cos θ3)/2 and cos²(θ3/2) = (1 + cos θ3)/2: one cosine for both
    elbow = 1000.0 * np.minimum(0.5 * k * (1.0 - c3) / (stretch + length),
                                0.5 * k * (1.0 + c3) / (length + fold))
    t5 = np.abs(_wrap(joints[:, 4]))
    wrist = np.degrees(np.minimum(t5, PI - t5))
    return {"shoulder": shoulder, "elbow": elbow, "wrist": wrist}


def _closest(per, s, upto):
    """The closest approach ``(distance, s)`` to each singularity over the first ``upto`` samples."""
    closest = {}
    for name, values in per.items():
        if upto:
            i = int(np.argmin(values[:upto]))               # the followed joints are finite
            closest[name] = (float(values[i]), float(s[i]))
        else:
            closest[name] = (math.nan, math.nan)
    return closest


def _ramp_speeds(x, distance, a):
    """``g = min(√(2ax), √(2a(D − x)))`` (N,): the path speed the trapezoid's ramps allow at points ``x``."""
    return np.sqrt((2.0 * a) * np.minimum(x, np.maximum(distance - x, 0.0)))


def _joint_rates(d1, d2, g, v, a):
    """Joint speeds and acceleration bounds (6, N) at ``v``/``a`` from ``|dq/dD|``, ``|d²q/dD²|`` (6, N).

    At a point with ramp speed ``g`` (:func:`_ramp_speeds`) the path is on a
    ramp when ``v > g`` (``Ḋ = g``, ``|D̈| = a``), else cruising (``Ḋ = v``,
    ``D̈ = 0``).
    """
    ramp = v > g
    speed = np.where(ramp, g, v)
    return d1 * speed, d2 * (speed * speed) + d1 * np.where(ramp, a, 0.0)


def _max_speed(d1, d2, g, a, vmax, amax):
    """Largest v keeping every joint within SPEED_MARGIN of vmax and amax: inf, a speed, or 0 (closed form).

    ``d1``, ``d2`` (6, N) as for :func:`_joint_rates`.  Per sample and
    joint: on a ramp (``v > g``) the rates do not depend on ``v``; if they
    are within the limits there every ``v`` is fine for this sample (then
    ``Lv/d1 ≥ g`` and ``√(La/d2) ≥ g`` too), else ``v`` must stay ``≤ g``
    and cruise within the limits: ``v ≤ min(g, Lv/|q'|, √(La/|q''|))``.
    """
    lim_v, lim_a = (SPEED_MARGIN * vmax)[:, None], (SPEED_MARGIN * amax)[:, None]
    ramp_v = d1 * g
    ramp_a = d2 * (g * g) + d1 * a
    if not d1.size or ((ramp_v.max(axis=1) <= lim_v[:, 0]).all() and (ramp_a.max(axis=1) <= lim_a[:, 0]).all()):
        return math.inf                        # within the limits even at v = ∞ (ramps only)
    ramp_ok = (ramp_v <= lim_v) & (ramp_a <= lim_a)
    with np.errstate(divide="ignore"):
        cruise = np.minimum(lim_v / d1, np.sqrt(lim_a / d2))
    return float(np.where(ramp_ok, np.inf, np.minimum(g, cruise)).min())


#: The speed estimate needs the joints sampled at least this finely [rad]: where neighbouring
#: samples differ by more (near a singularity the wrist swings fast), the interval is sampled
#: finer, so that peaks between the 1 mm / 0.5° samples are not missed.
DERIVATIVE_STEP = 0.005
#: At most this many extra samples for the speed estimate.
MAX_DERIVATIVE_SAMPLES = 20000


def _refined(start, end, kind, s, joints, robot, tcp, steps=None):
    """``(s, joints)`` with extra samples where neighbouring joints differ by more than DERIVATIVE_STEP.

    Each extra sample's solution is the one nearest the straight joint-space
    interpolation between its two neighbours (the branch between them was
    checked continuous), shifted by 2π towards it.  ``steps`` (N − 1,): the
    largest joint change between neighbours, if already known.
    """
    if steps is None:
        steps = np.abs(np.diff(joints, axis=0)).max(axis=1)
    if steps.size == 0 or float(steps.max()) <= DERIVATIVE_STEP:
        return s, joints
    counts = np.maximum(np.ceil(steps / DERIVATIVE_STEP).astype(int), 1)
    extra = int((counts - 1).sum())
    if extra > MAX_DERIVATIVE_SAMPLES:
        counts = np.maximum(np.ceil(counts * (MAX_DERIVATIVE_SAMPLES / extra)).astype(int), 1)
    where = np.flatnonzero(counts > 1)
    frac = [np.arange(1, c) / c for c in counts[where]]
    owner = np.repeat(where, counts[where] - 1)
    f = np.concatenate(frac)
    sub_s = s[owner] + f * (s[owner + 1] - s[owner])
    guess = joints[owner] + f[:, None] * (joints[owner + 1] - joints[owner])
    sols, valid = ik_batch(paths.poses(start, end, sub_s, kind), robot, tcp=tcp, reference=joints[owner])
    shifted = sols + TWO_PI * np.round((guess[:, None, :] - sols) / TWO_PI)
    err = np.where(valid, np.max(np.abs(shifted - guess[:, None, :]), axis=2), np.inf)
    best = np.argmin(err, axis=1)
    sub_q = shifted[np.arange(len(best)), best]
    bad = ~np.isfinite(err[np.arange(len(best)), best])
    if bad.any():                       # no solution between two followed samples: keep the interpolation
        sub_q[bad] = guess[bad]
    all_s = np.concatenate([s, sub_s])
    order = np.argsort(all_s, kind="stable")
    return all_s[order], np.concatenate([joints, sub_q])[order]


def _gradients(q, x):
    """``|dq/dx|`` and ``|d²q/dx²|`` (6, N) of rows ``q`` (6, N) on a non-uniform grid ``x`` (N,) (second order)."""
    if q.shape[1] == 2:
        d1 = np.abs((q[:, 1] - q[:, 0]) / (x[1] - x[0]))
        return np.repeat(d1[:, None], 2, axis=1), np.zeros_like(q)
    d1 = np.gradient(q, x, axis=1)
    d2 = np.gradient(d1, x, axis=1)
    return np.abs(d1), np.abs(d2)


def _derivatives(q, h):
    """``|dq/dx|`` and ``|d²q/dx²|`` (6, N) of rows ``q`` (6, N) spaced ``h`` apart (central differences, N ≥ 2)."""
    d1 = np.empty_like(q)
    if q.shape[1] == 2:
        d1[:] = ((q[:, 1] - q[:, 0]) / h)[:, None]
        return np.abs(d1), np.zeros_like(q)
    np.subtract(q[:, 2:], q[:, :-2], out=d1[:, 1:-1])
    d1[:, 1:-1] *= 0.5 / h
    d1[:, 0] = (q[:, 1] - q[:, 0]) / h
    d1[:, -1] = (q[:, -1] - q[:, -2]) / h
    d2 = np.empty_like(q)
    np.subtract(q[:, 2:], q[:, 1:-1], out=d2[:, 1:-1])
    d2[:, 1:-1] -= q[:, 1:-1]
    d2[:, 1:-1] += q[:, :-2]
    d2[:, 1:-1] *= 1.0 / (h * h)
    d2[:, 0] = d2[:, 1]
    d2[:, -1] = d2[:, -2]
    np.abs(d1, out=d1)
    np.abs(d2, out=d2)
    return d1, d2


# ---------------------------------------------------------------------------
# the check
# ---------------------------------------------------------------------------

def check_segment(start_pose, end_pose, start_joints, kind, v, a, robot="UR3", tcp=None, names=("a", "b")):
    """Check one Cartesian segment before motion: followable on one IK branch, within the joint limits and speeds.

    Parameters
    ----------
    start_pose, end_pose : DualQuaternion or array_like (8,)
        TCP poses in the base frame (the flange's when ``tcp`` is None).
    start_joints : array_like (6,)
        The joints at the start pose [rad]; the branch is followed from them.
    kind : {"l", "s"}
        Line + slerp (``movel``) or screw (ScLERP).
    v, a : float
        TCP speed [m/s] and acceleration [m/s²] of the trapezoid in
        ``D = max(length, angle)``.
    robot : str or Robot, default "UR3"
    tcp : optional TCP offset (as for :func:`ur3dq.kinematics.ik_batch`).
    names : tuple of 2 str
        The poses' names for the sentences (``"segment a→b …"``).

    Returns
    -------
    SegmentCheck

    Raises
    ------
    UsageError
        Unknown ``kind``, ``v``/``a`` not positive, malformed poses or joints.

    Examples
    --------
    A 5 cm vertical descent of a UR3 at 0.25 m/s, 1.2 m/s²:

    >>> from ur3dq.dualquat import dq_from_rotation_translation
    >>> from ur3dq.kinematics import fk_batch
    >>> q0 = np.array([0.5, -1.2, 1.1, -1.5, -1.6, 0.3])
    >>> p0 = fk_batch(q0)
    >>> p1 = dq_from_rotation_translation(p0[:4], dq_translation(p0) - [0, 0, 0.05])
    >>> c = check_segment(p0, p1, q0, "l", 0.25, 1.2, names=("above", "pick"))
    >>> c.ok, c.s.size, round(c.length, 6), round(c.duration, 4)   # a triangle: 2·√(0.05/1.2)
    (True, 51, 0.05, 0.4082)
    """
    kind = paths._kind(kind)
    v = _positive(v, "The TCP speed v (m/s)")
    a = _positive(a, "The TCP acceleration a (m/s²)")
    rob = get_robot(robot)
    start = _coefficients(start_pose, "start pose")
    end = _coefficients(end_pose, "end pose")
    q_start = check_vector(start_joints, 6, "start joints", "joint angles (rad)")
    if q_start.shape != (6,):
        raise UsageError(f"start joints: expected 6 joint angles (rad), got shape {q_start.shape}")
    label = f"segment {names[0]}→{names[1]}"

    s, poses, length, angle = paths.sampled(start, end, kind)
    distance = max(length, angle)
    duration = move_duration(distance, v, a)
    rows, stop, fast_per, big = _follow(poses, q_start, rob, tcp)
    joints = rows.T                                          # (N, 6) view: rows (6, N) for per-joint operations
    n = s.size
    known = {"per": fast_per}

    def distances():
        """Per sample, the distances to the singularities (from the fast path's IK, or from the joints)."""
        if known["per"] is None:
            known["per"] = _singular_distances(joints, rob)
        return known["per"]

    def result(problem=None, path_problem=False, peak_v=None, peak_a=None, max_speed=0.0, upto=n, at=None):
        closest = _closest(distances() if upto else {name: None for name in SINGULARITIES}, s, upto)
        nan6 = np.full(6, np.nan)
        return SegmentCheck(kind=kind, names=tuple(names), s=s, poses=poses, joints=np.ascontiguousarray(joints),
                            length=length,
                            angle=angle, distance=distance, duration=duration, v=v, a=a,
                            peak_joint_speed=nan6 if peak_v is None else peak_v,
                            peak_joint_acc=nan6.copy() if peak_a is None else peak_a, max_speed=max_speed,
                            closest=closest, ok=problem is None, problem=problem, path_problem=path_problem,
                            at=at)

    # the start: the start joints must be at the start pose
    start_gap = float(np.abs(joints[0] - q_start).max()) if stop else math.inf
    if start_gap > START_TOLERANCE:
        gap = "it has no IK solution" if stop == 0 else f"the nearest IK solution is {start_gap:.3g} rad away"
        joints[:] = np.nan
        return result(f"{label}: the start joints do not reach the start pose ({gap}).", True, upto=0, at=0)
    if start_gap <= CHOOSE_SNAP:
        joints[0] = q_start

    # problems along the path, the earliest first: a jump, a joint limit, no solution
    problems = []   # (index, sentence)
    if big is None:
        big = np.abs(np.diff(rows[:, :stop], axis=1)).max(axis=0) if stop > 1 else np.zeros(0)
    suspicious = np.flatnonzero(big > JUMP_FLOOR)
    if suspicious.size:
        steps = np.abs(np.diff(joints[:stop], axis=0))
        if suspicious.size > MAX_REFINED:
            suspicious = suspicious[np.argsort(big[suspicious])[-MAX_REFINED:]]
        for j in np.sort(suspicious).tolist():
            found = _examine_step(start, end, kind, s[j], s[j + 1], joints[j], joints[j + 1], big[j], rob, tcp)
            if found is not None:
                where, sub_s, sub_pose = found
                i = j + 1
                joint = int(np.argmax(steps[j]))
                if where == "unreachable":
                    problems.append((i, f"{label} leaves the workspace at {_where(sub_s, sub_pose)}: "
                                        "no inverse-kinematics solution there."))
                else:
                    near = _near_phrase(distances(), j + 1)
                    near = f", {near} there" if near else ""
                    problems.append((i, f"{label} cannot stay on one IK branch at {_where(s[i], poses[i])}{near}: "
                                        f"{JOINT_NAMES[joint]} would jump by {steps[j, joint]:.2f} rad between "
                                        "neighbouring samples (a branch flip, a 2π jump, or a singularity passed "
                                        "too closely); add a pose in between or use move=j."))
                break
    lo, hi = rob.joint_limits[:, 0], rob.joint_limits[:, 1]
    followed = rows[:, :stop]
    if (followed.min(axis=1) < lo - LIMIT_SLACK).any() or (followed.max(axis=1) > hi + LIMIT_SLACK).any():
        outside = (joints[:stop] < lo - LIMIT_SLACK) | (joints[:stop] > hi + LIMIT_SLACK)
        i = int(np.argmax(outside.any(axis=1)))
        joint = int(np.argmax(outside[i]))
        problems.append((i, f"{label} takes {JOINT_NAMES[joint]} to {joints[i, joint]:.3f} rad at {_where(s[i], poses[i])}, "
                            f"outside its joint limits [{lo[joint]:.3f}, {hi[joint]:.3f}] rad; use move=j."))
    if stop < n:
        problems.append((stop, f"{label} leaves the workspace at {_where(s[stop], poses[stop])}: "
                               "no inverse-kinematics solution there."))
    if problems:
        i, sentence = min(problems, key=lambda item: item[0])
        joints[i:] = np.nan
        return result(sentence, True, upto=i, at=i)

    # speeds and accelerations along the timing law
    if distance == 0.0:
        zero = np.zeros(6)
        return result(None, peak_v=zero, peak_a=zero.copy(), max_speed=math.inf)
    s_fine, q_fine = _refined(start, end, kind, s, joints, rob, tcp, steps=big)
    x = distance * s_fine
    if s_fine.size == n:
        d1, d2 = _derivatives(rows, distance / (n - 1))
    else:
        d1, d2 = _gradients(np.ascontiguousarray(q_fine.T), x)
    g = _ramp_speeds(x, distance, a)
    js, ja = _joint_rates(d1, d2, g, v, a)
    vmax, amax = rob.max_joint_speed, rob.max_joint_acc
    peak_v, peak_a = js.max(axis=1), ja.max(axis=1)
    max_speed = _max_speed(d1, d2, g, a, vmax, amax)
    if (peak_v <= vmax).all() and (peak_a <= amax).all():
        return result(None, peak_v=peak_v, peak_a=peak_a, max_speed=max_speed)
    ratio_v, ratio_a = js / vmax[:, None], ja / amax[:, None]
    if ratio_v.max() >= ratio_a.max():
        joint, i = np.unravel_index(int(np.argmax(ratio_v)), ratio_v.shape)
        what = f"{JOINT_NAMES[joint]} would turn at {_fmt(js[joint, i])} rad/s (limit {vmax[joint]:.2f} rad/s)"
    else:
        joint, i = np.unravel_index(int(np.argmax(ratio_a)), ratio_a.shape)
        what = f"{JOINT_NAMES[joint]} would accelerate at {_fmt(ja[joint, i])} rad/s² (limit {amax[joint]:.0f} rad/s²)"
    i = int(min(n - 1, np.searchsorted(s, s_fine[i])))      # the fine sample's place among the path samples
    per = distances()
    closest = _closest(per, s, n)
    near = [(per[name][i] / _NEAR[name], name) for name in per if per[name][i] < _NEAR[name]]
    if near:
        name = min(near)[1]
        dist, frac = closest[name]
        head = f"{label} passes {_distance_text(name, dist)} from the {name} singularity at {100 * frac:.0f} %"
    else:
        head = f"{label} is too fast at {_where(s[i], poses[i])}"
    if max_speed > 0:
        tail = f"at most v={_floor_2(max_speed)} m/s, or use move=j."
    else:
        tail = f"no speed is slow enough with a={a:g} m/s²; lower a, or use move=j."
    return result(f"{head}: {what}; {tail}", False, peak_v=peak_v, peak_a=peak_a, max_speed=max_speed, at=i)


def _branch_of(q, robot):
    """The ``ik_batch`` column ``4·i1 + 2·i5 + i3`` a joint vector belongs to (kinematics module docstring).

    ``i5``: θ5 in [−π, 0]; ``i3``: θ3 < 0; ``i1``: the wrist point lies on the
    ``−x`` side of the arm plane, ``p·(cos θ1, sin θ1) < 0``, which is
    ``a2·cos θ2 + a3·cos(θ2 + θ3) + d5·sin(θ2 + θ3 + θ4) < 0`` (the wrist
    point's reach in the arm plane).
    """
    t2, t3, t4 = float(q[1]), float(q[2]), float(q[3])
    reach = robot.a2 * math.cos(t2) + robot.a3 * math.cos(t2 + t3) + robot.d5 * math.sin(t2 + t3 + t4)
    i1 = int(reach < 0.0)
    i5 = int(math.sin(float(q[4])) < 0.0)
    i3 = int(math.sin(t3) < 0.0)
    return 4 * i1 + 2 * i5 + i3


def _follow(poses, q_start, robot, tcp):
    """The followed branch of :func:`follow_branch`, joint-major, fast where that is provably the same.

    Returns ``(rows (6, N), stop, per, big)``: the followed joints (one row
    per joint: ``rows.T`` is :func:`follow_branch`'s ``joints``) and the
    first sample not followed; on the fast path also the distances to the
    singularities (as :func:`_singular_distances`) and the largest joint
    step between neighbouring samples (N − 1,), else None.

    Fast path: every sample clear of the singularities on the start joints'
    branch (:func:`ur3dq.kinematics.ik_branch_rows`, 2° margin: no other
    branch within about 4°) and no joint step above :data:`JUMP_FLOOR`;
    then the nearest solution at every sample is that branch's, made
    continuous by 2π shifts.  Otherwise all eight branches (``ik_batch``)
    and :func:`follow_branch`.
    """
    rows, clear, dist = ik_branch_rows(poses, _branch_of(q_start, robot), robot, tcp=tcp, wrapped=False,
                                       distances=True)
    if clear.all() and np.abs(_wrap(rows[:, 0] - q_start)).max() <= START_TOLERANCE:
        first = rows[:, 0] + TWO_PI * np.round((q_start - rows[:, 0]) * (1.0 / TWO_PI))
        if rows.shape[1] < 2:
            rows[:, 0] = first
            big = np.zeros(0)
        else:
            step = np.diff(rows, axis=1)
            size = np.abs(step)
            if (size > PI).any():                     # an angle wrapped past ±π: continue it instead
                step -= TWO_PI * np.round(step * (1.0 / TWO_PI))
                size = np.abs(step)
            np.cumsum(step, axis=1, out=rows[:, 1:])
            rows[:, 1:] += first[:, None]
            rows[:, 0] = first
            big = size.max(axis=0)
        if not big.size or big.max() <= JUMP_FLOOR:
            per = {"shoulder": 1000.0 * dist[0], "elbow": 1000.0 * dist[1], "wrist": np.degrees(dist[2])}
            return rows, rows.shape[1], per, big
    sols, valid = ik_batch(poses, robot, tcp=tcp, reference=q_start)
    joints, stop = follow_branch(sols, valid, q_start)
    return np.ascontiguousarray(joints.T), stop, None, None


def _examine_step(start, end, kind, s0, s1, q0, q1, coarse, robot, tcp):
    """Re-sample ``[s0, s1]`` REFINE times finer from ``q0``: None (continuous), or (what, s, pose) of the problem."""
    sub = np.linspace(s0, s1, REFINE + 1)
    sub_poses = paths.poses(start, end, sub, kind)
    sols, valid = ik_batch(sub_poses, robot, tcp=tcp, reference=q0)
    fine, stop = follow_branch(sols, valid, q0)
    if stop < sub.size:
        return "unreachable", float(sub[stop]), sub_poses[stop]
    fine_steps = np.abs(np.diff(fine, axis=0)).max()
    if fine_steps > 0.5 * coarse or np.max(np.abs(fine[-1] - q1)) > 1e-6:
        return "jump", float(s1), sub_poses[-1]
    return None
