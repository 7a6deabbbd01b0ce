"""A pose file as one standalone URScript program: the behaviour behind ``ur3dq export``.

A UR user can hand the path to PolyScope without ur3dq at the robot: send
the program to port 30002 with any client, or paste it into a Script node
followed by a line ``ur3dq_export()`` that calls it.
:func:`export` plans the file offline with the planner ``ur3dq run`` uses
(:func:`ur3dq.runner.plan`: every pose validated and solved, every move
checked, v2 motion attributes applied, the same options) and writes *one*
program ``def ur3dq_export(): … end`` holding the motion commands ``run``
would send, built by :mod:`ur3dq.motion_program`:

* ``move=j``: ``movej`` to the chosen joints; in a file recorded in a
  calibrated model (``# kinematics: calibrated …``),
  ``movej(get_inverse_kin(p[…], qnear=[…]), a, v, r)`` instead, so that the
  arm that runs it, on whatever calibration, brings the TCP to the
  recorded pose in its own model (the joints a calibrated file stores
  are one arm's; a nominal file's joints are replayed as taught);
* ``move=l``: ``movel(get_inverse_kin(p[…], qnear=[…]), a, v, r)``: the
  stored TCP *pose*, turned into joints by the controller's own (calibrated)
  model near the chosen joints (PolyScope replays a waypoint the same way);
* ``move=s``: the ``movep`` chain of the sampled screw path, as ``run``
  sends it;
* blend radii as the blended ``run`` computes them (:func:`ur3dq.blend_path.blend_radii`;
  the last pose and every pose with actions are stop points, ``r = 0``);
  without a blend anywhere every move stops at its pose, as ``run`` does
  pose by pose;
* each pose's actions after its move (:func:`ur3dq.motion_program.action_lines`).

The header comments are the first lines *inside* the ``def``, so the file
is exactly one program (a client sending it on port 30002 sends nothing
before the ``def``).  The program holds numbers only.  Pose names and
other text from the file never reach it, not even in comments: moves and
actions are labelled by their file line.  The source file's name is shown in the header with every
character outside ``[A-Za-z0-9._+-]`` replaced by ``_``.

Output is reproducible: the same file and options give byte-identical
programs (no date; the header names the ur3dq version, the file's name and
SHA-256, the model, the TCP and every plan option).

Before anything moves (decisions)
---------------------------------
1. **The model.**  URScript has no call, common to CB3 and e-Series, that
   names the arm's model, so the program checks its geometry:
   ``get_forward_kin`` of the flange (TCP set to zero) at
   :data:`CHECK_JOINTS` (the UR home position, never moved to) must lie
   within :func:`model_tolerance` of the nominal forward kinematics of the
   file's model.  At those joints the smallest distance between the flange
   positions of two models of :data:`ur3dq.robots.ROBOTS` is **28.9 mm**
   (UR3 against UR3e; the next is 67.1 mm, UR10 against UR10e;
   :func:`model_separations`).  The tolerance is twice the model's
   :data:`CALIBRATION_BOUND` (real calibrations move the flange by up to
   about 5 mm on a UR3 and 15 mm on the larger arms, ``calibration.md``):
   10 mm for UR3 and UR3e, 30 mm for the others, so every model's own
   calibrated controller passes, and another model fails by at least the
   separation minus its own calibration (UR3 file on a UR3e: at least
   28.9 - 5 = 23.9 mm > 10 mm).  On a mismatch the program shows a
   ``popup``, writes a ``textmsg`` with the distance and ``halt`` s.
2. **Where the arm is.**  Without ``start_joints`` (the usual case) the
   first move must be a joint move, and the program refuses to start
   (``popup``, ``halt``) when it would turn any joint by more than
   ``max_joint_move`` from the arm's actual joints, as ``run`` refuses
   (``ur3dq.plan_model.check_first_move``).  With ``start_joints`` the plan
   is made from there (as ``run`` plans from the robot's joints: a first
   straight or screw move is checked from them, a first pose without
   recorded joints is solved near them, the first blend measured from
   them), so the program refuses to start unless the arm is within
   :data:`ur3dq.plan_model.SEGMENT_START_TOLERANCE` (1e-3 rad) of them on
   every joint.
3. The program sets the TCP to the plan's offset after the model check
   (``set_tcp``; the check itself sets it to zero), whether or not a move
   needs it, so its Cartesian moves and blend spheres are those planned.

Without ``start_joints`` the blend radius at the first pose is 0 (the
distance from the start is unknown, and a larger radius could hold the
start point).

Calibration (a note)
--------------------
The poses of a file are poses in ur3dq's nominal model.  Joint moves and
screw chains go to the planned joints, exactly as ``run`` sends them; a
straight move goes to the stored pose in the controller's calibrated model,
which lies within the calibration's difference (millimetres) of the planned
joints' position.  On the mock (nominal model) both are the same.

Units: m, rad, s; joint speeds rad/s, TCP speeds m/s.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import os
import re
from dataclasses import dataclass

import numpy as np

from ur3dq.errors import UsageError

__all__ = ["PROGRAM_NAME", "CHECK_JOINTS", "CALIBRATION_BOUND", "DEFAULT_CALIBRATION_BOUND", "Export",
           "model_tolerance", "model_separations", "safe_name", "export", "export_bytes", "write"]

#: Name of the exported URScript function.
PROGRAM_NAME = "ur3dq_export"
#: Joints at which the program compares the controller's forward kinematics with the file's model [rad]
#: (the UR home position; the arm is never moved there).
CHECK_JOINTS = (0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0)
#: How far a real calibration moves the flange from the nominal model, per model [m] (calibration.md §2.3).
CALIBRATION_BOUND = {"UR3": 0.005, "UR3e": 0.005}
#: The same for every model not in :data:`CALIBRATION_BOUND` [m].
DEFAULT_CALIBRATION_BOUND = 0.015


def model_tolerance(robot) -> float:
    """How far [m] the flange at :data:`CHECK_JOINTS` may lie from the model's: twice its calibration bound.

    >>> model_tolerance("UR3"), model_tolerance("UR10e")
    (0.01, 0.03)
    """
    from ur3dq.robots import get_robot

    return 2.0 * CALIBRATION_BOUND.get(get_robot(robot).name, DEFAULT_CALIBRATION_BOUND)


def _flange_position(robot, joints=CHECK_JOINTS) -> np.ndarray:
    from ur3dq.dualquat import dq_translation
    from ur3dq.kinematics import fk_batch
    from ur3dq.robots import get_robot

    return dq_translation(fk_batch(np.asarray(joints, dtype=float).reshape(1, 6), get_robot(robot)))[0]


def model_separations(joints=CHECK_JOINTS) -> dict:
    """Distance [m] between the flange positions of every pair of known models at ``joints`` (6,) [rad].

    Returns ``{(name_a, name_b): distance}`` for the pairs of
    :data:`ur3dq.robots.ROBOTS` (in table order).

    >>> seps = model_separations()
    >>> pair = min(seps, key=seps.get); pair, round(seps[pair] * 1000, 1)
    (('UR3', 'UR3e'), 28.9)
    """
    from ur3dq.robots import ROBOTS

    points = {name: _flange_position(robot, joints) for name, robot in ROBOTS.items()}
    return {(a, b): float(np.linalg.norm(points[a] - points[b])) for a, b in itertools.combinations(ROBOTS, 2)}


_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]")


def safe_name(path, limit=80) -> str:
    """The base name of ``path`` fit for a URScript comment: other characters than ``[A-Za-z0-9._+-]`` become ``_``.

    >>> safe_name("/tmp/pick place\\nhalt\\".ur3dq")
    'pick_place_halt_.ur3dq'
    """
    text = _UNSAFE.sub("_", os.path.basename(os.fspath(path)))
    return text if len(text) <= limit else text[:limit - 3] + "..."


@dataclass(frozen=True)
class Export:
    """An exported program (from :func:`export`).

    Attributes
    ----------
    text : str
        The whole program ``def ur3dq_export(): … end``, its header comments first inside
        (newline-terminated, ASCII).
    plan : ur3dq.plan_model.Plan
        The plan it was written from.
    radii : ndarray, shape (n,)
        The blend radius of every move [m].
    sha256 : str
        Hex SHA-256 of the source file's bytes.
    moves, actions : int
        Numbers of moves and actions in the program.
    duration : float
        Estimated duration of the moves at 100 % speed [s] (waits not included).
    """

    text: str
    plan: object
    radii: np.ndarray
    sha256: str
    moves: int
    actions: int
    duration: float


def _fmt(x) -> str:
    from ur3dq.link.urscript import format_number

    return format_number(x)


def export(path, **options) -> Export:
    """Plan the pose file at ``path`` offline and write it as one standalone program.

    Reads the file once (its bytes are hashed and parsed); ``options`` are
    those of :func:`export_bytes`.

    Raises
    ------
    PoseFileError
        The file cannot be read or is invalid (exit code 2).
    UsageError, UnreachableError
        As :func:`export_bytes`.
    """
    from ur3dq import posefile

    name = os.fspath(path)
    return export_bytes(posefile.read_bytes(name), name, **options)


def export_bytes(data: bytes, path="<string>", *, robot=None, speed=None, acc=None, tcp=None, max_joint_move=None,
                 start_at=None, loop=1, tcp_speed=None, tcp_acc=None, blend=None, start_joints=None,
                 version=None) -> Export:
    """The standalone program of pose-file bytes ``data`` (named ``path`` in messages and, made safe, in the header).

    Parameters
    ----------
    robot, speed, acc, tcp, max_joint_move, start_at, loop, tcp_speed, tcp_acc
        As :func:`ur3dq.runner.plan` (None: ``run``'s defaults).
    blend : float, optional
        ``run``'s ``--blend`` [m] (None or 0: stop at every pose without its own ``r=``).
    start_joints : array_like (6,), optional
        Where the arm will be when the program starts [rad]; see the module docstring.
    version : str, optional
        The ur3dq version named in the header (default ``ur3dq.__version__``).

    Raises
    ------
    PoseFileError
        Invalid file (exit code 2).
    UsageError
        Bad options, a move above ``max_joint_move``, or a first straight or
        screw move without ``start_joints`` (exit code 2).
    UnreachableError
        A pose or a path out of reach (exit code 3).
    """
    from ur3dq import __version__, posefile, runner
    from ur3dq.blend_path import blend_radii, check_blend, requested_radii
    from ur3dq.link.urscript import finite_vector

    digest = hashlib.sha256(data).hexdigest()
    pf = posefile.parse(data, path=str(path))
    speed = runner.DEFAULT_SPEED if speed is None else speed
    acc = runner.DEFAULT_ACC if acc is None else acc
    max_joint_move = runner.DEFAULT_MAX_JOINT_MOVE if max_joint_move is None else max_joint_move
    radius = 0.0 if blend is None else check_blend(blend)
    start = None if start_joints is None else finite_vector(start_joints, 6, "The start joints")
    options = dict(robot=robot, speed=speed, acc=acc, tcp=tcp, start_at=start_at, loop=loop,
                   tcp_speed=tcp_speed, tcp_acc=tcp_acc)
    if start is not None:
        plan = runner.plan(pf, reference=start, max_joint_move=max_joint_move, **options)
    else:
        # Offline, as 'run' before it connects; then again from the first target, so that every move but
        # the first is checked against max_joint_move (the first is checked by the program, on the arm).
        first = runner.plan(pf, reference=None, max_joint_move=math.inf, **options)
        step = first.steps[0]
        if step.move != "j":
            what = "a straight line (move=l)" if step.move == "l" else "a screw motion (move=s)"
            raise UsageError(
                f"{first.path}:{step.line}: pose '{step.name}': the first move is {what}, which must be planned "
                f"from where the arm starts; give --start-joints, or make the first move a joint move.")
        plan = runner.plan(pf, reference=step.target, max_joint_move=max_joint_move, **options)
        del first
    steps = plan.steps
    n = len(steps)
    if n > 1 and np.any(requested_radii(plan, radius)[:-1] > 0):
        radii = blend_radii(plan, radius, start=start)
        if start is None:
            radii[0] = 0.0                 # the distance from the (unknown) start is not known
    else:
        radii = np.zeros(n)
    for k, step in enumerate(steps):
        if step.actions:
            radii[k] = 0.0                 # a pose with actions is a stop point (requested_radii says so too)
    calibrated = pf.kinematics not in (None, "nominal")
    text, moves, actions = _program(plan, radii, start, version or __version__, digest, path,
                                    dict(speed=speed, acc=acc, tcp_speed=tcp_speed, tcp_acc=tcp_acc, blend=radius,
                                         loop=loop, max_joint_move=max_joint_move, start_at=start_at),
                                    calibrated=calibrated)
    duration = float(sum(s.duration for s in steps))
    return Export(text=text, plan=plan, radii=radii, sha256=digest, moves=moves, actions=actions, duration=duration)


def _message(text) -> str:
    from ur3dq.motion_program import _message

    return _message(text)


def _header(plan, radii, start, version, digest, path, options, moves, actions) -> list:
    from ur3dq import moves as moves_module
    from ur3dq.motion_program import joints_text, tcp_line

    selected_first = plan.steps[0]
    kinds = {"j": 0, "l": 0, "s": 0}
    for step in plan.steps:
        kinds[step.move] += 1
    tcp_speed = moves_module.DEFAULT_TCP_SPEED if options["tcp_speed"] is None else options["tcp_speed"]
    tcp_acc = moves_module.DEFAULT_TCP_ACC if options["tcp_acc"] is None else options["tcp_acc"]
    starting = (f"at the pose on line {selected_first.line}" if options["start_at"] is not None
                else "at the first pose")
    return [
        "# ur3dq export: one standalone URScript program; send it to port 30002 as it is, or paste it into a",
        f"# Script node followed by a line {PROGRAM_NAME}() that calls it",
        f"# made by: ur3dq {safe_name(version)}",
        f"# source: {safe_name(path)}",
        f"# sha256: {digest}",
        f"# robot: {plan.robot.name} (nominal kinematics; the program halts on another model)",
        f"# tcp: {tcp_line(plan.tcp)[len('set_tcp('):-1]} (m, rad)",
        f"# plan: --speed {_fmt(options['speed'])} --acc {_fmt(options['acc'])} --tcp-speed {_fmt(tcp_speed)} "
        f"--tcp-acc {_fmt(tcp_acc)} --blend {_fmt(options['blend'])} --loop {int(options['loop'])} "
        f"--max-joint-move {_fmt(options['max_joint_move'])}",
        f"# start: {starting}; start joints: "
        + ("not given (the arm must be within --max-joint-move of the first pose)" if start is None
           else joints_text(start) + " (the arm must be there)"),
        f"# moves: {moves} ({kinds['j']} joint, {kinds['l']} straight, {kinds['s']} screw), actions: {actions}, "
        f"blended poses: {int(np.count_nonzero(radii))}",
        f"# estimated time of the moves at 100 % speed: {plan.total_duration:.1f} s (without blends and waits)",
    ]


def _program(plan, radii, start, version, digest, path, options, calibrated=False):
    from ur3dq.motion_program import action_lines, joints_text, step_lines, tcp_line
    from ur3dq.plan_model import SEGMENT_START_TOLERANCE

    robot = plan.robot
    body = []
    add = body.append
    # 1. the model
    tolerance = model_tolerance(robot)
    reference = _flange_position(robot)
    add(f"# this program is for a {robot.name}: compare the flange position at the check joints with the "
        f"{robot.name}'s (tolerance {_fmt(tolerance)} m)")
    add(tcp_line(np.zeros(6)))
    add("sync()")
    add(f"ur3dq_fk = get_forward_kin({joints_text(CHECK_JOINTS)})")
    add("ur3dq_ref = [" + ",".join(_fmt(round(float(x), 9) + 0.0) for x in reference) + "]")   # nm: plenty
    add("ur3dq_dx = ur3dq_fk[0] - ur3dq_ref[0]")
    add("ur3dq_dy = ur3dq_fk[1] - ur3dq_ref[1]")
    add("ur3dq_dz = ur3dq_fk[2] - ur3dq_ref[2]")
    add("ur3dq_d = sqrt(ur3dq_dx * ur3dq_dx + ur3dq_dy * ur3dq_dy + ur3dq_dz * ur3dq_dz)")
    tell = _message(f"ur3dq: this program is for a {robot.name}; this robot differs from one by (m): ")
    pop = _message(f"This program was made by ur3dq for a {robot.name}, and this robot is not one "
                   f"(its geometry differs). Nothing moved.")
    add(f"if ur3dq_d > {_fmt(tolerance)}:")
    add(f"  textmsg({tell}, ur3dq_d)")
    add(f'  popup({pop}, title="ur3dq", error=True)')
    add("  halt")
    add("end")
    # 2. where the arm is
    first = plan.steps[0]
    add("ur3dq_q = get_actual_joint_positions()")
    if start is None:
        limit, against = float(plan.max_joint_move), first.target
        add(f"# the first move may turn no joint by more than {_fmt(limit)} rad (--max-joint-move)")
        why = (f"ur3dq: the arm is too far from the first pose (a joint would turn more than {_fmt(limit)} rad); "
               f"nothing moved. Move the arm nearer the first pose and start again.")
    else:
        limit, against = float(SEGMENT_START_TOLERANCE), start
        add(f"# the plan starts at the start joints: the arm must be within {_fmt(limit)} rad of them")
        why = ("ur3dq: the arm is not at the start joints this program was planned from; nothing moved. "
               "Move it there and start again.")
    add(f"ur3dq_start = {joints_text(against)}")
    add("ur3dq_i = 0")
    add("while ur3dq_i < 6:")
    add(f"  if norm(ur3dq_q[ur3dq_i] - ur3dq_start[ur3dq_i]) > {_fmt(limit)}:")
    add(f"    textmsg({_message('ur3dq: too far from the start on joint (0 = base): ')}, ur3dq_i)")
    add(f"    popup({_message(why)}, title=\"ur3dq\", error=True)")
    add("    halt")
    add("  end")
    add("  ur3dq_i = ur3dq_i + 1")
    add("end")
    # 3. the TCP, the moves and the actions
    add(tcp_line(plan.tcp))
    moves = actions = 0
    before = 0.0
    total = len(plan.steps)
    for k, (step, r) in enumerate(zip(plan.steps, radii)):
        pass_note = f", pass {step.pass_number}" if plan.loop > 1 else ""
        add(f"# move {k + 1} of {total}: file line {step.line}, move={step.move}{pass_note}")
        body.extend(step_lines(step, float(r), plan.speed, plan.acc, radius_in=before, linear="pose",
                               joint="pose" if calibrated else "joints"))
        moves += 1
        before = float(r)
        for action in step.actions:
            add(f"# file line {int(action.line)}: {_action_comment(action)}")
            body.extend(action_lines(action))
            actions += 1
    lines = [f"def {PROGRAM_NAME}():"]
    header = _header(plan, radii, start, version, digest, path, options, moves, actions)
    if calibrated:
        k = next(i for i, line in enumerate(header) if line.startswith("# robot: "))
        header[k] = (f"# robot: {plan.robot.name} (the program halts on another model); poses recorded in a "
                     f"calibrated model: every move goes to its pose by the arm's own get_inverse_kin")
    lines.extend("  " + line for line in header)
    lines.extend("  " + line for line in body)
    lines.append("end")
    text = "\n".join(lines) + "\n"
    text.encode("ascii")          # numbers and ur3dq's own text only
    return text, moves, actions


def _action_comment(action) -> str:
    """The action in the file's form (``Action.text``: its kind, numbers and 0/1, never text from the file)."""
    text = action.text()
    if not re.fullmatch(r"[a-z_]+( [0-9.e+-]+)*( timeout [0-9.e+-]+)?", text):
        raise ValueError(f"unexpected action text {text!r}")
    return text


def write(result: Export, out) -> None:
    """Write the program to the file ``out`` whole (a temporary file renamed into place) or, for ``"-"``, to stdout.

    Raises
    ------
    UsageError
        ``out`` cannot be written (nothing is left behind; an existing file is unchanged).
    """
    import sys

    from ur3dq.files import write_whole

    if os.fspath(out) == "-":
        sys.stdout.write(result.text)
        sys.stdout.flush()
        return
    target = os.fspath(out)
    try:
        write_whole(target, result.text.encode("ascii"), replace=True)
    except OSError as exc:
        raise UsageError(f"{target}: cannot write the program ({exc.strerror or exc}); nothing was written.") from None
