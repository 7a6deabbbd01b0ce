"""Run in the connected arm's own calibrated model (issue 14, item 4), end to end on the mock through urx.

A file recorded on arm A (calibration A) and run on arm B (calibration B) is re-solved in B's model, so B's
TCP goes where A's was (measured through B's own CartesianInfo), where replaying A's joints would miss by
millimetres.  On A itself the recorded joints replay bit for bit, and a nominal file on a nominal arm runs as
before.
"""

from __future__ import annotations

import numpy as np
import pytest

from e2e_helpers import cli
from ur3dq import posefile
from ur3dq.calibrated import fk_batch_calibrated, perturbed_calibration
from ur3dq.dualquat import DualQuaternion
from ur3dq.kinematics import pose_error
from ur3dq.link import Link

CAL_A = perturbed_calibration("UR3", seed=4, position_error=1.5e-3, angle_error=1.5e-3)
CAL_B = perturbed_calibration("UR3", seed=7, position_error=1.5e-3, angle_error=1.5e-3)
TAUGHT = [(0.3, -1.2, 1.1, -1.4, -1.3, 0.4), (0.5, -1.0, 0.9, -1.5, -1.2, 0.6), (0.2, -1.3, 1.3, -1.6, -1.4, 0.2)]
FAST = ("--speed", "3", "--acc", "20")


def _table(cal):
    return {"theta": cal.theta, "a": cal.a, "d": cal.d, "alpha": cal.alpha}


def _controller_pose(mock):
    """The TCP pose the controller reports in its own model (CartesianInfo), as a DualQuaternion."""
    with Link.connect(mock.host, timeout=3.0) as link:
        return DualQuaternion.from_pose_vector(np.asarray(link.status().tcp_pose, dtype=float))


def _record_on_a(make_mock, path):
    """Teach the TAUGHT joints on arm A, one ``record --count 1`` each; returns A's reported TCP poses."""
    mock = make_mock(calibration=_table(CAL_A), joints=TAUGHT[0])
    reported = []
    for joints in TAUGHT:
        mock.set_joints(joints)
        assert mock.wait_for(lambda: np.allclose(mock.joints, joints, atol=0, rtol=0), 2.0)
        reported.append(_controller_pose(mock))
        r = cli("--host", mock.host, "record", path, "--count", "1")
        assert r.code == 0, r.err
    return mock, reported


def test_a_file_recorded_on_arm_a_brings_arm_b_to_the_recorded_tcp(make_mock, tmp_path):
    path = tmp_path / "taught.ur3dq"
    _, reported = _record_on_a(make_mock, path)
    pf = posefile.read(path)
    assert len(pf.poses) == 3 and pf.kinematics not in (None, "nominal")
    mock_b = make_mock(calibration=_table(CAL_B), joints=TAUGHT[0])
    misses_replayed = []
    for pose, joints in zip(pf.poses, TAUGHT):
        replayed = DualQuaternion.from_coefficients(fk_batch_calibrated(np.asarray([joints]), CAL_B)[0])
        misses_replayed.append(pose_error(replayed, pose.pose)[0])
    result = cli("--host", mock_b.host, "run", path, "--yes", *FAST)
    assert result.code == 0, result.err
    text = " ".join((result.out + result.err).split())
    assert "Kinematics: UR3, calibrated (checksums " in text and "from this arm's KinematicsInfo" in text
    assert "every pose is re-solved in this arm's model" in text and "recorded joints are not replayed" in text
    arrived = _controller_pose(mock_b)                      # B ends at the last pose: its own CartesianInfo
    miss_solved = pose_error(arrived, reported[-1])
    print(f"\nB at the last pose: re-solved {miss_solved[0] * 1e3:.6f} mm; replaying A's joints would miss by "
          + ", ".join(f"{m * 1e3:.3f}" for m in misses_replayed) + " mm")
    assert miss_solved[0] <= 1e-5 and miss_solved[1] <= 1e-7
    assert min(misses_replayed) > 1e-3                      # millimetres: what re-solving avoided
    assert not np.allclose(mock_b.joints, TAUGHT[-1], atol=1e-4)


def test_a_blended_run_on_arm_b_ends_at_the_recorded_tcp(make_mock, tmp_path):
    path = tmp_path / "taught.ur3dq"
    _, reported = _record_on_a(make_mock, path)
    mock_b = make_mock(calibration=_table(CAL_B), joints=TAUGHT[0])
    result = cli("--host", mock_b.host, "run", path, "--yes", "--blend", "0.02", *FAST)
    assert result.code == 0, result.err
    miss = pose_error(_controller_pose(mock_b), reported[-1])
    assert miss[0] <= 1e-5 and miss[1] <= 1e-7, miss


