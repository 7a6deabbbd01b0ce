"""Plan and execute a pose file: the behaviour behind ``ur3dq run``.

Nothing here prints or parses options; the command line renders what these
functions return, and a script can call them the same way::

    from ur3dq import runner
    from ur3dq.link import Link
    with Link.connect("192.168.1.10") as link:
        plan = runner.plan("poses/pick_and_place.ur3dq", reference=link.joints())
        results = runner.execute(plan, link)

Units and frames
----------------
Joints in rad, joint speeds in rad/s and accelerations in rad/s² of the
*leading axis* (the joint with the largest change, as URScript's ``movej``
defines them), positions in m, durations in s.  Poses are unit dual
quaternions of the TCP (flange when the TCP offset is zero) in the robot's
base frame, as stored in the pose file (``ur3dq.posefile``).

Safety rules implemented here
-----------------------------
* :func:`plan` reads and validates the whole file, solves inverse kinematics
  for *every* pose of the file (also those ``start_at`` skips) and chooses one
  solution per executed pose before anything moves.  Choice reference
  (kinematics.md §5): the joints recorded with the pose, else the previous
  pose's chosen joints, else the robot's current joints (``reference``),
  else (planning offline) the UR home position :data:`HOME`.  Recorded
  joints that reproduce their (unedited) pose exactly are used bit for bit,
  so a file recorded and replayed unchanged returns to exactly the recorded
  joints.
* Every chosen target is re-checked: inside the model's joint limits and its
  forward kinematics reproduces the stored pose (≤ 1e-9 m, 1e-9 rad).
* A move whose largest joint change exceeds ``max_joint_move`` (default π)
  is refused with :class:`MoveTooLarge`, a usage error (exit code 2): the
  pose is reachable, the *path* is what the operator must change (add an
  intermediate pose) or explicitly allow (``--max-joint-move``).  With
  ``loop > 1`` the move from the last pose back to the first is checked too.
* Speeds and accelerations must be positive and not above the model's
  slowest joint limit (UR3: π rad/s, 40 rad/s²); otherwise
  :class:`ur3dq.errors.UsageError` - never silently clipped.
* :func:`execute` checks the controller state before every move (the link
  does it again while waiting), verifies each arrival (joints within
  :data:`JOINT_TOLERANCE` of the target *and* the forward kinematics of the
  actual joints within :data:`POSITION_TOLERANCE` / :data:`ROTATION_TOLERANCE`
  of the stored pose), and sends ``stopj`` on *every* failure or abort path:
  robot not ready (exit 4), connection lost or stale (exit 1), arrival not
  verified (exit 1), Ctrl-C (:class:`ur3dq.errors.Interrupted`, exit 130),
  or any other exception.  Errors name the pose being moved to and the last
  pose reached (``last_pose``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ur3dq import kinematics
from ur3dq.calibrated import (CalibratedRobot, fk_batch_calibrated, forward_kinematics_calibrated, ik_batch_calibrated,
                              solve_calibrated)
from ur3dq.errors import UnreachableError, UsageError
# The one executor, and the plan model it runs, re-exported here (the names scripts use).
from ur3dq.executor import execute, stop_own_motion
from ur3dq.plan_model import (
    JOINT_NAMES,
    JOINT_TOLERANCE,
    PATH_TOLERANCE,
    POSITION_TOLERANCE,
    ROTATION_TOLERANCE,
    SETTLE_TIMEOUT,
    LeftPath,
    MoveTooLarge,
    NotArrived,
    Plan,
    PlanStep,
    Progress,
    StepResult,
    _degrees,
    check_first_move,
    check_segment_start,
    joint_tolerance,
    pose_error,
    checksum_words,
    model_text,
    plan_fk,
    verify_arrival,
)
from ur3dq.timing import move_duration

#: Default leading-axis joint speed of ``run`` [rad/s]: about half the
#: pendant's 60 °/s, a conservative first-run value.
DEFAULT_SPEED = 0.5
#: Default leading-axis joint acceleration of ``run`` [rad/s²] (pendant: 80 °/s²).
DEFAULT_ACC = 1.0
#: The teach pendant's MoveJ defaults (60 °/s, 80 °/s²) [rad/s, rad/s²].
PENDANT_SPEED = math.radians(60)
PENDANT_ACC = math.radians(80)
#: Largest joint change allowed in one move by default [rad].
DEFAULT_MAX_JOINT_MOVE = math.pi
#: Arrival tolerances JOINT_TOLERANCE, POSITION_TOLERANCE, ROTATION_TOLERANCE and
#: joint_tolerance() live in ``ur3dq.tolerances`` (shared with the link); they,
#: SETTLE_TIMEOUT and JOINT_NAMES are re-exported here from ``ur3dq.plan_model``.
#: How closely a chosen IK solution must reproduce its pose before it is sent.
IK_CHECK_TOLERANCE = 1e-9
#: The UR "home" position, the choice reference when planning without a robot.
HOME = (0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0)


# --------------------------------------------------------------------------
# helpers


def _wrap(angles):
    """Angles wrapped to (-π, π]."""
    return np.remainder(np.asarray(angles, dtype=float) + math.pi, 2 * math.pi) - math.pi


def _check_speed(speed, acc, robot):
    max_speed = float(np.min(robot.max_joint_speed))
    max_acc = float(np.min(robot.max_joint_acc))
    for label, value, limit, unit in (("speed", speed, max_speed, "rad/s"), ("acceleration", acc, max_acc, "rad/s²")):
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise UsageError(f"The joint {label} must be a positive number of {unit}, not {value!r}.")
        if value > limit:
            raise UsageError(
                f"The joint {label} {value:g} {unit} is above the {robot.name}'s limit of {limit:g} {unit}; "
                f"choose a value up to {limit:g}."
            )


def _where(path, pose):
    return f"{path}:{pose.line}: pose '{pose.name}'"


def replays_exactly(joints, pose, robot, tcp=None) -> bool:
    """Whether the recorded ``joints`` (6,) [rad] are themselves a solution of ``pose`` (8,), so a run replays them.

    True when they lie within the model's limits and their forward
    kinematics (flange, or TCP with ``tcp``) reproduces the pose to
    :data:`IK_CHECK_TOLERANCE` (m and rad).  A pose that was edited,
    transformed or computed after recording is solved instead.  ``robot``
    may be a :class:`~ur3dq.calibrated.CalibratedRobot`: the FK is then the
    calibrated model's.

    >>> from ur3dq.robots import get_robot
    >>> q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
    >>> pose = kinematics.forward_kinematics(q)
    >>> replays_exactly(q, pose, get_robot("UR3")), replays_exactly([0.5, -1.2, 1.1, -0.7, 0.9, 0.31], pose, get_robot("UR3"))
    (True, False)
    """
    joints = np.asarray(joints, dtype=float)
    limits = np.asarray(robot.joint_limits, dtype=float)
    if np.any(joints < limits[:, 0]) or np.any(joints > limits[:, 1]):
        return False
    if isinstance(robot, CalibratedRobot):
        achieved = forward_kinematics_calibrated(joints, robot, tcp=tcp)
    else:
        achieved = kinematics.forward_kinematics(joints, robot=robot, tcp=tcp)
    dp, dr = pose_error(achieved, pose)
    return dp <= IK_CHECK_TOLERANCE and dr <= IK_CHECK_TOLERANCE


def planning_model(file_kinematics, calibration):
    """The model a file is planned in on an arm with ``calibration``, and what the plan says about it.

    Parameters
    ----------
    file_kinematics : None, "nominal" or tuple of 6 int
        :attr:`ur3dq.posefile.PoseFile.kinematics`: the model the poses were
        recorded in (None: the file does not say, read as nominal).
    calibration : CalibratedRobot or None
        The arm's calibration (:meth:`ur3dq.link.Link.calibration`, or an
        offline ``--calibration`` file); None or a nominal table: nominal.

    Returns
    -------
    model : CalibratedRobot or None
        The calibrated model to plan in; None: the nominal model.
    note : str or None
        One sentence for the plan where the file's model and the arm's
        differ (None where they agree).

    The rules: a calibrated arm plans a file recorded in a calibrated model
    in its own calibration; with the same checksums the recorded joints
    replay bit for bit (their calibrated FK reproduces the pose), with
    other checksums every pose is re-solved so that the TCP goes to the
    same place.  A nominal (or v1) file is planned in the nominal model,
    also on a calibrated arm: its poses are where the nominal model puts
    the recorded joints, so replaying those joints is what returns the arm
    to where it was taught.

    >>> from ur3dq.calibrated import perturbed_calibration
    >>> cal = perturbed_calibration("UR3", seed=1, checksums=[1, 2, 3, 4, 5, 6])
    >>> planning_model((1, 2, 3, 4, 5, 6), cal)[0] is cal, planning_model((9, 2, 3, 4, 5, 6), cal)[1][:40]
    (True, 'The file was recorded in the calibrated ')
    >>> planning_model(None, cal)[0] is None, planning_model(None, None)
    (True, (None, None))
    """
    from ur3dq.calibration_file import planned_model
    from ur3dq.posefile import kinematics_words

    sums = None if file_kinematics in (None, "nominal") else tuple(int(c) for c in file_kinematics)
    own = None if calibration is None or calibration.is_nominal else calibration
    own_sums = None if own is None or own.checksums is None else tuple(own.checksums)
    model = planned_model(file_kinematics, calibration)
    if own is None:
        if sums is None:
            return None, None
        return None, (f"The file was recorded in {kinematics_words(sums)}, but this arm's model is the nominal one: "
                      f"its poses are re-solved in the nominal model and the recorded joints are not replayed.")
    if sums is None:
        return model, (f"This arm is calibrated ({checksum_words(own_sums)}), but the file's poses are in "
                       f"the nominal model: they are planned in the nominal model, so recorded joints replay as "
                       f"taught; poses without recorded joints may land millimetres off (re-record them to store "
                       f"calibrated poses).")
    if sums == own_sums:
        return model, None
    return model, (f"The file was recorded in {kinematics_words(sums)}, this arm's calibration has "
                   f"{checksum_words(own_sums)}: every pose is re-solved in this arm's model so that the TCP goes "
                   f"to the same place, and the recorded joints are not replayed.")


def _solve_one(pose, path, robot, tcp, reference, recorded=None):
    """Solve one pose and choose the solution nearest ``reference``.

    ``recorded`` (the joints stored with the pose) are used as they are
    when they reproduce the pose exactly.  Returns (target (6,), singular,
    configuration).
    """
    # A file accepts |r| = 1 and r·d = 0 within 1e-6 (hand-edited, rounded
    # numbers); solve and check against the nearest rigid pose, which the
    # closed-form IK reproduces exactly, not the raw coefficients.
    rigid = _rigid(pose)
    model = robot if isinstance(robot, CalibratedRobot) else None   # solve in a calibrated model (plan's fallback)
    if model is not None:
        result = solve_calibrated(rigid, model, reference=reference, tcp=tcp)
    else:
        result = kinematics.solve(rigid, robot=robot, reference=reference, tcp=tcp)
    solutions = np.asarray(result.solutions, dtype=float).reshape(-1, 6)
    if len(solutions) == 0:
        reason = result.reason or "no inverse-kinematics solution"
        raise UnreachableError(f"{_where(path, pose)} is out of reach: {reason}.", pose_name=pose.name, reason=reason)
    try:
        target = np.asarray(kinematics.choose(solutions, reference, robot.joint_limits), dtype=float)
        if recorded is not None and replays_exactly(recorded, rigid, robot, tcp):
            # The recorded joints are themselves a solution (the pose was not
            # edited): replay them bit for bit.  The analytic IK agrees with
            # them to ~1e-15 rad except where the pose is insensitive to a
            # joint (elbow stretched: only ~1e-8 rad), which this avoids.
            target = np.asarray(recorded, dtype=float).copy()
    except UnreachableError as exc:
        reason = exc.reason or "outside the joint limits"
        raise UnreachableError(
            f"{_where(path, pose)} is out of reach: every solution is {reason}.", pose_name=pose.name, reason=reason
        ) from None
    limits = np.asarray(robot.joint_limits, dtype=float)
    if np.any(target < limits[:, 0]) or np.any(target > limits[:, 1]):
        raise UnreachableError(
            f"{_where(path, pose)} is out of reach: the chosen solution is outside the joint limits.",
            pose_name=pose.name, reason="outside the joint limits",
        )
    if model is not None:
        achieved = forward_kinematics_calibrated(target, model, tcp=tcp)
    else:
        achieved = kinematics.forward_kinematics(target, robot=robot, tcp=tcp)
    dp, dr = pose_error(achieved, rigid)
    if dp > IK_CHECK_TOLERANCE or dr > IK_CHECK_TOLERANCE:
        reason = f"the solution misses the pose by {dp:.3g} m and {dr:.3g} rad"
        raise UnreachableError(f"{_where(path, pose)} is out of reach: {reason}.", pose_name=pose.name, reason=reason)
    # which analytic solution was chosen (choose may have shifted it by 2π)
    which = int(np.argmin(np.max(np.abs(_wrap(solutions - target)), axis=1)))
    singular_flags = np.asarray(result.singular, dtype=bool).reshape(-1)
    singular = bool(singular_flags[which]) if len(singular_flags) else False
    try:
        configuration = dict(kinematics.configuration(target, robot if model is None else model.robot))
    except Exception:  # a description only; never block a run on it
        configuration = {}
    return target, singular, configuration


def _load(posefile_or_path):
    from ur3dq import posefile

    if isinstance(posefile_or_path, (str, Path)):
        return posefile.read(posefile_or_path)
    return posefile_or_path


# --------------------------------------------------------------------------
# batch planning
#
# plan() solves whole files with array kernels and arrives at exactly what
# the pose-by-pose path (_solve_one in file order) gives: the same targets
# bit for bit, the same flags, configurations, sources and errors.  Per
# pose it decides only where the decision cannot differ:
#
# * recorded joints are replayed when the batch FK reproduces the rigid pose
#   within IK_CHECK_TOLERANCE - _BATCH_MARGIN (refused beyond + margin; in
#   between _solve_one decides);
# * other poses take the scalar IK's own regular solutions (_ik_core, the
#   arithmetic of kinematics.solve) and a vectorised kinematics.choose
#   (every element operation as there); a near tie between two candidates
#   goes to _solve_one;
# * poses that are not clear of every special case of the IK
#   (kinematics.ik_regular: singular or nearly singular wrist, shoulder or
#   elbow at a domain limit), unreachable poses and poses whose FK re-check
#   is not clearly within the tolerance go to _solve_one, which raises or
#   handles them as always.

#: Batch decisions within this of their threshold (FK checks [m, rad], ties between candidate
#: solutions [rad]) are left to the pose-by-pose path.
_BATCH_MARGIN = 1e-12
#: Configuration and singularity decisions within this of their threshold [m, rad] are left to
#: kinematics.configuration and check.singularities.
_DESCRIBE_MARGIN = 1e-9
_NAN48 = [math.nan] * 48


class _NoBatch(Exception):
    """The poses are not plain arrays (odd shapes, non-finite values, narrow joint limits): plan pose by pose."""


def _rigid_rows(c):
    """The nearest rigid poses of coefficients ``(..., 8)``: dq_normalize written element by element.

    One pose and many poses give the same bits (no reductions whose order
    numpy may choose); both planning paths use it.
    """
    c = np.asarray(c, dtype=float)
    r0, r1, r2, r3 = c[..., 0], c[..., 1], c[..., 2], c[..., 3]
    n = np.sqrt(((r0 * r0 + r1 * r1) + r2 * r2) + r3 * r3)[..., None]
    r = c[..., :4] / n
    d = c[..., 4:] / n
    dot = ((r[..., 0] * d[..., 0] + r[..., 1] * d[..., 1]) + r[..., 2] * d[..., 2]) + r[..., 3] * d[..., 3]
    return np.concatenate([r, d - dot[..., None] * r], axis=-1)


def _rigid(pose):
    """The nearest rigid pose of a posefile.Pose, a DualQuaternion."""
    from ur3dq.dualquat import DualQuaternion

    return DualQuaternion._from_array(_rigid_rows(pose.pose.coefficients))


def _wide_limits(robot) -> bool:
    """Every joint range holds [−π, π] (every IK angle as solved, and a 2π shift of any angle)."""
    limits = np.asarray(robot.joint_limits, dtype=float)
    return bool(np.all(limits[:, 0] <= -math.pi - 1e-9) and np.all(limits[:, 1] >= math.pi + 1e-9))


def _within(err, tolerance):
    """FK check in the batch: 1 passed, 0 failed, -1 too close to call (per row)."""
    dp, dr = err
    worst = np.maximum(dp, dr)
    return np.where(worst <= tolerance - _BATCH_MARGIN, 1,
                    np.where(worst > tolerance + _BATCH_MARGIN, 0, -1)).astype(np.int8)


class _Batch:
    """The poses of a plan as arrays, with what the batch planner computes once per pose."""

    def __init__(self, poses, robot, tcp):
        from ur3dq.dualquat import DualQuaternion, dq_conjugate, dq_multiply, dq_normalize

        if not _wide_limits(robot):
            raise _NoBatch("joint limits narrower than [-pi, pi]")
        self.poses = poses
        self.robot = robot
        self.tcp = tcp
        self.limits = np.asarray(robot.joint_limits, dtype=float)
        n = len(poses)
        try:
            dq = DualQuaternion
            coefficients = np.array([p.pose._c if type(p.pose) is dq else np.asarray(p.pose.coefficients, dtype=float)
                                     for p in poses], dtype=float).reshape(n, 8)
            recorded = [p.joints for p in poses]
            self.has_joints = np.array([q is not None for q in recorded], dtype=bool).reshape(n)
            self.joints = np.full((n, 6), np.nan)
            if self.has_joints.any():
                self.joints[self.has_joints] = np.array([q for q in recorded if q is not None],
                                                        dtype=float).reshape(-1, 6)
        except (ValueError, TypeError, AttributeError) as exc:
            raise _NoBatch(str(exc)) from None
        if not (np.all(np.isfinite(coefficients)) and np.all(np.isfinite(self.joints[self.has_joints]))):
            raise _NoBatch("non-finite values")
        with np.errstate(all="ignore"):
            self.rigid = _rigid_rows(coefficients)
        self.rigid.setflags(write=False)
        offset = kinematics._tcp_dq(tcp)
        self.flange = self.rigid if offset is None else dq_multiply(self.rigid, dq_conjugate(dq_normalize(offset)))
        self.regular, self.count = kinematics.ik_regular(self.flange, robot)
        self._exact = None
        self._sols = None            # (n, 8, 6) IK solutions of _ik_core, filled on demand
        self._nsol = np.full(n, -1, dtype=np.int64)

    def exact(self):
        """Per pose: 1 the recorded joints reproduce the pose (as replays_exactly), 0 they do not, -1 unclear."""
        if self._exact is None:
            n = len(self.poses)
            state = np.zeros(n, dtype=np.int8)
            rows = np.flatnonzero(self.has_joints)
            if len(rows):
                q = self.joints[rows]
                lo, hi = self.limits[:, 0], self.limits[:, 1]
                inside = ~(np.any(q < lo, axis=1) | np.any(q > hi, axis=1))
                with np.errstate(all="ignore"):
                    fk = kinematics.fk_batch(q, self.robot, tcp=self.tcp)
                    state[rows] = np.where(inside, _within(pose_error(fk, self.rigid[rows]), IK_CHECK_TOLERANCE), 0)
            self._exact = state
        return self._exact

    def solutions(self, idx):
        """The scalar IK's solutions of poses ``idx`` (regular ones): (len(idx), 8, 6) NaN-padded, and counts.

        A pose whose scalar solve turns out special (never expected: ik_regular
        keeps a margin) gets count -1 and is left to the pose-by-pose path.
        """
        if self._sols is None:
            self._sols = np.full((len(self.poses), 8, 6), np.nan)
        need = idx[self._nsol[idx] == -1]
        if len(need):
            g = kinematics._geometry(self.robot)
            core = kinematics._ik_core
            rows = []
            counts = []
            for c in self.flange[need].tolist():
                flat = core(g, c, None, False)
                if flat[5]:
                    counts.append(-2)
                    rows.append(_NAN48)
                else:
                    flat = flat[4]
                    counts.append(len(flat) // 6)
                    rows.append(flat + _NAN48[len(flat):])
            self._sols[need] = np.array(rows, dtype=float).reshape(-1, 8, 6)
            counts = np.array(counts, dtype=np.int64)
            counts[counts != self.count[need]] = -2     # the scalar path disagrees with ik_regular: let it decide
            self._nsol[need] = counts
        return self._sols[idx], self._nsol[idx]

    def solve(self, idx, refs, use_recorded):
        """Solve poses ``idx`` (int array) with references ``refs`` (len, 6) as _solve_one would.

        ``use_recorded``: the recorded joints are replayed when exact (the
        executed poses; not the skipped ones).  Returns targets (len, 6) and
        ``done`` (len,): False where the pose-by-pose path must decide (its
        target row is then meaningless).  Nothing solved here is singular.
        """
        idx = np.asarray(idx, dtype=np.int64)
        m = len(idx)
        targets = np.full((m, 6), np.nan)
        done = np.zeros(m, dtype=bool)
        if m == 0:
            return targets, done
        solvable = self.regular[idx] & (self.count[idx] > 0)
        replay = np.zeros(m, dtype=bool)
        if use_recorded:
            exact = self.exact()[idx]
            replay = solvable & self.has_joints[idx] & (exact == 1)
            targets[replay] = self.joints[idx[replay]]
            done[replay] = True
            solvable &= ~(self.has_joints[idx] & (exact == -1))      # unclear: _solve_one decides
        pick = np.flatnonzero(solvable & ~replay)
        if len(pick):
            sols, counts = self.solutions(idx[pick])
            chosen, decided = _choose_rows(sols, counts, np.asarray(refs, dtype=float)[pick], self.limits)
            lo, hi = self.limits[:, 0], self.limits[:, 1]
            decided &= ~(np.any(chosen < lo, axis=1) | np.any(chosen > hi, axis=1))
            ok = np.flatnonzero(decided)
            if len(ok):
                with np.errstate(all="ignore"):
                    fk = kinematics.fk_batch(chosen[ok], self.robot, tcp=self.tcp)
                    good = _within(pose_error(fk, self.rigid[idx[pick[ok]]]), IK_CHECK_TOLERANCE) == 1
                decided[ok[~good]] = False
            targets[pick[decided]] = chosen[decided]
            done[pick[decided]] = True
        return targets, done


#: Poses per call of the vectorised choose (its temporaries are 144 numbers per pose).
_CHOOSE_CHUNK = 4096


def _choose_rows(sols, counts, refs, limits):
    """kinematics.choose for many poses at once, after kinematics.solve's shift towards the reference.

    ``sols`` (m, 8, 6) NaN-padded solutions, ``counts`` (m,) how many rows
    are solutions (< 1: none usable here), ``refs`` (m, 6).  Every element
    operation is the one of ``_shift_near`` and ``choose``; only the
    distance between a candidate and the reference is summed in another
    order, so a near tie (within _BATCH_MARGIN) is left undecided.
    Returns (chosen (m, 6), decided (m,)).
    """
    m = sols.shape[0]
    if m > _CHOOSE_CHUNK:           # (m, 8, 3, 6) temporaries: a chunk at a time
        parts = [_choose_rows(sols[i:i + _CHOOSE_CHUNK], counts[i:i + _CHOOSE_CHUNK], refs[i:i + _CHOOSE_CHUNK],
                              limits) for i in range(0, m, _CHOOSE_CHUNK)]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    two_pi = kinematics.TWO_PI
    eps = kinematics.LIMIT_SLACK
    lo, hi = limits[:, 0], limits[:, 1]
    usable = np.arange(8)[None, :] < counts[:, None]
    ref = refs[:, None, :]
    with np.errstate(all="ignore"):
        # kinematics._shift_near (solve with a reference)
        k = np.round((ref - sols) / two_pi)
        out = sols + k * two_pi
        out = np.where(out > hi, out - two_pi, out)
        out = np.where(out < lo, out + two_pi, out)
        bad = (out < lo) | (out > hi)
        s = np.where(bad, sols, out)
        # kinematics.choose
        k = np.round((ref - s) / two_pi)
        cands = s[:, :, None, :] + (k[:, :, None, :] + np.array([-1.0, 0.0, 1.0])[:, None]) * two_pi
        inside = (cands >= lo - eps) & (cands <= hi + eps)
        dist = np.where(inside, np.abs(cands - ref[:, :, None, :]), np.inf)
        j = np.argmin(dist, axis=2)[:, :, None, :]
        dj = np.take_along_axis(dist, j, axis=2)[:, :, 0, :]
        cand = np.take_along_axis(cands, j, axis=2)[:, :, 0, :]
        nearest = np.all(np.isfinite(dj), axis=2)
        m_lo = np.ceil((lo - eps - s) / two_pi)
        m_hi = np.floor((hi + eps - s) / two_pi)
        fits = ~np.any(m_lo > m_hi, axis=2)
        cand = np.where(nearest[:, :, None], cand, s + np.clip(k, m_lo, m_hi) * two_pi)
        usable &= nearest | fits
        cand = np.clip(cand, lo, hi)
        diff = cand - ref
        d = np.sqrt(np.sum(diff * diff, axis=2))
        d = np.where(usable, d, np.inf)
    order = np.argsort(d, axis=1, kind="stable")
    rows = np.arange(m)
    best = d[rows, order[:, 0]]
    second = d[rows, order[:, 1]]
    with np.errstate(invalid="ignore"):            # inf - inf: no second candidate
        decided = np.isfinite(best) & ~(second - best <= _BATCH_MARGIN)
    chosen = cand[rows, order[:, 0]]
    snap = np.max(np.abs(chosen - refs), axis=1) <= kinematics.CHOOSE_SNAP
    chosen = np.where(snap[:, None], refs, chosen)
    return chosen, decided


def _choose_one(sols, ref, lo, hi):
    """:func:`_choose_rows` for one pose in Python floats (the pose-after-pose chains of files without joints).

    ``sols``: list of the pose's solutions (lists of 6 floats), ``ref``,
    ``lo``, ``hi``: lists of 6.  Returns the chosen joints (a list), or None
    where the batch leaves the pose to the pose-by-pose path (no candidate
    near the reference within the limits, a near tie).  Every element
    operation is the one of ``_shift_near`` and ``choose`` (Python's float
    arithmetic is numpy's; ``np.round`` is ``round`` keeping the sign of
    zero).  Solutions whose lower bound on the distance (their 2π-wrapped
    difference from the reference, less LIMIT_SLACK) cannot beat the best
    are not worked out.
    """
    two_pi = kinematics.TWO_PI
    eps = kinematics.LIMIT_SLACK
    slack = 2.0 * eps
    copysign = math.copysign
    bounds = []
    for number, s in enumerate(sols):
        total = 0.0
        for sj, rj in zip(s, ref):
            w = (sj - rj) % two_pi
            w = min(w, two_pi - w) - slack
            if w > 0.0:
                total += w * w
        bounds.append((total, number))
    bounds.sort()
    best = second = math.inf
    best_cand = None
    for bound, number in bounds:
        if math.sqrt(bound) > second + _BATCH_MARGIN:
            break
        cand = []
        total = 0.0
        for sj, rj, low, high in zip(sols[number], ref, lo, hi):
            x = (rj - sj) / two_pi
            out = sj + copysign(float(round(x)), x) * two_pi          # _shift_near
            if out > high:
                out = out - two_pi
            if out < low:
                out = out + two_pi
            if out < low or out > high:
                out = sj
            x = (rj - out) / two_pi                                  # choose
            k = copysign(float(round(x)), x)
            pick = None
            nearest = math.inf
            low_e = low - eps
            high_e = high + eps
            for m in (-1.0, 0.0, 1.0):
                c = out + (k + m) * two_pi
                if c >= low_e and c <= high_e:
                    dist = abs(c - rj)
                    if dist < nearest:
                        nearest, pick = dist, c
            if pick is None:
                return None                 # choose's "any shift that fits" case: left to the pose-by-pose path
            if not pick >= low:
                pick = low
            if not pick <= high:
                pick = high
            cand.append(pick)
            diff = pick - rj
            total += diff * diff
        d = math.sqrt(total)
        if d < best:
            best, second, best_cand = d, best, cand
        elif d < second:
            second = d
    if best_cand is None or not second - best > _BATCH_MARGIN:
        return None
    if max(abs(c - r) for c, r in zip(best_cand, ref)) <= kinematics.CHOOSE_SNAP:
        return list(ref)
    return best_cand


def _configurations(targets, robot):
    """kinematics.configuration of each row of ``targets`` (m, 6): a list of fresh dicts.

    Shoulder: the sign of the wrist-2 point's coordinate along the arm
    plane, ``a2 cos θ2 + a3 cos(θ2 + θ3) + d5 sin θ234`` (the ``v_x`` of
    kinematics.configuration); rows within _DESCRIBE_MARGIN of 0 go to
    kinematics.configuration itself.
    """
    robot_ = robot
    q = np.asarray(targets, dtype=float)
    if len(q) == 0:
        return []
    t2 = q[:, 1]
    t23 = t2 + q[:, 2]
    vx = robot_.a2 * np.cos(t2) + robot_.a3 * np.cos(t23) + robot_.d5 * np.sin(t23 + q[:, 3])
    t3 = kinematics.wrap_angle(q[:, 2])
    t5 = kinematics.wrap_angle(q[:, 4])
    left = vx < 0
    up = (t3 == 0) | ((t3 > 0) == left)
    flipped = ~((t5 >= 0) | (t5 == -kinematics.PI))
    templates = [{"shoulder": "left" if code & 4 else "right", "elbow": "up" if code & 2 else "down",
                  "wrist": "flipped" if code & 1 else "not flipped"} for code in range(8)]
    codes = (4 * left + 2 * up + flipped).tolist()
    out = [dict(templates[code]) for code in codes]
    for i in np.flatnonzero(np.abs(vx) <= _DESCRIBE_MARGIN).tolist():
        try:
            out[i] = dict(kinematics.configuration(q[i], robot_))
        except Exception:  # a description only; never block a run on it
            out[i] = {}
    return out


def _choose_scalar(poses, first, path, robot, tcp, current):
    """The pose-by-pose choice: every pose through _solve_one in file order (the reference of the batch)."""
    for pose in poses[:first]:
        ref = pose.joints if pose.joints is not None else (current if current is not None else np.array(HOME))
        _solve_one(pose, path, robot, tcp, np.asarray(ref, dtype=float))
    chosen = []
    previous = current
    for k, pose in enumerate(poses[first:]):
        if pose.joints is not None:
            ref, source = np.asarray(pose.joints, dtype=float), "recorded"
        elif previous is not None:
            ref, source = previous, ("current" if k == 0 else "previous")
        else:
            ref, source = np.array(HOME), "home"
        target, singular, configuration = _solve_one(pose, path, robot, tcp, ref, recorded=pose.joints)
        chosen.append((target, singular, configuration, source))
        previous = target
    return chosen


def _choose_batch(poses, first, path, robot, tcp, current, batch=None):
    """What _choose_scalar returns, solved with the array kernels (see the notes above _BATCH_MARGIN).

    Raises what _choose_scalar raises: the UnreachableError of the first
    pose in its order (the skipped poses, then the executed ones) that
    fails; raises _NoBatch when the poses are not plain arrays.
    """
    b = _Batch(poses, robot, tcp) if batch is None else batch
    n = len(poses)
    home = np.array(HOME)
    start_ref = current if current is not None else home
    failures = {}

    # skipped poses (before start_at): only proved to be reachable
    skipped = np.arange(first)
    if first:
        refs = np.where(b.has_joints[skipped, None], b.joints[skipped], start_ref)
        _, done = b.solve(skipped, refs, use_recorded=False)
        for i in skipped[~done].tolist():
            ref = poses[i].joints if poses[i].joints is not None else start_ref
            try:
                _solve_one(poses[i], path, robot, tcp, np.asarray(ref, dtype=float))
            except UnreachableError as exc:
                failures[i] = exc
                break           # the first failing skipped pose is the one raised

    m = n - first
    targets = np.full((m, 6), np.nan)
    singular = np.zeros(m, dtype=bool)
    configurations = [None] * m
    scalar_done = np.zeros(m, dtype=bool)

    def fallback(i, ref, recorded):
        target, flag, configuration = _solve_one(poses[i], path, robot, tcp, ref, recorded=recorded)
        targets[i - first] = target
        singular[i - first] = flag
        configurations[i - first] = configuration
        scalar_done[i - first] = True

    # executed poses with recorded joints (their own reference)
    executed = np.arange(first, n)
    with_joints = executed[b.has_joints[first:]]
    t, done = b.solve(with_joints, b.joints[with_joints], use_recorded=True)
    targets[with_joints[done] - first] = t[done]
    for i in with_joints[~done].tolist():
        try:
            fallback(i, np.asarray(poses[i].joints, dtype=float), poses[i].joints)
        except UnreachableError as exc:
            failures[i] = exc
            break

    # executed poses without joints: each one's reference is the previous target
    lacking = executed[~b.has_joints[first:]]
    if len(lacking):
        _solve_chains(b, lacking, first, start_ref, targets, fallback, failures)
    if failures:
        raise failures[min(failures)]

    described = np.flatnonzero(~scalar_done)
    for k, configuration in zip(described.tolist(), _configurations(targets[described], robot)):
        configurations[k] = configuration
    sources = []
    for k in range(m):
        pose = poses[first + k]
        if pose.joints is not None:
            sources.append("recorded")
        elif k == 0:
            sources.append("current" if current is not None else "home")
        else:
            sources.append("previous")
    return [(target, flag, configuration, source) for target, flag, configuration, source
            in zip(targets, singular.tolist(), configurations, sources)]


def _solve_chains(b, lacking, first, start_ref, targets, fallback, failures):
    """The executed poses without joints (``lacking``), each chosen nearest the target before it.

    Their IK solutions are computed once; runs of consecutive such poses are
    then chosen one position at a time, all runs together (a file without
    joints is one run, chosen pose after pose); the FK re-check of those
    targets is done for all of them at the end.  ``fallback(i, ref, None)``
    (_solve_one) takes every pose the batch cannot decide; its
    UnreachableError goes into ``failures`` and ends that run.
    """
    n = len(b.poses)
    count = len(lacking)
    sols = np.full((count, 8, 6), np.nan)
    counts = np.full(count, -2, dtype=np.int64)
    solvable = b.regular[lacking] & (b.count[lacking] > 0)
    if solvable.any():
        sols[solvable], counts[solvable] = b.solutions(lacking[solvable])
    where = np.full(n, -1, dtype=np.int64)
    where[lacking] = np.arange(count)
    heads = lacking[~np.isin(lacking - 1, lacking)]
    ends = lacking[~np.isin(lacking + 1, lacking)]
    lengths = ends - heads + 1
    alive = np.ones(len(heads), dtype=bool)
    lo, hi = b.limits[:, 0], b.limits[:, 1]
    lo_list, hi_list = lo.tolist(), hi.tolist()
    chosen_here = np.zeros(len(targets), dtype=bool)
    if len(heads) <= 4:
        # a few runs (a file without joints is one): each pose after pose in Python floats
        for head, length in zip(heads.tolist(), lengths.tolist()):
            if head == first:
                prev = start_ref.tolist()
            elif np.isfinite(targets[head - 1 - first, 0]):
                prev = targets[head - 1 - first].tolist()
            else:
                continue                                  # after a pose that failed
            for i in range(head, head + length):
                row = int(where[i])
                k = int(counts[row])
                one = _choose_one(sols[row, :k].tolist(), prev, lo_list, hi_list) if k > 0 else None
                if one is not None and all(a <= c <= z for a, c, z in zip(lo_list, one, hi_list)):
                    targets[i - first] = one
                    chosen_here[i - first] = True
                    prev = one
                    continue
                try:
                    fallback(i, np.array(prev), None)
                except UnreachableError as exc:
                    failures[i] = exc
                    break
                prev = targets[i - first].tolist()
        lengths = lengths[:0]
    for step in range(int(lengths.max()) if len(lengths) else 0):
        active = np.flatnonzero(alive & (lengths > step))
        if not len(active):
            break
        idx = heads[active] + step
        prev = np.maximum(idx - 1 - first, 0)
        refs = np.where((idx == first)[:, None], start_ref, targets[prev])
        blocked = (idx != first) & ~np.isfinite(targets[prev, 0])      # after a pose that failed
        if blocked.any():
            alive[active[blocked]] = False
            idx, refs, active = idx[~blocked], refs[~blocked], active[~blocked]
        w = where[idx]
        if len(idx) <= 4:           # a few long runs: Python floats beat numpy's per-call cost
            chosen = np.full((len(idx), 6), np.nan)
            decided = np.zeros(len(idx), dtype=bool)
            for j, (row, k) in enumerate(zip(w.tolist(), counts[w].tolist())):
                if k > 0:
                    one = _choose_one(sols[row, :k].tolist(), refs[j].tolist(), lo_list, hi_list)
                    if one is not None:
                        chosen[j] = one
                        decided[j] = True
        else:
            chosen, decided = _choose_rows(sols[w], counts[w], refs, b.limits)
        decided &= ~(np.any(chosen < lo, axis=1) | np.any(chosen > hi, axis=1))
        targets[idx[decided] - first] = chosen[decided]
        chosen_here[idx[decided] - first] = True
        for j in np.flatnonzero(~decided).tolist():
            try:
                fallback(int(idx[j]), refs[j].copy(), None)
            except UnreachableError as exc:
                failures[int(idx[j])] = exc
                alive[active[j]] = False
    rows = np.flatnonzero(chosen_here)
    if not len(rows):
        return
    with np.errstate(all="ignore"):
        fk = kinematics.fk_batch(targets[rows], b.robot, tcp=b.tcp)
        state = _within(pose_error(fk, b.rigid[rows + first]), IK_CHECK_TOLERANCE)
    for k in rows[state != 1].tolist():
        # the re-check is not clearly passed: _solve_one decides (it chooses the same target, then raises or not)
        i = k + first
        if i != first and not np.isfinite(targets[k - 1, 0]):
            continue                                   # after a pose that failed
        before = targets[k].copy()
        ref = start_ref if i == first else targets[k - 1].copy()
        try:
            fallback(i, ref, None)
        except UnreachableError as exc:
            failures[i] = exc
            continue
        j = i + 1
        while j < n and where[j] >= 0 and targets[j - first - 1].tobytes() != before.tobytes():
            # (never expected) another target than the batch's: the rest of the run follows it, pose by pose
            before = targets[j - first].copy()
            try:
                fallback(j, targets[j - first - 1].copy(), None)
            except UnreachableError as exc:
                failures[j] = exc
                break
            j += 1


def _plan_options(pf, robot, speed, acc, max_joint_move, loop, tcp):
    """plan()'s checks of its options, in its order: (path, robot, tcp) or UsageError."""
    path = str(pf.path)
    from ur3dq.robots import get_robot

    file_robot = get_robot(pf.robot)
    if robot is not None and get_robot(robot).name != file_robot.name:
        raise UsageError(
            f"{path} was recorded for a {file_robot.name}, not a {get_robot(robot).name}; "
            f"its poses cannot be replayed on another model."
        )
    robot = file_robot
    _check_speed(speed, acc, robot)
    if not (isinstance(max_joint_move, (int, float)) and max_joint_move > 0):   # inf: no limit; NaN fails
        raise UsageError(f"--max-joint-move must be a positive angle in rad, not {max_joint_move!r}.")
    if not isinstance(loop, int) or loop < 1:
        raise UsageError(f"--loop must be a whole number of passes of at least 1, not {loop!r}.")
    tcp = np.zeros(6) if tcp is None and pf.tcp is None else np.asarray(pf.tcp if tcp is None else tcp, dtype=float)
    if tcp.shape != (6,) or not np.all(np.isfinite(tcp)):
        raise UsageError("The TCP offset must be six finite numbers: x y z [m] rx ry rz [rad].")
    return path, robot, tcp


