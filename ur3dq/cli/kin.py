"""Offline kinematics commands: ``ur3dq fk`` and ``ur3dq ik``.

Thin: they parse numbers, call :mod:`ur3dq.kinematics` and render the
result, a rich table for people or JSON on stdout with ``--json`` (SI units,
the unit in the key).  Negative numbers are arguments, not options
(``ur3dq fk 0 -1.5708 0 -1.5708 0 0`` works).  Bad numbers are a usage error
(exit 2); a pose without any solution is exit 3.
"""

from __future__ import annotations

import json
import math
import re

import click

from ur3dq.cli import COMMANDS
from ur3dq.cli.options import calibration_option
from ur3dq.cli.tables import WIDE_HELP
from ur3dq.errors import UnreachableError

_NUMBERS = {"ignore_unknown_options": True, "help_option_names": ["-h", "--help"]}
_SPLIT = re.compile(r"[\s,;]+")


def _robot(ctx):
    obj = ctx.find_root().obj
    return getattr(obj, "robot", None) or "UR3"


def _model(ctx, calibration):
    """(Robot, CalibratedRobot or None): the command's model, and the --calibration model read from its file.

    The file's model must be --robot's when that is given; without --robot
    the file's model is used (a calibration.conf names none and needs
    --robot).
    """
    from ur3dq.calibration_file import read_calibration
    from ur3dq.cli import explicit_robot
    from ur3dq.robots import get_robot

    if calibration is None:
        return get_robot(_robot(ctx)), None
    model = read_calibration(calibration, robot=explicit_robot(ctx), robot_source="--robot")
    return model.robot, model


def _model_text(robot, model, calibration):
    """``"UR3, nominal"`` or ``"UR3, calibrated (checksums …) from FILE"``: the model row of the output."""
    from ur3dq.calibration_file import model_words

    if model is None:
        return model_words(robot)
    return f"{model_words(model)} from {calibration}"


def _floats(values, count, what):
    """The positional numbers (given as strings so that ``-1.5`` is not an option)."""
    from ur3dq.units import typed_numbers

    return typed_numbers(values, what, (count,), f"{count} numbers")


def _vector_option(text, count, what):
    """``--near "0 -1.57 0 -1.57 0 0"`` (spaces or commas) -> list of floats, or None."""
    if text is None:
        return None
    parts = [p for p in _SPLIT.split(text.strip()) if p]
    return _floats(parts, count, what)


def _console():
    from ur3dq.cli.tables import stdout_console

    return stdout_console()     # a terminal (or COLUMNS) sets the width; a pipe or file gets 200 columns


def _e(text):
    from rich.markup import escape

    return escape(str(text))


def _fmt(values, digits=9):
    return " ".join(f"{float(v) + 0.0:.{digits}g}" for v in values)


def _fmt_fixed(values, digits=6):
    return " ".join(f"{float(v) + 0.0:.{digits}f}" for v in values)


# --------------------------------------------------------------------------
# fk


@click.command(short_help=COMMANDS["fk"][1], context_settings=_NUMBERS)
@click.argument("joints", nargs=-1, metavar="J1 J2 J3 J4 J5 J6")
@click.option("--method", type=click.Choice(["aa", "dh"]), default="aa", show_default=True,
              help="aa: product of axis-angle dual quaternions; dh: DH matrices converted to dual quaternions.")
@click.option("--deg", is_flag=True, help="The joint angles are in degrees (default radians).")
@click.option("--tcp", metavar='"X Y Z RX RY RZ"', default=None,
              help="TCP offset in the flange frame (m, rotation vector in rad), as on the pendant.")
@calibration_option
@click.option("--json", "as_json", is_flag=True, help="Print JSON on stdout (SI units).")
@click.option("--plot", "plot_path", metavar="PATH", type=click.Path(dir_okay=False), default=None,
              help="Also draw this configuration into a picture (.png, .svg or .pdf by extension), titled with the "
                   "model and the TCP position (needs the plot extra: pip install 'ur3dq[plot]').")
