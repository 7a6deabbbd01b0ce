"""Commands that talk to a robot: ``record`` and ``run`` (``status`` is in ``status.py``).

Thin: options are parsed here and the work is done by ``ur3dq.runner``,
``ur3dq.recorder`` and ``ur3dq.session``; results are rendered with rich on
stderr (people) or as JSON on stdout (``--json``).  Units shown to people
are the pendant's (joints in degrees, positions in mm); JSON carries SI
units (rad, m) with the unit in every key.
"""

from __future__ import annotations

import json
import math
import os
import sys

import click

from ur3dq.cli import COMMANDS
from ur3dq.cli.options import TCP_HELP, exit_epilog, planning_options
from ur3dq.cli.tables import WIDE_HELP
from ur3dq.errors import (ConnectionFailure, Interrupted, NotConfirmed, RobotNotReady, UR3DQError, UsageError,
                          in_context)
from ur3dq.units import check_magnitude


def _console():
    from rich.console import Console

    from ur3dq.cli.tables import console_width

    # a terminal (or COLUMNS) sets its own width; logs and pipes get room for the plan table
    return Console(stderr=True, highlight=False, width=console_width(sys.stderr, 120))


def _escape(text):
    """``text`` (a file or pose name, a host, a message quoting one) safe to print as rich markup."""
    from rich.markup import escape

    return escape(str(text))


def _has_terminal() -> bool:
    """Whether a person can answer a confirmation prompt on stdin."""
    return sys.stdin.isatty()


def _emit_json(data):
    click.echo(json.dumps(data, indent=2))


def _deg(values):
    return " ".join(f"{math.degrees(float(v)):8.2f}" for v in values)


def _parse_tcp(text):
    """``--tcp "x y z rx ry rz"`` (m, rad; spaces or commas) → list of 6 floats, or None."""
    if text is None:
        return None
    parts = text.replace(",", " ").split()
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise UsageError(f"--tcp {text!r}: expected six numbers x y z [m] rx ry rz [rad].") from None
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise UsageError(f"--tcp {text!r}: expected six finite numbers x y z [m] rx ry rz [rad], got {len(values)}.")
    check_magnitude("tcp_length", values, f"--tcp {text!r}")
    check_magnitude("angle", values[3:], f"the rotation of --tcp {text!r}", hint="give rx ry rz in radians")
    return values


def _explicit_robot(ctx):
    """The --robot model only when the user gave it (else the file decides)."""
    from ur3dq.cli import explicit_robot

    return explicit_robot(ctx)


def _session(ctx):
    """The global options (given before or after the command name)."""
    from ur3dq.cli import Session

    return ctx.ensure_object(Session)


# --------------------------------------------------------------------------
# run


def _plan_table(plan, blended=None):
    """The plan as a FitTable: every move, or for more than 200 the first and last 10 (--json has all)."""
    from rich.markup import escape

    from ur3dq.cli.offline import SUMMARY_ROWS, shown_rows
    from ur3dq.cli.tables import FitTable, add_pose_vector_column, pose_vector_cell

    if blended is None:
        title = (f"Plan: {escape(plan.path)} ({len(plan.steps)} moves, about {plan.total_duration:.1f} s "
                 f"at {plan.speed:g} rad/s, {plan.acc:g} rad/s²)")
    else:
        radius = f"R = {blended.radius:g} m" if blended.radius > 0 else "radii from the file"
        title = (f"Plan: {escape(plan.path)} ({len(plan.steps)} moves, blended, {radius}, "
                 f"at most {blended.duration:.1f} s at {plan.speed:g} rad/s, {plan.acc:g} rad/s²)")
    rows = shown_rows(len(plan.steps))
    caption = None
    if len(rows) < len(plan.steps):
        singular = sum(1 for step in plan.steps if step.singular)
        caption = (f"the first and the last {SUMMARY_ROWS} of {len(plan.steps)} moves"
                   + (f"; {singular} at a wrist singularity" if singular else "")
                   + f"; largest move {math.degrees(max(step.largest_move for step in plan.steps)):.1f}°"
                   + "; --json lists every move")
    table = FitTable(title=title, caption=caption)
    from ur3dq.runner import JOINT_NAMES

    # drop: 0 always shown; the highest rank is left out first when the terminal is narrow
    table.add_column("#", justify="right")
    table.add_column("pose")
    table.add_column("line", justify="right", drop=5)
    table.add_column("joints [deg]", drop=2, wrap=2)
    table.add_column("largest move", wrap=True)
    table.add_column("est. [s]", justify="right", drop=3, wrap=True)
    table.add_column("shoulder/elbow/wrist", drop=4, wrap=True)
    table.add_column("singular", drop=1)
    kinds = any(step.move != "j" or step.speed is not None for step in plan.steps)
    if kinds:
        table.add_column("move", wrap=True)
    if blended is not None:
        table.add_column("blend [mm]", justify="right", wrap=True)
    add_pose_vector_column(table, drop=6)
    for k in rows:
        step = plan.steps[k]
        if caption and k == len(plan.steps) - SUMMARY_ROWS:
            table.add_row("…", f"{len(plan.steps) - 2 * SUMMARY_ROWS} more",
                          *[""] * (7 + (blended is not None) + kinds))
        conf = step.configuration
        conf_text = "/".join(conf[k].replace("not flipped", "normal") for k in ("shoulder", "elbow", "wrist") if k in conf)
        table.add_row(
            str(step.index + 1) + ("" if plan.loop == 1 else f"/{step.pass_number}"),
            escape(step.name), str(step.line), " ".join(f"{math.degrees(float(v)):.1f}" for v in step.target),
            f"{math.degrees(step.largest_move):.1f}° {JOINT_NAMES[step.leading_joint]}",
            f"{step.duration:.2f}", conf_text, "[yellow]wrist[/]" if step.singular else "",
            *((move_text(step, plan.speed, plan.acc),) if kinds else ()),
            *(() if blended is None else (_blend_cell(blended, k),)),
            pose_vector_cell(step.pose_vector()),
        )
        for action in step.actions:             # the actions between this move and the next
            table.add_row("!", escape(action.describe()), str(action.line),
                          *[""] * (5 + (blended is not None) + kinds))
    return table


