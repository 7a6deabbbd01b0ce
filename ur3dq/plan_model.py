"""The plan as one model: its steps, their results, and the checks every executor makes.

A :class:`Plan` (from :func:`ur3dq.runner.plan`) is a sequence of
:class:`PlanStep` s, one move into one pose each, with its kind (``j``
``movej``, ``l`` straight TCP line, ``s`` screw motion), its target joints,
its own speed, acceleration and blend radius where the pose file gives
them, its timing estimate and, for a Cartesian move, its checked path
(``segment``: the dense samples, the followed IK branch, peak joint
speeds).  :mod:`ur3dq.executor` runs it pose by pose or blended and reports
a :class:`StepResult` per verified arrival and :class:`Progress` events on
the way.  This module holds only that model and the checks shared by the
planner and the executor (arrival, first move, start of a checked path);
it imports neither.

Units: joints rad, speeds rad/s (joint moves, leading axis) or m/s
(Cartesian moves, TCP), positions m, durations s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ur3dq import kinematics
from ur3dq.calibration_file import kinematics_value as model_text   # "nominal" / "calibrated C1 … C6" of a model
from ur3dq.errors import ConnectionFailure, UsageError
from ur3dq.tolerances import JOINT_TOLERANCE, POSITION_TOLERANCE, ROTATION_TOLERANCE, joint_tolerance

__all__ = [
    "JOINT_TOLERANCE", "POSITION_TOLERANCE", "ROTATION_TOLERANCE", "joint_tolerance", "pose_error",
    "SETTLE_TIMEOUT", "JOINT_NAMES", "PATH_TOLERANCE", "SEGMENT_START_TOLERANCE",
    "MoveTooLarge", "NotArrived", "LeftPath", "PlanStep", "Plan", "StepResult", "Progress",
    "verify_arrival", "check_first_move", "check_segment_start", "model_text", "checksum_words", "plan_fk",
]

#: Position [m] and rotation [rad] difference of two poses (sign-insensitive);
#: ``ur3dq.kinematics.pose_error``.
pose_error = kinematics.pose_error
_joint_tolerance_for = joint_tolerance     # verify_arrival's parameter of the same name shadows it
#: After a move, how long the arm may take to be seen at rest before it counts as a failure [s].
SETTLE_TIMEOUT = 2.0
JOINT_NAMES = ("base", "shoulder", "elbow", "wrist 1", "wrist 2", "wrist 3")
#: A Cartesian move is stopped when the measured TCP is farther than this from its planned path [m].
#: Generous on purpose: the controller follows the line in its own calibrated model, which differs
#: from the nominal one by millimetres, mostly alike at nearby joints.
PATH_TOLERANCE = 0.01
#: A Cartesian first move needs the robot where the plan checked the path from [rad].
SEGMENT_START_TOLERANCE = 1e-3


class MoveTooLarge(UsageError):
    """A planned move turns a joint by more than ``max_joint_move`` (exit code 2)."""


class NotArrived(ConnectionFailure):
    """The controller reported the move done but the arm is not at the target (exit code 1)."""


class LeftPath(ConnectionFailure):
    """The TCP left the planned path of a Cartesian move by more than :data:`PATH_TOLERANCE` (exit code 1)."""


def _floats(values):
    """``[float(x) for x in values]``; one ``tolist`` for a float64 array (the same floats)."""
    if type(values) is np.ndarray and values.dtype == np.float64 and values.ndim == 1:
        return values.tolist()
    return [float(x) for x in values]


def checksum_words(sums) -> str:
    """``"checksums 00000001 … 00000006"`` (8 hex digits each), or ``"checksums unknown"`` for None."""
    return "checksums unknown" if sums is None else "checksums " + " ".join(f"{c:08x}" for c in sums)


def action_dict(action) -> dict:
    """One action as JSON: ``{"action", "number", "value", "seconds", "line", "text"}`` (None where it has none)."""
    return {"action": action.kind, "number": action.number,
            "value": None if action.value is None else int(action.value),
            "seconds": action.seconds, "line": action.line, "text": action.text()}


@dataclass(frozen=True)
class PlanStep:
    """One ``movej`` of a plan.

    Attributes
    ----------
    index : int
        Position in the executed sequence (0-based, counts every loop pass).
    name, line : str, int
        The pose's name and its line in the pose file.
    pose : DualQuaternion
        The stored pose (TCP pose for the plan's TCP offset).
    start, target : ndarray, shape (6,)
        Joints before the move (previous target, or the reference the plan
        assumed for the first move) and the chosen IK solution [rad].
    largest_move : float
        ``max |target - start|`` [rad]; ``leading_joint`` is its index.
    duration : float
        Trapezoid estimate of the move's duration [s].
    singular : bool
        The chosen solution is at a wrist singularity (θ6 taken from the
        reference).
    configuration : dict
        Shoulder/elbow/wrist branch names (``ur3dq.kinematics.configuration``).
    reference : str
        Where the choice reference came from: ``"recorded"``, ``"previous"``,
        ``"current"`` (robot joints) or ``"home"``.
    pass_number : int
        1 … ``loop``.
    move : str
        The kind of move into the pose: ``"j"`` (``movej``), ``"l"``
        (straight TCP line) or ``"s"`` (screw motion); see ``ur3dq.moves``.
    speed, acc : float or None
        This move's own speed and acceleration (rad/s, rad/s² of the
        leading joint for ``j``; m/s, m/s² of the TCP for ``l``/``s``);
        None: the plan's.
    blend : float or None
        The pose's own blend radius [m] (``r=``); None: the run's ``--blend``.
    segment : ur3dq.segments.SegmentCheck or None
        The checked Cartesian path of an ``l``/``s`` move (None for ``j``,
        and for a first Cartesian move planned offline).
    actions : tuple of ur3dq.posefile.Action
        The actions written after the pose (v2 ``!`` lines), run in order
        once the arrival at the pose has been verified, in every loop pass;
        the pose is then a stop point (blend radius 0).
    """

    index: int
    name: str
    line: int
    pose: object
    start: np.ndarray
    target: np.ndarray
    largest_move: float
    leading_joint: int
    duration: float
    singular: bool
    configuration: dict
    reference: str
    pass_number: int = 1
    move: str = "j"
    speed: float | None = None
    acc: float | None = None
    blend: float | None = None
    segment: object = None
    actions: tuple = ()

    def to_dict(self):
        return dict(self._json_pairs())

    def pose_vector(self) -> list:
        """The stored pose as UR's pose vector ``[x, y, z, rx, ry, rz]`` (m, rad)."""
        from ur3dq.posevector import pose_vector_of

        return pose_vector_of(getattr(self.pose, "coefficients", self.pose))

    def _json_pairs(self):
        """The (key, value) pairs of :meth:`to_dict`, in order (also written directly by ``run --json``)."""
        return (
            ("index", self.index),
            ("name", self.name),
            ("line", self.line),
            ("pass", self.pass_number),
            ("target_rad", _floats(self.target)),
            ("pose_m_rad", self.pose_vector()),
            ("largest_move_rad", float(self.largest_move)),
            ("leading_joint", JOINT_NAMES[self.leading_joint]),
            ("estimated_time_s", float(self.duration)),
            ("singular", bool(self.singular)),
            ("configuration", dict(self.configuration)),
            ("reference", self.reference),
            ("move", self.move),
            ("speed", None if self.speed is None else float(self.speed)),
            ("acc", None if self.acc is None else float(self.acc)),
            ("blend_m", None if self.blend is None else float(self.blend)),
            ("segment", None if self.segment is None else self.segment.to_dict()),
            ("actions", [action_dict(a) for a in self.actions]),
        )


