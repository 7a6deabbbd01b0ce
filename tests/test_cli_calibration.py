"""``--calibration FILE`` on ``ik``, ``fk``, ``show`` and ``status --save-calibration FILE`` (issue 14 item 4, offline).

The oracle is a 4×4 product of the *raw* DH table (``Rz(q + θ)·Tz(d)·Tx(a)·Rx(α)``) in ``np.longdouble``, written
here from the textbook definition, independent of ``ur3dq.calibrated``.  The calibration has the ill-conditioned
joint 2–4 values of real robots (d of metres that cancel) and moves the flange by about a millimetre.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from e2e_helpers import cli
from ur3dq import posefile
from ur3dq.calibrated import perturbed_calibration
from ur3dq.calibration_file import read_calibration, write_calibration
from ur3dq.dualquat import dq_from_rotation_translation, dq_to_matrix, quat_from_matrix
from ur3dq.robots import get_robot

pytestmark = pytest.mark.timeout(120)

LD = np.longdouble
Q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
CAL = perturbed_calibration("UR3", seed=4, position_error=1.5e-3, angle_error=1.5e-3,
                            checksums=[0x1A2B3C4D, 2, 3, 4, 5, 6])
OTHER = perturbed_calibration("UR3", seed=9, position_error=1.5e-3, angle_error=1.5e-3,
                              checksums=[7, 8, 9, 10, 11, 12])


def oracle(q, table):
    """Base → flange 4×4 of joints q (6,) for a DH table (theta, a, d, alpha), long double."""
    theta, a, d, alpha = table
    out = np.eye(4, dtype=LD)
    for i in range(6):
        th, al = LD(q[i]) + LD(theta[i]), LD(alpha[i])
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        out = out @ np.array([[ct, -st * ca, st * sa, LD(a[i]) * ct], [st, ct * ca, -ct * sa, LD(a[i]) * st],
                              [0, sa, ca, LD(d[i])], [0, 0, 0, 1]], dtype=LD)
    return out


def table_of(model):
    return model.theta, model.a, model.d, model.alpha


def nominal_table(name="UR3"):
    r = get_robot(name)
    return (0.0,) * 6, r.a, r.d, r.alpha


def gap(m1, m2):
    """(position m, largest rotation-matrix element difference) between two 4×4."""
    d = (np.asarray(m1, dtype=LD) - np.asarray(m2, dtype=LD)).astype(float)
    return float(np.linalg.norm(d[:3, 3])), float(np.abs(d[:3, :3]).max())


def pose_of(matrix):
    """Dual-quaternion coefficients (8,) of a 4×4 (float64)."""
    m = np.asarray(matrix, dtype=float)
    return dq_from_rotation_translation(quat_from_matrix(m[:3, :3]), m[:3, 3])


@pytest.fixture
def cal_file(tmp_path):
    path = tmp_path / "arm.json"
    write_calibration(path, CAL)
    return path


def test_ik_with_the_calibration_reproduces_the_pose_where_the_nominal_ik_misses_by_millimetres(cal_file):
    target = oracle(Q, table_of(CAL))
    pose = [repr(float(x)) for x in pose_of(target)]
    cal = cli("ik", *pose, "--calibration", cal_file, "--near", " ".join(map(str, Q)), "--json")
    assert cal.code == 0, cal.err
    data = cal.json()
    assert data["kinematics"] == "calibrated 1a2b3c4d 00000002 00000003 00000004 00000005 00000006"
    assert len(data["solutions"]) == 8
    worst_cal = max(max(gap(oracle(s["joints_rad"], table_of(CAL)), target)) for s in data["solutions"])
    nominal = cli("ik", *pose, "--near", " ".join(map(str, Q)), "--json").json()
    assert nominal["kinematics"] == "nominal" and len(nominal["solutions"]) == 8
    best_nominal = min(gap(oracle(s["joints_rad"], table_of(CAL)), target)[0] for s in nominal["solutions"])
    print(f"calibrated FK of the solutions − pose: calibrated ik {worst_cal:.1e}, nominal ik {best_nominal * 1e3:.3f} mm")
    assert worst_cal <= 1e-12
    assert best_nominal > 5e-4                     # the nominal model's joints put the arm's TCP ~a millimetre off
    # the chosen solution is the generating joints, and the table says which model was used
    assert np.abs(np.array(data["chosen_joints_rad"]) - Q).max() < 1e-9
    table = cli("ik", *pose, "--calibration", cal_file)
    assert table.code == 0, table.err
    assert f"model: UR3, calibrated (checksums 1a2b3c4d 00000002 00000003 00000004 00000005 00000006) from " \
           f"{cal_file}" in table.out.replace("\n", "")
    assert "model: UR3, nominal" in cli("ik", *pose).out


def test_fk_with_the_calibration_differs_from_nominal_by_the_independent_amount(cal_file):
    tcp = "0 0 0.1 0 0 0"
    offset = np.eye(4, dtype=LD)
    offset[2, 3] = LD("0.1")
    for method in ("aa", "dh"):
        cal = cli("fk", *map(str, Q), "--calibration", cal_file, "--tcp", tcp, "--method", method, "--json")
        nom = cli("fk", *map(str, Q), "--tcp", tcp, "--method", method, "--json")
        assert cal.code == 0 and nom.code == 0, cal.err + nom.err
        cal, nom = cal.json(), nom.json()
        expected_cal = oracle(Q, table_of(CAL)) @ offset
        expected_nom = oracle(Q, nominal_table()) @ offset
        shift = (np.array(cal["position_m"]) - nom["position_m"])
        expected_shift = (expected_cal[:3, 3] - expected_nom[:3, 3]).astype(float)
        assert np.linalg.norm(expected_shift) > 5e-4                 # a millimetre: the calibration matters here
        assert np.abs(shift - expected_shift).max() < 1e-12, (shift, expected_shift)
        assert max(gap(dq_to_matrix(np.array(cal["dual_quaternion"])), expected_cal)) < 1e-12
        assert cal["kinematics"].startswith("calibrated 1a2b3c4d ") and nom["kinematics"] == "nominal"
    table = cli("fk", *map(str, Q), "--calibration", cal_file)
    assert table.code == 0 and "UR3, calibrated (checksums 1a2b3c4d" in table.out, table.out


def test_a_calibration_conf_needs_the_model_and_another_model_is_refused(tmp_path, cal_file):
    conf = tmp_path / "calibration.conf"
    delta = CAL.delta()
    lines = ["[mounting]"] + [f"delta_{k} = [ " + ", ".join(repr(float(v)) for v in delta[k]) + "]"
                              for k in ("theta", "a", "d", "alpha")]
    conf.write_text("\n".join(lines) + "\ncalibration_status = 2 # Linearised\n")
    refused = cli("fk", *map(str, Q), "--calibration", conf)
    assert refused.code == 2 and f"{conf} is a controller calibration.conf" in refused.err and \
        "--robot" in refused.err, refused.err
    ok = cli("fk", *map(str, Q), "--calibration", conf, "--robot", "UR3", "--json")
    assert ok.code == 0, ok.err
    assert max(gap(dq_to_matrix(np.array(ok.json()["dual_quaternion"])), oracle(Q, table_of(CAL)))) < 1e-12
    other = cli("ik", "0.1", "-0.2", "0.3", "2.2", "-2.2", "0", "--calibration", cal_file, "--robot", "UR5")
    assert other.code == 2 and f"{cal_file} is the calibration of a UR3, not of the UR5 (--robot)" in other.err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"robot": "UR3", "theta": [0] * 5, "a": [0] * 6, "d": [0] * 6, "alpha": [0] * 6}))
    refused = cli("ik", "0.1", "-0.2", "0.3", "2.2", "-2.2", "0", "--calibration", bad)
    assert refused.code == 2 and "'theta' has 5 numbers, expected 6" in refused.err and "Traceback" not in refused.err


def _recorded_file(tmp_path, model):
    """A v2 file recorded in ``model``: poses from the oracle, the joints that made them."""
    joints = [Q, [0.8, -1.3, 1.2, -0.6, 1.0, 0.2]]
    text = posefile.header_lines("UR3", version=2, kinematics=model.checksums)
    for name, q in zip(("a", "b"), joints):
        text += posefile.format_pose_line(name, pose_of(oracle(q, table_of(model))), joints=q) + "\n"
    path = tmp_path / "taught.ur3dq"
    path.write_text(text)
    return path, joints


def test_show_says_which_model_and_solves_in_the_calibration(tmp_path, cal_file):
    path, joints = _recorded_file(tmp_path, CAL)
    size = ["--size", "200x150"]
    # no --calibration: the nominal model, and one sentence saying the file is calibrated
    nominal = cli("show", path, "-o", tmp_path / "n.png", *size, "--json")
    assert nominal.code == 0, nominal.err
    data = nominal.json()
    assert data["kinematics"] == "nominal"
    note = data["kinematics_note"]
    assert note.startswith(f"{path} was recorded in the calibrated model with checksums 1a2b3c4d ")
    assert "--calibration FILE" in note
    assert f"Kinematics: the nominal DH table of the UR3. {note}" in nominal.err
    # its own calibration: the recorded joints exactly, the tool point where the pose is
    own = cli("show", path, "-o", tmp_path / "c.png", *size, "--json", "--calibration", cal_file)
    assert own.code == 0, own.err
    data = own.json()
    assert data["kinematics"].startswith("calibrated 1a2b3c4d ") and data["kinematics_note"] is None
    assert f"Kinematics: UR3, calibrated (checksums 1a2b3c4d 00000002 00000003 00000004 00000005 00000006) from " \
           f"{cal_file}." in own.err
    for drawn, q in zip(data["poses"], joints):
        assert drawn["joints_rad"] == q
        expected = oracle(q, table_of(CAL))[:3, 3].astype(float)
        assert np.abs(np.array(drawn["tool_point_m"]) - expected).max() < 1e-12
    assert all(np.abs(np.array(d["joints_rad"]) - q).max() > 1e-5 for d, q in zip(nominal.json()["poses"], joints))
    # another arm's calibration: re-solved there, said so; the new joints put that arm's flange on the poses
    other_file = tmp_path / "other.json"
    write_calibration(other_file, OTHER)
    other = cli("show", path, "-o", tmp_path / "o.png", *size, "--json", "--calibration", other_file)
    assert other.code == 0, other.err
    note = other.json()["kinematics_note"]
    assert "re-solved in UR3, calibrated (checksums 00000007" in note and "not replayed" in note
    assert "re-solved" in other.err
    for drawn, q in zip(other.json()["poses"], joints):
        assert np.abs(np.array(drawn["joints_rad"]) - q).max() > 1e-5
        assert max(gap(oracle(drawn["joints_rad"], table_of(OTHER)), oracle(q, table_of(CAL)))) < 1e-12


def test_status_saves_the_arms_calibration_exactly(make_mock, tmp_path):
    from ur3dq.mock.protocol import calibration_checksums

    mock = make_mock(calibration={"theta": CAL.theta, "a": CAL.a, "d": CAL.d, "alpha": CAL.alpha}, joints=Q)
    path = tmp_path / "arm.json"
    r = cli("--host", mock.host, "status", "--json", "--save-calibration", path)
    assert r.code == 0, r.err
    saved = read_calibration(path)
    assert (saved.theta, saved.a, saved.d, saved.alpha) == (CAL.theta, CAL.a, CAL.d, CAL.alpha)
    assert saved.checksums == calibration_checksums(CAL.theta, CAL.a, CAL.d, CAL.alpha) and saved.status == 2
    assert f"Saved the arm's calibration (UR3, calibrated (checksums {saved.checksums[0]:08x}" in r.err
    assert str(path) in r.err
    # the status output itself is a calibration file, and names the full table
    status_file = tmp_path / "status.json"
    status_file.write_text(r.out)
    assert read_calibration(status_file) == saved
    assert r.json()["calibration"]["d"] == list(CAL.d) and r.json()["calibration"]["robot"] == "UR3"
    # saving again replaces the calibration; a pose file is never replaced
    again = cli("--host", mock.host, "status", "--save-calibration", path)
    assert again.code == 0 and read_calibration(path) == saved, again.err
    pose_file = tmp_path / "taught.ur3dq"
    pose_file.write_text(posefile.header_lines("UR3"))
    refused = cli("--host", mock.host, "status", "--save-calibration", pose_file)
    assert refused.code == 2 and "exists and is not a calibration file" in refused.err
    assert pose_file.read_text() == posefile.header_lines("UR3")


def test_status_refuses_to_save_when_the_arm_sends_no_kinematics_info(make_mock, tmp_path, monkeypatch):
    from ur3dq.link import Link

    mock = make_mock()
    monkeypatch.setattr(Link, "calibration", lambda self: None)
    path = tmp_path / "arm.json"
    r = cli("--host", mock.host, "status", "--save-calibration", path)
    assert r.code == 1, r.err
    assert f"The controller at {mock.host} sent no KinematicsInfo, so there is no calibration to save; {path} was " \
           f"not written." in r.err
    assert not path.exists()
    assert "not reported" in r.out                        # the status itself was still shown


def test_check_solves_a_file_of_another_calibration_in_the_given_one(tmp_path):
    """``check --calibration``: the poses of a file recorded on CAL, re-solved in OTHER (the oracle's FK)."""
    taught = [Q, [0.3, -1.3, 1.2, -1.4, -1.3, 0.4]]
    text = posefile.header_lines("UR3", version=2, kinematics=CAL.checksums)
    for k, q in enumerate(taught):
        text += posefile.format_pose_line(f"p{k}", pose_of(oracle(q, table_of(CAL))), joints=q)
    path = tmp_path / "taught.ur3dq"
    path.write_text(text)
    cal_file = tmp_path / "other.json"
    write_calibration(cal_file, OTHER)
    r = cli("check", path, "--calibration", cal_file, "--json")
    assert r.code == 0, r.err
    data = json.loads(r.out)
    assert data["kinematics"] == "calibrated 00000007 00000008 00000009 0000000a 0000000b 0000000c"
    assert "re-solved" in data["kinematics_note"] and "Kinematics: UR3, calibrated (checksums 00000007" in r.err
    for row, q in zip(data["poses"], taught):
        joints = row["joints_rad"]
        position, rotation = gap(oracle(joints, table_of(OTHER)), oracle(q, table_of(CAL)))
        assert position < 1e-12 and rotation < 1e-12                 # OTHER's joints reach CAL's recorded TCP
        assert gap(oracle(q, table_of(OTHER)), oracle(q, table_of(CAL)))[0] > 5e-4   # replaying would miss by mm
    # the same file without --calibration: nominal, and a sentence that says what that costs
    r = cli("check", path, "--json")
    assert r.code == 0 and json.loads(r.out)["kinematics"] == "nominal"
    assert "give --calibration FILE" in json.loads(r.out)["kinematics_note"]
