"""Robot messages from the controller's primary port (30001): which programs run.

The secondary port (30002, what urx reads) carries only RobotState, so it
cannot tell *whose* program is running.  The primary port also carries the
controller's robot messages (protocol reference §6): a ``def NAME():``
program that starts produces a KEY message ``PROGRAM_XXX_STARTED`` with text
``NAME``, and one that ends (or is aborted by a newer program)
``PROGRAM_XXX_STOPPED`` ``NAME``; a program the controller rejects produces a
RUNTIME_EXCEPTION (line, column, text).  UR's own client library uses the
same messages to run scripts blocking.  :class:`PrimaryMonitor` reads them
in a daemon thread and keeps:

* the name of the named program running now (the last STARTED without its
  STOPPED), :attr:`PrimaryMonitor.running_name`;
* for every program name ever seen, whether it started and ended;
* runtime exceptions and error codes with their arrival time.

The link gives every program it sends a unique name (``ur3dq_<tag>_<n>``),
so "the running program is ours" is a fact read from the controller, not a
guess.  A controller that never sends KEY messages (not every software
version is documented to) is detected as such (:attr:`keys_seen` stays
False) and the link falls back to the state stream.

Times are ``time.monotonic()`` seconds.  Nothing is ever sent on this
connection except the polite close.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import struct
import threading
import time

__all__ = ["PrimaryMonitor", "parse_robot_message", "close_reader", "PRIMARY_PORT"]

log = logging.getLogger("ur3dq.link")

PRIMARY_PORT = 30001
_MESSAGE_ROBOT = 20
_KEY, _ERROR_CODE, _RUNTIME_EXCEPTION = 7, 6, 10
_MAX_MESSAGE = 1 << 20


def parse_robot_message(frame: bytes):
    """Decode one primary-port message of type 20 (robot message).

    Returns ``(kind, fields)`` with kind ``"key"`` (fields: code, argument,
    title, text), ``"runtime_exception"`` (line, column, text),
    ``"error_code"`` (code, argument, level, text) or ``None`` for anything
    else (RobotState, version, text messages, malformed frames).

    >>> body = struct.pack(">QbBiiB", 0, -2, 7, 0, 0, 19) + b"PROGRAM_XXX_STARTEDur3dq_a_1"
    >>> parse_robot_message(struct.pack(">iB", 5 + len(body), 20) + body)
    ('key', {'code': 0, 'argument': 0, 'title': 'PROGRAM_XXX_STARTED', 'text': 'ur3dq_a_1'})
    """
    if len(frame) < 15 or frame[4] != _MESSAGE_ROBOT:
        return None
    kind = frame[14]
    payload = frame[15:]
    try:
        if kind == _KEY and len(payload) >= 9:
            code, argument, size = struct.unpack_from(">iiB", payload)
            title = payload[9 : 9 + size].decode("utf-8", "replace")
            text = payload[9 + size :].decode("utf-8", "replace").rstrip("\x00")
            return "key", {"code": code, "argument": argument, "title": title, "text": text}
        if kind == _RUNTIME_EXCEPTION and len(payload) >= 8:
            line, column = struct.unpack_from(">II", payload)
            return "runtime_exception", {"line": line, "column": column,
                                         "text": payload[8:].decode("utf-8", "replace").rstrip("\x00")}
        if kind == _ERROR_CODE and len(payload) >= 20:
            code, argument, level = struct.unpack_from(">iii", payload)
            return "error_code", {"code": code, "argument": argument, "level": level,
                                  "text": payload[20:].decode("utf-8", "replace").rstrip("\x00")}
    except struct.error:
        return None
    return None


class PrimaryMonitor(threading.Thread):
    """Read robot messages from ``sock`` (connected to port 30001) until closed.

    Attributes
    ----------
    keys_seen : bool
        At least one PROGRAM_XXX_STARTED/STOPPED KEY message arrived.
    running_name : str or None
        The named program running now, as the KEY messages tell.
    failure : BaseException or None
        Why the reader ended (None while it runs or after :meth:`close`).
    """

    def __init__(self, host, sock):
        super().__init__(name=f"ur3dq-primary-{host}", daemon=True)
        self.host = host
        self._sock = sock
        self._cond = threading.Condition()
        self._closing = False
        self.keys_seen = False
        self.running_name = None
        self._program_starts: dict[str, float] = {}
        self._program_stops: dict[str, float] = {}
        self.exceptions: list[tuple[float, dict]] = []
        self.failure = None
        self.start()

    # ---- reading
    def run(self):
        buf = b""
        try:
            while not self._closing:
                try:
                    chunk = self._sock.recv(65536)
                except (socket.timeout, TimeoutError):
                    continue
                if not chunk:
                    raise ConnectionError("the controller closed the primary connection")
                buf += chunk
                while len(buf) >= 5:
                    size = int.from_bytes(buf[:4], "big", signed=True)
                    if size < 5 or size > _MAX_MESSAGE:
                        raise ConnectionError(f"a primary-port message of {size} bytes cannot be framed")
                    if len(buf) < size:
                        break
                    frame, buf = buf[:size], buf[size:]
                    if frame[4] == _MESSAGE_ROBOT:
                        self._on_message(parse_robot_message(frame))
        except BaseException as exc:
            if not self._closing:
                self.failure = exc
                log.debug("primary monitor of %s stopped: %r", self.host, exc)
        finally:
            with self._cond:
                self._cond.notify_all()

    def _on_message(self, decoded):
        if decoded is None:
            return
        kind, fields = decoded
        now = time.monotonic()
        with self._cond:
            if kind == "key" and fields["title"] in ("PROGRAM_XXX_STARTED", "PROGRAM_XXX_STOPPED"):
                self.keys_seen = True
                name = fields["text"].strip()
                if fields["title"] == "PROGRAM_XXX_STARTED":
                    self._program_starts[name] = now
                    self.running_name = name
                else:
                    self._program_stops[name] = now
                    if self.running_name == name:
                        self.running_name = None
            elif kind in ("runtime_exception", "error_code"):
                self.exceptions.append((now, dict(fields, kind=kind)))
                del self.exceptions[:-50]
            self._cond.notify_all()

    # ---- queries
    @property
    def alive(self) -> bool:
        return self.is_alive() and self.failure is None

    def started(self, name) -> bool:
        with self._cond:
            return name in self._program_starts

    def stopped(self, name) -> bool:
        with self._cond:
            return name in self._program_stops

    def exception_since(self, since: float):
        """The first runtime exception or error code that arrived after ``since`` (dict) or None."""
        with self._cond:
            for t, fields in self.exceptions:
                if t >= since:
                    return fields
        return None

    def close(self, timeout=0.5):
        self._closing = True
        close_reader(self, self._sock, timeout)


def close_reader(thread: threading.Thread, sock, timeout: float, drain: float = 0.0):
    """End a socket reader thread: shut the socket down, join the thread (not from itself), close.

    ``drain`` > 0 closes politely, for a connection whose last bytes must
    arrive (a ``stopj``): half-close (FIN after the data), let the thread read
    on for up to ``drain`` s until the peer closes too, then close.  Closing
    with unread data resets the connection instead (RST), and a peer that
    drops a reset connection before reading it loses what we sent last.
    """
    if drain > 0 and thread.is_alive() and threading.current_thread() is not thread:
        with contextlib.suppress(OSError):
            sock.shutdown(socket.SHUT_WR)
            thread.join(drain)
    with contextlib.suppress(OSError):
        sock.shutdown(socket.SHUT_RDWR)
    if thread.is_alive() and threading.current_thread() is not thread:
        thread.join(timeout)
    with contextlib.suppress(OSError):
        sock.close()
