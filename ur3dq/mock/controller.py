"""MockController: a simulated UR controller on one loopback address.

Usage::

    from ur3dq.mock import MockController
    with MockController(host="127.0.0.2", robot="UR3", firmware="3.4") as mock:
        robot = urx.URRobot("127.0.0.2")        # the unmodified urx 0.11.0
        robot.movej([0, -1.2, 0, -1.5, 0, 0], acc=1, vel=1)
        assert mock.received_programs[-1].text.startswith("movej(")
        robot.close()                           # close clients before the mock

It binds the real port numbers (30001, 30002, 30003, 30004, 29999; e-Series
flavours also the read-only 30011, 30012, 30013) on ``host``
(loopback only unless ``allow_remote=True``), streams RobotState / RT
packets (``ur3dq.mock.protocol``) and RTDE (``ur3dq.mock.rtde``, wired up in
``ur3dq.mock.rtde_port``: outputs from the same state, inputs acting on the
speed slider and digital outputs) through one I/O thread
(``ur3dq.mock.server``), answers the dashboard (``ur3dq.mock.dashboard``)
and hands every received URScript program to the simulated arm
(``ur3dq.mock.machine.Machine``).  Units: radians, metres, seconds.

State a client sees (:attr:`robot_mode`, :attr:`safety_mode`, :attr:`joints`,
``program_running``) follows ``/work/shared/docs/ur-controller-protocol.md`` §7.

Faults (Python API; ``ur3dq sim --fault`` maps onto these):

- :meth:`protective_stop` now, or ``after_motion_start`` seconds after the
  next motion starts; robot mode stays RUNNING, safety mode
  PROTECTIVE_STOP, the arm stops at once.  Cleared by the dashboard's
  ``unlock protective stop`` (not before ``protective_unlock_delay``, 5 s)
  or by :meth:`clear_protective_stop` (tests).
- :meth:`emergency_stop`: the arm stops, safety mode ROBOT_EMERGENCY_STOP,
  robot mode POWER_OFF; :meth:`release_emergency_stop` leaves it powered
  off (``power on`` + ``brake release`` on the dashboard bring it back).
- :meth:`drop_connections`, :meth:`freeze_stream` (stale repeats or
  silence; ``streams="state"`` only the 10 Hz RobotState of 30001/30002,
  ``"realtime"`` only 30003 and RTDE) / :meth:`unfreeze_stream`, :meth:`fragment_writes`,
  :meth:`slow_writes`, and ``power="off"|"idle"`` at construction.
- :meth:`stall` (now or ``after_motion_start``) / :meth:`unstall`: the arm
  freezes where it is while the program keeps running and the streams go
  on (timestamps advance); ``stopj`` still ends the program.

Not an ideal robot (each off by default; constructor parameters and setters):

- ``joint_noise`` σ / :meth:`set_joint_noise`: white Gaussian noise on the
  reported actual joints (JointData, RT packets; fresh per message and per
  joint, also at rest) and σ/0.008·0.1 on the reported actual joint speeds;
  the reported TCP pose is the FK of the noisy joints.  The arm, its target
  joints (``q_target``), :attr:`joints` and what a program reads stay exact.
- ``program_start_latency``: a program received on 30001–30003 starts that
  many seconds after it arrived (a separate thread schedules it; the I/O
  thread never waits).  Until then nothing changes; a main program arriving
  meanwhile replaces the pending one (``sec`` programs queue beside it); a
  dashboard ``stop``, power off and safety stops cancel pending programs.
  :attr:`pending_programs` lists them.
- ``real_robot=False`` / :meth:`set_real_robot`: PolyScope's simulation
  mode, isRealRobotEnabled false; the simulated arm moves as usual.
- :meth:`set_reduced`: safety mode REDUCED (MasterboardData safetyMode 2,
  inReducedMode 1, RT safety mode 2, dashboard ``safetymode``), the program
  goes on with no joint faster than ``reduced_joint_speed`` (default half
  the model's maximum speeds **[decision]**): motion time is scaled by
  ``min(1, R_i / (slider·peak_i))`` of the running motion at once
  (``ur3dq.mock.machine``), so slower moves are not slowed; leaving restores
  full speed at once.  RobotModeData.speedScaling (and the RT speed
  scaling) report that factor alone, targetSpeedFraction the slider: the
  arm runs at their product, the convention of UR's ROS driver
  (``speed_scaling × target_speed_fraction``) **[decision]**.
- :meth:`set_speed_slider` acts on the running motion at once (motion
  time), not only on later moves.
- Operator program: ``load <file>.urp`` + ``play`` on the dashboard (or
  :meth:`play_operator_program`) runs ``movej(a=1.4, v=1.05)`` between the
  points of ``operator_program`` in a loop; ``pause`` decelerates and holds
  (isProgramPaused, ``PAUSED <name>``, RT program state 3 while it
  decelerates, then 4), ``play`` resumes towards the point it was heading
  for, ``stop`` stops.  A URScript main program arriving on 30001–30003
  while it plays or is paused aborts it (:attr:`operator_program_aborted`
  counts, event ``operator_program_aborted``).
- ``paused_while_idle`` / :meth:`set_paused_while_idle`: python-urx #30, a
  CB3 reporting isProgramPaused true while nothing runs; the dashboard's
  ``programState`` still says ``STOPPED <name>``.
- :attr:`bytes_received`: ``{port: bytes}`` received on 30001, 30002, 30003
  and 29999 (30004 from its first byte on), counted as they arrive (before framing).

Control mode (e-Series flavours; ``/work/shared/docs/rtde-and-modes.md`` §4.2):
``remote_control=True`` (default) or False at construction,
:meth:`set_remote_control` later, :attr:`remote_control` to read it.

- Local control: a script arriving on 30001, 30002 or 30003 is not run and
  that connection is closed, as UR documents ("it is not allowed to receive
  URScript commands and connection to port 30001, 30002 and 30003 will be
  lost").  On 30001 the mock first sends that client the ERROR_CODE robot
  message C210 "primary interface is read-only" (ur_client_library
  ``primary_client.cpp`` treats C210 as exactly this), then closes with a
  FIN once it is flushed; 30002 and 30003 carry no robot messages and are
  reset (RST: urx 0.11.0 busy-loops on an EOF).
- A connection accepted in local control stays read-only after a switch
  to remote control (ur_client_library ``primary_client.h``: "the
  connection remains read-only … reconnecting will result in a read-write
  primary interface connection"); the same holds for a dashboard
  connection (the reported refusal text asks to "reconnect to port 29999").
- The read-only ports 30011, 30012, 30013 stream exactly what 30001, 30002,
  30003 stream, in both modes, and never run a script: it is counted in
  :attr:`refused_programs`, on 30011 answered with C210, and the connection
  stays open **[decision]**: UR lists these ports for monitoring in both
  modes, so a monitor must survive a stray script.
- The dashboard: ``is in remote control`` answers ``true``/``false`` (5.6+);
  the commands that need remote control answer
  :data:`ur3dq.mock.dashboard.NOT_IN_REMOTE_CONTROL` and do nothing.
- CB3 flavours have no control mode: ``remote_control=False`` and
  ``set_remote_control(False)`` raise ValueError, :attr:`remote_control`
  is always True.

Digital I/O (the cell around the arm): one mask each for outputs and
inputs, bits 0-7 standard, 8-15 configurable, 16-17 tool, reported alike in
MasterboardData (digitalInputBits / digitalOutputBits), the real-time packet
and RTDE (``actual_digital_input_bits`` / ``actual_digital_output_bits``).
Outputs are set by programs (``set_standard_digital_out`` and kin, urx's
``digital_out[n]=``) and RTDE inputs; :meth:`set_digital_input` is the world
outside setting an input (a test, ``ur3dq sim --input``): the state streams
report it from their next message on and a program reads it
(``get_standard_digital_in(n)``, ``get_tool_digital_in(n)``, ...) from its
next statement on.  :attr:`digital_outputs` and :attr:`digital_inputs` read
the current values.  The I/O and the outputs' values survive
:meth:`set_joints` and a stop/start of the mock **[decision]**.

Recording for tests: :attr:`received_programs` (``ReceivedProgram(port,
text, time, client)``, the programs accepted to run),
:attr:`refused_programs` (``RefusedProgram(port, text, time, client,
reason)``, scripts not run: local control or a read-only port),
:attr:`received_dashboard` (request lines),
:attr:`sent_messages` (``(kind, text)`` robot messages put on 30001),
:attr:`events`; :meth:`wait_for` polls a condition with a deadline.

:attr:`events` holds the last 2000 ``(time.time(), kind, info)`` in the order
they happened (``on_event(kind, info)`` is called with each as well).
Kinds: ``listening``, ``stopped``; ``connect`` / ``disconnect`` (``port``,
``peer``, ``client``; a disconnect also ``how``: ``"eof"``, ``"reset"``,
``"dropped"`` or ``"closed"``); ``program`` (``port``, ``text``, ``client``),
``program_refused`` (… ``reason``), ``program_pending`` /
``program_replaced`` / ``program_cancelled`` (start latency);
``program_running`` (``running``); ``program_state`` / ``operator_program_aborted``
(the ``.urp``); ``message`` (``kind``, ``text``: robot messages on 30001);
``dashboard`` (``command``, ``reply``); ``robot_mode`` / ``safety_mode``
(``old``, ``new``); ``fault``; ``rtde_inputs``; ``joints``, ``joint_noise``,
``remote_control``, ``real_robot``, ``reduced`` (test helpers and settings).
Cell events carry ``time``, **controller time** (seconds since :meth:`start`,
the clock of RobotModeData's timestamp), exactly when it happened in the
simulated arm's time line (not when it was recorded), so a test can order
them and compare them with state messages:

- ``digital_output``: an output *changed* (a write of the value it has
  already is none); ``kind`` ``"standard"`` / ``"configurable"`` / ``"tool"``,
  ``number`` within that kind, ``value`` (bool), ``source`` (``"program"``,
  ``"rtde"``), ``time``;
- ``digital_input``: an input changed (:meth:`set_digital_input`); the same
  keys, ``source`` ``"outside"``;
- ``motion_started``: the arm leaves rest (``joints`` where it starts,
  ``time``);
- ``motion_ended``: the arm is at rest again (``joints`` where it stands,
  ``time`` = the motion's planned end), recorded before anything the program
  does after that move, so "the output was set only after the arm was at
  rest at its pose" is: the ``digital_output`` event comes after a
  ``motion_ended`` whose ``joints`` are the pose and with no
  ``motion_started`` between them.  A stop ramp that replaces a running move
  is part of the same motion; a stall is not its end.

Decisions where the protocol document says *[unconfirmed]*:

- Power sequence: ``power on`` from POWER_OFF goes BOOTING → POWER_ON →
  IDLE over ``power_on_time`` (0.4 s, split evenly); ``brake release``
  from IDLE reaches RUNNING after ``brake_release_time`` (0.2 s); from
  POWER_OFF it does both.  Joint modes: 239 (off, booting), 255 (powered,
  idle), 253 (running).
- Emergency stop powers the arm off (robot mode POWER_OFF).
- Robot messages on 30001: KEY ``PROGRAM_XXX_STARTED`` / ``_STOPPED`` with
  the ``def`` name when a named program starts / stops running (single-line
  programs have none), TEXT for ``textmsg``, RUNTIME_EXCEPTION for errors,
  SAFETY_MODE on protective and emergency stops.
- ``set_joints`` (a test helper, not a controller feature) replaces the
  simulated arm, so the active TCP and payload go back to zero.
- Reported TCP poses: while the arm stands exactly where a Cartesian target
  put it, the pose vector as commanded (the machine's ``pose_hint``), so a
  client sees its own rotation-vector representation back; otherwise FK
  with the rotation vector kept continuous (of the equivalent ``θ·k`` and
  ``(θ − 2π)·k`` the one nearer to the previous report).
- RobotModeData timestamp: the time of the machine sample it reports (µs
  since start).
"""