# --------------------------------------------------------------------------
# plan


def plan(posefile_or_path, robot=None, reference=None, speed=DEFAULT_SPEED, acc=DEFAULT_ACC, tcp=None,
         max_joint_move=DEFAULT_MAX_JOINT_MOVE, start_at=None, loop=1, tcp_speed=None, tcp_acc=None,
         calibration=None) -> Plan:
    """Read, validate and solve a whole pose file into a checked :class:`Plan`.

    Parameters
    ----------
    posefile_or_path : str, Path or ur3dq.posefile.PoseFile
        The file (read and validated whole here) or an already read one.
    robot : str or Robot, optional
        Must match the file's ``robot`` header when given; default: the file's.
    reference : array_like, shape (6,), optional
        The robot's current joints [rad]: where the first move starts and the
        choice reference of a first pose without recorded joints.  ``None``
        plans offline (first move measured from :data:`HOME`).
    speed, acc : float
        Leading-axis joint speed [rad/s] and acceleration [rad/s²].
    tcp : array_like, shape (6,), optional
        TCP offset ``x y z rx ry rz`` [m, rad] the stored poses are for;
        default: the file's ``tcp`` header.
    max_joint_move : float
        Largest joint change allowed in one move [rad].
    start_at : str, optional
        Name of the first pose to move to; earlier poses are skipped (but
        still solved).
    loop : int
        Number of passes over the selected poses (≥ 1).
    tcp_speed, tcp_acc : float, optional
        TCP speed [m/s] and acceleration [m/s²] of Cartesian moves
        (``move=l``/``move=s`` in a v2 file) without their own ``v``/``a``;
        default :data:`ur3dq.moves.DEFAULT_TCP_SPEED` / ``DEFAULT_TCP_ACC``
        (PolyScope's 250 mm/s, 1200 mm/s²).
    calibration : CalibratedRobot, optional
        The arm's calibration (:meth:`ur3dq.link.Link.calibration`, or read
        from a file offline).  Which model the targets are solved in follows
        :func:`planning_model` (the file's ``# kinematics:`` header against
        this); :attr:`Plan.model` and :attr:`Plan.model_note` say it.

    Returns
    -------
    Plan

    Raises
    ------
    PoseFileError
        Invalid file (every problem listed), exit code 2.
    UsageError
        Bad option values (speed, acc, loop, start_at, robot mismatch); its
        subclass :class:`MoveTooLarge` for a move above ``max_joint_move``.
    UnreachableError
        A pose without an IK solution within the joint limits, named with
        its file line and the reason (exit code 3).

    Notes
    -----
    The whole file is solved with array kernels (``kinematics.fk_batch``,
    ``kinematics.ik_regular``, the scalar IK's own regular solutions and a
    vectorised ``kinematics.choose``; files without joints pose after pose
    in Python floats).  Every pose those cannot decide exactly (a wrist at or
    near its singularity, a shoulder or elbow at a domain limit, no
    solution, an FK check or a tie between two solutions too close to call)
    goes through the pose-by-pose path.  The plan is the pose-by-pose one,
    bit for bit, with the same errors (``tests/test_large_files.py``);
    100,000 poses take about half a second.

    Examples
    --------
    >>> from ur3dq import posefile
    >>> from ur3dq.kinematics import forward_kinematics
    >>> q = [0.1, -1.4, 1.2, -1.3, -1.5, 0.2]
    >>> pf = posefile.parse("# ur3dq poses v1\\n# robot: UR3\\n", path="demo")
    >>> import dataclasses
    >>> pf = dataclasses.replace(pf, poses=[posefile.Pose("a", forward_kinematics(q), np.array(q), 3)])
    >>> p = plan(pf, reference=q, speed=1.0, acc=2.0)
    >>> p.steps[0].target.tolist() == q, p.steps[0].largest_move
    (True, 0.0)
    """
    from ur3dq import moves

    tcp_speed, tcp_acc = moves.check_tcp_speed(moves.DEFAULT_TCP_SPEED if tcp_speed is None else tcp_speed,
                                               moves.DEFAULT_TCP_ACC if tcp_acc is None else tcp_acc)
    pf = _load(posefile_or_path)
    model, model_note = planning_model(pf.kinematics, calibration)
    if calibration is not None and calibration.robot.name != pf.robot.name:
        raise UsageError(f"{pf.path} was recorded for a {pf.robot.name}, but the calibration is a "
                         f"{calibration.robot.name}'s; its poses cannot be planned in another model.")
    try:
        core = _plan_core(pf, robot, reference, speed, acc, tcp, max_joint_move, start_at, loop)
        with _gc_paused():            # many small objects, no cycles: the collector would only rescan them
            steps = _make_steps(core, speed, acc)
        if moves.has_motion_attributes(core.selected):
            steps = _apply_moves(core, steps, speed, acc, tcp_speed, tcp_acc, max_joint_move)
        if model is not None:
            steps = _in_model(core, steps, model, speed, acc, max_joint_move)
    except (UnreachableError, MoveTooLarge):
        if model is None:
            raise
        # The nominal choice failed where the calibrated model may not (a pose a fraction of a mm
        # beyond the nominal reach, or at a stretched elbow): plan pose by pose in the model itself.
        core = _plan_core(pf, robot, reference, speed, acc, tcp, max_joint_move, start_at, loop, model=model)
        with _gc_paused():
            steps = _make_steps(core, speed, acc)
        if moves.has_motion_attributes(core.selected):
            steps = _apply_moves(core, steps, speed, acc, tcp_speed, tcp_acc, max_joint_move, model=model)
            steps = _in_model(core, steps, model, speed, acc, max_joint_move)
    return Plan(path=core.path, robot=core.robot, tcp=core.tcp, speed=float(speed), acc=float(acc),
                max_joint_move=float(max_joint_move), start_joints=core.current, steps=steps, loop=loop,
                start_at=start_at, model=model, model_note=model_note)


