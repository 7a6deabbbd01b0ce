"""Calibration files: an arm's calibrated kinematics saved, read back, and the model an offline command uses.

An offline command (``ik``, ``fk``, ``show``; ``check`` through
:func:`model_for`) computes in a calibrated model when given
``--calibration FILE``.  Three forms of FILE are read, told apart by their
content (not by the name):

ur3dq's calibration JSON (what ``ur3dq status --save-calibration`` writes)
    ``{"robot": "UR3", "theta": [6], "a": [6], "d": [6], "alpha": [6],
    "checksums": ["8 hex digits" × 6], "calibration_status": 2}``: the
    **full** calibrated DH table as the controller's KinematicsInfo carries
    it (rad, m, m, rad; ``A_i = Rz(q_i + θ_i)·Tz(d_i)·Tx(a_i)·Rx(α_i)``), the
    dict ``MockController(calibration=...)`` takes plus the model and the
    identity.  ``checksums`` and ``calibration_status`` may be null or left
    out (the model is then identified by a hash of its values); ``robot``
    may be left out when the command names the model.  Other keys are
    ignored.  Numbers are written with ``repr``, so a file reads back bit
    for bit.
the output of ``ur3dq status --json``
    its ``calibration`` object is used (it carries the same keys).
the controller's ``calibration.conf`` (in its ``.urcontrol`` folder)
    INI-like text; its ``[mounting]`` section holds ``delta_theta``,
    ``delta_a``, ``delta_d``, ``delta_alpha`` (``[ v1, …, v6 ]``: deltas
    **added to the nominal table**, so the arm's model must be given:
    ``--robot`` or the pose file's), ``joint_checksum = [ 0x…, … ]`` (six
    hex numbers: taken as the KinematicsInfo checksums) and
    ``calibration_status = 2 # …``; ``#`` starts a comment, other keys
    (``joint_raw_offset``, …) and other sections are ignored.

Every problem is a :class:`~ur3dq.errors.UsageError` (exit code 2) whose
message is one sentence naming the file (and the line, for the text form).

>>> import os, tempfile
>>> from ur3dq.calibrated import perturbed_calibration
>>> cal = perturbed_calibration("UR3", seed=1, checksums=[1, 2, 3, 4, 5, 6])
>>> path = os.path.join(tempfile.mkdtemp(), "arm.json")
>>> write_calibration(path, cal)
>>> read_calibration(path) == cal, model_words(read_calibration(path))
(True, 'UR3, calibrated (checksums 00000001 00000002 00000003 00000004 00000005 00000006)')
"""

from __future__ import annotations

import json
import math
import os

from ur3dq.calibrated import CalibratedRobot, calibrated_robot
from ur3dq.errors import UsageError
from ur3dq.posefile import kinematics_words

__all__ = [
    "FORM_JSON",
    "FORM_STATUS",
    "FORM_CONF",
    "calibration_dict",
    "calibration_form",
    "kinematics_value",
    "model_for",
    "model_words",
    "read_calibration",
    "recorded_in_model",
    "write_calibration",
]

#: The three forms :func:`read_calibration` reads (:func:`calibration_form` names them).
FORM_JSON = "ur3dq calibration JSON"
FORM_STATUS = "ur3dq status --json"
FORM_CONF = "calibration.conf"

_TABLE = ("theta", "a", "d", "alpha")
_UNITS = {"theta": "rad", "a": "m", "d": "m", "alpha": "rad"}
_MAX_BYTES = 1 << 20          # a calibration is a few hundred bytes; anything above 1 MiB is not one


# --------------------------------------------------------------------------
# writing


