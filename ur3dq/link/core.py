"""The :class:`Link`: reading a controller's state and moving its arm safely.

See :mod:`ur3dq.link` for the whole picture; units as there.
"""


from __future__ import annotations

import logging
import math
import re
import secrets
import time
from dataclasses import replace

import numpy as np

from ur3dq.controller_lock import ControllerLock
from ur3dq.errors import ConnectionFailure, RobotNotReady, UsageError
from ur3dq.link.channels import (
    CB3_PORTS,
    ESERIES_PORTS,
    SECONDARY_PORT,
    SECONDARY_READONLY_PORT,
    Ports,
    open_primary,
    open_realtime,
    open_script_channel,
    open_state_stream,
    resolve,
    send_once,
)
from ur3dq.link.primary import PRIMARY_PORT
from ur3dq.link.realtime import REALTIME_PORT
from ur3dq.link.dashboard import dashboard
from ur3dq.link.status import RobotStatus, decode_status, io_bit
from ur3dq.link.urscript import digital_out_call, finite_vector, format_number, movej_program
from ur3dq.link.urx_compat import LinkURRobot
from ur3dq.robots import get_robot
from ur3dq.timing import move_duration as trapezoid_duration  # one trapezoid formula for plan and wait
from ur3dq.tolerances import joint_tolerance

__all__ = ["Link"]

log = logging.getLogger("ur3dq.link")

#: how long a sent program may take to show up as running (real controllers
#: need "several tenths of a second").  A program the controller rejects
#: (compile error, runtime exception: reported on port 30001 only) is noticed
#: by this window, so it stays below the 2 s in which every fault must end
#: the command (issue 6).
START_WINDOW = 1.5
#: s a connection that carried a stopj waits, half-closed, for the controller to close it (:meth:`Link.close`)
STOP_DRAIN = 0.3
#: after the TCP connection, how long the first robot state may take (a
#: controller sends one at once, then streams at 10 Hz); a controller that
#: accepts and stays silent is a failure within this window, not a hang.
FIRST_STATE_WINDOW = 1.5
#: after the program ended, how long the joints may take to settle on target.
SETTLE_WINDOW = 0.5
#: how long opening the primary port (robot messages) may take before the link goes on without it.
PRIMARY_CONNECT_WINDOW = 1.0
#: a program the controller would finish before two state messages could show it
#: running is padded with a ``sleep`` to this length, when the controller sends no
#: KEY messages (so "seen running, then ended" stays observable at 10 Hz; with a
#: trusted real-time program state three real-time periods suffice).
MIN_OBSERVABLE_PROGRAM = 0.3
#: "at rest": at least this many consecutive samples with no program running,
#: every joint's mean speed over them below the speed tolerance (no sample
#: above REST_SPEED_SPIKE times it) and every joint within
#: :data:`REST_TOLERANCE` of its mean over them (robust to encoder noise;
#: see docs/safety.md).
REST_SAMPLES = 3
REST_TOLERANCE = 1e-4
REST_SPEED_SPIKE = 5.0
#: progress callbacks during a move at most this often [s] (the real-time stream comes at up to 500 Hz)
PROGRESS_PERIOD = 0.05


LOCAL_CONTROL_ADVICE = "switch the pendant to Remote Control (top right), then run again"
EMERGENCY_SAFETY_MODES = (6, 7)        # SYSTEM_EMERGENCY_STOP, ROBOT_EMERGENCY_STOP (protocol reference §5.5)
PROTECTIVE_SAFETY_MODE = 3
#: a controller sends its first real-time packet at once; one that takes longer is watched at 10 Hz only
REALTIME_FIRST_PACKET_WINDOW = 0.15
#: how long the read-only secondary port (30012, e-Series only) may take to answer before the link
#: takes the controller for a CB3 (which refuses it at once) and reads 30002.
READONLY_PROBE_WINDOW = 1.0


def _open_state(host, timeout, window):
    """(urx reader, Ports): the read-only secondary port 30012 on e-Series, 30002 on CB3.

    The family is read from the version message (major ≥ 5: e-Series).  A
    controller that refuses 30012 is a CB3, or an e-Series without the
    read-only ports (then 30002 is read, which streams in Remote control).
    """
    resolve(host, SECONDARY_PORT, timeout)       # a name that does not resolve is reported once, for 30002
    try:
        mon = open_state_stream(host, SECONDARY_READONLY_PORT, min(timeout, READONLY_PROBE_WINDOW), window)
    except ConnectionFailure as exc:
        log.debug("no read-only secondary port at %s: %s", host, exc)
        mon = None
    if mon is not None:
        if mon.version is None or mon.version[0] >= 5:
            return mon, ESERIES_PORTS
        mon.close()
    mon = open_state_stream(host, SECONDARY_PORT, timeout, window)
    if mon.version is not None and mon.version[0] >= 5:
        return mon, Ports("e-Series", PRIMARY_PORT, SECONDARY_PORT, REALTIME_PORT, SECONDARY_PORT)
    return mon, CB3_PORTS


