"""Tests of ur3dq.link against the mock controller (every firmware flavour) and raw sockets."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from urx import ursecmon
from e2e_helpers import unwrap

from loopback import next_address
from ur3dq.errors import ConnectionFailure, RobotNotReady, UsageError
from ur3dq.link import Link, format_number, movej_program, trapezoid_duration
from ur3dq.link import channels, core, urx_compat
from ur3dq.session import simulated

FIRMWARES = ["3.4", "3.15", "5.x"]
HOME = (0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0)


def secmon_threads(host=None):
    return [t for t in threading.enumerate() if t.name.startswith("ur3dq-secmon") and (host is None or host in t.name)]


@pytest.fixture(params=FIRMWARES)
def firmware(request):
    return request.param


@pytest.fixture
def linked(make_link, firmware):
    """(mock, link) for one firmware flavour (conftest's ``make_link``); the link is closed before the mock."""
    return lambda **kwargs: make_link(firmware=firmware, **kwargs)


def programs(mock, prefix):
    from e2e_helpers import unwrap

    return [p for p in map(unwrap, mock.programs_on()) if p.strip().startswith(prefix)]


# ------------------------------------------------------------------ pure helpers


@settings(max_examples=300)
@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6))
def test_format_number_is_lossless_and_has_no_exponent(x):
    s = format_number(x)
    assert float(s) == x and "e" not in s.lower()


def test_format_number_refuses_non_finite():
    with pytest.raises(UsageError):
        format_number(float("nan"))


@settings(max_examples=200)
@given(st.floats(0, 10), st.floats(0.01, 3.14), st.floats(0.01, 40))
def test_trapezoid_duration_matches_the_profile(d, v, a):
    t = trapezoid_duration(d, v, a)
    # integrate the profile independently: accelerate at a up to min(v, peak), cruise, decelerate
    peak = min(v, math.sqrt(a * d))
    ramp = peak / a
    covered_in_ramps = peak * ramp
    cruise = (d - covered_in_ramps) / v if peak >= v else 0.0
    assert math.isclose(t, 2 * ramp + cruise, rel_tol=1e-9, abs_tol=1e-12)


# ------------------------------------------------------------------ the 47-byte parser fix (no sockets)


def _sub(ptype, fmt, *values):
    body = struct.pack(">" + fmt, *values)
    return struct.pack(">IB", 5 + len(body), ptype) + body


def _state_message(mode_size, robot_mode=7, safety_mode=1, q=HOME, running=False):
    """A RobotState built from the protocol reference §4/§15 (independent of the mock's encoder)."""
    mode = _sub(0, "Q???????BBddd", 123_456_000, True, True, True, False, False, running, False,
                robot_mode, 0, 0.75, 1.0, 1.0)
    if mode_size == 47:
        mode = struct.pack(">I", 47) + mode[4:] + b"\x00"
    joints = _sub(1, "dddffffB" * 6, *sum(([x, x, 0.0, 0.0, 48.0, 30.0, 0.0, 253] for x in q), []))
    cart = _sub(4, "12d", 0.1, 0.2, 0.3, 0.0, 3.1, 0.0, 0, 0, 0.05, 0, 0, 0)
    board = _sub(3, "IIBBddbbddffffBBBIBB", 0, 0, 0, 0, 0.0, 0.0, 0, 0, 0.0, 0.0, 35.0, 48.0, 0.5, 0.1,
                 safety_mode, 0, 0, 0, 0, 0)
    tool = _sub(2, "BBddfBffB", 0, 0, 0.0, 0.0, 24.0, 0, 0.0, 30.0, 253)
    body = mode + joints + cart + board + tool
    assert len(mode) == mode_size
    return struct.pack(">iB", 5 + len(body), 16) + body


@pytest.mark.parametrize("size", [46, 47])
def test_parser_reads_46_and_47_byte_robot_mode_data(size):
    msg = _state_message(size, robot_mode=7, safety_mode=3)
    ours = urx_compat.ParserUtils().parse(msg)
    assert ours["RobotModeData"]["robotMode"] == 7
    assert ours["RobotModeData"]["speedFraction"] == 0.75
    assert ours["MasterBoardData"]["safetyMode"] == 3
    assert ours["CartesianInfo"]["tcpOffsetZ"] == 0.05
    assert [ours["JointData"][f"q_actual{i}"] for i in range(6)] == list(HOME)