def calibration_dict(model) -> dict:
    """The JSON form of a :class:`~ur3dq.calibrated.CalibratedRobot` (what :func:`write_calibration` writes).

    >>> from ur3dq.calibrated import nominal_calibration
    >>> d = calibration_dict(nominal_calibration("UR5"))
    >>> d["robot"], d["theta"], d["d"][0], d["checksums"], d["calibration_status"]
    ('UR5', [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0.089159, None, None)
    """
    return {
        "robot": model.robot.name,
        **{key: [float(v) for v in getattr(model, key)] for key in _TABLE},
        "checksums": None if model.checksums is None else [f"{c:08x}" for c in model.checksums],
        "calibration_status": model.status,
    }


def write_calibration(path, model) -> None:
    """Write ``model`` as ur3dq's calibration JSON (lossless), in one step.

    An existing file is replaced only when it is itself a calibration file
    (any of the three forms); anything else (a pose file, say) is refused
    with a :class:`~ur3dq.errors.UsageError` and left as it was.
    """
    from ur3dq.files import write_whole

    if not isinstance(model, CalibratedRobot):
        raise UsageError(f"write_calibration needs a CalibratedRobot, not {type(model).__name__}.")
    path = os.fspath(path)
    replace = False
    if os.path.exists(path):
        if not _is_calibration_file(path, model.robot):
            raise UsageError(f"{path} exists and is not a calibration file; it was not replaced "
                             f"(choose another name).")
        replace = True
    data = (json.dumps(calibration_dict(model), indent=2) + "\n").encode()
    try:
        write_whole(path, data, replace=replace)
    except OSError as exc:
        raise UsageError(f"{path}: cannot write the calibration: {exc.strerror or exc}.") from None


def _is_calibration_file(path, robot):
    """True when ``path`` reads as a calibration file (of ``robot``, or of the model it names)."""
    for wanted in (robot, None):
        try:
            read_calibration(path, robot=wanted)
            return True
        except UsageError:
            pass
    return False


# --------------------------------------------------------------------------
# reading


def read_calibration(path, robot=None, robot_source=None) -> CalibratedRobot:
    """The calibrated model in a calibration file of any of the three forms (see the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
    robot : str or Robot, optional
        The model the command computes in (``--robot``, or the pose file's).
        A file naming another model is refused; ``calibration.conf`` (which
        names none) needs it.
    robot_source : str, optional
        Where ``robot`` came from, for the refusal (``"--robot"``, a pose
        file's name).

    Returns
    -------
    CalibratedRobot

    Raises
    ------
    UsageError
        One sentence naming the file (and line): unreadable, not valid JSON,
        a missing key, a wrong count, a non-finite number, an unknown robot,
        a robot other than ``robot``.
    """
    from ur3dq.robots import get_robot

    path = os.fspath(path)
    text = _read_text(path)
    wanted = None if robot is None else get_robot(robot)
    if text.lstrip().startswith("{"):
        return _from_json(path, text, wanted, robot_source)
    return _from_conf(path, text, wanted, robot_source)


def calibration_form(path) -> str:
    """Which of the three forms a file is in (:data:`FORM_JSON`, :data:`FORM_STATUS`, :data:`FORM_CONF`)."""
    text = _read_text(os.fspath(path))
    if not text.lstrip().startswith("{"):
        return FORM_CONF
    try:
        obj = json.loads(text)
    except ValueError:
        return FORM_JSON
    return FORM_STATUS if isinstance(obj, dict) and isinstance(obj.get("calibration"), dict) \
        and "theta" not in obj else FORM_JSON


def _read_text(path):
    try:
        with open(path, "rb") as f:
            data = f.read(_MAX_BYTES + 1)
    except IsADirectoryError:
        raise UsageError(f"{path} is a folder, not a calibration file.") from None
    except OSError as exc:
        raise UsageError(f"{path}: cannot read the calibration file: {exc.strerror or exc}.") from None
    if len(data) > _MAX_BYTES:
        raise UsageError(f"{path} is larger than 1 MiB: not a calibration file.")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise UsageError(f"{path} is not text (not UTF-8): not a calibration file.") from None


