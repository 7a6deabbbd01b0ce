"""A controller with a factory calibration (issue 14, items 1 and 5): the mock's KinematicsInfo, its TCP pose
in its own calibrated model, what the link reads and what ``ur3dq status`` shows.

The calibration is realistic: small physical joint-axis errors turned into DH form
(:func:`ur3dq.calibrated.perturbed_calibration`), so joints 2–4 carry the large, compensating ``d`` values of
real robots, and the nominal model misses the controller's TCP by about a millimetre.
"""

from __future__ import annotations

import re
import socket

import numpy as np
import pytest

from e2e_helpers import cli
from ur3dq.calibrated import fk_batch_calibrated, perturbed_calibration
from ur3dq.dualquat import DualQuaternion, dq_to_pose_vector
from ur3dq.kinematics import forward_kinematics, pose_error
from ur3dq.link import Link
from ur3dq.mock.protocol import calibration_checksums

Q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
CAL = perturbed_calibration("UR3", seed=4, position_error=1.5e-3, angle_error=1.5e-3)


def _gap(pose_vector, dq_coefficients):
    """(m, rad) between a pose vector and dual-quaternion coefficients."""
    return pose_error(DualQuaternion.from_pose_vector(np.asarray(pose_vector, dtype=float)),
                      DualQuaternion.from_coefficients(np.asarray(dq_coefficients, dtype=float)))


def test_the_calibration_is_ill_conditioned_as_on_real_robots():
    d = np.asarray(CAL.d)
    assert np.abs(d[1:4]).max() > 1.0                     # metres along the nearly parallel axes 2-4 ...
    assert abs(d[1:4].sum() - 0.11235) < 0.01             # ... that cancel to the nominal d4
    assert max(abs(t) for t in CAL.theta[1:4]) > 0.01     # and θ offsets of tens of mrad or more


@pytest.mark.parametrize("firmware", ["3.4", "5.x"])
def test_a_nominal_controller_reports_the_nominal_table(make_mock, firmware):
    mock = make_mock(firmware=firmware)
    with Link.connect(mock.host, timeout=3.0) as link:
        cal = link.calibration()
    assert cal.is_nominal and cal.checksums == (0xFFFFFFFF,) * 6 and cal.status == 0


@pytest.mark.parametrize("firmware", ["3.4", "3.15", "5.x"])
def test_the_link_reads_the_controllers_calibration_bit_for_bit(make_mock, firmware):
    mock = make_mock(firmware=firmware, calibration={"theta": CAL.theta, "a": CAL.a, "d": CAL.d,
                                                     "alpha": CAL.alpha}, joints=Q)
    with Link.connect(mock.host, timeout=3.0) as link:
        cal = link.calibration()
        st = link.status()
    assert (cal.theta, cal.a, cal.d, cal.alpha) == (CAL.theta, CAL.a, CAL.d, CAL.alpha)
    assert not cal.is_nominal and cal.status == 2
    assert cal.checksums == calibration_checksums(CAL.theta, CAL.a, CAL.d, CAL.alpha)
    assert cal.identity != perturbed_calibration("UR3", seed=5).identity
    # the TCP pose on the wire is the calibrated FK of the reported joints, not the nominal one
    dp, dr = _gap(st.tcp_pose, fk_batch_calibrated(np.asarray([st.joints]), cal)[0])
    assert dp < 1e-12 and dr < 1e-12
    dp_nominal, _ = _gap(st.tcp_pose, forward_kinematics(st.joints).coefficients)
    assert dp_nominal > 5e-4


def test_get_forward_kin_and_get_actual_tcp_pose_answer_in_the_calibrated_model(make_mock):
    mock = make_mock(calibration=CAL, joints=Q)
    with socket.create_connection((mock.host, 30002), timeout=2) as s:
        s.sendall(b"def p():\ntextmsg(get_forward_kin())\ntextmsg(get_actual_tcp_pose())\nend\n")
        assert mock.wait_for(lambda: len([k for k, _ in mock.sent_messages if k == "text"]) >= 2, 3.0)
    texts = [t for k, t in mock.sent_messages if k == "text"]
    expected = fk_batch_calibrated(np.asarray([Q]), CAL)[0]
    for text in texts:
        pose = [float(x) for x in re.findall(r"-?\d+\.\d+(?:e-?\d+)?", text)]
        assert len(pose) == 6 and max(_gap(pose, expected)) < 1e-12, text


