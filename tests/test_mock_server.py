"""Sockets, timing and robustness of the mock controller (raw sockets, no urx)."""

from __future__ import annotations

import os
import random
import selectors
import socket
import struct
import threading
import time

import pytest

import wire_decoder as W
from conftest import recv_until
from loopback import next_address
from ur3dq.mock import MockController

STATE = 1306  # 3.4


class StreamWatch:
    """Reads RobotState messages from several sockets in one thread, noting arrival times."""

    def __init__(self, socks):
        self.socks = socks
        self.times = {s.fileno(): [] for s in socks}
        self.bufs = {s.fileno(): b"" for s in socks}
        self.messages = {s.fileno(): [] for s in socks}

    def run(self, duration, keep=False):
        sel = selectors.DefaultSelector()
        for s in self.socks:
            s.setblocking(False)
            sel.register(s, selectors.EVENT_READ)
        end = time.monotonic() + duration
        while time.monotonic() < end:
            for key, _ in sel.select(min(0.05, max(0.0, end - time.monotonic()))):
                s = key.fileobj
                try:
                    data = s.recv(65536)
                except BlockingIOError:
                    continue
                if not data:
                    sel.unregister(s)
                    continue
                fd = s.fileno()
                self.bufs[fd] += data
                msgs, self.bufs[fd] = W.split_messages(self.bufs[fd])
                now = time.monotonic()
                for mtype, m in msgs:
                    if mtype == 16:
                        self.times[fd].append(now)
                        if keep:
                            self.messages[fd].append(m)
        sel.close()

    def max_gap(self, fd):
        t = self.times[fd]
        return max(b - a for a, b in zip(t, t[1:]))


def connect(host, port, timeout=2.0):
    return socket.create_connection((host, port), timeout=timeout)


def test_first_state_within_one_period_then_every_100_ms(make_mock):
    mock = make_mock()
    t0 = time.monotonic()
    s = connect(mock.host, 30002)
    try:
        buf = recv_until(s, lambda b: any(t == 16 for t, _ in W.split_messages(b)[0]), timeout=2)
        first = time.monotonic() - t0
        assert any(t == 16 for t, _ in W.split_messages(buf)[0])
        assert first < 0.1 + 0.1     # "within 100 ms", one period of tolerance for a loaded machine
        w = StreamWatch([s])
        w.run(2.0)
        t = w.times[s.fileno()]
        assert len(t) >= 15
        mean = (t[-1] - t[0]) / (len(t) - 1)
        assert mean == pytest.approx(0.1, abs=0.01)
        assert w.max_gap(s.fileno()) < 0.5
    finally:
        s.close()


def test_version_message_first_and_urx_syncs_without_false_packets(make_mock):
    from urx.ursecmon import ParserUtils

    mock = make_mock()
    with connect(mock.host, 30002) as s:
        buf = recv_until(s, lambda b: len(b) >= 55 + 4 * STATE, timeout=3)
    msgs, _ = W.split_messages(buf)
    assert msgs[0][0] == 20 and len(msgs[0][1]) == 55
    greeting = len(W.GREETINGS["3.4"])              # version + the 24-byte robot message
    assert W.greeting_shape(msgs[:greeting]) == W.GREETINGS["3.4"]
    assert all(t == 16 for t, _ in msgs[greeting:])  # nothing else on 30002
    p = ParserUtils()
    rest = buf
    found = []
    while True:
        r = p.find_first_packet(rest)
        if r is None:
            break
        pkt, rest = r
        found.append(pkt)
    assert found and all(len(f) == STATE for f in found)
    assert found[0] == msgs[greeting][1]            # the greeting skipped, nothing falsely found


def test_eight_clients_at_10_hz_without_gaps(make_mock):
    mock = make_mock()
    socks = [connect(mock.host, 30002) for _ in range(8)]
    try:
        w = StreamWatch(socks)
        w.run(2.5)
        for s in socks:
            assert len(w.times[s.fileno()]) >= 18
            assert w.max_gap(s.fileno()) < 0.5
    finally:
        for s in socks:
            s.close()