def move_text(step, speed, acc):
    """How a step moves, for people: "movej 0.5 rad/s", "line 50.0 mm at 0.05 m/s", "screw 120.0 mm 90° …"."""
    if step.move == "j":
        v = speed if step.speed is None else step.speed
        return f"movej {v:g} rad/s"
    seg = step.segment
    kind = "line" if step.move == "l" else "screw"
    if seg is None:
        return f"{kind} from where the arm is"
    turn = f" {math.degrees(seg.angle):.0f}°" if seg.angle > 1e-9 else ""
    return f"{kind} {1000 * seg.length:.1f} mm{turn} at {step.speed:g} m/s"


def _blend_cell(blended, k):
    r = float(blended.radii[k])
    if k == len(blended.radii) - 1:
        return "0 (end)"
    text = f"{1000 * r:.1f}"
    wanted = blended.radius if blended.requested is None else float(blended.requested[k])
    return f"[yellow]{text}[/]" if r < wanted else text


def _result_table(results):
    from rich.markup import escape

    from ur3dq.cli.tables import FitTable

    table = FitTable(title="Result")
    table.add_column("#", justify="right")
    table.add_column("pose")
    table.add_column("reached")
    table.add_column("position error [mm]", justify="right", wrap=True)
    table.add_column("joint error [deg]", justify="right", drop=2, wrap=True)
    table.add_column("time [s]", justify="right", drop=1, wrap=True)
    paths = any(r.path_deviation is not None for r in results)
    if paths:
        table.add_column("off path [mm]", justify="right", wrap=True)
    acts = any(r.step.actions for r in results)
    if acts:
        table.add_column("then", wrap=True)
    for r in results:
        table.add_row(str(r.step.index + 1), escape(r.step.name), "[green]yes[/]" if r.reached else "[red]no[/]",
                      f"{r.position_error_mm:.4f}", f"{math.degrees(r.joint_error):.4f}", f"{r.elapsed:.2f}",
                      *(("" if r.path_deviation is None else f"{r.path_deviation_mm:.4f}",) if paths else ()),
                      *((escape("; ".join(a.describe() for a in r.step.actions)),) if acts else ()))
    return table


