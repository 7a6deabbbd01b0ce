"""``ur3dq status``: what the controller reports, and ur3dq's own kinematics beside it.

Read-only: it connects (``--host`` / ``UR3DQ_HOST``, or ``--sim``), reads
one fresh state message from the secondary interface (port 30002) and asks
the dashboard server (port 29999) for the controller software version
(``PolyscopeVersion``) and the program state (``programState``).  It sends
no URScript and no dashboard command that changes anything.

Decision: a robot that is protective-stopped, emergency-stopped, powered off
or idle is still *reported* with exit code 0, since showing that state is
what the command is for; ``--require-ready`` makes such a state exit 4 (for
scripts that gate a run on it).  A dashboard that does not answer leaves
the version and program state empty (with a note on stderr), exit code 0.

Units: people see joints in degrees, positions in mm and rotation vectors in
rad; JSON carries rad, m and mm with the unit in each key (docs/json.md).
The "FK difference" compares the controller's reported TCP pose with
ur3dq's nominal forward kinematics of the reported joints (with the
controller's active TCP offset): a few tenths of a mm on a calibrated real
arm, zero on the simulator.
"""

from __future__ import annotations

import json
import math
import sys

import click

from ur3dq.cli import COMMANDS
from ur3dq.cli.tables import WIDE_HELP
from ur3dq.errors import ConnectionFailure, RobotNotReady, UsageError

#: Dashboard requests made by ``status`` (all read-only).
DASHBOARD_QUERIES = {"controller_version": "PolyscopeVersion", "program_state": "programState"}


def _dashboard_value(reply):
    """The payload of a dashboard reply (text after a ``Word:`` prefix, if any).

    >>> _dashboard_value("URSoftware 3.4.5.100000 (Dec 12 2018)")
    'URSoftware 3.4.5.100000 (Dec 12 2018)'
    >>> _dashboard_value("Robotmode: RUNNING")
    'RUNNING'
    """
    head, sep, rest = reply.partition(":")
    if sep and head and " " not in head.strip():
        return rest.strip()
    return reply.strip()


def fk_comparison(joints, tcp_pose, tcp_offset, robot):
    """ur3dq's FK of ``joints`` beside the controller's ``tcp_pose``.

    Parameters
    ----------
    joints : array_like, shape (6,)
        Reported joints [rad].
    tcp_pose : array_like, shape (6,), or None
        Reported TCP pose ``x y z rx ry rz`` [m, rad].
    tcp_offset : array_like, shape (6,), or None
        The controller's active TCP offset [m, rad] (None: flange).
    robot : str or Robot

    Returns
    -------
    dict
        ``fk_tcp_pose_m_rad`` (6 floats), ``fk_position_difference_mm`` and
        ``fk_rotation_difference_deg`` (None when no pose is reported).

    Examples
    --------
    >>> from ur3dq.kinematics import forward_kinematics
    >>> q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
    >>> reported = forward_kinematics(q).to_pose_vector()
    >>> reported[0] += 0.001                        # the controller says 1 mm further along x
    >>> out = fk_comparison(q, reported, None, "UR3")
    >>> round(out["fk_position_difference_mm"], 9), round(out["fk_rotation_difference_deg"], 9)
    (1.0, 0.0)
    """
    import numpy as np

    from ur3dq.dualquat import DualQuaternion
    from ur3dq.kinematics import forward_kinematics, pose_error

    offset = None if tcp_offset is None else np.asarray(tcp_offset, dtype=float)
    mine = forward_kinematics(np.asarray(joints, dtype=float), robot=robot, tcp=offset)
    out = {"fk_tcp_pose_m_rad": [float(x) for x in mine.to_pose_vector()],
           "fk_position_difference_mm": None, "fk_rotation_difference_deg": None}
    if tcp_pose is not None:
        theirs = DualQuaternion.from_pose_vector(np.asarray(tcp_pose, dtype=float))
        dp, dr = pose_error(mine, theirs)
        out["fk_position_difference_mm"] = float(dp) * 1000.0
        out["fk_rotation_difference_deg"] = math.degrees(float(dr))
    return out


