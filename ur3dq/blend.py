"""A whole plan as one blended URScript program: the behaviour behind ``ur3dq run --blend R``.

``ur3dq.runner.execute`` moves pose by pose and stops at each pose; with a
blend radius the path is sent as *one* program::

    def ur3dq_path():
      movej([q1], a=A, v=V, r=r1)
      movej([q2], a=A, v=V, r=r2)
      …
      movej([qn], a=A, v=V, r=0.0)
    end

so the arm does not stop at the intermediate poses: it leaves each one's
path when its TCP comes within ``r_k`` of it and joins the next move (a
joint-space blend; UR's manual: such blends "may deviate from the course
specified by the waypoints").  The intermediate poses are therefore *passed
near*, never reached exactly; only the last one is (``r = 0``) and only its
arrival is verified (same tolerances as :func:`ur3dq.runner.execute`).

Units and frames
----------------
Blend radii in m (URScript's ``r``: a sphere around the TCP position of
the via pose, in the base frame), joints in rad, speeds rad/s and
accelerations rad/s² of the leading axis, durations in s.

Blend radii (decision)
----------------------
The requested radius ``R`` (0 ≤ R ≤ :data:`UR_BLEND_MAX`, else
:class:`ur3dq.errors.UsageError`) is *clamped* per pose, never enlarged:
``r_k = min(R, d_in/2, d_out/2)`` where ``d_in`` and ``d_out`` are the
straight-line distances between the TCP positions at the ends of the move
into and out of pose ``k``.  A movej's TCP path is at least as long as that
chord, so two neighbouring blend spheres never overlap and no sphere holds
a neighbouring pose (a real controller skips overlapping blends with a
warning, which would change the path).  The distance is taken as the
smallest over the plan's TCP, the bare flange and any TCP offset the
controller reports, so the controller's own TCP cannot make the spheres
overlap.  The last move has ``r = 0``; a pose whose neighbouring move does
not move the TCP gets ``r = 0`` (the arm stops there).  Clamping only ever
brings the path *closer* to the taught poses; the plan shows every
effective radius and names the clamped poses.

Safety
------
* Everything is built from a checked :class:`ur3dq.runner.Plan` (every pose
  validated and solved before anything moves); the program contains only
  joint vectors (lossless numbers) and the plan's speed and acceleration,
  no pose names or other text.
* :func:`execute_blended` uses :meth:`ur3dq.link.Link.run_program`: ready
  check first, the program seen running then ended, the safety state
  watched on every state message; *every* failure or abort path sends
  ``stopj`` and names the last pose passed (tracked from the joints along
  the path).
* ``R = 0`` (or a one-move plan) is exactly :func:`ur3dq.runner.execute`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ur3dq import kinematics
from ur3dq.dualquat import dq_translation
from ur3dq.errors import ConnectionFailure, Interrupted, RobotNotReady, UsageError, in_context
from ur3dq.moves import BLEND_MAX
from ur3dq.runner import (
    POSITION_TOLERANCE,
    ROTATION_TOLERANCE,
    SETTLE_TIMEOUT,
    MoveTooLarge,
    NotArrived,
    Plan,
    Progress,
    StepResult,
    check_first_move,
    check_segment_start,
    execute,
    _stop_note,
    _with_advice,
    move_duration,
    stop_own_motion,
    verify_arrival,
)

#: Largest blend radius accepted [m] (ur_rtde's ``UR_BLEND_MAX``).
UR_BLEND_MAX = BLEND_MAX
#: Name of the URScript function the path is sent as.
PROGRAM_NAME = "ur3dq_path"

__all__ = ["UR_BLEND_MAX", "PROGRAM_NAME", "BlendedPath", "check_blend", "blend_radii", "prepare",
           "blended_program", "execute_blended", "PathTracker"]


def check_blend(blend) -> float:
    """The blend radius as a float [m]; UsageError unless 0 ≤ R ≤ :data:`UR_BLEND_MAX`.

    >>> check_blend(0.02), check_blend(0)
    (0.02, 0.0)
    >>> check_blend(2.5)
    Traceback (most recent call last):
    ...
    ur3dq.errors.UsageError: --blend 2.5 m is not a blend radius between 0 and 2 m.
    """
    try:
        value = float(blend)
    except (TypeError, ValueError):
        raise UsageError(f"--blend {blend!r} is not a number of metres.") from None
    if not (math.isfinite(value) and 0.0 <= value <= UR_BLEND_MAX):
        raise UsageError(f"--blend {blend!r} m is not a blend radius between 0 and {UR_BLEND_MAX:g} m.")
    return value


def _tcp_list(plan, tcps):
    found = []
    for t in [plan.tcp, np.zeros(6), *tcps]:
        if t is None:
            continue
        t = np.asarray(t, dtype=float).reshape(6)
        if np.all(np.isfinite(t)) and not any(np.allclose(t, u, rtol=0, atol=1e-12) for u in found):
            found.append(t)
    return found


def _points(plan, start):
    """Joints (n+1, 6): the start followed by every step's target."""
    first = plan.steps[0].start if start is None else np.asarray(start, dtype=float).reshape(6)
    return np.vstack([first] + [s.target for s in plan.steps])