class Link:
    """A connection to one UR controller; use :meth:`connect`.

    ``with Link.connect("192.168.0.10") as link: link.movej(q, 1.4, 1.05)``

    Attributes
    ----------
    host : str
    robot : ur3dq.robots.Robot
        The model (joint limits and speed/acceleration limits are enforced
        on every move).
    stale_after : float
        Seconds without a state message after which the data counts as stale.
    tolerance : float
        Joint tolerance (rad) for "arrived at the target" (default: the one
        that agrees with the 0.1 mm arrival check for :attr:`robot`).
    allow_simulation : bool
        Move even when the controller is in simulation mode.
    """

    def __init__(self, host, robot, urx_robot, stale_after=0.5, tolerance=None, primary=None, address=None,
                 realtime=None, ports=CB3_PORTS):
        self.host = host
        self.robot = get_robot(robot)
        self._urx = urx_robot
        self._mon = urx_robot.secmon
        self._primary = primary
        self._rt = realtime
        #: which port carries what (:class:`ur3dq.link.channels.Ports`)
        self.ports = ports
        self._script = None              # e-Series: the connection to 30002 that programs go to (opened on demand)
        self._base = None                # (secondary message number, its RobotStatus), reused per real-time packet
        self._rt_disagreements = 0       # consecutive secondary messages whose program flag the real-time one contradicts
        self._rt_distrusted = False
        self._remote_ok = False          # e-Series: Remote control confirmed (or unknown) since the script channel opened
        self.stale_after = float(stale_after)
        self._tolerance = None if tolerance is None else float(tolerance)
        self._closed = False
        #: run even when the controller is in simulation mode (the real arm does not move)
        self.allow_simulation = False
        #: things worth telling the user that are not errors (e.g. a paused flag the dashboard contradicts)
        self.warnings: list[str] = []
        self._tag = secrets.token_hex(3)
        self._sent = 0
        self._own = None                 # the last program this link sent: {name, sent_at, seen_running, ended}
        self._lock = ControllerLock(address or host)
        self._identity = None
        self._ended = None               # (sample number, status, time) where our last program was seen ending

    @property
    def tolerance(self) -> float:
        """Joint tolerance [rad] for "the program ended at its target".

        Default: :func:`ur3dq.tolerances.joint_tolerance` of :attr:`robot` (a
        joint error that moves the flange by at most 0.1 mm).
        """
        if self._tolerance is not None:
            return self._tolerance
        return joint_tolerance(self.robot)

    @tolerance.setter
    def tolerance(self, value):
        self._tolerance = None if value is None else float(value)

    # ---- lifecycle
    @classmethod
    def connect(cls, host, robot=None, timeout=5.0, stale_after=0.5) -> "Link":
        """Connect to the controller at ``host`` (port 30002) within ``timeout`` s.

        The first robot state must follow the TCP connection within
        :data:`FIRST_STATE_WINDOW` s (or ``timeout``, when shorter).  The
        primary port (30001) is opened too, for the controller's robot
        messages (whose program runs, runtime exceptions); without it the
        link still works and judges programs from the state stream alone.

        ``robot`` None (default): the model the controller says it is
        (:meth:`identity`), UR3 when it says nothing.  A model given here is
        used as it is; :meth:`verify_model` compares it with the controller.

        Raises
        ------
        ConnectionFailure
            Refused, timed out, name not resolved, or no robot state arrived.
        UsageError
            Unknown robot model or empty host.
        """
        rob = None if robot is None else get_robot(robot)
        if not host or not str(host).strip():
            raise UsageError("no controller address given (use --host or UR3DQ_HOST, or --sim).")
        host = str(host).strip()
        window = min(float(timeout), FIRST_STATE_WINDOW)
        mon, ports = _open_state(host, float(timeout), window)
        try:
            address = mon._s_secondary.getpeername()[0]
        except OSError:
            address = host
        side = min(float(timeout), PRIMARY_CONNECT_WINDOW)
        primary = open_primary(host, side, ports.primary)
        realtime = open_realtime(host, side, ports.realtime)
        link = cls(host, rob or get_robot("UR3"), LinkURRobot(host, mon), stale_after=stale_after, primary=primary,
                   address=address, realtime=realtime, ports=ports)
        if realtime is not None and not link._await_realtime(min(window, REALTIME_FIRST_PACKET_WINDOW)):
            realtime.close()
            link._rt = None
        if rob is None:
            ident = link.identity()
            if ident.model is not None:
                link.robot = get_robot(ident.model)
        return link

    def _await_realtime(self, window) -> bool:
        """True once the real-time stream has sent a packet (within ``window`` s)."""
        rt = self._rt
        deadline = time.monotonic() + window
        with rt.cond:
            while rt.count == 0 and rt.alive:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                rt.cond.wait(min(left, 0.1))
            return rt.count > 0

    @property
    def eseries(self) -> bool:
        """True for an e-Series controller (software 5.x), from its version message or state layout."""
        version = self._mon.version
        if version is not None:
            return version[0] >= 5
        return bool(self._mon._parser.static.get("eseries"))

    @property
    def software_version(self):
        """``(major, minor, bugfix, build)`` from the controller's version message, or None."""
        return self._mon.version

    @property
    def realtime_port(self):
        """The port of the real-time stream this link watches motion through, or None (10 Hz only)."""
        return self._rt.port if self._rt is not None else None

    def close(self):
        """Stop the reader threads, close the sockets, release the controller lock (idempotent)."""
        if not self._closed:
            self._closed = True
            # after a stopj, the connection that carried it closes politely (FIN, then up to STOP_DRAIN s for
            # the controller to close too): a reset (RST) could make a controller drop the stopj unread
            drain = STOP_DRAIN if self._own is not None and self._own.get("stop_sent") else 0.0
            script_on_mon = self.ports.script == self.ports.secondary
            self._mon.close(drain=drain if script_on_mon else 0.0)
            if self._script is not None:
                self._script.close(drain=0.0 if script_on_mon else drain)
            for reader in (self._primary, self._rt):
                if reader is not None:
                    reader.close()
            self._lock.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def urx(self):
        """The wrapped ``urx.URRobot`` (for reading only; prefer this class's methods).

        On e-Series it reads the read-only port 30012, so a program sent
        through it (``urx.send_program``) is refused by the controller; send
        programs with :meth:`send_program` / :meth:`run_program`.
        """
        return self._urx

    @property
    def programs_sent(self) -> int:
        """How many programs this link has sent (a caller compares it before and after a call)."""
        return self._sent

    def lost(self) -> ConnectionFailure | None:
        """The error of a connection that is gone (closed, dropped, a reader ended), else None.

        Stale data is not "lost": a stream may catch up again.
        """
        return self._lost()

    @property
    def alive(self) -> bool:
        """True while the reader thread receives state."""
        return not self._closed and self._mon.is_alive()

    # ---- state
    def _lost(self) -> ConnectionFailure | None:
        port = self.ports.secondary
        if self._closed:
            return ConnectionFailure(f"The link to {self.host}:{port} is closed.")
        if not self._mon.is_alive():
            why = self._mon.failure
            text = "the connection was closed" if why is None else str(why) or type(why).__name__
            return ConnectionFailure(f"Lost the connection to {self.host}:{port} ({text}).")
        rt = self._rt
        if rt is not None and not rt.alive:
            why = rt.failure
            text = "the connection was closed" if why is None else str(why) or type(why).__name__
            return ConnectionFailure(f"Lost the connection to {self.host}:{rt.port} (the real-time stream: {text}).")
        return None

    def _secondary_snapshot(self):
        ev = self._mon._dataEvent
        with ev:
            count, stamp = ev.count, ev.stamp
            data = self._mon.get_all_data()
        return count, stamp, data

    def _watched(self):
        """The real-time monitor motion is watched through, or None (10 Hz secondary only)."""
        rt = self._rt
        return None if rt is None or self._rt_distrusted else rt

    def _snapshot(self):
        """(sample token, arrival stamp, data) of the stream motion is watched through.

        The token is ``("rt", n)`` for real-time packets, ``("sec", n)`` for
        secondary messages; :meth:`_next_status` takes it back.
        """
        rt = self._watched()
        if rt is None:
            count, stamp, data = self._secondary_snapshot()
            return ("sec", count), stamp, data
        with rt.cond:
            return ("rt", rt.count), rt.stamp, rt.latest

    def _status_from(self, data, stamp) -> RobotStatus:
        return decode_status(data, stamp, self._mon._parser.mode_data_size, self.host)

    def _combined(self, sample, rt_stamp) -> RobotStatus:
        """The latest secondary state, with joints, pose, modes and program state from real-time ``sample``."""
        count, stamp, data = self._secondary_snapshot()
        cached = self._base
        if cached is not None and cached[0] == count:
            base = cached[1]
        else:
            base = self._status_from(data, stamp)
            self._base = (count, base)
            if sample is not None:
                self._compare_program_state(base, sample)
        if sample is None:
            return base
        running = sample.program_running if self._fast_program_state() else None
        return replace(
            base,
            joints=sample.joints, joint_speeds=sample.joint_speeds, tcp_pose=sample.tcp_pose,
            robot_mode=sample.robot_mode, safety_mode=sample.safety_mode,
            emergency_stopped=base.emergency_stopped or sample.safety_mode in EMERGENCY_SAFETY_MODES,
            protective_stopped=base.protective_stopped or sample.safety_mode == PROTECTIVE_SAFETY_MODE,
            program_running=base.program_running if running is None else running,
            # RobotModeData says "paused" only while nothing runs: a running program makes a (≤ 0.1 s old) paused flag moot
            program_paused=base.program_paused and not running,
            speed_scaling=sample.speed_scaling,
            data_age=time.monotonic() - rt_stamp,
        )

    def _compare_program_state(self, base, sample):
        """Stop watching the real-time stream once its program state contradicts RobotModeData 3 messages in a row.

        Either the field means something else on this controller, or the
        stream lags (a congested connection): in both cases the link goes
        on with the 10 Hz secondary stream alone, one consistent source.
        """
        if sample.program_running is None or self._rt_distrusted:
            return
        if sample.program_running != base.program_running:
            self._rt_disagreements += 1
            if self._rt_disagreements >= 3:
                self._rt_distrusted = True
                log.debug("the real-time stream of %s contradicts RobotModeData; watching 10 Hz only", self.host)
        else:
            self._rt_disagreements = 0

    def _fast_program_state(self) -> bool:
        """True when the real-time stream's program state tells whether a program runs (see realtime.py)."""
        rt = self._rt
        return rt is not None and rt.latest is not None and rt.latest.program_state is not None \
            and not self._rt_distrusted

    def _observable_program(self) -> float:
        """Shortest program [s] whose run the state streams are sure to show (used without KEY messages)."""
        if self._fast_program_state() and self._rt.period:
            return REST_SAMPLES * self._rt.period
        return MIN_OBSERVABLE_PROGRAM

    def status(self) -> RobotStatus:
        """The latest state (however old: see ``data_age``).

        With a real-time stream (125 Hz CB3, 500 Hz e-Series) joints, TCP
        pose, modes and the program state come from its latest packet, the
        flags and the speed slider from the 10 Hz secondary stream.

        Raises
        ------
        ConnectionFailure
            The link is closed or no state was ever received.
        """
        count, stamp, data = self._secondary_snapshot()
        if self._closed or count == 0:
            raise self._lost() or ConnectionFailure(f"No robot state from {self.host} yet.")
        rt = self._watched()
        if rt is None:
            return self._status_from(data, stamp)
        with rt.cond:
            rt_stamp, sample = rt.stamp, rt.latest
        return self._combined(sample, rt_stamp or stamp)

    def _fresh_status(self) -> RobotStatus:
        """The latest state, or ConnectionFailure when the link is lost or a stream is stale."""
        lost = self._lost()
        if lost:
            raise lost
        count, stamp, data = self._secondary_snapshot()
        if count == 0 or time.monotonic() - stamp > self.stale_after or self._mon._dataEvent.lagging:
            raise self._stale(stamp)
        rt = self._watched()
        if rt is None:
            return self._status_from(data, stamp)
        with rt.cond:
            rt_stamp, sample = rt.stamp, rt.latest
        if sample is None or time.monotonic() - rt_stamp > self.stale_after:
            raise self._stale(rt_stamp, rt.port)
        return self._combined(sample, rt_stamp)

    def _stale(self, stamp, port=None) -> ConnectionFailure:
        age = time.monotonic() - stamp if stamp else float("inf")
        lagging = None if port else self._mon._dataEvent.lagging
        port = port or self.ports.secondary
        if lagging and age <= self.stale_after:
            return ConnectionFailure(
                f"The robot state from {self.host}:{port} arrives every {lagging:.2f} s instead of every 0.1 s, "
                f"so it lags further behind the controller with every message; the data is stale.")
        return ConnectionFailure(
            f"No new robot state from {self.host}:{port} for {age:.2f} s; the data is stale."
        )

    def _next_status(self, after):
        """Wait for a sample newer than token ``after`` (from :meth:`_snapshot`); (status, token).

        Samples are real-time packets while that stream is watched (and the
        secondary stream must stay fresh too), else secondary state
        messages; a token of the other source (the link stopped trusting
        the real-time stream) means "the next new sample".  Raises
        ConnectionFailure when the link is lost or either stream sent no
        *new* state (controller time moving on) for :attr:`stale_after` s.
        """
        source, number = after
        rt = self._watched()
        if rt is None:
            if source != "sec":
                number = self._secondary_snapshot()[0]
            st, count = self._next_secondary(number)
            return st, ("sec", count)
        if source != "rt":
            number = rt.count
        with rt.cond:
            self._await_sample(rt.cond, lambda: rt.count, number, lambda: self._stale(rt.stamp, rt.port))
            count, stamp, sample = rt.count, rt.stamp, rt.latest
        now = time.monotonic()
        if now - stamp > self.stale_after:
            raise self._stale(stamp, rt.port)
        sec_stamp = self._mon._dataEvent.stamp
        if sec_stamp is None or now - sec_stamp > self.stale_after or self._mon._dataEvent.lagging:
            raise self._stale(sec_stamp)
        st = self._combined(sample, stamp)
        if self._rt_distrusted:          # this very sample made the link stop trusting the stream
            return self._next_status(("rt", count))
        return st, ("rt", count)

    def _await_sample(self, cond, count, after, stale):
        """With ``cond`` held: wait until ``count()`` > ``after``; raise when lost or after :attr:`stale_after` s."""
        deadline = time.monotonic() + self.stale_after
        while count() <= after:
            lost = self._lost()
            if lost:
                raise lost
            left = deadline - time.monotonic()
            if left <= 0:
                raise stale()
            cond.wait(min(left, 0.1))

    def _next_secondary(self, after: int):
        ev = self._mon._dataEvent
        with ev:
            self._await_sample(ev, lambda: ev.count, after, lambda: self._stale(ev.stamp))
            count, stamp = ev.count, ev.stamp
            data = self._mon.get_all_data()
        if time.monotonic() - stamp > self.stale_after or ev.lagging:
            raise self._stale(stamp)
        return self._status_from(data, stamp), count

    def check_ready(self, allow_program=False) -> RobotStatus:
        """Raise unless the robot may move now; returns the status checked.

        Ready means: fresh data, robot mode RUNNING with the RobotModeData
        flags agreeing (arm connected, power on), safety mode NORMAL or
        REDUCED, no protective or emergency stop, on e-Series Remote control
        (dashboard ``is in remote control``; asked before the first program
        and whenever the connection to 30002 was lost), the real robot enabled
        (not PolyScope's simulation mode, unless :attr:`allow_simulation`),
        no program paused, (unless ``allow_program``) no program running,
        and no other ur3dq process of this machine driving the controller.
        Nothing is ever sent to the controller by this check: a program the
        operator or another client runs is named in the error, never
        stopped.

        A paused flag with no program running is cross-checked with the
        dashboard's ``programState`` (CB3 controllers were seen reporting
        "paused" while idle, python-urx #30): when the dashboard says
        STOPPED the robot counts as ready and :attr:`warnings` says so.

        Raises
        ------
        ConnectionFailure
            The link is lost or the data is stale.
        RobotNotReady
            Naming the state; ``.state`` holds it (e.g. ``"PROTECTIVE_STOP"``,
            ``"PROGRAM_RUNNING"``, ``"SIMULATION"``, ``"BUSY"``).
        """
        st = self._fresh_status()
        problem = st.problem
        if problem is not None and problem[0] == "PROGRAM_PAUSED":
            if not st.program_running:
                problem = self._paused_cross_check()
            else:
                problem = ("PROGRAM_PAUSED",
                           f"a program is paused on the controller, still stopping ({self._program_state_text()}); "
                           f"stop it on the pendant (or let it finish) before ur3dq moves the arm")
        if problem is None and not self._lock.held:
            holder = self._lock.holder()
            if holder is not None:
                problem = ("BUSY", f"another ur3dq process (pid {holder.get('pid', '?')}, "
                                   f"'{holder.get('command', 'ur3dq')}') is driving this controller")
        if problem is None and st.program_running and not allow_program:
            if self.our_program_running():
                problem = ("PROGRAM_RUNNING", "a program ur3dq sent is still running")
            else:
                problem = ("PROGRAM_RUNNING",
                           f"a program that this ur3dq did not send is running on the controller "
                           f"({self._program_state_text()}); ur3dq does not interrupt it")
        if problem is None and self.eseries and not (self._remote_ok and not self._script_dropped()):
            if self.control_mode() == "local":
                raise self._local_control_refusal()
            self._remote_ok = True
        if problem is None and not st.real_robot_enabled and not self.allow_simulation:
            problem = ("SIMULATION", "the controller is in simulation mode, so the real arm would not move "
                                     "(switch to the real robot on the pendant, or confirm the simulation)")
        if problem is not None:
            state, text = problem
            raise RobotNotReady(f"The robot is not ready: {text} ({st.state}).", state=state)
        return st

    def _program_state_text(self) -> str:
        """The dashboard's ``programState`` reply, for messages (never raises)."""
        try:
            reply = self.dashboard("programState", timeout=1.0)
        except Exception:
            return "the dashboard did not say which program"
        return f"dashboard programState: {reply}"

    def _paused_cross_check(self):
        """RobotModeData says paused, nothing runs: ask the dashboard. None = trust 'STOPPED'."""
        try:
            reply = self.dashboard("programState", timeout=1.0)
        except Exception:
            return ("PROGRAM_PAUSED", "the controller reports a paused program and the dashboard did not answer "
                                      "to confirm it; press Stop on the pendant, then run again")
        if reply.upper().startswith("STOPPED"):
            note = (f"The controller's state says a program is paused, but the dashboard says {reply!r} and no "
                    f"program runs; ur3dq trusts the dashboard (a known CB3 quirk, python-urx #30).")
            if note not in self.warnings:
                self.warnings.append(note)
            return None
        return ("PROGRAM_PAUSED", f"a program is paused on the controller (dashboard programState: {reply}); "
                                  f"stop it on the pendant (or let it finish) before ur3dq moves the arm")

    def joints(self) -> np.ndarray:
        """Actual joint angles (rad), ndarray (6,); ConnectionFailure if stale."""
        return self._fresh_status().joints

    def tcp_pose(self) -> np.ndarray:
        """The TCP pose as reported ``[x, y, z, rx, ry, rz]`` (m, rad), ndarray (6,)."""
        pose = self._fresh_status().tcp_pose
        if pose is None:
            raise ConnectionFailure(f"The controller at {self.host} does not report a TCP pose.")
        return pose

    def wait_still(self, timeout=5.0, speed_tolerance=1e-3, rest_tolerance=REST_TOLERANCE, min_span=0.0) -> np.ndarray:
        """Wait until no program runs and the joints rest; returns the joints (rad).

        "At rest" means at least :data:`REST_SAMPLES` consecutive samples
        (real-time packets when that stream is watched: 16 ms on CB3, 4 ms
        on e-Series; else 10 Hz state messages), covering at least
        ``min_span`` s, with no program running, every joint's mean speed
        over them below ``speed_tolerance`` rad/s (no single sample above
        :data:`REST_SPEED_SPIKE` times that: speed noise of a 500 Hz stream
        averages, motion does not) and every joint within
        ``rest_tolerance`` rad (default 1e-4) of its mean over them.  The returned joints are
        that mean: encoder noise (σ ≈ 1e-5 rad) averages down instead of
        failing the test (``record`` asks for 0.2 s, i.e. 25 or 100
        packets).  A joint creeping at 1e-3 rad/s moves 2e-4 rad in 0.2 s
        and is not at rest.  The sample in which this link's last program
        was seen ending counts as the window's first when no newer one has
        arrived since.

        Raises
        ------
        RobotNotReady
            Still moving after ``timeout`` s (state ``"MOVING"``).
        ConnectionFailure
            Stale data or lost connection.
        """
        deadline = time.monotonic() + timeout
        count = self._snapshot()[0]
        window = []                     # (arrival, joints, speeds) of consecutive samples with nothing running
        spike = REST_SPEED_SPIKE * speed_tolerance

        def calm(status):
            return not status.program_running and float(np.max(np.abs(status.joint_speeds))) < spike

        ended = self._ended
        if ended is not None and ended[0] == count and time.monotonic() - ended[2] <= self.stale_after:
            st = ended[1]     # the sample in which our program was seen ending is the latest: it counts
            if calm(st):
                window = [(ended[2], st.joints, st.joint_speeds)]
        while True:
            st, count = self._next_status(count)
            now = time.monotonic()
            window = [*window, (now, st.joints, st.joint_speeds)] if calm(st) else []
            while len(window) >= REST_SAMPLES and window[-1][0] - window[0][0] >= min_span:
                stack = np.asarray([q for _, q, _ in window])
                mean = stack[0] + (stack - stack[0]).mean(axis=0)     # exactly stack[0] when all agree
                speed = np.abs(np.mean([qd for _, _, qd in window], axis=0))
                if float(np.max(np.abs(stack - mean))) <= rest_tolerance and float(np.max(speed)) < speed_tolerance:
                    return mean
                window.pop(0)   # the oldest sample moved too much: slide on
                if len(window) < REST_SAMPLES or window[-1][0] - window[0][0] < min_span:
                    break
            if time.monotonic() > deadline:
                raise RobotNotReady(
                    f"The robot did not come to rest within {timeout:g} s ({st.state}).", state="MOVING"
                )

    # ---- which arm
    def identity(self, refresh=False):
        """What the controller says it is (:class:`ur3dq.identity.ControllerIdentity`).

        Sources: the dashboard's ``get robot model`` and ``PolyscopeVersion``
        (series), ConfigurationData's robot type and KinematicsInfo's DH
        from the state stream (kept from the first message that had them).
        Never raises; a source that does not answer is left out.
        """
        if self._identity is not None and not refresh:
            return self._identity
        from ur3dq.identity import identify

        static = dict(self._mon._parser.static)
        eseries = static.get("eseries")
        model_reply = None
        try:
            version = self.dashboard("PolyscopeVersion", timeout=1.0)
            m = re.search(r"(\d+)\.(\d+)", version)
            if m and "could not understand" not in version.lower():
                eseries = int(m.group(1)) >= 5
            model_reply = self.dashboard("get robot model", timeout=1.0)
        except (ConnectionFailure, UsageError) as exc:
            log.debug("dashboard identity of %s: %s", self.host, exc)
        conf = static.get("configuration") or {}
        kin = static.get("kinematics") or {}
        self._identity = identify(model_reply, conf.get("robot_type"), kin.get("d"), eseries)
        return self._identity

    def calibration(self):
        """The arm's own kinematics from KinematicsInfo, or None when the controller has not sent it.

        Returns a :class:`ur3dq.calibrated.CalibratedRobot` of :attr:`robot`
        with the full calibrated DH table and the six checksums as its
        identity (``is_nominal`` when the table is exactly the nominal one)
        and KinematicsInfo's calibration_status as ``status``.  The controller
        sends KinematicsInfo in its first state message and when it changes;
        the link keeps the latest.
        """
        from ur3dq.calibrated import calibrated_robot

        kin = self._mon._parser.static.get("kinematics")
        if not kin:
            return None
        return calibrated_robot(self.robot, kin["theta"], kin["a"], kin["d"], kin["alpha"], checksums=kin["checksum"],
                                status=kin.get("status"))

    def verify_model(self, robot=None, source=None):
        """Make sure the arm is the model ur3dq computes with; returns the FK gap [m].

        Parameters
        ----------
        robot : str or Robot, optional
            The model required (a pose file's, or ``--robot``).  None: the
            controller's model (:meth:`identity`), else :attr:`robot`.
        source : str, optional
            Where ``robot`` came from, for the message (``"taught.ur3dq"``,
            ``"--robot"``).

        The model is then cross-checked: ur3dq's forward kinematics of the
        reported joints (with the reported TCP offset) must lie within
        :func:`ur3dq.identity.fk_gap_limit` of the controller's own TCP
        pose (10 mm on a UR3; calibration alone explains a few mm).
        :attr:`robot` is set to the verified model.

        Raises
        ------
        UsageError
            The controller is another model, contradicts itself, or the FK
            gap is above the limit (exit code 2; nothing was sent).
        """
        from ur3dq.identity import fk_gap, fk_gap_limit

        ident = self.identity()
        if ident.conflict:
            raise UsageError(f"Cannot tell which arm is at {self.host}: {ident.conflict}.")
        wanted = None if robot is None else get_robot(robot)
        if wanted is not None and ident.model is not None and wanted.name != ident.model:
            where = f" ({source})" if source else ""
            raise UsageError(
                f"The controller at {self.host} is a {ident.model} ({ident.evidence}), but ur3dq was asked to "
                f"drive a {wanted.name}{where}; poses of one model cannot be replayed on another.")
        model = wanted or (get_robot(ident.model) if ident.model else self.robot)
        st = self._fresh_status()
        if st.tcp_pose is not None:
            gap = fk_gap(st.joints, st.tcp_pose, model, st.tcp_offset)
            limit = fk_gap_limit(model)
            if gap > limit:
                raise UsageError(
                    f"ur3dq's {model.name} kinematics put the TCP {gap * 1000:.1f} mm from where the controller "
                    f"at {self.host} reports it (at most {limit * 1000:.0f} mm is calibration): the arm is "
                    f"probably not a {model.name}, or its TCP offset is not what the controller reports.")
        else:
            gap = float("nan")
        self.robot = model
        return gap

    # ---- whose program
    def _owned(self, program: str):
        """Give ``program`` this link's unique name: ``(name, text)``.

        A ``def NAME():`` program is renamed ``NAME_<tag>_<n>``; anything
        else is wrapped in ``def ur3dq_<tag>_<n>(): … end``.  The controller
        reports that name when the program starts and stops (primary port
        KEY messages), which is how the link knows a program is its own.
        """
        self._sent += 1
        lines = program.strip("\n").split("\n")
        m = re.match(r"^\s*def\s+([A-Za-z_][A-Za-z0-9_]*)\s*\(\s*\)\s*:\s*$", lines[0])
        if m and lines[-1].strip() == "end":
            name = f"{m.group(1)}_{self._tag}_{self._sent}"
            body = lines[1:-1]
        else:
            name = f"ur3dq_{self._tag}_{self._sent}"
            body = lines
        return name, "\n".join([f"def {name}():", *body, "end"]) + "\n"

    def _keys(self) -> bool:
        """True when the controller's KEY messages tell which program runs."""
        pm = self._primary
        return pm is not None and pm.alive and pm.keys_seen

    def our_program_running(self) -> bool:
        """True while a program this link sent may be running (so ``stopj`` stops only our work).

        With the controller's KEY messages: our program's STARTED arrived and
        neither its STOPPED nor another program's STARTED since, or it was
        sent within :data:`START_WINDOW` s and has not started yet, or its
        STARTED is late while no other program is named running and the
        state stream shows a program running (a slow primary stream: the
        program that runs is ours).  Without them: sent and not yet seen
        ending in the state stream.
        """
        own = self._own
        if own is None or own["ended"]:
            return False
        name = own["name"]
        pm = self._primary
        if pm is not None and pm.alive and (pm.keys_seen or pm.started(name)):
            if pm.stopped(name):
                return False
            if pm.started(name):
                return pm.running_name == name
            if time.monotonic() - own["sent_at"] <= START_WINDOW:
                return True
            if pm.running_name is not None:
                return False       # another program is named running, and ours never started
        try:
            st = self.status()
        except ConnectionFailure:
            return True        # cannot tell: our program may be moving the arm
        if own["seen_running"]:
            return st.program_running
        return st.program_running or time.monotonic() - own["sent_at"] <= START_WINDOW

    def _idle_after_own_motion(self) -> bool:
        """This link has sent motion before and no program but ours can be running now (a stopj then
        aborts nobody's work).

        With KEY messages: True unless they name another program running.
        Without them: False when the fresh state shows a program running; True when the state shows no
        program, or is too old to tell (older than :attr:`stale_after`, or
        none at all): the last thing this link knows of is its own motion,
        so a stale "running" counts as ours.  False before this link's
        first motion.
        """
        own = self._own
        if own is None:
            return False
        pm = self._primary
        if pm is not None and pm.alive and pm.keys_seen:
            # the KEY messages name what runs: no other program named means none but ours can be, whatever
            # a state message (on another socket, perhaps behind) still says; in doubt after our own motion,
            # stop (a starved stream on 3.4: our STOPPED came while the state still said "running")
            return pm.running_name in (None, own["name"])
        try:
            st = self.status()
        except ConnectionFailure:
            return True
        return not st.program_running or st.data_age > self.stale_after

    # ---- control mode (e-Series) and the script channel
    def control_mode(self) -> str:
        """``"remote"``, ``"local"``, ``"n/a"`` (CB3: no such mode) or ``"unknown"``.

        Asked from the dashboard (``is in remote control``, PolyScope 5.6+)
        each call; ``"unknown"`` below 5.6 or when the dashboard does not
        answer.  In Local control an e-Series runs no program sent over the
        network, while every reading port keeps streaming.
        """
        if not self.eseries:
            return "n/a"
        try:
            reply = self.dashboard("is in remote control", timeout=1.0).strip().lower()
        except (ConnectionFailure, UsageError):
            return "unknown"
        return {"true": "remote", "false": "local"}.get(reply, "unknown")

    def _local_control_refusal(self, what=None) -> RobotNotReady:
        why = ("the pendant is in Local control, so the controller accepts no program from ur3dq" if what is None
               else f"{what} without running the program, so the pendant is probably in Local control")
        error = RobotNotReady(f"The robot is not ready: {why}; {LOCAL_CONTROL_ADVICE}.", state="LOCAL_CONTROL")
        error.advice = LOCAL_CONTROL_ADVICE
        return error

    def _script_channel(self):
        """The open connection programs go to: urx's reader itself on CB3, port 30002 on e-Series."""
        if self.ports.script == self.ports.secondary:
            return self._mon
        if self._script is not None and self._script.is_alive():
            return self._script
        if self._script is not None:
            self._script.close()
            self._script = None
            self._remote_ok = False
        try:
            self._script = open_script_channel(self.host, self.ports.script, 1.0)
        except ConnectionFailure as exc:
            raise self._local_control_refusal(f"port {self.ports.script} could not be opened ({exc})") from None
        return self._script

    def _script_dropped(self) -> bool:
        """True when the e-Series script connection that carried our program has been closed."""
        return self._script is not None and not self._script.is_alive()

    # ---- sending
    def _send(self, program: str):
        text = program if program.endswith("\n") else program + "\n"
        try:
            data = text.encode("ascii")
        except UnicodeEncodeError:
            raise UsageError("a URScript program must be ASCII text.") from None
        if "\x00" in text:
            raise UsageError("a URScript program must not contain NUL characters.")
        lost = self._lost()
        if lost:
            raise lost
        channel = self._script_channel()
        try:
            channel.send_now(data)
        except OSError as exc:
            if self.ports.script != self.ports.secondary:
                raise self._local_control_refusal(f"the connection to port {self.ports.script} failed "
                                                  f"({exc.strerror or exc})") from None
            raise ConnectionFailure(
                f"Cannot send to {self.host}:{self.ports.script}: {exc.strerror or exc}."
            ) from None
        log.debug("sent to %s: %s", self.host, text.rstrip())

    def _send_own(self, program: str, expected=None) -> str:
        """Claim the controller, name ``program`` as ours, send it; returns its name."""
        self._lock.acquire()              # RobotNotReady BUSY when another ur3dq drives it
        name, text = self._owned(program)
        observable = self._observable_program()
        if expected is not None and not self._keys() and expected < observable:
            pad = format_number(observable - float(expected))
            text = text[: -len("end\n")] + f"sleep({pad})\nend\n"
        before = time.monotonic()
        self._own = {"name": name, "sent_at": before, "before_send": before, "seen_running": False, "ended": False}
        self._send(text)
        self._own["sent_at"] = time.monotonic()
        return name

    def send_program(self, text: str, check=True):
        """Send a URScript program (e.g. a blended path ``def ...: ... end``) as ur3dq's own.

        With ``check`` (default) :meth:`check_ready` runs first.  Completion
        is not awaited; watch :meth:`status` (``program_running``).  The
        program is renamed (see :meth:`_owned`) so that :meth:`stopj` knows
        it is ours.  Returns its name.
        """
        if not isinstance(text, str) or not text.strip():
            raise UsageError("a URScript program must be non-empty text.")
        if not text.isascii() or "\x00" in text:
            raise UsageError("a URScript program must be ASCII text without NUL characters.")
        if check:
            self.check_ready()
        return self._send_own(text)

    def stopj(self, acc=2.0, force=False) -> bool:
        """Stop ur3dq's own program with ``stopj(acc)``; never raises.  True if it was sent
        (now, or already for the last program this link sent).

        Sent while a program this link started may be running
        (:meth:`our_program_running`), or after this link's own motion while
        no program runs at all (Ctrl-C between two moves still sends it; it
        aborts nobody's work).  Never before this link's first motion and
        never into a program that is not ours, so a refusal never aborts the
        operator's or another client's program.  ``force=True`` sends it
        regardless.  Tries urx's socket first; if
        that is gone, a fresh short connection to port 30002 (1 s timeout).
        """
        own = self._own
        if not force and own is not None and own.get("stop_sent"):
            return True               # already stopped (idempotent: the failure path that sent it said so)
        if not force and not self.our_program_running() and not self._idle_after_own_motion():
            log.debug("stopj not sent to %s: no program of this ur3dq is running", self.host)
            return False
        if own is not None:
            own["ended"] = True
            own["stop_sent"] = True
        try:
            program = f"stopj({format_number(acc if acc and acc > 0 else 2.0)})\n"
        except Exception:
            program = "stopj(2.0)\n"
        try:
            channel = self._mon if self.ports.script == self.ports.secondary else self._script
            # a link that lost any channel may be facing a reset it has not read yet on this socket too
            if not self._closed and channel is not None and channel.is_alive() and self._lost() is None:
                channel.send_now(program.encode("ascii"))
                log.debug("sent to %s: %s", self.host, program.rstrip())
                return True
        except Exception as exc:
            log.debug("stopj on the open socket failed: %r", exc)
        try:
            send_once(self.host, program.encode("ascii"), timeout=1.0)
            log.debug("sent to %s on a new connection: %s", self.host, program.rstrip())
            return True
        except Exception as exc:
            log.debug("stopj on a new connection failed: %r", exc)
            return False

    def set_tcp(self, pose6, timeout=2.0):
        """Set the controller's active TCP offset ``[x, y, z, rx, ry, rz]`` (m, rad).

        Waits until the controller reports the new offset (software ≥ 3.2)
        and the one-line program has ended.

        Raises
        ------
        ConnectionFailure
            The controller did not confirm within ``timeout`` s.
        """
        t = finite_vector(pose6, 6, "a TCP offset")
        self.check_ready()
        self._send_own(f"set_tcp(p[{','.join(format_number(x) for x in t)}])")
        deadline = time.monotonic() + timeout
        count = self._snapshot()[0]
        while True:
            st, count = self._next_status(count)
            confirmed = st.tcp_offset is None or np.allclose(st.tcp_offset, t, rtol=0, atol=1e-9)
            if confirmed and not st.program_running:
                return
            if time.monotonic() > deadline:
                raise ConnectionFailure(
                    f"The controller at {self.host} did not confirm the TCP offset within {timeout:g} s."
                )

    # ---- digital I/O
    def set_digital_output(self, number, value, tool=False, timeout=2.0) -> float:
        """Set standard digital output ``number`` (0-7), or tool output (0-1) with ``tool``, and wait for it.

        Sends ``set_standard_digital_out(n, True)`` (``set_tool_digital_out``
        with ``tool``) as ur3dq's own one-line program, after
        :meth:`check_ready` (so the rules of motion apply: ready robot, no
        foreign program, e-Series Remote control), then waits until the
        state stream shows the output at ``value`` with no program running
        (and, when the controller sends KEY messages, the program reported
        ended, so an output that already had the value is not taken for
        done before the program ran).

        Returns
        -------
        float
            Seconds from sending until the state showed it.

        Raises
        ------
        UsageError
            ``number`` out of range, ``value`` not a bool / 0 / 1, ``timeout`` not a positive number.
        RobotNotReady
            Not ready (nothing was sent).
        ConnectionFailure
            Stale data or lost connection, the controller rejected the
            program, or the state did not show the output within ``timeout`` s.
        """
        bit = io_bit(number, tool)
        flag = _io_value(value, "a digital output")
        timeout = _io_timeout(timeout, positive=True)
        what = f"{'tool' if tool else 'standard'} digital output {int(number)}"
        self.check_ready()
        name = self._send_own(digital_out_call(number, flag, tool))
        started = self._own["before_send"]
        deadline = self._own["sent_at"] + timeout
        pm = self._primary
        count = self._snapshot()[0]
        while True:
            st, count = self._next_status(count)
            now = time.monotonic()
            shown = bool(st.digital_outputs >> bit & 1) == flag
            keys = pm is not None and pm.alive and (pm.keys_seen or pm.started(name))
            if shown and not st.program_running and (not keys or pm.stopped(name)):
                self._own["ended"] = True
                return now - started
            rejected = self._rejection(name, started)
            if rejected:
                raise ConnectionFailure(f"The controller at {self.host} rejected setting {what} to "
                                        f"{int(flag)}: {rejected}.")
            if now > deadline:
                raise ConnectionFailure(
                    f"The controller at {self.host} did not show {what} at {int(flag)} within {timeout:g} s "
                    f"of sending the program that sets it ({st.state}).")

    def wait_digital_input(self, number, value, timeout, on_tick=None) -> bool:
        """Wait until the state stream shows standard digital input ``number`` (0-7) at ``value``.

        Nothing is sent.  Each state examined (the latest at once, then
        every new one: real-time packets when that stream is watched, the
        inputs themselves come from the 10 Hz MasterboardData) is passed to
        ``on_tick(status)`` first, which may raise to end the wait (a robot
        that stopped, Ctrl-C).

        Parameters
        ----------
        number : int
            Standard input 0-7.
        value : bool or 0/1
        timeout : float
            Seconds (>= 0; 0 checks the latest state once).
        on_tick : callable, optional

        Returns
        -------
        bool
            True as soon as a state shows the input at ``value``, False when
            ``timeout`` s passed without.

        Raises
        ------
        UsageError
            Bad ``number``, ``value``, ``timeout`` or ``on_tick``.
        ConnectionFailure
            Stale data or lost connection (as every wait of this link).
        """
        bit = io_bit(number)
        flag = _io_value(value, "a digital input")
        timeout = _io_timeout(timeout, positive=False)
        if on_tick is not None and not callable(on_tick):
            raise UsageError(f"on_tick must be callable, not {on_tick!r}.")
        count = self._snapshot()[0]
        st = self._fresh_status()
        deadline = time.monotonic() + timeout
        while True:
            if on_tick is not None:
                on_tick(st)
            if bool(st.digital_inputs >> bit & 1) == flag:
                return True
            if time.monotonic() >= deadline:
                return False
            st, count = self._next_status(count)

    def dashboard(self, command, timeout=2.0) -> str:
        """Send one dashboard command (port 29999) and return the reply line.

        E.g. ``robotmode`` → ``"Robotmode: RUNNING"``, ``safetymode``,
        ``PolyscopeVersion``.  Refuses ``unlock protective stop``, ``close
        safety popup`` and ``restart safety`` (UsageError).

        Raises
        ------
        ConnectionFailure
            No dashboard server or no reply within ``timeout`` s.
        """
        return dashboard(self.host, command, timeout)

    # ---- motion
    def movej(self, q, acc, vel, timeout=None, on_progress=None) -> np.ndarray:
        """Move to joints ``q`` (rad) with ``movej`` and wait until it has arrived.

        A thin use of :meth:`run_program` (the same monitoring), with the
        target joints as the completion condition.

        Parameters
        ----------
        q : array_like, shape (6,)
            Target joints (rad), within the model's joint limits.
        acc, vel : float
            Leading-joint acceleration (rad/s²) and speed (rad/s), positive
            and within the model's limits.
        timeout : float, optional
            Seconds of motion time (wall time scaled by the controller's
            reported speed); default ``1.5·T + 1.5 s`` with ``T`` the
            trapezoid duration of the largest joint change.
        on_progress : callable, optional
            ``on_progress(fraction, joints)`` after each state message;
            ``fraction`` in [0, 1] of the largest joint change covered.

        Returns
        -------
        ndarray, shape (6,)
            The actual joints at the end (within :attr:`tolerance` of ``q``).

        Raises
        ------
        RobotNotReady
            Not ready before the move, or a protective/emergency stop or
            mode change during it (``stopj`` sent), or the move stopped short.
        ConnectionFailure
            Stale data, lost connection, the program never started, or the
            move did not finish in time (``stopj`` attempted).
        KeyboardInterrupt
            Re-raised after ``stopj`` was sent.
        """
        target = self._check_target(q, "a joint target")
        acc, vel = float(acc), float(vel)
        vmax = float(np.max(self.robot.max_joint_speed))
        amax = float(np.max(self.robot.max_joint_acc))
        if not (math.isfinite(vel) and 0 < vel <= vmax):
            raise UsageError(f"speed {vel!r} rad/s is not in (0, {vmax:g}] for the {self.robot.name}.")
        if not (math.isfinite(acc) and 0 < acc <= amax):
            raise UsageError(f"acceleration {acc!r} rad/s² is not in (0, {amax:g}] for the {self.robot.name}.")

        st = self.check_ready()
        span = float(np.max(np.abs(target - st.joints)))
        progress = None
        if on_progress is not None:
            def progress(status, _elapsed, _expected):
                dist = float(np.max(np.abs(target - status.joints)))
                on_progress(1.0 if span <= 0 else min(1.0, max(0.0, 1.0 - dist / span)), status.joints.copy())
        return self._watch(movej_program(target, acc, vel), trapezoid_duration(span, vel, acc), st,
                           target=target, timeout=timeout, progress=progress,
                           noun="move", name="the movej").joints

    def run_program(self, text, expected_duration, on_progress=None, timeout=None, target=None) -> RobotStatus:
        """Send a URScript program and watch it until it has ended, safely.

        The same monitoring as :meth:`movej` (which uses this method's
        machinery): :meth:`check_ready` first; after sending, the program
        must be seen running within :data:`START_WINDOW` s and then seen not
        running; every state message is checked for a protective or
        emergency stop or a robot mode other than RUNNING.

        Parameters
        ----------
        text : str
            The program, e.g. a blended path ``def ur3dq_path(): … end``
            (ASCII, non-empty).
        expected_duration : float
            Seconds the program should take at 100 % speed (for a path of
            moves an upper bound such as the sum of their trapezoids).  The
            default timeout is ``1.5·expected + START_WINDOW`` of motion time.
        on_progress : callable, optional
            ``on_progress(fraction, joints)`` after each state message while
            the program runs; ``fraction`` = elapsed / expected time, in
            [0, 1]; ``joints`` ndarray (6,) [rad].
        timeout : float, optional
            Seconds from sending; overrides the default.
        target : array_like, shape (6,), optional
            Joints [rad] the program must end at (within :attr:`tolerance`);
            a program that ends elsewhere is a RobotNotReady
            (``"STOPPED_SHORT"``).  Without it the end of the program is
            enough.

        Returns
        -------
        RobotStatus
            The first state after the end (joints at ``target`` if given).

        Raises
        ------
        RobotNotReady
            Not ready before sending, or a protective/emergency stop or mode
            change while running (``stopj`` sent), or ended short of
            ``target``.
        ConnectionFailure
            Stale data, lost connection, no start within
            :data:`START_WINDOW`, or not finished within the timeout
            (``stopj`` attempted).
        KeyboardInterrupt
            Re-raised after ``stopj`` was sent.
        """
        if not isinstance(text, str) or not text.strip():
            raise UsageError("a URScript program must be non-empty text.")
        if not text.isascii() or "\x00" in text:
            raise UsageError("a URScript program must be ASCII text without NUL characters.")
        expected = float(expected_duration)
        if not (math.isfinite(expected) and expected >= 0):
            raise UsageError(f"the expected duration must be a non-negative number of seconds, not {expected_duration!r}.")
        goal = None if target is None else self._check_target(target, "the program's final joints")
        st = self.check_ready()
        progress = None
        if on_progress is not None:
            def progress(status, elapsed, scaled):
                on_progress(1.0 if scaled <= 0 else min(1.0, max(0.0, elapsed / scaled)), status.joints.copy())
        return self._watch(text, expected, st, target=goal, timeout=timeout, progress=progress,
                           noun="program", name="the program")

    def _check_target(self, q, what) -> np.ndarray:
        target = finite_vector(q, 6, what)
        lim = np.asarray(self.robot.joint_limits, dtype=float)
        outside = [i for i in range(6) if not lim[i, 0] <= target[i] <= lim[i, 1]]
        if outside:
            i = outside[0]
            raise UsageError(
                f"joint {i + 1} target {float(target[i])!r} rad is outside the {self.robot.name} range "
                f"[{float(lim[i, 0])!r}, {float(lim[i, 1])!r}]."
            )
        return target

    def _watch(self, program, expected, st, *, target, timeout, progress, noun, name) -> RobotStatus:
        """Send ``program`` (the robot was ready in ``st``) as ours and watch it to its end.

        Completion is honest: the program must be seen **started** (its KEY
        message, or ``program_running`` in the state stream) and then
        **ended** (its STOPPED KEY message, or ``program_running`` false
        after it was seen true), and the joints must be within
        :attr:`tolerance` of ``target`` (6,) when given.  A move already at
        its target is no exception: it is finished only after its program
        ran.

        Time: ``expected`` [s] is the duration at 100 %.  The budget runs on
        *motion time*, the wall time scaled by the speed the controller
        reports for each interval (:attr:`RobotStatus.effective_speed`:
        the slider times the controller's speed scaling, e.g. REDUCED mode),
        so lowering the slider mid-move is never a timeout; the move fails
        when its motion time exceeds ``1.5·expected + START_WINDOW`` (or
        ``timeout``).  A stall (the controller reports full speed but the
        arm does not progress) therefore still fails, within
        ``0.5·expected + START_WINDOW`` s of the planned end.
        ``progress(status, motion_time, expected)`` after each state.
        Every exception (also KeyboardInterrupt) after the program was sent
        sends ``stopj`` (unless another client's program replaced ours: that
        one is not ur3dq's to stop), and is re-raised.
        """
        expected = float(expected)
        limit = float(timeout) if timeout is not None else 1.5 * expected + START_WINDOW
        count = self._snapshot()[0]
        sent = False
        replaced = None
        try:
            own = self._send_own(program, expected)
            sent = True
            t0 = self._own["sent_at"]
            asked = self._own["before_send"]        # a rejection may be timestamped before send() returned
            last = time.monotonic()
            motion_time = 0.0
            scale = st.effective_speed
            seen_running = False
            ended_at = None
            shown = -math.inf
            stream_seen = False
            while True:
                st, count = self._next_status(count)
                now = time.monotonic()
                motion_time += (now - last) * scale
                last, scale = now, st.effective_speed
                problem = st.problem
                if problem is not None and not (problem[0] == "PROGRAM_PAUSED" and not st.program_running):
                    # (a paused flag with nothing running is no stop: see check_ready's cross-check)
                    state, text = problem
                    raise RobotNotReady(f"The robot stopped during the {noun}: {text} ({st.state}).", state=state)
                stream_seen = stream_seen or st.program_running
                started, ended, replaced = self._program_phase(own, st, seen_running, stream_seen)
                seen_running = seen_running or started
                if started:
                    self._own["seen_running"] = True
                dist = 0.0 if target is None else float(np.max(np.abs(target - st.joints)))
                if progress is not None and (now - shown >= PROGRESS_PERIOD or ended):
                    shown = now
                    progress(st, motion_time, expected)
                if ended and dist <= self.tolerance:
                    self._own["ended"] = True
                    self._ended = (count, st, now)
                    return st
                if replaced:      # (after the success check: a program started just after ours ended is no replacement)
                    raise ConnectionFailure(
                        f"Another program ({replaced}) replaced {name} on the controller; some other client is "
                        f"sending programs to {self.host}.")
                if self._script_dropped():
                    if not started:
                        raise self._local_control_refusal(f"the controller closed the connection on port "
                                                          f"{self.ports.script} that carried {name}")
                    raise ConnectionFailure(         # a lost channel mid-move ends the run, as on CB3
                        f"Lost the connection to {self.host}:{self.ports.script} that carries ur3dq's programs "
                        f"({self._script.failure or 'closed'}).")
                rejected = self._rejection(own, asked)
                if rejected:
                    behind = self._stop_behind_rejection()
                    if behind is not None:      # e.g. a protective stop the state stream shows a cycle later
                        state, text = behind
                        raise RobotNotReady(f"The robot stopped during the {noun}: {text} ({state}); the controller "
                                            f"rejected {name}.", state=state)
                    raise ConnectionFailure(f"The controller at {self.host} rejected {name}: {rejected}.")
                if ended:
                    ended_at = ended_at or now
                    if now - ended_at > SETTLE_WINDOW:
                        self._own["ended"] = True
                        raise RobotNotReady(
                            f"The {noun} ended {dist:.4g} rad short of its target ({st.state}).", state="STOPPED_SHORT"
                        )
                elif not started and now - t0 > START_WINDOW:
                    raise ConnectionFailure(
                        f"The controller at {self.host} did not run {name} (no program started within "
                        f"{START_WINDOW:g} s)."
                    )
                if motion_time > limit:
                    where = "" if target is None else f"; it is {dist:.4g} rad from the target"
                    raise ConnectionFailure(
                        f"The {noun} did not finish within {limit:.1f} s of motion at the speed the controller "
                        f"reports (expected {expected:.1f} s; {now - t0:.1f} s have passed){where}: the arm "
                        f"stalled or the controller stopped following the program."
                    )
        except BaseException:
            # Sent and not replaced by somebody else's program: whatever runs now is ours
            # (or nothing is), so stop it, also when the fault itself has just ended it.
            if sent and replaced is None:
                self.stopj(force=True)
            raise

    def _stop_behind_rejection(self, window=0.25):
        """The robot state behind a rejected program, ``(state, text)`` or None.

        A program sent as a protective stop strikes is rejected with a
        runtime exception on port 30001, which can arrive before the state
        stream (10 Hz) shows the stop.  The stop is the cause the operator
        must clear, so the state messages of the next ``window`` s are read
        for it (a stale stream ends the look: None).
        """
        number = self._secondary_snapshot()[0]
        deadline = time.monotonic() + window
        while time.monotonic() < deadline:
            try:
                st, number = self._next_secondary(number)
            except ConnectionFailure:
                return None
            problem = st.problem
            if problem is not None and not (problem[0] == "PROGRAM_PAUSED" and not st.program_running):
                return problem
        return None

    def _rejection(self, own, since):
        """The controller's runtime exception for our program (text) or None."""
        pm = self._primary
        if pm is None:
            return None
        exc = pm.exception_since(since)
        if exc is None or (pm.started(own) and not pm.stopped(own)):
            return None        # none, or ours is running fine: it belongs to somebody else's program
        where = f" (line {exc['line']}, column {exc['column']})" if exc.get("kind") == "runtime_exception" else ""
        return f"{exc.get('text') or 'runtime exception'}{where}"

    def _program_phase(self, own, st, seen_running, stream_seen=False):
        """(started, ended, replaced_by) of our program ``own`` at state ``st``.

        ``stream_seen``: the state stream showed a program running since
        ours was sent.  With a trusted real-time program state that, and the
        stream showing nothing running now, is the end (the STOPPED KEY
        message may come a few cycles later).
        """
        pm = self._primary
        if pm is not None and pm.alive and (pm.keys_seen or pm.started(own)):
            started = pm.started(own) or (st.program_running and pm.running_name in (None, own))
            stopped = pm.stopped(own) or (started and stream_seen and self._fast_program_state())
            other = pm.running_name
            replaced = other if (other is not None and other != own and started) else None
            # the state stream must agree that nothing runs any more before "ended" counts
            return started, stopped and not st.program_running, replaced
        return st.program_running or seen_running, seen_running and not st.program_running, None


def _io_value(value, what) -> bool:
    """A digital I/O value: True/False or 1/0 (numpy too), else UsageError.

    >>> _io_value(1, "an output"), _io_value(False, "an output")
    (True, False)
    """
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise UsageError(f"{what} is 0 or 1 (True or False), not {value!r}.")


def _io_timeout(timeout, positive) -> float:
    try:
        t = float(timeout)
    except (TypeError, ValueError):
        t = math.nan
    if not (math.isfinite(t) and (t > 0 if positive else t >= 0)):
        bound = "a positive" if positive else "a non-negative"
        raise UsageError(f"the timeout must be {bound} number of seconds, not {timeout!r}.")
    return t


# --------------------------------------------------------------------------
# dashboard
