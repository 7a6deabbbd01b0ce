"""Calibration files (issue 14 item 4, offline): ur3dq's JSON, ``status --json`` output, the controller's
calibration.conf; every refusal one sentence naming the file (and line); ``model_for``'s decision.

The calibration.conf text below has the syntax of real files as quoted in public issue threads
(``[mounting]``, ``key = [ v, … ]``, hex ``joint_checksum``, ``calibration_status = 2 # …`` comments, other keys
such as ``joint_raw_offset`` that ur3dq ignores).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ur3dq import posefile
from ur3dq.calibrated import calibrated_robot, forward_kinematics_calibrated, nominal_calibration, \
    perturbed_calibration
from ur3dq.calibration_file import (
    FORM_CONF,
    FORM_JSON,
    FORM_STATUS,
    calibration_dict,
    calibration_form,
    kinematics_value,
    model_for,
    model_words,
    read_calibration,
    recorded_in_model,
    write_calibration,
)
from ur3dq.errors import UsageError
from ur3dq.robots import ROBOTS, get_robot

pytestmark = pytest.mark.timeout(60)

CAL = perturbed_calibration("UR3", seed=4, position_error=1.5e-3, angle_error=1.5e-3,
                            checksums=[0xB3241580, 0xB10112F1, 0x290CAC88, 0xA8D3F155, 0xA8B7E9EB, 0xA8DBBFA3])

DELTAS = {
    "delta_theta": [9.14361764983717684e-08, 0.178461025123001604, 6.68283349819805572, -0.578116982609792496,
                    6.11299818305960363e-06, -5.03926212855332345e-07],
    "delta_a": [-0.000243788991999517813, 0.00381165418642351317, 0.034503078453104935, 0.000107694612896758047,
                -0.000198736633205663144, 0],
    "delta_d": [9.225352853908797e-05, 12.0620003757611567, 17.6719025641737275, -29.7339960369544869,
                -2.8164617795367608e-05, 0.000217420471082099831],
    "delta_alpha": [0.00115615746589403656, 0.0035851898103369975, 0.00392132336586574568,
                    0.000406668888106365145, -0.00201170396009153762, 0],
}
CHECKSUMS = [0xB3241580, 0xB10112F1, 0x290CAC88, 0xA8D3F155, 0xA8B7E9EB, 0xA8DBBFA3]


def conf_text(deltas=DELTAS, checksums=CHECKSUMS, status="2", extra=""):
    def lst(values):
        return "[ " + ", ".join(v if isinstance(v, str) else repr(v) for v in values) + "]"

    lines = ["[mounting]  "]
    lines += [f"{key} = {lst(values)}" for key, values in deltas.items()]
    if checksums is not None:
        lines.append("joint_checksum = [ " + ", ".join(f"0x{c:08x}" for c in checksums) + "]")
    if status is not None:
        lines.append(f"calibration_status = {status} # 0 == notInitialized / 1 == notLinearised / 2 == Linearised")
    lines.append("joint_raw_offset = [ 3.74346184730529785, 3.72768282890319824, -3.14294099807739258, "
                 "2.35027170181274414, 2.38107919692993164, 2.36286687850952148]")
    lines.append("file_save_count = 1")
    return "\n".join(lines) + "\n" + extra


def refusal(path, robot=None):
    with pytest.raises(UsageError) as info:
        read_calibration(path, robot=robot)
    text = str(info.value)
    assert text.count(".") >= 1 and "\n" not in text and str(path) in text, text
    return text


# --------------------------------------------------------------------------
# round trip and the three forms


finite = st.floats(min_value=-400.0, max_value=400.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=40, deadline=None)
@given(table=st.lists(finite, min_size=24, max_size=24),
       checksums=st.none() | st.lists(st.integers(0, 0xFFFFFFFF), min_size=6, max_size=6),
       status=st.none() | st.integers(0, 2), robot=st.sampled_from(list(ROBOTS)))
def test_write_then_read_gives_the_same_model_bit_for_bit(tmp_path_factory, table, checksums, status, robot):
    model = calibrated_robot(robot, theta=table[0:6], a=table[6:12], d=table[12:18], alpha=table[18:24],
                             checksums=checksums, status=status)
    path = tmp_path_factory.mktemp("rt") / "arm.json"
    write_calibration(path, model)
    back = read_calibration(path)
    assert back == model and back.status == model.status and back.robot is get_robot(robot)
    assert [back.theta, back.a, back.d, back.alpha] == [model.theta, model.a, model.d, model.alpha]
    assert calibration_form(path) == FORM_JSON


def _documented(table):
    """The fields of the docs/json.md table marked ``<!-- fields: TABLE -->``."""
    import re
    from pathlib import Path

    lines = (Path(__file__).resolve().parent.parent / "docs" / "json.md").read_text().splitlines()
    start = lines.index(f"<!-- fields: {table} -->")
    fields = []
    for line in lines[start + 3:]:
        m = re.match(r"\|\s*`([^`]+)`\s*\|", line)
        if not m:
            break
        fields.append(m.group(1))
    return fields


def test_the_json_form_has_the_documented_keys_and_is_the_mock_dict(tmp_path):
    from ur3dq.mock import MockController

    path = tmp_path / "arm.json"
    write_calibration(path, CAL)
    data = json.loads(path.read_text())
    assert list(data) == _documented("calibration-file")
    assert data["checksums"][0] == "b3241580" and data["robot"] == "UR3" and data["calibration_status"] is None
    # what MockController(calibration=...) takes: the four lists (the mock is made, not started)
    mock = MockController(host="127.0.0.1", calibration={k: data[k] for k in ("theta", "a", "d", "alpha")})
    assert (mock.calibration.theta, mock.calibration.a, mock.calibration.d, mock.calibration.alpha) == \
        (CAL.theta, CAL.a, CAL.d, CAL.alpha)


def test_optional_keys_and_a_robot_from_the_command(tmp_path):
    path = tmp_path / "bare.json"
    path.write_text(json.dumps({k: list(getattr(CAL, k)) for k in ("theta", "a", "d", "alpha")}))
    model = read_calibration(path, robot="UR3")
    assert model.checksums is None and model.status is None and model.identity.startswith("sha256:")
    assert (model.theta, model.d) == (CAL.theta, CAL.d)
    assert "names no robot model" in refusal(path)


def test_the_output_of_status_json_is_read_through_its_calibration_object(tmp_path):
    from ur3dq.cli.status import calibration_comparison

    q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
    status = {"host": "127.0.0.1", "robot": "UR3", **calibration_comparison(q, None, None, CAL)}
    path = tmp_path / "status.json"
    path.write_text(json.dumps(status, indent=2))
    assert calibration_form(path) == FORM_STATUS
    assert read_calibration(path) == CAL
    # the calibration object alone is a calibration file too
    alone = tmp_path / "alone.json"
    alone.write_text(json.dumps(status["calibration"]))
    assert read_calibration(alone) == CAL
    # an arm without KinematicsInfo: refused, by name
    path.write_text(json.dumps({"robot": "UR3", **calibration_comparison(q, None, None, None)}))
    assert "reported no calibration" in refusal(path)


def test_calibration_conf_adds_the_deltas_to_the_nominal_table_of_the_given_model(tmp_path):
    path = tmp_path / "calibration.conf"
    path.write_text(conf_text())
    assert calibration_form(path) == FORM_CONF
    model = read_calibration(path, robot="UR5")
    ur5 = get_robot("UR5")
    assert model.robot is ur5
    assert list(model.theta) == [float(v) for v in DELTAS["delta_theta"]]
    for attr, key in (("a", "delta_a"), ("d", "delta_d"), ("alpha", "delta_alpha")):
        assert list(getattr(model, attr)) == [n + dv for n, dv in zip(getattr(ur5, attr), DELTAS[key])], attr
    assert model.alpha[0] == math.pi / 2 + DELTAS["delta_alpha"][0]
    assert model.checksums == tuple(CHECKSUMS) and model.status == 2 and not model.is_nominal
    # KinematicsInfo is this full table: the nominal model misses it by millimetres to centimetres
    q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
    from ur3dq.kinematics import forward_kinematics, pose_error

    dp, _ = pose_error(forward_kinematics(q, "UR5"), forward_kinematics_calibrated(q, model))
    assert 1e-4 < dp < 0.2
    # without a model it cannot be read; checksums and status are optional
    assert "--robot" in refusal(path)
    path.write_text(conf_text(checksums=None, status=None))
    bare = read_calibration(path, robot="UR5")
    assert bare.checksums is None and bare.status is None and bare.theta == model.theta


def test_calibration_conf_lists_may_span_lines_and_other_sections_are_ignored(tmp_path):
    text = ("# saved by the controller\n[other]\ndelta_a = not a list\n\n" +
            conf_text().replace("delta_d = [ ", "delta_d = [\n   ").replace(", -29.7", ",\n -29.7"))
    path = tmp_path / "calibration.conf"
    path.write_text(text)
    model = read_calibration(path, robot="UR3")
    assert model.d[3] == get_robot("UR3").d[3] + DELTAS["delta_d"][3]


# --------------------------------------------------------------------------
# refusals: one sentence naming the file (and the line of calibration.conf)


def _json_without(key):
    data = calibration_dict(CAL)
    del data[key]
    return data


JSON_CASES = [
    ("missing theta", _json_without("theta"), "has no 'theta'"),
    ("missing alpha", _json_without("alpha"), "has no 'alpha'"),
    ("five values", dict(calibration_dict(CAL), d=list(CAL.d)[:5]), "'d' has 5 numbers, expected 6"),
    ("not a list", dict(calibration_dict(CAL), a=0.1), "'a' is 0.1, not a list of 6 numbers"),
    ("a string value", dict(calibration_dict(CAL), a=[0, 0, "x", 0, 0, 0]), "'a' value 3 is \"x\", not a number"),
    ("a boolean value", dict(calibration_dict(CAL), a=[0, 0, True, 0, 0, 0]), "'a' value 3 is true, not a number"),
    ("unknown robot", dict(calibration_dict(CAL), robot="UR4"), "unknown robot model 'UR4'"),
    ("bad checksum", dict(calibration_dict(CAL), checksums=["xyz"] * 6), "checksum 1 is \"xyz\", not 8 hex digits"),
    ("five checksums", dict(calibration_dict(CAL), checksums=["00000001"] * 5), "expected 6 checksums"),
    ("bad status", dict(calibration_dict(CAL), calibration_status="two"), "'calibration_status' is 'two'"),
]


@pytest.mark.parametrize("data, words", [c[1:] for c in JSON_CASES], ids=[c[0] for c in JSON_CASES])
def test_json_refusals_name_the_file_and_the_problem(tmp_path, data, words):
    path = tmp_path / "arm.json"
    path.write_text(json.dumps(data))
    assert words in refusal(path, robot="UR3")


def test_non_finite_numbers_bad_json_and_other_files_are_refused(tmp_path):
    path = tmp_path / "arm.json"
    data = calibration_dict(CAL)
    data["d"][1] = float("nan")
    path.write_text(json.dumps(data))                  # json writes NaN, which Python's json reads
    assert "'d' value 2 is nan; every number must be finite" in refusal(path)
    path.write_text('{\n  "robot": "UR3",\n  "theta": [0, 0,\n}\n')
    assert f"{path}:4: not valid JSON" in refusal(path)
    path.write_text("[1, 2, 3]")
    assert "has no [mounting] section: it is neither a controller calibration.conf nor a JSON" in refusal(path)
    assert "cannot read the calibration file" in refusal(tmp_path / "missing.json")
    assert "is a folder" in refusal(tmp_path)
    pose_file = tmp_path / "poses.ur3dq"
    pose_file.write_text(posefile.header_lines("UR3"))
    assert "has no [mounting] section" in refusal(pose_file, robot="UR3")


def test_a_calibration_of_another_model_is_refused_naming_both(tmp_path):
    path = tmp_path / "ur10.json"
    write_calibration(path, perturbed_calibration("UR10", seed=2))
    with pytest.raises(UsageError, match=r"ur10.json is the calibration of a UR10, not of the UR3 \(--robot\)"):
        read_calibration(path, robot="UR3", robot_source="--robot")
    assert read_calibration(path, robot="UR10").robot.name == "UR10"


def _conf_with(key, value):
    deltas = dict(DELTAS)
    deltas[key] = value
    return conf_text(deltas)


CONF_CASES = [
    ("five deltas", _conf_with("delta_a", DELTAS["delta_a"][:5]), 3, "delta_a has 5 values, expected 6"),
    ("not a number", _conf_with("delta_d", ["1", "2", "abc", "4", "5", "6"]), 4, "delta_d value 3 is \"abc\""),
    ("non-finite", _conf_with("delta_alpha", ["0", "inf", "0", "0", "0", "0"]), 5,
     "delta_alpha value 2 is inf; every number must be finite"),
    ("not a list", conf_text().replace("delta_theta = [", "delta_theta = (").replace("e-07]", "e-07)", 1), 2,
     "delta_theta is"),
    ("missing key", "\n".join(line for line in conf_text().splitlines() if not line.startswith("delta_d")), 1,
     "the [mounting] section has no delta_d"),
    ("twice", conf_text() + "delta_a = [0, 0, 0, 0, 0, 0]\n", 10, "delta_a is given twice (also on line 3)"),
    ("bad checksum", conf_text(checksums=[1, 2, 3, 4, 5, 6]).replace("0x00000003", "0xZZ"), 6,
     "joint_checksum value 3 is \"0xZZ\""),
    ("bad status", conf_text(status="Linearised"), 7, "calibration_status is \"Linearised\""),
    ("not key = value", conf_text() + "garbage line\n", 10, "expected 'key = value'"),
    ("unclosed list", conf_text().replace("delta_a = [", "delta_a = [ 0,\n").replace(", 0]\n", ", 0\n", 1)
     .split("joint_checksum")[0], 3, "the list of delta_a is not closed"),
]


@pytest.mark.parametrize("text, line, words", [c[1:] for c in CONF_CASES], ids=[c[0] for c in CONF_CASES])
def test_calibration_conf_refusals_name_the_file_and_line(tmp_path, text, line, words):
    path = tmp_path / "calibration.conf"
    path.write_text(text)
    message = refusal(path, robot="UR3")
    assert message.startswith(f"{path}:{line}: ") and words in message, message


def test_write_replaces_a_calibration_but_never_another_file(tmp_path):
    path = tmp_path / "arm.json"
    write_calibration(path, nominal_calibration("UR3"))
    write_calibration(path, CAL)                               # an older calibration file: replaced
    assert read_calibration(path) == CAL
    conf = tmp_path / "calibration.conf"
    conf.write_text(conf_text())
    write_calibration(conf, CAL)                               # a calibration.conf is a calibration file too
    assert read_calibration(conf) == CAL
    pose_file = tmp_path / "taught.ur3dq"
    pose_file.write_text(posefile.header_lines("UR3"))
    before = pose_file.read_bytes()
    with pytest.raises(UsageError, match=r"taught.ur3dq exists and is not a calibration file; it was not replaced"):
        write_calibration(pose_file, CAL)
    assert pose_file.read_bytes() == before


# --------------------------------------------------------------------------
# the model in words, and model_for


def test_model_words_and_kinematics_value():
    assert model_words(CAL) == "UR3, calibrated (checksums b3241580 b10112f1 290cac88 a8d3f155 a8b7e9eb a8dbbfa3)"
    assert model_words(nominal_calibration("UR5e")) == "UR5e, nominal"
    bare = calibrated_robot("UR3", CAL.theta, CAL.a, CAL.d, CAL.alpha)
    assert model_words(bare) == f"UR3, calibrated ({bare.identity}, no checksums)"
    assert kinematics_value(CAL) == "calibrated b3241580 b10112f1 290cac88 a8d3f155 a8b7e9eb a8dbbfa3"
    assert kinematics_value(CAL) == posefile.kinematics_text(CAL.checksums)       # the header's words
    assert kinematics_value(bare) == f"calibrated ({bare.identity})"
    assert kinematics_value(None) == kinematics_value(nominal_calibration("UR3")) == "nominal"


def _pose_file(kinematics, robot="UR3"):
    q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
    text = posefile.header_lines(robot, version=2, kinematics=kinematics) if kinematics else \
        posefile.header_lines(robot)
    text += posefile.format_pose_line("p", forward_kinematics_calibrated(q, CAL if kinematics else robot),
                                      joints=q) + "\n"
    return posefile.parse(text, path="taught.ur3dq")


def test_model_for_without_calibration():
    assert model_for(_pose_file(None)) == (None, None)
    model, sentence = model_for(_pose_file(CAL.checksums))
    assert model is None
    assert sentence.startswith("taught.ur3dq was recorded in the calibrated model with checksums b3241580 ")
    assert "computed here in the nominal UR3 model" in sentence and "--calibration FILE" in sentence
    assert "recorded joints are not replayed" in sentence
    assert sentence.count(". ") == 0 and sentence.endswith(".")


def test_model_for_with_the_files_own_calibration_or_another(tmp_path):
    cal_file = tmp_path / "arm.json"
    write_calibration(cal_file, CAL)
    recorded = _pose_file(CAL.checksums)
    assert model_for(recorded, cal_file) == (CAL, None)              # the file's own model: nothing to say
    assert recorded_in_model(recorded, CAL)
    other = perturbed_calibration("UR3", seed=9, checksums=[1, 2, 3, 4, 5, 6])
    model, sentence = model_for(recorded, other)
    assert model is other and not recorded_in_model(recorded, other)
    assert sentence.startswith("taught.ur3dq was recorded in the calibrated model with checksums b3241580 ")
    assert "its poses are re-solved in UR3, calibrated (checksums 00000001" in sentence
    assert "the recorded joints are not replayed" in sentence
    # a calibration without checksums never matches a header: re-solved
    bare = calibrated_robot("UR3", CAL.theta, CAL.a, CAL.d, CAL.alpha)
    assert model_for(recorded, bare)[0] is bare and "re-solved" in model_for(recorded, bare)[1]
    # a nominal table given as the calibration is the nominal model
    model, sentence = model_for(recorded, nominal_calibration("UR3"))
    assert model is None and "computed here in the nominal UR3 model" in sentence


def test_a_nominal_file_stays_nominal_with_a_calibration_as_run_plans_it(tmp_path):
    cal_file = tmp_path / "arm.json"
    write_calibration(cal_file, CAL)
    model, sentence = model_for(_pose_file(None), cal_file)
    assert model is None
    assert sentence.startswith("taught.ur3dq holds poses in the nominal model")
    assert f"the calibration from {cal_file} is not used" in sentence and "replay as taught" in sentence
    assert model_for(_pose_file(None), nominal_calibration("UR3")) == (None, None)
    assert recorded_in_model(_pose_file(None), nominal_calibration()) and recorded_in_model(_pose_file(None), None)
    assert not recorded_in_model(_pose_file(None), CAL)


def test_model_for_refuses_a_calibration_of_another_model(tmp_path):
    recorded = _pose_file(CAL.checksums)
    ur10 = tmp_path / "ur10.json"
    write_calibration(ur10, perturbed_calibration("UR10", seed=2))
    with pytest.raises(UsageError, match=r"ur10.json is the calibration of a UR10, not of the UR3 \(taught.ur3dq\)"):
        model_for(recorded, ur10)
    with pytest.raises(UsageError, match=r"calibration is of a UR10, but taught.ur3dq holds poses of a UR3"):
        model_for(recorded, read_calibration(ur10))


def test_nominal_tables_stay_nominal_through_a_file(tmp_path):
    path = tmp_path / "nominal.json"
    write_calibration(path, nominal_calibration("UR10e"))
    model = read_calibration(path)
    assert model.is_nominal and model.identity == "nominal:UR10e"
    q = np.array([0.5, -1.2, 1.1, -0.7, 0.9, 0.3])
    from ur3dq.kinematics import forward_kinematics

    assert np.array_equal(forward_kinematics_calibrated(q, model).coefficients,
                          forward_kinematics(q, "UR10e").coefficients)
