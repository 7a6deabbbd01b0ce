"""Fault, Ctrl-C and SIGKILL trials of issue 6, shared by the tests and the report.

``tests/test_reliability_*.py`` run these with reduced counts (scaled by the
environment variable ``UR3DQ_TRIALS``, default 1); ``benchmarks/
reliability_report.py`` runs them at full counts and prints the figures.

Every trial drives the real command line (``python -m ur3dq``) as a
subprocess against a :class:`~ur3dq.mock.MockController` started in this
process on its own loopback address (``loopback.next_address()``), and
judges the outcome from what the mock received.  Each trial returns an
outcome object whose ``problems`` list is empty when every promise held:

* :func:`run_fault` - one fault scenario of :data:`SCENARIOS` for one
  firmware flavour: exit code of design.md within :data:`FAULT_DEADLINE` s
  of the fault (measured), ``stopj`` received whenever the connection still
  allowed it, nothing moved after the fault, the message names what
  happened and the last pose reached, no dashboard command that clears a
  stop or powers the arm was sent, a ``run --start-at <next>`` before the
  operator recovers a safety stop is refused (exit 4, no motion), and
  after recovery ``run --start-at <next>`` resumes to the end.
* :func:`sigint_trial` - SIGINT at a random moment of ``run`` (or at the
  confirmation prompt on a pseudo-terminal, or several in a row
  mid-move): exit 130, no traceback,
  ``stopj`` after the last motion program whenever motion had started.
* :func:`sigkill_record_trial` - ``record --count N`` killed with SIGKILL at
  a random moment: the file reads back valid, holds every pose the command
  reported as written, each with the joints the arm had, and the lines
  that were there before are unchanged byte for byte.

Times are wall-clock seconds (``time.time()``, the clock of the mock's
event log); joints in rad.
"""

from __future__ import annotations

import math
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from e2e_helpers import CONFIGS, movej_targets, write_taught_file  # noqa: E402
from loopback import next_address  # noqa: E402

from ur3dq.mock import MockController  # noqa: E402

FIRMWARES = ("3.4", "3.15", "5.x")
#: The exit must follow the fault within this many seconds (issue 6).
FAULT_DEADLINE = 2.0
#: Allowance on a loaded 2-core machine (process teardown, scheduling) [s].
TOLERANCE = 0.5
#: Speeds of the faulted run and of the resuming run [rad/s, rad/s²].
RUN_SPEED = ("--speed", "2.0", "--acc", "8")
RESUME_SPEED = ("--speed", "3.0", "--acc", "20")
#: No trial may take longer than this; a hang is a failure, never a wait.
HANG_LIMIT = 30.0

NAMES = ("p1", "p2", "p3")
_LAST = re.compile(r"last pose reached was '([^']+)'")
_NONE_REACHED = "no pose was reached yet"


def trials(base: int) -> int:
    """``base`` scaled by ``UR3DQ_TRIALS`` (default 1; the CI count)."""
    try:
        k = float(os.environ.get("UR3DQ_TRIALS", "1"))
    except ValueError:
        k = 1.0
    return max(1, int(round(base * k)))


def cli_env() -> dict:
    env = dict(os.environ)
    for key in ("UR3DQ_HOST", "UR3DQ_DEBUG"):
        env.pop(key, None)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _default_sigint():
    """In the child before exec: SIGINT back to its default.

    A runner started in the background by a shell (``cmd &``, nohup) ignores
    SIGINT, and an ignored signal stays ignored across exec: Ctrl-C trials
    would then test nothing but the hang limit.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class CliProcess:
    """``python -m ur3dq ARGS`` with stdout/stderr collected by threads and the exit time noted."""

    def __init__(self, *args, stdin=None, start_new_session=False):
        self.args = [str(a) for a in args]
        self.started = time.time()
        self.proc = subprocess.Popen([sys.executable, "-m", "ur3dq", *self.args], cwd=str(ROOT), env=cli_env(),
                                     stdin=subprocess.DEVNULL if stdin is None else stdin,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     start_new_session=start_new_session, preexec_fn=_default_sigint)
        self._out, self._err = bytearray(), bytearray()
        self.exit_time = None
        self._readers = [threading.Thread(target=self._pump, args=(self.proc.stdout, self._out), daemon=True),
                         threading.Thread(target=self._pump, args=(self.proc.stderr, self._err), daemon=True)]
        for t in self._readers:
            t.start()
        self._waiter = threading.Thread(target=self._wait, daemon=True)
        self._waiter.start()

    @staticmethod
    def _pump(stream, buf):
        fd = stream.fileno()
        while True:
            try:
                chunk = os.read(fd, 65536)
            except OSError:
                return
            if not chunk:
                return
            buf.extend(chunk)

    def _wait(self):
        self.proc.wait()
        self.exit_time = time.time()

    @property
    def pid(self):
        return self.proc.pid

    @property
    def err(self) -> str:
        return bytes(self._err).decode("utf-8", "replace")

    @property
    def out(self) -> str:
        return bytes(self._out).decode("utf-8", "replace")

    def running(self) -> bool:
        return self.exit_time is None

    def wait(self, timeout=HANG_LIMIT):
        """The exit code, or None after killing a process that did not end within ``timeout`` s."""
        self._waiter.join(timeout)
        if self._waiter.is_alive():
            self.kill()
            self._waiter.join(5)
            for t in self._readers:
                t.join(2)
            return None
        for t in self._readers:
            t.join(5)
        return self.proc.returncode

    def kill(self):
        if self.proc.poll() is None:
            try:
                self.proc.kill()
            except OSError:
                pass

    def signal(self, sig):
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
                return True
            except OSError:
                return False
        return False


def poll_until(predicate, timeout, interval=0.002, stop=None):
    """Poll ``predicate()`` until truthy (returned), ``stop()`` is truthy or the deadline (None)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if stop is not None and stop():
            return None
        time.sleep(interval)
    return None


