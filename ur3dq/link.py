"""The connection to a Universal Robots controller: the one place that talks to it.

:class:`Link` wraps ``urx.URRobot`` (urx 0.11.0, the PyPI release, never
modified) on the secondary interface, port 30002, and adds what ur3dq needs
to drive a real arm safely:

* **Connecting cannot hang.**  The host name is resolved and port 30002
  connected with a timeout *before* urx sees the socket; a refused, silent
  or unresolvable controller is a :class:`~ur3dq.errors.ConnectionFailure`
  naming host and port.  urx's reader thread is a daemon and is stopped on
  every failure and by :meth:`Link.close`.
* **CB3 3.4 and CB3 3.5+ / e-Series.**  Software 3.5 and later sends a
  47-byte RobotModeData, which urx 0.11.0 does not recognise: it leaves its
  parser version at (0, 0), expects robot mode 0 and so believes the robot
  is stopped (python-urx issues #41, #112).  This link's connection uses a
  subclass of urx's ``ParserUtils`` that reads the 47-byte layout (and the
  masterboard's safety mode, which urx skips); the installed urx is
  untouched and other ``urx.URRobot`` objects keep their behaviour.
  Supported: CB3 software 3.2 – 3.15 and e-Series 5.x (3.0/3.1 lack fields
  ur3dq reads).
* **Stale data is detected.**  urx's reader thread dies silently when the
  stream stops; here every state message is counted and time-stamped
  (monotonic clock), a dead reader is noticed, and motion is refused or
  stopped when no state has arrived for :attr:`Link.stale_after` seconds.
* **Move completion is decided here**, not by urx's "20 % of the distance"
  heuristic: after ``movej`` the program must be seen running, then not
  running, with the joints at the target, within a timeout derived from the
  trapezoidal duration.  :meth:`Link.run_program` watches any program
  (e.g. a blended path) the same way; ``movej`` is a thin use of it.
  Every failure or interruption sends ``stopj``.
* Programs are sent straight on urx's socket (under urx's own send lock),
  so a dead reader thread can never block a ``stopj``.

Units: joints in rad, speeds rad/s, accelerations rad/s² (of the leading
joint, as URScript), poses ``[x, y, z, rx, ry, rz]`` in m and rotation
vector (rad) in the controller's base frame, exactly as the controller
reports them (with its active TCP offset).  Times in seconds.

Never sent by this module: ``unlock protective stop``, ``close safety
popup`` and ``restart safety`` — clearing a safety stop is the operator's
job at the pendant.
"""

from __future__ import annotations

import contextlib
import logging
import math
import random
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np
from urx import ursecmon
from urx.urrobot import URRobot

from ur3dq.errors import ConnectionFailure, RobotNotReady, UsageError
from ur3dq.robots import get_robot
from ur3dq.runner import move_duration as trapezoid_duration  # one trapezoid formula for plan and wait

__all__ = [
    "Link",
    "RobotStatus",
    "simulated",
    "trapezoid_duration",
    "format_number",
    "movej_program",
    "ROBOT_MODES",
    "SAFETY_MODES",
    "SECONDARY_PORT",
    "DASHBOARD_PORT",
    "FORBIDDEN_DASHBOARD_COMMANDS",
]

log = logging.getLogger("ur3dq.link")
log.addHandler(logging.NullHandler())
#: urx's own messages (e.g. "tried 11 times to find a packet", harmless on
#: every connect, and "Robot not running", which this module reports as
#: exceptions) go to this logger, quiet unless its level is lowered.
URX_LOG = logging.getLogger("ur3dq.link.urx")
URX_LOG.setLevel(logging.CRITICAL)

SECONDARY_PORT = 30002
DASHBOARD_PORT = 29999

#: RobotModeData.robotMode, CB3 3.x / e-Series (protocol reference §5.1).
ROBOT_MODES = {
    -1: "NO_CONTROLLER",
    0: "DISCONNECTED",
    1: "CONFIRM_SAFETY",
    2: "BOOTING",
    3: "POWER_OFF",
    4: "POWER_ON",
    5: "IDLE",
    6: "BACKDRIVE",
    7: "RUNNING",
    8: "UPDATING_FIRMWARE",
}
ROBOT_MODE_RUNNING = 7

#: MasterboardData.safetyMode (protocol reference §5.5).
SAFETY_MODES = {
    1: "NORMAL",
    2: "REDUCED",
    3: "PROTECTIVE_STOP",
    4: "RECOVERY",
    5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP",
    7: "ROBOT_EMERGENCY_STOP",
    8: "VIOLATION",
    9: "FAULT",
    10: "VALIDATE_JOINT_ID",
    11: "UNDEFINED_SAFETY_MODE",
    12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
    13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
}
SAFETY_MODE_NORMAL = 1