@click.pass_context
def fk(ctx, joints, method, deg, tcp, calibration, as_json, plot_path):
    """Forward kinematics: the flange (or TCP) pose of six joint angles.

    Prints the unit dual quaternion (rw rx ry rz dw dx dy dz, with rw >= 0
    as in pose files), the thesis's pair form ([w + xi + yj + zk], <x, y,
    z>), the position in m and mm and the rotation vector (rad), and UR's
    pose vector p[x,y,z,rx,ry,rz] (m, rad; for `ur3dq ik` or a v2 pose file
    at 6 decimals, lossless with --json or `ur3dq convert`).  The "model"
    row says which model was used: nominal, or the calibrated model of
    --calibration FILE (exact to 1e-12 in the arm's own model; the --plot
    picture is drawn with the nominal link lengths).

    \b
    Examples:
      ur3dq fk 0 -1.5708 0 -1.5708 0 0
      ur3dq fk 0 -90 0 -90 0 0 --deg --calibration arm.json
    """
    from ur3dq.calibration_file import kinematics_value
    from ur3dq.kinematics import forward_kinematics
    from ur3dq.posevector import format_pose_vector
    from ur3dq.units import check_magnitude

    robot, model = _model(ctx, calibration)
    q = _floats(joints, 6, "joints")
    if not deg:
        for k, v in enumerate(q, 1):     # 0 -90 0 -90 0 0 are degrees typed by habit, not radians
            check_magnitude("angle", [v], f"joint {k}")
    q_rad = [math.radians(v) for v in q] if deg else q
    offset = _vector_option(tcp, 6, "--tcp")
    if model is None:
        pose = forward_kinematics(q_rad, robot, method=method, tcp=offset).canonical()
    else:
        from ur3dq.calibrated import forward_kinematics_calibrated

        pose = forward_kinematics_calibrated(q_rad, model, method=method, tcp=offset).canonical()
    c = pose.coefficients
    t = pose.translation
    rv = pose.rotation_vector()
    if plot_path is not None:
        from ur3dq import plot

        plot.draw_configuration(q_rad, plot_path, robot=robot, tcp=offset)
        click.echo(f"Wrote {plot_path}.", err=True)
    if as_json:
        click.echo(json.dumps({
            "robot": robot.name,
            "method": method,
            "frame": "base -> tcp" if offset else "base -> flange",
            "tcp": offset,
            "joints_rad": q_rad,
            "dual_quaternion": c.tolist(),
            "pair": {"rotation": c[:4].tolist(), "translation_m": t.tolist()},
            "position_m": t.tolist(),
            "rotation_vector_rad": rv.tolist(),
            "pose_vector": t.tolist() + rv.tolist(),
            "pose_m_rad": t.tolist() + rv.tolist(),
            "kinematics": kinematics_value(model),
        }, indent=2))
        return
    from ur3dq.cli.tables import FitTable

    table = FitTable(title=_e(f"{robot.name} forward kinematics ({method}), {'TCP' if offset else 'flange'} in the "
                              f"base frame"), show_header=False)
    table.add_column("what", style="bold", wrap=True)
    table.add_column("value", wrap=True)
    rows = [
        ("model", _model_text(robot, model, calibration)),
        ("joints [rad]", _fmt_fixed(q_rad)),
        ("joints [deg]", _fmt_fixed([math.degrees(v) for v in q_rad], 3)),
        ("dual quaternion", _fmt(c)),
        ("  real (rotation)", _fmt(c[:4])),
        ("  dual", _fmt(c[4:])),
        ("pair (q, p)", repr(pose)),
        ("position [m]", _fmt_fixed(t, 6)),
        ("position [mm]", _fmt_fixed(t * 1000.0, 3)),
        ("rotation vector [rad]", _fmt_fixed(rv, 6)),
        ("rotation angle [deg]", f"{math.degrees(float((rv @ rv) ** 0.5)):.3f}"),
        ("pose vector [m, rad]", format_pose_vector(t.tolist() + rv.tolist(), digits=6)),
    ]
    for label, value in rows:
        table.add_row(_e(label), _e(value))
    table.print(_console())


# --------------------------------------------------------------------------
# ik