def is_stopj(text: str) -> bool:
    return text.strip().startswith("stopj")


def stopj_after_last_motion(texts) -> bool:
    """True when a stopj follows the last motion program of ``texts`` (or stopj is there and no motion)."""
    last_motion = max((i for i, t in enumerate(texts) if not is_stopj(t)), default=-1)
    return any(is_stopj(t) for t in texts[last_motion + 1:])


def motion_count(mock) -> int:
    return sum(1 for t in mock.programs_on() if not is_stopj(t))


def fraction_to(mock, start, target) -> float:
    """How far the arm has come from ``start`` to ``target`` (largest joint change, 0..1)."""
    q = mock.joints
    span = max(abs(b - a) for a, b in zip(start, target))
    left = max(abs(b - x) for x, b in zip(q, target))
    return 1.0 - left / span if span > 0 else 1.0


class RejectingMock(MockController):
    """A mock whose compiler rejects motion programs on request (a RUNTIME_EXCEPTION, nothing runs).

    ``reject_from`` = k rejects the k-th received motion program (1-based)
    and every later one until :meth:`accept_again`; ``stopj`` always
    compiles.  ``rejected_at`` is the ``time.time()`` of the first rejection.
    """

    def __init__(self, *args, reject_from=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.reject_from = reject_from
        self.rejected_at = None
        self.rejected_index = 0     # programs received up to and including the first rejected one
        self._motions_seen = 0

    def accept_again(self):
        self.reject_from = None

    def _submit(self, text):
        if not is_stopj(text):
            self._motions_seen += 1
            if self.reject_from is not None and self._motions_seen >= self.reject_from:
                if self.rejected_at is None:
                    self.rejected_index = len(self.received_programs)
                    self.rejected_at = time.time()
                self._runtime_exception("1:1: compile_error: the controller rejected the program (test fault)")
                return
        super()._submit(text)


class SilentController:
    """Listens on the four mock ports of ``host``, accepts every connection and never sends a byte."""

    def __init__(self, host, ports=(30001, 30002, 30003, 29999)):
        import socket

        self.host = host
        self.accepted = []          # (time.time(), port)
        self._socks, self._conns = [], []
        for port in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
            s.listen(8)
            self._socks.append((port, s))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        import select

        ports = {s: port for port, s in self._socks}
        while not self._stop.is_set():
            readable, _, _ = select.select(list(ports), [], [], 0.05)
            for s in readable:
                try:
                    c, _ = s.accept()
                except OSError:
                    continue
                self.accepted.append((time.time(), ports[s]))
                self._conns.append(c)

    def close(self):
        self._stop.set()
        self._thread.join(2)
        for c in self._conns:
            c.close()
        for _, s in self._socks:
            s.close()


# --------------------------------------------------------------------------
# fault scenarios


@dataclass(frozen=True)
class Scenario:
    """One fault: when it strikes, what the command must do, how the operator recovers.

    ``when``: ``"before"`` (present when the command starts), or a trigger
    during the move p1 → p2: ``"start"`` (the movej was received),
    ``"middle"`` (half way), ``"end"`` (90 % of the way, still moving).
    ``code``: the expected exit code; ``words``: regular expressions the
    error message must match; ``stopj``: the controller must receive
    stopj after the fault; ``last``: the last pose reached the message must
    name (None: "no pose was reached yet"); ``resume``: False for faults
    that must not disturb the run at all (``code`` 0).
    """

    name: str
    when: str
    code: int
    words: tuple
    stopj: bool
    last: str | None = "p1"
    resume: bool = True
    description: str = ""
    may_move: bool = False


SCENARIOS = (
    Scenario("protective_stop_start", "start", 4, (r"protective stop",), True,
             description="protective stop as the move to p2 starts"),
    Scenario("protective_stop_middle", "middle", 4, (r"protective stop",), True,
             description="protective stop half way to p2"),
    Scenario("protective_stop_end", "end", 4, (r"protective stop",), True,
             description="protective stop at 90 % of the move to p2"),
    Scenario("emergency_stop", "middle", 4, (r"emergency-stopped",), True,
             description="emergency stop half way to p2"),
    Scenario("drop_secondary", "middle", 1, (r"[Ll]ost the connection|connection",), True,
             description="the connection on port 30002 (the one ur3dq uses) reset mid-move"),
    Scenario("drop_all", "middle", 1, (r"[Ll]ost the connection|connection",), True,
             description="every connection on all four ports reset mid-move"),
    Scenario("drop_other_ports", "middle", 0, (), False, resume=False,
             description="connections on 30001 and 29999 reset mid-move (ur3dq goes on without them)"),
    Scenario("realtime_lost", "middle", 1, (r"real-time stream",), True,
             description="the real-time connection (30003, e-Series 30013) resets mid-move: a lost channel ends the run"),
    Scenario("controller_gone", "middle", 1, (r"[Ll]ost the connection|connection",), False,
             description="the controller vanishes mid-move (all ports closed; stopj cannot be delivered)"),
    Scenario("stream_frozen", "middle", 1, (r"stale",), True,
             description="the state stream repeats the same packet (stale data) mid-move"),
    Scenario("stream_silent", "middle", 1, (r"stale",), True,
             description="the state stream stops (silence) mid-move"),
    Scenario("realtime_frozen", "middle", 1, (r"stale",), True,
             description="the real-time stream (30003/30013, and RTDE) repeats one packet mid-move; 10 Hz goes on"),
    Scenario("state_frozen", "middle", 1, (r"stale",), True,
             description="the 10 Hz state stream repeats one message mid-move; the real-time stream goes on"),
    Scenario("power_off_at_start", "before", 4, (r"POWER_OFF",), False, last=None,
             description="the arm is powered off when run starts"),
    Scenario("idle_at_start", "before", 4, (r"IDLE",), False, last=None,
             description="the arm is powered but idle (brakes on) when run starts"),
    Scenario("slow_writes", "before", 0, (), False, resume=False,
             description="the controller writes 100-byte pieces 5 ms apart"),
    Scenario("fragmented_writes", "before", 0, (), False, resume=False,
             description="every message in 7-byte pieces, each its own send"),
    Scenario("slow_fragmented_writes", "before", 0, (), False, resume=False,
             description="16-byte pieces, each held 0.5 ms (a state message takes about half its 100 ms period; "
                         "1 ms left no margin on a busy machine, where a sleep lasts 2-3 ms)"),
    Scenario("starved_stream", "before", 1, (r"stale",), True, last=None, may_move=True,
             description="2-byte pieces each held 1 ms: a state message takes 0.65 s or more; no motion on it "
                         "(stale before or during the first move; stopj owed only if it moved)"),
    Scenario("never_sends", "before", 1, (r"no robot state|before any robot state",), False, last=None,
             description="a controller that accepts the connection and never sends anything"),
    Scenario("program_rejected", "start", 1, (r"(did not run|rejected) the movej",), True,
             description="the controller rejects the movej to p2 (runtime exception, nothing runs)"),
)
BY_NAME = {s.name: s for s in SCENARIOS}


@dataclass
class FaultOutcome:
    scenario: str
    firmware: str
    code: int | None = None
    latency: float | None = None      # s from the fault to the exit
    stopj: bool = False               # stopj received after the fault
    moved_after: int = 0              # motion programs received after the fault
    resumed: bool | None = None
    message: str = ""
    problems: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def _error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("Error:")]
    return lines[-1] if lines else err.strip().splitlines()[-1] if err.strip() else ""


