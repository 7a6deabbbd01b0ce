"""Motion profiles and trajectories of the simulated arm, as exact functions of time.

Nothing here integrates: every trajectory is a closed-form function of the
(absolute, seconds) time, so a sample at any instant is exact, and at or
after its end a trajectory returns its target **tuple itself** (bit-exact
landing).  Joint values are radians, joint speeds rad/s, path lengths metres
or radians (whatever the caller's path parameter is).

Profiles (protocol reference §13.2):

- :class:`Trapezoid` - symmetric trapezoidal speed profile over a path of
  length ``D`` with acceleration ``a`` and cruise speed ``v``:
  ``T = D/v + v/a`` when ``D >= v²/a``, else triangular, ``T = 2√(D/a)``
  with peak speed ``√(aD)``.  :meth:`Trapezoid.stretched` time-scales a
  profile to a longer or shorter duration (``movej(..., t=...)``): the shape
  is kept, ``v → v/k``, ``a → a/k²`` with ``k = t/T``.

Trajectories (all have ``t0``, ``t1``, ``q_end``, ``state(t) -> (q, qd)``
with 6-tuples and ``peak_speeds()``, the largest ``|qd_i|`` each joint
reaches, a 6-tuple; the machine's reduced mode scales time by it):

- :class:`Still` - standing at ``q``.
- :class:`JointChain` - one or more joint-space moves, each a straight line
  in joint space driven by its own :class:`Trapezoid` (so all joints of a
  move start and stop together).  Blended moves overlap in time: the next
  move starts ``overlap`` seconds before the previous one ends and the
  displacements add up (superposition), which cuts the corner at the via
  point with a continuous velocity and never stops there.  The overlap is
  at most the previous move's deceleration time and the next move's
  acceleration time, so at most two moves are ever active at once.
- :class:`JointRamp` - a linear velocity ramp from ``qd0`` to zero (stops):
  every joint decelerates at ``|qd0_i|/T``; with ``T = max|qd0_i|/a`` the
  leading (fastest) joint decelerates at exactly ``a``.
- :class:`TableTrajectory` - joints tabulated densely in time
  (Cartesian moves, whose joints come from inverse kinematics along the
  path) and interpolated linearly between nodes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Trapezoid", "Still", "JointChain", "JointRamp", "TableTrajectory", "ramp_duration"]

_ZERO6 = (0.0,) * 6


@dataclass(frozen=True)
class Trapezoid:
    """A symmetric trapezoidal (or triangular) speed profile.

    Attributes
    ----------
    distance : float
        Path length ``D`` (>= 0).
    acc : float
        Acceleration and deceleration (> 0).
    peak : float
        Speed reached (``v``, or ``√(aD)`` for a triangle).
    duration : float
        Total time ``T``.

    Examples
    --------
    A 0.5 rad move at ``a = v = 1`` is a trapezoid of ``T = D/v + v/a``:

    >>> p = Trapezoid.plan(0.5, 1.0, 0.5)
    >>> p.duration, p.position(p.duration) == 0.5
    (1.5, True)

    and at ``v = 1`` it never reaches cruise: ``T = 2√(D/a)``:

    >>> round(Trapezoid.plan(0.5, 1.0, 1.0).duration, 12) == round(2 * (0.5 ** 0.5), 12)
    True
    """

    distance: float
    acc: float
    peak: float
    duration: float

    @classmethod
    def plan(cls, distance, acc, vel):
        """The fastest profile over ``distance`` with acceleration ``acc`` and speed limit ``vel``."""
        distance = float(distance)
        acc = float(acc)
        vel = float(vel)
        if distance < 0 or not (acc > 0 and vel > 0):
            raise ValueError(f"need distance >= 0 and acc, vel > 0, got {distance}, {acc}, {vel}")
        if distance == 0:
            return cls(0.0, acc, 0.0, 0.0)
        if distance >= vel * vel / acc:
            return cls(distance, acc, vel, distance / vel + vel / acc)
        peak = math.sqrt(acc * distance)
        return cls(distance, acc, peak, 2.0 * math.sqrt(distance / acc))

    def stretched(self, duration):
        """The same shape scaled in time to last ``duration`` seconds (``v/k``, ``a/k²``).

        >>> p = Trapezoid.plan(1.0, 1.0, 0.5).stretched(5.0)   # T was 2.5 s
        >>> p.duration, p.peak, p.acc
        (5.0, 0.25, 0.25)
        """
        duration = float(duration)
        if self.distance == 0:
            return self
        if not duration > 0:
            raise ValueError(f"duration must be > 0, got {duration}")
        k = duration / self.duration
        return Trapezoid(self.distance, self.acc / (k * k), self.peak / k, duration)

    @property
    def ramp_time(self):
        """Duration of the acceleration (= deceleration) phase."""
        return self.peak / self.acc if self.distance else 0.0

    def position(self, t):
        """Distance covered ``t`` seconds after the start (``D`` exactly at and after the end)."""
        if t <= 0.0:
            return 0.0
        T = self.duration
        if t >= T:
            return self.distance
        ta = self.ramp_time
        if t < ta:
            return 0.5 * self.acc * t * t
        if t > T - ta:
            r = T - t
            return self.distance - 0.5 * self.acc * r * r
        return 0.5 * self.acc * ta * ta + self.peak * (t - ta)

    def speed(self, t):
        """Path speed ``t`` seconds after the start."""
        T = self.duration
        if t <= 0.0 or t >= T:
            return 0.0
        ta = self.ramp_time
        if t < ta:
            return self.acc * t
        if t > T - ta:
            return self.acc * (T - t)
        return self.peak

    def time_before_end(self, remaining):
        """How long before the end the distance still to go equals ``remaining``.

        >>> p = Trapezoid.plan(2.0, 1.0, 1.0)         # T = 3 s, ramps of 1 s (0.5 long)
        >>> p.time_before_end(0.5), p.time_before_end(1.5), p.time_before_end(5.0)
        (1.0, 2.0, 3.0)
        """
        remaining = float(remaining)
        if remaining <= 0:
            return 0.0
        if remaining >= self.distance:
            return self.duration
        ta = self.ramp_time
        ramp = 0.5 * self.acc * ta * ta
        if remaining <= ramp:
            return math.sqrt(2.0 * remaining / self.acc)
        if remaining >= self.distance - ramp:        # back in the acceleration phase
            return self.duration - math.sqrt(2.0 * (self.distance - remaining) / self.acc)
        return ta + (remaining - ramp) / self.peak


def ramp_duration(qd, acc):
    """Duration of a stop from joint speeds ``qd`` (6,) at leading-joint deceleration ``acc``.

    >>> ramp_duration([0.5, -1.0, 0, 0, 0, 0], 2.0)
    0.5
    """
    peak = max(abs(float(v)) for v in qd)
    if peak == 0.0:
        return 0.0
    if not acc > 0:
        raise ValueError(f"deceleration must be > 0, got {acc}")
    return peak / float(acc)


class Still:
    """Standing at ``q`` (a 6-tuple) from ``t0`` on."""

    def __init__(self, q, t0=-math.inf):
        self.q_end = tuple(float(v) for v in q)
        self.t0 = t0
        self.t1 = t0

    def state(self, t):
        return self.q_end, _ZERO6

    def peak_speeds(self):
        return _ZERO6


class JointChain:
    """Joint-space moves on one time line, blended where they overlap.

    Parameters
    ----------
    q0 : sequence of 6 float
        Joints at ``t0``.
    t0 : float
        Start time of the first move (s).
    moves : list of (target, Trapezoid, overlap)
        Each move goes in a straight joint-space line from the previous
        target to ``target`` (6 floats) driven by its profile, whose
        ``distance`` must be ``max |Δq_i|`` (the leading joint's travel);
        ``overlap`` (s) is how long before the previous move's end it starts
        (0 for the first move or an unblended one).

    Examples
    --------
    >>> p = Trapezoid.plan(0.5, 1.0, 0.5)
    >>> chain = JointChain((0,) * 6, 10.0, [((0.5, -0.25, 0, 0, 0, 0), p, 0.0)])
    >>> chain.t1
    11.5
    >>> chain.state(10.75)[0][:2]           # half way: synchronised joints
    (0.25, -0.125)
    >>> chain.state(11.5)[0] is chain.q_end
    True
    """

    def __init__(self, q0, t0, moves):
        if not moves:
            raise ValueError("JointChain needs at least one move")
        self.q0 = np.array(q0, dtype=float)
        self.t0 = float(t0)
        self._parts = []   # (start, profile, origin array, delta array, D)
        prev = self.q0
        start_next = self.t0
        end = self.t0
        for k, (target, profile, overlap) in enumerate(moves):
            target_arr = np.array(target, dtype=float)
            delta = target_arr - prev
            start = start_next if k == 0 else end - float(overlap)
            self._parts.append((start, profile, delta, profile.distance))
            end = start + profile.duration
            prev = target_arr
        self.t1 = end
        self.q_end = tuple(float(v) for v in moves[-1][0])
        self.targets = [tuple(float(v) for v in m[0]) for m in moves]

    @property
    def starts(self):
        """Start time of each move (s)."""
        return [p[0] for p in self._parts]

    def peak_speeds(self):
        """Largest ``|qd_i|`` of any single move.

        Blending never exceeds it: two moves overlap only during the first's
        deceleration and the second's acceleration, where the summed speed is
        linear in time between one move's value and the other's.

        >>> p = Trapezoid.plan(0.5, 1.0, 0.5)
        >>> JointChain((0,) * 6, 0.0, [((0.5, -0.25, 0, 0, 0, 0), p, 0.0)]).peak_speeds()[:2]
        (0.5, 0.25)
        """
        peak = np.zeros(6)
        for _, profile, delta, distance in self._parts:
            if distance:
                peak = np.maximum(peak, np.abs(delta) * (profile.peak / distance))
        return tuple(peak.tolist())

    def state(self, t):
        if t >= self.t1:
            return self.q_end, _ZERO6
        q = self.q0.copy()
        qd = np.zeros(6)
        for start, profile, delta, distance in self._parts:
            if distance == 0:
                continue
            u = t - start
            if u <= 0:
                continue
            q += delta * (profile.position(u) / distance)
            qd += delta * (profile.speed(u) / distance)
        return tuple(q.tolist()), tuple(qd.tolist())


class JointRamp:
    """Stop: joint velocities ramp linearly from ``qd0`` to zero in ``duration`` seconds.

    >>> ramp = JointRamp((0,) * 6, (1.0, -0.5, 0, 0, 0, 0), 0.0, 0.5)
    >>> ramp.q_end[:2], ramp.state(0.25)[1][:2]
    ((0.25, -0.125), (0.5, -0.25))
    """

    def __init__(self, q0, qd0, t0, duration):
        self.q0 = np.array(q0, dtype=float)
        self.qd0 = np.array(qd0, dtype=float)
        self.t0 = float(t0)
        self.duration = float(duration)
        self.t1 = self.t0 + self.duration
        self.q_end = tuple((self.q0 + 0.5 * self.duration * self.qd0).tolist())

    def state(self, t):
        if t >= self.t1:
            return self.q_end, _ZERO6
        u = max(0.0, t - self.t0)
        q = self.q0 + self.qd0 * (u - 0.5 * u * u / self.duration)
        qd = self.qd0 * (1.0 - u / self.duration)
        return tuple(q.tolist()), tuple(qd.tolist())

    def peak_speeds(self):
        return tuple(np.abs(self.qd0).tolist())


class TableTrajectory:
    """Joints tabulated at increasing times, linearly interpolated; ``q_end`` after the last node.

    Parameters
    ----------
    times : array (N,)
        Strictly increasing node times (s), N >= 2.
    joints : array (N, 6)
        Joints at the nodes (rad).
    q_end : sequence of 6 float, optional
        The exact final joints (default: the last row).

    >>> tab = TableTrajectory([0.0, 1.0], [[0] * 6, [1, 2, 0, 0, 0, 0]])
    >>> tab.state(0.5)[0][:2], tab.state(0.5)[1][:2]
    ((0.5, 1.0), (1.0, 2.0))
    """

    def __init__(self, times, joints, q_end=None):
        self.times = np.asarray(times, dtype=float)
        self.joints = np.asarray(joints, dtype=float)
        if self.times.ndim != 1 or len(self.times) < 2 or self.joints.shape != (len(self.times), 6):
            raise ValueError("TableTrajectory needs times (N,), joints (N, 6), N >= 2")
        self.t0 = float(self.times[0])
        self.t1 = float(self.times[-1])
        self.q_end = tuple(float(v) for v in (self.joints[-1] if q_end is None else q_end))
        self._peak = None

    def peak_speeds(self):
        """Largest ``|Δq_i|/Δt`` between neighbouring nodes."""
        if self._peak is None:
            rates = np.abs(np.diff(self.joints, axis=0)) / np.diff(self.times)[:, None]
            self._peak = tuple(np.max(rates, axis=0).tolist())
        return self._peak

    def state(self, t):
        if t >= self.t1:
            return self.q_end, _ZERO6
        if t <= self.t0:
            return tuple(self.joints[0].tolist()), _ZERO6
        k = int(np.searchsorted(self.times, t, side="right")) - 1
        k = min(max(k, 0), len(self.times) - 2)
        t_a, t_b = self.times[k], self.times[k + 1]
        w = (t - t_a) / (t_b - t_a)
        qa, qb = self.joints[k], self.joints[k + 1]
        q = qa + (qb - qa) * w
        qd = (qb - qa) / (t_b - t_a)
        return tuple(q.tolist()), tuple(qd.tolist())