def test_status_shows_the_calibration_and_both_fk_differences(make_mock):
    mock = make_mock(calibration=CAL, joints=Q)
    data = cli("--host", mock.host, "status", "--json").json()
    cal = data["calibration"]
    print(f"FK - controller: nominal model {data['fk_position_difference_mm']:.4f} mm, "
          f"calibrated model {cal['fk_position_difference_mm']:.2e} mm")
    assert cal["state"] == "calibrated" and cal["calibration_status"] == 2
    assert cal["checksums"] == [f"{c:08x}" for c in calibration_checksums(CAL.theta, CAL.a, CAL.d, CAL.alpha)]
    assert cal["fk_position_difference_mm"] <= 1e-6 and cal["fk_rotation_difference_deg"] <= 1e-6
    assert data["fk_position_difference_mm"] > 0.5                 # the nominal model: about a millimetre off
    assert abs(cal["nominal_vs_calibrated_mm"] - data["fk_position_difference_mm"]) < 1e-6
    assert data["ready"] is True                                   # a calibrated arm is the model it says it is
    table = cli("--host", mock.host, "status")
    assert table.code == 0, table.err
    row = re.search(r"calibrated FK − controller\s*│\s*([\d.]+) mm", table.out)
    assert row and float(row.group(1)) == 0.0, table.out
    assert re.search(r"calibration\s*│\s*calibrated \(KinematicsInfo status 2, checksums", table.out), table.out
    assert all(c in table.out for c in cal["checksums"]), table.out


def test_status_of_a_nominal_controller_says_nominal(make_mock):
    mock = make_mock()
    data = cli("--host", mock.host, "status", "--json").json()
    assert data["calibration"]["state"] == "nominal"
    assert data["calibration"]["nominal_vs_calibrated_mm"] < 1e-9
    assert data["calibration"]["fk_position_difference_mm"] == pytest.approx(data["fk_position_difference_mm"],
                                                                             abs=1e-9)


def test_the_mock_refuses_a_calibration_of_another_model_or_shape():
    from ur3dq.mock import MockController

    with pytest.raises(ValueError, match="calibration is of a UR10"):
        MockController(host="127.0.0.2", robot="UR3", calibration=perturbed_calibration("UR10", seed=1))
    with pytest.raises(ValueError, match="theta, a, d, alpha"):
        MockController(host="127.0.0.2", calibration={"theta": [0] * 6})


def test_to_pose_vector_round_trip_of_the_expected_pose_is_exact():
    """The check above compares through pose vectors: their round trip must not hide a 1e-12 difference."""
    c = fk_batch_calibrated(np.asarray([Q]), CAL)[0]
    dp, dr = _gap(dq_to_pose_vector(c[None, :])[0], c)
    assert dp < 1e-15 and dr < 1e-14


def test_record_on_a_calibrated_arm_stores_its_own_model_and_names_it(make_mock, tmp_path):
    from ur3dq import posefile

    mock = make_mock(calibration=CAL, joints=Q)
    path = tmp_path / "cal.ur3dq"
    r = cli("--host", mock.host, "record", path, "--count", "1")
    assert r.code == 0, r.err
    assert "calibrated model (KinematicsInfo checksums" in r.err
    pf = posefile.read(path)
    assert pf.version == 2 and pf.kinematics == calibration_checksums(CAL.theta, CAL.a, CAL.d, CAL.alpha)
    pose, joints = pf.poses[0].pose, pf.poses[0].joints
    # the stored pose is the calibrated FK of the stored joints, and that is where the controller says the TCP is
    dp, dr = _gap(_controller_tcp_pose(mock), pose.coefficients)
    assert dp < 1e-12 and dr < 1e-12
    dp_nominal, _ = pose_error(forward_kinematics(joints), pose)
    assert dp_nominal > 5e-4                                       # the nominal model would have stored another pose
    # the same file on a nominal arm, or on another calibration: refused before anything is recorded
    other = make_mock(calibration=perturbed_calibration("UR3", seed=9, position_error=1.5e-3), joints=Q)
    refused = cli("--host", other.host, "record", path, "--count", "1")
    assert refused.code == 2 and "record into a new file" in refused.err, refused.err
    nominal = make_mock(joints=Q)
    refused = cli("--host", nominal.host, "record", path, "--count", "1")
    assert refused.code == 2 and "this arm records in the nominal model" in refused.err, refused.err
    assert len(posefile.read(path).poses) == 1


def _controller_tcp_pose(mock):
    """The TCP pose the controller reports (its CartesianInfo), read through a link."""
    with Link.connect(mock.host, timeout=3.0) as link:
        return link.status().tcp_pose


def test_get_inverse_kin_solves_in_the_calibrated_model(make_mock):
    mock = make_mock(calibration=CAL, joints=Q)
    target = fk_batch_calibrated(np.asarray([Q]), CAL)[0]
    pose = ",".join(repr(float(v)) for v in dq_to_pose_vector(target[None, :])[0])
    near = ",".join(repr(v + 0.01) for v in Q)
    with socket.create_connection((mock.host, 30002), timeout=2) as s:
        s.sendall(f"def p():\ntextmsg(get_inverse_kin(p[{pose}], qnear=[{near}]))\nend\n".encode())
        assert mock.wait_for(lambda: any(k == "text" for k, _ in mock.sent_messages), 3.0)
    text = [t for k, t in mock.sent_messages if k == "text"][0]
    q = np.array([float(x) for x in re.findall(r"-?\d+\.\d+(?:e-?\d+)?", text)])
    assert q.shape == (6,) and np.abs(q - Q).max() < 1e-9, text        # the taught joints, not the nominal IK's
    nominal = np.asarray(forward_kinematics(Q).coefficients)
    assert pose_error(fk_batch_calibrated(q[None, :], CAL)[0], target)[0] < 1e-9 < pose_error(nominal, target)[0]
