"""``ur3dq sim``: the mock in the foreground (subprocess), options, faults, Ctrl-C."""

from __future__ import annotations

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