#: Dashboard commands this module refuses to send (they clear safety stops).
FORBIDDEN_DASHBOARD_COMMANDS = ("unlock protective stop", "close safety popup", "restart safety")

_FIRMWARE_BY_MODE_SIZE = {38: "CB3 3.0-3.1", 46: "CB3 3.2-3.4"}
_MODE_FIELDS_46 = (
    "size", "type", "timestamp", "isRobotConnected", "isRealRobotEnabled", "isPowerOnRobot",
    "isEmergencyStopped", "isSecurityStopped", "isProgramRunning", "isProgramPaused", "robotMode",
    "controlMode", "speedFraction", "speedScaling", "speedFractionLimit",
)

#: socket timeout of the reader thread (urx uses 0.5 s, which kills its thread
#: on the first hiccup of a loaded machine; staleness is judged separately).
READ_TIMEOUT = 2.0
#: how long a sent program may take to show up as running (real controllers
#: need "several tenths of a second").  A program the controller rejects
#: (compile error, runtime exception: reported on port 30001 only) is noticed
#: by this window, so it stays below the 2 s in which every fault must end
#: the command (issue 6).
START_WINDOW = 1.5
#: after the TCP connection, how long the first robot state may take (a
#: controller sends one at once, then streams at 10 Hz); a controller that
#: accepts and stays silent is a failure within this window, not a hang.
FIRST_STATE_WINDOW = 1.5
#: after the program ended, how long the joints may take to settle on target.
SETTLE_WINDOW = 0.5


# --------------------------------------------------------------------------
# small pure helpers


def format_number(x) -> str:
    """A float as URScript text: lossless (round-trips exactly) and without exponent.

    >>> format_number(1e-05), format_number(-1.5707963267948966), format_number(2)
    ('0.00001', '-1.5707963267948966', '2.0')
    """
    v = float(x)
    if not math.isfinite(v):
        raise UsageError(f"cannot send the non-finite number {v!r} to the controller.")
    return np.format_float_positional(v, unique=True, trim="0")


def movej_program(q, acc, vel) -> str:
    """The one-line URScript ``movej`` ur3dq sends (joint vector, lossless numbers).

    >>> movej_program([0, -1.5707963267948966, 0, -1.5707963267948966, 0, 0], 1.4, 1.05)
    'movej([0.0,-1.5707963267948966,0.0,-1.5707963267948966,0.0,0.0], a=1.4, v=1.05)'
    """
    joints = ",".join(format_number(x) for x in np.asarray(q, dtype=float).reshape(6))
    return f"movej([{joints}], a={format_number(acc)}, v={format_number(vel)})"


def _finite_vector(values, n, what):
    try:
        v = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise UsageError(f"{what} must be {n} numbers.") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise UsageError(f"{what} must be {n} finite numbers, got {np.asarray(values).tolist()!r}.")
    return v


# --------------------------------------------------------------------------
# the urx overrides (this connection only)


class _ParserUtils(ursecmon.ParserUtils):
    """urx's parser, plus the 47-byte RobotModeData (CB3 ≥ 3.5, e-Series) and safety mode."""

    def __init__(self):
        super().__init__()
        self.logger = URX_LOG
        self.mode_data_size = None

    @staticmethod
    def _sub_packages(data):
        """First sub-package of each type in a RobotState message: {type: bytes}."""
        found = {}
        if len(data) < 5 or data[4] != 16:
            return found
        pos = 5
        while pos + 5 <= len(data):
            size = int.from_bytes(data[pos : pos + 4], "big")
            if size < 5 or pos + size > len(data):
                break
            found.setdefault(data[pos + 4], data[pos : pos + size])
            pos += size
        return found

    def parse(self, data):
        subs = self._sub_packages(data)
        mode = subs.get(0)
        if mode is not None and len(mode) >= 47 and self.version < (3, 5):
            self.version = (3, 5)  # so urx expects robot mode 7 and parses the 3.x layouts
        result = super().parse(data)
        if mode is not None:
            self.mode_data_size = len(mode)
            if len(mode) >= 47:
                result["RobotModeData"] = self._get_data(mode, "!IBQ???????BBddd", _MODE_FIELDS_46)
        board = subs.get(3)
        if board is not None and "MasterBoardData" in result and self.version >= (3, 0) and len(board) >= 67:
            result["MasterBoardData"]["safetyMode"] = board[65]
            result["MasterBoardData"]["inReducedMode"] = bool(board[66])
        return result


