"""The link's channels: the real-time stream it watches motion through, the ports it picks, old software refused.

Every mock binds its own loopback address; fake controllers here are small
socket servers on loopback too.
"""

from __future__ import annotations

import contextlib
import math
import socket
import struct
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from loopback import next_address
from ur3dq.errors import ConnectionFailure, RobotNotReady
from ur3dq.link import Link, RobotStatus
from ur3dq.link.realtime import MAX_PACKET, MIN_PACKET, parse_realtime
from ur3dq.mock import protocol as P

HOME = (0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0)
finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)


# ------------------------------------------------------------------ the real-time packet


@settings(max_examples=60, deadline=None)
@given(q=st.lists(finite, min_size=6, max_size=6), qd=st.lists(finite, min_size=6, max_size=6),
       pose=st.lists(finite, min_size=6, max_size=6), t=st.floats(0, 1e6), mode=st.integers(-1, 8),
       safety=st.integers(1, 13), scaling=st.floats(0, 1), program=st.sampled_from([1, 2, 3, 4]),
       firmware=st.sampled_from(["3.4", "3.15", "5.x"]))
def test_realtime_packet_decodes_what_the_mock_encodes(q, qd, pose, t, mode, safety, scaling, program, firmware):
    fw = P.get_firmware(firmware)
    frame = P.StateFrame(time=t, q_actual=tuple(q), qd_actual=tuple(qd), tool_pose=tuple(pose), robot_mode=mode,
                         safety_mode=safety, speed_scaling=scaling, program_state=program)
    s = parse_realtime(P.rt_packet(frame, fw))
    assert s.size == fw.rt_size
    assert s.time == t and s.joints.tolist() == q and s.joint_speeds.tolist() == qd and s.tcp_pose.tolist() == pose
    assert (s.robot_mode, s.safety_mode, s.speed_scaling, s.program_state) == (mode, safety, scaling, program)
    assert s.program_running == (program != 1 and program != 4)


def test_realtime_packet_without_program_state_and_bad_sizes():
    pkt = bytearray(MIN_PACKET)
    struct.pack_into(">i", pkt, 0, MIN_PACKET)
    assert parse_realtime(bytes(pkt)).program_state is None
    assert parse_realtime(bytes(pkt)).program_running is None
    mislabelled = struct.pack(">i", 1060) + bytes(MIN_PACKET - 4)
    with pytest.raises(ValueError, match="says it has 1060"):
        parse_realtime(mislabelled)
    short = struct.pack(">i", 692) + bytes(688)                     # the 1.x layout urx reads
    with pytest.raises(ValueError, match="expected 1044"):
        parse_realtime(short)
    with pytest.raises(ValueError):
        parse_realtime(struct.pack(">i", MAX_PACKET + 4) + bytes(MAX_PACKET))


# ------------------------------------------------------------------ the link watches the fast stream


@pytest.mark.parametrize("firmware,period", [("3.4", 0.008), ("5.x", 0.002)])
def test_link_reads_the_realtime_stream_at_its_rate(make_mock, firmware, period):
    mock = make_mock(firmware=firmware, joints=HOME)
    with Link.connect(mock.host, timeout=3.0) as link:
        assert link.realtime_port in (30003, 30013)
        rt = link._rt
        with rt.cond:
            rt.cond.wait_for(lambda: rt.count >= 30 and rt.period is not None, timeout=3.0)
        assert rt.period == pytest.approx(period, abs=1e-9)       # controller time per packet
        st0 = link.status()
        assert np.allclose(st0.joints, HOME, atol=1e-12)
        mock.set_joints([0.1, -1.5, 0.2, -1.6, 0.3, 0.4])
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and not np.allclose(link.status().joints, [0.1, -1.5, 0.2, -1.6, 0.3, 0.4]):
            time.sleep(0.002)
        assert np.allclose(link.status().joints, [0.1, -1.5, 0.2, -1.6, 0.3, 0.4], atol=1e-12)


