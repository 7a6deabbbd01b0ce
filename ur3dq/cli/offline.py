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
from ur3dq.cli.options import calibration_option
from ur3dq.cli.tables import WIDE_HELP


def _stdout_console():
    from ur3dq.cli.tables import stdout_console

    # a terminal (or COLUMNS) sets the width; a pipe or file gets 200 columns
    return stdout_console()


def _stderr_console():
    from rich.console import Console

    return Console(stderr=True, highlight=False, soft_wrap=True)


def _emit_json(data):
    click.echo(json.dumps(data, indent=2))


def _explicit_robot(ctx):
    """The --robot model only when the user gave it (otherwise the file decides)."""
    from ur3dq.cli import explicit_robot

    return explicit_robot(ctx)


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
# large reports: a summary table, JSON written directly

#: Reports and plans with more rows than this are printed as a summary: the first and the last
#: SUMMARY_ROWS rows and a line that says how many were left out (``--json`` prints every one).
TABLE_ROWS = 200
SUMMARY_ROWS = 10
#: Per-pose notes on stderr (out of reach, move too large) are listed up to this many; the rest are counted.
NOTE_ROWS = 20

_encode = json.encoder.encode_basestring_ascii


def shown_rows(count):
    """The row indices a table of ``count`` rows shows: all, or the first and last SUMMARY_ROWS.

    >>> shown_rows(3), len(shown_rows(1000)), shown_rows(1000)[9:11]
    ([0, 1, 2], 20, [9, 990])
    """
    if count <= TABLE_ROWS:
        return list(range(count))
    return list(range(SUMMARY_ROWS)) + list(range(count - SUMMARY_ROWS, count))


def _json_float(x):
    return float.__repr__(x) if x - x == 0.0 else json.dumps(x)


def _json_value(x, ind):
    """``x`` as ``json.dumps(x, indent=2)`` writes it at a key indented by ``ind``."""
    kind = type(x)
    if kind is float:
        return float.__repr__(x) if x - x == 0.0 else json.dumps(x)
    if kind is str:
        return _encode(x)
    if x is None:
        return "null"
    if x is True:
        return "true"
    if x is False:
        return "false"
    if kind is int:
        return int.__repr__(x)
    if kind is list:
        if not x:
            return "[]"
        kinds = set(map(type, x))
        if kinds == {float}:
            return "[\n" + ind + "  " + (",\n" + ind + "  ").join(map(_json_float, x)) + "\n" + ind + "]"
        if kinds == {str}:
            return "[\n" + ind + "  " + (",\n" + ind + "  ").join(map(_encode, x)) + "\n" + ind + "]"
    if kind is dict:
        if not x:
            return "{}"
        if all(type(k) is str and type(v) is str for k, v in x.items()):
            inner = ",\n" + ind + "  "
            return "{\n" + ind + "  " + inner.join([f"{_encode(k)}: {_encode(v)}" for k, v in x.items()]) + "\n" + ind + "}"
    return json.dumps(x, indent=2).replace("\n", "\n" + ind)


def _json_record(pairs, ind):
    """A JSON object of (key, value) pairs as json.dumps(indent=2) writes it, its keys indented by ``ind``."""
    if not pairs:
        return "{}"
    inner = ",\n" + ind
    return ("{\n" + ind + inner.join([f"{_encode(k)}: {_json_value(v, ind)}" for k, v in pairs]) + "\n"
            + ind[:-2] + "}")


def json_with_records(data, keys, records, pairs_of):
    """``json.dumps(data, indent=2)`` with the list at ``data[keys[0]][keys[1]]…`` given as ``records``.

    ``pairs_of(record)`` gives a record's (key, value) pairs, in the order
    its ``to_dict`` has them: each record is written straight from them,
    not through a dict and the pure-Python indenting encoder (which is what
    makes ``json.dumps(indent=2)`` slow for 100,000 poses).  The text is the
    same, byte for byte.  :func:`iter_json_with_records` gives it in pieces.
    """
    return "".join(iter_json_with_records(data, keys, records, pairs_of))