def _progress_reporter(console, plan):
    """A rich progress display and the on_progress callback that feeds it."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    progress = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
                        TimeElapsedColumn(), console=console, transient=False)
    overall = progress.add_task(f"path ({len(plan.steps)} moves)", total=len(plan.steps))
    move = progress.add_task("waiting", total=1.0)

    def on_progress(event):
        if event.kind == "start":
            progress.reset(move, total=1.0, description=f"→ {_escape(event.step.name)}")
        elif event.kind == "moving":
            progress.update(move, completed=event.fraction)
        elif event.kind == "arrived":
            progress.update(move, completed=1.0, description=f"✓ {_escape(event.step.name)}")
            progress.advance(overall)
        elif event.kind == "action":
            progress.update(move, description=f"! {_escape(event.action.describe())} at {_escape(event.step.name)}")

    return progress, on_progress


def _blend_progress_reporter(console, plan):
    """One bar for the whole blended path (the poses are passed, not stopped at)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    progress = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
                        TimeElapsedColumn(), console=console, transient=False)
    path = progress.add_task(f"blended path ({len(plan.steps)} moves)", total=1.0)

    def on_progress(event):
        if event.kind == "moving":
            progress.update(path, completed=event.fraction, description=f"→ {_escape(event.step.name)} (blended)")
        elif event.kind == "arrived":
            progress.update(path, completed=1.0,
                            description=f"✓ {_escape(event.step.name)} (end of the blended path)")

    return progress, on_progress


@click.command(short_help=COMMANDS["run"][1], epilog=exit_epilog())
@click.argument("file", type=click.Path(dir_okay=False))
@planning_options
@click.option("--yes", "-y", is_flag=True, help="Do not ask for confirmation (required without a terminal).")
@click.option("--dry-run", is_flag=True, help="Solve and show the plan; move nothing (no --yes needed).")
@click.option("--loop", type=click.IntRange(min=1), default=1, show_default=True, metavar="N",
              help="Run the selected poses N times.")
@click.option("--max-joint-move", type=float, default=None, metavar="RAD",
              help="Refuse a move that turns any joint by more than this (rad) [default: π = 180°].")
@click.option("--blend", type=float, default=None, metavar="M",
              help="Send the whole path as one URScript program with blend radius M metres (0 to 2): the arm "
                   "passes near the poses without stopping; each radius is reduced to half the distance to the "
                   "neighbouring poses, the last pose is reached exactly and verified.  0: pose by pose.")
@click.option("--allow-simulation", is_flag=True,
              help="Run even when the controller is in simulation mode (the real arm does not move); "
                   "without it a terminal asks, and --yes alone refuses.")