def blend_radii(plan: Plan, blend, start=None, tcps=()) -> np.ndarray:
    """Effective blend radius of every move of ``plan`` [m], shape (n,).

    ``r_k = min(R, d_in/2, d_out/2)`` for every move but the last (``r = 0``);
    ``d_in``, ``d_out`` are the chords between the TCP positions at the ends
    of the moves into and out of pose ``k`` (smallest over the plan's TCP,
    the flange and ``tcps``).

    Parameters
    ----------
    plan : Plan
    blend : float
        Requested radius R [m], 0 ≤ R ≤ :data:`UR_BLEND_MAX`.
    start : array_like, shape (6,), optional
        Joints the path starts from [rad]; default the plan's first start.
    tcps : sequence of array_like (6,)
        Further TCP offsets to respect (e.g. the controller's active one).

    Examples
    --------
    Base turns of 0.4 rad and 0.08 rad (TCP chords ≈ 0.13 m and 0.027 m), R = 0.03 m:

    >>> from ur3dq import runner, posefile
    >>> import dataclasses
    >>> from ur3dq.kinematics import forward_kinematics
    >>> qs = [[0.0, -1.5, 1.5, -1.5, -1.5, 0.0], [0.4, -1.5, 1.5, -1.5, -1.5, 0.0], [0.48, -1.5, 1.5, -1.5, -1.5, 0.0]]
    >>> pf = posefile.parse(posefile.header_lines("UR3"), path="demo")
    >>> pf = dataclasses.replace(pf, poses=[posefile.Pose(f"p{k}", forward_kinematics(q), np.array(q), 3 + k)
    ...                                     for k, q in enumerate(qs)])
    >>> p = runner.plan(pf, reference=qs[0])
    >>> r = blend_radii(p, 0.03)
    >>> [round(float(x), 6) for x in r]          # p0: no move into it; p2: the end
    [0.0, 0.013261, 0.0]
    >>> rho = float(np.hypot(*forward_kinematics(qs[1]).translation[:2]))   # distance from the base axis
    >>> bool(np.isclose(r[1], 0.5 * 2 * rho * math.sin(0.08 / 2)))        # half the chord of a 0.08 rad base turn
    True
    """
    radius = check_blend(blend)
    n = len(plan.steps)
    if n == 0:
        return np.zeros(0)
    q = _points(plan, start)
    chords = None
    for tcp in _tcp_list(plan, tcps):
        p = dq_translation(kinematics.fk_batch(q, plan.robot, tcp=None if not np.any(tcp) else tcp))
        d = np.linalg.norm(np.diff(p, axis=0), axis=1)          # (n,): chord of move k
        chords = d if chords is None else np.minimum(chords, d)
    requested = requested_radii(plan, radius)
    radii = np.zeros(n)
    for k in range(n - 1):
        radii[k] = min(requested[k], 0.5 * chords[k], 0.5 * chords[k + 1])
    return radii


def requested_radii(plan: Plan, blend) -> np.ndarray:
    """The radius asked for at every pose [m], shape (n,): the pose's own ``r=`` (v2 files), else ``blend``."""
    radius = check_blend(blend)
    return np.array([radius if getattr(s, "blend", None) is None else float(s.blend) for s in plan.steps])