def _apply_moves(core, steps, speed, acc, tcp_speed, tcp_acc, max_joint_move, model=None):
    """``ur3dq.moves.apply`` on the steps (v2 motion attributes), then the joint moves re-checked.

    ``model`` (a CalibratedRobot): poses re-chosen on the way are solved in it.
    """
    from ur3dq import moves

    robot, tcp, path = core.robot, core.tcp, core.path
    tcp_arg = None if not np.any(tcp) else tcp

    def resolve(pose, reference):
        return _solve_one(pose, path, robot if model is None else model, tcp_arg, reference, None)

    def fk(joints):
        return plan_fk(joints, robot, tcp_arg, model)[0]

    out = moves.apply(steps, core.selected, path=path, robot=robot, tcp=tcp, speed=speed, acc=acc,
                      tcp_speed=tcp_speed, tcp_acc=tcp_acc, start_joints=core.current, resolve=resolve, fk=fk)
    _refuse_large_joint_moves(core, out, max_joint_move)
    return out


def _refuse_large_joint_moves(core, out, max_joint_move):
    """MoveTooLarge for the first joint move of ``out`` above ``max_joint_move``."""
    path = core.path
    n = len(core.selected)
    for i, step in enumerate(out):
        if step.move == "j" and step.largest_move > max_joint_move:
            pose = core.selected[i % n]
            origin = (f"pose '{out[i - 1].name}'" if i else
                      "the robot's current joints" if core.current is not None else "the home position")
            raise MoveTooLarge(
                f"{_where(path, pose)}: the move from {origin} turns the {JOINT_NAMES[step.leading_joint]} joint "
                f"by {_degrees(step.largest_move)}, more than the {_degrees(max_joint_move)} allowed; add an "
                f"intermediate pose or raise --max-joint-move.")