@click.option("--json", "as_json", is_flag=True, help="Print the plan and results as JSON on stdout.")
@click.option("--wide", is_flag=True, help=WIDE_HELP)
@click.pass_context
def run(ctx, file, speed, acc, yes, dry_run, start_at, loop, max_joint_move, tcp, tcp_speed, tcp_acc, blend,
        allow_simulation, as_json, wide):
    """Play a pose file back on the robot.

    Reads and validates the whole FILE, solves inverse kinematics for every
    pose and chooses one solution per pose (nearest the joints recorded
    with it, else the previous pose's) before anything moves, shows the
    plan, asks for confirmation, then moves pose by pose with movej and
    verifies each arrival.  Ctrl-C sends stopj and exits 130.

    With --blend M the poses are instead sent as one program of blended
    movej (the arm does not stop at them; only the last pose's arrival is
    verified); --dry-run then also prints that program.

    A version 2 file may ask for a straight TCP line (move=l) or a screw
    motion (move=s) into a pose, and give a pose its own speed (v=),
    acceleration (a=) and blend radius (r=).  Each such path is sampled
    densely and checked whole (one IK branch, joint speeds within the
    model's limits) before anything moves; a path that cannot be followed
    is exit 3 with the largest feasible speed where speed is the reason.

    With --sim the simulated arm starts at the first pose's recorded joints
    (or at the home position when the pose has none).
    """
    from ur3dq import blend as blending
    from ur3dq import posefile, runner
    from ur3dq.session import connect_from_session

    session = _session(ctx)
    console = _console()
    speed = runner.DEFAULT_SPEED if speed is None else speed
    acc = runner.DEFAULT_ACC if acc is None else acc
    max_joint_move = runner.DEFAULT_MAX_JOINT_MOVE if max_joint_move is None else \
        float(check_magnitude("angle", [max_joint_move], "--max-joint-move",
                              hint=f"did you mean degrees? {max_joint_move:g}° is "
                                   f"--max-joint-move {math.radians(max_joint_move):.4f}")[0])
    tcp_values = _parse_tcp(tcp)
    radius = None if blend is None else (blending.check_blend(blend) or None)   # exit 2 first; 0: no blend
    pf = posefile.read(file)                      # exit 2 with every problem, before any connection
    robot = _explicit_robot(ctx)
    options = dict(robot=robot, speed=speed, acc=acc, tcp=tcp_values, max_joint_move=max_joint_move,
                   start_at=start_at, loop=loop, tcp_speed=tcp_speed, tcp_acc=tcp_acc)
    # Option and IK problems surface before connecting (offline plan from home; the
    # first move is re-planned from the robot's real joints below).
    offline = runner.plan(pf, reference=None, **{**options, "max_joint_move": math.inf})
    if not dry_run and not yes and not _has_terminal():
        raise UsageError("There is no terminal to confirm the motion on; pass --yes to run without asking.")
    if tcp_values is not None and list(pf.tcp) != tcp_values:
        console.print(f"[yellow]Note:[/] the poses are treated as TCP poses of --tcp {_escape(tcp)}, "
                      f"not of the file's tcp header.")

    if dry_run and not (session.sim or session.host):
        the_plan = runner.plan(pf, reference=None, **options)
        _show_plan(console, the_plan, as_json, note="planned offline from the home position (no robot connected)",
                   blended=_blended(the_plan, radius, None), show_program=True, wide=wide)
        return 0

    first = offline.first_pass[0]
    first_pose = pf.poses[pf.index(first.name)]
    sim_joints = first_pose.joints if first_pose.joints is not None else None
    del offline, first                  # only its checks were needed: do not hold two plans of a large file
    with _before_motion(dry_run), \
            connect_from_session(session, robot=pf.robot.name, joints=sim_joints, source=str(file)) as link:
        current = link.joints()
        the_plan = runner.plan(pf, reference=current, calibration=link.calibration(), **options)
        blended = _blended(the_plan, radius, link)
        controller = link.status()
        ask_simulation = False
        if not dry_run:
            # pre-flight: a robot that may not move is refused now, before the plan and the prompt
            if not controller.real_robot_enabled:
                if not allow_simulation and (yes or not _has_terminal()):
                    _confirm_simulation(link, allow_simulation, yes)          # raises the refusal (exit 4)
                ask_simulation = not allow_simulation
                link.allow_simulation = True                                  # asked below, with the plan
            controller = link.check_ready()
        summary = runner.describe_controller(link, controller, simulated=session.sim)
        console.print(summary.header(), markup=False, highlight=False)
        _show_plan(console, the_plan, as_json and dry_run, blended=blended, show_program=dry_run, wide=wide)
        estimate = the_plan.total_duration if blended is None else blended.duration
        for note in _controller_notes(controller, estimate):
            console.print(f"[yellow]Note:[/] {_escape(note)}")
        if dry_run:
            console.print("Dry run: nothing was sent to the robot.")
            return 0
        if ask_simulation:
            _confirm_simulation(link, False, False)
        if not yes:
            arm = f"{summary.arm} ({summary.brief()})"
            question = (f"Move {arm} through {len(the_plan.steps)} poses at {speed:g} rad/s?" if blended is None
                        else f"Move {arm} along {len(the_plan.steps)} poses as one blended path "
                             f"({'R = %g m' % blended.radius if blended.radius > 0 else 'radii from the file'}) "
                             f"at {speed:g} rad/s?")
            if not click.confirm(question, default=False, err=True):
                raise NotConfirmed("Not confirmed; nothing moved.")
        _before_motion.started = True   # from here on the runner names the last pose reached
        try:
            if blended is None:
                progress, on_progress = _progress_reporter(console, the_plan)
                with progress:     # (a plan with actions may still blend between its stop points)
                    results = runner.execute(the_plan, link, on_progress=on_progress, blend=radius)
            else:
                progress, on_progress = _blend_progress_reporter(console, the_plan)
                with progress:
                    results = blending.execute_blended(the_plan, link, blended.radius, on_progress=on_progress)
        except (UR3DQError, KeyboardInterrupt) as exc:
            if as_json:
                _emit_run_json(the_plan, getattr(exc, "results", []), blended, exc)
            if any(step.actions for step in the_plan.steps) and "outputs are left" not in str(exc):
                console.print("[yellow]Note:[/] the digital outputs are left as they are "
                              "(a gripper keeps its part).")
            raise
        outputs = link.status()
    for warning in link.warnings:
        console.print(f"[yellow]Note:[/] {_escape(warning)}")
    if as_json:
        _emit_run_json(the_plan, results, blended, outputs=outputs)
    else:
        _result_table(results).print(console, wide=wide)
        worst = max((r.position_error_mm for r in results), default=0.0)
        if blended is None and len(results) == len(the_plan.steps):
            console.print(f"Reached all {len(results)} poses; largest position error {worst:.4f} mm.")
        elif blended is None:
            console.print(f"Reached the {len(results)} stop points of {len(the_plan.steps)} poses (the others "
                          f"blended); largest position error {worst:.4f} mm.")
        else:
            console.print(f"Passed {len(the_plan.steps) - 1} poses blended and reached the last one, "
                          f"'{_escape(results[-1].step.name)}'; position error {worst:.4f} mm.")
        if any(step.actions for step in the_plan.steps):
            from ur3dq.link.status import io_lists, io_text

            console.print(f"Digital outputs after the run: {io_text(io_lists(outputs.digital_outputs))}.")
    return 0


