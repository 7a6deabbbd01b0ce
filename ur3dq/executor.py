"""The one executor of a plan: pose by pose, or blended, with the same guarantees.

:func:`execute` runs a checked :class:`ur3dq.plan_model.Plan` on a
connected :class:`ur3dq.link.Link`:

* **pose by pose** (no blend radius anywhere): each step is its own program
  (``movej`` through :meth:`Link.movej`, a Cartesian step as a ``movel`` or
  ``movep`` program through :meth:`Link.run_program`, lines from
  :mod:`ur3dq.motion_program`), and every arrival is verified at rest
  (joints and forward kinematics against the stored pose).  A Cartesian
  step must start where its path was checked from, and the TCP measured in
  every state message must stay within :data:`ur3dq.plan_model.PATH_TOLERANCE`
  of the planned path (the largest distance is reported per step).
* **blended** (``blend`` > 0, or poses with their own ``r=``): the whole path
  is one program (:func:`ur3dq.blend.prepare`); the arm passes near the via
  poses, the last one is reached and verified; the last pose passed is
  tracked from the joints.

* **actions** (v2 ``!`` lines: outputs, waits, waiting for an input) run
  after their pose's arrival was verified at rest (:func:`run_actions`);
  such a pose is a stop point, so a blended plan is cut there into parts.

Both check the controller before anything is sent, and send ``stopj`` on
*every* failure or abort path (robot not ready, connection lost or stale,
not arrived, left the path, Ctrl-C, any other exception); the error names
the pose moved to and the last pose reached or passed.  A refusal before
anything was sent sends nothing (``stop_own_motion``).  No failure path
touches the digital outputs: a gripper that holds a part keeps it, and the
error of an action says so.

Units: rad, rad/s, m, s.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from ur3dq.errors import ConnectionFailure, Interrupted, RobotNotReady, UsageError, in_context
from ur3dq.plan_model import (
    PATH_TOLERANCE,
    POSITION_TOLERANCE,
    ROTATION_TOLERANCE,
    SETTLE_TIMEOUT,
    LeftPath,
    MoveTooLarge,
    NotArrived,
    Plan,
    Progress,
    StepResult,
    check_first_move,
    check_segment_start,
    plan_fk,
    verify_arrival,
)

__all__ = ["execute", "run_actions", "stop_own_motion", "PathTracker"]


def _last(results):
    return results[-1].step.name if results else None


def _context(step, results, moving=True):
    """Where a failure came: during a move that was sent, or before a move (nothing sent for it)."""
    last = _last(results)
    if not moving and not results:
        return f"before the first move (to pose '{step.name}', line {step.line}); no pose was reached yet"
    if not moving:
        return (f"before the move to pose '{step.name}' (line {step.line}) was sent; "
                f"the last pose reached was '{last}'")
    reached = f"the last pose reached was '{last}'" if last else "no pose was reached yet"
    return f"during the move to pose '{step.name}' (line {step.line}); {reached}"


def _with_advice(new, old):
    """``new`` keeps ``old``'s advice (so a later context still puts it last)."""
    new.advice = getattr(old, "advice", None)
    return new


class _Deviation:
    """The largest distance of measured TCP positions from a planned polyline (a Cartesian segment)."""

    def __init__(self, plan, step):
        from ur3dq.dualquat import dq_translation

        self.robot = plan.robot
        self.model = plan.model
        self.tcp = None if not np.any(plan.tcp) else plan.tcp
        self.points = dq_translation(np.asarray(step.segment.poses, dtype=float))
        self.largest = 0.0
        self.step = step

    def update(self, joints, fraction):
        from ur3dq.dualquat import dq_translation

        p = dq_translation(plan_fk(joints, self.robot, self.tcp, self.model))[0]
        a, b = self.points[:-1], self.points[1:]
        ab = b - a
        nn = np.einsum("ij,ij->i", ab, ab)
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(nn > 0, nn, 1.0), 0.0, 1.0)
        d = float(np.min(np.linalg.norm(p - (a + t[:, None] * ab), axis=1)))
        self.largest = max(self.largest, d)
        if d > PATH_TOLERANCE:
            kind = "straight line" if self.step.move == "l" else "screw path"
            raise LeftPath(f"the TCP left the planned {kind} to pose '{self.step.name}' (line {self.step.line}) by "
                           f"{d * 1000:.1f} mm at {100 * fraction:.0f} % (more than {PATH_TOLERANCE * 1000:g} mm)")