def test_plain_urx_parser_misreads_47_bytes_and_ours_does_not():
    plain = ursecmon.ParserUtils()
    plain.parse(_state_message(47))
    assert plain.version == (0, 0)  # so urx expects robot mode 0: "Robot stopped"
    ours = urx_compat.ParserUtils()
    ours.parse(_state_message(47))
    assert ours.version >= (3, 5) and ours.mode_data_size == 47
    ours46 = urx_compat.ParserUtils()
    ours46.parse(_state_message(46))
    assert ours46.version == (3, 2) and ours46.mode_data_size == 46


# ------------------------------------------------------------------ connecting


def test_refused_connection_is_a_quick_clean_error():
    host = next_address()  # nothing listens there
    t0 = time.monotonic()
    with pytest.raises(ConnectionFailure) as info:
        Link.connect(host, timeout=3.0)
    assert time.monotonic() - t0 < 3.0
    assert str(info.value) == (
        f"Cannot connect to {host}:30002: connection refused (is the controller on, and is this its address?)."
    )
    assert info.value.exit_code == 1


def test_unresolvable_host_name(monkeypatch):
    def fail(*a, **k):
        raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")

    monkeypatch.setattr(socket, "getaddrinfo", fail)
    with pytest.raises(ConnectionFailure, match=r"Cannot connect to robot\.example:30002: the host name does not resolve"):
        Link.connect("robot.example", timeout=1.0)


def test_empty_host_is_a_usage_error():
    with pytest.raises(UsageError):
        Link.connect("  ")


def test_silent_server_times_out_and_leaves_no_thread():
    host = next_address()
    server = socket.socket()
    server.bind((host, 30002))
    server.listen(1)
    try:
        t0 = time.monotonic()
        with pytest.raises(ConnectionFailure) as info:
            Link.connect(host, timeout=1.0)
        elapsed = time.monotonic() - t0
        assert 0.9 <= elapsed < 2.5
        assert str(info.value) == f"Connected to {host}:30002 but received no robot state within 1 s."
        deadline = time.monotonic() + 2
        while secmon_threads(host) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert secmon_threads(host) == []
    finally:
        server.close()


def test_server_closing_at_once_is_a_clean_error():
    host = next_address()
    server = socket.socket()
    server.bind((host, 30002))
    server.listen(1)

    def accept_and_close():
        conn, _ = server.accept()
        conn.close()

    t = threading.Thread(target=accept_and_close, daemon=True)
    t.start()
    try:
        with pytest.raises(ConnectionFailure, match="ended before any robot state arrived"):
            Link.connect(host, timeout=2.0)
    finally:
        t.join(2)
        server.close()


# ------------------------------------------------------------------ against the mock, every flavour


def test_connect_status_and_joints(linked, firmware):
    q0 = (0.1, -1.2, 1.0, -0.5, 0.3, 0.2)
    mock, lk = linked(joints=q0)
    st_ = lk.status()
    assert st_.robot_mode == 7 and st_.robot_mode_name == "RUNNING"
    assert st_.safety_mode == 1 and st_.safety_mode_name == "NORMAL"
    assert not st_.program_running and not st_.protective_stopped and not st_.emergency_stopped
    assert st_.power_on and st_.ready and st_.data_age < 0.5
    assert st_.firmware == {"3.4": "CB3 3.2-3.4"}.get(firmware, "CB3 3.5+ or e-Series")
    assert lk.joints().tolist() == list(q0)
    assert lk.check_ready().joints.tolist() == list(q0)
    assert lk.tcp_pose().shape == (6,)
    assert st_.as_dict()["robot_mode_name"] == "RUNNING"


