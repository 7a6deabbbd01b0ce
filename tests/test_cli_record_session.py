"""``ur3dq record`` as a session: q at the name prompt, one message on Ctrl-C, stale data survived,
the live view erased on a real terminal (pyte), ``--json`` in the file's sign (issue 11 item 6)."""

from __future__ import annotations

import os
import signal
import subprocess

import numpy as np
import pytest

from e2e_helpers import CONFIGS, cli
from reliability_scenarios import CliProcess, poll_until
from ur3dq import posefile
from ur3dq.kinematics import forward_kinematics

pytestmark = pytest.mark.timeout(90)


def test_record_json_uses_the_files_sign(make_mock, tmp_path):
    q = CONFIGS[1]
    assert forward_kinematics(q).coefficients[0] < 0         # FK gives rw < 0 here; the file writes rw ≥ 0
    mock = make_mock(joints=q)
    path = tmp_path / "sign.ur3dq"
    result = cli("--host", mock.host, "record", path, "--count", "1", "--json")
    assert result.code == 0, result.err
    shown = result.json()["poses"][0]["dual_quaternion"]
    written = posefile.read(path).poses[0].coefficients
    assert shown[0] >= 0
    assert np.array_equal(np.asarray(shown), np.asarray(written))


def test_q_at_the_name_prompt_ends_the_session(make_mock, tmp_path):
    mock = make_mock(joints=CONFIGS[0])
    path = tmp_path / "q.ur3dq"
    proc = CliProcess("--host", mock.host, "record", path, stdin=subprocess.PIPE)
    try:
        proc.proc.stdin.write(b"\n")                          # Enter: the name prompt
        proc.proc.stdin.flush()
        assert poll_until(lambda: "Name [p1]" in proc.err, 20, stop=lambda: not proc.running()), proc.err
        proc.proc.stdin.write(b"q\n")
        proc.proc.stdin.flush()
        assert proc.wait(20) == 0, proc.err
    finally:
        proc.kill()
    assert "Wrote 0 pose(s)" in proc.err
    assert not path.exists() or posefile.read(path).names() == []     # no pose called 'q' (nor any other)
    assert "Recorded" not in proc.err


def test_ctrl_c_in_record_prints_one_message(make_mock, tmp_path):
    mock = make_mock(joints=CONFIGS[0])
    path = tmp_path / "int.ur3dq"
    proc = CliProcess("--host", mock.host, "record", path, "--count", "3", "--wait", "60")
    try:
        assert poll_until(lambda: "Waiting for the robot to move to pose 2" in proc.err, 30,
                          stop=lambda: not proc.running()), proc.err
        proc.signal(signal.SIGINT)
        assert proc.wait(20) == 130, proc.err
    finally:
        proc.kill()
    assert proc.err.count("Interrupted") == 1, proc.err
    assert f"1 pose(s) were written to {path}" in proc.err
    assert "Traceback" not in proc.err


def test_stale_data_does_not_end_the_interactive_session(make_mock, tmp_path):
    mock = make_mock(joints=CONFIGS[0])
    path = tmp_path / "stale.ur3dq"
    proc = CliProcess("--host", mock.host, "record", path, stdin=subprocess.PIPE)
    try:
        assert poll_until(lambda: "Recording UR3 poses" in proc.err, 20, stop=lambda: not proc.running()), proc.err
        mock.freeze_stream(silent=True)
        proc.proc.stdin.write(b"\n\n")                        # Enter, default name: refused, stale
        proc.proc.stdin.flush()
        assert poll_until(lambda: "Waiting for fresh data" in proc.err, 20, stop=lambda: not proc.running()), \
            proc.err
        assert proc.running()
        mock.unfreeze_stream()
        for attempt in range(20):                             # until the link sees fresh data again
            refused = proc.err.count("Not recorded")
            proc.proc.stdin.write(b"\nafter\n")
            proc.proc.stdin.flush()
            assert poll_until(lambda: "Recorded after" in proc.err or proc.err.count("Not recorded") > refused, 20,
                              stop=lambda: not proc.running()), proc.err
            if "Recorded after" in proc.err:
                break
        assert "Recorded after" in proc.err, proc.err
        proc.proc.stdin.write(b"q\n")
        proc.proc.stdin.flush()
        assert proc.wait(20) == 0, proc.err
    finally:
        proc.kill()
    assert posefile.read(path).names() == ["after"]
    assert "Wrote 1 pose(s)" in proc.err


def test_stale_data_does_not_end_a_count_session(make_mock, tmp_path):
    mock = make_mock(joints=CONFIGS[0])
    path = tmp_path / "stale-count.ur3dq"
    proc = CliProcess("--host", mock.host, "record", path, "--count", "2", "--wait", "60")
    try:
        assert poll_until(lambda: "Waiting for the robot to move to pose 2" in proc.err, 30,
                          stop=lambda: not proc.running()), proc.err
        mock.freeze_stream(silent=True)
        assert poll_until(lambda: "Waiting for fresh data" in proc.err, 20, stop=lambda: not proc.running()), \
            proc.err
        mock.unfreeze_stream()
        mock.set_joints(CONFIGS[1])
        assert proc.wait(30) == 0, proc.err
    finally:
        proc.kill()
    assert [tuple(p.joints) for p in posefile.read(path).poses] == [CONFIGS[0], CONFIGS[1]]