def _run_segment(plan, step, link, current, timeout, moving):
    """Execute one Cartesian move as its own program; returns its :class:`_Deviation`."""
    from ur3dq import motion_program

    check_segment_start(plan, step, current)
    deviation = _Deviation(plan, step)

    def progress(fraction, joints):
        deviation.update(joints, fraction)
        moving(fraction, joints)

    text = motion_program.program("ur3dq_move", [step], [0.0], plan.speed, plan.acc, plan.tcp)
    link.run_program(text, step.duration, on_progress=progress, timeout=timeout, target=step.target)
    return deviation


def execute(plan: Plan, link, on_progress: Callable[[Progress], None] | None = None,
            joint_tolerance=None, position_tolerance=POSITION_TOLERANCE,
            rotation_tolerance=ROTATION_TOLERANCE, timeout=None, blend=None) -> list:
    """Run a plan on the robot: pose by pose, or blended, with each pose's actions (see the module docstring).

    ``blend`` (m, 0 ≤ R ≤ 2): the blend radius at the poses without their own
    ``r=``; the path is blended when any pose but the last asks for a radius
    above 0 (its own or ``blend``) and it has more than one move, else it runs
    pose by pose.  A pose with actions (v2 ``!`` lines) is a stop point: the
    plan is cut after it, each part runs as above (blended or pose by pose),
    and the actions run (:func:`run_actions`) once the part's last pose was
    reached and verified.  The other parameters, the results (a blended part
    gives one, for its last pose) and the errors are those of
    :func:`_execute_poses` (pose by pose), :func:`_execute_blended`
    (blended) and :func:`run_actions`.
    """
    from ur3dq.blend_path import check_blend, requested_radii

    radius = 0.0 if blend is None else check_blend(blend)
    kwargs = dict(on_progress=on_progress, joint_tolerance=joint_tolerance, position_tolerance=position_tolerance,
                  rotation_tolerance=rotation_tolerance, timeout=timeout)
    results: list = []
    for part in _stop_sections(plan):
        if len(part.steps) > 1 and np.any(requested_radii(part, radius)[:-1] > 0):
            try:
                results += _execute_blended(part, link, radius, before=results, total=len(plan.steps), **kwargs)
            except BaseException as exc:
                if results:
                    _carry(exc, results)        # the poses earlier parts reached (run --json lists them)
                raise
        else:
            results += _execute_poses(part, link, before=results, total=len(plan.steps), **kwargs)
        if part.steps and part.steps[-1].actions:
            run_actions(part.steps[-1], link, results, on_progress, len(plan.steps))
    return results


def _stop_sections(plan: Plan) -> list:
    """``plan`` cut after every step with actions: the parts that run as one (their last step's actions after them)."""
    import dataclasses

    n = len(plan.steps)
    cuts = [k + 1 for k, step in enumerate(plan.steps) if step.actions and k + 1 < n]
    if not cuts:
        return [plan]
    bounds = [0] + cuts + [n]
    return [dataclasses.replace(plan, steps=plan.steps[a:b]) for a, b in zip(bounds, bounds[1:])]


#: Seconds an output may take to show in the state stream after it was set.
OUTPUT_TIMEOUT = 2.0
#: Longest sleep between two readiness checks of a ``wait`` [s]: the secondary stream's period (a check may
#: ask the dashboard on a CB3 that reports "paused" while idle, so not faster).
WAIT_POLL = 0.1