@dataclass(frozen=True)
class BlendedPath:
    """A plan made into one blended program (from :func:`prepare`).

    Attributes
    ----------
    radius : float
        The requested radius R [m].
    radii : ndarray, shape (n,)
        The effective radius of every move [m] (last one 0).
    clamped : tuple of str
        Names of the via poses whose radius is below R.
    program : str
        The URScript program (``def ur3dq_path(): … end``, newline-terminated).
    duration : float
        Upper bound of its duration at 100 % speed [s]: the sum of the
        moves' trapezoids (blending only shortens it).
    start : ndarray, shape (6,)
        The joints the program starts from [rad].
    requested : ndarray, shape (n,)
        The radius asked for at each pose [m]: its own ``r=`` or R.
    """

    radius: float
    radii: np.ndarray
    clamped: tuple
    program: str
    duration: float
    start: np.ndarray
    requested: np.ndarray | None = None

    def to_dict(self):
        return {
            "radius_m": float(self.radius),
            "radii_m": [float(r) for r in self.radii],
            "clamped_at": list(self.clamped),
            "program": self.program,
            "estimated_time_s": float(self.duration),
        }


def prepare(plan: Plan, blend, start=None, tcps=()) -> BlendedPath:
    """Build the blended program of ``plan`` (see :func:`blend_radii` for ``start`` and ``tcps``).

    Examples
    --------
    >>> from ur3dq import runner, posefile
    >>> import dataclasses
    >>> from ur3dq.kinematics import forward_kinematics
    >>> qs = [[0.0, -1.5, 1.5, -1.5, -1.5, 0.0], [0.4, -1.5, 1.5, -1.5, -1.5, 0.0], [0.8, -1.5, 1.5, -1.5, -1.5, 0.0]]
    >>> pf = posefile.parse(posefile.header_lines("UR3"), path="demo")
    >>> pf = dataclasses.replace(pf, poses=[posefile.Pose(f"p{k}", forward_kinematics(q), np.array(q), 3 + k)
    ...                                     for k, q in enumerate(qs)])
    >>> path = prepare(runner.plan(pf, reference=[-0.4, -1.5, 1.5, -1.5, -1.5, 0.0]), 0.01)
    >>> print(path.program, end="")
    def ur3dq_path():
      movej([0.0,-1.5,1.5,-1.5,-1.5,0.0], a=1.0, v=0.5, r=0.01)
      movej([0.4,-1.5,1.5,-1.5,-1.5,0.0], a=1.0, v=0.5, r=0.01)
      movej([0.8,-1.5,1.5,-1.5,-1.5,0.0], a=1.0, v=0.5, r=0.0)
    end
    >>> path.duration            # 3 × (0.4/0.5 + 0.5/1.0)
    3.9000000000000004
    """
    from ur3dq import motion_program

    radius = check_blend(blend)
    if not plan.steps:
        raise UsageError(f"{plan.path} has no moves to blend.")
    q = _points(plan, start)
    radii = blend_radii(plan, radius, start=q[0], tcps=tcps)
    text = motion_program.program(PROGRAM_NAME, plan.steps, radii, plan.speed, plan.acc, plan.tcp)
    duration = 0.0
    for k, step in enumerate(plan.steps):
        if step.move == "j":
            v = plan.speed if step.speed is None else step.speed
            a = plan.acc if step.acc is None else step.acc
            duration += move_duration(float(np.max(np.abs(q[k + 1] - q[k]))), v, a)
        else:
            duration += float(step.duration)
    requested = requested_radii(plan, radius)
    clamped = tuple(step.name for step, r, want in zip(plan.steps[:-1], radii[:-1], requested[:-1]) if r < want)
    return BlendedPath(radius=radius, radii=radii, clamped=clamped, program=text,
                       duration=float(duration), start=q[0].copy(), requested=requested)


def blended_program(plan: Plan, blend, start=None, tcps=()) -> str:
    """The URScript text of ``plan`` as one program with blend radius ``blend`` [m] (:func:`prepare`).

    >>> from ur3dq import runner, posefile
    >>> import dataclasses
    >>> from ur3dq.kinematics import forward_kinematics
    >>> q = [0.1, -1.4, 1.2, -1.3, -1.5, 0.2]
    >>> pf = posefile.parse(posefile.header_lines("UR3"), path="demo")
    >>> pf = dataclasses.replace(pf, poses=[posefile.Pose("a", forward_kinematics(q), np.array(q), 3)])
    >>> blended_program(runner.plan(pf, reference=q), 0.05).splitlines()[1]
    '  movej([0.1,-1.4,1.2,-1.3,-1.5,0.2], a=1.0, v=0.5, r=0.0)'
    """
    return prepare(plan, blend, start=start, tcps=tcps).program