def _nearest_rows(sols, valid, refs, limits):
    """Per row the valid solution nearest ``refs`` (N, 6) after 2π shifts towards it, within ``limits``.

    ``sols`` (N, 8, 6) and ``valid`` (N, 8) as :func:`ur3dq.calibrated.ik_batch_calibrated`
    returns them.  Returns (chosen (N, 6), found (N,) bool).
    """
    two_pi = kinematics.TWO_PI
    refs = np.asarray(refs, dtype=float)
    with np.errstate(invalid="ignore"):
        shifted = sols + two_pi * np.round((refs[:, None, :] - sols) / two_pi)
        lo, hi = limits[:, 0], limits[:, 1]
        inside = valid & np.all((shifted >= lo - kinematics.LIMIT_SLACK) & (shifted <= hi + kinematics.LIMIT_SLACK),
                                axis=2)
        distance = np.where(inside, np.max(np.abs(shifted - refs[:, None, :]), axis=2), np.inf)
    best = np.argmin(distance, axis=1)
    rows = np.arange(len(refs))
    chosen = np.clip(shifted[rows, best], lo, hi)
    return chosen, np.isfinite(distance[rows, best])


def _calibrated_reason(residual):
    finite = residual[np.isfinite(residual)]
    if not finite.size:
        return "no inverse-kinematics solution in this arm's calibrated model"
    return (f"no inverse-kinematics solution in this arm's calibrated model within the joint limits "
            f"(smallest residual {finite.min():.3g} m/rad)")