def iter_json_with_records(data, keys, records, pairs_of, chunk=1000):
    """:func:`json_with_records` as pieces of text (``chunk`` records each), for writing as it is made."""
    placeholder = "\x00records\x00"
    inner = data
    for key in keys[:-1]:
        inner = inner[key]
    inner[keys[-1]] = placeholder
    head, tail = json.dumps(data, indent=2).split(_encode(placeholder), 1)
    yield head
    if not records:
        yield "[]" + tail
        return
    depth = len(keys)               # of the list's key; its items one level deeper, their keys two
    item = "  " * (depth + 1)
    ind = "  " * (depth + 2)
    # records of one class have the same keys: one %-template for them, values written one by one
    kind = type(records[0])
    names = [key for key, _ in pairs_of(records[0])]
    template = ("{\n" + ",\n".join(ind + _encode(key).replace("%", "%%") + ": %s" for key in names) + "\n"
                + item + "}") if names else "{}"
    value = _json_value
    separator = ",\n" + item
    for start in range(0, len(records), chunk):
        texts = []
        for r in records[start:start + chunk]:
            pairs = pairs_of(r)
            if type(r) is kind:
                texts.append(template % tuple([value(v, ind) for _, v in pairs]))
            else:
                texts.append(_json_record(pairs, ind))
        yield ("[\n" + item if start == 0 else separator) + separator.join(texts)
    yield "\n" + "  " * depth + "]" + tail


def echo_pieces(pieces):
    """Write text pieces to stdout as they come, then a newline (as ``click.echo`` of their join)."""
    for piece in pieces:
        click.echo(piece, nl=False)
    click.echo("")


def report_json(report):
    """``json.dumps(report.to_dict(), indent=2)``, written without a dict per pose (the same text)."""
    return "".join(iter_report_json(report))


def iter_report_json(report):
    """:func:`report_json` in pieces."""
    data = report._summary_dict()
    data["poses"] = None
    return iter_json_with_records(data, ["poses"], report.poses, _pairs)


def _pairs(record):
    return record._json_pairs()


# --------------------------------------------------------------------------
# check


def kinematics_line(robot, model, source, note=None) -> str:
    """``"Kinematics: the nominal DH table of the UR3."`` or the calibrated model and its file, then ``note``."""
    from ur3dq.calibration_file import model_words

    used = (f"Kinematics: the nominal DH table of the {robot.name}." if model is None else
            f"Kinematics: {model_words(model)} from {source}.")
    return used if note is None else f"{used} {note}"


def _check_table(report):
    """The report as a :class:`~ur3dq.cli.tables.FitTable`: the least important columns go first when narrow."""
    from rich.markup import escape

    from ur3dq.cli.tables import FitTable, add_pose_vector_column, pose_vector_cell

    rows = shown_rows(len(report.poses))
    caption = None
    if len(rows) < len(report.poses):
        caption = (f"the first and the last {SUMMARY_ROWS} of {len(report.poses)} poses; "
                   f"--json lists every pose")
    table = FitTable(title=escape(f"{report.path}: {report.reachable_count} of {len(report.poses)} poses reachable "
                                  f"({report.robot.name}, {report.speed:g} rad/s, {report.acc:g} rad/s²)"),
                     caption=caption)
    # drop: 0 always shown; the highest rank is left out first when the terminal is narrow
    for header, justify, drop, wrap in (
            ("#", "right", 2, False), ("pose", "left", 0, False), ("line", "right", 7, False),
            ("reachable", "left", 0, True), ("solutions", "right", 5, False), ("shoulder", "left", 8, False),
            ("elbow", "left", 8, False), ("wrist", "left", 8, True), ("near singular", "left", 4, True),
            ("joints [deg]", "left", 1, 2), ("largest move", "right", 0, True),
            ("est. time [s]", "right", 3, False)):
        table.add_column(header, justify=justify, drop=drop, wrap=wrap)
    add_pose_vector_column(table, drop=6)
    paths = any(p.move != "j" for p in report.poses)
    if paths:
        table.add_column("path in", justify="left", drop=0, wrap=True)
    for k in rows:
        p = report.poses[k]
        k += 1
        if k == len(report.poses) - SUMMARY_ROWS + 1 and caption:
            table.add_row("…", f"{len(report.poses) - 2 * SUMMARY_ROWS} more", *[""] * (11 + paths))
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
            "" if p.pose_vector is None else pose_vector_cell(p.pose_vector),
            *((path_text(p, k == 1),) if paths else ()),
        )
        for action in p.actions:                # what run does once the pose is reached, as run's plan lists it
            table.add_row("!", escape(action.describe()), str(action.line), *[""] * (10 + paths))
    return table