def test_movej_lands_exactly(linked):
    mock, lk = linked()
    target = [0.3, -1.3, 0.4, -1.7, 0.2, 0.1]
    seen = []
    t0 = time.monotonic()
    end = lk.movej(target, acc=3.0, vel=2.0, on_progress=lambda f, q: seen.append(f))
    elapsed = time.monotonic() - t0
    assert end.tolist() == target
    assert list(mock.joints) == target
    assert programs(mock, "movej") == [movej_program(target, 3.0, 2.0)]
    span = max(abs(a - b) for a, b in zip(target, HOME))
    assert elapsed >= trapezoid_duration(span, 2.0, 3.0) - 0.1
    assert seen and seen[-1] == 1.0 and all(0 <= f <= 1 for f in seen)
    assert not programs(mock, "stopj")


def test_plain_urx_thinks_47_byte_robots_are_stopped_but_the_link_moves(make_mock, make_urx, firmware):
    import urx.urrobot

    mock = make_mock(firmware=firmware)
    plain = make_urx(mock)
    with Link.connect(mock.host) as lk:
        if firmware == "3.4":
            assert plain.is_running()
        else:
            assert not plain.is_running()
            with pytest.raises(urx.urrobot.RobotException, match="Robot stopped"):
                plain.movej([0.0, -1.55, 0.0, -1.57, 0.0, 0.0], acc=1.0, vel=1.0)
            assert mock.wait_for(lambda: not mock.program_running, 3.0)
            assert mock.wait_for(lambda: not lk.status().program_running, 1.0)
        target = [0.05, -1.5, 0.05, -1.5, 0.05, 0.05]
        assert lk.movej(target, 2.0, 1.0).tolist() == target


def test_not_ready_before_motion_sends_nothing(linked):
    mock, lk = linked(power="idle")
    with pytest.raises(RobotNotReady) as info:
        lk.movej([0.1, -1.5, 0, -1.5, 0, 0], 1.0, 1.0)
    assert info.value.state == "IDLE" and info.value.exit_code == 4
    assert "robot mode is IDLE, not RUNNING" in str(info.value)
    assert programs(mock, "movej") == []


def test_emergency_stop_before_motion(linked):
    mock, lk = linked()
    mock.emergency_stop()
    assert mock.wait_for(lambda: lk.status().emergency_stopped, 2.0)
    with pytest.raises(RobotNotReady, match="emergency-stopped") as info:
        lk.check_ready()
    assert info.value.state == "EMERGENCY_STOP"


def test_protective_stop_mid_move_raises_and_sends_stopj(linked):
    mock, lk = linked()
    mock.protective_stop(after_motion_start=0.3)
    with pytest.raises(RobotNotReady) as info:
        lk.movej([1.0, -1.0, 0.5, -1.0, 0.5, 0.5], acc=1.0, vel=0.5)
    assert info.value.state == "PROTECTIVE_STOP"
    assert str(info.value).startswith("The robot stopped during the move: it is in a protective stop")
    assert mock.wait_for(lambda: programs(mock, "stopj"), 2.0)
    names = [p.split("(")[0] for p in map(unwrap, mock.programs_on())]
    assert names.index("stopj") > names.index("movej")
    with pytest.raises(RobotNotReady, match="protective stop"):
        lk.check_ready()


def test_stale_stream_mid_move_raises_connection_failure_and_sends_stopj(linked):
    mock, lk = linked()
    frozen = []

    def freeze(fraction, q):
        if fraction > 0.05 and not frozen:
            frozen.append(fraction)
            mock.freeze_stream()  # the controller keeps repeating one message

    t0 = time.monotonic()
    with pytest.raises(ConnectionFailure, match="data is stale") as info:
        lk.movej([1.0, -1.0, 0.5, -1.0, 0.5, 0.5], acc=1.0, vel=0.5, on_progress=freeze)
    assert frozen and time.monotonic() - t0 < 5.0
    assert info.value.exit_code == 1
    assert mock.wait_for(lambda: programs(mock, "stopj"), 2.0)


