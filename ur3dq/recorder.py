"""Recording poses from a robot into a pose file: the behaviour behind ``ur3dq record``.

The pose recorded is ur3dq's own forward kinematics of the joints the
controller reports (TCP offset applied: ``σ_tcp = σ_flange ⊗ σ_offset``):
on the nominal DH table of the model (``ur3dq.kinematics.forward_kinematics``),
or, once :func:`use_calibration` was given a calibrated arm's KinematicsInfo,
on its calibrated table (``ur3dq.calibrated``), which is then named in the
file's ``# kinematics:`` header.  Replaying the file with the same
kinematics returns to exactly the recorded joints.  The joints are stored
next to the pose as the IK reference (kinematics.md §5).

Units: joints rad, positions m, TCP offset ``x y z rx ry rz`` (m, rad).

Refusals: a pose is recorded only while the robot is still (no program
running, joint speeds below :data:`STILL_SPEED`, joints unchanged over two
consecutive state messages) and its data is fresh (the link raises
:class:`ur3dq.errors.ConnectionFailure` on stale data).  Otherwise
:class:`NotStill` (a ``RobotNotReady``, exit code 4) says why and nothing
is written.
"""

from __future__ import annotations

import math
import os
import re
import time
from dataclasses import dataclass, field

import numpy as np

from ur3dq.errors import ConnectionFailure, RobotNotReady, UsageError

#: A joint change below this [rad] between two views counts as "not moved" (live view).
STILL_TOLERANCE = 1e-5
#: Joint speeds below this [rad/s] count as still.
STILL_SPEED = 1e-3
#: How long recording waits for the robot to be seen at rest [s].
STILL_TIMEOUT = 1.0
#: With ``--count``: a new pose must differ from the last one by this much [rad].
MIN_CHANGE = math.radians(0.5)
#: Polling period while waiting [s] (the controller streams at 10 Hz).
POLL = 0.02


class NotStill(RobotNotReady):
    """The robot moved (or a program ran) while a pose was to be recorded (exit code 4)."""

    def __init__(self, message, state="MOVING"):
        super().__init__(message, state=state)


@dataclass
class RecordTarget:
    """Where poses go: the file, its model and TCP offset, the names taken so far.

    ``appender`` (a :class:`ur3dq.posefile.PoseFileAppender`, made by
    :func:`prepare` or at the first :func:`record`) writes the poses without
    reading the whole file again for each one.
    """

    path: str
    robot: object
    tcp: np.ndarray
    names: list = field(default_factory=list)
    appender: object = field(default=None, repr=False, compare=False)
    #: the arm's calibrated model (:func:`use_calibration`), or None: poses in the nominal model
    calibration: object = field(default=None, repr=False, compare=False)


@dataclass(frozen=True)
class Recorded:
    """One pose written: name, file line, joints (6,) rad, pose (DualQuaternion)."""

    name: str
    line: int
    path: str
    joints: np.ndarray
    pose: object
    tcp: np.ndarray

    def to_dict(self):
        from ur3dq.posefile import canonical_sign

        pose = self.pose
        return {
            "name": self.name,
            "line": self.line,
            "file": self.path,
            "joints_rad": [float(x) for x in self.joints],
            "dual_quaternion": [float(x) for x in canonical_sign(pose.coefficients)],   # as in the file: rw ≥ 0
            "position_m": [float(x) for x in pose.translation],
            "rotation_vector_rad": [float(x) for x in pose.rotation_vector()],
            "tcp": [float(x) for x in self.tcp],
        }


@dataclass(frozen=True)
class Snapshot:
    """What the live view shows: joints (6,) rad, pose, modes, moving/stale flags."""

    joints: np.ndarray
    pose: object
    mode: str
    safety: str
    moving: bool
    stale: bool