def test_a_lost_connection_still_ends_the_session(make_mock, tmp_path):
    mock = make_mock(joints=CONFIGS[0])
    path = tmp_path / "lost.ur3dq"
    proc = CliProcess("--host", mock.host, "record", path, stdin=subprocess.PIPE)
    try:
        assert poll_until(lambda: "Recording UR3 poses" in proc.err, 20, stop=lambda: not proc.running()), proc.err
        mock.stop()
        assert proc.wait(30) == 1, proc.err
    finally:
        proc.kill()
    assert "connection" in proc.err.lower()


class Terminal:
    """``python -m ur3dq ARGS`` on a pseudo-terminal of COLS x ROWS, seen through pyte (a VT100 emulator).

    stdin, stdout and stderr are the terminal, as for an operator; ``type``
    sends keys, ``screen()`` is what the operator would see now.
    """

    def __init__(self, *args, cols=80, rows=30):
        import fcntl
        import pty
        import struct
        import sys
        import termios
        import threading

        from reliability_scenarios import ROOT, _default_sigint, cli_env

        self.master, self.slave = pty.openpty()
        fcntl.ioctl(self.slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
        env = cli_env()
        env.pop("COLUMNS", None)
        env.pop("LINES", None)
        env["TERM"] = "xterm-256color"

        def controlling_terminal():        # in the child: its own session, the pty its terminal (Ctrl-C works)
            _default_sigint()
            os.setsid()
            fcntl.ioctl(0, termios.TIOCSCTTY, 0)

        self.proc = subprocess.Popen([sys.executable, "-m", "ur3dq", *map(str, args)], cwd=str(ROOT), env=env,
                                     stdin=self.slave, stdout=self.slave, stderr=self.slave,
                                     preexec_fn=controlling_terminal)
        self.cols, self.rows = cols, rows
        self.output = bytearray()
        self._reader = threading.Thread(target=self._pump, daemon=True)
        self._reader.start()

    def _pump(self):
        while True:
            try:
                chunk = os.read(self.master, 65536)
            except OSError:
                return
            if not chunk:
                return
            self.output.extend(chunk)

    def type(self, keys: str):
        os.write(self.master, keys.encode())

    def echo(self) -> bool:
        """Whether the terminal echoes typed keys now."""
        import termios

        return bool(termios.tcgetattr(self.slave)[3] & termios.ECHO)

    def text(self) -> str:
        return bytes(self.output).decode("utf-8", "replace")

    def screen(self) -> list[str]:
        import pyte

        screen = pyte.Screen(self.cols, self.rows)
        pyte.ByteStream(screen).feed(bytes(self.output))
        return [line.rstrip() for line in screen.display]

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        for fd in (self.slave, self.master):
            try:
                os.close(fd)
            except OSError:
                pass


LIVE_TITLE = "Enter: record a pose, q Enter: finish"
BOX = set("┌┬┐│├┼┤└┴┘─")


def _leftovers(screen):
    """Lines of the live view (its title or its box) still on the screen."""
    return [line for line in screen if LIVE_TITLE in line or BOX & set(line)]


@pytest.mark.parametrize("cols", [80, 120])
def test_the_live_view_leaves_nothing_on_a_real_terminal(make_mock, tmp_path, cols):
    # At 80 columns the view's last line fills the width, so an echoed "q"
    # wrapped onto a line of its own and a line of the view stayed behind.
    mock = make_mock(joints=CONFIGS[0])
    path = tmp_path / "term.ur3dq"
    term = Terminal("--host", mock.host, "record", path, cols=cols)
    try:
        assert poll_until(lambda: LIVE_TITLE in term.text(), 30, stop=lambda: term.proc.poll() is not None), term.text()
        assert poll_until(lambda: not term.echo(), 5)          # keys typed at the live view are not echoed
        term.type("\r")                                         # Enter: the name prompt
        assert poll_until(lambda: "Name [p1]" in term.text(), 20), term.text()
        assert poll_until(term.echo, 5)                         # the name is echoed as it is typed
        term.type("\r")                                         # the default name
        assert poll_until(lambda: term.text().count(LIVE_TITLE) >= 2 and not term.echo(), 20), term.text()
        term.type("q\r")
        assert term.proc.wait(30) == 0, term.text()
        screen = term.screen()
        assert term.echo()                                      # the terminal is left as it was found
    finally:
        term.close()
    assert any("Recorded p1 (line 7)" in line for line in screen), screen
    assert any("Wrote 1 pose(s)" in line for line in screen), screen
    assert not _leftovers(screen), screen
    assert [p.name for p in posefile.read(path).poses] == ["p1"]


def test_ctrl_c_at_the_live_view_restores_the_echo(make_mock, tmp_path):
    mock = make_mock(joints=CONFIGS[0])
    term = Terminal("--host", mock.host, "record", tmp_path / "c.ur3dq")
    try:
        assert poll_until(lambda: LIVE_TITLE in term.text() and not term.echo(), 30,
                          stop=lambda: term.proc.poll() is not None), term.text()
        term.type("\x03")                                       # Ctrl-C: SIGINT from the terminal
        assert term.proc.wait(30) == 130, term.text()
        assert term.echo()
        screen = term.screen()
    finally:
        term.close()
    assert not _leftovers(screen), screen