from __future__ import annotations

import math
import queue
import re
import threading
import time
from collections import deque
from dataclasses import dataclass

from . import protocol as P
from .dashboard import GREETING, Dashboard
from .rtde_port import RtdePort
from .server import (
    DASHBOARD, MAX_LINE, PORTS, PRIMARY, PRIMARY_PORTS, PRIMARY_RO, READ_ONLY_PORTS, REALTIME, REALTIME_RO, RT_PORTS,
    RTDE, SECONDARY, SECONDARY_RO, Server, is_loopback,
)

DEFAULT_JOINTS = (0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0)
JOB_WAIT = 0.05        # s a state message waits for just-received programs to be submitted
SAMPLE_WAIT = 0.03     # s the I/O thread waits for a fresh machine sample before using the last one
POWER_STATES = ("on", "idle", "off")
#: ports of each stream group of :meth:`MockController.freeze_stream`
STREAM_GROUPS = {"all": (PRIMARY, SECONDARY, REALTIME, RTDE, PRIMARY_RO, SECONDARY_RO, REALTIME_RO),
                 "state": (PRIMARY, SECONDARY, PRIMARY_RO, SECONDARY_RO),
                 "realtime": (REALTIME, REALTIME_RO, RTDE)}


@dataclass(frozen=True)
class ReceivedProgram:
    """One URScript program as the mock framed it."""

    port: int
    text: str
    time: float
    client: int


#: why a script was not run (``RefusedProgram.reason``)
REFUSED_LOCAL, REFUSED_READ_ONLY_PORT = "local control", "read-only port"


@dataclass(frozen=True)
class RefusedProgram:
    """A URScript program the mock framed but did not run (local control, read-only port)."""

    port: int
    text: str
    time: float
    client: int
    reason: str


