"""Commands that need no robot: ``check`` and ``show``.

Thin: ``check`` renders :func:`ur3dq.check.check_poses`, ``show`` renders
:mod:`ur3dq.plot`.  The result goes to stdout (a rich table for people, or
JSON with ``--json``); notes and warnings go to stderr.  People see the
pendant's units (joints in degrees); JSON carries SI units (rad, m, s) with
the unit in the key.  Neither command imports urx; ``check`` does not
import matplotlib.
"""

from __future__ import annotations

import json
import math

import click

from ur3dq.cli import COMMANDS


def _stdout_console():
    import sys

    from rich.console import Console

    # A table on a pipe or file is not cut to 80 columns.
    return Console(highlight=False, width=None if sys.stdout.isatty() else 200)


def _stderr_console():
    from rich.console import Console

    return Console(stderr=True, highlight=False, soft_wrap=True)


def _emit_json(data):
    click.echo(json.dumps(data, indent=2))


def _explicit_robot(ctx):
    """The global --robot only when the user gave it (otherwise the file decides)."""
    from click.core import ParameterSource

    root = ctx.find_root()
    if ctx.obj is None or root.get_parameter_source("robot") in (ParameterSource.DEFAULT, None):
        return None
    return ctx.obj.robot


def _deg(values):
    return " ".join(f"{math.degrees(float(v)):.1f}" for v in values)


def configuration_text(configuration):
    """``{"shoulder": "left", ...}`` as the pendant's users say it.

    >>> configuration_text({"shoulder": "left", "elbow": "up", "wrist": "not flipped"})
    'shoulder left, elbow up, wrist not flipped'
    """
    if not configuration:
        return ""
    return ", ".join(f"{k} {configuration[k]}" for k in ("shoulder", "elbow", "wrist") if k in configuration)


# --------------------------------------------------------------------------
# check


def _check_table(report):
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=escape(f"{report.path}: {report.reachable_count} of {len(report.poses)} poses reachable "
                               f"({report.robot.name}, {report.speed:g} rad/s, {report.acc:g} rad/s²)"))
    for header, justify in (("#", "right"), ("pose", "left"), ("line", "right"), ("reachable", "left"),
                            ("solutions", "right"), ("shoulder", "left"), ("elbow", "left"), ("wrist", "left"),
                            ("near singular", "left"), ("joints [deg]", "left"), ("largest move", "right"),
                            ("est. time [s]", "right")):
        table.add_column(escape(header), justify=justify, no_wrap=header in ("joints [deg]", "largest move"))
    for k, p in enumerate(report.poses, 1):
        conf = p.configuration or {}
        reach = "[green]yes[/]" if p.reachable else f"[red]no[/]: {escape(p.reason or '')}"
        if p.largest_move is None:
            move = "—"
        else:
            move = f"{math.degrees(p.largest_move):.1f}° {p.leading_joint}"
            if p.move_too_large:
                move = f"[red]{move} (too large)[/]"
        table.add_row(
            str(k), escape(p.name), str(p.line), reach, str(p.solutions),
            conf.get("shoulder", ""), conf.get("elbow", ""), conf.get("wrist", ""),
            ", ".join(p.singularities), "" if p.joints is None else _deg(p.joints), move,
            "—" if p.duration is None else f"{p.duration:.2f}",
        )
    return table


@click.command(short_help=COMMANDS["check"][1])
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--speed", type=float, default=None, metavar="RAD/S",
              help="Leading-axis joint speed for the time estimates, rad/s [default: 0.5, as run].")
@click.option("--acc", type=float, default=None, metavar="RAD/S²",
              help="Leading-axis joint acceleration for the time estimates, rad/s² [default: 1.0, as run].")
@click.option("--max-joint-move", type=float, default=None, metavar="RAD",
              help="Flag a move that turns any joint by more than this, rad (exit code 2, as run would refuse "
                   "it) [default: π = 180°].")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