def path_text(p, first):
    """The verdict on the Cartesian path into a pose, for people (short; the notes say the whole sentence)."""
    import numpy as np

    if p.move == "j":
        return "movej"
    kind = "line" if p.move == "l" else "screw"
    seg = p.segment
    if seg is None:
        return f"{kind}: not checked (starts where the arm is)" if first or p.move_from is None else f"{kind}"
    if not seg.ok:
        return f"[red]{kind} refused[/]" + (f": at most {seg.max_speed:.3g} m/s" if math.isfinite(seg.max_speed)
                                            and seg.max_speed < seg.v else "")
    peak = float(np.max(seg.peak_joint_speed))
    near = min(seg.closest.items(), key=lambda kv: kv[1][0] / (1.0 if kv[0] == "wrist" else 10.0))
    unit = "°" if near[0] == "wrist" else " mm"
    return (f"[green]{kind} ok[/] {1000 * seg.length:.1f} mm, peak {peak:.2f} rad/s, "
            f"{near[0]} {near[1][0]:.1f}{unit}")


@click.command(short_help=COMMANDS["check"][1])
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--speed", type=float, default=None, metavar="RAD/S",
              help="Leading-axis joint speed for the time estimates, rad/s [default: 0.5, as run].")
@click.option("--acc", type=float, default=None, metavar="RAD/S²",
              help="Leading-axis joint acceleration for the time estimates, rad/s² [default: 1.0, as run].")
@click.option("--max-joint-move", type=float, default=None, metavar="RAD",
              help="Flag a move that turns any joint by more than this, rad (exit code 2, as run would refuse "
                   "it) [default: π = 180°].")
@click.option("--tcp-speed", type=float, default=None, metavar="M/S",
              help="TCP speed of straight (move=l) and screw (move=s) moves without their own v=, m/s "
                   "[default: 0.25, as run].")
@click.option("--tcp-acc", type=float, default=None, metavar="M/S²",
              help="TCP acceleration of those moves without their own a=, m/s² [default: 1.2, as run].")