@dataclass
class Plan:
    """Everything :func:`execute` needs, solved and checked before anything moves."""

    path: str
    robot: object
    tcp: np.ndarray
    speed: float
    acc: float
    max_joint_move: float
    start_joints: np.ndarray | None
    steps: list = field(default_factory=list)
    loop: int = 1
    start_at: str | None = None
    #: The calibrated model the targets were solved in (a CalibratedRobot), None: the nominal model.
    model: object = None
    #: One sentence where the file's model and the arm's differ (runner.planning_model), else None.
    model_note: str | None = None

    @property
    def total_duration(self) -> float:
        """Sum of the estimated move durations [s]."""
        return float(sum(step.duration for step in self.steps))

    @property
    def first_pass(self) -> list:
        """The steps of the first pass (one per executed pose)."""
        return [step for step in self.steps if step.pass_number == 1]

    def to_dict(self):
        data = self._summary_dict()
        data["steps"] = [step.to_dict() for step in self.steps]
        return data

    def _summary_dict(self):
        """:meth:`to_dict` without ``steps`` (the key that comes last)."""
        return {
            "file": self.path,
            "robot": self.robot.name,
            "tcp": [float(x) for x in self.tcp],
            "speed_rad_s": self.speed,
            "acc_rad_s2": self.acc,
            "max_joint_move_rad": self.max_joint_move,
            "loop": self.loop,
            "start_at": self.start_at,
            "start_joints_rad": None if self.start_joints is None else [float(x) for x in self.start_joints],
            "estimated_time_s": self.total_duration,
            "kinematics": model_text(self.model),
            "kinematics_note": self.model_note,
        }


