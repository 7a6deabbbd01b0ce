"""``ur3dq sim``: run the mock UR controller in the foreground.

Prints every connection, received program, dashboard command, robot
message and mode change (rich), until Ctrl-C (or ``--duration``), then
stops cleanly (exit code 0).  Point urx, ur3dq (``--host``) or a plain
``nc ADDRESS 29999`` at the address it prints.
"""

from __future__ import annotations

import re
import sys
import time

import click

from ur3dq.errors import UR3DQError, UsageError

FAULT_HELP = (
    "Fault to inject (repeatable). protective-stop, estop, drop, freeze (stale data), "
    "silent (no data), stall (the arm freezes, the program and the data go on): at once, or "
    "NAME@SECONDS after the next motion starts; "
    "slow, fragment: slow / fragmented writes from the start; off, idle: start powered off / idle.")

_TIMED = ("protective-stop", "estop", "drop", "freeze", "silent", "stall")
_STATIC = ("slow", "fragment", "off", "idle")


def parse_joints(text, what="--joints"):
    """Six joint angles [rad] from ``"0,-1.57,0,-1.57,0,0"`` (commas and/or blanks).

    An angle above 2π is refused (degrees typed by habit).

    >>> parse_joints("0, -1.5 0 -1.5,0 0.25")
    (0.0, -1.5, 0.0, -1.5, 0.0, 0.25)
    >>> parse_joints("0,-90,0,-90,0,0")
    Traceback (most recent call last):
    ...
    ur3dq.errors.UsageError: --joints is -90 rad, more than 2π (6.283) rad: did you mean degrees? give radians, e.g. -90° is -1.5708.
    """
    import math

    from ur3dq.units import check_magnitude

    parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise UsageError(f"{what} needs six numbers in radians, got {text!r}") from None
    if len(values) != 6:
        raise UsageError(f"{what} needs six numbers in radians, got {len(values)} in {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"{what} needs six finite numbers in radians, got {text!r}")
    worst = max(values, key=abs)
    check_magnitude("angle", values, what,
                    hint=f"did you mean degrees? give radians, e.g. {worst:g}° is {math.radians(worst):.4f}")
    return values


def parse_move(text):
    """``(joints, seconds)`` from ``--move-to J1,..,J6@SECONDS`` (radians; seconds after the start).

    >>> parse_move("0,-1.2,0.3,-1.5,0,0@2.5")
    ((0.0, -1.2, 0.3, -1.5, 0.0, 0.0), 2.5)
    """
    joints, at, after = text.rpartition("@")
    if not at:
        raise UsageError(f"--move-to {text!r}: expected J1,..,J6@SECONDS, e.g. 0,-1.2,0,-1.5,0,0@2")
    try:
        seconds = float(after)
    except ValueError:
        raise UsageError(f"--move-to {text!r}: {after!r} is not a number of seconds") from None
    if not seconds >= 0 or seconds == float("inf"):
        raise UsageError(f"--move-to {text!r}: the time must be a finite number of seconds >= 0")
    return parse_joints(joints, what="--move-to"), seconds


_INPUT_FORM = "N=V@SECONDS or tool:N=V@SECONDS, e.g. 2=1@1.5"


def parse_input(text):
    """``(tool, number, value, seconds)`` from ``--input N=V@SECONDS`` or ``tool:N=V@SECONDS``.

    Standard inputs are 0-7, tool inputs 0-1, values 0 or 1, seconds after
    the start (finite, >= 0).

    >>> parse_input("2=1@1.5"), parse_input("tool:1=0@0")
    ((False, 2, True, 1.5), (True, 1, False, 0.0))
    >>> parse_input("8=1@1")
    Traceback (most recent call last):
    ...
    ur3dq.errors.UsageError: --input '8=1@1': standard inputs are 0-7, not '8'.
    """
    m = re.fullmatch(r"\s*(tool:)?\s*([^=@\s]+)\s*=\s*([^=@\s]+)\s*@\s*(\S+)\s*", text, re.IGNORECASE)
    if not m:
        raise UsageError(f"--input {text!r}: expected {_INPUT_FORM}.")
    tool, number, value, after = bool(m.group(1)), m.group(2), m.group(3), m.group(4)
    limit = 1 if tool else 7
    if not re.fullmatch(r"\d", number) or int(number) > limit:
        raise UsageError(f"--input {text!r}: {'tool' if tool else 'standard'} inputs are 0-{limit}, not {number!r}.")
    if value not in ("0", "1"):
        raise UsageError(f"--input {text!r}: the value is 0 or 1, not {value!r}.")
    try:
        seconds = float(after)
    except ValueError:
        raise UsageError(f"--input {text!r}: {after!r} is not a number of seconds.") from None
    if not 0 <= seconds < float("inf"):
        raise UsageError(f"--input {text!r}: the time must be a finite number of seconds >= 0.")
    return tool, int(number), value == "1", seconds


def parse_fault(text):
    """``(name, seconds_or_None)`` from ``NAME`` or ``NAME@SECONDS``.

    >>> parse_fault("protective-stop@0.5"), parse_fault("slow"), parse_fault("stall@1")
    (('protective-stop', 0.5), ('slow', None), ('stall', 1.0))
    """
    name, _, after = text.strip().lower().partition("@")
    if name not in _TIMED + _STATIC:
        raise UsageError(f"unknown fault {text!r}; known: {', '.join(_TIMED + _STATIC)}")
    if not after:
        return name, None
    if name not in _TIMED:
        raise UsageError(f"fault {name!r} takes no @SECONDS")
    try:
        seconds = float(after)
    except ValueError:
        raise UsageError(f"fault {text!r}: {after!r} is not a number of seconds") from None
    if not seconds >= 0:
        raise UsageError(f"fault {text!r}: the delay must be >= 0 seconds")
    return name, seconds


def apply_faults(mock, faults):
    """Apply parsed faults to a started MockController."""
    for name, after in faults:
        if name == "protective-stop":
            mock.protective_stop(after_motion_start=after)
        elif name == "estop":
            mock.emergency_stop(after_motion_start=after)
        elif name == "drop":
            mock.drop_connections(after_motion_start=after)
        elif name == "freeze":
            mock.freeze_stream(after_motion_start=after)
        elif name == "silent":
            mock.freeze_stream(silent=True, after_motion_start=after)
        elif name == "stall":
            mock.stall(after_motion_start=after)
        elif name == "slow":
            mock.slow_writes(0.005)
        elif name == "fragment":
            mock.fragment_writes(16)


def _control_mode(mock) -> str:
    """``"remote control, "`` / ``"local control, "`` for e-Series, nothing for CB3 (no such mode)."""
    if not mock.firmware.eseries:
        return ""
    return "remote control, " if mock.remote_control else "local control (scripts refused), "


def remote_warning(host):
    """The warning printed for a non-loopback ``--listen`` address, or None for loopback."""
    from ur3dq.mock.server import is_loopback

    if is_loopback(host):
        return None
    return (f"Warning: listening on {host}, which is not a loopback address: anyone who can reach it "
            "can connect. This is a simulator, not a server; use it on trusted networks only.")


class EventPrinter:
    """Renders the mock's events as one line each.

    The mock calls it from its I/O thread; it only queues the event there
    (printing to a slow terminal must never delay the 10 Hz streams) and
    :meth:`drain` prints from the main thread.
    """

    MAX_QUEUED = 10000

    def __init__(self, console, max_text=300):
        import collections

        self.console = console
        self.max_text = max_text
        self.t0 = time.monotonic()
        self.queue = collections.deque()
        self.dropped = 0

    def __call__(self, kind, info):
        if len(self.queue) >= self.MAX_QUEUED:
            self.dropped += 1
            return
        self.queue.append((time.monotonic(), kind, info))

    def drain(self):
        """Print every queued event (main thread)."""
        while self.queue:
            self.render(*self.queue.popleft())
        if self.dropped:
            self.console.print(f"({self.dropped} events not shown)")
            self.dropped = 0

    def _short(self, text):
        text = text.replace("\n", "⏎ ")
        return text if len(text) <= self.max_text else text[: self.max_text] + f"… ({len(text)} chars)"

    def render(self, when, kind, info):
        from rich.markup import escape

        t = f"[dim]{when - self.t0:8.3f}[/dim]"
        if kind == "connect":
            line = f"[green]connect[/green]    port {info['port']} from {info['peer']}"
        elif kind == "disconnect":
            how = " (reset)" if info.get("how") == "reset" else ""
            line = f"[yellow]disconnect[/yellow] port {info['port']} from {info['peer']}{how}"
        elif kind == "program":
            line = f"[cyan]program[/cyan]    port {info['port']}: {escape(self._short(info['text']))}"
        elif kind == "dashboard":
            line = (f"[magenta]dashboard[/magenta]  {escape(self._short(info['command']))!r} → "
                    f"{escape(info['reply'])!r}")
        elif kind == "message":
            line = f"[blue]message[/blue]    {info['kind']}: {escape(self._short(info['text']))}"
        elif kind in ("robot_mode", "safety_mode"):
            line = f"[bold]{kind.replace('_', ' ')}[/bold] {info['old']} → {info['new']}"
        elif kind == "program_running":
            line = f"program {'started' if info['running'] else 'ended'}"
        elif kind == "program_refused":
            line = (f"[red]refused[/red]    port {info['port']} ({info['reason']}): "
                    f"{escape(self._short(info['text']))}")
        elif kind == "move_to":
            line = (f"[cyan]move to[/cyan]    {', '.join(f'{x:.4f}' for x in info['joints'])} rad "
                    f"(--move-to …@{info['at']:g})")
        elif kind == "input":
            which = "tool input" if info["tool"] else "input"
            line = (f"[cyan]input[/cyan]      {which} {info['number']} = {int(info['value'])} "
                    f"(--input …@{info['at']:g})")
        elif kind == "digital_input":
            return                       # the --input line above says it (and inputs change no other way here)
        elif kind == "digital_output":
            line = f"[cyan]output[/cyan]     {info['kind']} output {info['number']} = {int(info['value'])}"
        elif kind in ("motion_started", "motion_ended"):
            return                       # motion shows as programs starting and ending
        elif kind == "fault":
            extra = "".join(f" {k}={v}" for k, v in info.items() if k != "fault")
            line = f"[red]fault[/red]      {info['fault']}{extra}"
        else:
            line = f"{kind} " + " ".join(f"{k}={v}" for k, v in info.items())
        self.console.print(f"{t} {line}", highlight=False, soft_wrap=True)


@click.command("sim", short_help="Run the mock UR controller in the foreground.")
@click.option("--listen", default="127.0.0.1", show_default=True, metavar="ADDRESS",
              help="Address to bind ports 30001-30004 and 29999 on (e-Series also the read-only "
                   "30011, 30012, 30013; loopback unless you say otherwise).")
@click.option("--joints", default=None, metavar="J1,..,J6",
              help="Initial joint angles in radians (default 0,-π/2,0,-π/2,0,0).")
@click.option("--move-to", "moves", multiple=True, metavar="J1,..,J6@SECONDS",
              help="At SECONDS after the start, move the arm to these joints (radians) as if jogged from the "
                   "pendant (a movej, a=1.4 rad/s², v=1.05 rad/s; repeatable).  Lets 'ur3dq --host ADDRESS "
                   "record --count N' in another terminal see the arm move and come to rest.")
@click.option("--input", "inputs", multiple=True, metavar="N=V@SECONDS",
              help="At SECONDS after the start, set standard digital input N (0-7) to V (0 or 1), as the cell's "
                   "wiring would (repeatable; tool:N=V@SECONDS for tool input 0-1).  Lets a program or "
                   "'ur3dq run' that waits for an input go on.")
@click.option("--firmware", type=click.Choice(["3.4", "3.15", "5.4", "5.x"]), default=None,
              help="Controller software to emulate: CB3 3.4 or 3.15, e-Series PolyScope 5.4 or 5.x (5.11).  "
                   "Default: 5.x for an e-Series model (--robot UR3e, UR5e, …), else 3.4; urx 0.11.0 only "
                   "understands 3.4.")
@click.option("--local", is_flag=True,
              help="Start in local control (e-Series only): scripts on 30001-30003 are not run and that "
                   "connection is closed, the dashboard refuses power, brake release, load and play, "
                   "'is in remote control' answers false; 30011-30013 stream read-only as always.")
@click.option("--fault", "faults", multiple=True, metavar="FAULT", help=FAULT_HELP)
@click.option("--joint-noise", type=float, default=0.0, metavar="SIGMA",
              help="Gaussian noise (σ, rad) on the reported actual joints, fresh in every message "
                   "(speeds get σ/0.008·0.1 rad/s; the reported TCP pose follows the noisy joints). "
                   "Default 0.")
@click.option("--start-latency", type=float, default=0.0, metavar="SECONDS",
              help="A program received on 30001-30003 starts this many seconds after it arrived. Default 0.")
@click.option("--simulation-mode", is_flag=True,
              help="PolyScope's simulation mode: isRealRobotEnabled false (the simulated arm still moves).")
@click.option("--reduced", is_flag=True,
              help="Safety mode REDUCED from the start: no joint faster than half its maximum speed.")
@click.option("--paused-while-idle", is_flag=True,
              help="The CB3 quirk of python-urx #30: isProgramPaused reported true while nothing runs.")
@click.option("--operator-program", is_flag=True,
              help="Load and play the operator's .urp program at start (movej back and forth in a loop, "
                   "as if started on the pendant); a URScript program received aborts it.")
@click.option("--calibration", "calibration_path", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="Give the arm this factory calibration (a calibration file as `ur3dq status "
                   "--save-calibration` writes it, e.g. poses/example_calibration.json): it reports it as "
                   "KinematicsInfo and its TCP pose is the calibrated one.  Default: the nominal table.")
@click.option("--duration", type=float, default=None, metavar="SECONDS",
              help="Stop after this many seconds (default: run until Ctrl-C).")
@click.pass_context
def sim(ctx, listen, joints, moves, inputs, firmware, local, faults, joint_noise, start_latency, simulation_mode,
        reduced, paused_while_idle, operator_program, calibration_path, duration):
    """Run the mock UR controller in the foreground.

    It speaks the real protocols on the real port numbers (30001 primary,
    30002 secondary, 30003 real-time, 30004 RTDE, 29999 dashboard; e-Series firmware
    also the read-only 30011, 30012, 30013), so urx and
    ``ur3dq --host ADDRESS`` talk to it as to a robot.  Everything it
    receives is printed.  Ctrl-C stops it.

    e-Series firmware (5.4, 5.x) starts in remote control; --local starts
    it in local control, where it refuses scripts and the dashboard's
    power and program commands as a real e-Series does.

    --move-to J1,..,J6@SECONDS moves the arm at that time as if it were
    jogged (repeatable), so that 'ur3dq --host ADDRESS record --count N'
    in another terminal has motion to record.  --input N=V@SECONDS sets
    digital input N at that time (repeatable), e.g. the sensor a pose
    file's '! wait_di' waits for.

    By default it is an ideal robot; --joint-noise, --start-latency,
    --simulation-mode, --reduced, --paused-while-idle, --operator-program
    and --fault stall give it what real cells have.
    """
    from rich.console import Console

    from ur3dq.mock import MockController

    from ur3dq.cli import Session
    from ur3dq.session import default_firmware

    session = ctx.ensure_object(Session)
    if session.host and not session.host_from_env:
        raise UsageError("sim does not connect to a controller, it is one: give the address to listen on with "
                         "--listen ADDRESS, not --host.")
    robot = session.robot
    calibration = None
    if calibration_path is not None:
        from ur3dq.calibration_file import read_calibration

        calibration = read_calibration(calibration_path, robot=robot if session.robot_given else None,
                                       robot_source="--robot")
        robot = calibration.robot.name                # the file names its model; --robot must agree
    q = parse_joints(joints) if joints else None
    timed_moves = sorted((parse_move(m) for m in moves), key=lambda m: m[1])
    timed_inputs = [parse_input(i) for i in inputs]
    if firmware is None:
        firmware = default_firmware(robot)      # e-Series models run PolyScope 5.x
    parsed = [parse_fault(f) for f in faults]
    power = "on"
    for name, _ in parsed:
        if name in ("off", "idle"):
            power = name
    console = Console(highlight=False)
    err = Console(stderr=True, highlight=False)
    warning = remote_warning(listen)
    if warning:
        err.print(f"[bold red]{warning}[/bold red]")
    printer = EventPrinter(console)
    try:
        mock = MockController(host=listen, robot=robot, joints=q, firmware=firmware, power=power,
                              allow_remote=warning is not None, on_event=printer, joint_noise=joint_noise,
                              program_start_latency=start_latency, real_robot=not simulation_mode,
                              paused_while_idle=paused_while_idle, remote_control=not local,
                              calibration=calibration)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    try:
        mock.start()
    except OSError as exc:
        ports = "30001-30004, 30011-30013, 29999" if mock.firmware.eseries else "30001-30004, 29999"
        raise UR3DQError(f"cannot listen on {listen} (ports {ports}): {exc.strerror or exc}.") from None
    try:
        if reduced:
            mock.set_reduced(True)
        apply_faults(mock, parsed)
        if operator_program and not mock.play_operator_program():
            err.print("[yellow]The operator program could not start (the robot is not RUNNING).[/yellow]")
        s = mock.state()
        console.print(
            f"[bold]Mock {mock.robot.name} controller[/bold], firmware {mock.firmware.name}, on {listen} "
            f"(30001 primary, 30002 secondary, 30003 real-time, 30004 RTDE, 29999 dashboard"
            f"{'; 30011-30013 read-only' if mock.firmware.eseries else ''}); "
            f"{_control_mode(mock)}"
            f"{s['robot_mode']}, joints {', '.join(f'{x:.4f}' for x in s['joints'])} rad. "
            "Ctrl-C stops.", highlight=False, soft_wrap=True)
        extras = [f"joint noise σ {joint_noise:g} rad" if joint_noise else "",
                  f"program start latency {start_latency:g} s" if start_latency else "",
                  "simulation mode" if simulation_mode else "", "safety mode REDUCED" if reduced else "",
                  "isProgramPaused while idle" if paused_while_idle else "",
                  f"operator program {s['operator_program']}" if operator_program else ""]
        if any(extras):
            console.print("Not ideal: " + ", ".join(e for e in extras if e) + ".", highlight=False, soft_wrap=True)
        started = time.monotonic()
        deadline = None if duration is None else started + duration
        # (seconds, order, action): moves and inputs in time order, ties in the order given
        pending = sorted([(at, k, ("move", target)) for k, (target, at) in enumerate(timed_moves)]
                         + [(at, len(timed_moves) + k, ("input", (tool, n, v)))
                            for k, (tool, n, v, at) in enumerate(timed_inputs)])
        while deadline is None or time.monotonic() < deadline:
            while pending and time.monotonic() - started >= pending[0][0]:
                at, _, (what, arg) = pending.pop(0)
                if what == "move":
                    printer("move_to", {"joints": arg, "at": at})
                    mock.move_to(arg)
                else:
                    tool, n, v = arg
                    printer("input", {"tool": tool, "number": n, "value": v, "at": at})
                    mock.set_digital_input(n, v, tool=tool)
            printer.drain()
            nap = 0.1 if deadline is None else max(0.0, min(0.1, deadline - time.monotonic()))
            if pending:
                nap = max(0.0, min(nap, started + pending[0][0] - time.monotonic()))
            time.sleep(nap)
    except KeyboardInterrupt:
        pass
    finally:
        mock.stop()
        printer.drain()
        console.print("Mock controller stopped.")
    sys.stdout.flush()
    return 0