@calibration_option
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
@click.option("--wide", is_flag=True, help=WIDE_HELP)
@click.pass_context
def check(ctx, file, speed, acc, max_joint_move, tcp_speed, tcp_acc, calibration, as_json, wide):
    """Validate and solve every pose of FILE offline; no robot is needed.

    Prints one row per pose: reachable or why not, the number of inverse
    kinematics solutions within the joint limits, the chosen configuration
    (shoulder left/right, elbow up/down, wrist flipped or not), the
    singularities it is within 1° of, its joints, the largest joint move
    and estimated time of the move from the previous pose, and the pose as
    the pendant shows it (x y z in mm, rotation vector rx ry rz in rad;
    the first column left out when the terminal is narrow).

    Solutions are chosen as run chooses them: nearest the joints recorded
    with the pose, else the previous pose's, else (first pose) the home
    position 0 -90 0 -90 0 0 deg.

    With --calibration FILE the poses are solved as run solves them on an
    arm with that calibration (see "Calibrated robots" in the README); a
    line on stderr says which model was used.

    A file of more than 200 poses is shown as a summary: the first and the
    last 10 rows, and at most 20 of the out-of-reach and too-large notes;
    --json lists every pose.

    In a version 2 file, a straight (move=l) or screw (move=s) path into a
    pose is sampled densely and checked as run checks it: one IK branch
    followed from the previous pose, joint speeds and accelerations within
    the model's limits at the move's TCP speed; the "path in" column gives
    the verdict, the peak joint speed and the closest singularity, and a
    refused path is explained below the table (with the largest feasible
    speed where speed is the reason).

    \b
    Exit codes: 0 every pose reachable, 3 some pose out of reach or a path
    that cannot be followed (the table still lists every pose), 2 invalid
    file or a move above --max-joint-move.

    \b
    Example:
      ur3dq check poses/pick_and_place.ur3dq --speed 1.05 --acc 1.4
    """
    from rich.markup import escape

    from ur3dq import posefile, runner
    from ur3dq.calibration_file import read_calibration
    from ur3dq.check import check_poses

    pf = posefile.read(file)
    given = None if calibration is None else read_calibration(calibration, robot=pf.robot, robot_source=str(pf.path))
    report = check_poses(
        pf, robot=_explicit_robot(ctx), calibration=given, calibration_source=calibration,
        speed=runner.DEFAULT_SPEED if speed is None else speed,
        acc=runner.DEFAULT_ACC if acc is None else acc,
        max_joint_move=runner.DEFAULT_MAX_JOINT_MOVE if max_joint_move is None else max_joint_move,
        tcp_speed=tcp_speed, tcp_acc=tcp_acc,
    )
    err = _stderr_console()
    err.print(kinematics_line(report.robot, report.model, calibration, report.model_note), markup=False)
    if as_json:
        echo_pieces(iter_report_json(report))
    else:
        _check_table(report).print(_stdout_console(), wide=wide)
        err.print(f"Estimated time of the moves between the poses: {report.total_duration:.1f} s.")
    large = len(report.poses) > TABLE_ROWS
    unreachable = [p for p in report.poses if not p.reachable]
    for p in unreachable[:NOTE_ROWS] if large else unreachable:
        err.print("[red]Out of reach:[/] " + escape(f"{report.path}:{p.line}: pose '{p.name}': {p.reason}."))
    if large and len(unreachable) > NOTE_ROWS:
        err.print(f"[red]Out of reach:[/] … and {len(unreachable) - NOTE_ROWS} more poses (--json lists every pose).")
    for p in report.refused_paths:
        err.print("[red]Path refused:[/] " + escape(f"{report.path}:{p.line}: pose '{p.name}': {p.segment.problem}"))
    too_large = report.too_large
    for p in too_large[:NOTE_ROWS] if large else too_large:
        err.print("[red]Move too large:[/] " + escape(
            f"{report.path}:{p.line}: {p.move_from} → {p.name} turns the {p.leading_joint} joint by "
            f"{math.degrees(p.largest_move):.1f}°, more than {math.degrees(report.max_joint_move):.1f}°; "
            f"run would refuse it (add an intermediate pose or raise --max-joint-move)."))
    if large and len(too_large) > NOTE_ROWS:
        err.print(f"[red]Move too large:[/] … and {len(too_large) - NOTE_ROWS} more moves (--json lists every pose).")
    return report.exit_code


# --------------------------------------------------------------------------
# show


def _solution_label(q, configuration, chosen):
    deg = " ".join(f"{math.degrees(float(v)):.0f}" for v in q)
    conf = configuration_text(configuration).replace("shoulder ", "").replace("elbow ", "").replace("wrist ", "")
    return f"{'★ ' if chosen else ''}{conf}\n{deg} deg"


def _arm_json(arm, key="name", model=None, tcp=None):
    """One drawn arm as JSON; with a calibrated ``model`` the tool point is that model's FK (the drawing's is nominal)."""
    tool = [float(x) for x in arm.points[-1]]
    if model is not None and not model.is_nominal:
        import numpy as np

        from ur3dq.calibrated import fk_batch_calibrated
        from ur3dq.dualquat import DualQuaternion

        offset = None if tcp is None or not np.any(tcp) else np.asarray(tcp, dtype=float)
        c = fk_batch_calibrated(np.asarray(arm.joints, dtype=float)[None, :], model, tcp=offset)[0]
        tool = [float(x) for x in DualQuaternion.from_coefficients(c).translation]
    return {
        key: arm.label,
        "joints_rad": [float(x) for x in arm.joints],
        "tool_point_m": tool,
        "screen_px": {"base": [float(x) for x in arm.screen[arm.BASE]],
                      "flange": [float(x) for x in arm.screen[arm.FLANGE]],
                      "tool": [float(x) for x in arm.screen[arm.TOOL]]},
    }