def _read_as(form, given, pose):
    """The sentence that says which form of the pose ``ik`` read, and the other form.

    >>> from ur3dq.dualquat import DualQuaternion
    >>> pose = DualQuaternion.from_pose_vector([0.2, 0, 0, 0, 0, 0])
    >>> print(_read_as("pose vector", [0.2, 0, 0, 0, 0, 0], pose))
    Read a UR pose vector p[0.2,0,0,0,0,0] (m, rad) = dual quaternion 1 0 0 0 0 0.1 0 0.
    >>> print(_read_as("coefficients", [1, 0, 0, 0, 0, 0.1, 0, 0], pose))
    Read a dual quaternion (8 coefficients) = UR pose vector p[0.2,0,0,0,0,0] (m, rad).
    """
    from ur3dq.posevector import FORM_POSE_VECTOR, format_pose_vector

    if form == FORM_POSE_VECTOR:
        return (f"Read a UR pose vector {format_pose_vector(given, digits=9)} (m, rad) = dual quaternion "
                f"{_fmt(pose.coefficients)}.")
    shown = format_pose_vector(pose.to_pose_vector(), digits=9)
    return f"Read a dual quaternion (8 coefficients) = UR pose vector {shown} (m, rad)."


@click.command(short_help=COMMANDS["ik"][1], context_settings=_NUMBERS)
@click.argument("coefficients", nargs=-1, metavar="RW RX RY RZ DW DX DY DZ | X Y Z RX RY RZ | p[X,Y,Z,RX,RY,RZ]")
@click.option("--near", metavar='"J1 .. J6"', default=None,
              help="Reference joints (rad, or degrees with --deg): the chosen solution is the one closest to "
                   "them (2π shifts within the joint limits); at a wrist singularity θ6 is taken from them. "
                   "Default: the UR home position (0 -90 0 -90 0 0 deg), as check and run use for a pose "
                   "without recorded joints.")
@click.option("--deg", is_flag=True, help="--near is in degrees (solutions are always shown in both units).")
@click.option("--tcp", metavar='"X Y Z RX RY RZ"', default=None,
              help="The pose is a TCP pose with this offset in the flange frame (m, rad).")
