"""One driver per controller: a lock per controller address on this machine.

Two ``ur3dq run`` processes against one robot would interleave their
programs (each new program aborts the running one).  Before its first
motion a :class:`~ur3dq.link.Link` takes :class:`ControllerLock` for the
controller's address; a second process gets
:class:`~ur3dq.errors.RobotNotReady` (state ``"BUSY"``, exit code 4) naming
the process that holds it, before anything is sent.

The lock is an ``fcntl.flock`` on ``<lock dir>/<address>.lock`` (lock dir:
``$UR3DQ_LOCK_DIR``, else ``<tmp>/ur3dq-locks``).  The kernel releases it
when the process ends, however it ends (exit, exception, Ctrl-C,
``kill -9``), so a lock can never outlive its holder: a lock file whose
process is gone is *stale*, is detected as such (the flock succeeds) and is
taken over, and :attr:`ControllerLock.stale_holder` says whose it was.  The
file holds the holder's pid, start time and command line, for the message.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import sys
import tempfile
import time

from ur3dq.errors import RobotNotReady

__all__ = ["ControllerLock", "lock_dir"]


def lock_dir() -> str:
    return os.environ.get("UR3DQ_LOCK_DIR") or os.path.join(tempfile.gettempdir(), "ur3dq-locks")


def _file_for(address: str) -> str:
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", str(address)) or "controller"
    return os.path.join(lock_dir(), f"{safe}.lock")


def _read_holder(fd) -> dict:
    with contextlib.suppress(OSError, ValueError):
        os.lseek(fd, 0, os.SEEK_SET)
        text = os.read(fd, 4096).decode("utf-8", "replace").strip()
        if text:
            data = json.loads(text)
            if isinstance(data, dict):
                return data
    return {}


def _describe(holder: dict) -> str:
    pid = holder.get("pid", "?")
    cmd = holder.get("command") or "ur3dq"
    since = holder.get("since")
    when = f", since {time.strftime('%H:%M:%S', time.localtime(since))}" if isinstance(since, (int, float)) else ""
    return f"pid {pid}, '{cmd}'{when}"


class ControllerLock:
    """The exclusive right of this process to drive the controller at ``address``.

    >>> lock = ControllerLock("127.0.0.9")
    >>> lock.acquire(); lock.held
    True
    >>> lock.release(); lock.held
    False
    """

    def __init__(self, address: str):
        self.address = str(address)
        self.path = _file_for(self.address)
        self._fd = None
        self.stale_holder: dict | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def holder(self) -> dict | None:
        """Who holds the lock now (another process), or None when it is free or ours."""
        if self._fd is not None:
            return None
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except OSError:
            return None
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return _read_holder(fd) or {"pid": "?"}
            fcntl.flock(fd, fcntl.LOCK_UN)
            return None
        finally:
            os.close(fd)

    def acquire(self):
        """Take the lock or raise RobotNotReady (state BUSY) naming its holder; idempotent."""
        if self._fd is not None:
            return
        os.makedirs(lock_dir(), mode=0o1777, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise RobotNotReady(
                f"Another ur3dq process ({_describe(holder)}) is driving the robot at {self.address}; "
                f"wait until it has finished (or stop it) and run again.", state="BUSY") from None
        except BaseException:
            os.close(fd)
            raise
        previous = _read_holder(fd)
        if previous.get("pid") not in (None, os.getpid()):
            self.stale_holder = previous          # its process ended without releasing: the kernel did
        record = {"pid": os.getpid(), "since": time.time(), "command": " ".join(["ur3dq", *sys.argv[1:]])[:200],
                  "address": self.address}
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, json.dumps(record).encode())
        self._fd = fd

    def release(self):
        """Give the lock back (idempotent); the file stays, empty."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)