def _replays_in_model(poses, rigid, model, tcp):
    """Per pose: its recorded joints reproduce its ``rigid`` row (N, 8) in ``model`` (:func:`replays_exactly`,
    one FK for all)."""
    out = np.zeros(len(poses), dtype=bool)
    rows = [k for k, pose in enumerate(poses) if pose.joints is not None]
    if not rows:
        return out
    joints = np.array([poses[k].joints for k in rows], dtype=float)
    limits = np.asarray(model.joint_limits, dtype=float)
    inside = np.all((joints >= limits[:, 0]) & (joints <= limits[:, 1]), axis=1)
    dp, dr = pose_error(fk_batch_calibrated(joints, model, tcp=tcp), np.asarray(rigid)[rows])
    out[rows] = inside & (dp <= IK_CHECK_TOLERANCE) & (dr <= IK_CHECK_TOLERANCE)
    return out


def _in_model(core, steps, model, speed, acc, max_joint_move):
    """The steps with their targets solved in the calibrated ``model`` (each on its nominal target's branch).

    The nominal plan chose every branch (nearest the recorded joints or the
    previous target) and checked every path; this moves each target to the
    calibrated solution nearest it (a fraction of a degree away on the same
    branch), or to the recorded joints where their calibrated FK reproduces
    the pose (:func:`replays_exactly`: a file recorded on this calibration
    replays bit for bit).  A Cartesian move's sampled branch is re-solved
    the same way, sample by sample, so the joints a screw motion's
    ``movep`` chain passes through are this arm's too.  Then the starts,
    joint distances and durations follow the new targets and
    :class:`MoveTooLarge` is checked again.
    """
    n = len(core.selected)
    path = core.path
    tcp_arg = None if not np.any(core.tcp) else core.tcp
    limits = np.asarray(core.robot.joint_limits, dtype=float)
    targets = np.array([step.target for step in steps], dtype=float).reshape(-1, 6)
    sols, valid, residual = ik_batch_calibrated(core.rigid, model, tcp=tcp_arg, reference=targets[:n], residuals=True)
    replays = _replays_in_model(core.selected, core.rigid, model, tcp_arg)
    # every step's target moved to its pose's calibrated solution nearest it, in one call
    ks = np.arange(len(steps)) % n
    nearest, near_ok = _nearest_rows(sols[ks], valid[ks], targets, limits)
    done_segments = {}

    def followed(step, pose):
        """The segment's samples re-solved in the model (one solve per segment object)."""
        key = id(step.segment)
        if key not in done_segments:
            segment = step.segment
            q = np.asarray(segment.joints, dtype=float)
            s_sols, s_valid, s_res = ik_batch_calibrated(np.asarray(segment.poses, dtype=float), model,
                                                         tcp=tcp_arg, reference=q, residuals=True)
            s_chosen, s_found = _nearest_rows(s_sols, s_valid, q, limits)
            if not s_found.all():
                j = int(np.argmin(s_found))
                reason = (f"the {'straight line' if step.move == 'l' else 'screw path'} cannot be followed in this "
                          f"arm's calibrated model at {100 * float(segment.s[j]):.0f} % of the way: "
                          f"{_calibrated_reason(s_res[j])}")
                raise UnreachableError(f"{_where(path, pose)}: {reason}.", pose_name=pose.name, reason=reason)
            done_segments[key] = dataclasses.replace(segment, joints=s_chosen)
        return done_segments[key]

    out = []
    previous = None
    for i, step in enumerate(steps):
        k = i % n
        pose = core.selected[k]
        segment = step.segment
        if segment is not None and segment.ok:
            segment = followed(step, pose)
            target = segment.joints[-1].copy()
        else:
            if not near_ok[i]:
                reason = _calibrated_reason(residual[k])
                raise UnreachableError(f"{_where(path, pose)} is out of reach: {reason}.", pose_name=pose.name,
                                       reason=reason)
            target = nearest[i].copy()
        recorded = None if pose.joints is None else np.asarray(pose.joints, dtype=float)
        if replays[k] and (segment is None or float(np.max(np.abs(recorded - target))) <= 1e-6):
            target = recorded.copy()      # recorded on this calibration: bit for bit
            if segment is not None:
                joints = segment.joints.copy()
                joints[-1] = target
                segment = dataclasses.replace(segment, joints=joints)
        start = step.start.copy() if previous is None else previous.copy()
        delta = np.abs(target - start)
        lead = int(np.argmax(delta))
        largest = float(delta[lead])
        duration = step.duration
        if step.move == "j":
            duration = move_duration(largest, speed if step.speed is None else step.speed,
                                     acc if step.acc is None else step.acc)
        out.append(dataclasses.replace(step, start=start, target=target, largest_move=largest, leading_joint=lead,
                                       duration=duration, segment=segment))
        previous = target
    _refuse_large_joint_moves(core, out, max_joint_move)
    return out