@calibration_option
@click.option("--json", "as_json", is_flag=True, help="Print JSON on stdout (SI units).")
@click.option("--wide", is_flag=True, help=WIDE_HELP)
@click.pass_context
def ik(ctx, coefficients, near, deg, tcp, calibration, as_json, wide):
    """Inverse kinematics: every joint solution of a dual-quaternion pose.

    The pose is the 8 coefficients rw rx ry rz dw dx dy dz of a unit dual
    quaternion (flange, or TCP with --tcp, in the base frame), as printed by
    `ur3dq fk` and stored in pose files, or 6 numbers x y z rx ry rz, a UR
    pose vector as the pendant shows it (m, rotation vector in rad), also
    written p[x,y,z,rx,ry,rz]; the output says which form was read.  Each
    solution is shown with its forward-kinematics check and configuration;
    the one `ur3dq run` would choose (closest to --near) is marked.  Exit
    code 3 when there is none.

    With --calibration FILE the solutions are those of the arm's own
    calibrated model (refined from the nominal closed form until its
    forward kinematics reproduces the pose to 1e-12 m and rad); the output
    says which model was used.

    \b
    Examples:
      ur3dq ik 0.1 -0.2 0.3 2.2 -2.2 0
      ur3dq ik 'p[0.1,-0.2,0.3,2.2,-2.2,0]' --near "0 -90 0 -90 0 0" --deg
      ur3dq ik 0.1 -0.2 0.3 2.2 -2.2 0 --calibration arm.json
    """
    import numpy as np

    from ur3dq.calibration_file import kinematics_value
    from ur3dq.dualquat import DualQuaternion
    from ur3dq.kinematics import choose, configuration, fk_batch, pose_error, solve

    from ur3dq.posevector import FORM_POSE_VECTOR, parse_pose_arguments, pose_vector_to_coefficients

    robot, model = _model(ctx, calibration)
    form, given = parse_pose_arguments(coefficients, "pose")
    if form == FORM_POSE_VECTOR:
        pose = DualQuaternion.from_coefficients(pose_vector_to_coefficients(given), name="pose")
    else:
        pose = DualQuaternion.from_coefficients(given, name="pose")
    values = pose.coefficients.tolist()
    pose_vector = given.tolist() if form == FORM_POSE_VECTOR else pose.to_pose_vector().tolist()
    read_as = _read_as(form, given, pose)
    ref = _vector_option(near, 6, "--near")
    if ref is not None and deg:
        ref = [math.radians(v) for v in ref]
    offset = _vector_option(tcp, 6, "--tcp")
    from ur3dq.runner import HOME

    reference = np.array(HOME) if ref is None else np.array(ref)
    if model is None:
        res = solve(pose, robot, reference=reference, tcp=offset)
    else:
        from ur3dq.calibrated import solve_calibrated

        res = solve_calibrated(pose, model, reference=reference, tcp=offset)
    sols = res.solutions
    chosen = None
    chosen_joints = None
    if len(sols):
        target = np.repeat(pose.coefficients[None], len(sols), axis=0)
        if model is None:
            reached = fk_batch(sols, robot, tcp=offset)
        else:
            from ur3dq.calibrated import fk_batch_calibrated

            reached = fk_batch_calibrated(sols, model, tcp=offset)
        dp, da = pose_error(reached, target)
        try:
            chosen_joints = choose(sols, reference, robot.joint_limits)
        except UnreachableError:
            chosen_joints = None
        if chosen_joints is not None:
            from ur3dq.kinematics import wrap_angle

            d = np.abs(wrap_angle(sols - chosen_joints)).max(axis=1)
            chosen = int(np.argmin(d))
    configs = [configuration(s, robot) for s in sols]
    if as_json:
        click.echo(json.dumps({
            "robot": robot.name,
            "pose": values,
            "pose_form": form,
            "pose_m_rad": pose_vector,
            "tcp": offset,
            "near_rad": reference.tolist(),
            "near_source": "--near" if ref is not None else "home",
            "solutions": [
                {
                    "joints_rad": sols[i].tolist(),
                    "fk_position_error_m": float(dp[i]),
                    "fk_rotation_error_rad": float(da[i]),
                    "singular": bool(res.singular[i]),
                    "configuration": configs[i],
                    "chosen": i == chosen,
                }
                for i in range(len(sols))
            ],
            "chosen": chosen,
            "chosen_joints_rad": None if chosen_joints is None else chosen_joints.tolist(),
            "reason": res.reason,
            "kinematics": kinematics_value(model),
        }, indent=2))
    else:
        from ur3dq.cli.tables import FitTable

        title = f"{robot.name} inverse kinematics: {len(sols)} solution{'s' if len(sols) != 1 else ''}"
        table = FitTable(title=_e(title))
        # drop: 0 always shown; the highest rank is left out first when the terminal is narrow
        for header, justify, drop, wrap in (("#", "right", 0, False), ("", "left", 0, False),
                                            ("joints [rad]", "left", 6, 2), ("joints [deg]", "left", 0, 2),
                                            ("shoulder", "left", 3, False), ("elbow", "left", 3, False),
                                            ("wrist", "left", 3, True), ("FK error [m]", "right", 2, False),
                                            ("FK error [rad]", "right", 4, False), ("singular", "left", 1, False)):
            table.add_column(header, justify=justify, drop=drop, wrap=wrap)
        for i, s in enumerate(sols):
            table.add_row(str(i + 1), "chosen" if i == chosen else "", _fmt_fixed(s), _fmt_fixed(np.degrees(s), 3),
                          configs[i]["shoulder"], configs[i]["elbow"], configs[i]["wrist"],
                          f"{dp[i]:.1e}", f"{da[i]:.1e}", "yes" if res.singular[i] else "")
        console = _console()
        console.print(_e(read_as))
        console.print(_e(f"model: {_model_text(robot, model, calibration)}"))
        if len(sols):
            table.print(console, wide=wide)
            if chosen_joints is not None:
                console.print(_e(f"chosen (closest to {'--near' if ref is not None else 'the home position'}): "
                                 f"{_fmt_fixed(chosen_joints)} rad"))
    if not len(sols):
        raise UnreachableError(f"the pose is out of reach: {res.reason}", reason=res.reason)
    if chosen_joints is None:
        raise UnreachableError("no solution lies within the joint limits", reason="outside the joint limits")