def test_no_gap_while_a_1_mb_script_is_parsed(make_mock):
    mock = make_mock()
    watcher = connect(mock.host, 30002)
    sender = connect(mock.host, 30001)
    try:
        script = b"def big():\n" + b"  x = 1\n" * (1024 * 1024 // 8) + b"end\n"
        assert len(script) > 1_000_000
        t = threading.Thread(target=sender.sendall, args=(script,), daemon=True)
        t.start()
        w = StreamWatch([watcher])
        w.run(2.0)
        t.join(5)
        assert not t.is_alive()
        assert w.max_gap(watcher.fileno()) < 0.5
        assert mock.wait_for(lambda: any(len(p.text) > 1_000_000 for p in mock.received_programs), timeout=5)
        assert mock.received_programs[-1].port == 30001
    finally:
        watcher.close()
        sender.close()


def test_no_gap_while_a_long_blended_path_is_planned(make_mock):
    import math

    from ur3dq.kinematics import forward_kinematics

    j0 = (0.1, -1.2, 1.0, -1.4, 1.2, 0.3)
    mock = make_mock(joints=j0)
    p = forward_kinematics(j0, "UR3").to_pose_vector()
    lines = []
    for i in range(400):      # ~0.6 s of planning in one go (IK along every blended segment)
        q = [p[0] + 0.05 * math.sin(i / 10), p[1], p[2] - 0.05 * math.cos(i / 10), *p[3:]]
        lines.append("movel(p[%s], a=1.2, v=0.5, r=0.001)" % ",".join(repr(float(x)) for x in q))
    program = ("def path():\n" + "\n".join(lines) + "\nend\n").encode()
    watcher = connect(mock.host, 30002)
    try:
        with connect(mock.host, 30002) as sender:
            sender.sendall(program)
            w = StreamWatch([watcher])
            w.run(2.0)
        # the promise is no gap a client would call stale (0.5 s); planning on 2 busy cores slows the
        # 10 Hz stream to 7-8 Hz for those 2 s (13-14 messages seen), which is no gap
        assert len(w.times[watcher.fileno()]) >= 10
        assert w.max_gap(watcher.fileno()) < 0.5
        assert mock.wait_for(lambda: mock.program_running, timeout=30)   # planning 400 blended lines takes seconds on a busy machine
    finally:
        watcher.close()


@pytest.mark.parametrize("port", [30001, 30002, 30003, 29999])
def test_random_bytes_on_any_port_do_not_hurt(make_mock, port):
    mock = make_mock()
    rng = random.Random(port)
    with connect(mock.host, port) as junk:
        for _ in range(20):
            junk.sendall(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 5000))))
        watcher = connect(mock.host, 30002)
        try:
            # 2 s, at least 14 of the 20 states: junk that hurt the stream stops it (0-2 states); a loaded
            # 2-core CI machine alone once held the mock back 0.3 s (6 and 7 of 10 in a 1 s window)
            w = StreamWatch([watcher])
            w.run(2.0)
            assert len(w.times[watcher.fileno()]) >= 14
        finally:
            watcher.close()
    with connect(mock.host, 29999) as d:
        recv_until(d, lambda b: b"\n" in b)
        d.sendall(b"robotmode\n")
        assert recv_until(d, lambda b: b"\n" in b) == b"Robotmode: RUNNING\n"
    assert mock.robot_mode == 7 and mock._server.error is None


def test_non_utf8_script_gives_runtime_exception_on_30001(make_mock):
    mock = make_mock()
    with connect(mock.host, 30001) as prim, connect(mock.host, 30002) as sec:
        recv_until(prim, lambda b: len(b) >= 55)
        sec.sendall(b"movej(\xff\xfe\x80)\n")
        buf = recv_until(prim, lambda b: any(
            t == 20 and W.decode_robot_message(m)["robotMessageType"] == 10
            for t, m in W.split_messages(b)[0]), timeout=3)
    kinds = [W.decode_robot_message(m)["robotMessageType"] for t, m in W.split_messages(buf)[0] if t == 20]
    assert 10 in kinds
    assert mock.received_programs[-1].port == 30002
    assert "\ufffd" in mock.received_programs[-1].text
    assert mock.joints == pytest.approx(mock._initial_joints if mock.sample() is None else mock.joints)
    assert not mock.program_running