def _restart_mock(mock):
    """Start a stopped mock again on the same address (ports may linger a moment)."""
    deadline = time.monotonic() + 5
    while True:
        try:
            mock.start()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def run_fault(scenario, firmware, workdir) -> FaultOutcome:
    """Run one fault scenario for one firmware flavour; see the module docstring."""
    sc = BY_NAME[scenario] if isinstance(scenario, str) else scenario
    out = FaultOutcome(sc.name, firmware)
    workdir = Path(workdir)
    path = workdir / f"{sc.name}-{firmware}.ur3dq"
    if path.exists():
        path.unlink()
    write_taught_file(path, CONFIGS[:3])
    host = next_address()
    if sc.name == "never_sends":
        return _run_never_sends(sc, out, host, path)

    kwargs = dict(host=host, joints=CONFIGS[0], firmware=firmware)
    if sc.name == "power_off_at_start":
        kwargs["power"] = "off"
    elif sc.name == "idle_at_start":
        kwargs["power"] = "idle"
    if sc.name == "program_rejected":
        mock = RejectingMock(reject_from=2, **kwargs)
    else:
        mock = MockController(**kwargs)
    mock.start()
    proc = None
    try:
        if sc.name == "slow_writes":
            mock.slow_writes(0.005)
        elif sc.name == "fragmented_writes":
            mock.fragment_writes(7)
        elif sc.name == "slow_fragmented_writes":
            mock.fragment_writes(16)
            mock.slow_writes(0.0005)
        elif sc.name == "starved_stream":
            # 2-byte pieces 1 ms apart: a 1306-byte state takes >= 0.65 s, always
            # past the 0.5 s stale limit (3-byte pieces took ~0.44 s: a coin toss).
            mock.fragment_writes(2)
            mock.slow_writes(0.001)
        proc = CliProcess("--host", host, "run", path, "--yes", *RUN_SPEED)
        fault_time, programs_at_fault = None, 0
        if sc.when == "before":
            t = poll_until(lambda: next((e[0] for e in list(mock.events) if e[1] == "connect"), None), 15,
                           stop=lambda: not proc.running())
            fault_time = t
        else:
            fault_time, programs_at_fault = _strike(sc, mock, proc)
            if fault_time is None:
                out.problems.append(f"the fault never struck (the run ended first, exit {proc.wait(5)}): "
                                    f"{_error_line(proc.err)}")
                return out
        code = proc.wait()
        err = proc.err
        out.code = code
        out.message = _error_line(err)
        if code is None:
            out.problems.append(f"hang: still running after {HANG_LIMIT:g} s")
            return out
        if fault_time is not None:
            out.latency = proc.exit_time - fault_time
        if "Traceback" in err:
            out.problems.append("a traceback was printed")
        if code != sc.code:
            out.problems.append(f"exit {code}, expected {sc.code}: {out.message}")
        if sc.code != 0 and out.latency is not None and out.latency > FAULT_DEADLINE + TOLERANCE:
            out.problems.append(f"exit {out.latency:.2f} s after the fault (limit {FAULT_DEADLINE:g} s)")
        for pattern in sc.words:
            if not re.search(pattern, out.message):
                out.problems.append(f"the message does not say {pattern!r}: {out.message}")
        if sc.code != 0:
            m = _LAST.search(out.message)
            if sc.last is None:
                if _NONE_REACHED not in out.message:
                    out.problems.append(f"the message does not say that no pose was reached: {out.message}")
            elif not m or m.group(1) != sc.last:
                out.problems.append(f"the message does not name the last pose reached ({sc.last!r}): {out.message}")
        if sc.name != "controller_gone":
            texts = mock.programs_on()
            after = texts[programs_at_fault:]
            moved_at_all = any(not is_stopj(t) for t in after)
            if sc.stopj and (moved_at_all or not sc.may_move):      # may_move: stopj is owed only after motion
                # (2 s: on a loaded machine the mock's I/O thread, busy with a slow or fragmented writer,
                # may read the stopj a second after the command has exited)
                ok = mock.wait_for(lambda: stopj_after_last_motion(mock.programs_on()[programs_at_fault:]), 2.0)
                out.stopj = bool(ok)
                if not ok:
                    tail = [t.strip()[:40] for t in mock.programs_on()[programs_at_fault:]][-3:]
                    out.problems.append(f"no stopj reached the controller after the fault (and the last motion); "
                                        f"the last programs it received: {tail}; {out.message}")
            else:
                out.stopj = any(is_stopj(t) for t in after)
            out.moved_after = sum(1 for t in after if not is_stopj(t))
            if sc.code != 0 and out.moved_after and not sc.may_move:
                out.problems.append(f"{out.moved_after} motion program(s) were sent after the fault")
        if sc.code == 0:
            if movej_targets(mock)[-1:] != [tuple(CONFIGS[2])]:
                out.problems.append("the run did not end with the move to p3")
            if max(abs(a - b) for a, b in zip(mock.joints, CONFIGS[2])) > 1e-6:
                out.problems.append("the arm is not at p3 after a successful run")
        cleared = [c for c in mock.received_dashboard
                   if any(c.lower().startswith(bad) for bad in ("unlock protective stop", "close safety popup",
                                                                "restart safety", "power on", "brake release"))]
        if cleared:
            out.problems.append(f"the command tried to clear the stop itself: {cleared}")
        if sc.code == 4 and not out.problems:
            _resume_refused(sc, mock, path, out)
        if sc.resume and not out.problems:
            out.resumed = _resume(sc, mock, path, out)
        return out
    finally:
        if proc is not None:
            proc.kill()
            proc.wait(5)
        mock.stop()