def calibration_comparison(joints, tcp_pose, tcp_offset, calibration):
    """The arm's calibration (KinematicsInfo) and the FK on it beside the controller's TCP pose.

    Returns ``{"calibration": {...}}`` as documented in docs/json.md
    (``status``'s ``calibration`` object): ``state`` ``"calibrated"``,
    ``"nominal"`` (the table is the nominal one) or ``"not reported"``; the
    checksums (8 hex digits each) and calibration_status; the model and the
    full DH table (``robot``, ``theta``, ``a``, ``d``, ``alpha``: the keys of
    a calibration file, :mod:`ur3dq.calibration_file`); the calibrated
    FK's difference from the controller's pose; and how far the nominal FK
    lies from the calibrated FK at these joints (what the nominal model gets
    wrong here).

    >>> from ur3dq.calibrated import fk_batch_calibrated, perturbed_calibration
    >>> from ur3dq.dualquat import dq_to_pose_vector
    >>> cal = perturbed_calibration("UR3", seed=1)
    >>> q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
    >>> reported = dq_to_pose_vector(fk_batch_calibrated([q], cal))[0]   # the controller reports its own FK
    >>> out = calibration_comparison(q, reported, None, cal)["calibration"]
    >>> out["state"], out["fk_position_difference_mm"] < 1e-6, 0.1 < out["nominal_vs_calibrated_mm"] < 10
    ('calibrated', True, True)
    """
    import numpy as np

    from ur3dq.calibrated import fk_batch_calibrated
    from ur3dq.dualquat import DualQuaternion
    from ur3dq.kinematics import forward_kinematics, pose_error

    if calibration is None:
        return {"calibration": {"state": "not reported", "checksums": None, "calibration_status": None,
                                "robot": None, "theta": None, "a": None, "d": None, "alpha": None,
                                "fk_position_difference_mm": None, "fk_rotation_difference_deg": None,
                                "nominal_vs_calibrated_mm": None, "nominal_vs_calibrated_deg": None}}
    q = np.asarray(joints, dtype=float).reshape(6)
    offset = None if tcp_offset is None or not np.any(tcp_offset) else np.asarray(tcp_offset, dtype=float)
    own = DualQuaternion.from_coefficients(fk_batch_calibrated(q[None, :], calibration, tcp=offset)[0])
    nominal = forward_kinematics(q, robot=calibration.robot, tcp=offset)
    dp_nom, dr_nom = pose_error(nominal, own)
    from ur3dq.calibration_file import calibration_dict

    table = calibration_dict(calibration)          # robot, theta, a, d, alpha, checksums, calibration_status
    out = {"state": "nominal" if calibration.is_nominal else "calibrated",
           "checksums": table["checksums"], "calibration_status": table["calibration_status"],
           "robot": table["robot"], "theta": table["theta"], "a": table["a"], "d": table["d"],
           "alpha": table["alpha"],
           "fk_position_difference_mm": None, "fk_rotation_difference_deg": None,
           "nominal_vs_calibrated_mm": float(dp_nom) * 1000.0,
           "nominal_vs_calibrated_deg": math.degrees(float(dr_nom))}
    if tcp_pose is not None:
        dp, dr = pose_error(own, DualQuaternion.from_pose_vector(np.asarray(tcp_pose, dtype=float)))
        out["fk_position_difference_mm"] = float(dp) * 1000.0
        out["fk_rotation_difference_deg"] = math.degrees(float(dr))
    return {"calibration": out}


def save_calibration_file(path, calibration, host):
    """Write the arm's calibration (``Link.calibration()``) to ``path``; the sentence that says what was saved.

    Refuses (:class:`~ur3dq.errors.UR3DQError`, exit code 1) when the
    controller sent no KinematicsInfo (``calibration`` None).
    """
    from ur3dq.calibration_file import model_words, write_calibration
    from ur3dq.errors import UR3DQError

    if calibration is None:
        raise UR3DQError(f"The controller at {host} sent no KinematicsInfo, so there is no calibration to save; "
                         f"{path} was not written.")
    write_calibration(path, calibration)
    saved = f"Saved the arm's calibration ({model_words(calibration)}) to {path}"
    if calibration.is_nominal:
        saved += ": the controller reports the nominal DH table"
    return saved + "."


