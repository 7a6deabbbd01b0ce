"""Straight (move=l) and screw (move=s) moves end to end: the ``ur3dq`` CLI, a v2 pose file, the mock.

What the issue asks these tests to show: a v2 file with ``l`` and ``s``
segments runs on CB3 3.4, 3.15 and e-Series 5.x, the measured TCP stays
within 1 mm of the planned line or helix and the final joints are the
planned ones; a vertical 5 cm ``l`` descent is straight where the same
poses with ``move=j`` are measurably not; paths that cannot be followed are
refused before motion (nothing sent) with a sentence that says why.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from e2e_helpers import cli
from ur3dq import posefile
from ur3dq.dualquat import dq_from_rotation_translation, dq_multiply, dq_translation, quat_from_rotation_vector
from ur3dq.kinematics import fk_batch, forward_kinematics
from ur3dq.paths import distance_to_path, line_poses, screw_poses

pytestmark = pytest.mark.timeout(120)

#: A working pose of the UR3: tool pointing down, well away from every singularity.
START = (0.4, -1.6, 1.7, -1.7, -1.5708, 0.3)


def _coeffs(q):
    return np.asarray(forward_kinematics(q).coefficients, dtype=float)


def _moved(c, dp=(0, 0, 0), rv=(0, 0, 0)):
    """Pose ``c`` translated by ``dp`` [m] in the base frame and turned by ``rv`` [rad] about its own TCP axes."""
    turn = dq_from_rotation_translation(quat_from_rotation_vector(np.asarray(rv, dtype=float)), np.zeros(3))
    out = dq_multiply(c, turn)
    shift = dq_from_rotation_translation(np.array([1.0, 0, 0, 0]), np.asarray(dp, dtype=float))
    return dq_multiply(shift, out)


def write_v2(path, rows):
    """rows: (name, coefficients, joints or None, attributes text)."""
    text = posefile.header_lines("UR3", version=2)
    for name, c, joints, attrs in rows:
        line = posefile.format_pose_line(name, c, joints).rstrip("\n")
        text += (line + ("  " + attrs if attrs else "")) + "\n"
    path.write_text(text)
    return path


class TcpSampler:
    """Samples the mock's joints in a thread (1 kHz) and keeps the TCP positions."""

    def __init__(self, mock):
        self.mock = mock
        self.points = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            self.points.append((time.time(), self.mock.joints))
            time.sleep(0.001)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(5)

    def positions(self, window=None):
        """TCP positions (M, 3) [m], of the samples taken within ``window`` = (t0, t1) if given."""
        rows = [q for t, q in self.points if window is None or window[0] <= t <= window[1]]
        return dq_translation(fk_batch(np.array(rows, dtype=float).reshape(-1, 6)))

    def window(self, needle):
        """(t0, t1): from the last program holding ``needle`` reaching the mock to the next program."""
        times = [(e[0], e[2].get("text", "")) for e in list(self.mock.events) if e[1] == "program"]
        for k in range(len(times) - 1, -1, -1):
            t, text = times[k]
            if needle in text:
                return t, times[k + 1][0] if k + 1 < len(times) else time.time()
        raise AssertionError(f"no program with {needle!r}")


def _run(file, mock, *extra):
    return cli("--host", mock.host, "run", file, "--yes", "--json", *extra)


def _line(a, b, n=2001):
    return dq_translation(line_poses(a, b, np.linspace(0, 1, n)))


@pytest.mark.parametrize("firmware", ["3.4", "3.15", "5.x"])
def test_line_and_screw_run_on_every_firmware(make_mock, tmp_path, firmware):
    top = _coeffs(START)
    down = _moved(top, dp=(0, 0, -0.05))
    turned = _moved(down, dp=(0.04, 0.03, 0.0), rv=(0, 0, math.radians(30)))   # bows 3.3 mm off the chord
    file = write_v2(tmp_path / "ls.ur3dq", [
        ("top", top, START, ""),
        ("down", down, None, "move=l v=0.1 a=0.5"),
        ("turned", turned, None, "move=s v=0.25 a=1.0"),
        ("back", top, START, ""),
    ])
    mock = make_mock(joints=START, firmware=firmware)
    with TcpSampler(mock) as sampler:
        result = _run(file, mock)
    assert result.code == 0, result.err
    data = result.json()
    steps = {s["name"]: s for s in data["plan"]["steps"]}
    assert steps["down"]["move"] == "l" and steps["turned"]["move"] == "s"
    for r in data["results"]:
        if r["name"] in ("down", "turned"):
            assert r["path_deviation_mm"] is not None and r["path_deviation_mm"] < 1.0, r
    # the final joints are the planned ones
    assert np.allclose(mock.joints, steps["back"]["target_rad"], atol=1e-9)
    # measured independently of ur3dq (1 kHz samples of the simulated arm): the TCP on the line and the helix
    on_line = sampler.positions(sampler.window("movel("))
    on_helix = sampler.positions(sampler.window("movep("))
    assert len(on_line) > 50 and len(on_helix) > 50
    assert float(distance_to_path(on_line, _line(top, down)).max()) < 1e-3
    helix = dq_translation(screw_poses(down, turned, np.linspace(0, 1, 4001)))
    assert float(distance_to_path(on_helix, helix).max()) < 1e-3
    chord = _line(down, turned)
    assert float(distance_to_path(on_helix, chord).max()) > 2e-3        # a helix, not the controller's line