def _strike(sc, mock, proc):
    """Wait for the trigger during the move p1 → p2 and inject the fault; (time, programs before)."""
    p1, p2 = CONFIGS[0], CONFIGS[1]

    def second_move_received():
        return len(movej_targets(mock)) >= 2

    if sc.when == "start":
        trigger = second_move_received
    elif sc.when == "middle":
        trigger = lambda: second_move_received() and fraction_to(mock, p1, p2) >= 0.5  # noqa: E731
    else:
        trigger = lambda: (second_move_received() and mock.program_running  # noqa: E731
                           and fraction_to(mock, p1, p2) >= 0.9)
    if sc.name == "program_rejected":
        # the mock itself rejects the second motion program
        t = poll_until(lambda: mock.rejected_at, 20, stop=lambda: not proc.running())
        return t, mock.rejected_index
    if not poll_until(trigger, 20, interval=0.001, stop=lambda: not proc.running()):
        return None, 0
    n = len(mock.programs_on())
    t = time.time()
    if sc.name.startswith("protective_stop"):
        mock.protective_stop()
    elif sc.name == "emergency_stop":
        mock.emergency_stop()
    elif sc.name == "drop_secondary":
        mock.drop_connections(ports=(30002,))
    elif sc.name == "drop_all":
        mock.drop_connections()
    elif sc.name == "drop_other_ports":
        mock.drop_connections(ports=(30001, 30011, 29999))
    elif sc.name == "realtime_lost":
        mock.drop_connections(ports=(30003, 30013))
    elif sc.name == "controller_gone":
        mock.stop()
    elif sc.name == "stream_frozen":
        mock.freeze_stream()
    elif sc.name == "stream_silent":
        mock.freeze_stream(silent=True)
    elif sc.name == "realtime_frozen":
        mock.freeze_stream(streams="realtime")
    elif sc.name == "state_frozen":
        mock.freeze_stream(streams="state")
    else:
        raise ValueError(sc.name)
    return t, n