def collect(link, robot=None):
    """Everything ``status`` shows, as the JSON-ready dict documented in docs/json.md.

    Reads one fresh state (ConnectionFailure when stale) and queries the
    dashboard; dashboard failures are recorded in ``dashboard_error``.
    The arm's model is checked as ``run`` checks it (the controller's own
    word, ``robot`` if given, and ur3dq's FK against the controller's TCP
    pose); a mismatch makes ``ready`` false, with ``model_problem`` saying
    why.  Simulation mode and (e-Series) Local control make ``ready`` false
    too.
    """
    from ur3dq.link.status import io_lists

    link.joints()            # raises ConnectionFailure when the data is stale
    st = link.status()
    problem = st.problem
    identity = link.identity()
    model_problem = None
    try:
        link.verify_model(robot, source="--robot" if robot is not None else None)
    except UsageError as exc:
        model_problem = str(exc).rstrip(".")
    if problem is None and model_problem is not None:
        problem = ("MODEL", model_problem)
    control_mode = link.control_mode()
    if problem is None and control_mode == "local":
        problem = ("LOCAL_CONTROL", "the pendant is in Local control, so the controller runs no program from ur3dq "
                                    "(reading and record work; switch to Remote Control at the top right to run)")
    if problem is None and not st.real_robot_enabled:
        problem = ("SIMULATION", "the controller is in simulation mode: the real arm would not move "
                                 "(ur3dq run asks for an explicit confirmation)")
    data = {
        "host": link.host,
        "robot": link.robot.name,
        "controller_model": identity.model,
        "model_sources": dict(identity.sources),
        "model_problem": model_problem,
        "control_mode": control_mode,
        "ports": {"state": link.ports.secondary, "realtime": link.realtime_port, "robot_messages":
                  link.ports.primary if link._primary is not None else None, "programs": link.ports.script},
        "real_robot_enabled": bool(st.real_robot_enabled),
        "reduced": bool(st.reduced),
        "speed_scaling": float(st.speed_scaling),
        "firmware": st.firmware,
        "controller_version": None,
        "robot_mode": st.robot_mode_name,
        "robot_mode_code": int(st.robot_mode),
        "safety_mode": st.safety_mode_name,
        "safety_mode_code": None if st.safety_mode is None else int(st.safety_mode),
        "program_state": None,
        "program_running": bool(st.program_running),
        "program_paused": bool(st.program_paused),
        "power_on": bool(st.power_on),
        "protective_stopped": bool(st.protective_stopped),
        "emergency_stopped": bool(st.emergency_stopped),
        "ready": problem is None,
        "problem": None if problem is None else problem[1],
        "joints_rad": [float(x) for x in st.joints],
        "joints_deg": [math.degrees(float(x)) for x in st.joints],
        "tcp_pose_m_rad": None if st.tcp_pose is None else [float(x) for x in st.tcp_pose],
        "tcp_offset_m_rad": None if st.tcp_offset is None else [float(x) for x in st.tcp_offset],
        "speed_fraction": float(st.speed_fraction),
        "digital_inputs": io_lists(st.digital_inputs),
        "digital_outputs": io_lists(st.digital_outputs),
        "data_age_s": float(st.data_age),
        "dashboard_error": None,
    }
    data.update(fk_comparison(st.joints, st.tcp_pose, st.tcp_offset, link.robot))
    data.update(calibration_comparison(st.joints, st.tcp_pose, st.tcp_offset, link.calibration()))
    errors = []
    for key, command in DASHBOARD_QUERIES.items():
        try:
            data[key] = _dashboard_value(link.dashboard(command))
        except ConnectionFailure as exc:
            errors.append(str(exc))
    if errors:
        data["dashboard_error"] = " ".join(errors)
    return data


