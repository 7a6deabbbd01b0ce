"""urx 0.11.0 (unmodified) on ur3dq's own sockets: parser, reader thread, URRobot.

The classes here subclass urx's for *this* connection only; the installed
urx and other ``urx.URRobot`` objects keep their behaviour.  The parser also
reads the 47-byte RobotModeData of CB3 3.5+ / e-Series (python-urx #41,
#112) and keeps data a controller sends only once.
"""

from __future__ import annotations

import logging
import struct
import threading
import time

from urx import ursecmon
from urx.urrobot import URRobot

from ur3dq.link.primary import close_reader

__all__ = ["URX_LOG", "ParserUtils", "SecondaryMonitor", "LinkURRobot", "parse_version_message"]

log = logging.getLogger("ur3dq.link")
#: urx's own messages (e.g. "tried 11 times to find a packet", harmless on
#: every connect, and "Robot not running", which this module reports as
#: exceptions) go to this logger, quiet unless its level is lowered.
URX_LOG = logging.getLogger("ur3dq.link.urx")
URX_LOG.setLevel(logging.CRITICAL)

_MODE_FIELDS_46 = (
    "size", "type", "timestamp", "isRobotConnected", "isRealRobotEnabled", "isPowerOnRobot",
    "isEmergencyStopped", "isSecurityStopped", "isProgramRunning", "isProgramPaused", "robotMode",
    "controlMode", "speedFraction", "speedScaling", "speedFractionLimit",
)


def parse_version_message(frame: bytes):
    """``(major, minor, bugfix, build)`` of a version message (robot message subtype 3), or None.

    Layout (protocol reference §6.2): header ``>iBQbB``, project name
    (length-prefixed), ``>BBii`` major, minor, bugfix, build, then the date.

    >>> frame = bytes.fromhex("00000037140000000000000000fe03095552436f6e74726f6c0304000000050001"
    ...                       "86a031322d31322d323031382c2031323a30303a3030")
    >>> parse_version_message(frame)
    (3, 4, 5, 100000)
    """
    if len(frame) < 16 or frame[4] != 20 or frame[14] != 3:
        return None
    n = frame[15]
    end = 16 + n + 10
    if len(frame) < end or n < 0:
        return None
    major, minor, bugfix, build = struct.unpack_from(">BBii", frame, 16 + n)
    return major, minor, bugfix, build


class ParserUtils(ursecmon.ParserUtils):
    """urx's parser, plus the 47-byte RobotModeData (CB3 ≥ 3.5, e-Series) and safety mode."""

    def __init__(self):
        super().__init__()
        self.logger = URX_LOG
        self.mode_data_size = None
        #: data a controller may send only once per connection (kept across messages)
        self.static = {}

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
        if mode is not None:
            self.mode_data_size = len(mode)       # kept even when urx cannot parse the layout (CB2: 29 bytes)
        result = super().parse(data)
        if mode is not None:
            if len(mode) >= 47:
                result["RobotModeData"] = self._get_data(mode, "!IBQ???????BBddd", _MODE_FIELDS_46)
        board = subs.get(3)
        if board is not None and "MasterBoardData" in result and self.version >= (3, 0) and len(board) >= 67:
            result["MasterBoardData"]["safetyMode"] = board[65]
            result["MasterBoardData"]["inReducedMode"] = bool(board[66])
        self._keep_static(subs)
        return result

    def _keep_static(self, subs):
        """Keep what the controller may send only once (KinematicsInfo, ConfigurationData, series)."""
        kin = subs.get(5)
        if kin is not None and len(kin) >= 225:
            values = struct.unpack_from(">6I24dI", kin, 5)
            self.static["kinematics"] = {"checksum": values[:6], "theta": values[6:12], "a": values[12:18],
                                         "d": values[18:24], "alpha": values[24:30], "status": values[30]}
        conf = subs.get(6)
        if conf is not None and len(conf) >= 445:
            values = struct.unpack_from(">53d4i", conf, 5)
            self.static["configuration"] = {
                "joint_limits": tuple(zip(values[0:12:2], values[1:12:2])),
                "max_joint_speed": values[12:24:2], "max_joint_acc": values[13:24:2],
                "masterboard_version": values[53], "controller_box_type": values[54],
                "robot_type": values[55], "robot_subtype": values[56]}
        if 10 in subs or (8 in subs and len(subs[8]) == 9):
            self.static["eseries"] = True          # SafetyData / 9-byte AdditionalInfo: e-Series only
        elif 8 in subs:
            self.static.setdefault("eseries", False)