def _emit_run_json(the_plan, results, blended, error=None, outputs=None):
    """``run --json``: the plan, the results so far, the outputs after a plan with actions, and the error."""
    data = {"plan": the_plan.to_dict(), "results": [r.to_dict() for r in results],
            "reached": len(results), "ok": error is None, "error": None, "digital_outputs": None}
    if outputs is not None:
        from ur3dq.link.status import io_lists

        data["digital_outputs"] = io_lists(outputs.digital_outputs)
    if error is not None:
        from ur3dq.errors import EXIT_INTERRUPTED

        data["error"] = {
            "message": str(error) if str(error) else "Interrupted.",
            "exit_code": getattr(error, "exit_code", EXIT_INTERRUPTED),
            "kind": type(error).__name__,
            "state": getattr(error, "state", None),
            "last_pose": getattr(error, "last_pose", None) or (results[-1].step.name if results else None),
        }
    if blended is not None:
        data["blend"] = blended.to_dict()
    _emit_json(data)


class _BeforeMotion:
    """Connection and readiness errors raised before the runner starts say that nothing moved."""

    started = False

    def __call__(self, dry_run):
        self.dry_run = dry_run
        self.started = False
        return self

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if self.dry_run or self.started or not isinstance(exc, (ConnectionFailure, RobotNotReady)):
            return False
        if "nothing was sent" in str(exc):
            return False
        text = in_context(exc, "before the first move; no pose was reached yet; nothing was sent to the controller")
        new = type(exc)(text, state=exc.state) if isinstance(exc, RobotNotReady) else type(exc)(text)
        new.advice = exc.advice
        raise new from None


_before_motion = _BeforeMotion()


def _controller_notes(status, estimate=None) -> list:
    """What the plan's time estimate (``estimate`` s) does not know about the controller (sentences)."""
    notes = []
    if not status.real_robot_enabled:
        notes.append("the controller is in simulation mode: the arm will not move.")
    if status.reduced:
        notes.append("the controller is in REDUCED mode (a person is in a safety zone): it enforces lower "
                     "speed limits, so the moves take longer than the times above.")
    elif status.effective_speed <= 0.0:
        notes.append(f"the controller runs at 0 % speed (speed slider {100 * status.speed_fraction:.0f} %): the "
                     f"arm will not move until the slider is raised.")
    elif status.effective_speed < 0.995:
        scaled = ("" if estimate is None else
                  f": about {estimate / status.effective_speed:.1f} s instead of the {estimate:.1f} s planned")
        notes.append(f"the controller runs at {100 * status.effective_speed:.0f} % speed (speed slider "
                     f"{100 * status.speed_fraction:.0f} %), so the moves take longer than the times above{scaled}.")
    return notes


def _confirm_simulation(link, allow_simulation, yes):
    """Simulation mode needs its own, explicit yes (--allow-simulation, or a second question)."""
    if not allow_simulation:
        if yes or not _has_terminal():
            raise RobotNotReady(
                f"The controller at {link.host} is in simulation mode, so the real arm would not move; switch "
                f"to the real robot on the pendant, or add --allow-simulation to run the simulation.",
                state="SIMULATION")
        if not click.confirm("The controller is in SIMULATION mode: the real arm will not move. "
                             "Run the simulation anyway?", default=False, err=True):
            raise NotConfirmed("Not confirmed; nothing moved.")
    link.allow_simulation = True


def _blended(the_plan, radius, link):
    """The blended program of the plan (None without --blend or for a single move).

    Built for the robot's active TCP offset too when connected, exactly as
    ``execute_blended`` builds it from the same joints.
    """
    from ur3dq import blend as blending

    if len(the_plan.steps) <= 1 or not any(blending.requested_radii(the_plan, radius or 0.0)[:-1] > 0):
        return None
    if any(step.actions for step in the_plan.steps[:-1]):
        return None             # stop points with actions: run in parts (runner.execute), not as one program

    tcps = []
    start = None
    if link is not None:
        status = link.status()
        start = status.joints
        if status.tcp_offset is not None:
            tcps.append(status.tcp_offset)
    return blending.prepare(the_plan, radius or 0.0, start=start, tcps=tcps)