def test_every_pose_of_the_file_is_reached_in_bs_model(make_mock, tmp_path):
    path = tmp_path / "taught.ur3dq"
    _, reported = _record_on_a(make_mock, path)
    mock_b = make_mock(calibration=_table(CAL_B), joints=TAUGHT[0])
    result = cli("--host", mock_b.host, "run", path, "--yes", "--json", *FAST)
    assert result.code == 0, result.err
    import json

    data = json.loads(result.out)
    assert data["plan"]["kinematics"].startswith("calibrated ")
    assert "re-solved" in data["plan"]["kinematics_note"]
    # every arrival was verified in B's model: the position errors are those of B's calibrated FK
    assert all(r["position_error_mm"] < 1e-6 for r in data["results"]), data["results"]
    for step, pose in zip(data["plan"]["steps"], reported):
        q = np.asarray(step["target_rad"], dtype=float)
        at = DualQuaternion.from_coefficients(fk_batch_calibrated(q[None, :], CAL_B)[0])
        assert pose_error(at, pose)[0] < 1e-9


def test_on_arm_a_itself_the_recorded_joints_replay_bit_for_bit(make_mock, tmp_path):
    path = tmp_path / "taught.ur3dq"
    mock_a, _ = _record_on_a(make_mock, path)
    mock_a.set_joints(TAUGHT[0])
    result = cli("--host", mock_a.host, "run", path, "--yes", "--dry-run", "--json")
    assert result.code == 0, result.err
    import json

    plan = json.loads(result.out)["plan"]
    assert plan["kinematics"].startswith("calibrated ") and plan["kinematics_note"] is None
    recorded = [p.joints.tolist() for p in posefile.read(path).poses]
    assert [step["target_rad"] for step in plan["steps"]] == recorded


@pytest.mark.parametrize("calibrated_arm", [False, True])
def test_a_nominal_file_is_planned_in_the_nominal_model(make_mock, tmp_path, calibrated_arm):
    from ur3dq.kinematics import forward_kinematics

    path = tmp_path / "nominal.ur3dq"
    lines = ["# ur3dq poses v1", "# robot: UR3"]
    for k, q in enumerate(TAUGHT):
        c = forward_kinematics(q).coefficients
        lines.append(f"p{k} " + " ".join(repr(float(x)) for x in c) + " " + " ".join(repr(float(x)) for x in q))
    path.write_text("\n".join(lines) + "\n")
    mock = make_mock(joints=TAUGHT[0], **({"calibration": _table(CAL_A)} if calibrated_arm else {}))
    result = cli("--host", mock.host, "run", path, "--yes", "--dry-run", "--json")
    assert result.code == 0, result.err
    import json

    plan = json.loads(result.out)["plan"]
    assert plan["kinematics"] == "nominal"
    assert (plan["kinematics_note"] is not None) == calibrated_arm
    assert [step["target_rad"] for step in plan["steps"]] == [list(q) for q in TAUGHT]


def test_the_exported_program_of_a_calibrated_file_brings_arm_b_to_the_recorded_tcp(make_mock, tmp_path):
    """``ur3dq export`` of a file recorded on A: every move goes to its pose by B's own get_inverse_kin."""
    from ur3dq import export as ex
    from ur3dq.link.channels import send_once

    path = tmp_path / "taught.ur3dq"
    _, reported = _record_on_a(make_mock, path)
    out = tmp_path / "taught.script"
    r = cli("export", path, "-o", out)
    assert r.code == 0, r.err
    text = out.read_text()
    assert text.count("movej(get_inverse_kin(p[") == len(TAUGHT) and "movej([" not in text
    mock_b = make_mock(calibration=_table(CAL_B), joints=TAUGHT[0])
    stopped = ("key", f"PROGRAM_XXX_STOPPED {ex.PROGRAM_NAME}")
    before = len(mock_b.sent_messages)
    send_once(mock_b.host, text.encode("ascii"))
    assert mock_b.wait_for(lambda: stopped in mock_b.sent_messages[before:], 20.0), mock_b.sent_messages[before:]
    miss = pose_error(_controller_pose(mock_b), reported[-1])
    assert miss[0] <= 1e-5 and miss[1] <= 1e-7, miss


def test_the_exported_program_of_a_nominal_file_replays_its_joints(tmp_path):
    from ur3dq.kinematics import forward_kinematics

    path = tmp_path / "nominal.ur3dq"
    path.write_text("# ur3dq poses v1\n# robot: UR3\n" + "".join(
        posefile.format_pose_line(f"p{k}", forward_kinematics(q), joints=q) for k, q in enumerate(TAUGHT)))
    out = tmp_path / "nominal.script"
    r = cli("export", path, "-o", out)
    assert r.code == 0, r.err
    text = out.read_text()
    assert "get_inverse_kin" not in text and text.count("movej([") == len(TAUGHT)