def _robot_of(path, name, wanted, robot_source, where=""):
    """The model a file names (checked against the command's), or the command's when the file names none."""
    from ur3dq.robots import get_robot

    if name is None:
        if wanted is None:
            raise UsageError(f"{path}{where} names no robot model; give the arm's model with --robot.")
        return wanted
    if not isinstance(name, str):
        raise UsageError(f"{path}{where}: 'robot' is {name!r}, not a model name such as \"UR3\".")
    try:
        rob = get_robot(name)
    except UsageError as exc:
        raise UsageError(f"{path}{where}: {exc}.") from None
    if wanted is not None and rob is not wanted:
        source = f" ({robot_source})" if robot_source else ""
        raise UsageError(f"{path} is the calibration of a {rob.name}, not of the {wanted.name}{source} "
                         f"the command computes with.")
    return rob


def _from_json(path, text, wanted, robot_source):
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UsageError(f"{path}:{exc.lineno}: not valid JSON ({exc.msg}).") from None
    where = ""
    if "theta" not in obj and isinstance(obj.get("calibration"), dict):     # the output of `ur3dq status --json`
        top_robot = obj.get("robot")
        obj = obj["calibration"]
        where = " (its 'calibration' object)"
        if obj.get("state") == "not reported":
            raise UsageError(f"{path} is a status of an arm that reported no calibration (no KinematicsInfo): "
                             f"there is no calibrated table in it.")
        if obj.get("robot") is None and top_robot is not None:
            obj = dict(obj, robot=top_robot)
    table = {}
    for key in _TABLE:
        if key not in obj or obj[key] is None:
            raise UsageError(f"{path}{where} has no '{key}' (the six calibrated DH {key} values, {_UNITS[key]}).")
        table[key] = _six_numbers(path + where, f"'{key}'", obj[key])
    checksums = obj.get("checksums")
    if checksums is not None:
        checksums = _checksums(path + where, checksums)
    status = obj.get("calibration_status")
    if status is not None and (type(status) is not int or not 0 <= status <= 0xFFFFFFFF):
        raise UsageError(f"{path}{where}: 'calibration_status' is {status!r}, not an integer 0, 1 or 2.")
    rob = _robot_of(path, obj.get("robot"), wanted, robot_source, where)
    return calibrated_robot(rob, checksums=checksums, status=status, **table)


def _six_numbers(where, what, value):
    if not isinstance(value, list):
        raise UsageError(f"{where}: {what} is {_short(value)}, not a list of 6 numbers.")
    if len(value) != 6:
        raise UsageError(f"{where}: {what} has {len(value)} number{'s' if len(value) != 1 else ''}, "
                         f"expected 6 (one per joint).")
    out = []
    for k, v in enumerate(value, 1):
        if type(v) not in (int, float):
            raise UsageError(f"{where}: {what} value {k} is {_short(v)}, not a number.")
        if not math.isfinite(v):
            raise UsageError(f"{where}: {what} value {k} is {v}; every number must be finite.")
        out.append(float(v))
    return out


def _checksums(where, value):
    if not isinstance(value, list) or len(value) != 6:
        count = f"{len(value)} values" if isinstance(value, list) else _short(value)
        raise UsageError(f"{where}: 'checksums' is {count}, expected 6 checksums of 8 hex digits.")
    out = []
    for k, c in enumerate(value, 1):
        number = None
        if type(c) is int:
            number = c
        elif isinstance(c, str):
            digits = c[2:] if c.lower().startswith("0x") else c
            if 1 <= len(digits) <= 8 and all(ch in "0123456789abcdefABCDEF" for ch in digits):
                number = int(digits, 16)
        if number is None or not 0 <= number <= 0xFFFFFFFF:
            raise UsageError(f"{where}: checksum {k} is {_short(c)}, not 8 hex digits.")
        out.append(number)
    return out


def _short(value, most=40):
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    return text if len(text) <= most else text[:most - 1] + "…"


# calibration.conf -----------------------------------------------------------

_CONF_TABLE = {"delta_theta": "theta", "delta_a": "a", "delta_d": "d", "delta_alpha": "alpha"}


