"""Record durability (issue 6, item 3).

* ``record --count N`` (a subprocess against the mock) killed with SIGKILL
  at random moments: the file reads back valid, holds every pose the
  command reported as written with the joints the arm had, the lines that
  were there before are unchanged byte for byte, and the file still takes
  new poses.  Counts scale with ``UR3DQ_TRIALS``; ``UR3DQ_SEED`` replays.
* A kill between creating a new file and writing it (simulated exactly:
  the child kills itself inside its first ``os.write``) leaves no file
  that blocks the next ``record``.
* A full disk (a 64 KiB tmpfs when this process may mount one; always also
  ``os.write`` failing with ENOSPC in-process) and a read-only file are
  exit code 1 with a clear sentence, and nothing already written is lost.
"""

from __future__ import annotations

import errno
import os
import random
import stat
import subprocess
import sys
import textwrap

import pytest
from e2e_helpers import CONFIGS, cli, write_taught_file
from reliability_scenarios import CliProcess, sigkill_record_trial, trials
from loopback import next_address

from ur3dq import posefile
from ur3dq.mock import MockController

SEED = int(os.environ.get("UR3DQ_SEED", random.SystemRandom().randrange(10**6)))


def test_sigkill_at_random_moments_loses_nothing(tmp_path):
    rng = random.Random(f"{SEED}-kill")
    outcomes = [sigkill_record_trial(tmp_path, rng) for _ in range(trials(8))]
    bad = [o for o in outcomes if not o.ok]
    assert not bad, f"seed {SEED}: " + " | ".join(f"kill at {o.kill_after:.2f} s: {'; '.join(o.problems)}"
                                                   for o in bad)
    assert sum(o.lost for o in outcomes) == 0
    assert all(o.in_file >= o.reported for o in outcomes)
    assert any(o.killed for o in outcomes)          # at least one trial really was killed mid-way


def test_sigkill_after_the_last_pose_keeps_all_of_them(tmp_path):
    """Killed late (after every pose was written): all N poses are there, in order, with their joints."""
    # "late": never before the command could have recorded all three (it ends by itself after ~2 s;
    # a kill drawn below that, as 0.2..30 s allowed, made this test fail by chance)
    out = sigkill_record_trial(tmp_path, random.Random(f"{SEED}-late"), count=3, existing=True, min_kill=10,
                               max_kill=30)
    assert out.ok, out.problems
    assert out.reported == out.in_file == 3


_KILL_IN_FIRST_WRITE = textwrap.dedent("""
    import os, signal, sys
    from ur3dq import posefile
    from ur3dq.kinematics import forward_kinematics
    q = [0.3, -1.2, 1.1, -1.4, -1.3, 0.4]
    def die(fd, data):
        os.kill(os.getpid(), signal.SIGKILL)
    os.write = die
    posefile.append(sys.argv[1], forward_kinematics(q), joints=q)
""")


def test_kill_while_creating_a_new_file_leaves_nothing_that_blocks_record(tmp_path):
    path = tmp_path / "new.ur3dq"
    child = subprocess.run([sys.executable, "-c", _KILL_IN_FIRST_WRITE, str(path)], timeout=60,
                           capture_output=True)
    assert child.returncode == -9
    assert not path.exists()                        # not an empty file that every read refuses
    with MockController(host=next_address(), joints=CONFIGS[0]) as mock:
        r = cli("--host", mock.host, "record", path, "--count", "1")
    assert r.code == 0, r.err
    assert posefile.read(path).names() == ["p1"]


def test_kill_while_appending_to_an_existing_file_changes_nothing(tmp_path):
    path = write_taught_file(tmp_path / "old.ur3dq", CONFIGS[:2])
    before = path.read_bytes()
    child = subprocess.run([sys.executable, "-c", _KILL_IN_FIRST_WRITE, str(path)], timeout=60,
                           capture_output=True)
    assert child.returncode == -9
    assert path.read_bytes() == before
    assert posefile.read(path).names() == ["p1", "p2"]


# --------------------------------------------------------------------------
# full disk, read-only file


def _padded_file(path, page=4096):
    """A valid pose file padded with a comment to just under one page (the next line needs a new page)."""
    write_taught_file(path, CONFIGS[:2])
    lines = path.read_text().split("\n")
    size = len(path.read_bytes())
    lines.insert(2, "# " + "x" * (page - size - 3 - 10))
    path.write_text("\n".join(lines))
    assert posefile.read(path).names() == ["p1", "p2"]
    return path


