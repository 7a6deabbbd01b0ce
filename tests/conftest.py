"""Shared pytest fixtures: loopback addresses, mock controllers, urx clients.

- ``loopback``: a fresh 127.x.y.z (``tests/loopback.py: next_address()``).
- ``make_mock(**kwargs)``: start a ``MockController`` on its own address;
  stopped at teardown (after the urx clients made by ``make_urx``).
- ``make_urx(mock_or_host, use_rt=False)``: an unmodified ``urx.URRobot``
  closed at teardown *before* its mock (urx busy-loops on a server EOF).
- ``recv_until(sock, predicate, timeout)``: read from a socket until
  ``predicate(buffer)`` holds or the deadline passes.
"""

from __future__ import annotations

import os
import signal
import sys
import time

import pytest

sys.path.insert(0, os.path.dirname(__file__))

from loopback import next_address  # noqa: E402

# On a pipe the CLI's tables are PIPE_WIDTH (200) columns unless COLUMNS says otherwise, and the tests read
# that layout: a COLUMNS of the developer's shell, or the 80 that pytest-xdist's workers are started with,
# must not leak into them (tests that want a width set it themselves).
for _name in ("COLUMNS", "LINES"):
    os.environ.pop(_name, None)

# The calibrated IK kernel runs a batch on every CPU; the two xdist workers share two CPUs with the mock's
# real-time streams, whose timing tests a CPU-wide burst of the other worker would starve.  One thread
# each here (and in every ur3dq the tests start); tests of the threading pass their own count.
os.environ["UR3DQ_THREADS"] = "1"
if "ur3dq.calibrated_kernel" in sys.modules:     # imported before this file (the doctests of ur3dq/)
    sys.modules["ur3dq.calibrated_kernel"].THREADS = 1

# A shell starts background jobs with SIGINT ignored, and an ignored signal stays ignored across exec: the
# ur3dq processes the Ctrl-C tests spawn would ignore their SIGINT and time out.  A handler (not SIG_IGN)
# here makes the children start with the default, as from a terminal.
try:
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
except ValueError:          # not the main thread: leave it
    pass


@pytest.fixture
def loopback():
    """A loopback address of this test's own (127.x.y.z)."""
    return next_address()


@pytest.fixture
def make_mock():
    from ur3dq.mock import MockController

    mocks = []

    def factory(host=None, **kwargs):
        mock = MockController(host=host or next_address(), **kwargs)
        mock.start()
        mocks.append(mock)
        return mock

    yield factory
    for mock in reversed(mocks):
        mock.stop()


@pytest.fixture
def make_link(make_mock):
    """``make_link(**mock_kwargs) -> (mock, link)``: a mock and a :class:`ur3dq.link.Link` connected to it;
    the links are closed before their mocks."""
    from ur3dq.link import Link

    links = []

    def factory(**kwargs):
        mock = make_mock(**kwargs)
        lk = Link.connect(mock.host, timeout=3.0)
        links.append(lk)
        return mock, lk

    yield factory
    for lk in links:
        lk.close()


@pytest.fixture
def make_urx(make_mock):
    import urx

    clients = []

    def factory(target, use_rt=False):
        host = getattr(target, "host", target)
        robot = urx.URRobot(host, use_rt=use_rt)
        clients.append(robot)
        return robot

    yield factory
    for robot in reversed(clients):
        try:
            robot.close()
        except Exception:
            pass


def recv_until(sock, predicate, timeout=3.0, bufsize=65536):
    """Receive into a buffer until ``predicate(buf)`` is true; return the buffer (maybe short)."""
    deadline = time.monotonic() + timeout
    buf = b""
    while not predicate(buf):
        left = deadline - time.monotonic()
        if left <= 0:
            break
        sock.settimeout(left)
        try:
            chunk = sock.recv(bufsize)
        except (TimeoutError, OSError):
            break
        if not chunk:
            break
        buf += chunk
    return buf