class PathTracker:
    """Where along a path of joint-space segments the arm is (the last pose passed).

    Segment ``k`` runs from ``points[k]`` to ``points[k + 1]`` (joints,
    rad).  Each sample is projected on the current segment and the next
    few; the tracker moves on when a later segment fits clearly better or
    the arm goes backwards on the current one (so paths that return along
    the same line are followed), never backwards.

    Examples
    --------
    >>> t = PathTracker([[0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0]])
    >>> [t.update([x, 0, 0, 0, 0, 0]) for x in (0.2, 0.9, 1.0, 0.8, 0.3)]
    [0, 0, 0, 1, 1]
    >>> round(t.fraction, 3)          # 0.7 of the 2 rad path
    0.85
    """

    LOOKAHEAD = 3
    T_SLACK = 0.02       # how far t may go back on a segment (fraction) before it counts as backwards
    D_SLACK = 1e-3       # rad: how much better a later segment must fit

    def __init__(self, points):
        self.points = np.asarray(points, dtype=float).reshape(-1, 6)
        if len(self.points) < 2:
            raise ValueError("a path needs at least two points")
        self.lengths = np.max(np.abs(np.diff(self.points, axis=0)), axis=1)
        self.cumulative = np.concatenate([[0.0], np.cumsum(self.lengths)])
        self.segment = 0
        self._t_max = 0.0
        self._t = 0.0

    def _project(self, k, q):
        a, b = self.points[k], self.points[k + 1]
        ab = b - a
        nn = float(ab @ ab)
        t = 1.0 if nn == 0.0 else float(np.clip((q - a) @ ab / nn, 0.0, 1.0))
        return float(np.linalg.norm(q - (a + t * ab))), t

    def update(self, joints) -> int:
        """Feed one joint sample (6,) [rad]; returns the current segment index."""
        q = np.asarray(joints, dtype=float).reshape(6)
        d_now, t_now = self._project(self.segment, q)
        backwards = t_now < self._t_max - self.T_SLACK
        best = None
        for k in range(self.segment + 1, min(self.segment + 1 + self.LOOKAHEAD, len(self.lengths))):
            d, t = self._project(k, q)
            if best is None or d < best[0] - 1e-12:
                best = (d, t, k)
        if best is not None and (best[0] < d_now - self.D_SLACK or (backwards and best[0] <= d_now + self.D_SLACK)):
            self.segment, t_now = best[2], best[1]
            self._t_max = t_now
        else:
            self._t_max = max(self._t_max, t_now)
        self._t = t_now
        return self.segment

    @property
    def fraction(self) -> float:
        """Progress along the whole path, 0…1, by leading-joint length."""
        total = float(self.cumulative[-1])
        if total <= 0:
            return 1.0
        k = self.segment
        return min(1.0, float(self.cumulative[k] + self._t * self.lengths[k]) / total)