@click.pass_context
def check(ctx, file, speed, acc, max_joint_move, as_json):
    """Validate and solve every pose of FILE offline; no robot is needed.

    Prints one row per pose: reachable or why not, the number of inverse
    kinematics solutions within the joint limits, the chosen configuration
    (shoulder left/right, elbow up/down, wrist flipped or not), the
    singularities it is within 1° of, its joints, and the largest joint
    move and estimated time of the move from the previous pose.

    Solutions are chosen as run chooses them: nearest the joints recorded
    with the pose, else the previous pose's, else (first pose) the home
    position 0 -90 0 -90 0 0 deg.

    \b
    Exit codes: 0 every pose reachable, 3 some pose out of reach (the table
    still lists every pose), 2 invalid file or a move above --max-joint-move.

    \b
    Example:
      ur3dq check poses/pick_and_place.ur3dq --speed 1.05 --acc 1.4
    """
    from rich.markup import escape

    from ur3dq import runner
    from ur3dq.check import check_poses

    report = check_poses(
        file, robot=_explicit_robot(ctx),
        speed=runner.DEFAULT_SPEED if speed is None else speed,
        acc=runner.DEFAULT_ACC if acc is None else acc,
        max_joint_move=runner.DEFAULT_MAX_JOINT_MOVE if max_joint_move is None else max_joint_move,
    )
    err = _stderr_console()
    if as_json:
        _emit_json(report.to_dict())
    else:
        _stdout_console().print(_check_table(report))
        err.print(f"Estimated time of the moves between the poses: {report.total_duration:.1f} s.")
    for p in report.poses:
        if not p.reachable:
            err.print("[red]Out of reach:[/] " + escape(f"{report.path}:{p.line}: pose '{p.name}': {p.reason}."))
    for p in report.too_large:
        err.print("[red]Move too large:[/] " + escape(
            f"{report.path}:{p.line}: {p.move_from} → {p.name} turns the {p.leading_joint} joint by "
            f"{math.degrees(p.largest_move):.1f}°, more than {math.degrees(report.max_joint_move):.1f}°; "
            f"run would refuse it (add an intermediate pose or raise --max-joint-move)."))
    return report.exit_code


# --------------------------------------------------------------------------
# show


def _solution_label(q, configuration, chosen):
    deg = " ".join(f"{math.degrees(float(v)):.0f}" for v in q)
    conf = configuration_text(configuration).replace("shoulder ", "").replace("elbow ", "").replace("wrist ", "")
    return f"{'★ ' if chosen else ''}{conf}\n{deg} deg"


def _arm_json(arm, key="name"):
    return {
        key: arm.label,
        "joints_rad": [float(x) for x in arm.joints],
        "tool_point_m": [float(x) for x in arm.points[-1]],
        "screen_px": {"base": [float(x) for x in arm.screen[arm.BASE]],
                      "flange": [float(x) for x in arm.screen[arm.FLANGE]],
                      "tool": [float(x) for x in arm.screen[arm.TOOL]]},
    }


@click.command(short_help=COMMANDS["show"][1])
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), metavar="PATH.png",
              help="The PNG file to write.")
@click.option("--solutions", "solutions_of", metavar="NAME",
              help="Draw every IK solution of pose NAME side by side, labelled with configuration and joints.")