def _recover(sc, mock):
    """What the operator does at the pendant before resuming."""
    if sc.name.startswith("protective_stop"):
        mock.clear_protective_stop()
    elif sc.name == "emergency_stop":
        mock.release_emergency_stop()
        mock.set_power("on")
    elif sc.name == "controller_gone":
        _restart_mock(mock)
    elif sc.name in ("stream_frozen", "stream_silent", "realtime_frozen", "state_frozen"):
        mock.unfreeze_stream()
    elif sc.name in ("power_off_at_start", "idle_at_start"):
        mock.set_power("on")
    elif sc.name == "program_rejected":
        mock.accept_again()
    elif sc.name == "starved_stream":
        mock.fragment_writes(0)
        mock.slow_writes(0)


def _resume_refused(sc, mock, path, out):
    """Before the operator recovers, resuming must be refused (exit 4) with no motion: nothing clears a stop."""
    nxt = NAMES[0] if sc.last is None else NAMES[NAMES.index(sc.last) + 1]
    before = len(mock.programs_on())
    proc = CliProcess("--host", mock.host, "run", path, "--yes", "--start-at", nxt, *RESUME_SPEED)
    code = proc.wait()
    moved = [t for t in mock.programs_on()[before:] if not is_stopj(t)]
    if code != 4 or moved:
        out.problems.append(f"run --start-at {nxt} before recovering: exit {code}, {len(moved)} motion program(s)")


def _resume(sc, mock, path, out) -> bool:
    """``run --start-at <the pose after the last reached>`` must reach p3."""
    _recover(sc, mock)
    mock.wait_for(lambda: not mock.program_running, 3)
    nxt = NAMES[0] if sc.last is None else NAMES[NAMES.index(sc.last) + 1]
    before = len(mock.programs_on())
    proc = CliProcess("--host", mock.host, "run", path, "--yes", "--start-at", nxt, *RESUME_SPEED)
    code = proc.wait()
    if code != 0:
        out.problems.append(f"run --start-at {nxt} after recovering: exit {code}: {_error_line(proc.err)}")
        return False
    targets = [t for t in movej_targets_from(mock.programs_on()[before:])]
    want = [tuple(c) for c in CONFIGS[NAMES.index(nxt):3]]
    if targets != want:
        out.problems.append(f"run --start-at {nxt} sent {len(targets)} movej, not the {len(want)} from {nxt}")
        return False
    if max(abs(a - b) for a, b in zip(mock.joints, CONFIGS[2])) > 1e-6:
        out.problems.append(f"run --start-at {nxt} did not end at p3")
        return False
    return True


_MOVEJ = re.compile(r"^movej\(\[([^\]]*)\]")


def movej_targets_from(texts):
    from e2e_helpers import unwrap

    for text in texts:
        m = _MOVEJ.match(unwrap(text).strip())
        if m:
            yield tuple(float(x) for x in m.group(1).split(","))


def _run_never_sends(sc, out, host, path):
    ctl = SilentController(host)
    proc = None
    try:
        proc = CliProcess("--host", host, "run", path, "--yes", *RUN_SPEED)
        code = proc.wait()
        out.code = code
        out.message = _error_line(proc.err)
        if code is None:
            out.problems.append(f"hang: still running after {HANG_LIMIT:g} s")
            return out
        if not ctl.accepted:
            out.problems.append("the command never connected")
            return out
        out.latency = proc.exit_time - ctl.accepted[0][0]
        if code != sc.code:
            out.problems.append(f"exit {code}, expected {sc.code}: {out.message}")
        if out.latency > FAULT_DEADLINE + TOLERANCE:
            out.problems.append(f"exit {out.latency:.2f} s after connecting (limit {FAULT_DEADLINE:g} s)")
        if "Traceback" in proc.err:
            out.problems.append("a traceback was printed")
        for pattern in sc.words:
            if not re.search(pattern, out.message):
                out.problems.append(f"the message does not say {pattern!r}: {out.message}")
        if host not in out.message:
            out.problems.append(f"the message does not name the controller {host}: {out.message}")
    finally:
        if proc is not None:
            proc.kill()
            proc.wait(5)
        ctl.close()
    if not out.problems:
        # the operator fixes the controller: a real one at that address must then work
        with MockController(host=host, joints=CONFIGS[0]) as mock:
            out.resumed = _resume(sc, mock, path, out)
    return out


# --------------------------------------------------------------------------
# Ctrl-C (SIGINT) trials

SIGINT_PHASES = ("planning", "confirmation", "mid-move", "between moves", "repeated", "random")
#: A long smooth path (p1 → p2 in small steps, no recorded joints) so that planning takes a while.
PLANNING_POSES = 300


@dataclass
class SigintOutcome:
    phase: str                 # the phase asked for
    observed: str = ""         # what the mock saw at the signal: no motion / moving / standing after motion
    code: int | None = None
    latency: float | None = None
    motion: int = 0            # motion programs received in all
    stopj: bool = False        # a stopj followed the last motion program
    problems: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def counted(self) -> bool:
        """False when the run had already ended before the signal (not a Ctrl-C trial)."""
        return self.observed not in ("", "finished before the signal")