def test_client_that_never_reads_does_not_stall_others_or_stop(make_mock):
    mock = make_mock()
    lazy = [connect(mock.host, 30002), connect(mock.host, 30003), connect(mock.host, 30001)]
    for s in lazy:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    watcher = connect(mock.host, 30002)
    try:
        w = StreamWatch([watcher])
        w.run(2.0)
        assert w.max_gap(watcher.fileno()) < 0.5 and len(w.times[watcher.fileno()]) >= 15
        t = time.monotonic()
        mock.stop()
        assert time.monotonic() - t < 1.0
    finally:
        watcher.close()
        for s in lazy:
            s.close()


def test_client_disconnecting_mid_message(make_mock):
    mock = make_mock()
    s = connect(mock.host, 30002)
    s.sendall(b"def half():\n  movej([0,0,0")
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    s.close()                                   # reset while the mock is sending state too
    for _ in range(5):
        c = connect(mock.host, 30002)
        recv_until(c, lambda b: len(b) > 600)   # read part of a message, then vanish
        c.close()
    assert mock.received_programs == []         # the half program never completed
    with connect(mock.host, 30002) as c:
        buf = recv_until(c, lambda b: len(W.split_messages(b)[0]) >= 4)
    assert [t for t, _ in W.split_messages(buf)[0]][:4] == [20, 20, 16, 16]   # version, sub-type 12, states
    assert mock.wait_for(lambda: mock._server.client_count() == 0, timeout=2)


def _mock_threads():
    return {t for t in threading.enumerate() if t.name.startswith("ur3dq-mock")}


def test_stop_within_one_second_with_clients_connected_and_no_thread_left():
    before = set(threading.enumerate())
    mock = MockController(host=next_address())
    mock.start()
    clients = [connect(mock.host, p) for p in (30001, 30002, 30003, 29999, 30002)]
    try:
        clients[1].sendall(b"movej([1,-1.5707963267948966,0,-1.5707963267948966,0,0], a=1, v=1)\n")
        assert mock.wait_for(lambda: mock.program_running, timeout=2)
        t = time.monotonic()
        mock.stop()
        assert time.monotonic() - t < 1.0
        left = [th for th in set(threading.enumerate()) - before if th.is_alive()]
        assert left == []
        for c in clients:   # every connection was reset or closed
            c.settimeout(1.0)
            with pytest.raises((ConnectionResetError, AssertionError, TimeoutError)):
                while True:
                    data = c.recv(65536)
                    assert data
    finally:
        for c in clients:
            c.close()
    # the ports are free again right away
    with MockController(host=mock.host) as again:
        assert again.running


def test_busy_port_raises_and_leaves_nothing_running():
    host = next_address()
    blocker = socket.socket()
    blocker.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    blocker.bind((host, 30003))
    blocker.listen(1)
    before = _mock_threads()
    try:
        with pytest.raises(OSError):
            MockController(host=host).start()
        assert _mock_threads() == before
    finally:
        blocker.close()


def test_non_loopback_host_is_refused_without_binding():
    with pytest.raises(ValueError, match="loopback"):
        MockController(host="0.0.0.0")
    with pytest.raises(ValueError, match="loopback"):
        MockController(host="192.0.2.10")


def test_programs_are_accepted_on_all_three_script_ports(make_mock):
    mock = make_mock()
    for port in (30001, 30002, 30003):
        with connect(mock.host, port) as s:
            s.sendall(f'textmsg("hello {port}")\n'.encode())
            assert mock.wait_for(lambda: any(p.port == port for p in mock.received_programs), timeout=2)
    assert [p.port for p in mock.received_programs] == [30001, 30002, 30003]
    assert mock.programs_on(30003) == ['textmsg("hello 30003")']