@click.option("--size", metavar="WxH", help="Picture size in pixels, e.g. 800x600 [default: 900x700].")
@click.option("--width", type=int, metavar="PX", help="Picture width in pixels (height follows unless given).")
@click.option("--height", type=int, metavar="PX", help="Picture height in pixels (width follows unless given).")
@click.option("--elev", type=float, default=20.0, show_default=True, metavar="DEG", help="Camera elevation.")
@click.option("--azim", type=float, default=-60.0, show_default=True, metavar="DEG", help="Camera azimuth.")
@click.option("--json", "as_json", is_flag=True, help="Print what was drawn as JSON on stdout.")
@click.pass_context
def show(ctx, file, output, solutions_of, size, width, height, elev, azim, as_json):
    """Draw the arm at each pose of FILE into a PNG (needs the plot extra).

    The arm is drawn as segments between its joint origins, with the base
    frame's axes (x red, y green, z blue), a small tool frame at every
    pose and the path of the tool point.  Each pose uses the solution run
    would choose (see check).  With --solutions NAME, every inverse
    kinematics solution of that one pose is drawn in its own panel,
    labelled with its configuration and joint angles; ★ marks the one run
    would choose.  Unreachable poses are left out (exit code 3).

    \b
    Examples:
      ur3dq show poses/pick_and_place.ur3dq -o path.png
      ur3dq show poses/pick_and_place.ur3dq --solutions pick -o pick.png --size 1200x600
    """
    import numpy as np

    from ur3dq import plot
    from ur3dq.check import check_poses

    picture_size = plot.parse_size(size, width, height)
    plot.require_matplotlib()                       # before any work: a clear install hint
    report = check_poses(file, robot=_explicit_robot(ctx), max_joint_move=math.inf)
    err = _stderr_console()
    skipped = [p for p in report.poses if not p.reachable]
    for p in skipped:
        err.print(f"Not drawn (out of reach): {report.path}:{p.line}: pose '{p.name}': {p.reason}.", markup=False)
    if solutions_of is not None:
        from ur3dq import kinematics, posefile, runner
        from ur3dq.errors import UnreachableError

        pf = posefile.read(file)
        pose = pf[solutions_of]
        checked = next(p for p in report.poses if p.name == solutions_of)
        if not checked.reachable:
            raise UnreachableError(f"{report.path}:{pose.line}: pose '{pose.name}' is out of reach: {checked.reason}; "
                                   f"there is no solution to draw.", pose_name=pose.name, reason=checked.reason)
        reference = pose.joints if pose.joints is not None else runner.HOME
        result = kinematics.solve(pose.pose, robot=report.robot, reference=reference, tcp=report.tcp)
        sols = np.asarray(result.solutions, dtype=float).reshape(-1, 6)
        chosen = int(np.argmin(np.max(np.abs(kinematics.wrap_angle(sols - checked.joints)), axis=1)))
        confs = [kinematics.configuration(q, report.robot) for q in sols]
        labels = [_solution_label(q, c, i == chosen) for i, (q, c) in enumerate(zip(sols, confs))]
        picture = plot.draw_solutions(
            sols, labels, output, robot=report.robot, tcp=report.tcp, size=picture_size, elev=elev, azim=azim,
            title=f"{pose.name}: {len(sols)} inverse-kinematics solutions ({report.robot.name})", highlight=chosen)
        data = {"file": report.path, "output": picture.path, "width": picture.width, "height": picture.height,
                "kind": "solutions", "pose": pose.name,
                "solutions": [dict(_arm_json(arm, "label"), configuration=c, chosen=i == chosen)
                              for i, (arm, c) in enumerate(zip(picture.arms, confs))],
                "skipped": []}
        message = f"Wrote {picture.path}: {len(sols)} solutions of pose '{pose.name}'."
    else:
        drawn = [p for p in report.poses if p.reachable]
        if not drawn:
            from ur3dq.errors import UnreachableError

            raise UnreachableError(f"{report.path}: no pose is reachable; there is nothing to draw.")
        picture = plot.draw_poses(
            [p.joints for p in drawn], [p.name for p in drawn], output, robot=report.robot, tcp=report.tcp,
            size=picture_size, elev=elev, azim=azim, title=f"{report.path} ({report.robot.name}, {len(drawn)} poses)")
        data = {"file": report.path, "output": picture.path, "width": picture.width, "height": picture.height,
                "kind": "poses", "poses": [_arm_json(arm) for arm in picture.arms],
                "skipped": [p.name for p in skipped]}
        message = f"Wrote {picture.path}: {len(drawn)} poses" + (f", {len(skipped)} left out." if skipped else ".")
    if as_json:
        _emit_json(data)
    err.print(message, markup=False)
    return report.exit_code if skipped else 0