def test_vertical_descent_is_straight_with_l_and_not_with_j(make_mock, tmp_path, capsys):
    top = _coeffs(START)
    down = _moved(top, dp=(0, 0, -0.05))
    deviations = {}
    for kind in ("l", "j"):
        file = write_v2(tmp_path / f"{kind}.ur3dq", [
            ("top", top, START, ""),
            ("down", down, None, f"move={kind}" + (" v=0.05 a=0.5" if kind == "l" else "")),
        ])
        mock = make_mock(joints=START)
        with TcpSampler(mock) as sampler:
            result = _run(file, mock)
        assert result.code == 0, result.err
        pts = sampler.positions()
        deviations[kind] = float(distance_to_path(pts, _line(top, down)).max())
    with capsys.disabled():
        print(f"\n5 cm vertical descent, largest distance from the straight line: "
              f"move=l {deviations['l'] * 1000:.4f} mm, move=j {deviations['j'] * 1000:.3f} mm")
    assert deviations["l"] < 1e-3
    assert deviations["j"] > 5 * deviations["l"] and deviations["j"] > 1e-4


def _wrist_crossing():
    """Two poses whose straight line passes close to the wrist singularity (θ5 near 0) of the UR3."""
    qa = (0.3, -1.5, 1.6, -1.6, 0.06, 0.2)
    qb = (0.3, -1.5, 1.6, -1.6, -0.06, 0.2)
    return qa, _coeffs(qa), _coeffs(qb)


def _nothing_sent(mock):
    return [p for p in mock.programs_on() if "stopj" not in p] == []


def test_a_fast_line_near_the_wrist_singularity_is_refused_with_a_speed_that_then_passes(make_mock, tmp_path):
    qa = (0.3, -1.5, 1.6, -1.6, 0.35, 0.2)
    a = _coeffs(qa)
    b = _coeffs((0.3, -1.5, 1.6, -1.6, -0.35, 0.2))
    file = write_v2(tmp_path / "w.ur3dq", [("a", a, qa, ""), ("b", b, None, "move=l v=0.5 a=1.2")])
    check = cli("check", file, "--json")
    assert check.code == 3, check.err
    seg = check.json()["poses"][1]["segment"]
    assert seg["ok"] is False and 0 < seg["max_speed_m_s"] < 0.5
    mock = make_mock(joints=qa)
    result = cli("--host", mock.host, "run", file, "--yes")
    assert result.code == 3, result.err
    assert "at most v=" in result.err and "wrist" in result.err
    assert _nothing_sent(mock)
    speed = float(result.err.split("at most v=")[1].split()[0].rstrip(",;"))
    assert 0 < speed < 0.5
    file2 = write_v2(tmp_path / "w2.ur3dq", [("a", a, qa, ""), ("b", b, None, f"move=l v={speed:g} a=1.2")])
    result = cli("--host", mock.host, "run", file2, "--yes")
    assert result.code == 0, result.err


def test_a_line_out_of_the_workspace_is_refused_before_motion(make_mock, tmp_path):
    a = _coeffs(START)
    far = _moved(a, dp=(0.0, -0.9, 0.0))          # 0.9 m sideways: beyond the UR3's reach on the way
    mock = make_mock(joints=START)
    file = write_v2(tmp_path / "far.ur3dq", [("a", a, START, ""), ("far", far, None, "move=l")])
    result = cli("--host", mock.host, "run", file, "--yes")
    assert result.code == 3, result.err
    assert "far.ur3dq:" in result.err and "'far'" in result.err
    assert _nothing_sent(mock)


def test_a_line_whose_branch_would_flip_is_refused_before_motion(make_mock, tmp_path):
    qa, a, b = _wrist_crossing()
    mock = make_mock(joints=qa)
    file = write_v2(tmp_path / "flip.ur3dq", [("a", a, qa, ""), ("b", b, None, "move=l v=0.01 a=0.5")])
    result = cli("--host", mock.host, "run", file, "--yes")
    assert result.code == 3, result.err
    assert "'b'" in result.err
    assert _nothing_sent(mock)