class _Core:
    """What plan() has decided before it makes the PlanSteps (check_poses reads it directly)."""

    __slots__ = ("path", "robot", "tcp", "current", "selected", "chosen", "rigid", "targets", "moves")

    def __init__(self, **values):
        for key, value in values.items():
            setattr(self, key, value)


def _plan_core(posefile_or_path, robot, reference, speed, acc, tcp, max_joint_move, start_at, loop,
               model=None) -> _Core:
    """plan() up to the PlanSteps: options checked, every pose solved, every move checked (MoveTooLarge).

    ``model`` (a CalibratedRobot): every pose is solved in it, pose by pose (plan's fallback).
    """
    pf = _load(posefile_or_path)
    path, robot, tcp = _plan_options(pf, robot, speed, acc, max_joint_move, loop, tcp)
    poses = list(pf.poses)
    if not poses:
        raise UsageError(f"{path} contains no poses; record some with 'ur3dq record {path}'.")
    names = [p.name for p in poses]
    first = 0
    if start_at is not None:
        if start_at not in names:
            shown = ", ".join(names[:8]) + (", …" if len(names) > 8 else "")
            raise UsageError(f"--start-at {start_at!r}: {path} has no pose of that name (it has {shown}).")
        first = names.index(start_at)
    current = None if reference is None else np.asarray(reference, dtype=float).reshape(6)
    if current is not None and not np.all(np.isfinite(current)):
        raise UsageError("The reference joints must be six finite numbers [rad].")

    # Solve every pose (the skipped ones only to prove they are reachable).
    with _gc_paused():            # many small objects, no cycles: the collector would only rescan them
        try:
            if model is not None:
                raise _NoBatch
            batch = _Batch(poses, robot, tcp)
            chosen = _choose_batch(poses, first, path, robot, tcp, current, batch)
            rigid = batch.rigid[first:]
        except _NoBatch:
            chosen = _choose_scalar(poses, first, path, robot if model is None else model, tcp, current)
            rigid = np.array([_rigid(pose).coefficients for pose in poses[first:]]).reshape(-1, 8)
            rigid.setflags(write=False)
    selected = poses[first:]
    targets = np.array([c[0] for c in chosen], dtype=float).reshape(len(chosen), 6)
    moves = _moves(selected, targets, path, current, loop, max_joint_move)
    return _Core(path=path, robot=robot, tcp=tcp, current=current, selected=selected, chosen=chosen, rigid=rigid,
                 targets=targets, moves=moves)