def prepare(path, robot=None, tcp=None) -> RecordTarget:
    """Check an existing file (or the options for a new one) before connecting.

    Parameters
    ----------
    path : str
        Pose file; validated whole when it exists (``PoseFileError``, exit 2).
    robot : str or Robot, optional
        Model; must equal the file's ``robot`` header.  Default: the
        file's, else UR3.
    tcp : array_like, shape (6,), optional
        TCP offset; must equal the file's ``tcp`` header.  Default: the
        file's, else zero.

    Examples
    --------
    >>> t = prepare("/nonexistent-dir/new.ur3dq", robot="UR3e", tcp=[0, 0, 0.1, 0, 0, 0])
    >>> t.robot.name, t.tcp.tolist(), t.names
    ('UR3e', [0.0, 0.0, 0.1, 0.0, 0.0, 0.0], [])
    """
    from ur3dq import posefile
    from ur3dq.robots import get_robot

    path = os.fspath(path)
    if os.path.exists(path):
        pf, index = posefile._read_indexed(path)       # read and validated once; the appender keeps what it learnt
        if robot is not None and get_robot(robot).name != pf.robot.name:
            raise UsageError(f"{path} holds {pf.robot.name} poses; it cannot take poses of a {get_robot(robot).name}.")
        file_tcp = np.asarray(pf.tcp, dtype=float)
        if tcp is not None and not np.array_equal(np.asarray(tcp, dtype=float), file_tcp):
            raise UsageError(f"{path} was recorded with tcp {' '.join(repr(float(x)) for x in file_tcp)}; "
                             f"use the same --tcp or a new file.")
        return RecordTarget(path, pf.robot, file_tcp, pf.names(),
                            posefile.PoseFileAppender(path, pf.robot, file_tcp, _index=index))
    rob = get_robot(robot or "UR3")
    t = np.zeros(6) if tcp is None else np.asarray(tcp, dtype=float).reshape(6)
    return RecordTarget(path, rob, t, [], posefile.PoseFileAppender(path, rob, t))


def names_for(target: RecordTarget, count: int, name=None) -> list:
    """The names ``count`` new poses get.

    ``name=None``: ``p<k>`` continuing the file's numbering; ``name`` with
    ``count == 1``: ``[name]``; else ``name<k>`` continuing any ``name<k>``
    already in the file.

    Examples
    --------
    >>> t = RecordTarget("f", None, np.zeros(6), ["p1", "p2", "home", "pick3"])
    >>> names_for(t, 2), names_for(t, 1, "via"), names_for(t, 2, "pick")
    (['p3', 'p4'], ['via'], ['pick4', 'pick5'])
    """
    prefix = "p" if name is None else name
    if name is not None and count == 1:
        return [name]
    pattern = re.compile(rf"^{re.escape(prefix)}(\d+)$")
    taken = set(target.names)
    k = max((int(m.group(1)) for n in target.names if (m := pattern.match(n))), default=0)
    names = []
    while len(names) < count:
        k += 1
        if f"{prefix}{k}" not in taken:
            names.append(f"{prefix}{k}")
    return names


def use_calibration(target: RecordTarget, calibration) -> RecordTarget:
    """Record in the arm's own model: ``calibration`` is :meth:`ur3dq.link.Link.calibration`'s answer.

    A calibrated arm's poses are the forward kinematics on its calibrated
    table, and the file names the calibration (a version 2 file with
    ``# kinematics: calibrated C1 … C6``); a nominal table, or none
    reported, keeps today's nominal poses and version 1 files.  An existing
    file must hold poses of the same model (UsageError, exit 2, before
    anything is recorded).
    """
    from ur3dq import posefile

    cal = None if calibration is None or calibration.is_nominal or calibration.checksums is None else calibration
    sums = None if cal is None else tuple(cal.checksums)
    if os.path.exists(target.path):
        file_kin = posefile.read(target.path).kinematics
        file_kin = None if file_kin in (None, "nominal") else file_kin
        if file_kin != sums:
            raise UsageError(f"{target.path} holds poses in {posefile.kinematics_words(file_kin)}, but this arm records "
                             f"in {posefile.kinematics_words(sums)}; record into a new file.")
    target.calibration = cal
    appender = target.appender
    if appender is None:
        target.appender = posefile.PoseFileAppender(target.path, target.robot, target.tcp, kinematics=sums)
    else:
        appender.kinematics = sums
    return target


def _pose_of(joints, target):
    from ur3dq.kinematics import forward_kinematics

    if target.calibration is not None:
        from ur3dq.calibrated import fk_batch_calibrated
        from ur3dq.dualquat import DualQuaternion

        tcp = target.tcp if np.any(target.tcp) else None
        c = fk_batch_calibrated(np.asarray(joints, dtype=float).reshape(1, 6), target.calibration, tcp=tcp)[0]
        return DualQuaternion.from_coefficients(c)
    return forward_kinematics(joints, robot=target.robot, tcp=target.tcp)