@dataclass(frozen=True)
class StepResult:
    """How one step ended.

    ``actual`` (6,) are the joints read after the move [rad]; errors are the
    largest joint error [rad], the TCP position error [m] and rotation error
    [rad] of FK(actual) against the stored pose.  ``path_deviation`` [m]: for
    a Cartesian move, the largest distance of the measured TCP (forward
    kinematics of the joints in each state message) from the planned path.
    """

    step: PlanStep
    actual: np.ndarray
    joint_error: float
    position_error: float
    rotation_error: float
    reached: bool
    elapsed: float
    path_deviation: float | None = None

    @property
    def position_error_mm(self) -> float:
        return self.position_error * 1000.0

    @property
    def path_deviation_mm(self) -> float | None:
        """Largest distance of the measured TCP from the planned path of a Cartesian move [mm] (None for j)."""
        return None if self.path_deviation is None else self.path_deviation * 1000.0

    def to_dict(self):
        return {
            "index": self.step.index,
            "name": self.step.name,
            "line": self.step.line,
            "pass": self.step.pass_number,
            "reached": bool(self.reached),
            "actual_rad": [float(x) for x in self.actual],
            "joint_error_rad": float(self.joint_error),
            "position_error_mm": float(self.position_error_mm),
            "rotation_error_rad": float(self.rotation_error),
            "elapsed_s": float(self.elapsed),
            "path_deviation_mm": self.path_deviation_mm,
        }


@dataclass(frozen=True)
class Progress:
    """What :func:`execute` reports to ``on_progress``.

    ``kind`` is ``"start"`` (about to send the move), ``"moving"`` (joints
    while moving; ``fraction`` 0…1 of the largest joint change done) or
    ``"arrived"`` (``result`` set).  ``total`` is the number of steps.
    A blended path (``ur3dq.blend.execute_blended``) also reports
    ``"passed"`` (a via pose passed near, not reached); its ``"moving"``
    fraction is of the whole path.  ``"action"``: an action after
    ``step``'s pose is about to run (``action``, a
    :class:`ur3dq.posefile.Action`).
    """

    kind: str
    step: PlanStep
    total: int
    fraction: float = 0.0
    joints: np.ndarray | None = None
    result: StepResult | None = None
    action: object = None


def _degrees(rad):
    return f"{math.degrees(rad):.1f}°"