def _action_where(action, step) -> str:
    return f"'! {action.text(exact=False)}' (line {action.line}) after pose '{step.name}'"


def run_actions(step, link, results, on_progress=None, total=None) -> None:
    """Run the actions after ``step`` in order; the arm is at rest at ``step``'s pose (its arrival was verified).

    * ``do`` / ``tool_do``: :meth:`ur3dq.link.Link.set_digital_output`, which
      waits until the state stream shows the output at its value;
    * ``wait``: waits its seconds, checking the robot stays ready;
    * ``wait_di``: :meth:`ur3dq.link.Link.wait_digital_input` with its
      timeout; a timeout raises :class:`ur3dq.errors.InputTimeout`.

    Each action is reported to ``on_progress`` as a :class:`Progress` of
    kind ``"action"`` (``step`` the pose, ``action`` the action) before it
    runs.  Every failure (robot not ready, connection lost, a timed-out
    input, Ctrl-C) sends ``stopj`` and says which action and pose; the
    digital outputs are left as they are (a gripper keeps its part).
    """
    from ur3dq.errors import InputTimeout

    notify = on_progress or (lambda event: None)
    last = step.name
    action = None
    try:
        for action in step.actions:
            link.check_ready()
            notify(Progress("action", step, total or 0, 1.0, None, None, action))
            if action.kind in ("do", "tool_do"):
                link.set_digital_output(action.number, action.value, tool=action.kind == "tool_do",
                                        timeout=OUTPUT_TIMEOUT)
            elif action.kind == "wait":
                deadline = time.monotonic() + action.seconds
                while (left := deadline - time.monotonic()) > 0:
                    time.sleep(min(WAIT_POLL, left))
                    link.check_ready()
            elif action.kind == "wait_di":
                def tick(status):
                    problem = status.problem
                    if problem is not None:
                        raise RobotNotReady(f"The robot stopped: {problem[1]}", state=problem[0])
                if not link.wait_digital_input(action.number, action.value, action.seconds, on_tick=tick):
                    raise InputTimeout(
                        f"Input {action.number} did not become {int(action.value)} within {action.seconds:g} s "
                        f"(the action {_action_where(action, step)}); the run stopped there with the arm at "
                        f"'{last}', the outputs left as they are.", last_pose=last)
            else:                                  # the reader knows no other kind
                raise UsageError(f"unknown action {action.kind!r} on line {action.line}.")
    except KeyboardInterrupt:
        sent = stop_own_motion(link)
        where = f"during the action {_action_where(action, step)}" if action is not None else "before an action"
        error = Interrupted(f"Interrupted {where}; the arm stands at '{last}', the outputs are left as they are"
                            f"{_stop_note(sent)}.")
        error.last_pose = last
        raise _carry(error, results) from None
    except InputTimeout as exc:
        sent = stop_own_motion(link)
        raise _carry(InputTimeout(f"{str(exc).rstrip('.')}{_stop_note(sent)}.", last_pose=last), results) from None
    except RobotNotReady as exc:
        sent = stop_own_motion(link)
        raise _carry(_with_advice(RobotNotReady(
            in_context(exc, f"during the action {_action_where(action, step)}; the outputs are left as they are"
                            + _stop_note(sent)), state=exc.state, last_pose=last), exc), results) from exc
    except ConnectionFailure as exc:
        stop_own_motion(link)
        raise _carry(_with_advice(ConnectionFailure(
            in_context(exc, f"during the action {_action_where(action, step)}; the outputs are left as they are"),
            last_pose=last), exc), results) from exc
    except BaseException as exc:
        stop_own_motion(link)
        _carry(exc, results)
        raise