def test_a_v1_file_runs_as_before(make_mock, tmp_path):
    # no attribute: the plan has only joint moves and no segment
    from e2e_helpers import CONFIGS, FAST, write_taught_file

    file = write_taught_file(tmp_path / "v1.ur3dq", CONFIGS[:2])
    mock = make_mock(joints=CONFIGS[0])
    result = cli("--host", mock.host, "run", file, "--yes", "--json", *FAST)
    assert result.code == 0, result.err
    steps = result.json()["plan"]["steps"]
    assert [s["move"] for s in steps] == ["j", "j"] and all(s["segment"] is None for s in steps)
    assert all(r["path_deviation_mm"] is None for r in result.json()["results"])


def test_segment_json_matches_the_doc(tmp_path):
    from test_cli_reference import documented_fields

    top = _coeffs(START)
    file = write_v2(tmp_path / "doc.ur3dq", [("top", top, START, ""),
                                            ("down", _moved(top, dp=(0, 0, -0.05)), None, "move=l")])
    data = cli("check", file, "--json").json()
    seg = data["poses"][1]["segment"]
    assert set(seg) == set(documented_fields()["segment"])
    assert set(seg["closest"]) == {"shoulder", "elbow", "wrist"}
    assert set(seg["closest"]["wrist"]) == {"distance_deg", "at"}
    assert set(seg["closest"]["elbow"]) == {"distance_mm", "at"}


def test_a_protective_stop_mid_line_is_exit_4_and_start_at_resumes_on_the_line(make_mock, tmp_path):
    top = _coeffs(START)
    down = _moved(top, dp=(0, 0, -0.05))
    file = write_v2(tmp_path / "p.ur3dq", [("top", top, START, ""), ("down", down, None, "move=l v=0.02 a=0.5")])
    mock = make_mock(joints=START)
    mock.protective_stop(after_motion_start=0.6)      # armed: fires 0.6 s into the next motion (the line)
    result = cli("--host", mock.host, "run", file, "--yes", "--start-at", "down")
    assert result.code == 4, result.err
    assert "'down'" in result.err and "protective" in result.err.lower()
    stopped = dq_translation(fk_batch(np.array([mock.joints])))[0]
    line = _line(top, down)
    assert 1e-3 < dq_translation(top[None])[0, 2] - stopped[2] < 0.049          # partway down
    assert float(distance_to_path(stopped[None], line)[0]) < 1e-4
    assert mock.is_protective_stopped                  # ur3dq never clears it
    mock.clear_protective_stop()                       # the operator does, at the pendant
    with TcpSampler(mock) as sampler:
        result = cli("--host", mock.host, "run", file, "--yes", "--start-at", "down", "--json")
    assert result.code == 0, result.err
    assert result.json()["plan"]["steps"][0]["move"] == "l"
    pts = sampler.positions(sampler.window("movel("))
    assert float(distance_to_path(pts, line).max()) < 1e-3                        # on with the same line
    assert float(np.max(np.abs(dq_translation(fk_batch(np.array([mock.joints])))[0] - dq_translation(down[None])[0]))) < 1e-6


def test_blends_between_kinds_run_as_one_program(make_mock, tmp_path):
    # j -> l -> s -> j with r = 10 mm at the via poses: one program, blended across kinds
    top = _coeffs(START)
    side = _moved(top, dp=(0.0, 0.06, 0.0))
    down = _moved(side, dp=(0, 0, -0.05))
    turned = _moved(down, dp=(0.04, 0.0, 0.0), rv=(0, 0, math.radians(30)))
    file = write_v2(tmp_path / "b.ur3dq", [
        ("top", top, START, ""),
        ("side", side, None, "r=0.01"),
        ("down", down, None, "move=l v=0.1 a=0.5 r=0.01"),
        ("turned", turned, None, "move=s v=0.25 a=1.0 r=0.01"),
        ("back", top, START, ""),
    ])
    mock = make_mock(joints=START)
    with TcpSampler(mock) as sampler:
        result = cli("--host", mock.host, "run", file, "--yes", "--json")
    assert result.code == 0, result.err
    data = result.json()
    assert data["blend"]["radii_m"][1:4] == pytest.approx([0.01, 0.01, 0.01])
    motion = [p for p in mock.programs_on() if "stopj" not in p]
    assert len(motion) == 1                                   # the whole path, one program
    body = motion[0]
    assert "movej(" in body and "movel(" in body and "movep(" in body and "set_tcp(" in body
    assert body.index("movel(") < body.index("movep(")
    # the arm did not stop at 'down' (a blend, r = 10 mm): it passed near, within r plus a little
    pts = sampler.positions()
    at_down = dq_translation(down[None])[0]
    gap = np.linalg.norm(pts - at_down, axis=1)
    assert 1e-4 < gap.min() < 0.011
    assert np.allclose(mock.joints, data["plan"]["steps"][-1]["target_rad"], atol=1e-9)