def execute_blended(plan: Plan, link, blend, on_progress: Callable[[Progress], None] | None = None,
                    joint_tolerance=None, position_tolerance=POSITION_TOLERANCE,
                    rotation_tolerance=ROTATION_TOLERANCE, timeout=None) -> list:
    """Run a plan as one blended program and verify the final arrival.

    Parameters
    ----------
    plan : Plan
        From :func:`ur3dq.runner.plan`.
    link : ur3dq.link.Link
        Connected (``check_ready``, ``joints``, ``status``, ``run_program``,
        ``wait_still``, ``stopj``).
    blend : float
        Blend radius R [m] (clamped per pose, see :func:`blend_radii`).
        ``0`` (or a plan of one move) runs :func:`ur3dq.runner.execute`
        instead, which verifies every pose.
    on_progress : callable, optional
        Receives :class:`ur3dq.runner.Progress` events: ``"start"``
        (``step`` = first step), ``"moving"`` (``step`` = the move the arm is
        on, ``fraction`` of the whole path), ``"passed"`` (a via pose was
        passed, ``step`` = its move) and ``"arrived"`` (last step, with
        ``result``).  An exception raised by it aborts (``stopj``).
    joint_tolerance, position_tolerance, rotation_tolerance : float
        Tolerances of the final arrival [rad, m, rad].
    timeout : float, optional
        For the whole program [s]; default ``1.5·T/slider + 1.5 s`` with
        ``T`` the sum of the moves' trapezoids.

    Returns
    -------
    list of StepResult
        One, for the last step (``reached``; ``elapsed`` the whole path).

    Raises
    ------
    MoveTooLarge
        The first move from the robot's actual joints exceeds
        ``plan.max_joint_move`` (nothing moved).
    RobotNotReady, ConnectionFailure, NotArrived, Interrupted
        After ``stopj``; ``last_pose`` names the last pose passed (None if
        none was).
    """
    radius = check_blend(blend)
    if not np.any(requested_radii(plan, radius)[:-1] > 0) or len(plan.steps) <= 1:
        return execute(plan, link, on_progress=on_progress, joint_tolerance=joint_tolerance,
                       position_tolerance=position_tolerance, rotation_tolerance=rotation_tolerance,
                       timeout=timeout)
    steps = plan.steps
    total = len(steps)
    notify = on_progress or (lambda event: None)
    tracker = None

    def passed():
        if tracker is None or tracker.segment == 0:
            return None
        return steps[tracker.segment - 1]

    sent_before = getattr(link, "programs_sent", None)

    def context():
        if tracker is None or (sent_before is not None and link.programs_sent == sent_before):
            return (f"before the blended path to pose '{steps[-1].name}' (line {steps[-1].line}) was sent; "
                    f"no pose was passed yet")
        last = passed()
        where = (f"the last pose passed was '{last.name}' (line {last.line})" if last is not None
                 else "no pose was passed yet")
        return f"on the blended path to pose '{steps[-1].name}' (line {steps[-1].line}); {where}"

    def last_name():
        last = passed()
        return None if last is None else last.name

    try:
        status = link.check_ready()
        current = np.asarray(status.joints, dtype=float).reshape(6)
        check_first_move(plan, steps[0], current)
        check_segment_start(plan, steps[0], current)
        tcps = [] if status.tcp_offset is None else [status.tcp_offset]
        path = prepare(plan, radius, start=current, tcps=tcps)
        tracker = PathTracker(np.vstack([current] + [s.target for s in steps]))
        notify(Progress("start", steps[0], total, 0.0, current))
        began = time.monotonic()

        def _moving(_fraction, joints):
            before = tracker.segment
            now = tracker.update(joints)
            for k in range(before, now):           # via poses passed since the last sample
                notify(Progress("passed", steps[k], total, tracker.fraction, np.asarray(joints, dtype=float)))
            notify(Progress("moving", steps[now], total, tracker.fraction, np.asarray(joints, dtype=float)))

        link.run_program(path.program, path.duration, on_progress=_moving, timeout=timeout,
                         target=steps[-1].target)
        actual = np.asarray(link.wait_still(timeout=SETTLE_TIMEOUT), dtype=float).reshape(6)
        for k in range(tracker.segment, total - 1):
            notify(Progress("passed", steps[k], total, 1.0, actual))
        tracker.segment = total - 1
        last = steps[-1]
        joint_error, position_error, rotation_error, reached = verify_arrival(
            last, actual, plan.robot, plan.tcp, joint_tolerance, position_tolerance, rotation_tolerance)
        if not reached:
            raise NotArrived(
                f"Pose '{last.name}' (line {last.line}), the end of the blended path, was not reached: the arm "
                f"stopped {math.degrees(joint_error):.3f}° (joints) and {position_error * 1000:.3f} mm from it.",
                last_pose=last_name(),
            )
        result = StepResult(last, actual, joint_error, position_error, rotation_error, True,
                            time.monotonic() - began)
        notify(Progress("arrived", last, total, 1.0, actual, result))
        return [result]
    except KeyboardInterrupt:
        sent = stop_own_motion(link)
        error = Interrupted(f"Interrupted {context()}{_stop_note(sent)}.")
        error.last_pose = last_name()
        raise error from None
    except (NotArrived, MoveTooLarge, UsageError):
        stop_own_motion(link)
        raise
    except RobotNotReady as exc:
        sent = stop_own_motion(link)
        raise _with_advice(RobotNotReady(in_context(exc, context() + _stop_note(sent)), state=exc.state,
                                         last_pose=last_name()), exc) from exc
    except ConnectionFailure as exc:
        stop_own_motion(link)
        raise _with_advice(ConnectionFailure(in_context(exc, context()), last_pose=last_name()), exc) from exc
    except BaseException:
        stop_own_motion(link)
        raise