class MockController:
    """A simulated UR controller; see the module docstring.

    Parameters
    ----------
    host : str
        Address to bind (loopback; give each instance its own 127.x.y.z).
    robot : str or ur3dq.robots.Robot
        Model, default ``"UR3"``.
    joints : sequence of 6 float, optional
        Initial joint angles [rad]; default ``(0, -π/2, 0, -π/2, 0, 0)``.
    firmware : {"3.4", "3.15", "5.4", "5.x"}
        Emulated software (wire layout, see ``ur3dq.mock.protocol``).
    power : {"on", "idle", "off"}
        Initial state: RUNNING, IDLE (powered, brakes on) or POWER_OFF.
    remote_control : bool
        e-Series control mode: True remote (default), False local (see the
        module docstring, "Control mode").  CB3 flavours accept only True.
    calibration : dict or ur3dq.calibrated.CalibratedRobot, optional
        The arm's factory calibration: ``{"theta": [6], "a": [6], "d": [6],
        "alpha": [6]}``, the full calibrated DH table as KinematicsInfo
        carries it (:func:`ur3dq.calibrated.perturbed_calibration` makes
        realistic ones).  KinematicsInfo then reports it (checksums,
        status 2), and the TCP pose of CartesianInfo, the real-time stream,
        RTDE, ``get_actual_tcp_pose`` and ``get_forward_kin`` is its forward
        kinematics, as on a real controller; ``get_inverse_kin`` and a
        ``movej``/``movel`` to a pose solve in it too.  Not modelled: the
        path between the ends of ``movel``/``movep`` is interpolated in the
        nominal model (a line bent by the calibration's variation along it,
        micrometres), while the ends are exact.  Default: nominal.

    Real-cell properties (all off by default; see the module docstring,
    "Not an ideal robot"):

    joint_noise : float
        σ [rad] of white Gaussian noise on the *reported* actual joints
        (``q_actual`` of JointData and RT packets), fresh in every message;
        the reported actual joint speeds get σ_qd = ``joint_noise / 0.008 *
        0.1`` rad/s (what a filtered 125 Hz differentiator shows: a plain
        difference of two noisy 8 ms samples would give √2·σ/0.008, a
        low-pass filter with ~10 % of that bandwidth leaves roughly a tenth
        of it **[decision]**).  The TCP pose (CartesianInfo, RT) is the FK of
        the noisy joints.  ``q_target``, the arm itself and :attr:`joints`
        stay exact.
    noise_seed : int, optional
        Seed of the noise generator (reproducible runs).
    program_start_latency : float
        Seconds between a program's arrival on 30001–30003 and its start.
    real_robot : bool
        False is PolyScope's simulation mode: isRealRobotEnabled false, the
        simulated arm moves and is reported as usual.
    reduced_joint_speed : sequence of 6 float, optional
        Joint speed limits [rad/s] of reduced mode (:meth:`set_reduced`);
        default half the model's maximum joint speeds **[decision]**.
    operator_program : sequence of joint vectors, optional
        What a ``.urp`` loaded on the dashboard does when played: ``movej``
        (a=1.4, v=1.05) from point to point in a loop; default the initial
        joints and the initial joints + (0.3, 0, 0, 0, 0, 0.3).
    paused_while_idle : bool
        The CB3 quirk of python-urx #30: RobotModeData.isProgramPaused true
        while nothing runs.
    """

    def __init__(self, host="127.0.0.1", robot="UR3", joints=None, firmware="3.4", power="on", *,
                 programs=("/programs/default.urp",), power_on_time=0.4, brake_release_time=0.2,
                 protective_unlock_delay=5.0, allow_remote=False, on_event=None, clock=time.monotonic,
                 joint_noise=0.0, noise_seed=None, program_start_latency=0.0, real_robot=True,
                 reduced_joint_speed=None, operator_program=None, paused_while_idle=False, remote_control=True,
                 calibration=None):
        import numpy as np

        from ur3dq.robots import get_robot

        if not allow_remote and not is_loopback(host):
            raise ValueError(f"the mock controller binds loopback addresses only, not {host!r} "
                             "(pass allow_remote=True to bind another address)")
        if power not in POWER_STATES:
            raise ValueError(f"power must be one of {', '.join(POWER_STATES)}, not {power!r}")
        self.host = host
        self.robot = get_robot(robot)
        self.firmware = P.get_firmware(firmware)
        self._remote_control = _control_mode(remote_control, self.firmware)
        self.calibration = _calibration(calibration, self.robot)
        self._robot_info = P.RobotInfo.from_robot(self.robot, self.calibration)
        q = DEFAULT_JOINTS if joints is None else tuple(float(x) for x in joints)
        if len(q) != 6 or not all(math.isfinite(x) for x in q):
            raise ValueError(f"joints must be 6 finite numbers, got {joints!r}")
        self._initial_joints = q
        self._joint_noise = _sigma(joint_noise)
        self._rng = np.random.default_rng(noise_seed)
        self._rng_lock = threading.Lock()
        latency = float(program_start_latency)
        if not (latency >= 0 and math.isfinite(latency)):
            raise ValueError(f"program_start_latency must be >= 0 seconds, got {program_start_latency!r}")
        self.program_start_latency = latency
        self._real_robot = bool(real_robot)
        if reduced_joint_speed is None:
            reduced = tuple(0.5 * float(v) for v in self.robot.max_joint_speed)
        else:
            reduced = tuple(float(v) for v in reduced_joint_speed)
            if len(reduced) != 6 or not all(v > 0 and math.isfinite(v) for v in reduced):
                raise ValueError(f"reduced_joint_speed must be 6 positive numbers, got {reduced_joint_speed!r}")
        self.reduced_joint_speed = reduced
        if operator_program is None:
            points = [q, tuple(a + b for a, b in zip(q, (0.3, 0, 0, 0, 0, 0.3)))]
        else:
            points = [tuple(float(x) for x in p) for p in operator_program]
            if not points or not all(len(p) == 6 and all(math.isfinite(x) for x in p) for p in points):
                raise ValueError("operator_program must be a list of joint vectors of 6 finite numbers")
        self.operator_program = points
        self._paused_while_idle = bool(paused_while_idle)
        self.programs = [str(p) for p in programs]
        self.power_on_time = float(power_on_time)
        self.brake_release_time = float(brake_release_time)
        self.protective_unlock_delay = float(protective_unlock_delay)
        self.on_event = on_event
        self._clock = clock
        self._lock = threading.RLock()

        # modes
        self._robot_mode = {"on": P.MODE_RUNNING, "idle": P.MODE_IDLE, "off": P.MODE_POWER_OFF}[power]
        self._safety_mode = P.SAFETY_NORMAL
        self._estop = False
        self._pstop = False
        self._pstop_time = None
        self._steps: list = []           # scheduled (time, robot_mode) transitions
        self._armed: list = []           # [delay, motion start time, name, action, args]
        self._speed_fraction = 1.0
        self._reduced = False
        self._stalled = False
        self._din = 0                    # input bits (the world outside sets them: set_digital_input)
        self._dout_kept = 0              # output bits while no machine runs (kept across machines)
        self._io_lock = threading.Lock()
        self.loaded_program = None
        self._urp_state = "STOPPED"
        self._urp_heading = None         # joint target of the move a pause interrupted
        self._urp_jobs = 0               # operator-program jobs queued for the executor
        self._urp_seq = -1
        self.operator_program_aborted = 0

        # streams
        self._t0 = None
        self._frozen = None              # None, or some of {"state": bytes, "rt": bytes, "rtde": (frame, extra)}
        self._rtde = RtdePort(self)
        self._rt_time = 0.0
        self._pose_cache = None
        self._rotvec_prev = None
        self._was_running = False
        self._started_name = None
        self._started_seq = -1
        self._held = None                # robot messages held back while a program is submitted
        self._held_thread = None

        # recording
        self.received_programs: list[ReceivedProgram] = []
        self.refused_programs: list[RefusedProgram] = []
        self.received_dashboard: list[str] = []
        self.sent_messages: list[tuple[str, str]] = []
        self.dashboard_log: list[str] = []
        self.events: deque = deque(maxlen=2000)
        self.bytes_received: dict[int, int] = {PRIMARY: 0, SECONDARY: 0, REALTIME: 0, DASHBOARD: 0}
        self._delayed: list = []         # programs waiting out program_start_latency: [due, text, secondary]
        self._delay_cond = threading.Condition()
        self._delayer = None

        self._machine = None
        self._server = None
        self._dashboard = Dashboard(self)
        self._jobs: queue.SimpleQueue | None = None
        self._executor = None
        self._pending_jobs = 0
        self._jobs_cond = threading.Condition()
        self._sampler = None
        self._latest = None
        self._sample_seq = 0
        self._sample_cond = threading.Condition()
        self._sample_req = threading.Event()
        self._workers_stop = threading.Event()

    # ------------------------------------------------------------------
    # life cycle
    def start(self):
        """Bind the four ports and start streaming. Raises OSError if a port is taken."""
        if self._server is not None:
            return self
        self._t0 = self._clock()
        self._machine = self._new_machine(self._initial_joints)
        self._latest = self._machine.sample()
        self._workers_stop.clear()
        self._jobs = queue.SimpleQueue()
        self._executor = threading.Thread(target=self._run_jobs, args=(self._jobs,),
                                          name=f"ur3dq-mock-exec-{self.host}", daemon=True)
        self._executor.start()
        self._sampler = threading.Thread(target=self._run_sampler, name=f"ur3dq-mock-sampler-{self.host}",
                                         daemon=True)
        self._sampler.start()
        self._delayer = threading.Thread(target=self._run_delayer, name=f"ur3dq-mock-delay-{self.host}",
                                         daemon=True)
        self._delayer.start()
        ports = PORTS + READ_ONLY_PORTS if self.firmware.eseries else PORTS
        server = Server(self.host, self, rt_period=self.firmware.rt_period, ports=ports)
        try:
            server.start()
        except OSError:
            self._shutdown_workers(1.0)
            raise
        self._server = server
        self._emit("listening", host=self.host, firmware=self.firmware.name, robot=self.robot.name)
        return self

    def stop(self, timeout: float = 1.0):
        """Close every socket and stop every thread (within ``timeout`` seconds)."""
        deadline = time.monotonic() + timeout
        server, self._server = self._server, None
        if server is not None:
            server.stop(max(0.05, deadline - time.monotonic()))
        self._shutdown_workers(max(0.05, deadline - time.monotonic()))
        if server is not None:
            self._emit("stopped")

    def _shutdown_workers(self, timeout):
        deadline = time.monotonic() + timeout
        self._workers_stop.set()
        self._sample_req.set()
        with self._delay_cond:
            self._delayed = []
            self._delay_cond.notify_all()
        if self._jobs is not None:
            self._jobs.put(None)
        for attr in ("_executor", "_sampler", "_delayer"):
            thread = getattr(self, attr)
            if thread is not None:
                thread.join(max(0.0, deadline - time.monotonic()))
                setattr(self, attr, None)
        self._jobs = None
        machine, self._machine = self._machine, None
        if machine is not None:
            last = machine.sample()
            self._initial_joints = tuple(last.q_actual)
            self._dout_kept = int(last.digital_out)
            machine.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @property
    def running(self) -> bool:
        """True between start() and stop()."""
        return self._server is not None

    def _new_machine(self, joints):
        from .machine import Machine

        m = Machine(self.robot, joints, clock=self._clock, on_message=self._on_machine_message,
                    can_move=self._can_move, on_event=self._on_machine_event, digital_out=self._dout_kept,
                    digital_in=self._din, calibration=self.calibration)
        m.set_speed_fraction(self._speed_fraction)
        if self._reduced:
            m.set_reduced(self.reduced_joint_speed)
        if self._stalled:
            m.stall(True)
        return m

    # ------------------------------------------------------------------
    # state seen by clients
    @property
    def robot_mode(self) -> int:
        """RobotModeData.robotMode (7 RUNNING, 5 IDLE, 3 POWER_OFF, ...)."""
        return self._robot_mode

    @property
    def robot_mode_name(self) -> str:
        return P.ROBOT_MODES.get(self._robot_mode, str(self._robot_mode))

    @property
    def safety_mode(self) -> int:
        """MasterboardData.safetyMode (1 NORMAL, 3 PROTECTIVE_STOP, 7 ROBOT_EMERGENCY_STOP, ...)."""
        return self._safety_mode

    @property
    def safety_mode_name(self) -> str:
        return P.SAFETY_MODES.get(self._safety_mode, str(self._safety_mode))

    @property
    def is_protective_stopped(self) -> bool:
        return self._pstop

    @property
    def is_emergency_stopped(self) -> bool:
        return self._estop

    @property
    def power_on(self) -> bool:
        return self._robot_mode in (P.MODE_POWER_ON, P.MODE_IDLE, P.MODE_RUNNING)

    def sample(self):
        """The simulated arm's current ``MachineSample`` (None when stopped)."""
        m = self._machine
        return m.sample() if m is not None else None

    @property
    def joints(self) -> tuple:
        """Current actual joint angles [rad] (6-tuple)."""
        s = self.sample()
        return tuple(s.q_actual) if s is not None else self._initial_joints

    @property
    def program_running(self) -> bool:
        """What RobotModeData.isProgramRunning reports now."""
        return self._any_program_running()

    def state(self) -> dict:
        """A plain summary (for people and the ``sim`` command)."""
        s = self.sample()
        return {
            "robot_mode": self.robot_mode_name, "safety_mode": self.safety_mode_name,
            "program_running": self.program_running,
            "joints": self.joints, "tcp": tuple(s.tcp) if s is not None else P.ZERO6,
            "speed_fraction": self._speed_fraction,
            "speed_scaling": float(s.speed_scaling) if s is not None else self._speed_fraction,
            "real_robot": self._real_robot, "reduced": self._reduced, "stalled": self._stalled,
            "operator_program": self._urp_state, "joint_noise": self._joint_noise,
        }

    def _can_move(self) -> bool:
        return (self._robot_mode == P.MODE_RUNNING and self._safety_mode in (1, 2)
                and not self._estop and not self._pstop)

    def _any_program_running(self) -> bool:
        s = self._fresh_sample()
        return bool(s is not None and s.program_running) or self._urp_state == "PLAYING"

    # ------------------------------------------------------------------
    # test and demo helpers
    def wait_for(self, predicate, timeout: float = 5.0, interval: float = 0.01):
        """Poll ``predicate()`` until it is truthy or ``timeout`` passes; return its last value."""
        deadline = time.monotonic() + timeout
        while True:
            value = predicate()
            if value or time.monotonic() >= deadline:
                return value
            time.sleep(interval)

    def programs_on(self, port=None) -> list[str]:
        """Texts of the received programs (on one port, or all)."""
        return [p.text for p in list(self.received_programs) if port is None or p.port == port]

    def set_joints(self, joints):
        """Put the (standing) arm at ``joints`` [rad]; refuses while a program runs."""
        q = tuple(float(x) for x in joints)
        if len(q) != 6 or not all(math.isfinite(x) for x in q):
            raise ValueError(f"joints must be 6 finite numbers, got {joints!r}")
        if self._machine is None:
            self._initial_joints = q
            return
        if self._any_program_running():
            raise RuntimeError("cannot set the joints while a program is running")
        old = self._machine
        self._dout_kept = int(old.sample().digital_out)
        new = self._new_machine(q)
        with self._sample_cond:
            self._machine = new
            self._latest = new.sample()
            self._sample_seq += 1
        old.close()
        with self._io_lock:              # an input set meanwhile reached the old machine only
            new.set_digital_inputs(0x3FFFF, self._din, quiet=True)
        self._emit("joints", joints=q)

    def move_to(self, joints, acc: float = 1.4, speed: float = 1.05):
        """Move the arm to ``joints`` [rad] with a movej, as if an operator jogged it (``ur3dq sim --move-to``).

        It runs like a program received on 30002 (aborting a running one,
        refused by a stopped or powered-off arm); the streams report the
        joint speeds while it moves.
        """
        q = tuple(float(x) for x in joints)
        if len(q) != 6 or not all(math.isfinite(x) for x in q):
            raise ValueError(f"joints must be 6 finite numbers, got {joints!r}")
        self._submit(f"movej([{', '.join(repr(x) for x in q)}], a={float(acc)!r}, v={float(speed)!r})\n")

    def set_digital_input(self, n: int, value, tool: bool = False):
        """Set standard digital input ``n`` (0-7), or tool input ``n`` (0-1) with ``tool``, to ``value``.

        What the wiring of the cell does to a real controller: the state
        streams (MasterboardData digitalInputBits, the real-time packet's
        digital input bits, RTDE ``actual_digital_input_bits``) report it from
        their next message on, a running program reads it from its next
        statement on (it first runs up to now with the old value), and a
        change is a ``digital_input`` event.  Thread-safe; may wait while the
        simulated arm plans a long program.

        Raises
        ------
        ValueError
            ``n`` not an integer in range, or ``value`` not a bool / 0 / 1.
        """
        from .machine import io_bit

        if isinstance(value, bool) or (isinstance(value, int) and value in (0, 1)):
            value = bool(value)
        else:
            raise ValueError(f"a digital input is True/False or 1/0, not {value!r}")
        bit = io_bit("tool" if tool else "standard", n)
        with self._io_lock:
            old = self._din
            self._din = (old | (1 << bit)) if value else (old & ~(1 << bit))
            m = self._machine
            if m is not None:
                m.set_digital_inputs(1 << bit, self._din)
            elif self._din != old:
                self._emit("digital_input", kind="tool" if tool else "standard", number=n, value=value,
                           source="outside", time=self._now())

    @property
    def digital_inputs(self) -> dict:
        """The inputs now: ``{"standard": [8 bools], "tool": [2 bools]}``."""
        return _io_lists(self._din)

    @property
    def digital_outputs(self) -> dict:
        """The outputs now: ``{"standard": [8 bools], "tool": [2 bools]}`` (configurable ones: ``sample().digital_out``)."""
        m = self._machine
        return _io_lists(m.digital_out if m is not None else self._dout_kept)

    def set_speed_slider(self, fraction: float):
        """The pendant's speed slider, 0..1 (targetSpeedFraction)."""
        f = min(1.0, max(0.0, float(fraction)))
        self._speed_fraction = f
        self._machine_do("set_speed_fraction", f)

    @property
    def speed_slider(self) -> float:
        return self._speed_fraction

    def set_joint_noise(self, sigma: float):
        """σ [rad] of the noise on the reported joints (0 turns it off); see the class docstring."""
        self._joint_noise = _sigma(sigma)
        self._emit("joint_noise", sigma=self._joint_noise)

    @property
    def joint_noise(self) -> float:
        return self._joint_noise

    def set_remote_control(self, on: bool):
        """Switch the e-Series control mode: True remote, False local (see the module docstring).

        Connections already open keep the access they were accepted with
        when switching to remote (they stay read-only); switching to local
        refuses scripts on every connection at once.

        Raises
        ------
        ValueError
            ``on`` False on a CB3 flavour (CB3 has no local mode).
        """
        on = _control_mode(on, self.firmware)
        changed = on != self._remote_control
        self._remote_control = on
        if changed:
            self._emit("remote_control", on=on)

    @property
    def remote_control(self) -> bool:
        """True in remote control (scripts run, dashboard power/play work); always True on CB3."""
        return self._remote_control

    def _accepts_scripts(self, client) -> bool:
        """Whether a script from ``client`` (port 30001–30003) may run now."""
        return self._remote_control and not getattr(client, "accepted_in_local", False)

    def _dashboard_remote(self, client):
        """The dashboard's view of the control mode for ``client`` (None on CB3: no such mode)."""
        if not self.firmware.eseries:
            return None
        return self._accepts_scripts(client)

    def set_real_robot(self, on: bool):
        """True: real robot; False: PolyScope's simulation mode (isRealRobotEnabled false)."""
        self._real_robot = bool(on)
        self._emit("real_robot", on=self._real_robot)

    @property
    def real_robot(self) -> bool:
        return self._real_robot

    def set_reduced(self, on: bool):
        """Safety mode REDUCED (on) or back to NORMAL; motion is limited to ``reduced_joint_speed`` at once."""
        on = bool(on)
        with self._lock:
            self._reduced = on
            if self._safety_mode in (P.SAFETY_NORMAL, P.SAFETY_REDUCED):
                self._set_safety(self._normal_safety())
        self._machine_do("set_reduced", self.reduced_joint_speed if on else None)
        self._emit("reduced", on=on)

    @property
    def is_reduced(self) -> bool:
        return self._reduced

    def set_paused_while_idle(self, on: bool):
        """The CB3 quirk (python-urx #30): isProgramPaused true while nothing runs."""
        self._paused_while_idle = bool(on)

    def play_operator_program(self) -> bool:
        """Load the default ``.urp`` and play it, as an operator on the pendant would (tests)."""
        path = next((p for p in self.programs if p.rsplit("/", 1)[-1] == "default.urp"), None)
        if path is None and self.programs:
            path = self.programs[0]
        if path is None:
            self.programs.append("/programs/default.urp")
            path = self.programs[-1]
        self._dashboard_load(path)
        return self._dashboard_play()

    @property
    def operator_program_state(self) -> str:
        """``"PLAYING"``, ``"PAUSED"`` or ``"STOPPED"`` (the loaded ``.urp``)."""
        return self._urp_state

    def set_power(self, state: str):
        """Force ``"on"`` (RUNNING), ``"idle"`` or ``"off"`` at once (no sequence)."""
        if state not in POWER_STATES:
            raise ValueError(f"power must be one of {', '.join(POWER_STATES)}")
        if state != "on":
            self._cancel_delayed()
        with self._lock:
            self._steps = []
            if state != "on":
                self._machine_do("halt")
            self._set_mode({"on": P.MODE_RUNNING, "idle": P.MODE_IDLE, "off": P.MODE_POWER_OFF}[state])

    # ------------------------------------------------------------------
    # faults
    def protective_stop(self, after_motion_start=None, reason=None):
        """Trigger a protective stop now, or ``after_motion_start`` s after the next motion starts.

        ``reason``: the text of an ERROR_CODE robot message (C153) sent after
        the SAFETY_MODE message (the machine's path protective stops).
        """
        if after_motion_start is not None:
            self._arm("protective stop", after_motion_start, self.protective_stop)
            return
        self._cancel_delayed()
        with self._lock:
            self._machine_do("halt")
            self._pstop = True
            self._pstop_time = self._clock()
            self._set_safety(P.SAFETY_PROTECTIVE_STOP)
            self._urp_state = "STOPPED" if self._urp_state == "PLAYING" else self._urp_state
        self._send_robot_message("safety_mode", "PROTECTIVE_STOP",
                                 P.safety_mode_message(P.SAFETY_PROTECTIVE_STOP, 209, 0, self._now()))
        if reason is not None:
            self._send_robot_message("error_code", reason,
                                     P.error_code_message(reason, P.C153_PROTECTIVE_STOP, 0, 3, self._now()))
        self._emit("fault", fault="protective stop", reason=reason)

    def _arm(self, name, delay, action, *args):
        """Run ``action(*args)`` ``delay`` s after the next motion starts (checked every 50 ms)."""
        with self._lock:
            self._armed.append([float(delay), None, name, action, args])
        self._emit("fault", fault=f"{name} armed", after_motion_start=float(delay))

    def clear_protective_stop(self):
        """Release a protective stop at once (tests; the dashboard enforces the 5 s rule)."""
        with self._lock:
            if self._pstop:
                self._pstop = False
                self._pstop_time = None
                if not self._estop:
                    self._set_safety(self._normal_safety())

    def emergency_stop(self, after_motion_start=None):
        """Press the emergency stop (now, or ``after_motion_start`` s after the next motion starts)."""
        if after_motion_start is not None:
            self._arm("emergency stop", after_motion_start, self.emergency_stop)
            return
        self._cancel_delayed()
        with self._lock:
            self._machine_do("halt")
            self._estop = True
            self._steps = []
            self._urp_state = "STOPPED"
            self._set_safety(P.SAFETY_ROBOT_EMERGENCY_STOP)
            self._set_mode(P.MODE_POWER_OFF)
        self._send_robot_message("safety_mode", "ROBOT_EMERGENCY_STOP",
                                 P.safety_mode_message(P.SAFETY_ROBOT_EMERGENCY_STOP, 0, 0, self._now()))
        self._emit("fault", fault="emergency stop")

    def release_emergency_stop(self):
        """Release the emergency-stop button: safety NORMAL, the arm stays powered off."""
        with self._lock:
            self._estop = False
            if not self._pstop:
                self._set_safety(self._normal_safety())

    def drop_connections(self, ports=None, after_motion_start=None):
        """Reset every client connection on ``ports`` (default: all ports, RTDE too); listening continues."""
        if after_motion_start is not None:
            self._arm("drop connections", after_motion_start, self.drop_connections, ports)
            return
        if self._server is not None:
            self._server.drop(ports)
        self._emit("fault", fault="drop connections", ports=ports)

    def freeze_stream(self, silent: bool = False, after_motion_start=None, streams: str = "all"):
        """Stale data: repeat the last RobotState/RT/RTDE package unchanged (``silent``: send nothing).

        ``streams``: ``"all"``, ``"state"`` (the 10 Hz RobotState on
        30001/30002 only; real-time and RTDE go on) or ``"realtime"`` (30003
        and RTDE only; the RobotState goes on).  Replies to requests (RTDE
        setup, dashboard) are never held.
        """
        if streams not in STREAM_GROUPS:
            raise ValueError(f"streams must be one of {', '.join(STREAM_GROUPS)}, not {streams!r}")
        if after_motion_start is not None:
            self._arm("freeze stream", after_motion_start, self.freeze_stream, silent, None, streams)
            return
        with self._lock:
            if silent:
                if self._server is not None and streams == "all":
                    self._server.silent = True
                elif self._server is not None:
                    self._server.muted |= set(STREAM_GROUPS[streams])
            else:
                stale = {}
                if streams in ("all", "state"):
                    stale["state"] = self._encode_state()
                    stale["state_full"] = self._encode_state(full=True)
                if streams in ("all", "realtime"):
                    stale["rt"] = self._encode_rt(advance=False)
                    stale["rtde"] = self._rtde.snapshot()
                self._frozen = {**(self._frozen or {}), **stale}
        self._emit("fault", fault="freeze stream", silent=silent, streams=streams)

    def unfreeze_stream(self):
        with self._lock:
            self._frozen = None
            if self._server is not None:
                self._server.silent = False
                self._server.muted = set()
        self._emit("fault", fault="unfreeze stream")

    def fragment_writes(self, size: int = 16):
        """Send every message in ``size``-byte pieces (0 turns it off)."""
        if self._server is not None:
            self._server.fragment = max(0, int(size))

    def slow_writes(self, delay: float = 0.005):
        """Hold each 100-byte piece ``delay`` s after the previous one (0 turns it off)."""
        if self._server is not None:
            self._server.slow_delay = max(0.0, float(delay))

    def stall(self, after_motion_start=None):
        """The arm's motion freezes where it is (now, or ``after_motion_start`` s after the next motion starts).

        Joints stop changing, speeds read 0, the program keeps running and
        the streams flow on with advancing timestamps (unlike
        :meth:`freeze_stream`).  ``stopj`` (or any new program, a dashboard
        ``stop``, a safety stop) still ends the program; the arm stays
        stalled, new motion included, until :meth:`unstall`.
        """
        if after_motion_start is not None:
            self._arm("stall", after_motion_start, self.stall)
            return
        with self._lock:
            self._stalled = True
        self._machine_do("stall", True)
        self._emit("fault", fault="stall")

    def unstall(self):
        """End a stall: the frozen motion goes on from where it stood."""
        with self._lock:
            self._stalled = False
        self._machine_do("stall", False)
        self._emit("fault", fault="unstall")

    @property
    def is_stalled(self) -> bool:
        return self._stalled

    # ------------------------------------------------------------------
    # internal: modes
    def _now(self) -> float:
        return (self._clock() - self._t0) if self._t0 is not None else 0.0

    def _set_mode(self, mode):
        if mode != self._robot_mode:
            old = self._robot_mode
            self._robot_mode = mode
            if mode != P.MODE_RUNNING:
                self._machine_do("halt")
            self._emit("robot_mode", old=P.ROBOT_MODES.get(old), new=P.ROBOT_MODES.get(mode))

    def _normal_safety(self):
        return P.SAFETY_REDUCED if self._reduced else P.SAFETY_NORMAL

    def _set_safety(self, mode):
        if mode != self._safety_mode:
            old = self._safety_mode
            self._safety_mode = mode
            self._emit("safety_mode", old=P.SAFETY_MODES.get(old), new=P.SAFETY_MODES.get(mode))

    def _schedule(self, steps):
        t = self._clock()
        self._steps = [(t + dt, mode) for dt, mode in steps]

    def _dashboard_power_on(self):
        with self._lock:
            if self._robot_mode == P.MODE_POWER_OFF and not self._estop:
                half = self.power_on_time / 2
                self._set_mode(P.MODE_BOOTING)
                self._schedule([(half, P.MODE_POWER_ON), (2 * half, P.MODE_IDLE)])

    def _dashboard_power_off(self):
        self._cancel_delayed()
        with self._lock:
            self._steps = []
            self._urp_state = "STOPPED"
            self._set_mode(P.MODE_POWER_OFF)

    def _dashboard_brake_release(self):
        with self._lock:
            if self._estop:
                return
            if self._robot_mode == P.MODE_IDLE:
                self._schedule([(self.brake_release_time, P.MODE_RUNNING)])
            elif self._robot_mode == P.MODE_POWER_OFF:
                half = self.power_on_time / 2
                self._set_mode(P.MODE_BOOTING)
                self._schedule([(half, P.MODE_POWER_ON), (2 * half, P.MODE_IDLE),
                                (2 * half + self.brake_release_time, P.MODE_RUNNING)])
            elif self._robot_mode in (P.MODE_BOOTING, P.MODE_POWER_ON):
                end = self._steps[-1][0] if self._steps else self._clock()
                self._steps.append((end + self.brake_release_time, P.MODE_RUNNING))

    def _dashboard_play(self) -> bool:
        with self._lock:
            if self.loaded_program is None or not self._can_move():
                return False
            if self._urp_state != "PLAYING":
                resume = self._urp_state == "PAUSED"
                self._urp_state = "PLAYING"
                self._urp_do("urp_play", resume)
                self._emit("program_state", state="PLAYING", program=self.loaded_program, resumed=resume)
            return True

    def _dashboard_stop(self, deceleration) -> bool:
        self._cancel_delayed()
        with self._lock:
            s = self._fresh_sample()
            script = bool(s is not None and s.program_running)
            had = script or self._urp_state != "STOPPED" or self.loaded_program is not None
            if script or self._urp_state == "PLAYING":
                self._machine_do("stopj", deceleration)
            if self._urp_state != "STOPPED":
                self._urp_state = "STOPPED"
                self._emit("program_state", state="STOPPED", program=self.loaded_program)
            return had

    def _dashboard_pause(self) -> bool:
        with self._lock:
            if self._urp_state != "PLAYING":
                return False
            self._urp_state = "PAUSED"
            self._urp_do("urp_pause")
            self._emit("program_state", state="PAUSED", program=self.loaded_program)
            return True

    def _dashboard_load(self, path):
        with self._lock:
            for known in self.programs:
                if path == known or path == known.rsplit("/", 1)[-1]:
                    if self._urp_state == "PLAYING":
                        self._machine_do("stopj", 4.0)
                    if self._urp_state != "STOPPED":
                        self._urp_state = "STOPPED"
                        self._emit("program_state", state="STOPPED", program=self.loaded_program)
                    self.loaded_program = known
                    return known
            return None

    def _dashboard_unlock_protective_stop(self) -> bool:
        with self._lock:
            if not self._pstop:
                return True
            if self._clock() - self._pstop_time < self.protective_unlock_delay:
                return False
            self.clear_protective_stop()
            return True

    def _dashboard_restart_safety(self):
        self._cancel_delayed()
        with self._lock:
            self._pstop = False
            self._pstop_time = None
            if not self._estop:
                self._set_safety(self._normal_safety())
            self._steps = []
            self._urp_state = "STOPPED"
            self._set_mode(P.MODE_POWER_OFF)

    def _program_state(self):
        name = self.loaded_program.rsplit("/", 1)[-1] if self.loaded_program else "<unnamed>"
        state = self._urp_state
        if state == "STOPPED":
            s = self._fresh_sample()
            if s is not None and s.program_running:
                state = "PLAYING"
        return state, name

    def _log(self, text):
        self.dashboard_log.append(text)

    # ------------------------------------------------------------------
    # housekeeping (I/O thread, every 50 ms)
    def housekeeping(self, now_monotonic=None):
        now = self._clock()
        seq, s = self._fresh_sample(with_seq=True)
        with self._lock:
            while self._steps and self._steps[0][0] <= now:
                _, mode = self._steps.pop(0)
                self._set_mode(mode)
            due = []
            if self._armed and s is not None:
                moving = any(abs(v) > 1e-9 for v in s.qd_actual)
                for entry in list(self._armed):
                    if entry[1] is None and moving:
                        entry[1] = now
                    if entry[1] is not None and now - entry[1] >= entry[0]:
                        self._armed.remove(entry)
                        due.append(entry)
        for _, _, _, action, args in due:
            action(*args)
        running = bool(s is not None and s.program_running)
        with self._lock:
            if (self._urp_state == "PLAYING" and not running and not self._urp_jobs
                    and seq > self._urp_seq):
                self._urp_state = "STOPPED"      # ended by itself (runtime error, halt)
                self._emit("program_state", state="STOPPED", program=self.loaded_program)
            if seq <= self._started_seq:
                return          # this sample may predate the program the executor just started
            if running and not self._was_running:
                self._emit("program_running", running=True)
            elif not running and self._was_running:
                self._key_stopped()
                self._emit("program_running", running=False)
            self._was_running = running

    def _key(self, title, name):
        self._send_robot_message("key", f"{title} {name}", P.key_message(title, name, time_s=self._now()))

    def _key_stopped(self):
        if self._started_name:
            self._key("PROGRAM_XXX_STOPPED", self._started_name)
            self._started_name = None

    # ------------------------------------------------------------------
    # encoding
    def _poses(self, qs, tcp):
        """TCP pose vectors (x, y, z, rx, ry, rz) of several joint vectors, one batched FK."""
        import numpy as np

        from ur3dq.dualquat import dq_to_pose_vector
        from ur3dq.kinematics import fk_batch

        qs, tcp = np.asarray(qs, dtype=float), np.asarray(tcp, dtype=float)
        if self.calibration is not None:
            from ur3dq.calibrated import fk_batch_calibrated

            pv = dq_to_pose_vector(fk_batch_calibrated(qs, self.calibration, tcp=tcp if tcp.any() else None))
        else:
            pv = dq_to_pose_vector(fk_batch(qs, self.robot, tcp=tcp))
        return [tuple(float(x) for x in row) for row in pv]

    def _pose(self, q, tcp):
        return self._poses([q], tcp)[0]

    def _continuous(self, pose, near=None):
        """Of the rotation vectors θ·k and (θ−2π)·k pick the one nearer to the previous report."""
        rv = pose[3:]
        theta = math.sqrt(sum(x * x for x in rv))
        prev = self._rotvec_prev if near is None else near
        if prev is not None and theta > 1e-9:
            alt = tuple(x * (theta - 2 * math.pi) / theta for x in rv)
            if sum((a - b) ** 2 for a, b in zip(alt, prev)) < sum((a - b) ** 2 for a, b in zip(rv, prev)):
                rv = alt
        if near is None:
            self._rotvec_prev = rv
        return tuple(pose[:3]) + tuple(rv)

    def _frame(self, rt: bool = False) -> P.StateFrame:
        s = self._fresh_sample()
        hint = None
        if s is None:
            q = qt = self._initial_joints
            qd = tcp = P.ZERO6
            running = False
            dout, scaling = self._dout_kept, 1.0
            t = self._now()
        else:
            q, qt, qd, tcp = tuple(s.q_actual), tuple(s.q_target), tuple(s.qd_actual), tuple(s.tcp)
            running, dout, scaling = bool(s.program_running), int(s.digital_out), float(s.speed_scaling)
            # on the wire speedScaling is the controller's own limiting (REDUCED mode) alone; the
            # slider is targetSpeedFraction; the arm runs at their product (UR's ROS driver convention).
            # Both from the sample: the slider may change between the sample and this frame.
            fraction = float(s.speed_fraction)
            scaling = min(1.0, scaling / max(0.01, fraction))
            # the commanded pose a Cartesian move ended at; a calibrated arm reports its own FK instead
            hint = getattr(s, "pose_hint", None) if self.calibration is None else None
            t = s.time - self._t0 if getattr(s, "time", None) is not None else self._now()
        qd_target = qd
        noisy = self._joint_noise > 0
        if noisy:
            q, qd = self._noisy(q, qd)
        key = (q, qt, qd, tcp, hint)
        cache = self._pose_cache
        if cache is None or cache[0] != key:
            if qt != q:
                pose, pose_t = self._poses([q, qt], tcp)
                pose = self._continuous(pose)
                pose_t = self._continuous(pose_t, near=pose[3:])
            else:
                pose = pose_t = self._continuous(self._pose(q, tcp))
            if hint is not None:       # the commanded representation of the pose the arm stands at
                pose_t = tuple(float(x) for x in hint)
                if not noisy:          # else the actual pose is the FK of the noisy joints
                    pose = pose_t
                    self._rotvec_prev = pose[3:]
            cache = [key, pose, pose_t, None]
            self._pose_cache = cache
        pose, pose_t = cache[1], cache[2]
        extras = {}
        if rt:
            if cache[3] is None:
                cache[3] = self._rt_extras(q, qd, tcp, pose)
            extras = cache[3]
        mode = self._robot_mode
        joint_mode = {P.MODE_RUNNING: P.JOINT_RUNNING, P.MODE_IDLE: P.JOINT_IDLE,
                      P.MODE_POWER_ON: P.JOINT_IDLE}.get(mode, P.JOINT_POWER_OFF)
        urp = self._urp_state
        running = running or urp == "PLAYING"
        paused = urp == "PAUSED" or (self._paused_while_idle and not running)
        return P.StateFrame(
            time=t, robot_mode=mode, safety_mode=self._safety_mode,
            real_robot_enabled=self._real_robot, reduced_mode=self._reduced,
            power_on=mode in (P.MODE_POWER_ON, P.MODE_IDLE, P.MODE_RUNNING),
            emergency_stopped=self._estop, protective_stopped=self._pstop,
            program_running=running, program_paused=paused,
            target_speed_fraction=self._speed_fraction, speed_scaling=scaling,
            q_actual=q, q_target=qt, qd_actual=qd, qd_target=qd_target, joint_mode=joint_mode,
            tool_mode=P.TOOL_RUNNING if mode == P.MODE_RUNNING else P.TOOL_IDLE,
            tool_pose=pose, tool_pose_target=pose_t, tcp_offset=tcp, digital_out=dout, digital_in=self._din,
            program_state=(3 if running else 4) if urp == "PAUSED" else (2 if running else 1),
            robot=self._robot_info, **extras)

    def _noisy(self, q, qd):
        """The reported joints and speeds: fresh white noise (σ, σ/0.008·0.1) on every call."""
        sigma = self._joint_noise
        with self._rng_lock:
            draw = self._rng.standard_normal(12)
        sq, sqd = sigma, sigma / 0.008 * 0.1
        return (tuple(float(a + sq * n) for a, n in zip(q, draw[:6])),
                tuple(float(a + sqd * n) for a, n in zip(qd, draw[6:])))

    def _rt_extras(self, q, qd, tcp, pose):
        """TCP speed and elbow position/velocity by a 1 ms finite difference along qd."""
        h = 1e-3
        out = {"elbow_position": self._elbow(q)}
        if any(qd):
            q2 = tuple(a + b * h for a, b in zip(q, qd))
            p2 = self._pose(q2, tcp)
            lin = tuple((b - a) / h for a, b in zip(pose[:3], p2[:3]))
            ang = _angular_velocity(pose[3:], p2[3:], h)
            e2 = self._elbow(q2)
            out.update(tcp_speed=lin + ang, tcp_speed_target=lin + ang,
                       elbow_velocity=tuple((b - a) / h for a, b in zip(out["elbow_position"], e2)))
        return out

    def _elbow(self, q):
        try:
            from ur3dq.kinematics import joint_positions

            return tuple(float(x) for x in joint_positions(q, self.robot)[2])
        except (ImportError, AttributeError):
            return (0.0, 0.0, 0.0)

    def _encode_state(self, full: bool = False) -> bytes:
        """The RobotState to stream: short on e-Series unless ``full`` (the first one a client gets)."""
        return P.robot_state(self._frame(), self.firmware, full=full)

    def _encode_rt(self, advance: bool = True) -> bytes:
        frame = self._frame(rt=True)
        if advance:
            self._rt_time += self.firmware.rt_period
        return P.rt_packet(_replace_time(frame, self._rt_time), self.firmware)

    # handler interface used by the Server (I/O thread) ------------------
    def state_message(self, full: bool = False) -> bytes:
        """The RobotState of this tick (shared by all clients); ``full`` for a new client (e-Series)."""
        frozen = self._frozen
        if frozen is not None and "state" in frozen:
            return frozen["state_full" if full else "state"]
        if self._pending_jobs:
            # a program just received: let it start so that this message reports it running
            with self._jobs_cond:
                self._jobs_cond.wait_for(lambda: self._pending_jobs == 0, JOB_WAIT)
        return self._encode_state(full=full)

    def rt_message(self, advance: bool = True) -> bytes:
        frozen = self._frozen
        if frozen is not None and "rt" in frozen:
            return frozen["rt"]
        return self._encode_rt(advance)

    def on_connect(self, client):
        self._emit("connect", port=client.port, peer=f"{client.peer[0]}:{client.peer[1]}", client=client.id)
        client.accepted_in_local = self.firmware.eseries and not self._remote_control
        if client.port == DASHBOARD:
            return [(GREETING + "\n").encode()]
        if client.port == RTDE:
            return self._rtde.connect(client)
        from .script import Framer

        client.framer = Framer()
        if client.port in RT_PORTS:
            return [self.rt_message(advance=False)] if self._server is None or not self._server.stream_muted(REALTIME) else []
        out = P.greeting(self.firmware)
        if self._server is None or not self._server.stream_muted(client.port):
            out.append(self.state_message(full=True))
        return out

    def on_disconnect(self, client):
        self._emit("disconnect", port=client.port, peer=f"{client.peer[0]}:{client.peer[1]}", client=client.id,
                   how=client.ended)
        if client.port == RTDE:
            self._rtde.disconnect(client)

    def client_stream(self, client):
        """The per-client stream package due now (RTDE data), for the server's timer."""
        return self._rtde.stream(client)

    def on_data(self, client, data: bytes):
        self.bytes_received[client.port] = self.bytes_received.get(client.port, 0) + len(data)
        if client.port == DASHBOARD:
            self._dashboard_data(client, data)
            return
        if client.port == RTDE:
            self._rtde.data(client, data)
            return
        if getattr(client, "refused", False) or client.closing:
            return                       # refused: the connection is going away
        from .script import ScriptError

        refusing = client.port in READ_ONLY_PORTS or not self._accepts_scripts(client)
        try:
            programs = client.framer.feed(data)
        except ScriptError as exc:
            if not refusing:
                self._runtime_exception(str(exc))
            return
        for text in programs:
            if client.port in READ_ONLY_PORTS:
                self._refuse(client, text, REFUSED_READ_ONLY_PORT)
            elif not self._accepts_scripts(client):
                self._refuse(client, text, REFUSED_LOCAL)
                return                   # the connection is closed; nothing after this script counts
            else:
                self.received_programs.append(ReceivedProgram(client.port, text, self._now(), client.id))
                self._emit("program", port=client.port, text=text, client=client.id)
                self._submit(text)

    def _refuse(self, client, text, reason):
        """Record a script that is not run; answer C210 on a primary port; close unless read-only port.

        Runs on the I/O thread (from :meth:`on_data`).
        """
        self.refused_programs.append(RefusedProgram(client.port, text, self._now(), client.id, reason))
        self._emit("program_refused", port=client.port, text=text, client=client.id, reason=reason)
        server = self._server
        if server is None:
            return
        if client.port in PRIMARY_PORTS:
            self.sent_messages.append(("error_code", P.READ_ONLY_TEXT))
            self._emit("message", kind="error_code", text=f"C{P.C210_READ_ONLY} {P.READ_ONLY_TEXT}")
            server._queue_to(client.id, P.read_only_message(self._now()), False)
        if reason != REFUSED_LOCAL:
            return
        client.refused = True            # no more input is framed from this connection
        if client.port == PRIMARY:
            server.close_after_flush(client.id)      # FIN once the C210 is out
        else:
            server.reset_client(client.id)

    def _dashboard_data(self, client, data):
        client.inbuf += data
        while b"\n" in client.inbuf:
            raw, client.inbuf = client.inbuf.split(b"\n", 1)
            line = raw.decode("utf-8", "replace").strip()
            self.received_dashboard.append(line)
            reply, close = self._dashboard.handle(line, remote=self._dashboard_remote(client))
            self._emit("dashboard", command=line, reply=reply, client=client.id)
            self._server._queue_to(client.id, (reply + "\n").encode("utf-8", "replace"), False)
            if close:
                client.inbuf = b""
                self._server.close_after_flush(client.id)
                return
        if len(client.inbuf) > MAX_LINE:
            line = client.inbuf[:80].decode("utf-8", "replace")
            client.inbuf = b""
            self.received_dashboard.append(line)
            self._server._queue_to(client.id, f"could not understand: '{line}'\n".encode(), False)

    # ------------------------------------------------------------------
    # programs
    def _submit(self, text: str):
        if self.program_start_latency > 0:
            self._delay(text)
        else:
            self._machine_do("submit", text)

    # program_start_latency ---------------------------------------------
    def _delay(self, text):
        """Queue a program to start ``program_start_latency`` s from now; a main program replaces a pending one."""
        secondary = text.lstrip().startswith("sec ")
        due = self._clock() + self.program_start_latency
        with self._delay_cond:
            replaced = [] if secondary else [d for d in self._delayed if not d[2]]
            self._delayed = [d for d in self._delayed if d not in replaced]
            self._delayed.append((due, text, secondary))
            self._delay_cond.notify_all()
        for _, old, _ in replaced:
            self._emit("program_replaced", text=old[:200], by=text[:200])
        self._emit("program_pending", text=text[:200], starts_in=self.program_start_latency)

    def _cancel_delayed(self):
        """Forget every program still waiting out its start latency."""
        with self._delay_cond:
            dropped, self._delayed = self._delayed, []
        for _, text, _ in dropped:
            self._emit("program_cancelled", text=text[:200])

    @property
    def pending_programs(self) -> list[str]:
        """Programs received but not started yet (``program_start_latency``)."""
        with self._delay_cond:
            return [text for _, text, _ in self._delayed]

    def _run_delayer(self):
        """Hand delayed programs to the executor when they are due (never blocks the I/O thread)."""
        cond = self._delay_cond
        while not self._workers_stop.is_set():
            with cond:
                if not self._delayed:
                    cond.wait(0.2)
                    continue
                now = self._clock()
                due = min(d[0] for d in self._delayed)
                if due > now:
                    cond.wait(min(due - now, 0.2))
                    continue
                ready = sorted((d for d in self._delayed if d[0] <= now), key=lambda d: d[0])
                self._delayed = [d for d in self._delayed if d[0] > now]
                for _, text, _ in ready:          # queued under the lock: a stop cannot overtake them
                    self._machine_do("submit", text)

    # operator program (.urp) -----------------------------------------------
    def _urp_do(self, method, *args):
        if self._jobs is None:
            return
        with self._jobs_cond:
            self._urp_jobs += 1
        self._machine_do(method, *args)

    def _urp_name(self):
        base = (self.loaded_program or "default.urp").rsplit("/", 1)[-1]
        if base.lower().endswith(".urp"):
            base = base[:-4]
        name = re.sub(r"\W", "_", base) or "program"
        return name if not name[0].isdigit() else "_" + name

    def _urp_text(self, start):
        """The operator program as URScript: movej to every point in turn, from point ``start``, forever."""
        points = self.operator_program
        order = points[start:] + points[:start]
        moves = "".join(f"    movej([{', '.join(repr(float(x)) for x in p)}], a=1.4, v=1.05)\n" for p in order)
        return f"def {self._urp_name()}():\n  while True:\n{moves}  end\nend"

    def _run_urp_play(self, m, resume):
        points = self.operator_program
        start = 0
        if resume:
            heading = self._urp_heading
            ref = heading if heading is not None else tuple(m.sample().q_actual)
            start = min(range(len(points)), key=lambda k: max(abs(a - b) for a, b in zip(points[k], ref)))
            if heading is None:
                start = (start + 1) % len(points)
        self._urp_heading = None
        with self._lock:
            if self._urp_state != "PLAYING":
                return                      # stopped or paused before it could start
        self._run_submit(m, self._urp_text(start), urp=True)
        with self._lock:
            self._urp_seq = self._sample_seq + 1

    def _run_urp_pause(self, m):
        with self._lock:
            if self._urp_state != "PAUSED":
                return
        self._urp_heading = m.pause()

    def _abort_operator_program(self, text):
        """A URScript program took over: the .urp stops (called on the executor, before it starts)."""
        with self._lock:
            if self._urp_state == "STOPPED":
                return
            was = self._urp_state
            self._urp_state = "STOPPED"
            self._urp_heading = None
            self.operator_program_aborted += 1
        self._emit("operator_program_aborted", program=self.loaded_program, was=was, by=text[:200])
        self._emit("program_state", state="STOPPED", program=self.loaded_program)

    def _run_submit(self, m, text, urp=False):
        """Submit on the executor; KEY PROGRAM_XXX_STARTED goes out before the program's own messages."""
        if not urp and not text.lstrip().startswith("sec "):
            self._abort_operator_program(text)
        self._held, self._held_thread = [], threading.get_ident()
        try:
            m.submit(text)
        finally:
            held, self._held, self._held_thread = self._held, None, None
        if text.lstrip().startswith("sec "):
            for args in held:
                self._send_robot_message(*args)
            return
        running = bool(m.sample().program_running)
        failed = any(kind == "runtime_exception" for kind, _, _ in held)
        name = _def_name(text)
        with self._lock:
            self._key_stopped()            # a new main program aborts the one running
            started = bool(name) and (running or not failed)
            if started:
                self._key("PROGRAM_XXX_STARTED", name)
            for args in held:
                self._send_robot_message(*args)
            if started and not running:
                self._key("PROGRAM_XXX_STOPPED", name)
            elif started:
                self._started_name = name
            if running:
                if not self._was_running:
                    self._emit("program_running", running=True)
                self._was_running = True
                self._started_seq = self._sample_seq + 1

    def _machine_do(self, method, *args):
        """Call ``machine.<method>(*args)`` on the executor thread, in order.

        The I/O thread never calls into the machine directly: planning a
        long blended program can hold the machine for seconds, and the
        streams must not pause.
        """
        if self._jobs is None:
            return
        with self._jobs_cond:
            self._pending_jobs += 1
        self._jobs.put((method, args))

    def _run_jobs(self, jobs):
        while True:
            job = jobs.get()
            if job is None:
                return
            method, args = job
            try:
                m = self._machine
                if m is not None and method == "submit":
                    self._run_submit(m, *args)
                elif m is not None and method == "urp_play":
                    self._run_urp_play(m, *args)
                elif m is not None and method == "urp_pause":
                    self._run_urp_pause(m)
                elif m is not None:
                    getattr(m, method)(*args)
            except Exception as exc:  # the machine promises not to raise; be safe anyway
                self._runtime_exception(f"internal error of the mock: {exc!r}")
            finally:
                with self._jobs_cond:
                    self._pending_jobs -= 1
                    if method in ("urp_play", "urp_pause"):
                        self._urp_jobs -= 1
                    self._jobs_cond.notify_all()
                self._sample_req.set()

    def _run_sampler(self):
        """Keep :attr:`_latest` fresh (on request, else every 50 ms) off the I/O thread."""
        while not self._workers_stop.is_set():
            self._sample_req.wait(0.05)
            self._sample_req.clear()
            m = self._machine
            if m is None or self._workers_stop.is_set():
                continue
            try:
                s = m.sample()
            except Exception:
                continue
            with self._sample_cond:
                if m is self._machine:
                    self._latest = s
                self._sample_seq += 1
                self._sample_cond.notify_all()

    def _fresh_sample(self, timeout=SAMPLE_WAIT, with_seq=False):
        """A machine sample taken after this call began, or the last one if the machine is busy.

        With ``with_seq``: ``(sequence number, sample)``; samples are numbered in the order taken.
        """
        if self._sampler is None:
            s = self.sample()
            return (self._sample_seq, s) if with_seq else s
        with self._sample_cond:
            seq = self._sample_seq
            self._sample_req.set()
            self._sample_cond.wait_for(lambda: self._sample_seq > seq, timeout)
            return (self._sample_seq, self._latest) if with_seq else self._latest

    def _on_machine_message(self, kind, text):
        if kind == "runtime_exception":
            self._runtime_exception(text)
        elif kind == "protective_stop":
            self.protective_stop(reason=text)
        elif kind == "popup":
            self._send_robot_message("popup", text, P.popup_message("Popup", text, time_s=self._now()))
        else:
            self._send_robot_message("text", text, P.text_message(text, self._now()))

    def _on_machine_event(self, kind, info):
        """An event of the simulated arm (clock time) recorded in controller time."""
        info = dict(info)
        if "time" in info and self._t0 is not None:
            info["time"] = info["time"] - self._t0
        self._emit(kind, **info)

    def _runtime_exception(self, text):
        line, column = _line_column(text)
        self._send_robot_message("runtime_exception", text,
                                 P.runtime_exception_message(text, line, column, self._now()))

    def _send_robot_message(self, kind, text, data):
        if self._held is not None and threading.get_ident() == self._held_thread:
            self._held.append((kind, text, data))
            return
        self.sent_messages.append((kind, text))
        self._emit("message", kind=kind, text=text)
        server = self._server
        if server is not None:
            server.broadcast(PRIMARY_PORTS, data)

    def _emit(self, event_kind, **info):
        event = (time.time(), event_kind, info)
        self.events.append(event)
        cb = self.on_event
        if cb is not None:
            try:
                cb(event_kind, info)
            except Exception:
                pass