@pytest.mark.parametrize("firmware,period", [("3.4", 0.008), ("5.x", 0.002)])
def test_moves_are_judged_on_realtime_packets(make_mock, firmware, period):
    """Completion and rest are decided sample by sample at 125/500 Hz, not on the 10 Hz stream."""
    mock = make_mock(firmware=firmware, joints=HOME)
    target = np.array(HOME) + [0.2, 0, 0, 0, 0, 0]
    with Link.connect(mock.host, timeout=3.0) as link:
        T = 0.2 / 0.5 + 0.5 / 1.0        # trapezoid: v = 0.5 rad/s, a = 1 rad/s²
        c0 = link._rt.count
        link.movej(target, 1.0, 0.5)
        ended_at = link._ended[0][1]     # the sample number in which the program was seen ending
        still = link.wait_still()
    assert np.allclose(still, target, atol=1e-6)
    # at least a quarter of T / period real-time packets were watched (a loaded machine drops some: one with
    # two CPU burners beside the suite watched a third at 500 Hz; the 10 Hz stream would have T / 0.1 = 9)
    assert ended_at - c0 >= 0.25 * T / period


def test_a_realtime_program_state_that_contradicts_robot_mode_data_is_not_trusted(make_mock, monkeypatch):
    """A controller whose real-time 'program state' means something else: moves still end honestly."""
    real = P.rt_packet

    def constant_zero(s, fw):
        pkt = bytearray(real(s, fw))
        struct.pack_into(">d", pkt, 1052, 0.0)      # 0 = "stopping" for ever
        return bytes(pkt)

    monkeypatch.setattr(P, "rt_packet", constant_zero)
    mock = make_mock(firmware="3.4", joints=HOME)
    target = np.array(HOME) + [0.1, 0, 0, 0, 0, 0]
    with Link.connect(mock.host, timeout=3.0) as link:
        deadline = time.monotonic() + 2.0
        while not link._rt_distrusted and time.monotonic() < deadline:
            link.status()                                       # each new secondary message is compared
            time.sleep(0.02)
        assert link._rt_distrusted                # idle, yet "stopping": contradicts RobotModeData
        assert link.status().program_running is False           # the 10 Hz flag is used instead
        link.movej(target, 1.0, 0.5)
        assert np.allclose(link.wait_still(), target, atol=1e-6)


def test_realtime_stream_lost_is_a_lost_link(make_mock):
    mock = make_mock(firmware="3.4", joints=HOME)
    with Link.connect(mock.host, timeout=3.0) as link:
        mock.drop_connections(ports=[30003])
        deadline = time.monotonic() + 2.0
        while link._rt.alive and time.monotonic() < deadline:
            time.sleep(0.01)
        with pytest.raises(Exception, match=r"Lost the connection to .*:30003 \(the real-time stream"):
            link.check_ready()


# ------------------------------------------------------------------ flags and old software


def _status(**kw):
    base = dict(robot_mode=7, safety_mode=1, program_running=False, program_paused=False, emergency_stopped=False,
                protective_stopped=False, power_on=True, joints=np.zeros(6), joint_speeds=np.zeros(6),
                tcp_pose=None, tcp_offset=None, speed_fraction=1.0, data_age=0.0, firmware="CB3 3.5+ or e-Series")
    base.update(kw)
    return RobotStatus(**base)


def test_running_with_flags_that_disagree_is_not_ready():
    assert _status().problem is None
    assert _status(robot_connected=False).problem[0] == "ROBOT_NOT_CONNECTED"
    assert _status(power_on=False).problem[0] == "POWER_OFF"
    assert "power off" in _status(power_on=False).problem[1]
    assert _status(robot_mode=3, power_on=False).problem[0] == "POWER_OFF"        # robot mode's own name first
    assert "robot mode is POWER_OFF" in _status(robot_mode=3, power_on=False).problem[1]


def _cb2_server(host, stop):
    """A controller sending software 1.8's version message and a RobotState with 29-byte RobotModeData."""
    name = b"URControl"
    version = struct.pack(">bB", -2, 3) + struct.pack(">b", len(name)) + name + struct.pack(">BBii", 1, 8, 16, 0)
    version = struct.pack(">iBQ", 5 + 8 + len(version) + 19, 20, 0) + version + b"01-01-2014, 12:00:00"[:19]
    mode = struct.pack(">iBQ???????Bd", 29, 0, 0, True, True, True, False, False, False, False, 1, 1.0)
    joints = struct.pack(">iB", 251, 1) + b"".join(struct.pack(">dddffffB", 0, 0, 0, 0, 0, 0, 0, 253)
                                                   for _ in range(6))
    state = mode + joints
    state = struct.pack(">iB", 5 + len(state), 16) + state
    srv = socket.create_server((host, 30002))
    srv.settimeout(0.2)
    while not stop.is_set():
        try:
            conn, _ = srv.accept()
        except TimeoutError:
            continue
        with conn:
            conn.sendall(version)
            while not stop.is_set():
                try:
                    conn.sendall(state)
                except OSError:
                    break
                stop.wait(0.1)
    srv.close()