def _execute_poses(plan: Plan, link, on_progress: Callable[[Progress], None] | None = None,
                   joint_tolerance=None, position_tolerance=POSITION_TOLERANCE,
                   rotation_tolerance=ROTATION_TOLERANCE, timeout=None, before=(), total=None) -> list:
    """Move through a plan pose by pose, verifying each arrival.

    Parameters
    ----------
    plan : Plan
        From :func:`plan`.
    link : ur3dq.link.Link
        A connected link (``check_ready``, ``joints``, ``movej``,
        ``wait_still``, ``stopj``).
    on_progress : callable, optional
        Called with a :class:`Progress` at each step's start, while moving
        and on arrival.  An exception raised by it aborts the run (with
        ``stopj``).
    joint_tolerance, position_tolerance, rotation_tolerance : float
        Arrival tolerances [rad, m, rad]; ``joint_tolerance`` None: the one
        that agrees with ``position_tolerance`` (:func:`joint_tolerance`).
    timeout : float, optional
        Per-move timeout [s] handed to ``link.movej`` (default: the link
        derives one from the trapezoid duration).
    before : list of StepResult
        The poses an earlier part of the same run reached (named in errors).
    total : int, optional
        The number of steps of the whole run (Progress.total); default this plan's.

    Returns
    -------
    list of StepResult
        One per step of this plan, all ``reached``.

    Raises
    ------
    MoveTooLarge
        The robot is no longer where the plan assumed and the first move
        would exceed ``plan.max_joint_move`` (nothing moved).
    RobotNotReady, ConnectionFailure, NotArrived, Interrupted
        After ``stopj``; ``last_pose`` names the last pose reached.
    """
    total = len(plan.steps) if total is None else total
    results: list = list(before)
    first_result = len(results)
    notify = on_progress or (lambda event: None)
    step = plan.steps[0] if plan.steps else None
    moving = False
    try:
        link.check_ready()
        current = np.asarray(link.joints(), dtype=float).reshape(6)
        if step is not None:
            check_first_move(plan, step, current)
        for step in plan.steps:
            notify(Progress("start", step, total, 0.0, current))
            link.check_ready()
            began = time.monotonic()

            def _moving(fraction, joints, _step=step):
                notify(Progress("moving", _step, total, float(fraction), np.asarray(joints, dtype=float)))

            sent_before = getattr(link, "programs_sent", None)
            moving = True
            deviation = None
            try:
                if step.move == "j":
                    link.movej(step.target, acc=plan.acc if step.acc is None else step.acc,
                               vel=plan.speed if step.speed is None else step.speed, timeout=timeout,
                               on_progress=_moving)
                else:
                    deviation = _run_segment(plan, step, link, current, timeout, _moving)
            except BaseException:
                moving = sent_before is None or link.programs_sent != sent_before   # nothing sent: nothing moved
                raise
            # Verify at rest: the program has ended and the joints no longer change
            # (also keeps a short or zero move's program from overlapping the next check).
            actual = np.asarray(link.wait_still(timeout=SETTLE_TIMEOUT), dtype=float).reshape(6)
            joint_error, position_error, rotation_error, reached = verify_arrival(
                step, actual, plan.robot, plan.tcp, joint_tolerance, position_tolerance, rotation_tolerance,
                model=plan.model)
            if not reached:
                raise NotArrived(
                    f"Pose '{step.name}' (line {step.line}) was not reached: the arm stopped "
                    f"{math.degrees(joint_error):.3f}° (joints) and {position_error * 1000:.3f} mm from it; "
                    + (f"the last pose reached was '{_last(results)}'." if results else "no pose was reached yet."),
                    last_pose=_last(results),
                )
            result = StepResult(step, actual, joint_error, position_error, rotation_error, True,
                                time.monotonic() - began, None if deviation is None else deviation.largest)
            results.append(result)
            current = actual
            moving = False
            notify(Progress("arrived", step, total, 1.0, actual, result))
    except KeyboardInterrupt:
        sent = stop_own_motion(link)
        where = _context(step, results, moving) if step is not None else "before the first move"
        error = Interrupted(f"Interrupted {where}{_stop_note(sent)}.")
        error.last_pose = _last(results)
        raise _carry(error, results) from None
    except (NotArrived, MoveTooLarge) as exc:
        stop_own_motion(link)
        _carry(exc, results)
        raise
    except RobotNotReady as exc:
        sent = stop_own_motion(link)
        raise _carry(_with_advice(RobotNotReady(in_context(exc, _context(step, results, moving) + _stop_note(sent)),
                                                state=exc.state, last_pose=_last(results)), exc), results) from exc
    except ConnectionFailure as exc:
        stop_own_motion(link)
        raise _carry(_with_advice(ConnectionFailure(in_context(exc, _context(step, results, moving)),
                                                    last_pose=_last(results)), exc), results) from exc
    except BaseException as exc:
        stop_own_motion(link)
        _carry(exc, results)
        raise
    return results[first_result:]