def plan_fk(joints, robot, tcp=None, model=None):
    """TCP poses (N, 8) of joints (N, 6) in a plan's model: ``model`` (a CalibratedRobot) or the nominal ``robot``."""
    q = np.asarray(joints, dtype=float).reshape(-1, 6)
    if model is not None and not model.is_nominal:
        from ur3dq.calibrated import fk_batch_calibrated

        return fk_batch_calibrated(q, model, tcp=tcp)
    return kinematics.fk_batch(q, robot, tcp=tcp)


def verify_arrival(step, actual, robot, tcp, joint_tolerance=None,
                   position_tolerance=POSITION_TOLERANCE, rotation_tolerance=ROTATION_TOLERANCE, model=None):
    """Compare the joints read after a move with the step's target and stored pose.

    ``joint_tolerance`` None: :func:`joint_tolerance` of the robot and TCP.
    ``model``: the plan's calibrated model (:attr:`Plan.model`), whose FK
    then measures the pose errors.
    Returns (joint_error rad, position_error m, rotation_error rad, reached).
    """
    if joint_tolerance is None:
        joint_tolerance = _joint_tolerance_for(robot, tcp, position_tolerance)
    actual = np.asarray(actual, dtype=float).reshape(6)
    joint_error = float(np.max(np.abs(actual - step.target)))
    if model is not None and not model.is_nominal:
        from ur3dq.dualquat import DualQuaternion

        achieved = DualQuaternion.from_coefficients(plan_fk(actual, robot, tcp, model)[0])
    else:
        achieved = kinematics.forward_kinematics(actual, robot=robot, tcp=tcp)
    position_error, rotation_error = pose_error(achieved, step.pose)
    reached = (joint_error <= joint_tolerance and position_error <= position_tolerance
               and rotation_error <= rotation_tolerance)
    return joint_error, position_error, rotation_error, reached


def check_first_move(plan: Plan, step: PlanStep, current) -> None:
    """Refuse the first move when the robot is no longer where the plan assumed.

    The robot may have been moved while the plan was shown; the move from
    its actual joints ``current`` (6,) [rad] to ``step.target`` must not turn
    any joint by more than ``plan.max_joint_move``.

    Raises
    ------
    MoveTooLarge
        Naming the file, line, pose and joint (nothing has moved).
    """
    if step.move != "j":
        return          # a Cartesian move checks its start against the checked path (_run_segment)
    delta = np.abs(step.target - np.asarray(current, dtype=float).reshape(6))
    if float(np.max(delta)) > plan.max_joint_move:
        leading = int(np.argmax(delta))
        raise MoveTooLarge(
            f"{plan.path}:{step.line}: pose '{step.name}': the move from the robot's current joints turns "
            f"the {JOINT_NAMES[leading]} joint by {_degrees(float(delta[leading]))}, more than the "
            f"{_degrees(plan.max_joint_move)} allowed; move the robot nearer the first pose or raise "
            f"--max-joint-move."
        )


def check_segment_start(plan: Plan, step: PlanStep, current) -> None:
    """Refuse a Cartesian move whose checked path does not start where the arm is (UsageError, nothing sent).

    Its path was checked sample by sample from ``step.start``; the arm's
    actual joints ``current`` (6,) [rad] must be within
    :data:`SEGMENT_START_TOLERANCE` of them.  Joint moves pass.
    """
    if step.move == "j":
        return
    what = "straight line" if step.move == "l" else "screw path"
    if step.segment is None:
        raise UsageError(f"{plan.path}:{step.line}: pose '{step.name}': the {what} into it was planned without "
                         "knowing where it starts; plan with the robot's current joints.")
    moved = float(np.max(np.abs(np.asarray(current, dtype=float).reshape(6) - step.start)))
    if moved > SEGMENT_START_TOLERANCE:
        raise UsageError(
            f"{plan.path}:{step.line}: pose '{step.name}': the {what} into it was checked from the joints the arm "
            f"had when the plan was made, and it has moved {_degrees(moved)} since; run again.")