class _Condition(threading.Condition):
    """urx's data-event Condition, counting and time-stamping each state message.

    urx notifies it (with ``notifyAll``, deprecated since Python 3.10) right
    after it has stored a parsed message, so ``count`` and ``stamp`` always
    describe data already visible through ``get_all_data()``.  ``stamp`` is
    the (monotonic) arrival time of the last message whose controller
    timestamp moved on: a controller repeating one frozen message is stale.
    """

    def __init__(self, monitor):
        super().__init__()
        self.monitor = monitor
        self.count = 0
        self.stamp = None
        self._controller_time = None

    def notifyAll(self):  # noqa: N802 (urx's spelling)
        self.count += 1
        mode = self.monitor._dict.get("RobotModeData") or {}
        t = mode.get("timestamp")
        if t is None or t != self._controller_time or self.stamp is None:
            self._controller_time = t
            self.stamp = time.monotonic()
        self.notify_all()


class _SecondaryMonitor(ursecmon.SecondaryMonitor):
    """urx's secondary-port reader on an already connected socket.

    Differences from urx (for this connection only): the socket is connected
    by :meth:`Link.connect` with a timeout; the thread is a daemon; EOF ends
    the thread instead of spinning forever; any exception that ends the
    thread is kept in :attr:`failure` instead of printing a traceback; the
    parser is :class:`_ParserUtils`.
    """

    def __init__(self, host, sock):  # noqa: super().__init__ would connect and block
        threading.Thread.__init__(self, name=f"ur3dq-secmon-{host}", daemon=True)
        self.logger = URX_LOG
        self._parser = _ParserUtils()
        self._dict = {}
        self._dictLock = threading.Lock()
        self.host = host
        self._s_secondary = sock
        self._prog_queue = []
        self._prog_queue_lock = threading.Lock()
        self._dataqueue = bytes()
        self._trystop = False
        self.running = False
        self._dataEvent = _Condition(self)
        self.lastpacket_timestamp = 0
        self.failure = None
        self.start()

    def run(self):
        try:
            super().run()
        except BaseException as exc:  # the thread's end, kept for Link to report
            self.failure = exc
            if not self._trystop:
                log.debug("secondary monitor of %s stopped: %r", self.host, exc)
        finally:
            with self._dataEvent:
                self._dataEvent.notify_all()

    def _get_data(self):
        while True:
            ans = self._parser.find_first_packet(self._dataqueue[:])
            if ans:
                self._dataqueue = ans[1]
                return ans[0]
            chunk = self._s_secondary.recv(4096)
            if not chunk:
                raise ConnectionError("the controller closed the connection")
            self._dataqueue += chunk

    def send_now(self, data: bytes):
        """Send bytes on the secondary socket at once (no queue, under urx's send lock)."""
        with self._prog_queue_lock:
            self._s_secondary.sendall(data)

    def close(self, timeout=1.0):
        self._trystop = True
        with contextlib.suppress(OSError):
            self._s_secondary.shutdown(socket.SHUT_RDWR)
        if self.is_alive() and threading.current_thread() is not self:
            self.join(timeout)
        with contextlib.suppress(OSError):
            self._s_secondary.close()


class _URRobot(URRobot):
    """``urx.URRobot`` on a :class:`_SecondaryMonitor` that is already receiving."""

    def __init__(self, host, secmon):  # noqa: URRobot.__init__ would open its own monitor
        self.logger = URX_LOG
        self.host = host
        self.csys = None
        self.secmon = secmon
        self.rtmon = None
        self.joinEpsilon = 0.01
        self.max_float_length = 6


# --------------------------------------------------------------------------
# state