def plan_model_line(the_plan) -> str:
    """The model the plan's targets were solved in (``Kinematics: …``), and the plan's note."""
    from ur3dq.cli.offline import kinematics_line

    return kinematics_line(the_plan.robot, the_plan.model, "this arm's KinematicsInfo", the_plan.model_note)


def _show_plan(console, the_plan, as_json, note=None, blended=None, show_program=False, wide=False):
    """The plan for people (a table, summarised above 200 moves) or as JSON (every move, always)."""
    if as_json:
        from ur3dq.cli.offline import echo_pieces, iter_json_with_records

        data = {"plan": the_plan._summary_dict(), "dry_run": True}
        if blended is not None:
            data["blend"] = blended.to_dict()
        # json.dumps(indent=2) of the plan's to_dict(), the steps written without a dict each
        data["plan"]["steps"] = None
        echo_pieces(iter_json_with_records(data, ["plan", "steps"], the_plan.steps, lambda step: step._json_pairs()))
    else:
        _plan_table(the_plan, blended).print(console, wide=wide)
        console.print(plan_model_line(the_plan), markup=False, highlight=False)
        if blended is not None:
            if blended.clamped:
                from rich.markup import escape

                shown = escape(", ".join(blended.clamped[:8]) + (", …" if len(blended.clamped) > 8 else ""))
                console.print(f"[yellow]Note:[/] the blend radius is reduced at {shown} (half the distance to a "
                              f"neighbouring pose), so that no two blends overlap.")
            console.print("Only the last pose is reached exactly and verified; the others are passed near.")
    if blended is not None and show_program and not as_json:
        console.print("The URScript program that would be sent:", markup=False)
        console.print(blended.program.rstrip("\n"), markup=False, highlight=False, soft_wrap=True)
    if note:
        console.print(note, markup=False)


# --------------------------------------------------------------------------
# record


@click.command(short_help=COMMANDS["record"][1], epilog=exit_epilog())
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--count", type=click.IntRange(min=1), metavar="N",
              help="Record N poses without prompting: the first when the robot is still, each next one after "
                   "the robot has moved and come to rest again.")
@click.option("--name", metavar="NAME",
              help="Name of the pose (with --count N > 1: NAME1, NAME2, …); default p1, p2, … continuing the file.")
@click.option("--tcp", metavar='"X Y Z RX RY RZ"', help=TCP_HELP + " Default: zero (flange), or the file's.")
@click.option("--wait", "wait_s", type=click.FloatRange(min=0.1), default=600.0, show_default=True, metavar="S",
              help="With --count: give up (exit 4) when the robot does not come to rest at a new pose within S "
                   "seconds.")
@click.option("--json", "as_json", is_flag=True, help="Print the recorded poses as JSON on stdout.")
@click.option("--wide", is_flag=True, help="Show every row of the live view (the dual quaternion too), wrapped to "
                                           "the terminal.")