@pytest.mark.parametrize("keys", [True, False], ids=["key-messages", "no-key-messages"])
def test_stopj_after_our_motion_when_the_state_is_too_old_to_tell(linked, monkeypatch, keys):
    """Our move has ended; then the state goes stale while its last message still says "running" (CI of
    stop 19: a starved stream on 3.4 failed the settle check after the move and sent no stopj).  The last
    thing the link knows of is its own motion, so the failure path must stop; a *fresh* "running" with
    nothing of ours behind it is somebody else's program and gets none."""
    import dataclasses

    mock, lk = linked()
    lk.movej([0.05, -1.5, 0.0, -1.5, 0.0, 0.0], acc=3.0, vel=1.0)
    if not keys:
        monkeypatch.setattr(lk, "_primary", None)
    real_status = lk.status
    age = {"value": 0.0}
    monkeypatch.setattr(lk, "status", lambda: dataclasses.replace(real_status(), program_running=True,
                                                                    data_age=age["value"]))
    if keys:
        # KEY messages name no other program: after our own motion the "running" is taken as ours, and stopped
        assert lk.stopj() is True
        assert mock.wait_for(lambda: programs(mock, "stopj"), 2.0)
        lk._own["stop_sent"] = False
        monkeypatch.setattr(lk._primary, "running_name", "operator_program")
        assert lk.stopj() is False                   # another program named running: left alone
        monkeypatch.setattr(lk._primary, "running_name", None)
        return
    assert lk.stopj() is False                       # fresh and running, no KEY messages: cannot tell, left alone
    assert not programs(mock, "stopj")
    age["value"] = lk.stale_after + 0.1
    assert lk.stopj() is True                        # stale: cannot tell, our motion came last
    assert mock.wait_for(lambda: programs(mock, "stopj"), 2.0)


def test_stopj_during_our_motion_when_its_started_message_is_late(linked, monkeypatch):
    """Our movej runs, but its KEY STARTED has not arrived after START_WINDOW (a starved primary stream: CI
    rehearsal of issue 14, starved_stream on 3.4, stale during the move to p1 and no stopj).  With no other
    program named running, the running program the fresh state shows is ours: the failure path must stop it.
    Another program named running by KEY keeps its protection."""
    import dataclasses

    from ur3dq.link import core

    mock, lk = linked()
    lk.movej([0.05, -1.5, 0.0, -1.5, 0.0, 0.0], acc=3.0, vel=1.0)      # KEY messages seen, the link has moved
    pm = lk._primary
    assert pm is not None and pm.keys_seen
    lk._own = {"name": "ur3dq_late_7", "sent_at": time.monotonic() - 2 * core.START_WINDOW,
               "before_send": 0.0, "seen_running": False, "ended": False}
    real_status = lk.status
    monkeypatch.setattr(lk, "status", lambda: dataclasses.replace(real_status(), program_running=True, data_age=0.0))
    monkeypatch.setattr(pm, "running_name", "operator_program")
    assert lk.our_program_running() is False and lk.stopj() is False   # somebody else's, named: left alone
    assert not programs(mock, "stopj")
    monkeypatch.setattr(pm, "running_name", None)
    assert lk.our_program_running() is True
    assert lk.stopj() is True
    assert mock.wait_for(lambda: programs(mock, "stopj"), 2.0)


def test_silent_stream_is_stale(linked):
    mock, lk = linked()
    mock.freeze_stream(silent=True)
    time.sleep(0.7)  # let the data age past stale_after (0.5 s)
    with pytest.raises(ConnectionFailure, match="stale"):
        lk.check_ready()
    with pytest.raises(ConnectionFailure, match="stale"):
        lk.joints()
    assert lk.status().data_age > 0.5  # status still reports what it last had


def test_lost_connection_mid_move_sends_stopj_on_a_new_connection(linked):
    mock, lk = linked()
    dropped = []

    def drop(fraction, q):
        if fraction > 0.05 and not dropped:
            dropped.append(fraction)
            mock.drop_connections()

    with pytest.raises(ConnectionFailure, match="Lost the connection|stale"):
        lk.movej([1.0, -1.0, 0.5, -1.0, 0.5, 0.5], acc=1.0, vel=0.5, on_progress=drop)
    assert mock.wait_for(lambda: programs(mock, "stopj"), 3.0)