@pytest.fixture
def tmpfs(tmp_path):
    """A 64 KiB tmpfs mounted at tmp_path/fs (skipped when this process may not mount)."""
    mnt = tmp_path / "fs"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k,mode=0755", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()}); the in-process ENOSPC test covers it")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _fill(folder):
    """Fill the file system holding ``folder`` to the last byte."""
    fd = os.open(folder / "filler", os.O_WRONLY | os.O_CREAT, 0o644)
    try:
        for size in (65536, 4096, 1):
            while True:
                try:
                    os.write(fd, b"\0" * size)
                except OSError as exc:
                    assert exc.errno == errno.ENOSPC
                    break
    finally:
        os.close(fd)


def _record(host, path, count=2):
    proc = CliProcess("--host", host, "record", path, "--count", count, "--wait", "5")
    code = proc.wait()
    return code, proc.err


def test_full_disk_is_exit_1_and_the_file_is_unchanged(tmpfs):
    path = _padded_file(tmpfs / "full.ur3dq")
    before = path.read_bytes()
    _fill(tmpfs)
    with MockController(host=next_address(), joints=CONFIGS[2]) as mock:
        code, err = _record(mock.host, path)
    assert code == 1, err
    assert f"Cannot write {path}: the disk is full; the file is unchanged." in err
    assert "Traceback" not in err
    assert path.read_bytes() == before
    assert posefile.read(path).names() == ["p1", "p2"]


def test_full_disk_on_a_new_file_leaves_no_file(tmpfs):
    _fill(tmpfs)
    path = tmpfs / "new.ur3dq"
    with MockController(host=next_address(), joints=CONFIGS[2]) as mock:
        code, err = _record(mock.host, path)
    assert code == 1, err
    assert "the disk is full" in err and "Traceback" not in err
    assert not path.exists()
    assert not [p for p in os.listdir(tmpfs) if p.endswith(".tmp")]      # no temporary file left either


def test_read_only_file_is_exit_1_and_loses_nothing(tmp_path):
    if os.geteuid() == 0:
        # root writes through file permissions: make the file system read-only instead
        mnt = tmp_path / "ro"
        mnt.mkdir()
        if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True).returncode:
            pytest.skip("root without mount permission: cannot make a file read-only for root")
        try:
            path = write_taught_file(mnt / "ro.ur3dq", CONFIGS[:2])
            assert subprocess.run(["mount", "-o", "remount,ro", str(mnt)], capture_output=True).returncode == 0
            _check_read_only(path, "Read-only file system")
        finally:
            subprocess.run(["umount", "-l", str(mnt)], capture_output=True)
    else:
        path = write_taught_file(tmp_path / "ro.ur3dq", CONFIGS[:2])
        path.chmod(stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH)
        _check_read_only(path, "Permission denied")


def _check_read_only(path, reason):
    before = path.read_bytes()
    with MockController(host=next_address(), joints=CONFIGS[2]) as mock:
        code, err = _record(mock.host, path)
    assert code == 1, err
    assert f"Cannot write {path}: {reason}; nothing was written." in err
    assert "Traceback" not in err
    assert path.read_bytes() == before


def test_disk_full_in_process_after_two_poses_keeps_them(tmp_path, monkeypatch):
    """Without a tmpfs: the third pose hits ENOSPC (a partial line reaches the disk first)."""
    path = tmp_path / "f.ur3dq"
    real_write = os.write
    calls = {"n": 0}

    def disk_full(fd, data):
        if stat.S_ISREG(os.fstat(fd).st_mode):
            calls["n"] += 1
            real_write(fd, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(fd, data)

    with MockController(host=next_address(), joints=CONFIGS[0]) as mock:
        assert cli("--host", mock.host, "record", path, "--count", "1").code == 0
        mock.set_joints(CONFIGS[1])
        assert cli("--host", mock.host, "record", path, "--count", "1").code == 0
        before = path.read_bytes()
        mock.set_joints(CONFIGS[2])
        monkeypatch.setattr(os, "write", disk_full)
        r = cli("--host", mock.host, "record", path, "--count", "1")
        monkeypatch.undo()
    assert calls["n"] >= 1
    assert r.code == 1 and "the disk is full; the file is unchanged" in r.err, r.err
    assert path.read_bytes() == before
    assert [tuple(p.joints) for p in posefile.read(path).poses] == [tuple(CONFIGS[0]), tuple(CONFIGS[1])]