@click.pass_context
def record(ctx, file, count, name, tcp, wait_s, as_json, wide):
    """Record poses from the robot into a pose FILE (created if missing).

    Interactive (a terminal, no --count): a live view shows the joints
    (deg), the TCP position (mm), rotation vector and dual quaternion;
    press Enter to record a pose (you are asked for a name, default p1,
    p2, …), type q and Enter to finish.  A pose is refused while the robot
    moves or its data is stale.  Each pose is appended and flushed to disk
    at once, with the joints the robot had (the IK reference on replay).
    """
    from rich.markup import escape

    from ur3dq import recorder
    from ur3dq.session import connect_from_session

    session = _session(ctx)
    if session.sim and count is not None and count >= 2:
        raise UsageError(f"The simulated arm of --sim does not move by itself, so record --count {count} would wait "
                         "for motion that cannot come: start 'ur3dq sim --move-to J1,..,J6@SECONDS' (repeatable) "
                         "in another terminal and record from it with 'ur3dq --host ADDRESS record' (sim prints "
                         "the address).")
    console = _console()
    tcp_values = _parse_tcp(tcp)
    robot = _explicit_robot(ctx)
    target = recorder.prepare(file, robot=robot, tcp=tcp_values)   # validates an existing file
    interactive = count is None
    if interactive and not _stdin_selectable():
        raise UsageError("record without --count reads Enter/q from a terminal or pipe; use --count N to record "
                         "without prompting.")
    written = []
    # The model: --robot, else an existing file's, else what the controller says it is.
    required = robot or (target.robot.name if os.path.exists(file) else None)
    source = "--robot" if robot else (str(file) if required else None)
    with connect_from_session(session, robot=required, source=source) as link:
        if required is None:
            target = recorder.prepare(file, robot=link.robot.name, tcp=tcp_values)
            said = link.identity()
            why = f" ({said.evidence})" if said.model else " (the controller did not say; give --robot)"
            console.print(f"Recording {link.robot.name} poses: the arm at {link.host} is a {link.robot.name}{why}.",
                          markup=False)
        recorder.use_calibration(target, link.calibration())
        if target.calibration is not None:
            console.print(f"The poses are in the arm's calibrated model (KinematicsInfo checksums "
                          f"{'-'.join(f'{c:08x}' for c in target.calibration.checksums)}).", markup=False)
        try:
            if interactive:
                _record_interactive(console, link, target, name, written, wide=wide)
            else:
                names = recorder.names_for(target, count, name)
                for k, pose_name in enumerate(names):
                    if k == 0:
                        try:
                            link.wait_still(timeout=wait_s)
                        except RobotNotReady:
                            raise recorder.NotStill(f"The robot did not come to rest within {wait_s:g} s; "
                                                    f"nothing was recorded.") from None
                    else:
                        console.print(f"Waiting for the robot to move to pose {k + 1} of {count} and stop …")
                        recorder.wait_for_new_rest(
                            link, written[-1].joints, timeout=wait_s,
                            on_stale=lambda exc: console.print(f"[yellow]Note:[/] {escape(str(exc))} Waiting "
                                                               f"for fresh data …"))
                    rec = recorder.record(link, target, name=pose_name)
                    written.append(rec)
                    _print_recorded(console, rec)
        except KeyboardInterrupt:        # one message (the CLI's own "Interrupted." is not added)
            raise Interrupted(f"Interrupted; {len(written)} pose(s) were written to {file}.") from None
    if as_json:
        _emit_json({"file": str(file), "poses": [r.to_dict() for r in written]})
    else:
        console.print(f"Wrote {len(written)} pose(s) to {file}.", markup=False)
    return 0


def _stdin_selectable():
    try:
        import select

        select.select([sys.stdin.fileno()], [], [], 0)
        return True
    except (ValueError, OSError, TypeError, ImportError, AttributeError):
        return False


def _print_recorded(console, rec):
    p = rec.pose.translation
    console.print(f"Recorded [bold]{_escape(rec.name)}[/] (line {rec.line}): position "
                  f"{1000 * p[0]:.2f} {1000 * p[1]:.2f} {1000 * p[2]:.2f} mm, joints "
                  f"{' '.join(f'{math.degrees(float(v)):.2f}' for v in rec.joints)} deg")


def _live_table(snapshot, recorded_count, message, width=80, wide=False):
    """The live view for a console ``width`` columns wide: the rotation vector and the dual quaternion rows are
    left out when they do not fit on a line (with a note), unless ``wide``; values wrap at spaces."""
    from ur3dq.cli.tables import FitTable

    table = FitTable(title="ur3dq record — Enter: record a pose, q Enter: finish", show_header=False)
    table.add_column("what", wrap=True)
    table.add_column("value", wrap=True)
    if snapshot is None:
        table.add_row("robot", "[red]no data[/]")
    else:
        pose = snapshot.pose
        p = pose.translation
        state = "[yellow]moving[/]" if snapshot.moving else "[green]still[/]"
        if snapshot.stale:
            state = "[red]stale data[/]"
        table.add_row("state", f"{snapshot.mode} / {snapshot.safety}, {state}")
        # 7 wide (-360.00 at most): six joints fit one line at 80 columns
        table.add_row("joints \\[deg]", " ".join(f"{math.degrees(float(v)):7.2f}" for v in snapshot.joints))
        table.add_row("position \\[mm]", " ".join(f"{1000 * v:9.2f}" for v in p))
        table.add_row("rotation vector \\[rad]", " ".join(f"{v:8.4f}" for v in pose.rotation_vector()),
                      drop=0 if wide else 1)
        table.add_row("dual quaternion", repr(pose), drop=0 if wide else 2)
    table.add_row("recorded", str(recorded_count))
    if message:
        table.add_row("", message)
    return table.render(width)


