"""``ur3dq sim``: the mock in the foreground (subprocess), options, faults, Ctrl-C."""

from __future__ import annotations

import math
import re
import signal
import socket
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from conftest import recv_until
from loopback import next_address
from ur3dq.cli import COMMANDS, cli
from ur3dq.cli import sim as simcmd
from ur3dq.errors import UsageError


def start_sim(*args):
    host = next_address()
    proc = subprocess.Popen([sys.executable, "-m", "ur3dq", "sim", "--listen", host, *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return host, proc


def wait_listening(host, port=29999, timeout=10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            return socket.create_connection((host, port), timeout=1)
        except OSError:
            time.sleep(0.05)
    raise AssertionError(f"ur3dq sim did not listen on {host}:{port}")


def test_sim_serves_prints_and_stops_on_ctrl_c():
    host, proc = start_sim("--joints", "0,-1.5,0.5,-1.5,0.5,0", "--firmware", "3.4")
    try:
        d = wait_listening(host)
        with d:
            assert recv_until(d, lambda b: b"\n" in b) == b"Connected: Universal Robots Dashboard Server\n"
            d.sendall(b"robotmode\n")
            assert recv_until(d, lambda b: b"\n" in b) == b"Robotmode: RUNNING\n"
        import urx

        robot = urx.URRobot(host)
        try:
            assert robot.getj() == [0.0, -1.5, 0.5, -1.5, 0.5, 0.0]
            robot.movej([0.1, -1.5, 0.5, -1.5, 0.5, 0.0], acc=2.0, vel=1.0)
            assert robot.getj() == [0.1, -1.5, 0.5, -1.5, 0.5, 0.0]
        finally:
            robot.close()
        time.sleep(0.3)   # let the printer drain (it prints every 0.1 s)
        t = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=5)
        assert time.monotonic() - t < 3
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert f"on {host}" in out and "firmware 3.4" in out
    assert "connect" in out and "port 30002" in out
    assert "movej([0.1,-1.5,0.5,-1.5,0.5,0.0], a=2.0, v=1.0, r=0)" in out
    assert "'robotmode' → 'Robotmode: RUNNING'" in out
    assert "Mock controller stopped." in out
    assert "Warning" not in err and "Traceback" not in err


def test_sim_duration_and_fault_options():
    host, proc = start_sim("--duration", "2.5", "--fault", "idle", "--firmware", "5.x", "--robot", "UR5e")
    try:
        d = wait_listening(host)
        with d:
            recv_until(d, lambda b: b"\n" in b)
            d.sendall(b"robotmode\nget robot model\nversion\n")
            replies = recv_until(d, lambda b: b.count(b"\n") >= 3)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert replies == b"Robotmode: IDLE\nUR5\n5.11.1.100000\n"
    assert proc.returncode == 0, err
    assert "Mock UR5e controller" in out and "IDLE" in out


def test_busy_address_is_exit_1_with_one_sentence():
    host = next_address()
    blocker = socket.socket()
    blocker.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    blocker.bind((host, 30002))
    blocker.listen(1)
    try:
        proc = subprocess.run([sys.executable, "-m", "ur3dq", "sim", "--listen", host, "--duration", "1"],
                              capture_output=True, text=True, timeout=20)
    finally:
        blocker.close()
    assert proc.returncode == 1
    assert proc.stderr.startswith(f"Error: cannot listen on {host}")
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("args,fragment", [
    (["--joints", "1,2,3"], "six numbers"),
    (["--joints", "a,b,c,d,e,f"], "six numbers"),
    (["--fault", "explode"], "unknown fault"),
    (["--fault", "slow@2"], "takes no @SECONDS"),
    (["--fault", "estop@soon"], "not a number"),
    (["--robot", "UR4"], "unknown robot model"),
])
def test_bad_options_are_usage_errors(args, fragment):
    proc = subprocess.run([sys.executable, "-m", "ur3dq", "sim", "--listen", next_address(), "--duration", "0",
                           *args], capture_output=True, text=True, timeout=20)
    assert proc.returncode == 2, proc.stderr
    assert fragment in proc.stderr


def test_bad_firmware_choice_is_exit_2():
    result = CliRunner().invoke(cli, ["sim", "--firmware", "4.0"])
    assert result.exit_code == 2


def test_short_help_matches_the_command_table():
    assert simcmd.sim.short_help == COMMANDS["sim"][1]


def test_remote_warning_only_for_non_loopback():
    assert simcmd.remote_warning("127.0.0.1") is None
    assert simcmd.remote_warning("127.44.5.6") is None
    w = simcmd.remote_warning("0.0.0.0")
    assert w.startswith("Warning: listening on 0.0.0.0") and "simulator, not a server" in w


def test_parse_fault_and_joints():
    assert simcmd.parse_fault("Protective-Stop@1.5") == ("protective-stop", 1.5)
    assert simcmd.parse_fault("drop") == ("drop", None)
    with pytest.raises(UsageError):
        simcmd.parse_fault("freeze@-1")
    assert simcmd.parse_joints("0 -1.5707963267948966 0 -1.5707963267948966 0 0")[1] == -1.5707963267948966


def test_faults_are_applied_to_the_mock(make_mock):
    mock = make_mock()
    simcmd.apply_faults(mock, [simcmd.parse_fault("fragment"), simcmd.parse_fault("protective-stop")])
    assert mock._server.fragment == 16
    assert mock.is_protective_stopped


# --------------------------------------------------------------------------
# the firmware follows the model; --move-to; degrees in --joints; --host is not --listen


@pytest.mark.parametrize("args, firmware", [
    (["--robot", "UR5e"], "5.x"), (["--robot", "UR16e"], "5.x"), (["--robot", "UR10"], "3.4"), ([], "3.4"),
    (["--robot", "UR5e", "--firmware", "5.4"], "5.4"), (["--robot", "UR3e", "--firmware", "3.15"], "3.15"),
])
def test_firmware_default_follows_the_model_and_an_explicit_one_wins(args, firmware):
    from e2e_helpers import cli as run_cli

    r = run_cli("sim", "--listen", next_address(), "--duration", "0", *args)
    assert r.code == 0, r.err
    assert f"firmware {firmware}," in r.out


def test_the_in_process_simulator_of_an_e_series_model_runs_5x(monkeypatch):
    from e2e_helpers import cli as run_cli

    monkeypatch.delenv("UR3DQ_HOST", raising=False)
    r = run_cli("--robot", "UR10e", "--sim", "status", "--json")
    assert r.code == 0, r.err
    assert r.json()["controller_version"].startswith("URSoftware 5.")
    r = run_cli("--robot", "UR10", "--sim", "status", "--json")
    assert r.code == 0, r.err
    assert r.json()["controller_version"].startswith("URSoftware 3.4")


def test_parse_move():
    assert simcmd.parse_move("0.5,-1.2,0.3,-1.5,0,0@2") == ((0.5, -1.2, 0.3, -1.5, 0.0, 0.0), 2.0)
    for bad, fragment in [("0,0,0,0,0,0", "J1,..,J6@SECONDS"), ("0,0,0,0,0,0@soon", "not a number"),
                          ("0,0,0,0,0,0@-1", ">= 0"), ("0,0,0@1", "six numbers"),
                          ("0,-90,0,-90,0,0@1", "did you mean degrees? give radians, e.g. -90° is -1.5708")]:
        with pytest.raises(UsageError, match=re.escape(fragment)):
            simcmd.parse_move(bad)


@pytest.mark.parametrize("args, fragment", [
    (["--joints", "0,-90,0,-90,0,0"], "--joints is -90 rad, more than 2π (6.283) rad: did you mean degrees? give radians"),
    (["--move-to", "0,-1,0,-1,0,0"], "J1,..,J6@SECONDS"),
    (["--host", "127.0.0.9"], "give the address to listen on with --listen ADDRESS, not --host"),
])
def test_sim_refusals_are_one_sentence(args, fragment):
    from e2e_helpers import cli as run_cli

    r = run_cli("sim", "--listen", next_address(), "--duration", "0", *args)
    assert r.code == 2
    assert fragment in r.err and r.err.count("\n") == 1 and "Mock" not in r.out


def test_move_to_moves_the_arm_so_record_sees_motion_then_rest(tmp_path):
    from e2e_helpers import cli as run_cli

    from ur3dq import posefile

    target = (0.4, -1.3, 0.5, -1.6, 0.2, 0.1)
    host, proc = start_sim("--duration", "30", "--move-to", ",".join(map(str, target)) + "@1.5")
    try:
        wait_listening(host).close()
        path = tmp_path / "moved.ur3dq"
        r = run_cli("--host", host, "record", path, "--count", "2", "--wait", "20")
        assert r.code == 0, r.err
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    poses = posefile.read(path).poses
    assert len(poses) == 2
    assert poses[0].joints == pytest.approx([0, -math.pi / 2, 0, -math.pi / 2, 0, 0], abs=1e-6)
    assert poses[1].joints == pytest.approx(target, abs=1e-6)
    assert "move to    0.4000, -1.3000, 0.5000, -1.6000, 0.2000, 0.1000 rad (--move-to …@1.5)" in out


def test_mock_move_to_reports_joint_speeds_while_it_moves(make_mock):
    mock = make_mock()
    target = (0.6, -1.2, 0.3, -1.4, 0.0, 0.0)
    mock.move_to(target)
    moving = mock.wait_for(lambda: max(abs(v) for v in mock.sample().qd_actual) > 0.05 or None, timeout=5)
    assert moving
    mock.wait_for(lambda: mock.joints == pytest.approx(target, abs=1e-9) or None, timeout=10)
    assert max(abs(v) for v in mock.sample().qd_actual) == 0
    with pytest.raises(ValueError):
        mock.move_to((0, 0, 0))


def test_sim_serves_the_calibration_of_a_file():
    from pathlib import Path

    from ur3dq.calibration_file import read_calibration
    from ur3dq.link import Link

    example = Path(__file__).resolve().parent.parent / "poses" / "example_calibration.json"
    expected = read_calibration(example)
    host, proc = start_sim("--calibration", example, "--duration", "20")
    try:
        wait_listening(host).close()
        with Link.connect(host, timeout=3.0) as link:
            cal = link.calibration()
        assert (cal.theta, cal.a, cal.d, cal.alpha, cal.checksums) == (
            expected.theta, expected.a, expected.d, expected.alpha, expected.checksums)
        assert not cal.is_nominal and cal.status == 2
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=5)


def test_sim_refuses_a_calibration_of_another_model_than_robot(tmp_path):
    from pathlib import Path

    example = Path(__file__).resolve().parent.parent / "poses" / "example_calibration.json"
    from e2e_helpers import cli as run_main

    r = run_main("--robot", "UR5", "sim", "--listen", next_address(), "--duration", "0", "--calibration", example)
    assert r.code == 2 and "calibration of a UR3, not of the UR5 (--robot)" in r.err, r.err