@click.command(short_help=COMMANDS["show"][1])
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), metavar="PATH",
              help="The picture to write; its extension picks the format: .png, .svg or .pdf.")
@click.option("--solutions", "solutions_of", metavar="NAME",
              help="Draw every IK solution of pose NAME side by side, labelled with configuration and joints.")
@click.option("--size", metavar="WxH", help="Picture size in pixels, e.g. 800x600 [default: 900x700].")
@click.option("--width", type=int, metavar="PX", help="Picture width in pixels (height follows unless given).")
@click.option("--height", type=int, metavar="PX", help="Picture height in pixels (width follows unless given).")
@click.option("--elev", type=float, default=20.0, show_default=True, metavar="DEG", help="Camera elevation.")
@click.option("--azim", type=float, default=-60.0, show_default=True, metavar="DEG", help="Camera azimuth.")
@calibration_option
@click.option("--json", "as_json", is_flag=True, help="Print what was drawn as JSON on stdout.")
@click.pass_context
def show(ctx, file, output, solutions_of, size, width, height, elev, azim, calibration, as_json):
    """Draw the arm at each pose of FILE into a picture (needs the plot extra).

    The arm is drawn as segments between its joint origins, with the base
    frame's axes (x red, y green, z blue), the floor (z = 0 of the base), a
    small tool frame at every pose, the pose names (poses at one place share
    a label) and a legend from arm colour to pose name; axes are in metres.
    A filled red X marks an elbow below the base plane.  Each pose uses the
    solution run would choose (see check).

    The tool point's path into each pose is drawn as it would move: a joint
    move (grey, dotted) as the TCP path of the joint interpolation, a
    straight (move=l, orange) or screw (move=s, magenta, dash-dotted) move
    from the samples check follows.  A path check refuses is drawn red and
    dashed with a red ✕ where the check stopped, and named on stderr (the
    picture is still written, exit code 0); a yellow diamond marks where a
    checked path comes near a singularity (wrist < 5°, shoulder or elbow
    < 20 mm).  The first pose's straight or screw move starts wherever the
    arm is and is not drawn.

    With --solutions NAME, every inverse kinematics
    solution of that one pose is drawn in its own panel, labelled with its
    configuration and joint angles; ★ marks the one run would choose.
    Unreachable poses are left out (exit code 3).  PNG, SVG or PDF, by the
    extension of -o.

    The model is chosen as run chooses it on an arm with --calibration
    FILE's calibration (nominal without it), and stderr says which: a file
    recorded in a calibrated model (its "# kinematics:" header) is solved
    in that calibration, and re-solved in the given one when its checksums
    differ; a nominal file stays nominal.  The arm and the checked paths
    are drawn with the nominal model (the millimetres do not show); --json
    gives the calibrated joints and tool points.

    \b
    Examples:
      ur3dq show poses/pick_and_place.ur3dq -o path.png
      ur3dq show poses/pick_and_place.ur3dq --solutions pick -o pick.png --size 1200x600
    """
    import numpy as np

    from ur3dq import plot, posefile
    from ur3dq.calibration_file import kinematics_value, model_for, read_calibration
    from ur3dq.check import check_poses

    picture_size = plot.parse_size(size, width, height)
    plot.output_format(output)                      # -o s.jpg: refused before any work
    plot.require_matplotlib()                       # before any work: a clear install hint
    pf = posefile.read(file)
    given = None if calibration is None else read_calibration(calibration, robot=pf.robot, robot_source=str(pf.path))
    model, model_note = model_for(pf, given, source=calibration)
    report = check_poses(pf, robot=_explicit_robot(ctx), max_joint_move=math.inf, calibration=given)
    err = _stderr_console()
    err.print(kinematics_line(report.robot, model, calibration, model_note), markup=False)
    checks = report.poses
    model_json = {"kinematics": kinematics_value(model), "kinematics_note": model_note}
    title_model = report.robot.name if model is None or model.is_nominal else f"{report.robot.name}, calibrated"
    skipped = [p for p in checks if not p.reachable]
    for p in skipped:
        err.print(f"Not drawn (out of reach): {report.path}:{p.line}: pose '{p.name}': {p.reason}.", markup=False)
    if solutions_of is not None:
        from ur3dq import kinematics, runner
        from ur3dq.errors import UnreachableError

        pose = pf[solutions_of]
        checked = next(p for p in checks if p.name == solutions_of)
        if not checked.reachable:
            raise UnreachableError(f"{report.path}:{pose.line}: pose '{pose.name}' is out of reach: {checked.reason}; "
                                   f"there is no solution to draw.", pose_name=pose.name, reason=checked.reason)
        reference = pose.joints if pose.joints is not None else runner.HOME
        if model is None:
            result = kinematics.solve(pose.pose, robot=report.robot, reference=reference, tcp=report.tcp)
        else:
            from ur3dq.calibrated import solve_calibrated

            result = solve_calibrated(pose.pose, model, reference=reference,
                                      tcp=report.tcp if np.any(report.tcp) else None)
        sols = np.asarray(result.solutions, dtype=float).reshape(-1, 6)
        chosen = int(np.argmin(np.max(np.abs(kinematics.wrap_angle(sols - checked.joints)), axis=1)))
        confs = [kinematics.configuration(q, report.robot) for q in sols]
        labels = [_solution_label(q, c, i == chosen) for i, (q, c) in enumerate(zip(sols, confs))]
        picture = plot.draw_solutions(
            sols, labels, output, robot=report.robot, tcp=report.tcp, size=picture_size, elev=elev, azim=azim,
            title=f"{pose.name}: {len(sols)} inverse-kinematics solutions ({title_model})", highlight=chosen)
        data = {"file": report.path, "output": picture.path, "width": picture.width, "height": picture.height,
                "kind": "solutions", "pose": pose.name,
                "solutions": [dict(_arm_json(arm, "label", model, report.tcp), configuration=c, chosen=i == chosen)
                              for i, (arm, c) in enumerate(zip(picture.arms, confs))],
                "skipped": [], **model_json}
        message = f"Wrote {picture.path}: {len(sols)} solutions of pose '{pose.name}'."
    else:
        drawn = [p for p in checks if p.reachable]
        if not drawn:
            from ur3dq.errors import UnreachableError

            raise UnreachableError(f"{report.path}: no pose is reachable; there is nothing to draw.")
        paths = plot.planned_paths(drawn, robot=report.robot, tcp=report.tcp)
        picture = plot.draw_poses(
            [p.joints for p in drawn], [p.name for p in drawn], output, robot=report.robot, tcp=report.tcp,
            size=picture_size, elev=elev, azim=azim, title=f"{report.path} ({title_model}, {len(drawn)} poses)",
            paths=paths)
        if drawn[0].move != "j":
            err.print(f"Not drawn: the {'straight' if drawn[0].move == 'l' else 'screw'} move into the first pose "
                      f"'{drawn[0].name}' starts wherever the arm is.", markup=False)
        for p in report.refused_paths:
            err.print(f"Path refused (drawn red and dashed, ✕ where the check stopped): {report.path}:{p.line}: "
                      f"pose '{p.name}': {p.segment.problem}", markup=False)
        data = {"file": report.path, "output": picture.path, "width": picture.width, "height": picture.height,
                "kind": "poses",
                "poses": [dict(_arm_json(arm, "name", model, report.tcp), move=p.move, path_refused=p.path_refused,
                               path_problem=p.segment.problem if p.path_refused else None)
                          for arm, p in zip(picture.arms, drawn)],
                "skipped": [p.name for p in skipped], **model_json}
        message = f"Wrote {picture.path}: {len(drawn)} poses" + (f", {len(skipped)} left out" if skipped else "")
        refused = len(report.refused_paths)
        message += f", {refused} refused path{'s' if refused > 1 else ''}." if refused else "."
    if as_json:
        _emit_json(data)
    err.print(message, markup=False)
    if skipped:
        from ur3dq.errors import EXIT_UNREACHABLE

        return report.exit_code or EXIT_UNREACHABLE     # a pose out of reach in the calibrated model only: 3 too
    return 0