def _table(data):
    from rich.markup import escape

    from ur3dq.cli.tables import FitTable
    from ur3dq.link.status import io_text

    def mm(values):
        return " ".join(f"{round(1000 * v, 2) + 0.0:.2f}" for v in values[:3])

    def rv(values):
        return " ".join(f"{round(v, 4) + 0.0:.4f}" for v in values[3:])

    state_style = "green" if data["ready"] else "red"
    table = FitTable(title=escape(f"{data['robot']} at {data['host']}"), show_header=False)
    table.add_column("what", style="bold", wrap=True)
    table.add_column("value", wrap=True)       # values wrap at spaces: no number is cut
    table.add_row("controller software", escape(data["controller_version"] or "(dashboard did not answer)"))
    table.add_row("firmware family", escape(data["firmware"]))
    said = ", ".join(f"{k}: {v}" for k, v in data["model_sources"].items()) or "the controller did not say"
    model = data["controller_model"] or "unknown"
    table.add_row("arm model", escape(f"{model} ({said})"))
    control = {"remote": "[green]Remote Control[/]", "n/a": "n/a (CB3)",
               "local": "[yellow]Local: ur3dq can read and record, not run; switch to Remote Control to run[/]",
               "unknown": "unknown (PolyScope below 5.6 does not say)"}[data["control_mode"]]
    table.add_row("control mode", control)
    ports = data["ports"]
    table.add_row("ports read", escape(f"state {ports['state']}, real-time {ports['realtime'] or 'none (10 Hz only)'}, "
                                       f"robot messages {ports['robot_messages'] or 'none'}; programs go to "
                                       f"{ports['programs']}"))
    table.add_row("real robot", "[green]yes[/]" if data["real_robot_enabled"]
                  else "[yellow]no: simulation mode, the arm will not move[/]")
    table.add_row("robot mode", f"[{state_style}]{data['robot_mode']}[/] ({data['robot_mode_code']})")
    table.add_row("safety mode", f"[{state_style}]{data['safety_mode']}[/] ({data['safety_mode_code']})")
    program = "running" if data["program_running"] else "paused" if data["program_paused"] else "not running"
    if data["program_state"]:
        program += f" (dashboard: {data['program_state']})"
    table.add_row("program", escape(program))
    table.add_row("ready to move", "[green]yes[/]" if data["ready"] else f"[red]no[/]: {escape(data['problem'])}")
    table.add_row(escape("joints [deg]"), " ".join(f"{v:.2f}" for v in data["joints_deg"]))
    pose = data["tcp_pose_m_rad"]
    table.add_row(escape("TCP position [mm]"), "(not reported)" if pose is None else mm(pose))
    table.add_row(escape("TCP rotation vector [rad]"), "(not reported)" if pose is None else rv(pose))
    fk = data["fk_tcp_pose_m_rad"]
    table.add_row(escape("ur3dq FK position [mm]"), mm(fk))
    table.add_row(escape("ur3dq FK rotation vector [rad]"), rv(fk))
    if data["fk_position_difference_mm"] is not None:
        table.add_row("FK − controller", f"{data['fk_position_difference_mm']:.3f} mm, "
                                         f"{data['fk_rotation_difference_deg']:.4f}°")
    cal = data["calibration"]
    if cal["state"] == "not reported":
        table.add_row("calibration", "(not reported: no KinematicsInfo)")
    else:
        checks = "" if cal["checksums"] is None else ", checksums " + "-".join(cal["checksums"])
        table.add_row("calibration", escape(f"{cal['state']} (KinematicsInfo status {cal['calibration_status']}"
                                            f"{checks})"))
        if cal["state"] == "calibrated":
            if cal["fk_position_difference_mm"] is not None:
                table.add_row("calibrated FK − controller", f"{cal['fk_position_difference_mm']:.6f} mm, "
                                                            f"{cal['fk_rotation_difference_deg']:.6f}°")
            table.add_row("nominal − calibrated FK", f"{cal['nominal_vs_calibrated_mm']:.3f} mm, "
                                                     f"{cal['nominal_vs_calibrated_deg']:.4f}° at these joints")
    if data["tcp_offset_m_rad"] is not None and any(data["tcp_offset_m_rad"]):
        table.add_row(escape("active TCP offset [mm, rad]"),
                      mm(data["tcp_offset_m_rad"]) + " / " + rv(data["tcp_offset_m_rad"]))
    table.add_row("speed slider", f"{100 * data['speed_fraction']:.0f} %")
    if data["speed_scaling"] < 1.0 or data["reduced"]:
        why = " (REDUCED mode)" if data["reduced"] else ""
        table.add_row("controller speed scaling", f"{100 * data['speed_scaling']:.0f} %{why}")
    for key in ("inputs", "outputs"):
        table.add_row(f"digital {key}", escape(io_text(data[f"digital_{key}"])))
    table.add_row(escape("data age [s]"), f"{data['data_age_s']:.2f}")
    return table