@dataclass(frozen=True)
class RobotStatus:
    """One state message of the controller, decoded.

    Attributes
    ----------
    robot_mode : int
        RobotModeData.robotMode (7 = RUNNING); name in :attr:`robot_mode_name`.
    safety_mode : int or None
        MasterboardData.safetyMode (1 = NORMAL); None if not reported.
    program_running, program_paused : bool
    emergency_stopped, protective_stopped, power_on : bool
    joints : ndarray, shape (6,)
        Actual joint angles (rad).
    joint_speeds : ndarray, shape (6,)
        Actual joint speeds (rad/s).
    tcp_pose : ndarray, shape (6,), or None
        ``x y z rx ry rz`` as reported (m, rotation vector, active TCP).
    tcp_offset : ndarray, shape (6,), or None
        The active TCP offset (software ≥ 3.2).
    speed_fraction : float
        The speed slider (1.0 = 100 %).
    data_age : float
        Seconds since this message arrived.
    firmware : str
        Software family read from the RobotModeData size.
    """

    robot_mode: int
    safety_mode: int | None
    program_running: bool
    program_paused: bool
    emergency_stopped: bool
    protective_stopped: bool
    power_on: bool
    joints: np.ndarray
    joint_speeds: np.ndarray
    tcp_pose: np.ndarray | None
    tcp_offset: np.ndarray | None
    speed_fraction: float
    data_age: float
    firmware: str

    @property
    def robot_mode_name(self) -> str:
        return ROBOT_MODES.get(self.robot_mode, f"UNKNOWN({self.robot_mode})")

    @property
    def safety_mode_name(self) -> str:
        if self.safety_mode is None:
            return "UNKNOWN"
        return SAFETY_MODES.get(self.safety_mode, f"UNKNOWN({self.safety_mode})")

    @property
    def state(self) -> str:
        """Short state text, e.g. ``"robot mode RUNNING, safety mode NORMAL"``."""
        return f"robot mode {self.robot_mode_name}, safety mode {self.safety_mode_name}"

    @property
    def problem(self) -> tuple | None:
        """Why the robot may not move, as ``(state, description)``; None when ready.

        Checked in this order: emergency stop, protective stop, safety mode
        not NORMAL, robot mode not RUNNING, program paused.
        """
        if self.emergency_stopped:
            return "EMERGENCY_STOP", "it is emergency-stopped"
        if self.protective_stopped:
            return "PROTECTIVE_STOP", "it is in a protective stop"
        if self.safety_mode is not None and self.safety_mode != SAFETY_MODE_NORMAL:
            return self.safety_mode_name, f"its safety mode is {self.safety_mode_name}, not NORMAL"
        if self.robot_mode != ROBOT_MODE_RUNNING:
            return self.robot_mode_name, f"its robot mode is {self.robot_mode_name}, not RUNNING"
        if self.program_paused:
            return "PROGRAM_PAUSED", "a program is paused on the controller"
        return None

    @property
    def ready(self) -> bool:
        return self.problem is None

    def as_dict(self) -> dict:
        """JSON-friendly form (lists, names included)."""
        return {
            "robot_mode": self.robot_mode,
            "robot_mode_name": self.robot_mode_name,
            "safety_mode": self.safety_mode,
            "safety_mode_name": self.safety_mode_name,
            "program_running": self.program_running,
            "program_paused": self.program_paused,
            "emergency_stopped": self.emergency_stopped,
            "protective_stopped": self.protective_stopped,
            "power_on": self.power_on,
            "joints": self.joints.tolist(),
            "joint_speeds": self.joint_speeds.tolist(),
            "tcp_pose": None if self.tcp_pose is None else self.tcp_pose.tolist(),
            "tcp_offset": None if self.tcp_offset is None else self.tcp_offset.tolist(),
            "speed_fraction": self.speed_fraction,
            "data_age": self.data_age,
            "firmware": self.firmware,
            "ready": self.ready,
        }


# --------------------------------------------------------------------------
# the link