def _carry(error, results):
    """``error`` with ``.results``: the :class:`StepResult` s reached before it (``run --json`` prints them)."""
    try:
        error.results = list(results)
    except AttributeError:          # an exception type without a __dict__
        pass
    return error


def stop_own_motion(link) -> bool:
    """``link.stopj()`` on a failure path: True when a stop was sent.

    :meth:`ur3dq.link.Link.stopj` sends ``stopj`` only while a program that
    this ur3dq sent may be running, so a refusal before any motion (the
    operator's program is playing, the robot is not ready) sends nothing to
    the controller and aborts nobody's work.  Never raises.
    """
    try:
        return link.stopj() is not False
    except Exception:
        return False


def _stop_note(sent) -> str:
    return "; stopj was sent" if sent else "; nothing was sent to the controller"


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


def _execute_blended(plan: Plan, link, blend, on_progress: Callable[[Progress], None] | None = None,
                     joint_tolerance=None, position_tolerance=POSITION_TOLERANCE,
                     rotation_tolerance=ROTATION_TOLERANCE, timeout=None, before=(), total=None) -> list:
    """Run a plan as one blended program and verify the final arrival.

    Parameters
    ----------
    plan : Plan
        From :func:`ur3dq.runner.plan`.
    link : ur3dq.link.Link
        Connected (``check_ready``, ``joints``, ``status``, ``run_program``,
        ``wait_still``, ``stopj``).
    blend : float
        Blend radius R [m] at the poses without their own ``r=`` (clamped per
        pose, see :func:`ur3dq.blend.blend_radii`); :func:`execute` chose this
        path because some radius is above 0.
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
    before, total
        As for :func:`_execute_poses` (a part of a run cut at stop points).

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
    from ur3dq.blend_path import check_blend, prepare

    radius = check_blend(blend)
    steps = plan.steps
    total = len(steps) if total is None else total
    notify = on_progress or (lambda event: None)
    tracker = None
    reached_before = before[-1].step if before else None

    def passed():
        if tracker is None or tracker.segment == 0:
            return reached_before
        return steps[tracker.segment - 1]

    sent_before = getattr(link, "programs_sent", None)

    def context():
        if tracker is None or (sent_before is not None and link.programs_sent == sent_before):
            where = (f"the last pose reached was '{reached_before.name}'" if reached_before is not None
                     else "no pose was passed yet")
            return f"before the blended path to pose '{steps[-1].name}' (line {steps[-1].line}) was sent; {where}"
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
        for k in range(tracker.segment, len(steps) - 1):
            notify(Progress("passed", steps[k], total, 1.0, actual))
        tracker.segment = len(steps) - 1
        last = steps[-1]
        joint_error, position_error, rotation_error, reached = verify_arrival(
            last, actual, plan.robot, plan.tcp, joint_tolerance, position_tolerance, rotation_tolerance,
            model=plan.model)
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