#: state messages arriving this far apart [s], SLOW_WINDOW times in a row, lag behind the controller
SLOW_INTERVAL = 0.25
SLOW_WINDOW = 3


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
        self._arrivals = []

    @property
    def lagging(self) -> float | None:
        """Mean interval [s] of the last messages when they come far slower than 10 Hz, else None.

        A controller sends a state every 0.1 s; a connection that delivers
        them every 0.25 s or slower (each of the last three) falls further
        behind with every message: its data is old however "new" each
        message looks, so the link treats it as stale.
        """
        a = self._arrivals
        if len(a) < SLOW_WINDOW + 1:
            return None
        gaps = [y - x for x, y in zip(a, a[1:])]
        return sum(gaps) / len(gaps) if min(gaps) >= SLOW_INTERVAL else None

    def notifyAll(self):  # noqa: N802 (urx's spelling)
        self.count += 1
        mode = self.monitor._dict.get("RobotModeData") or {}
        t = mode.get("timestamp")
        if t is None or t != self._controller_time or self.stamp is None:
            self._controller_time = t
            self.stamp = time.monotonic()
            self._arrivals = [*self._arrivals, self.stamp][-(SLOW_WINDOW + 1):]
        self.notify_all()


class SecondaryMonitor(ursecmon.SecondaryMonitor):
    """urx's secondary-port reader on an already connected socket.

    Differences from urx (for this connection only): the socket is connected
    by the link with a timeout; the thread is a daemon; EOF ends
    the thread instead of spinning forever; any exception that ends the
    thread is kept in :attr:`failure` instead of printing a traceback; the
    parser is :class:`ParserUtils`.
    """

    def __init__(self, host, sock):  # noqa: super().__init__ would connect and block
        threading.Thread.__init__(self, name=f"ur3dq-secmon-{host}", daemon=True)
        self.logger = URX_LOG
        self._parser = ParserUtils()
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
        #: (major, minor, bugfix, build) from the version message, None until one arrived
        self.version = None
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
            self._note_version()
            ans = self._parser.find_first_packet(self._dataqueue[:])
            if ans:
                self._dataqueue = ans[1]
                return ans[0]
            chunk = self._s_secondary.recv(4096)
            if not chunk:
                raise ConnectionError("the controller closed the connection")
            self._dataqueue += chunk

    def _note_version(self):
        """Keep the controller's version message (sent once, first) before urx skips it as garbage."""
        q = self._dataqueue
        if self.version is None and len(q) >= 15 and q[4] == 20 and q[14] == 3:
            size = int.from_bytes(q[:4], "big")
            if len(q) >= size:
                self.version = parse_version_message(q[:size])

    def send_now(self, data: bytes):
        """Send bytes on the secondary socket at once (no queue, under urx's send lock)."""
        with self._prog_queue_lock:
            self._s_secondary.sendall(data)

    def close(self, timeout=1.0, drain=0.0):
        """End the reader and close the socket; ``drain`` s of polite closing (see ``close_reader``)."""
        self._trystop = True
        close_reader(self, self._s_secondary, timeout, drain)


class LinkURRobot(URRobot):
    """``urx.URRobot`` on a :class:`SecondaryMonitor` that is already receiving."""

    def __init__(self, host, secmon):  # noqa: URRobot.__init__ would open its own monitor
        self.logger = URX_LOG
        self.host = host
        self.csys = None
        self.secmon = secmon
        self.rtmon = None
        self.joinEpsilon = 0.01
        self.max_float_length = 6