def test_keyboard_interrupt_sends_stopj_then_reraises(linked):
    mock, lk = linked()

    def interrupt(fraction, q):
        if fraction > 0.05:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        lk.movej([1.0, -1.0, 0.5, -1.0, 0.5, 0.5], acc=1.0, vel=0.5, on_progress=interrupt)
    assert mock.wait_for(lambda: programs(mock, "stopj"), 2.0)
    assert lk.wait_still(timeout=5.0).tolist() != [1.0, -1.0, 0.5, -1.0, 0.5, 0.5]


def test_move_timeout_stops_the_arm(linked):
    mock, lk = linked()
    with pytest.raises(ConnectionFailure, match="did not finish within 0.3 s"):
        lk.movej([1.0, -1.0, 0.5, -1.0, 0.5, 0.5], acc=1.0, vel=0.5, timeout=0.3)
    assert mock.wait_for(lambda: programs(mock, "stopj"), 2.0)


@pytest.mark.parametrize(
    "q, acc, vel, match",
    [
        ([0, 0, 0, 0, 0, 7.0], 1, 1, "joint 6 target 7.0 rad is outside the UR3 range"),
        ([0, 0, 0, 0, 0], 1, 1, "6 finite numbers"),
        ([0, 0, 0, 0, 0, float("nan")], 1, 1, "6 finite numbers"),
        (HOME, 1, 10.0, "speed 10.0 rad/s is not in"),
        (HOME, 100.0, 1, "acceleration 100.0 rad/s² is not in"),
        (HOME, 1, 0.0, "speed 0.0 rad/s is not in"),
    ],
)
def test_movej_refuses_bad_arguments_before_sending(make_mock, q, acc, vel, match):
    mock = make_mock()
    with Link.connect(mock.host) as lk:
        with pytest.raises(UsageError, match=match):
            lk.movej(q, acc, vel)
    assert programs(mock, "movej") == []


def test_wait_still_and_set_tcp_and_send_program(make_mock):
    mock = make_mock()
    with Link.connect(mock.host) as lk:
        assert lk.wait_still(2.0).tolist() == list(HOME)
        lk.set_tcp([0, 0, 0.1, 0, 0, 0])
        assert lk.status().tcp_offset.tolist() == [0, 0, 0.1, 0, 0, 0]
        prog = "def path():\n  movej([0.1,-1.5,0.0,-1.5,0.0,0.0], a=2.0, v=1.0)\nend"
        lk.send_program(prog)
        assert mock.wait_for(lambda: any(unwrap(p).startswith("def path():") for p in mock.programs_on()), 2.0)
        assert mock.wait_for(lambda: not mock.program_running and mock.joints[0] == 0.1, 5.0)
        with pytest.raises(UsageError):
            lk.send_program("textmsg(\"é\")")


def test_dashboard_and_forbidden_commands(make_mock):
    mock = make_mock()
    with Link.connect(mock.host) as lk:
        assert lk.dashboard("robotmode") == "Robotmode: RUNNING"
        assert lk.dashboard("safetymode") == "Safetymode: NORMAL"
        for bad in ("unlock protective stop", "Close  Safety Popup", "restart safety"):
            with pytest.raises(UsageError, match="never sends"):
                lk.dashboard(bad)
    # connecting asked for the model (PolyscopeVersion, get robot model); nothing forbidden was sent
    assert mock.received_dashboard[-2:] == ["robotmode", "safetymode"]
    assert set(mock.received_dashboard[:-2]) <= {"PolyscopeVersion", "get robot model"}


def test_close_stops_the_reader_thread(make_mock):
    mock = make_mock()
    lk = Link.connect(mock.host)
    assert len(secmon_threads(mock.host)) == 1 and lk.alive
    lk.close()
    lk.close()  # idempotent
    assert secmon_threads(mock.host) == [] and not lk.alive
    with pytest.raises(ConnectionFailure, match="closed"):
        lk.check_ready()