def test_drop_connections_resets_and_accepts_again(make_mock):
    mock = make_mock()
    a = connect(mock.host, 30002)
    b = connect(mock.host, 29999)
    try:
        recv_until(a, lambda x: len(x) > 100)
        mock.drop_connections(ports=[30002])
        a.settimeout(2)
        with pytest.raises((ConnectionResetError, AssertionError)):
            while True:
                assert a.recv(65536)
        b.sendall(b"robotmode\n")       # other ports untouched
        assert recv_until(b, lambda x: x.count(b"\n") >= 2).endswith(b"Robotmode: RUNNING\n")
        with connect(mock.host, 30002) as c:
            assert len(recv_until(c, lambda x: len(x) >= 55 + STATE)) >= 55 + STATE
    finally:
        a.close()
        b.close()


def test_freeze_stream_repeats_stale_state_then_unfreezes(make_mock):
    mock = make_mock()
    with connect(mock.host, 30002) as s:
        mock.freeze_stream()
        w = StreamWatch([s])
        w.run(0.6, keep=True)
        msgs = w.messages[s.fileno()][1:]      # the first may predate the freeze
        assert len(msgs) >= 3 and len(set(msgs)) == 1
        mock.unfreeze_stream()
        w = StreamWatch([s])
        w.run(0.5, keep=True)
        stamps = [W.decode_robot_state(m)["robot_mode"]["timestamp"] for m in w.messages[s.fileno()]]
        assert len(set(stamps)) == len(stamps) >= 3


def test_silent_freeze_sends_nothing(make_mock):
    mock = make_mock()
    with connect(mock.host, 30002) as s:
        recv_until(s, lambda b: len(b) >= 55 + STATE)
        mock.freeze_stream(silent=True)
        time.sleep(0.15)                           # let a message already queued drain
        recv_until(s, lambda b: False, timeout=0.05)
        assert recv_until(s, lambda b: len(b) > 0, timeout=0.6) == b""
        mock.unfreeze_stream()
        assert len(recv_until(s, lambda b: len(b) >= STATE, timeout=1)) >= STATE