def _conf_entries(path, text):
    """``{key: (value text, line)}`` of the ``[mounting]`` section, and the section's line (None: no section)."""
    entries, section_line, section = {}, None, None
    pending = None                        # (key, line, parts) of a "[ …" list not yet closed
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if pending is not None:
            key, first, parts = pending
            if "=" in line or (line.startswith("[") and line.endswith("]")):      # the next key: no ']' came
                raise UsageError(f"{path}:{first}: the list of {key} is not closed with ']'.")
            parts.append(line)
            if "]" in line:
                entries[key] = (" ".join(parts), first)
                pending = None
            continue
        if not line or line.startswith(";"):
            continue
        if line.startswith("[") and line.endswith("]") and "=" not in line:
            section = line[1:-1].strip()
            if section == "mounting":
                if section_line is not None:
                    raise UsageError(f"{path}:{number}: a second [mounting] section (the first is on line "
                                     f"{section_line}).")
                section_line = number
            continue
        if section != "mounting":
            continue
        key, eq, value = line.partition("=")
        key, value = key.strip(), value.strip()
        if not eq or not key:
            raise UsageError(f"{path}:{number}: expected 'key = value' in the [mounting] section, got "
                             f"{_short(raw.strip())}.")
        if key in entries:
            raise UsageError(f"{path}:{number}: {key} is given twice (also on line {entries[key][1]}).")
        if value.startswith("[") and "]" not in value:
            pending = (key, number, [value])
            continue
        entries[key] = (value, number)
    if pending is not None:
        raise UsageError(f"{path}:{pending[1]}: the list of {pending[0]} is not closed with ']'.")
    return entries, section_line


def _conf_numbers(path, key, value, line, integers=False):
    where = f"{path}:{line}"
    if not (value.startswith("[") and value.endswith("]")):
        raise UsageError(f"{where}: {key} is {_short(value)}, expected a list '[ v1, v2, v3, v4, v5, v6 ]'.")
    parts = [p.strip() for p in value[1:-1].split(",")]
    if parts == [""]:
        parts = []
    if len(parts) != 6:
        raise UsageError(f"{where}: {key} has {len(parts)} value{'s' if len(parts) != 1 else ''}, "
                         f"expected 6 (one per joint).")
    out = []
    for k, p in enumerate(parts, 1):
        try:
            v = int(p, 0) if integers else float(p)
        except ValueError:
            kind = "an integer (e.g. 0xb3241580)" if integers else "a number"
            raise UsageError(f"{where}: {key} value {k} is {_short(p)}, not {kind}.") from None
        if integers and not 0 <= v <= 0xFFFFFFFF:
            raise UsageError(f"{where}: {key} value {k} is {p}, not a 32-bit checksum.")
        if not integers and not math.isfinite(v):
            raise UsageError(f"{where}: {key} value {k} is {p}; every number must be finite.")
        out.append(v)
    return out


def _from_conf(path, text, wanted, robot_source):
    entries, section_line = _conf_entries(path, text)
    if section_line is None:
        raise UsageError(f"{path} has no [mounting] section: it is neither a controller calibration.conf nor "
                         f"a JSON calibration file.")
    table = {}
    for key, attr in _CONF_TABLE.items():
        if key not in entries:
            raise UsageError(f"{path}:{section_line}: the [mounting] section has no {key}.")
        table[attr] = _conf_numbers(path, key, *entries[key])
    checksums = None
    if "joint_checksum" in entries:
        checksums = _conf_numbers(path, "joint_checksum", *entries["joint_checksum"], integers=True)
    status = None
    if "calibration_status" in entries:
        value, line = entries["calibration_status"]
        try:
            status = int(value, 0)
        except ValueError:
            raise UsageError(f"{path}:{line}: calibration_status is {_short(value)}, not an integer "
                             f"(0 notInitialized, 1 notLinearised, 2 Linearised).") from None
    if wanted is None:
        raise UsageError(f"{path} is a controller calibration.conf, which holds deltas from the nominal DH table: "
                         f"give the arm's model with --robot.")
    nominal = {"theta": (0.0,) * 6, "a": wanted.a, "d": wanted.d, "alpha": wanted.alpha}
    full = {attr: [n + dv for n, dv in zip(nominal[attr], table[attr])] for attr in _TABLE}
    return calibrated_robot(wanted, checksums=checksums, status=status, **full)