class _Lines:
    """Lines from stdin without blocking the live view (POSIX ``select`` on the file descriptor).

    Reads the descriptor directly (never through ``sys.stdin``'s buffer, which
    would hide buffered lines from ``select``); the name prompt uses it too.
    """

    def __init__(self, stream):
        self.fd = stream.fileno()
        self.buffer = b""
        self.eof = False

    def poll(self, timeout):
        """A complete line (without its newline) if one is available within ``timeout`` s, else None."""
        import select

        while b"\n" not in self.buffer and not self.eof:
            ready, _, _ = select.select([self.fd], [], [], timeout)
            if not ready:
                return None
            chunk = os.read(self.fd, 4096)
            if not chunk:
                self.eof = True
            self.buffer += chunk
            timeout = 0
        if b"\n" in self.buffer:
            line, self.buffer = self.buffer.split(b"\n", 1)
            return line.decode("utf-8", "replace")
        if self.eof:
            line, self.buffer = self.buffer, b""
            return line.decode("utf-8", "replace") if line else None
        return None

    def readline(self):
        """The next line (blocking); None at the end of input."""
        while True:
            line = self.poll(0.5)
            if line is not None or self.eof:
                return line


#: what ends an interactive recording session, typed at the live view or at the name prompt
FINISH = ("q", "quit", "exit")


class _KeysNotEchoed:
    """While the live view is drawn, the terminal does not echo what the operator types.

    The live view redraws itself in place, counting its own lines; an echoed
    ``q`` and Enter add lines it does not know of (two when its last line
    fills the width: the ``q`` wraps), so a line of it stayed on screen.
    Line input still works (canonical mode is kept); only ECHO and ECHONL
    are off, and the previous settings come back on leaving, also on Ctrl-C.
    Does nothing when stdin is not a terminal.
    """

    def __init__(self, stream):
        self.stream = stream
        self.saved = None

    def __enter__(self):
        try:
            import termios
        except ImportError:                 # not POSIX: echo stays as it is
            return self
        try:
            fd = self.stream.fileno()
            if not os.isatty(fd):
                return self
            saved = termios.tcgetattr(fd)
            quiet = list(saved)
            quiet[3] &= ~(termios.ECHO | termios.ECHONL)   # lflag
            termios.tcsetattr(fd, termios.TCSANOW, quiet)
            self.saved = (fd, saved)
        except (OSError, ValueError, AttributeError, termios.error):
            self.saved = None
        return self

    def __exit__(self, *exc):
        if self.saved is not None:
            import termios

            fd, saved = self.saved
            try:
                termios.tcsetattr(fd, termios.TCSANOW, saved)
            except (OSError, termios.error):
                pass
            self.saved = None
        return False


def _record_interactive(console, link, target, default_name, written, wide=False):
    """The live view and Enter/name/q loop; appends each :class:`Recorded` to ``written``.

    Ends on q (at the live view or the name prompt) or the end of input; a
    pose refused (moving, stale data, a bad name) is reported and the
    session goes on; a lost connection ends it (``ConnectionFailure``).
    """
    from rich.live import Live
    from rich.markup import escape

    from ur3dq import recorder

    message = ""
    first_name = default_name
    watcher = recorder.Watcher(link, target)
    lines = _Lines(sys.stdin)
    while True:
        line = None
        with _KeysNotEchoed(sys.stdin), Live(console=console, refresh_per_second=10, transient=True) as live:
            while line is None:
                snapshot = watcher.snapshot()
                gone = recorder.lost(link)          # stale data is shown and waited through; a lost link ends
                if gone is not None:
                    raise gone
                live.update(_live_table(snapshot, len(written), message, console.width, wide))
                line = lines.poll(0.1)
                if line is None and lines.eof:
                    line = "q"                     # end of input finishes
        if line.strip().lower() in FINISH:
            return written
        suggestion = first_name or recorder.names_for(target, 1, None)[0]
        console.print(f"Name [{suggestion}] (q: finish): ", end="", markup=False)
        answer = lines.readline()
        if (answer or "").strip().lower() in FINISH:
            return written
        pose_name = (answer or "").strip() or suggestion
        try:
            rec = recorder.record(link, target, name=pose_name)
        except (UsageError, recorder.NotStill) as exc:   # moving, duplicate or bad name: say so, keep going
            message = f"[red]Not recorded:[/] {escape(str(exc))}"
            console.print(message)
            continue
        except ConnectionFailure as exc:                 # stale data: wait for fresh data; lost: the end
            gone = recorder.lost(link)
            if gone is not None:
                raise gone from None
            message = f"[red]Not recorded:[/] {escape(str(exc))} Waiting for fresh data …"
            console.print(message)
            continue
        first_name = None
        written.append(rec)
        _print_recorded(console, rec)
        message = f"recorded {escape(rec.name)}"