@click.command(short_help=COMMANDS["status"][1])
@click.option("--json", "as_json", is_flag=True, help="Print the status as JSON on stdout.")
@click.option("--require-ready", is_flag=True,
              help="Exit 4 when the robot cannot move now (stopped, powered off, not RUNNING, paused).")
@click.option("--wide", is_flag=True, help=WIDE_HELP)
@click.option("--save-calibration", "save_calibration", metavar="FILE", type=click.Path(dir_okay=False),
              default=None,
              help="Also write the arm's calibration (KinematicsInfo: the full DH table and its checksums) to "
                   "FILE as JSON, for the --calibration FILE option of the offline commands.")
@click.pass_context
def status(ctx, as_json, require_ready, wide, save_calibration):
    """Connect and show the robot's state, read-only.

    Shows the robot mode, safety mode, program state, the controller's
    software version (dashboard PolyscopeVersion), the joints (deg), the
    TCP pose (mm, rotation vector in rad), and ur3dq's own forward
    kinematics of the current joints beside the controller's pose with the
    difference in mm (a check of the model and of the arm's calibration).
    The arm's factory calibration (KinematicsInfo: its checksums and
    status) follows, with ur3dq's FK on that calibrated table beside the
    controller's pose (zero up to rounding on a calibrated arm) and how far
    the nominal model is from it at these joints.

    It also shows which arm the controller says it is (dashboard, the
    state stream's configuration and kinematics data) and whether that
    agrees with ur3dq's model, whether the controller is in simulation
    mode (the arm would not move), and the controller's own speed scaling
    (REDUCED mode).

    A protective stop, emergency stop, powered-off robot or a model
    mismatch is reported with exit code 0 (use --require-ready to get exit
    code 4 instead).  Nothing is sent that changes the robot's state.

    --save-calibration FILE writes the arm's calibration as JSON (an
    existing FILE is replaced only if it is a calibration file); it is
    refused when the controller sends no KinematicsInfo.

    \b
    Examples:
      ur3dq --sim status
      ur3dq --host 192.168.1.10 status --json
      ur3dq --host 192.168.1.10 status --save-calibration arm.json
    """
    from rich.console import Console

    from ur3dq.cli import Session
    from ur3dq.cli.tables import console_width
    from ur3dq.session import connect_from_session

    from ur3dq.cli.robot import _explicit_robot

    session = ctx.obj if ctx.obj is not None else Session()
    robot = _explicit_robot(ctx)
    with connect_from_session(session, robot=robot, verify=False) as link:
        data = collect(link, robot)
        calibration = link.calibration()
    if as_json:
        click.echo(json.dumps(data, indent=2))
    else:
        _table(data).print(Console(highlight=False, width=console_width(sys.stdout, 120)), wide=wide)
    err = Console(stderr=True, highlight=False, soft_wrap=True)
    if data["dashboard_error"]:
        err.print(f"Note: {data['dashboard_error']}", markup=False)
    if save_calibration is not None:
        err.print(save_calibration_file(save_calibration, calibration, data["host"]), markup=False)
    if require_ready and not data["ready"]:
        raise RobotNotReady(f"The robot is not ready: {data['problem']} "
                            f"(robot mode {data['robot_mode']}, safety mode {data['safety_mode']}).",
                            state=data["robot_mode"] if data["safety_mode"] == "NORMAL" else data["safety_mode"])
    return 0