def test_a_cb2_controller_is_refused_naming_its_software():
    host = next_address()
    stop = threading.Event()
    t = threading.Thread(target=_cb2_server, args=(host, stop), daemon=True)
    t.start()
    try:
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline:
            try:
                socket.create_connection((host, 30002), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.02)
        t0 = time.monotonic()
        with pytest.raises(RobotNotReady, match=r"29-byte robot mode data.*CB2.*software 1\.x") as info:
            Link.connect(host, timeout=3.0)
        assert info.value.state == "UNSUPPORTED_SOFTWARE"
        assert "DISCONNECTED" not in str(info.value)
        assert time.monotonic() - t0 < 3.0
    finally:
        stop.set()
        t.join(2)


def test_a_state_stream_that_falls_behind_is_stale_even_though_every_message_is_new(make_mock):
    """e-Series short states (682 B) in 2-byte pieces 1 ms apart: one every ~0.35 s, each 'new', all late."""
    mock = make_mock(firmware="5.x", joints=HOME)
    mock.fragment_writes(2)
    mock.slow_writes(0.001)
    # (on an idle machine the lag rule fires, "arrives every 0.3x s instead of every 0.1 s"; on a loaded one a
    # message may take over 0.5 s and the plain rule fires first: stale either way, never "fresh")
    with pytest.raises(ConnectionFailure, match=r"arrives every 0\.\d+ s instead of every 0\.1 s|for 0\.\d+ s") as info:
        with Link.connect(mock.host, timeout=5.0) as link:
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                link.check_ready()
                time.sleep(0.05)
    assert "stale" in str(info.value)
    assert mock.programs_on() == []


def test_lagging_needs_three_slow_intervals_in_a_row():
    from ur3dq.link.urx_compat import _Condition

    class Mon:
        _dict = {"RobotModeData": {"timestamp": 0}}

    cond = _Condition(Mon())
    cond._arrivals = [0.0, 0.1, 0.2, 0.3]
    assert cond.lagging is None
    cond._arrivals = [0.0, 0.3, 0.6, 0.9]
    assert cond.lagging == pytest.approx(0.3)
    cond._arrivals = [0.0, 0.3, 0.4, 0.7]          # one normal interval: not (yet) lagging
    assert cond.lagging is None


@pytest.mark.parametrize("drain", [0.3, 0.0], ids=["polite", "at-once"])
def test_close_reader_with_drain_ends_by_eof_where_closing_at_once_resets(drain):
    """``close_reader(..., drain)`` (what :meth:`Link.close` does after a stopj) half-closes, reads on
    until the peer closes, and only then closes: the peer sees our last bytes, then EOF, and may keep
    writing until it closes.  Closing at once with unread data resets the connection (RST), and the
    peer's next write fails: the contrast shows what the drain is for."""
    from ur3dq.link.primary import close_reader

    host = next_address()
    srv = socket.socket()
    srv.bind((host, 0))
    srv.listen()
    client = socket.create_connection(srv.getsockname(), timeout=2)
    peer, _ = srv.accept()
    peer.settimeout(2)
    stop_reading = threading.Event()

    def slow_reader():                     # a reader that lags: unread bytes are always waiting
        with contextlib.suppress(OSError):
            while not stop_reading.is_set() and client.recv(64):
                time.sleep(0.001)

    reader = threading.Thread(target=slow_reader, daemon=True)
    reader.start()
    try:
        peer.sendall(b"s" * 4000)          # state the client has not read yet (~0.1 s of reading)
        client.sendall(b"stopj(2.0)\n")
        closer = threading.Thread(target=close_reader, args=(reader, client, 1.0, drain), daemon=True)
        closer.start()
        got = b""
        while not got.endswith(b"\n"):
            got += peer.recv(64)
        assert got == b"stopj(2.0)\n"
        assert peer.recv(64) == b""            # then EOF (our FIN) in both cases
        if drain:
            peer.sendall(b"s" * 100)           # the controller still writes: the client is reading on
            peer.close()                       # and closes; the drain ends with it
            closer.join(2)
            assert not closer.is_alive() and not reader.is_alive()
        else:
            closer.join(2)
            with pytest.raises(OSError):       # the unread data turned our close into a reset
                for _ in range(50):
                    peer.sendall(b"s" * 100)
                    time.sleep(0.002)
    finally:
        stop_reading.set()
        for s in (client, peer, srv):
            s.close()