class Watcher:
    """Successive :class:`Snapshot` s of one link for the live view (moving = joints changed)."""

    def __init__(self, link, target: RecordTarget):
        self.link = link
        self.target = target
        self._previous = None

    def snapshot(self) -> Snapshot | None:
        """The robot's state now, or None when there is no fresh data (never raises for that)."""
        try:
            st = self.link.status()
        except ConnectionFailure:
            return None
        joints = np.asarray(st.joints, dtype=float).reshape(6)
        previous, self._previous = self._previous, joints
        moving = bool(st.program_running) or (
            previous is not None and float(np.max(np.abs(joints - previous))) > STILL_TOLERANCE)
        stale = float(st.data_age) > self.link.stale_after
        return Snapshot(joints, _pose_of(joints, self.target), str(st.robot_mode_name),
                        str(st.safety_mode_name), moving, stale)




#: seconds of samples at rest whose mean joints ``record`` stores (25 real-time packets on CB3, 100 on e-Series)
REST_SPAN = 0.2


def still_joints(link, timeout=STILL_TIMEOUT) -> np.ndarray:
    """Joints of a robot that is still (fresh data, no program running).

    Refuses at once (:class:`NotStill`) when a program runs or a joint
    moves faster than 10 × :data:`STILL_SPEED`; otherwise waits (at most
    ``timeout`` s) for ``link.wait_still`` to see :data:`REST_SPAN` s at
    rest and returns the mean joints over them (encoder noise averages
    down).  Stale data raises ``ConnectionFailure``.
    """
    st = link.status()
    if float(st.data_age) > link.stale_after:
        raise ConnectionFailure(
            f"The robot's state data is {float(st.data_age):.1f} s old (stale); nothing was recorded.")
    if st.program_running:
        raise NotStill("A program is running on the robot; wait until it has stopped before recording.")
    if float(np.max(np.abs(st.joint_speeds))) >= 10 * STILL_SPEED:     # clearly moving (one sample may be noisy)
        raise NotStill("The robot is moving; wait until it is still before recording.")
    try:
        return np.asarray(link.wait_still(timeout=timeout, speed_tolerance=STILL_SPEED, min_span=REST_SPAN),
                          dtype=float)
    except RobotNotReady:
        raise NotStill("The robot is moving; wait until it is still before recording.") from None


def record(link, target: RecordTarget, name=None) -> Recorded:
    """Record the robot's current (still) pose into ``target`` and return what was written.

    The pose is appended (flushed and fsynced) by ``target.appender``,
    which reads the file again only when someone else changed it since the
    last pose; the line number comes from the same place.
    """
    from ur3dq import posefile

    joints = still_joints(link)
    pose = _pose_of(joints, target)
    if target.appender is None:
        sums = None if target.calibration is None else tuple(target.calibration.checksums)
        target.appender = posefile.PoseFileAppender(target.path, target.robot, target.tcp, kinematics=sums)
    written = target.appender.append(pose, name=name, joints=joints)
    target.names.append(written)
    line = target.appender.line_of(written)
    return Recorded(written, line, target.path, joints, pose, target.tcp)


def lost(link) -> ConnectionFailure | None:
    """The error of a link whose connection is gone (closed, dropped), else None (stale data is not lost).

    A recording session survives stale data (it waits for fresh data) and
    ends only when this says the connection is lost.
    """
    check = getattr(link, "lost", None)
    if check is not None:
        return check()
    if not getattr(link, "alive", True):
        return ConnectionFailure(f"Lost the connection to {getattr(link, 'host', 'the controller')}.")
    return None


def wait_for_new_rest(link, previous, timeout, min_change=MIN_CHANGE, on_stale=None) -> np.ndarray:
    """Wait until the robot has moved ≥ ``min_change`` from ``previous`` and is still again.

    Returns the joints at rest (rad).  Raises :class:`NotStill` (exit 4)
    after ``timeout`` seconds.  Stale data is waited through (``on_stale``,
    if given, is called with the error once per stale spell); a lost
    connection raises ``ConnectionFailure`` (exit 1).
    """
    previous = np.asarray(previous, dtype=float)
    deadline = time.monotonic() + timeout
    stale = False
    while True:
        try:
            joints = np.asarray(link.joints(), dtype=float)      # ConnectionFailure when stale or lost
            moved = float(np.max(np.abs(joints - previous))) >= min_change
            if moved:
                try:
                    return still_joints(link, timeout=max(0.2, min(STILL_TIMEOUT, deadline - time.monotonic())))
                except NotStill:
                    pass
            stale = False
        except ConnectionFailure as exc:
            gone = lost(link)
            if gone is not None:
                raise gone from None
            if not stale and on_stale is not None:
                on_stale(exc)
            stale = True
        if time.monotonic() >= deadline:
            raise NotStill(f"No new pose: the robot did not move to a new pose and come to rest within {timeout:g} s.",
                           state="NOT_MOVED")
        time.sleep(POLL)