# --------------------------------------------------------------------------
# which model, said in words


def model_words(model) -> str:
    """``"UR3, nominal"`` or ``"UR3, calibrated (checksums C1 … C6)"`` (a hash when there are none).

    >>> from ur3dq.calibrated import nominal_calibration
    >>> model_words(nominal_calibration("UR10")), model_words("UR5")
    ('UR10, nominal', 'UR5, nominal')
    """
    if not isinstance(model, CalibratedRobot):
        from ur3dq.robots import get_robot

        return f"{get_robot(model).name}, nominal"
    if model.is_nominal:
        return f"{model.robot.name}, nominal"
    if model.checksums is not None:
        return f"{model.robot.name}, calibrated (checksums {' '.join(f'{c:08x}' for c in model.checksums)})"
    return f"{model.robot.name}, calibrated ({model.identity}, no checksums)"


def kinematics_value(model) -> str:
    """The ``kinematics`` value of the ``--json`` outputs: ``"nominal"`` or ``"calibrated C1 … C6"``.

    The format of ``check``'s and ``run``'s ``kinematics`` (8 hex digits per
    checksum; ``"calibrated (sha256:…)"`` for a table without checksums).
    ``model``: a CalibratedRobot, or None / a Robot / a name for the
    nominal model.

    >>> from ur3dq.calibrated import perturbed_calibration
    >>> kinematics_value(None), kinematics_value(perturbed_calibration("UR3", seed=1, checksums=[1, 2, 3, 4, 5, 6]))
    ('nominal', 'calibrated 00000001 00000002 00000003 00000004 00000005 00000006')
    """
    if not isinstance(model, CalibratedRobot) or model.is_nominal:
        return "nominal"
    if model.checksums is None:
        return f"calibrated ({model.identity})"
    return "calibrated " + " ".join(f"{c:08x}" for c in model.checksums)


def recorded_in_model(pose_file, model) -> bool:
    """True when ``pose_file`` was recorded in ``model`` (its header's checksums are the model's, or both nominal).

    Then the recorded joints are exact in ``model`` and may be replayed;
    otherwise the poses must be re-solved in it.  ``model`` None is the
    nominal model.
    """
    header = getattr(pose_file, "kinematics", None)
    nominal = model is None or (isinstance(model, CalibratedRobot) and model.is_nominal)
    if header in (None, "nominal"):
        return nominal
    if model is None or not isinstance(model, CalibratedRobot) or model.checksums is None:
        return False
    return tuple(int(c) for c in header) == tuple(model.checksums)


def planned_model(file_kinematics, calibration):
    """The calibrated model a pose file is computed in, given an arm's ``calibration`` (None: the nominal model).

    The one decision behind ``run``, ``check`` and ``show`` (the table of
    :func:`model_for`): a file recorded in a calibrated model is computed in
    the given calibration (whatever its checksums); a nominal, v1 or
    header-less file, and any file without a calibrated table, in the
    nominal model.

    >>> from ur3dq.calibrated import perturbed_calibration, nominal_calibration
    >>> cal = perturbed_calibration("UR3", seed=1, checksums=[1, 2, 3, 4, 5, 6])
    >>> planned_model((9, 9, 9, 9, 9, 9), cal) is cal, planned_model(None, cal), planned_model((1,) * 6, nominal_calibration())
    (True, None, None)
    """
    if calibration is None or calibration.is_nominal or file_kinematics in (None, "nominal"):
        return None
    return calibration