def _planning_file(path):
    import numpy as np

    from ur3dq.kinematics import forward_kinematics
    from ur3dq.posefile import format_pose_line, header_lines
    from ur3dq.robots import get_robot

    a, b = np.array(CONFIGS[0]), np.array(CONFIGS[1])
    text = header_lines(get_robot("UR3"), np.zeros(6))
    for k in range(PLANNING_POSES):
        q = a + (b - a) * k / (PLANNING_POSES - 1)
        text += format_pose_line(f"q{k}", forward_kinematics(q).coefficients, None)
    Path(path).write_text(text)
    return path


#: Time from ``proc.signal`` to the signal reaching the command's handler on a loaded machine [s].
SIGNAL_LATENCY = 0.05


def _motion_sent_before(mock, t) -> bool:
    """Whether the mock received a motion program (not stopj) before wall time ``t``."""
    return any(e[1] == "program" and e[0] < t and not is_stopj(e[2].get("text", "")) for e in list(mock.events))


def _first_event(mock, kind):
    return next((e[0] for e in list(mock.events) if e[1] == kind), None)


def sigint_trial(phase, workdir, rng=None, firmware="3.4") -> SigintOutcome:
    """SIGINT during ``phase`` of ``run`` (see :data:`SIGINT_PHASES`); judge the outcome."""
    rng = rng or random.Random()
    out = SigintOutcome(phase)
    workdir = Path(workdir)
    path = workdir / f"sigint-{phase.replace(' ', '_')}-{rng.randrange(10**9)}.ur3dq"
    if phase == "planning":
        _planning_file(path)
    else:
        write_taught_file(path, CONFIGS)
    host = next_address()
    master = slave = None
    proc = None
    with MockController(host=host, joints=CONFIGS[0], firmware=firmware) as mock:
        try:
            if phase == "confirmation":
                import pty

                master, slave = pty.openpty()
                proc = CliProcess("--host", host, "run", path, *RUN_SPEED, stdin=slave)
                os.close(slave)
                slave = None
                ready = poll_until(lambda: "[y/N]" in proc.err and "Move the UR3" in proc.err, 20, stop=lambda: not proc.running())
                if not ready:
                    out.problems.append(f"no confirmation prompt (exit {proc.wait(5)}): {proc.err[-300:]}")
                    return out
                time.sleep(rng.uniform(0.0, 0.3))
            else:
                proc = CliProcess("--host", host, "run", path, "--yes", *RUN_SPEED)
                connected = poll_until(lambda: _first_event(mock, "connect"), 20, stop=lambda: not proc.running())
                if not connected:
                    out.problems.append(f"the command never connected (exit {proc.wait(5)}): {proc.err[-300:]}")
                    return out
                if phase == "planning":
                    time.sleep(rng.uniform(0.0, 0.4))
                elif phase == "random":
                    time.sleep(rng.uniform(0.0, 4.0))
                elif phase in ("mid-move", "repeated"):
                    k = rng.choice((2, 3, 4))
                    start, target = CONFIGS[k - 2], CONFIGS[k - 1]
                    frac = rng.uniform(0.0, 0.9)
                    if not poll_until(lambda: len(movej_targets(mock)) >= k and mock.program_running
                                      and fraction_to(mock, start, target) >= frac, 20, interval=0.001,
                                      stop=lambda: not proc.running()):
                        out.problems.append(f"move {k} never ran (exit {proc.wait(5)}): {_error_line(proc.err)}")
                        return out
                elif phase == "between moves":
                    k = rng.choice((1, 2, 3))
                    target = CONFIGS[k - 1]
                    if not poll_until(lambda: len(movej_targets(mock)) == k and not mock.program_running
                                      and max(abs(a - b) for a, b in zip(mock.joints, target)) < 1e-9,
                                      20, interval=0.001, stop=lambda: not proc.running()):
                        out.problems.append(f"never stood at pose {k} between moves (exit {proc.wait(5)})")
                        return out
                else:
                    raise ValueError(phase)
            if not proc.running():
                out.observed = "finished before the signal"
                proc.wait()
                return out
            moving = mock.program_running
            n = motion_count(mock)
            out.observed = "no motion yet" if n == 0 else ("moving" if moving else "standing after motion")
            t = time.time()
            proc.signal(signal.SIGINT)
            if n == 0 and _motion_sent_before(mock, t + SIGNAL_LATENCY):
                # the command sent its first move between the look above and the signal's
                # delivery: judge it as a signal during motion (then stopj is required below)
                out.observed = "moving"
            if phase == "repeated":         # people press Ctrl-C several times
                gap = rng.uniform(0.0, 0.005)
                for _ in range(rng.choice((1, 2, 4))):
                    time.sleep(gap)
                    proc.signal(signal.SIGINT)
            code = proc.wait()
            out.code = code
            err = proc.err
            if code is None:
                out.problems.append(f"hang: still running {HANG_LIMIT:g} s after SIGINT")
                return out
            out.latency = proc.exit_time - t
            if code == 0 and out.observed != "moving" and "Reached all" in err:
                out.observed = "finished before the signal"      # the signal came after the last move
                return out
            if code != 130:
                out.problems.append(f"exit {code}, expected 130: {_error_line(err)}")
            if "Traceback" in err:
                out.problems.append("a traceback was printed")
            if "Interrupted" not in err:
                out.problems.append(f"no 'Interrupted' message: {err[-200:]}")
            if out.latency > FAULT_DEADLINE + TOLERANCE:
                out.problems.append(f"exit {out.latency:.2f} s after SIGINT")
            out.motion = motion_count(mock)
            if out.motion:
                out.stopj = bool(mock.wait_for(lambda: stopj_after_last_motion(mock.programs_on()), 1.0))
                if not out.stopj:
                    out.problems.append("motion had started but no stopj followed the last motion program")
                if "stopj was sent" not in err and "Interrupted." not in err:
                    out.problems.append(f"the message does not say stopj was sent: {_error_line(err)}")
            if phase == "confirmation" and out.motion:
                out.problems.append("motion was sent although the confirmation was interrupted")
            return out
        finally:
            if proc is not None:
                proc.kill()
                proc.wait(5)
            for fd in (master, slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass


# --------------------------------------------------------------------------
# record durability (SIGKILL)

_RECORDED = re.compile(r"Recorded (\S+) \(line (\d+)\)")


@dataclass
class KillOutcome:
    kill_after: float = 0.0       # s after the start
    killed: bool = False          # the process was still running when SIGKILL came
    reported: int = 0             # poses the command said it wrote
    in_file: int = 0              # poses of this run found in the file
    lost: int = 0                 # reported but missing (must be 0)
    problems: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def random_configs(rng, n):
    """``n`` random joint vectors [rad] of a UR3 arm, each ≥ 5° away from the previous one."""
    out = []
    while len(out) < n:
        q = tuple(round(rng.uniform(-3.0, 3.0), 6) for _ in range(6))
        if not out or max(abs(a - b) for a, b in zip(q, out[-1])) > math.radians(5):
            out.append(q)
    return out


def sigkill_record_trial(workdir, rng=None, count=4, firmware="3.4", existing=None, max_kill=None,
                         min_kill=0.2) -> KillOutcome:
    """``record --count`` killed with SIGKILL at a random moment; judge the file left behind.

    ``existing``: start from a file holding two poses (default: a coin
    flip).  The test moves the simulated arm to the next configuration as
    soon as a pose line appears, so the command records ``count`` distinct
    poses if it is not killed first.
    """
    from ur3dq import posefile

    rng = rng or random.Random()
    out = KillOutcome()
    workdir = Path(workdir)
    path = workdir / f"kill-{rng.randrange(10**9)}.ur3dq"
    existing = rng.random() < 0.5 if existing is None else existing
    if existing:
        write_taught_file(path, CONFIGS[:2], names=["old1", "old2"])
    before = path.read_bytes() if existing else b""
    before_names = posefile.read(path).names() if existing else []
    configs = random_configs(rng, count)
    host = next_address()
    with MockController(host=host, joints=configs[0], firmware=firmware) as mock:
        proc = CliProcess("--host", host, "record", path, "--count", count, "--wait", "20")
        out.kill_after = rng.uniform(min_kill, max(min_kill, max_kill or (1.0 + 0.45 * count)))
        deadline = time.monotonic() + out.kill_after
        moved_to = 0

        def poses_now():
            try:
                return len(posefile.read(path).poses) - len(before_names)
            except Exception:
                return -1

        try:
            while time.monotonic() < deadline and proc.running():
                n = poses_now()
                if n > moved_to and n < count:
                    moved_to = n
                    try:
                        mock.set_joints(configs[n])
                    except RuntimeError:
                        pass
                time.sleep(0.005)
            out.killed = proc.running()
            proc.kill()
            if proc.wait(10) is None:
                out.problems.append("the killed process did not end")
                return out
        finally:
            proc.kill()
            proc.wait(5)
    err = proc.err
    reported = _RECORDED.findall(err)
    out.reported = len(reported)
    if not path.exists():
        if reported:
            out.problems.append(f"{len(reported)} pose(s) reported written but the file is gone")
        return out
    data = path.read_bytes()
    if not data.startswith(before):
        out.problems.append("the earlier contents of the file changed")
    try:
        pf = posefile.read(path)
    except Exception as exc:
        out.problems.append(f"the file does not read back: {exc}")
        return out
    names = pf.names()
    if names[:len(before_names)] != before_names:
        out.problems.append("the poses that were there before changed")
    new = pf.poses[len(before_names):]
    out.in_file = len(new)
    missing = [name for name, _ in reported if name not in names]
    out.lost = len(missing)
    if missing:
        out.problems.append(f"reported written but not in the file: {missing}")
    for k, pose in enumerate(new):
        if k >= len(configs) or pose.joints is None or tuple(float(x) for x in pose.joints) != configs[k]:
            out.problems.append(f"pose {pose.name} does not hold the joints the arm had")
    # the file keeps working: another pose can be appended and read back
    try:
        from ur3dq.kinematics import forward_kinematics

        posefile.append(path, forward_kinematics(CONFIGS[3]), name="after_kill", joints=CONFIGS[3])
        if posefile.read(path).names()[-1] != "after_kill":
            out.problems.append("a pose appended after the kill is not the last one")
    except Exception as exc:
        out.problems.append(f"appending after the kill failed: {exc}")
    return out


# --------------------------------------------------------------------------
# soak

EXAMPLE_PATH = ROOT / "poses" / "pick_and_place.ur3dq"
SOAK_SPEED = ("--speed", "3.14", "--acc", "40")


def process_counts() -> dict:
    """Threads, open file descriptors, sockets and resident memory [MiB] of this process (Linux /proc)."""
    fds = os.listdir("/proc/self/fd")
    sockets = 0
    for fd in fds:
        try:
            if os.readlink(f"/proc/self/fd/{fd}").startswith("socket:"):
                sockets += 1
        except OSError:
            pass
    with open("/proc/self/statm") as f:
        rss_pages = int(f.read().split()[1])
    return {"threads": threading.active_count(), "tasks": len(os.listdir("/proc/self/task")),
            "fds": len(fds), "sockets": sockets, "rss_mib": rss_pages * os.sysconf("SC_PAGE_SIZE") / 2**20}


@dataclass
class SoakOutcome:
    runs: int = 0
    failures: list = field(default_factory=list)
    samples: list = field(default_factory=list)     # process_counts() after each run
    durations: list = field(default_factory=list)

    def growth(self, key, skip=1):
        """Last minus first sample after ``skip`` warm-up runs."""
        s = self.samples[skip:] if len(self.samples) > skip else self.samples
        return s[-1][key] - s[0][key] if s else 0


def soak_runs(n, path=EXAMPLE_PATH, start_at=None, firmware="3.4") -> SoakOutcome:
    """``n`` consecutive ``ur3dq run`` (in this process, the console script's code) against one mock.

    In-process so that a thread, socket or memory leak of the command
    itself shows in this process's counts; the mock's clients must all be
    gone after each run.
    """
    import gc

    from e2e_helpers import cli

    from ur3dq import posefile as pfmod

    pf = pfmod.read(path)
    first = pf.poses[pf.index(start_at) if start_at else 0]
    out = SoakOutcome()
    args = ["run", str(path), "--yes", *SOAK_SPEED] + (["--start-at", start_at] if start_at else [])
    with MockController(host=next_address(), joints=first.joints, firmware=firmware) as mock:
        for k in range(n):
            t0 = time.monotonic()
            r = cli("--host", mock.host, *args)
            out.durations.append(time.monotonic() - t0)
            out.runs += 1
            if r.code != 0:
                out.failures.append(f"run {k + 1}: exit {r.code}: {r.err.strip().splitlines()[-1:]}")
            if not poll_until(lambda: mock._server.client_count() == 0, 3):
                out.failures.append(f"run {k + 1}: {mock._server.client_count()} client(s) still connected")
            poll_until(lambda: not any(t.name.startswith("ur3dq-secmon") for t in threading.enumerate()), 3)
            gc.collect()
            if out.samples:
                # Sockets are closed by other threads (the mock's I/O thread, urx's
                # reader) a moment after the run returns: give a transient one up
                # to 2 s to go.  A leaked descriptor never goes, so it still shows.
                base = out.samples[min(1, len(out.samples) - 1)]
                poll_until(lambda: all(process_counts()[k] <= base[k] for k in ("fds", "sockets", "threads")), 2)
            out.samples.append(process_counts())
    return out


def concurrent_clients(rounds, workdir, n=8, firmware="3.4") -> dict:
    """``rounds`` × ``n`` simultaneous clients (half ``status``, half ``record --count 1``) on one mock."""
    from ur3dq import posefile as pfmod

    workdir = Path(workdir)
    result = {"rounds": rounds, "clients": 0, "failures": [], "mock_threads": [], "mock_clients_after": []}
    with MockController(host=next_address(), joints=CONFIGS[0], firmware=firmware) as mock:
        baseline = process_counts()
        for r in range(rounds):
            procs = []
            shared = workdir / f"shared-{r}.ur3dq"
            for k in range(n):
                if k % 2 == 0:
                    procs.append(("status", None, CliProcess("--host", mock.host, "status", "--json")))
                else:
                    # two recorders share one new file (distinct names), two write their own
                    target = shared if k % 4 == 1 else workdir / f"own-{r}-{k}.ur3dq"
                    procs.append(("record", target, CliProcess("--host", mock.host, "record", target,
                                                               "--count", "1", "--name", f"c{k}")))
            for kind, target, proc in procs:
                code = proc.wait(60)
                result["clients"] += 1
                if code != 0:
                    result["failures"].append(f"round {r + 1} {kind}: exit {code}: {_error_line(proc.err)}")
                elif kind == "status" and '"robot_mode' not in proc.out:
                    result["failures"].append(f"round {r + 1} status: no JSON state: {proc.out[:200]}")
            try:
                names = sorted(pfmod.read(shared).names())
                if names != ["c1", "c5"][: len(names)] or len(names) != sum(1 for k in range(n) if k % 4 == 1):
                    result["failures"].append(f"round {r + 1}: the shared file holds {names}")
            except Exception as exc:
                result["failures"].append(f"round {r + 1}: the shared file does not read back: {exc}")
            poll_until(lambda: mock._server.client_count() == 0, 5)
            result["mock_clients_after"].append(mock._server.client_count())
            poll_until(lambda: process_counts()["threads"] <= baseline["threads"], 3)
            result["mock_threads"].append(process_counts()["threads"])
        result["baseline_threads"] = baseline["threads"]
    return result