def _durations(distance, speed, acc):
    """move_duration of every element of ``distance`` (the same arithmetic)."""
    distance = np.abs(np.asarray(distance, dtype=float))
    with np.errstate(all="ignore"):
        out = np.where(distance >= speed * speed / acc, distance / speed + speed / acc,
                       2.0 * np.sqrt(distance / acc))
    out[distance == 0.0] = 0.0
    return out


def _moves(selected, targets, path, current, loop, max_joint_move):
    """Per pass (starts (m, 6), leading joints (m,), largest moves (m,)); MoveTooLarge for the first move too large."""
    m = len(targets)
    start = current if current is not None else np.array(HOME)
    moves = []                      # per pass: (starts, leading, largest)
    for pass_number in range(1, loop + 1):
        first_start = start if pass_number == 1 else targets[-1]
        starts = np.concatenate([first_start.reshape(1, 6), targets[:-1]])
        delta = np.abs(targets - starts)
        leading = np.argmax(delta, axis=1)
        largest = delta[np.arange(m), leading]
        over = np.flatnonzero(largest > max_joint_move)
        if len(over):
            k = int(over[0])
            if k == 0 and pass_number == 1:
                origin = "the robot's current joints" if current is not None else "the home position"
            else:
                origin = f"pose '{selected[k - 1].name}'"
            raise MoveTooLarge(
                f"{_where(path, selected[k])}: the move from {origin} turns the {JOINT_NAMES[int(leading[k])]} joint "
                f"by {_degrees(float(largest[k]))}, more than the {_degrees(max_joint_move)} allowed; add an "
                f"intermediate pose or raise --max-joint-move."
            )
        moves.append((starts, leading, largest))
        if pass_number == 2:        # every later pass repeats the second
            moves.extend([moves[-1]] * (loop - 2))
            break
    return moves