def _control_mode(remote_control, firmware) -> bool:
    """``remote_control`` as a bool; ValueError for local control on a CB3 flavour."""
    on = bool(remote_control)
    if not on and not firmware.eseries:
        raise ValueError(f"firmware {firmware.name} (CB3) has no local/remote control mode; "
                         "local control needs an e-Series flavour (5.4, 5.x)")
    return on


def _io_lists(bits: int) -> dict:
    """``{"standard": [bits 0-7], "tool": [bits 16-17]}`` as bools.

    >>> _io_lists(0b101 | 1 << 17)
    {'standard': [True, False, True, False, False, False, False, False], 'tool': [False, True]}
    """
    return {"standard": [bool(bits >> n & 1) for n in range(8)], "tool": [bool(bits >> (16 + n) & 1) for n in range(2)]}


def _sigma(value):
    sigma = float(value)
    if not (sigma >= 0 and math.isfinite(sigma)):
        raise ValueError(f"joint noise must be a number >= 0 rad, got {value!r}")
    return sigma


def _replace_time(frame, t):
    from dataclasses import replace

    return replace(frame, time=t)


def _angular_velocity(rv1, rv2, h):
    """ω ≈ rotvec(R2·R1ᵀ)/h for two rotation vectors (base frame)."""
    from ur3dq.dualquat import quat_conjugate, quat_from_rotation_vector, quat_multiply, rotation_vector_from_quat

    q1 = quat_from_rotation_vector(rv1)
    q2 = quat_from_rotation_vector(rv2)
    w = rotation_vector_from_quat(quat_multiply(q2, quat_conjugate(q1)))
    return tuple(float(x) / h for x in w)