def _resolve(host, port, timeout):
    """getaddrinfo with a timeout (a hung resolver must not hang ur3dq)."""
    box = {}

    def work():
        try:
            box["infos"] = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except OSError as exc:
            box["error"] = exc

    t = threading.Thread(target=work, name="ur3dq-resolve", daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        raise ConnectionFailure(f"Cannot connect to {host}:{port}: resolving the host name took longer than {timeout:g} s.")
    if "error" in box:
        raise ConnectionFailure(f"Cannot connect to {host}:{port}: the host name does not resolve ({box['error']}).")
    return box["infos"]


def _open(host, port, timeout):
    """A TCP connection to host:port within ``timeout`` seconds, or ConnectionFailure."""
    deadline = time.monotonic() + timeout
    infos = _resolve(host, port, timeout)
    last = None
    for family, kind, proto, _, addr in infos:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        s = socket.socket(family, kind, proto)
        s.settimeout(left)
        try:
            s.connect(addr)
            return s
        except OSError as exc:
            last = exc
            s.close()
    if isinstance(last, ConnectionRefusedError):
        why = "connection refused (is the controller on, and is this its address?)"
    elif last is None or isinstance(last, (socket.timeout, TimeoutError)):
        why = f"no answer within {timeout:g} s"
    else:
        why = last.strerror or str(last)
    raise ConnectionFailure(f"Cannot connect to {host}:{port}: {why}.")


def _send_once(host, data: bytes, timeout=1.0):
    """Send ``data`` on a fresh connection to port 30002, politely.

    UR asks clients to read at least 79 bytes before closing; closing with
    unread data would also reset the connection and could discard the
    program.  So: read the greeting, send, half-close, drain until the
    controller closes (or ``timeout``), then close.
    """
    deadline = time.monotonic() + timeout
    with socket.create_connection((host, SECONDARY_PORT), timeout=timeout) as s:
        got = 0
        while got < 79 and time.monotonic() < deadline:
            s.settimeout(max(0.01, deadline - time.monotonic()))
            chunk = s.recv(4096)
            if not chunk:
                break
            got += len(chunk)
        s.sendall(data)
        s.shutdown(socket.SHUT_WR)
        end = time.monotonic() + 0.5
        with contextlib.suppress(OSError):
            while time.monotonic() < end:
                s.settimeout(max(0.01, end - time.monotonic()))
                if not s.recv(65536):
                    break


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
        Joint tolerance (rad) for "arrived at the target".
    """

    def __init__(self, host, robot, urx_robot, stale_after=0.5, tolerance=1e-3):
        self.host = host
        self.robot = get_robot(robot)
        self._urx = urx_robot
        self._mon = urx_robot.secmon
        self.stale_after = float(stale_after)
        self.tolerance = float(tolerance)
        self._closed = False

    # ---- lifecycle
    @classmethod
    def connect(cls, host, robot="UR3", timeout=5.0, stale_after=0.5) -> "Link":
        """Connect to the controller at ``host`` (port 30002) within ``timeout`` s.

        The first robot state must follow the TCP connection within
        :data:`FIRST_STATE_WINDOW` s (or ``timeout``, when shorter).

        Raises
        ------
        ConnectionFailure
            Refused, timed out, name not resolved, or no robot state arrived.
        UsageError
            Unknown robot model or empty host.
        """
        rob = get_robot(robot)
        if not host or not str(host).strip():
            raise UsageError("no controller address given (use --host or UR3DQ_HOST, or --sim).")
        host = str(host).strip()
        deadline = time.monotonic() + timeout
        sock = _open(host, SECONDARY_PORT, timeout)
        sock.settimeout(READ_TIMEOUT)
        window = min(float(timeout), FIRST_STATE_WINDOW)
        deadline = min(deadline, time.monotonic() + window)
        mon = None
        try:
            mon = _SecondaryMonitor(host, sock)
            ev = mon._dataEvent
            with ev:
                while ev.count == 0 and mon.is_alive():
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    ev.wait(min(left, 0.1))
            if ev.count == 0:
                why = f"received no robot state within {window:g} s"
                if mon.failure is not None:
                    why = f"the connection ended before any robot state arrived ({mon.failure})"
                raise ConnectionFailure(f"Connected to {host}:{SECONDARY_PORT} but {why}.")
        except BaseException:
            if mon is not None:
                mon.close()
            else:
                sock.close()
            raise
        return cls(host, rob, _URRobot(host, mon), stale_after=stale_after)

    def close(self):
        """Stop urx's reader thread and close the socket (idempotent)."""
        if not self._closed:
            self._closed = True
            self._mon.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def urx(self) -> URRobot:
        """The wrapped ``urx.URRobot`` (for reading; prefer this class's methods)."""
        return self._urx

    @property
    def alive(self) -> bool:
        """True while the reader thread receives state."""
        return not self._closed and self._mon.is_alive()

    # ---- state
    def _lost(self) -> ConnectionFailure | None:
        if self._closed:
            return ConnectionFailure(f"The link to {self.host}:{SECONDARY_PORT} is closed.")
        if not self._mon.is_alive():
            why = self._mon.failure
            text = "the connection was closed" if why is None else str(why) or type(why).__name__
            return ConnectionFailure(f"Lost the connection to {self.host}:{SECONDARY_PORT} ({text}).")
        return None

    def _snapshot(self):
        ev = self._mon._dataEvent
        with ev:
            count, stamp = ev.count, ev.stamp
            data = self._mon.get_all_data()
        return count, stamp, data

    def _status_from(self, data, stamp) -> RobotStatus:
        mode = data.get("RobotModeData")
        jd = data.get("JointData")
        if mode is None or jd is None:
            raise ConnectionFailure(f"The controller at {self.host} sent a state without robot mode or joint data.")
        board = data.get("MasterBoardData") or {}
        cart = data.get("CartesianInfo")
        tcp_pose = tcp_offset = None
        if cart is not None:
            tcp_pose = np.array([cart[k] for k in ("X", "Y", "Z", "Rx", "Ry", "Rz")], dtype=float)
            if "tcpOffsetX" in cart:
                tcp_offset = np.array(
                    [cart[k] for k in ("tcpOffsetX", "tcpOffsetY", "tcpOffsetZ", "tcpOffsetRx", "tcpOffsetRy", "tcpOffsetRz")],
                    dtype=float,
                )
        size = self._mon._parser.mode_data_size
        firmware = _FIRMWARE_BY_MODE_SIZE.get(size, "CB3 3.5+ or e-Series" if size and size >= 47 else f"unknown ({size}-byte mode data)")
        return RobotStatus(
            robot_mode=int(mode["robotMode"]),
            safety_mode=board.get("safetyMode"),
            program_running=bool(mode["isProgramRunning"]),
            program_paused=bool(mode["isProgramPaused"]),
            emergency_stopped=bool(mode["isEmergencyStopped"]),
            protective_stopped=bool(mode["isSecurityStopped"]),
            power_on=bool(mode["isPowerOnRobot"]),
            joints=np.array([jd[f"q_actual{i}"] for i in range(6)], dtype=float),
            joint_speeds=np.array([jd[f"qd_actual{i}"] for i in range(6)], dtype=float),
            tcp_pose=tcp_pose,
            tcp_offset=tcp_offset,
            speed_fraction=float(mode.get("speedFraction", 1.0)),
            data_age=time.monotonic() - stamp,
            firmware=firmware,
        )

    def status(self) -> RobotStatus:
        """The latest state (however old: see ``data_age``).

        Raises
        ------
        ConnectionFailure
            The link is closed or no state was ever received.
        """
        count, stamp, data = self._snapshot()
        if self._closed or count == 0:
            raise self._lost() or ConnectionFailure(f"No robot state from {self.host} yet.")
        return self._status_from(data, stamp)

    def _fresh_status(self) -> RobotStatus:
        """The latest state, or ConnectionFailure when the link is lost or stale."""
        lost = self._lost()
        if lost:
            raise lost
        count, stamp, data = self._snapshot()
        if count == 0 or time.monotonic() - stamp > self.stale_after:
            raise self._stale(stamp)
        return self._status_from(data, stamp)

    def _stale(self, stamp) -> ConnectionFailure:
        age = time.monotonic() - stamp if stamp else float("inf")
        return ConnectionFailure(
            f"No new robot state from {self.host}:{SECONDARY_PORT} for {age:.2f} s; the data is stale."
        )

    def _next_status(self, after: int):
        """Wait for a state message newer than number ``after``; (status, number).

        Raises ConnectionFailure when the link is lost or no *new* state
        (controller timestamp moving on) arrived for :attr:`stale_after` s.
        """
        ev = self._mon._dataEvent
        deadline = time.monotonic() + self.stale_after
        with ev:
            while ev.count <= after:
                lost = self._lost()
                if lost:
                    raise lost
                left = deadline - time.monotonic()
                if left <= 0:
                    raise self._stale(ev.stamp)
                ev.wait(min(left, 0.1))
            count, stamp = ev.count, ev.stamp
            data = self._mon.get_all_data()
        if time.monotonic() - stamp > self.stale_after:
            raise self._stale(stamp)
        return self._status_from(data, stamp), count

    def check_ready(self, allow_program=False) -> RobotStatus:
        """Raise unless the robot may move now; returns the status checked.

        Ready means: fresh data, robot mode RUNNING, safety mode NORMAL, no
        protective or emergency stop, no program paused and (unless
        ``allow_program``) no program running.

        Raises
        ------
        ConnectionFailure
            The link is lost or the data is stale.
        RobotNotReady
            Naming the state; ``.state`` holds it (e.g. ``"PROTECTIVE_STOP"``).
        """
        st = self._fresh_status()
        problem = st.problem
        if problem is None and st.program_running and not allow_program:
            problem = ("PROGRAM_RUNNING", "a program is already running on the controller")
        if problem is not None:
            state, text = problem
            raise RobotNotReady(f"The robot is not ready: {text} ({st.state}).", state=state)
        return st

    def joints(self) -> np.ndarray:
        """Actual joint angles (rad), ndarray (6,); ConnectionFailure if stale."""
        return self._fresh_status().joints

    def tcp_pose(self) -> np.ndarray:
        """The TCP pose as reported ``[x, y, z, rx, ry, rz]`` (m, rad), ndarray (6,)."""
        pose = self._fresh_status().tcp_pose
        if pose is None:
            raise ConnectionFailure(f"The controller at {self.host} does not report a TCP pose.")
        return pose

    def wait_still(self, timeout=5.0, speed_tolerance=1e-3) -> np.ndarray:
        """Wait until no program runs and the joints rest; returns the joints (rad).

        "At rest" means two consecutive state messages with no program
        running, every joint speed below ``speed_tolerance`` rad/s and the
        joints unchanged by more than 1e-6 rad.

        Raises
        ------
        RobotNotReady
            Still moving after ``timeout`` s (state ``"MOVING"``).
        ConnectionFailure
            Stale data or lost connection.
        """
        deadline = time.monotonic() + timeout
        count = self._snapshot()[0]
        previous = None
        while True:
            st, count = self._next_status(count)
            still = not st.program_running and float(np.max(np.abs(st.joint_speeds))) < speed_tolerance
            if still and previous is not None and float(np.max(np.abs(st.joints - previous))) <= 1e-6:
                return st.joints
            previous = st.joints if still else None
            if time.monotonic() > deadline:
                raise RobotNotReady(
                    f"The robot did not come to rest within {timeout:g} s ({st.state}).", state="MOVING"
                )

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
        try:
            self._mon.send_now(data)
        except OSError as exc:
            raise ConnectionFailure(
                f"Cannot send to {self.host}:{SECONDARY_PORT}: {exc.strerror or exc}."
            ) from None
        log.debug("sent to %s: %s", self.host, text.rstrip())

    def send_program(self, text: str, check=True):
        """Send a URScript program (e.g. a blended path ``def ...: ... end``).

        With ``check`` (default) :meth:`check_ready` runs first.  Completion
        is not awaited; watch :meth:`status` (``program_running``).
        """
        if not isinstance(text, str) or not text.strip():
            raise UsageError("a URScript program must be non-empty text.")
        if not text.isascii() or "\x00" in text:
            raise UsageError("a URScript program must be ASCII text without NUL characters.")
        if check:
            self.check_ready()
        self._send(text)

    def stopj(self, acc=2.0) -> bool:
        """Send ``stopj(acc)``; never raises.  True if it was sent.

        Tries urx's socket first; if that is gone, a fresh short connection
        to port 30002 (1 s timeout).
        """
        try:
            program = f"stopj({format_number(acc if acc and acc > 0 else 2.0)})\n"
        except Exception:
            program = "stopj(2.0)\n"
        try:
            if not self._closed and self._mon.is_alive():
                self._mon.send_now(program.encode("ascii"))
                log.debug("sent to %s: %s", self.host, program.rstrip())
                return True
        except Exception as exc:
            log.debug("stopj on the open socket failed: %r", exc)
        try:
            _send_once(self.host, program.encode("ascii"), timeout=1.0)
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
        t = _finite_vector(pose6, 6, "a TCP offset")
        self._fresh_status()
        self._send(f"set_tcp(p[{','.join(format_number(x) for x in t)}])")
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
        return _dashboard(self.host, command, timeout)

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
            Seconds; default ``1.5·T/slider + 1.5 s`` with ``T`` the trapezoid
            duration of the largest joint change.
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
                           target=target, timeout=timeout, progress=progress, need_start=False,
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
            default timeout is ``1.5·expected/slider + START_WINDOW``.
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
        return self._watch(text, expected, st, target=goal, timeout=timeout, progress=progress, need_start=True,
                           noun="program", name="the program")

    def _check_target(self, q, what) -> np.ndarray:
        target = _finite_vector(q, 6, what)
        lim = np.asarray(self.robot.joint_limits, dtype=float)
        outside = [i for i in range(6) if not lim[i, 0] <= target[i] <= lim[i, 1]]
        if outside:
            i = outside[0]
            raise UsageError(
                f"joint {i + 1} target {float(target[i])!r} rad is outside the {self.robot.name} range "
                f"[{float(lim[i, 0])!r}, {float(lim[i, 1])!r}]."
            )
        return target

    def _watch(self, program, expected, st, *, target, timeout, progress, need_start, noun, name) -> RobotStatus:
        """Send ``program`` (the robot was ready in ``st``) and watch it to its end.

        ``expected`` [s] at 100 % is scaled by the speed slider; ``target``
        (6,) or None is the completion condition besides the program's end;
        ``need_start``: the program must be seen running before its end
        counts (a movej already at its target may finish unseen);
        ``progress(status, elapsed, scaled_expected)`` after each state.
        Every exception (also KeyboardInterrupt) sends ``stopj`` and is
        re-raised.
        """
        expected = float(expected) / max(min(st.speed_fraction, 1.0), 0.01)
        limit = float(timeout) if timeout is not None else 1.5 * expected + START_WINDOW
        count = self._snapshot()[0]
        try:
            self._send(program)
            t0 = time.monotonic()
            seen_running = False
            ended_at = None
            while True:
                st, count = self._next_status(count)
                now = time.monotonic()
                problem = st.problem
                if problem is not None:
                    state, text = problem
                    raise RobotNotReady(f"The robot stopped during the {noun}: {text} ({st.state}).", state=state)
                dist = 0.0 if target is None else float(np.max(np.abs(target - st.joints)))
                if progress is not None:
                    progress(st, now - t0, expected)
                if st.program_running:
                    seen_running, ended_at = True, None
                elif (seen_running or not need_start) and dist <= self.tolerance:
                    return st
                elif seen_running:
                    ended_at = ended_at or now
                    if now - ended_at > SETTLE_WINDOW:
                        raise RobotNotReady(
                            f"The {noun} ended {dist:.4g} rad short of its target ({st.state}).", state="STOPPED_SHORT"
                        )
                elif now - t0 > START_WINDOW:
                    raise ConnectionFailure(
                        f"The controller at {self.host} did not run {name} (no program started within "
                        f"{START_WINDOW:g} s)."
                    )
                if now - t0 > limit:
                    where = "" if target is None else f"; it is {dist:.4g} rad from the target"
                    raise ConnectionFailure(
                        f"The {noun} did not finish within {limit:.1f} s (expected {expected:.1f} s){where}."
                    )
        except BaseException:
            self.stopj()
            raise


# --------------------------------------------------------------------------
# dashboard


def _dashboard(host, command, timeout):
    normal = " ".join(str(command).split()).lower()
    if not normal or "\n" in str(command).strip() or "\r" in str(command):
        raise UsageError("a dashboard command is one non-empty line.")
    if any(normal.startswith(bad) for bad in FORBIDDEN_DASHBOARD_COMMANDS):
        raise UsageError(
            f"ur3dq never sends {normal!r}: clear safety stops at the pendant after finding their cause."
        )
    sock = _open(host, DASHBOARD_PORT, timeout)
    try:
        sock.settimeout(timeout)
        buf = b""

        def line():
            nonlocal buf
            while b"\n" not in buf:
                chunk = sock.recv(1024)
                if not chunk:
                    raise ConnectionError("the dashboard server closed the connection")
                buf += chunk
            first, buf = buf.split(b"\n", 1)
            return first.decode("utf-8", "replace").strip()

        line()  # "Connected: Universal Robots Dashboard Server"
        sock.sendall((" ".join(str(command).split()) + "\n").encode("ascii"))
        return line()
    except (OSError, ConnectionError, UnicodeEncodeError) as exc:
        raise ConnectionFailure(f"The dashboard server at {host}:{DASHBOARD_PORT} did not answer {command!r} ({exc}).") from None
    finally:
        sock.close()




# --------------------------------------------------------------------------
# the embedded simulator


def _can_bind(host, port) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


@contextlib.contextmanager
def simulated(robot="UR3", joints=None, firmware="3.4", **mock_options):
    """Run the bundled mock controller on a free loopback address.

    Yields ``(mock, host)``; connect with ``Link.connect(host)``.  The
    address is ``127.x.y.z`` with random ``x, y, z ≥ 2`` where port 30002 is
    free (Linux routes all of 127/8 to the loopback device).  Close links
    before leaving the block.

    >>> with simulated() as (mock, host):
    ...     with Link.connect(host) as link:
    ...         link.status().robot_mode_name
    'RUNNING'
    """
    from ur3dq.mock import MockController

    options = dict(mock_options)
    if joints is not None:
        options["joints"] = joints
    rng = random.Random()
    last = None
    for _ in range(50):
        host = f"127.{rng.randint(2, 254)}.{rng.randint(2, 254)}.{rng.randint(2, 254)}"
        if not _can_bind(host, SECONDARY_PORT):
            continue
        mock = MockController(host=host, robot=robot, firmware=firmware, **options)
        try:
            mock.start()
        except OSError as exc:
            last = exc
            with contextlib.suppress(Exception):
                mock.stop()
            continue
        break
    else:
        raise ConnectionFailure(f"Cannot start the simulated controller: no free loopback address ({last}).")
    try:
        yield mock, host
    finally:
        mock.stop()