def _make_steps(core, speed, acc):
    """The PlanSteps of every pass (independent start and target arrays, one rigid pose per file pose)."""
    from ur3dq.dualquat import DualQuaternion

    selected, chosen, rigid, targets = core.selected, core.chosen, core.rigid, core.targets
    new = DualQuaternion.__new__
    put = object.__setattr__
    poses = []
    for row in rigid:               # read-only rows: the poses share the array, each its own row
        dq = new(DualQuaternion)
        put(dq, "_c", row)
        poses.append(dq)
    steps = []
    with _gc_paused():
        for pass_number, (starts, leading, largest) in enumerate(core.moves, 1):
            durations = _durations(largest, speed, acc).tolist()
            own_starts = starts.copy()
            own_targets = targets.copy()
            for k, (pose, (_, singular, configuration, source), lead, big, duration) in enumerate(
                    zip(selected, chosen, leading.tolist(), largest.tolist(), durations)):
                # PlanStep(index, name, line, pose, start, target, largest_move, leading_joint, duration,
                #          singular, configuration, reference, pass_number)
                step = PlanStep(len(steps), pose.name, pose.line, poses[k], own_starts[k], own_targets[k], big,
                                lead, duration, singular, configuration, source, pass_number)
                if pose.actions:
                    step = dataclasses.replace(step, actions=pose.actions)
                steps.append(step)
    return steps


def _gc_paused():
    from ur3dq.posefile import _gc_paused as paused

    return paused()


# --------------------------------------------------------------------------
# execute


__all__ = [
    "DEFAULT_SPEED", "DEFAULT_ACC", "PENDANT_SPEED", "PENDANT_ACC", "DEFAULT_MAX_JOINT_MOVE",
    "JOINT_TOLERANCE", "POSITION_TOLERANCE", "ROTATION_TOLERANCE", "SETTLE_TIMEOUT", "HOME", "JOINT_NAMES",
    "MoveTooLarge", "NotArrived", "LeftPath", "PATH_TOLERANCE", "check_segment_start", "PlanStep", "Plan", "StepResult", "Progress",
    "move_duration", "pose_error", "joint_tolerance", "verify_arrival", "stop_own_motion", "plan",
    "check_first_move", "execute", "replays_exactly", "planning_model", "model_text",
]


#: Execution (pose by pose or blended) lives in ``ur3dq.executor``, blend radii and the
#: blended program in ``ur3dq.blend``; this module plans and does not reach up to them.


# --------------------------------------------------------------------------
# pre-flight: what will move


@dataclass(frozen=True)
class ControllerSummary:
    """What a run is about to move, for the plan's header and the confirmation prompt.

    ``host`` the controller's address; ``simulated`` True for ur3dq's own
    simulator (``--sim``); ``model`` the arm; ``software`` e.g. ``"CB3 3.4.5"``;
    ``slider`` the speed slider and ``effective_speed`` slider × speed
    scaling (fractions, 0 … 1); ``mode`` e.g. ``"RUNNING, NORMAL"``,
    ``"RUNNING, REDUCED, simulation mode"`` or ``"RUNNING, NORMAL, Remote control"``.
    """

    host: str
    simulated: bool
    model: str
    software: str
    slider: float
    effective_speed: float
    mode: str

    @property
    def arm(self) -> str:
        """``"the UR3 at 192.168.1.10"`` or ``"the simulated UR3 (simulator at 127.0.0.1)"``."""
        if self.simulated:
            return f"the simulated {self.model} (simulator at {self.host})"
        return f"the {self.model} at {self.host}"

    def header(self) -> str:
        """Two lines (each under 80 columns for a usual controller) naming the host (or the simulator),
        model and software, then the speed slider and mode."""
        where = f"the simulator ({self.host})" if self.simulated else self.host
        return (f"Robot: {self.model} at {where}, controller software {self.software}\n"
                f"Speed slider {100 * self.slider:.0f} %, mode {self.mode}")

    def brief(self) -> str:
        """``"CB3 3.4.5, slider 100 %"`` (and a mode worth a second look), for the prompt."""
        extra = [part for part in self.mode.split(", ") if part in ("REDUCED", "simulation mode")]
        return ", ".join([self.software, f"slider {100 * self.slider:.0f} %", *extra])


def software_text(version, dashboard_reply=None, firmware=None) -> str:
    """``"CB3 3.4.5"`` / ``"e-Series 5.11.1"`` from a version tuple, else the dashboard's reply, else ``firmware``.

    >>> software_text((3, 4, 5, 100)), software_text((5, 11, 1, 0)), software_text(None, "URSoftware 3.15.7.106331")
    ('CB3 3.4.5', 'e-Series 5.11.1', 'URSoftware 3.15.7.106331')
    """
    if version:
        series = "e-Series" if int(version[0]) >= 5 else "CB3"
        return f"{series} {'.'.join(str(int(x)) for x in version[:3])}"
    reply = (dashboard_reply or "").strip()
    if reply and "could not understand" not in reply.lower():
        return reply
    return f"unknown ({firmware})" if firmware else "unknown"


def describe_controller(link, status, simulated=False) -> ControllerSummary:
    """The :class:`ControllerSummary` of a connected ``link`` and its ``status`` (never raises for a silent dashboard)."""
    reply = None
    version = getattr(link, "software_version", None)
    if not version:
        try:
            reply = link.dashboard("PolyscopeVersion", timeout=1.0)
        except Exception:         # a dashboard that does not answer leaves the software unknown
            reply = None
    mode = [str(status.robot_mode_name), str(status.safety_mode_name)]
    if not status.real_robot_enabled:
        mode.append("simulation mode")
    control = link.control_mode() if hasattr(link, "control_mode") else "n/a"
    if control in ("remote", "local"):
        mode.append(f"{control.capitalize()} control")
    elif control == "unknown":
        mode.append("Local/Remote unknown")
    return ControllerSummary(
        host=str(link.host), simulated=bool(simulated), model=link.robot.name,
        software=software_text(version, reply, getattr(status, "firmware", None)),
        slider=float(status.speed_fraction), effective_speed=float(status.effective_speed), mode=", ".join(mode))
