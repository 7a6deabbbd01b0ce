"""Check a pose file offline: the behaviour behind ``ur3dq check``.

Nothing moves and no robot is needed.  Every pose of the file is solved on
its own (is it reachable, how many inverse-kinematics solutions lie within
the joint limits, why not), then the reachable poses are planned in file
order with :func:`ur3dq.runner.plan`, exactly as ``ur3dq run`` would plan
them, so the chosen configuration, the joint moves and the time estimates
are those of a real run::

    from ur3dq.check import check_poses
    report = check_poses("poses/pick_and_place.ur3dq", speed=0.5, acc=1.0)
    report.all_reachable, report.exit_code, report.poses[0].configuration

Choice reference (kinematics.md §5, as :func:`ur3dq.runner.plan` offline):
the joints recorded with a pose, else the previous pose's chosen joints,
else, for the first pose, the UR home position :data:`ur3dq.runner.HOME`
``(0, −π/2, 0, −π/2, 0, 0)``.

The largest joint move and the time estimate of a pose are those of the move
*from the previous reachable pose*; the first pose has none (where the arm
starts depends on the robot; ``ur3dq run --dry-run`` with ``--sim`` or
``--host`` shows that move).  Unreachable poses are left out of the
sequence.

Exit codes (:attr:`CheckReport.exit_code`): 0 every pose reachable and every
move within ``max_joint_move``; 3 some pose unreachable (the report still
covers every pose); 2 a move larger than ``max_joint_move`` (``ur3dq run``
would refuse it with the same code).  An invalid file raises
:class:`ur3dq.errors.PoseFileError` (exit code 2) before anything is solved.

Units: joints and moves in rad, speeds rad/s, accelerations rad/s², times s,
singularity tolerance rad.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from ur3dq import kinematics, runner
from ur3dq.calibration_file import model_for
from ur3dq.dualquat import dq_to_pose_vector
from ur3dq.errors import EXIT_OK, EXIT_UNREACHABLE, EXIT_USAGE, UnreachableError, UsageError
from ur3dq.plan_model import _floats, action_dict

__all__ = ["SINGULAR_TOLERANCE", "PoseCheck", "CheckReport", "singularities", "check_poses"]

#: A joint vector counts as near a singularity when it is within this angle of
#: it [rad] (1°): wrist ``|sin θ5| < sin tol``, elbow ``|sin θ3| < sin tol``,
#: shoulder: the two θ1 branches closer than ``2·tol``
#: (``acos(d4/ρ) < tol``, ρ the wrist point's distance from the base axis).
SINGULAR_TOLERANCE = math.radians(1.0)


def singularities(q, robot="UR3", tolerance=SINGULAR_TOLERANCE):
    """The singularities a joint vector is near, in the order shoulder, elbow, wrist.

    Parameters
    ----------
    q : array_like, shape (6,)
        Joint angles [rad].
    robot : str or Robot
    tolerance : float
        Angle [rad] within which a singularity counts (see
        :data:`SINGULAR_TOLERANCE`).

    Returns
    -------
    list of str
        A subset of ``["shoulder", "elbow", "wrist"]``.

    Examples
    --------
    The thesis's home pose is all three at once (kinematics.md §4):

    >>> singularities([0, -math.pi / 2, 0, -math.pi / 2, 0, 0])
    ['shoulder', 'elbow', 'wrist']
    >>> singularities([0.5, -1.2, 1.1, -0.7, 0.9, 0.3])
    []
    >>> singularities([0.5, -1.2, 1.1, -0.7, math.radians(0.5), 0.3])
    ['wrist']
    """
    from ur3dq.robots import get_robot

    rob = get_robot(robot)
    qa = np.asarray(q, dtype=float).reshape(6)
    wrist_point = kinematics.joint_positions(qa, rob)[5]   # wrist-2 ∩ wrist-3 axis, kinematics.md §4 step 1
    rho = math.hypot(wrist_point[0], wrist_point[1])
    found = []
    if rho <= abs(rob.d4) or math.acos(min(1.0, abs(rob.d4) / rho)) < tolerance:
        found.append("shoulder")
    limit = math.sin(tolerance)
    if abs(math.sin(qa[2])) < limit:
        found.append("elbow")
    if abs(math.sin(qa[4])) < limit:
        found.append("wrist")
    return found


@dataclass(slots=True)        # slots: a report of a large file holds one per pose
class PoseCheck:
    """What ``check`` found for one pose.

    Attributes
    ----------
    name, line : str, int
        The pose and its line in the file.
    reachable : bool
        At least one IK solution within the joint limits.
    solutions : int
        Number of distinct IK solutions within the joint limits (≤ 8).
    reason : str or None
        Why the pose is unreachable.
    joints : ndarray, shape (6,), or None
        The chosen solution [rad] (None when unreachable).
    configuration : dict or None
        ``{"shoulder": "left"|"right", "elbow": "up"|"down", "wrist":
        "flipped"|"not flipped"}`` of the chosen solution.
    singularities : list of str
        Singularities the chosen solution is near (:func:`singularities`).
    reference : str or None
        Where the choice reference came from: ``"recorded"``,
        ``"previous"`` or ``"home"``.
    move_from : str or None
        The previous reachable pose (None for the first).
    largest_move : float or None
        Largest joint change of the move from ``move_from`` [rad];
        ``leading_joint`` names that joint.
    duration : float or None
        Trapezoid estimate of that move [s] at the report's speed and acc.
    move_too_large : bool
        ``largest_move`` exceeds the report's ``max_joint_move``.
    move : str
        The kind of move into the pose (v2 files): ``"j"``, ``"l"`` (straight
        line) or ``"s"`` (screw motion).
    segment : ur3dq.segments.SegmentCheck or None
        For ``l``/``s`` moves from a previous pose: the checked path (samples,
        peak joint speeds, closest approach to each singularity, verdict).
        None for joint moves and for a first Cartesian move (it starts
        wherever the arm is: ``run`` checks it from there).
    pose_vector : list of 6 floats, or None
        The stored pose as UR's pose vector ``x y z rx ry rz`` (m, rad).
    actions : tuple of ur3dq.posefile.Action
        The v2 actions ``run`` does once the pose is reached (``!`` lines
        after it), in file order; empty for none.
    """

    name: str
    line: int
    reachable: bool
    solutions: int
    reason: str | None = None
    joints: np.ndarray | None = None
    configuration: dict | None = None
    singularities: list = field(default_factory=list)
    reference: str | None = None
    move_from: str | None = None
    largest_move: float | None = None
    leading_joint: str | None = None
    duration: float | None = None
    move_too_large: bool = False
    move: str = "j"
    segment: object = None
    pose_vector: list | None = None
    actions: tuple = ()

    @property
    def path_refused(self) -> bool:
        """The Cartesian path into this pose cannot be followed (exit code 3)."""
        return self.segment is not None and not self.segment.ok

    def to_dict(self):
        """JSON form (documented in docs/json.md, ``check``)."""
        return dict(self._json_pairs())

    def _json_pairs(self):
        """The (key, value) pairs of :meth:`to_dict`, in order (also written directly by ``check --json``)."""
        return (
            ("name", self.name),
            ("line", self.line),
            ("pose_m_rad", None if self.pose_vector is None else list(self.pose_vector)),
            ("reachable", self.reachable),
            ("solutions", self.solutions),
            ("reason", self.reason),
            ("joints_rad", None if self.joints is None else _floats(self.joints)),
            ("configuration", None if self.configuration is None else dict(self.configuration)),
            ("singularities", list(self.singularities)),
            ("reference", self.reference),
            ("move_from", self.move_from),
            ("largest_move_rad", self.largest_move),
            ("leading_joint", self.leading_joint),
            ("estimated_time_s", self.duration),
            ("move_too_large", self.move_too_large),
            ("move", self.move),
            ("segment", None if self.segment is None else self.segment.to_dict()),
            ("actions", [action_dict(a) for a in self.actions]),
        )


@dataclass
class CheckReport:
    """The result of :func:`check_poses`: one :class:`PoseCheck` per pose, in file order."""

    path: str
    robot: object
    tcp: np.ndarray
    speed: float
    acc: float
    max_joint_move: float
    poses: list = field(default_factory=list)
    #: The calibrated model the poses were solved in (a CalibratedRobot), None: the nominal model.
    model: object = None
    #: One sentence where the file's model and the one used differ (calibration_file.model_for), else None.
    model_note: str | None = None

    @property
    def all_reachable(self) -> bool:
        return all(p.reachable for p in self.poses)

    @property
    def reachable_count(self) -> int:
        return sum(1 for p in self.poses if p.reachable)

    @property
    def total_duration(self) -> float:
        """Sum of the estimated move durations between consecutive reachable poses [s]."""
        return float(sum(p.duration for p in self.poses if p.duration is not None))

    @property
    def too_large(self) -> list:
        """The poses whose incoming move exceeds ``max_joint_move``."""
        return [p for p in self.poses if p.move_too_large]

    @property
    def refused_paths(self) -> list:
        """The poses whose Cartesian path in cannot be followed."""
        return [p for p in self.poses if p.path_refused]

    @property
    def exit_code(self) -> int:
        """0 all fine, 3 a pose unreachable or a Cartesian path refused, 2 a move above ``max_joint_move``."""
        if not self.all_reachable or self.refused_paths:
            return EXIT_UNREACHABLE
        if self.too_large:
            return EXIT_USAGE
        return EXIT_OK

    def to_dict(self):
        """JSON form (documented in docs/json.md, ``check``)."""
        data = self._summary_dict()
        data["poses"] = [p.to_dict() for p in self.poses]
        return data

    def _summary_dict(self):
        """:meth:`to_dict` without ``poses`` (the key that comes last)."""
        return {
            "file": self.path,
            "robot": self.robot.name,
            "tcp": [float(x) for x in self.tcp],
            "speed_rad_s": self.speed,
            "acc_rad_s2": self.acc,
            "max_joint_move_rad": self.max_joint_move,
            "pose_count": len(self.poses),
            "reachable_count": self.reachable_count,
            "all_reachable": self.all_reachable,
            "estimated_time_s": self.total_duration,
            "exit_code": self.exit_code,
            "kinematics": runner.model_text(self.model),
            "kinematics_note": self.model_note,
        }


def _count_solutions(pose, robot, tcp, reference):
    result = kinematics.solve(pose, robot=robot, reference=reference, tcp=tcp)
    sols = np.asarray(result.solutions, dtype=float).reshape(-1, 6)
    limits = np.asarray(robot.joint_limits, dtype=float)
    inside = np.all((sols >= limits[:, 0]) & (sols <= limits[:, 1]), axis=1)
    return int(np.count_nonzero(inside))


def _singularities_rows(q, robot, tolerance=SINGULAR_TOLERANCE):
    """:func:`singularities` of each row of ``q`` (m, 6): a list of lists.

    The wrist-2 point's distance from the base axis is
    ``hypot(a2 cos θ2 + a3 cos(θ2 + θ3) + d5 sin θ234, d4)``; rows within
    1e-9 of a threshold go to :func:`singularities` itself.
    """
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    if not len(q):
        return []
    t2 = q[:, 1]
    t23 = t2 + q[:, 2]
    vx = robot.a2 * np.cos(t2) + robot.a3 * np.cos(t23) + robot.d5 * np.sin(t23 + q[:, 3])
    d4 = abs(robot.d4)
    rho = np.hypot(vx, d4)
    angle = np.arccos(np.minimum(1.0, d4 / rho))
    limit = math.sin(tolerance)
    s3 = np.abs(np.sin(q[:, 2]))
    s5 = np.abs(np.sin(q[:, 4]))
    margin = runner._DESCRIBE_MARGIN
    unclear = ((np.abs(angle - tolerance) <= margin) | (np.abs(s3 - limit) <= margin) | (np.abs(s5 - limit) <= margin)
               | ~np.isfinite(angle))
    names = [[name for bit, name in ((4, "shoulder"), (2, "elbow"), (1, "wrist")) if code & bit] for code in range(8)]
    codes = (4 * (angle < tolerance) + 2 * (s3 < limit) + (s5 < limit)).tolist()
    out = [list(names[code]) for code in codes]
    for i in np.flatnonzero(unclear).tolist():
        out[i] = singularities(q[i], robot, tolerance)
    return out


def _solve_each(poses, path, robot, tcp):
    """Each pose solved alone, as a one-pose runner.plan solves it: (reason or None, solution count) per pose.

    The reference is the pose's recorded joints, else HOME.  The array path
    decides where it can (runner._Batch); every other pose goes through
    runner._solve_one and _count_solutions.
    """
    home = np.array(runner.HOME)
    n = len(poses)
    reasons = [None] * n
    counts = [0] * n
    try:
        batch = runner._Batch(poses, robot, tcp)
    except runner._NoBatch:
        batch = None
        done = np.zeros(n, dtype=bool)
    else:
        refs = np.where(batch.has_joints[:, None], batch.joints, home)
        _, done = batch.solve(np.arange(n), refs, use_recorded=True)
        for i, count in zip(np.flatnonzero(done).tolist(), batch.count[done].tolist()):
            counts[i] = count
    for i in np.flatnonzero(~done).tolist():
        pose = poses[i]
        ref = np.asarray(pose.joints, dtype=float) if pose.joints is not None else home
        try:
            runner._solve_one(pose, path, robot, tcp, ref, recorded=pose.joints)
        except UnreachableError as exc:
            reasons[i] = exc.reason or str(exc)
            continue
        counts[i] = _count_solutions(runner._rigid(pose), robot, tcp, ref)
    return reasons, counts


def _check_paths(core, by_name, speed, acc, tcp_speed, tcp_acc, max_joint_move):
    """The Cartesian segments of a v2 file, each checked from the previous reachable pose (all reported)."""
    from ur3dq import moves

    if not moves.has_motion_attributes(core.selected):
        return
    tcp_speed, tcp_acc = moves.check_tcp_speed(moves.DEFAULT_TCP_SPEED if tcp_speed is None else tcp_speed,
                                               moves.DEFAULT_TCP_ACC if tcp_acc is None else tcp_acc)
    tcp_arg = None if not np.any(core.tcp) else core.tcp
    steps = runner._make_steps(core, speed, acc)[:len(core.selected)]

    def resolve(pose, reference):
        return runner._solve_one(pose, core.path, core.robot, tcp_arg, reference, None)

    def fk(joints):
        return kinematics.fk_batch(np.asarray(joints, dtype=float).reshape(1, 6), core.robot, tcp=tcp_arg)[0]

    planned = moves.apply(steps, core.selected, path=core.path, robot=core.robot, tcp=core.tcp, speed=speed,
                          acc=acc, tcp_speed=tcp_speed, tcp_acc=tcp_acc, start_joints=None, resolve=resolve, fk=fk,
                          on_refusal=lambda index, segment: None)
    for k, (pose, step) in enumerate(zip(core.selected, planned)):
        c = by_name[pose.name]
        c.move = step.move
        c.segment = step.segment
        c.joints = step.target
        if k:                     # the first pose has no incoming move in a check
            c.largest_move = step.largest_move
            c.leading_joint = runner.JOINT_NAMES[step.leading_joint]
            c.duration = step.duration
            c.move_too_large = step.move == "j" and step.largest_move > max_joint_move
        try:
            c.configuration = dict(kinematics.configuration(step.target, core.robot))
        except Exception:
            pass


def _in_model(checks, poses, model, tcp, robot, speed, acc, max_joint_move):
    """The reachable poses' joints re-solved in the calibrated ``model`` (as ``run`` plans them there).

    Each pose's nominal choice seeds its branch: the calibrated solution
    nearest it is taken, or the recorded joints where their calibrated FK
    reproduces the pose; solution counts are the calibrated model's, a pose
    it cannot reach becomes unreachable with the residual as its reason, and
    the moves between consecutive poses are measured again.
    """
    from ur3dq.calibrated import ik_batch_calibrated

    rows = [k for k, c in enumerate(checks) if c.reachable and c.joints is not None]
    if not rows:
        return
    tcp_arg = None if not np.any(tcp) else tcp
    limits = np.asarray(robot.joint_limits, dtype=float)
    rigid = np.array([runner._rigid(poses[k]).coefficients for k in rows]).reshape(-1, 8)
    seeds = np.array([checks[k].joints for k in rows], dtype=float).reshape(-1, 6)
    sols, valid, residual = ik_batch_calibrated(rigid, model, tcp=tcp_arg, reference=seeds, residuals=True)
    chosen, found = runner._nearest_rows(sols, valid, seeds, limits)
    replays = runner._replays_in_model([poses[k] for k in rows], rigid, model, tcp_arg)
    for j, k in enumerate(rows):
        c, pose = checks[k], poses[k]
        if not found[j]:
            c.reachable, c.solutions, c.joints = False, 0, None
            c.reason = runner._calibrated_reason(residual[j])
            continue
        distinct = {tuple(np.round(q, 11)) for q in sols[j][valid[j]]}
        c.solutions = len(distinct)
        if replays[j]:
            c.joints = np.asarray(pose.joints, dtype=float).copy()
        else:
            c.joints = chosen[j].copy()
    previous = None
    for c in checks:
        if not c.reachable or c.joints is None:
            continue
        if previous is not None and c.move_from is not None:
            delta = np.abs(c.joints - previous)
            lead = int(np.argmax(delta))
            c.largest_move = float(delta[lead])
            c.leading_joint = runner.JOINT_NAMES[lead]
            if c.move == "j":
                c.duration = float(runner._durations(np.array([c.largest_move]), speed, acc)[0])
            c.move_too_large = c.largest_move > max_joint_move
        previous = c.joints


def check_poses(posefile_or_path, robot=None, speed=runner.DEFAULT_SPEED, acc=runner.DEFAULT_ACC,
                max_joint_move=runner.DEFAULT_MAX_JOINT_MOVE, tcp=None, tcp_speed=None, tcp_acc=None,
                calibration=None, calibration_source=None) -> CheckReport:
    """Solve and plan every pose of a file without a robot.

    Parameters
    ----------
    posefile_or_path : str, Path or ur3dq.posefile.PoseFile
    robot : str or Robot, optional
        Must match the file's ``robot`` header when given.
    speed, acc : float
        Leading-axis joint speed [rad/s] and acceleration [rad/s²] for the
        time estimates (validated as ``run`` validates them).
    max_joint_move : float
        Moves above this [rad] are flagged (``move_too_large``, exit code 2).
    tcp : array_like, shape (6,), optional
        TCP offset ``x y z rx ry rz`` [m, rad]; default the file's header.
    tcp_speed, tcp_acc : float, optional
        TCP speed [m/s] and acceleration [m/s²] of Cartesian moves without
        their own ``v``/``a`` (``ur3dq.moves`` defaults).
    calibration : CalibratedRobot, optional
        An arm's calibration (e.g. from ``--calibration FILE``): the poses are
        solved in the model :func:`ur3dq.runner.planning_model` chooses, as
        ``run`` on that arm would (Cartesian paths are sampled in the nominal
        model; their joints differ from the calibrated ones by ~mrad).
        :func:`ur3dq.calibration_file.model_for` says which model in
        :attr:`CheckReport.model_note`; ``calibration_source`` (its file)
        is named there.

    Returns
    -------
    CheckReport

    Raises
    ------
    PoseFileError
        Invalid file (exit code 2).
    UsageError
        Bad speed, acceleration or max_joint_move, robot mismatch, no poses.

    Notes
    -----
    Large files are solved with the array kernels (as
    :func:`ur3dq.runner.plan` solves them); the report is the one the
    pose-by-pose path gives, pose for pose.

    Examples
    --------
    >>> from ur3dq import posefile
    >>> from ur3dq.kinematics import forward_kinematics
    >>> text = "# ur3dq poses v1\\n# robot: UR3\\n"
    >>> for name, q in (("a", [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]), ("b", [1.0, -1.2, 1.1, -0.7, 0.9, 0.3])):
    ...     text += posefile.format_pose_line(name, forward_kinematics(q)) + "\\n"
    >>> text += "far  1 0 0 0  0 0.5 0 0\\n"          # 1 m along x: beyond the UR3's reach
    >>> report = check_poses(posefile.parse(text, path="demo"), speed=0.5, acc=1.0)
    >>> [(p.name, p.reachable, p.solutions) for p in report.poses]
    [('a', True, 8), ('b', True, 8), ('far', False, 0)]
    >>> round(report.poses[1].largest_move, 12), report.poses[1].leading_joint, report.exit_code
    (0.5, 'base', 3)
    >>> round(report.poses[1].duration, 9)   # 0.5 rad at 0.5 rad/s, 1 rad/s²: D/v + v/a
    1.5
    """
    pf = runner._load(posefile_or_path)
    path = str(pf.path)
    base = dataclasses.replace(pf, poses=[])
    inf = math.inf
    # Options and the robot are validated by the planner (UsageError) before any pose.
    if not (isinstance(max_joint_move, (int, float)) and max_joint_move > 0):   # inf: no limit; NaN fails
        raise UsageError(f"--max-joint-move must be a positive angle in rad, not {max_joint_move!r}.")
    if not pf.poses:
        runner.plan(base, robot=robot, speed=speed, acc=acc, tcp=tcp)   # raises "contains no poses"
    _, planned_robot, planned_tcp = runner._plan_options(pf, robot, speed, acc, inf, 1, tcp)
    if calibration is not None and calibration.robot.name != planned_robot.name:
        raise UsageError(f"{path} was recorded for a {planned_robot.name}, but the calibration is a "
                         f"{calibration.robot.name}'s; its poses cannot be checked in another model.")
    model, model_note = model_for(pf, calibration, source=calibration_source)
    with runner._gc_paused():     # many small objects, no cycles
        poses = list(pf.poses)
        reasons, counts = _solve_each(poses, path, planned_robot, planned_tcp)
        vectors = dq_to_pose_vector(pf.coefficients()).tolist()
        checks = [PoseCheck(pose.name, pose.line, reason is None, count if reason is None else 0, reason,
                            pose_vector=vector, actions=pose.actions)
                  for pose, reason, count, vector in zip(poses, reasons, counts, vectors)]
        reachable = [pose for pose, reason in zip(poses, reasons) if reason is None]

        by_name = {c.name: c for c in checks}
        while reachable:
            try:
                # runner.plan() of the reachable poses, read before it makes its PlanSteps
                core = runner._plan_core(dataclasses.replace(base, poses=reachable), robot, None, speed, acc, tcp,
                                         inf, None, 1)
            except UnreachableError as exc:   # a reference changed the choice; should not happen, never hide it
                bad = by_name[exc.pose_name]
                bad.reachable, bad.solutions, bad.reason = False, 0, exc.reason or str(exc)
                reachable = [p for p in reachable if p.name != exc.pose_name]
                continue
            _, leading, largest = core.moves[0]
            durations = runner._durations(largest, speed, acc).tolist()
            near = _singularities_rows(core.targets, core.robot)
            previous = None
            for pose, (_, _, configuration, source), target, found, lead, big, duration in zip(
                    core.selected, core.chosen, core.targets, near, leading.tolist(), largest.tolist(), durations):
                c = by_name[pose.name]
                c.joints = target
                c.configuration = dict(configuration)
                c.singularities = found
                c.reference = source
                if previous is not None:
                    c.move_from = previous
                    c.largest_move = big
                    c.leading_joint = runner.JOINT_NAMES[lead]
                    c.duration = duration
                    c.move_too_large = c.largest_move > max_joint_move
                previous = pose.name
            _check_paths(core, by_name, speed, acc, tcp_speed, tcp_acc, max_joint_move)
            break
        if model is not None:
            _in_model(checks, poses, model, planned_tcp, planned_robot, speed, acc, max_joint_move)
    return CheckReport(path=path, robot=planned_robot, tcp=np.asarray(planned_tcp, dtype=float), speed=float(speed),
                       acc=float(acc), max_joint_move=float(max_joint_move), poses=checks, model=model,
                       model_note=model_note)