def model_for(pose_file, calibration=None, source=None):
    """The model an offline command computes a pose file in, and the sentence to say when it is not the file's.

    The rules are those ``run`` follows on an arm with that calibration
    (``runner.planning_model`` of the run/check work on issue 14), so that
    ``show`` and ``check`` solve as ``run`` would:

    ==========================  ==========================  =================================================
    file recorded in            ``calibration``             computed in
    ==========================  ==========================  =================================================
    nominal, v1, no header      none or a nominal table     nominal (no sentence)
    nominal, v1, no header      calibrated                  **nominal**: its poses are where the nominal model
                                                            puts the recorded joints (a sentence says so)
    calibrated C                the same checksums C        that calibration (no sentence; the recorded joints
                                                            are exact in it)
    calibrated C                other (or no) checksums     that calibration, re-solved so that the TCP goes to
                                                            the recorded poses (a sentence: not replayed)
    calibrated C                none or a nominal table     nominal, and a sentence: recorded in C, millimetres
                                                            off here, ``--calibration FILE`` gives exact results
    ==========================  ==========================  =================================================

    Parameters
    ----------
    pose_file : ur3dq.posefile.PoseFile
    calibration : str, os.PathLike or CalibratedRobot, optional
        ``--calibration FILE`` (read with the pose file's model; another
        model is refused) or a model already read.
    source : str, optional
        Where a model already read came from, for the sentence (its file).

    Returns
    -------
    (CalibratedRobot or None, str or None)
        The model (None: the nominal model, computed exactly as without
        calibration support) and one sentence for stderr (and
        ``kinematics_note`` in ``--json``), None where the file's model is
        the one used.

    Examples
    --------
    >>> from ur3dq import posefile
    >>> header = "# ur3dq poses v2\\n# robot: UR3\\n# kinematics: calibrated" + " 1a2b3c4d" * 6 + "\\n"
    >>> model, sentence = model_for(posefile.parse(header, path="a.ur3dq"))
    >>> model is None
    True
    >>> print(sentence)
    a.ur3dq was recorded in the calibrated model with checksums 1a2b3c4d 1a2b3c4d 1a2b3c4d 1a2b3c4d 1a2b3c4d 1a2b3c4d; it is computed here in the nominal UR3 model, which can be millimetres off (the recorded joints are not replayed): give --calibration FILE with that arm's calibration for exact results.
    """
    path = getattr(pose_file, "path", "the pose file")
    header = getattr(pose_file, "kinematics", None)
    robot = pose_file.robot
    model, source = None, None
    if isinstance(calibration, CalibratedRobot):
        model, source = calibration, source or "the given calibration"
        if model.robot is not robot:
            raise UsageError(f"the calibration is of a {model.robot.name}, but {path} holds poses of a "
                             f"{robot.name}.")
    elif calibration is not None:
        model = read_calibration(calibration, robot=robot, robot_source=str(path))
        source = os.fspath(calibration)
    given = None if model is None or model.is_nominal else model
    model = planned_model(header, given)
    if header in (None, "nominal"):
        if given is None:
            return None, None
        return None, (f"{path} holds poses in the nominal model (its header names no calibration), so they are "
                      f"computed in the nominal model as run would on that arm: the recorded joints replay as "
                      f"taught, and the calibration from {source} is not used (re-record the poses on the arm to "
                      f"store them in its calibrated model).")
    recorded = kinematics_words(header)
    if model is None:
        return None, (f"{path} was recorded in {recorded}; it is computed here in the nominal {robot.name} model, "
                      f"which can be millimetres off (the recorded joints are not replayed): give --calibration "
                      f"FILE with that arm's calibration for exact results.")
    if recorded_in_model(pose_file, model):
        return model, None
    return model, (f"{path} was recorded in {recorded}; its poses are re-solved in {model_words(model)} from "
                   f"{source}, so the TCP goes to the recorded poses (the recorded joints are not replayed).")