def test_fragmented_and_slow_writes_still_frame_correctly(make_mock):
    mock = make_mock()
    mock.fragment_writes(16)
    with connect(mock.host, 30002) as s:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        buf = b""
        deadline = time.monotonic() + 3
        while len(W.split_messages(buf)[0]) < 5 and time.monotonic() < deadline:
            buf += s.recv(65536)
        msgs, _ = W.split_messages(buf)
        assert W.greeting_shape(msgs[:2]) == W.GREETINGS["3.4"]
        assert [t for t, _ in msgs[2:5]] == [16, 16, 16]
        assert all(len(m) == STATE for t, m in msgs[2:5])
    # how the pieces are queued (what arrives per recv() depends on the load of the machine)
    from ur3dq.mock.server import Client

    dummy = Client(socket.socket(), 30002, ("127.0.0.1", 0))
    try:
        mock._server._queue(dummy, bytes(STATE), False)
        pieces = [bytes(entry[1]) for entry in dummy.out]
        assert len(pieces) == -(-STATE // 16) and all(len(p) <= 16 for p in pieces)
        assert b"".join(pieces) == bytes(STATE)
    finally:
        dummy.sock.close()
    mock.fragment_writes(0)
    mock.slow_writes(0.01)
    with connect(mock.host, 30002) as s:
        first = recv_until(s, lambda b: len(b) >= 55)
        t_first = time.monotonic()
        buf = first + recv_until(s, lambda b: len(W.split_messages(first + b)[0]) >= 3, timeout=3)
        spread = time.monotonic() - t_first
        msgs, _ = W.split_messages(buf)
        assert [t for t, _ in msgs[:3]] == [20, 20, 16] and len(msgs[2][1]) == STATE
        assert spread >= 0.1    # 14 pieces of 100 bytes, 10 ms apart


def test_real_time_port_rate(make_mock):
    mock = make_mock()
    with connect(mock.host, 30003) as s:
        buf = recv_until(s, lambda b: len(b) >= 1060, timeout=2)
        t0 = time.monotonic()
        buf = recv_until(s, lambda b: len(b) >= 1060 * 126, timeout=4)
        elapsed = time.monotonic() - t0
    assert len(buf) >= 1060 * 126
    assert 0.8 <= elapsed <= 1.3              # 125 packets/s
    times = [W.decode_rt(buf[i:i + 1060])["time"] for i in range(0, 1060 * 120, 1060)]
    assert all(b - a == pytest.approx(0.008, abs=1e-9) for a, b in zip(times, times[1:]))


def test_loopback_allocator_gives_distinct_free_addresses():
    a, b, c = next_address(), next_address(), next_address()
    assert len({a, b, c}) == 3
    assert all(x.startswith("127.") for x in (a, b, c))


@pytest.mark.skipif(not hasattr(os, "getpid"), reason="needs a process id")
def test_free_loopback_address_helper():
    from ur3dq.mock import free_loopback_address, is_loopback

    host = free_loopback_address()
    assert is_loopback(host) and host != "127.0.0.1"


def test_program_start_stop_key_messages_and_textmsg_on_30001_only(make_mock):
    mock = make_mock(joints=(0.1, -1.2, 1.0, -1.4, 1.2, 0.3))
    with connect(mock.host, 30001) as prim, connect(mock.host, 30002) as sec:
        sec.sendall(b'def hello():\n  textmsg("moving")\n  movej([0.2,-1.2,1.0,-1.4,1.2,0.3], a=2, v=1)\nend\n')

        def robot_messages(b):
            return [W.decode_robot_message(m) for t, m in W.split_messages(b)[0] if t == 20]

        buf = recv_until(prim, lambda b: any(m.get("title") == "PROGRAM_XXX_STOPPED" for m in robot_messages(b)),
                         timeout=4)
        msgs = robot_messages(buf)
        seen = [(m["robotMessageType"], m.get("title"), m.get("text")) for m in msgs[2:]]   # after the greeting
        assert seen == [(7, "PROGRAM_XXX_STARTED", "hello"), (0, None, "moving"),
                        (7, "PROGRAM_XXX_STOPPED", "hello")]
        sec_buf = recv_until(sec, lambda b: False, timeout=0.3)
        assert [t for t, _ in W.split_messages(sec_buf)[0]] and all(
            t == 16 for t, _ in W.split_messages(sec_buf)[0][2:])   # only state after the greeting


def test_a_stopj_sent_just_before_a_reset_is_still_received(make_mock):
    """A client sends ``stopj`` and exits with unread data, which resets the connection (RST).  The
    bytes it sent stay readable after the reset, and a controller reads each connection apart from
    writing it, so it acts on them.  The mock once dropped such a client on the failed write without
    reading it (a starved stream on 3.4 in CI: the stopj ur3dq sent never arrived).  Here the I/O
    thread is held while the client sends and resets, so the next write fails first, every time."""
    mock = make_mock()
    s = connect(mock.host, 30002)
    recv_until(s, lambda b: len(b) > 100)         # connected and streaming; later state stays unread
    held, release = threading.Event(), threading.Event()
    mock._server.call(lambda: (held.set(), release.wait(5)))
    assert held.wait(2)
    client = next(c for c in mock._server.clients.values() if c.port == 30002)
    mock._server.send(client.id, b"x" * 64)
    s.sendall(b"stopj(2.0)\n")

    def arrived():                                # the bytes reach the mock's socket before the reset
        try:
            return client.sock.recv(64, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b"stopj(2.0)\n"
        except BlockingIOError:
            return False

    assert mock.wait_for(arrived, timeout=2)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    s.close()
    release.set()
    assert mock.wait_for(lambda: mock.programs_on(30002) == ["stopj(2.0)"], timeout=2), mock.programs_on()
    gone = [e[2] for e in list(mock.events) if e[1] == "disconnect" and e[2]["port"] == 30002]
    assert gone and gone[-1]["how"] == "reset"