def test_close_after_a_stopj_ends_its_connection_politely(linked):
    """After a stopj, :meth:`Link.close` half-closes the connection that carried it and waits for the
    controller to close, so the connection ends by EOF.  Closing at once with unread state in the socket
    (here a starved stream keeps 2 bytes arriving every ms) resets it instead, and a controller that drops
    a reset connection before reading it would lose the stopj (CI of stop 20: starved_stream on 3.4)."""
    mock, lk = linked()
    lk.movej([0.1, -1.5, 0.1, -1.5, 0.1, 0.1], acc=3.0, vel=1.0)
    assert lk.stopj()                               # after our own motion, nothing running: it goes out
    mock.fragment_writes(2)
    mock.slow_writes(0.001)
    lk.close()
    assert mock.wait_for(lambda: programs(mock, "stopj"), 2.0)

    def script_connections_ended():
        return [e[2]["how"] for e in list(mock.events) if e[1] == "disconnect" and e[2]["port"] == 30002]

    assert mock.wait_for(lambda: len(script_connections_ended()) >= 1, 2.0)
    assert script_connections_ended() == ["eof"]


def test_simulated_picks_a_random_loopback_address():
    with simulated(joints=(0.2, -1.5, 0.1, -1.6, 0.0, 0.0), firmware="5.x") as (mock, host):
        parts = [int(x) for x in host.split(".")]
        assert parts[0] == 127 and all(x >= 2 for x in parts[1:])
        with Link.connect(host) as lk:
            assert lk.joints().tolist() == [0.2, -1.5, 0.1, -1.6, 0.0, 0.0]
            assert lk.status().firmware == "CB3 3.5+ or e-Series"
    with pytest.raises(ConnectionFailure, match="refused"):
        Link.connect(host, timeout=1.0)


def test_move_stopped_by_someone_else_is_reported_as_stopped_short(linked):
    mock, lk = linked()
    target = [1.0, -1.0, 0.5, -1.0, 0.5, 0.5]
    stopped = []

    def other_client_stops(fraction, q):
        if fraction > 0.1 and not stopped:
            stopped.append(fraction)
            channels.send_once(mock.host, b"stopj(3.0)\n")  # e.g. another program on the controller

    with pytest.raises(RobotNotReady, match="short of its target") as info:
        lk.movej(target, acc=1.0, vel=0.5, on_progress=other_client_stops)
    assert info.value.state == "STOPPED_SHORT"
    assert max(abs(a - b) for a, b in zip(mock.joints, target)) > 0.1


def test_program_that_never_starts_is_a_controller_failure(make_mock, monkeypatch):
    mock = make_mock()
    monkeypatch.setattr(core, "START_WINDOW", 0.5)
    with Link.connect(mock.host) as lk:
        monkeypatch.setattr(lk._mon, "send_now", lambda data: None)  # the program is lost on the way
        t0 = time.monotonic()
        with pytest.raises(ConnectionFailure, match="did not run the movej"):
            lk.movej([0.5, -1.5, 0, -1.5, 0, 0], 1.0, 1.0)
        assert time.monotonic() - t0 < 2.0
    assert programs(mock, "movej") == []


def test_speed_slider_stretches_the_timeout(make_mock):
    mock = make_mock()
    mock.set_speed_slider(0.2)
    target = [0.3, -1.5707963267948966, 0.0, -1.5707963267948966, 0.0, 0.0]
    t = trapezoid_duration(0.3, 1.0, 2.0)  # 0.77 s at 100 %
    with Link.connect(mock.host) as lk:
        assert lk.status().speed_fraction == 0.2
        t0 = time.monotonic()
        # the unscaled default timeout (1.5 T + 2 s = 3.2 s) would be shorter than the move (T / 0.2)
        assert lk.movej(target, acc=2.0, vel=1.0).tolist() == target
        assert time.monotonic() - t0 >= t / 0.2 - 0.2


def test_a_rejection_is_read_against_the_state_messages_that_follow_it(linked):
    """A movej that meets a protective stop as it is sent is rejected on 30001 before the 10 Hz state shows the
    stop (CI rehearsal: exit 1 "rejected" instead of exit 4 "protective stop"): the link looks at the next state
    messages for the cause, and finds none when there is none."""
    mock, lk = linked()
    t0 = time.monotonic()
    assert lk._stop_behind_rejection() is None                       # nothing behind: the rejection stands
    assert time.monotonic() - t0 < 1.0
    mock.protective_stop()
    state, text = lk._stop_behind_rejection(window=1.0)
    assert state == "PROTECTIVE_STOP" and "protective stop" in text