_DEF = re.compile(r"^\s*def\s+([A-Za-z_][A-Za-z0-9_]*)\s*\(")
_LINECOL = re.compile(r"^\s*(?:line\s*)?(\d+)(?::(\d+))?\s*:")


def _def_name(text: str):
    """Name of a ``def`` program, None for single lines and ``sec``.

    >>> _def_name("def myProg():\\nmovej([0,0,0,0,0,0])\\nend\\n"), _def_name("movej([0]*6)")
    ('myProg', None)
    """
    m = _DEF.match(text)
    return m.group(1) if m else None


def _line_column(text: str):
    """Line and column from a message like ``"2:3: ..."`` or ``"2: ..."`` (0, 0 if absent).

    >>> _line_column("2:3: compile_error"), _line_column("3: bad"), _line_column("oops")
    ((2, 3), (3, 0), (0, 0))
    """
    m = _LINECOL.match(text)
    if not m:
        return 0, 0
    return int(m.group(1)), int(m.group(2) or 0)


def _calibration(value, robot):
    """``calibration=`` of :class:`MockController` as a CalibratedRobot, or None for the nominal table."""
    if value is None:
        return None
    from ur3dq.calibrated import CalibratedRobot, calibrated_robot

    if isinstance(value, CalibratedRobot):
        cal = value
        if cal.robot.name != robot.name:
            raise ValueError(f"the calibration is of a {cal.robot.name}, the mock is a {robot.name}")
    elif isinstance(value, dict) and set(value) >= {"theta", "a", "d", "alpha"}:
        cal = calibrated_robot(robot, value["theta"], value["a"], value["d"], value["alpha"])
    else:
        raise ValueError(f"calibration must be a CalibratedRobot or a dict of theta, a, d, alpha (6 values "
                         f"each), not {value!r}")
    return None if cal.is_nominal else cal
