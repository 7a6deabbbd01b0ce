"""The simulated arm of the mock controller: runs URScript programs in (virtual) time.

:class:`Machine` holds the arm's joints, the running program and the
controller settings a program can change (TCP, payload, digital outputs).
It is thread-safe and never raises to callers of :meth:`Machine.submit`.

Time and exactness
    Motion is a closed-form function of the clock (``ur3dq.mock.motion``):
    nothing is integrated, so :meth:`Machine.sample` is exact at any
    instant and a finished move reports its target tuple itself.  Programs
    run as coroutines in *virtual* time: a statement that waits (a move,
    ``sleep``) yields the time it ends; the program resumes at exactly that
    virtual time, however late the machine gets to it, so the start of every
    move is exact too.  Every call to :meth:`sample`/:meth:`submit` first
    "catches up" the program to ``clock()``; a background thread does the
    same at least every 50 ms so that messages (``textmsg``) and program ends
    happen on time without observers.  With a fake clock the machine
    therefore behaves exactly as with the real one, only faster.

Motion time (speed slider, reduced mode, stall)
    Programs and motion run on a *motion time* ``τ`` whose rate ``dτ/dt``
    is the effective speed scaling: piecewise constant, changed at once by
    :meth:`set_speed_fraction`, :meth:`set_reduced` and :meth:`stall`, also
    in the middle of a move.  Every trajectory stays the same closed-form
    function of ``τ`` (so a move still lands exactly on its target); reported
    joint speeds are ``dq/dτ · dτ/dt``.  Everything a program does runs on
    ``τ``, ``sleep`` included (simpler than two clocks; a real controller
    probably does not slow ``sleep``).  While nothing ever scaled time
    ``τ`` *is* the clock, bit for bit.

    - Slider ``f``: ``dτ/dt = f``, so a move's speeds are ``v·f`` and its
      accelerations ``a·f²``, and one set mid-move acts at once.
    - Reduced mode (:meth:`set_reduced` with per-joint limits ``R``): while a
      motion runs whose joint ``i`` peaks at ``P_i`` (on ``τ``), the scaling is
      ``min(f, min_i R_i / P_i)``, so no joint ever moves faster than its
      reduced limit and slower motions are not slowed; standing, it is
      ``f``.  Stop ramps keep the factor of the motion they stop
      **[decision]**.
    - Stall: ``dτ/dt = 0``: the arm freezes where it is, speeds 0, the
      program keeps running (and waiting); an abort (new program, ``stopj``,
      :meth:`halt`) leaves the arm standing where it froze.

    ``speed_scaling`` in the samples is slider × reduced factor (not 0
    while stalled).  Safety stops (:meth:`halt`) decelerate at the joints'
    maximum accelerations in *real* time whatever the scaling; script stops
    and aborts decelerate on ``τ`` like the moves they stop.

Programs (protocol reference §13.1)
    A new ``def`` or single-line program aborts the running one: the arm
    decelerates along its current joint velocity (a linear ramp) with the
    running move's own acceleration - ``stopj`` style (leading joint) for
    ``movej``, ``stopl`` style (TCP speed) for ``movel``/``movec`` - then the
    new program starts; if the new program *begins* with ``stopj(a)`` or
    ``stopl(a)`` that deceleration is used instead (so urx's ``stopj()``
    stops at its own 1.5 rad/s²).  A program that fails to parse also aborts
    the running one **[unconfirmed; chosen as the safe side]** and is reported
    as ``on_message("runtime_exception", "<line>: <what>")``; nothing of it
    runs.  ``sec`` programs run at once, beside the main program, and may not
    move, sleep or wait (runtime exception, main program unaffected).
    ``program_running`` is true from the return of ``submit`` for a program
    that moves or waits until the arm has stopped and the program ended.
    Runtime errors stop the program where they happen (moves already made
    stay made) and are reported the same way.  ``can_move()`` false (not
    RUNNING, safety stop) makes every move a runtime exception, and if it
    turns false during a move the machine halts by itself within 50 ms.

Supported built-ins (anything else is an "unknown function" before the
program runs)
    ``movej(q, a=1.4, v=1.05, t=0, r=0)`` - joints or a pose ``p[...]``
    (pose: ``ur3dq.kinematics`` IK, the solution closest to the current
    joints, with the active TCP); synchronised trapezoid in one path
    parameter (leading joint ``D = max|Δq|``); ``t > 0`` stretches the same
    shape to last exactly ``t`` (``v/k``, ``a/k²``) **[unconfirmed]**.
    ``movel(pose, a=1.2, v=0.25, t=0, r=0)`` and ``movep(pose, a=1.2,
    v=0.25, r=0)`` - straight TCP line, rotation by slerp along it; the path
    parameter is the leading one of the line length (m) and the rotation
    angle (rad, the same numbers taken as rad/s, rad/s²) and runs a
    trapezoid in ``a``, ``v`` (``movel``'s ``t > 0``: the move's own
    trapezoid stretched to ``t`` sets its ``v`` and ``a``); joints from IK
    along the path near the previous point, tabulated at ≤ 1 mm / ≤ 0.01 rad
    / ≤ 20 ms steps (and every 1 ms within 20 ms of a point where the path
    comes to rest) and interpolated linearly; a joint target reached only
    with another configuration is a runtime exception before motion.  See
    "Cartesian moves" for blends and for paths the joints cannot follow.
    ``movec(via, to, a=1.2, v=0.25, r=0, mode=0)`` - arc through ``via``
    (mode 0: orientation slerped to ``to``'s; 1: turned with the arc); not
    blended (``r`` is accepted and ignored).
    Blends: ``r > 0`` blends a move with the *next statement* if that is a
    ``movej``, ``movel`` or ``movep`` in the same block; the arguments of the
    whole blended run are evaluated (and every target checked) when it
    starts.  Between two ``movej`` the moves overlap in time by
    ``min(deceleration of the first, acceleration of the second, time to
    cover the last r metres of TCP path of the first)``; the arm never stops
    at the via point and stays inside the convex hull of the points (hence
    inside the joint limits).  ``movel``/``movep`` runs and mixed blends:
    "Cartesian moves".  ``r = 0`` (or no following move) stops exactly at the
    target.
    ``speedj(qd, a, t)`` (``t_min`` accepted): accelerate to ``qd`` (leading
    joint at ``a``), hold until ``t`` (at least until at speed), return, then
    the arm decelerates at ``a``; refused if it would leave the joint limits.
    ``speedl(xd, a, t)`` likewise for the tool (``xd`` = linear m/s and
    angular rad/s in the base frame; the leading one of both accelerates at
    ``a``), joints by IK along the way as for ``movel``.
    ``stopj(a)``, ``stopl(a)``; ``sleep(t)``; ``sync()`` (8 ms);
    ``textmsg(s1, s2="")`` → ``on_message("text", ...)``; ``popup(s, ...)`` →
    ``on_message("popup", s)``; ``set_tcp(p)``; ``set_payload(m, cog)`` (also
    urx's ``set_payload(m, (x,y,z))`` and ``set_payload(m)``),
    ``set_payload_mass``, ``set_payload_cog``; ``set_standard_digital_out(n,
    b)`` (bits 0-7), ``set_configurable_digital_out(n, b)`` (bits 8-15),
    ``set_tool_digital_out(n, b)`` (bits 16-17), ``set_digital_out(n, b)``
    and the legacy ``digital_out[n] = b`` (0-7 standard, 8-9 the tool
    outputs, as on the CB2) **[unconfirmed for a real 3.4]**;
    ``get_actual_joint_positions()``, ``get_target_joint_positions()``,
    ``get_actual_joint_speeds()``, ``get_actual_tcp_pose()``,
    ``get_target_tcp_pose()``, ``get_forward_kin(q, tcp)``,
    ``get_inverse_kin(x, qnear, maxPositionError, maxOrientationError, tcp)``,
    ``get_standard_digital_out(n)`` (0-7), ``get_configurable_digital_out(n)``
    (0-7), ``get_tool_digital_out(n)`` (0-1), ``get_standard_digital_in(n)``
    (0-7), ``get_configurable_digital_in(n)`` (0-7), ``get_tool_digital_in(n)``
    (0-1), the legacy ``get_digital_in(n)`` / ``get_digital_out(n)`` (0-9, 8-9
    the tool's, as ``set_digital_out``); any other ``n`` is a runtime
    exception; ``is_steady()``, ``pose_trans``,
    ``pose_inv``, math (``sqrt sin cos tan asin acos atan atan2 floor ceil pow
    norm d2r r2d``); accepted without effect: ``set_gravity``,
    ``set_analog_out``, ``set_standard_analog_out``, ``set_tool_voltage``,
    ``freedrive_mode``, ``end_freedrive_mode``, ``teach_mode``,
    ``end_teach_mode`` and urx's ``set sim``/``set real`` lines.

Cartesian moves (issue 12: "the mock moves as a real controller does")
    Process path **[decision; a real controller's blend shapes are not
    public]**: consecutive ``movel``/``movep`` joined by ``r > 0`` are one
    TCP path (:class:`_CartesianPath`): the lines, each corner cut by a
    circular arc tangent to both lines that starts ``r' = min(r, half of
    either line)`` before the corner and ends ``r'`` after it (orientation
    slerped across the arc between its end orientations; a reversal, > 179.9°,
    stops instead).  One time-optimal speed law runs over the whole path
    (forward/backward passes over its pieces with piecewise-constant limits):
    speed at most each move's ``v`` (the smaller of both on an arc),
    acceleration ``a``, at rest only at the ends and at ``r = 0`` corners.
    So ``movep`` keeps the tool speed ``v`` through its blends however short
    the pieces are (a chain through points 10 mm apart with ``r = 4`` mm
    cruises at exactly ``v`` after the initial ramp), and is exactly on the
    polyline outside the blend zones.  ``movel`` blends use the same path,
    but a ``movel`` never goes faster than it would alone (the peak of its
    own trapezoid, ``min(v, √(a·D))``): a chain of short ``movel`` pieces
    moves about as the pieces would one by one, only without stopping
    between them, where ``movep`` cruises at ``v`` **[decision]**.
    Mixed blends (``movej`` ↔ ``movel``/``movep``, ``r > 0``) are blended
    in joint space, as a real controller blends moves of different kinds
    **[approximation]**: each block (a run of ``movej``, a Cartesian path)
    is its own trajectory, the next block starts ``min(deceleration time of
    the first, acceleration time of the second, time the first takes for its
    last r metres of TCP travel)`` before the first ends, and the joint
    displacements add up over the overlap (:class:`_Superposition`): the arm
    cuts the corner within ``r`` and never stops there; outside the overlap
    it is exactly on each block's own path.
    Paths the joints cannot follow: planning checks every table step; if a
    joint would have to move faster than ``robot.max_joint_speed`` (near a
    singularity, or a configuration flip), the path leaves the workspace (no
    IK solution) or a joint would leave its position limits, on a line, an
    arc, a ``movec``, a ``speedl`` or in a mixed blend, the motion is *not
    refused*: the arm runs the path up to the last point that can be
    followed and there goes into a protective stop - every joint
    decelerates at its maximum acceleration (in real time, as
    :meth:`halt`), the program ends (``program_running`` false once still),
    and ``on_message("protective_stop", text)`` is sent, on which the
    :class:`~ur3dq.mock.controller.MockController` enters PROTECTIVE_STOP
    (safety mode 3, SAFETY_MODE and a C153 ERROR_CODE message on the
    primary port, cleared by ``unlock protective stop``).  Text, e.g.
    ``C153: Protective stop: joint speed limit: wrist 1 (joint 3) would
    move at 6.55 rad/s, above its limit of 6.28 rad/s, on the movel() path of
    line 1 near p[-0.310551, -0.296904, 0.346423] m (singularity or
    configuration change)``.  The speeds checked are the commanded ones
    (motion time, before the slider), as for ``movej`` **[decision]**, so
    where it stops does not depend on the slider.  A target outside the
    joint limits, a pose without IK solution as a target and bad arguments
    stay runtime exceptions before any motion.  A ``Machine`` alone only
    reports the stop; the controller owns the safety state.  When the stop
    falls in a mixed-blend overlap the next block's share of it is dropped
    **[approximation]**.

Limits (decided from protocol reference §13.2 and the issue)
    A joint target outside ``robot.joint_limits`` (inclusive), a commanded
    speed or acceleration that would make some joint exceed
    ``robot.max_joint_speed``/``max_joint_acc`` (joint ``i`` moves at
    ``v·|Δq_i|/D``), non-finite numbers, ``a <= 0``, ``v <= 0``, ``t < 0``:
    no motion, runtime exception naming the joint and the limit.  The speed
    slider (:meth:`set_speed_fraction`, ``f`` in ``[0.01, 1]``) scales motion
    time (see "Motion time": ``v·f``, ``a·f²``, on running moves at once); the
    limit checks apply to the commanded values before scaling
    **[unconfirmed]**.

Stops
    ``stopj(a)``/:meth:`Machine.stopj`: linear joint-velocity ramp, leading
    (fastest) joint at ``a`` rad/s²; ``stopl(a)``: the same ramp lasting
    ``tcp_speed/a``.  :meth:`Machine.halt` (protective or emergency stop):
    abort the program and ramp down with every joint at its maximum
    acceleration (40 rad/s², so at most ~0.16 s) - a category-2-like stop;
    ``program_running`` stays true until the arm is still.  The ramp follows
    the velocity at the stop instant, so it may run past the aborted move's
    target when the stop deceleration is smaller than the move's.

Digital I/O
    One bit mask each for outputs and inputs, the controller's layout: bits
    0-7 standard, 8-15 configurable, 16-17 tool.  Outputs change by program
    (the ``set_*_digital_out`` built-ins, at the statement's virtual time) or
    :meth:`Machine.set_digital_outputs` (RTDE, now); inputs only by
    :meth:`Machine.set_digital_inputs` (the world outside: a test, ``ur3dq sim
    --input``).  A program first runs up to the moment of an input change
    with the old value, so a ``while get_standard_digital_in(2) != True:
    sync() end`` loop sees it in the first cycle at or after it.

Events (``on_event(kind, info)``, in order with the messages, without the
lock held; ``info["time"]`` is the clock time it happened, exactly where the
machine knows it: a program's virtual time mapped back through the motion
time line)
    ``"digital_output"`` / ``"digital_input"``: a bit *changed*; info
    ``kind`` (``"standard"``, ``"configurable"``, ``"tool"``), ``number``
    (within that kind), ``value`` (bool), ``source`` (``"program"``,
    ``"rtde"``, ``"outside"``).  ``"motion_started"``: the arm leaves rest
    (info ``joints`` where it starts); ``"motion_ended"``: it is at rest again
    (info ``joints`` where it stands, the motion's own end ``t1``), emitted
    before the program statement that follows the move runs.  A motion that
    replaces a running one (an abort's ramp, a stop) is no new start; a stall
    is no end.

State kept across programs: TCP, payload, digital outputs (persist until
changed, **[unconfirmed]** for ``set_tcp`` on a real controller).
``q_target`` equals ``q_actual`` (perfect tracking).

Units: rad, rad/s, rad/s², m, m/s, m/s², s, kg.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from ur3dq.robots import get_robot

from .motion import JointChain, JointRamp, Still, TableTrajectory, Trapezoid, ramp_duration
from .protocol import C153_PROTECTIVE_STOP
from .script import MAX_STEPS, Interpreter, OversizedProgram, Pose, ScriptError, format_value, parse

__all__ = ["Machine", "MachineSample", "KNOWN_FUNCTIONS", "io_bit", "io_name"]

_REQUIRED = object()
_ZERO6 = (0.0,) * 6
_TWO_PI = 2.0 * math.pi
_LIMIT_TOL = 1e-9           # relative tolerance of the speed/acceleration checks
_CYCLE = 0.008              # one controller cycle (sync()), s
_POLL = 0.05                # the worker thread's longest sleep while something is going on, s
_IDLE_POLL = 0.2            # ... and while idle
_MAX_TABLE = 5000           # most nodes of a Cartesian move's joint table
_STEP_POS = 1e-3            # table spacing: at most 1 mm of TCP travel ...
_STEP_ROT = 0.01            # ... and 0.01 rad of TCP rotation between nodes
_STEP_T = 0.02              # ... and 20 ms
_REST_SPAN = 0.02           # where a Cartesian path comes to rest, nodes within 20 ms ...
_REST_STEP = 0.001          # ... every 1 ms
_SLICE = 0.01               # longest stretch of computation under the lock, s
_PAUSE_EVERY = 500          # statements between pauses of a long computation
_SEC_STEPS = 20_000         # statements a secondary program may execute
_MAX_MESSAGE = 1024         # longest textmsg/popup/error text passed on, characters
_EVENT = object()           # marks an event in the message queue
_IO_MASK = 0x3FFFF          # the 18 I/O bits: 0-7 standard, 8-15 configurable, 16-17 tool
_IO_KINDS = (("standard", 0, 8), ("configurable", 8, 8), ("tool", 16, 2))   # (kind, first bit, count)


def io_bit(kind, number):
    """The bit of output/input ``number`` of ``kind`` in the controller's masks.

    >>> io_bit("standard", 7), io_bit("configurable", 0), io_bit("tool", 1)
    (7, 8, 17)
    """
    for name, base, count in _IO_KINDS:
        if name == kind:
            if not (isinstance(number, int) and not isinstance(number, bool) and 0 <= number < count):
                raise ValueError(f"{kind} I/O number must be an integer 0..{count - 1}, got {number!r}")
            return base + number
    raise ValueError(f"I/O kind must be standard, configurable or tool, not {kind!r}")


def io_name(bit):
    """``(kind, number)`` of a mask bit (inverse of :func:`io_bit`).

    >>> io_name(3), io_name(9), io_name(16)
    (('standard', 3), ('configurable', 1), ('tool', 0))
    """
    for name, base, count in _IO_KINDS:
        if base <= bit < base + count:
            return name, bit - base
    raise ValueError(f"bit {bit} is no digital I/O")


@dataclass(frozen=True)
class MachineSample:
    """An immutable snapshot of the arm at ``time`` (the machine's clock).

    Attributes
    ----------
    time : float
    q_actual, q_target, qd_actual : tuple of 6 float
        Joints (rad), target joints (= actual), joint speeds (rad/s).
    program_running : bool
    tcp : tuple of 6 float
        Active TCP offset ``x y z rx ry rz`` (set_tcp).
    payload_mass : float
        kg.
    payload_cog : tuple of 3 float
        m, in the flange frame.
    digital_out : int
        Output bits (0-7 standard, 8-15 configurable, 16-17 tool).
    speed_scaling : float
        The effective speed scaling: slider × reduced-mode factor (not 0
        while stalled).
    speed_fraction : float
        The speed slider this sample was computed with (0.01 … 1), so that a
        reader splits ``speed_scaling`` into slider and reduced factor from
        one consistent state.
    digital_in : int
        Input bits, the layout of ``digital_out``.
    last_error : str or None
        The last runtime exception reported (``"<line>: <what>"``).
    moving : bool
        The arm is not still.
    pose_hint : tuple of 6 float or None
        The pose vector a Cartesian target was commanded with, while the arm
        stands exactly at the joints that reached it (so a client sees its
        own rotation-vector representation back); else None.
    """

    time: float
    q_actual: tuple
    q_target: tuple
    qd_actual: tuple
    program_running: bool
    tcp: tuple
    payload_mass: float
    payload_cog: tuple
    digital_out: int
    speed_scaling: float
    last_error: str | None
    moving: bool = False
    pose_hint: tuple | None = None
    speed_fraction: float = 1.0
    digital_in: int = 0


class _Run:
    __slots__ = ("gen", "wake", "program")

    def __init__(self, gen, wake, program):
        self.gen = gen
        self.wake = wake
        self.program = program


def _bind(name, spec, args, kwargs, line, aliases=None):
    """Match call arguments to ``spec`` ``[(param, default)]``; return a dict."""
    names = [p for p, _ in spec]
    if len(args) > len(spec):
        raise ScriptError(line, f"{name}() takes at most {len(spec)} arguments, got {len(args)}")
    out = dict(zip(names, args))
    for key, value in kwargs.items():
        key = (aliases or {}).get(key, key)
        if key not in names:
            raise ScriptError(line, f"{name}() has no argument '{key}'")
        if key in out:
            raise ScriptError(line, f"{name}() got argument '{key}' twice")
        out[key] = value
    for p, default in spec:
        if p not in out:
            if default is _REQUIRED:
                raise ScriptError(line, f"{name}() needs argument '{p}'")
            out[p] = default
    return out


def _number(value, what, line):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScriptError(line, f"{what} must be a finite number, got {format_value(value)}")
    return float(value)


def _vector(value, n, what, line):
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ScriptError(line, f"{what} must be a list of {n} numbers, got {format_value(value)}")
    return tuple(_number(v, what, line) for v in value)


def _joints_arg(value, what, line):
    if isinstance(value, Pose):
        raise ScriptError(line, f"{what} must be joint positions, got a pose")
    return _vector(value, 6, what, line)


def _bool(value, what, line):
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)) and value in (0, 1):
        return bool(value)
    raise ScriptError(line, f"{what} must be True or False, got {format_value(value)}")


def _fmt(values):
    return "[" + ", ".join(f"{v:.6g}" for v in values) + "]"


# ---------------------------------------------------------------------------
# protective stops and the Cartesian path model

JOINT_NAMES = ("base", "shoulder", "elbow", "wrist 1", "wrist 2", "wrist 3")
PROTECTIVE_STOP_CODE = C153_PROTECTIVE_STOP   # the C-code a path protective stop's message starts with


class _ProtectiveStop(Exception):
    """Raised inside a program when the arm enters a protective stop (the program ends)."""


@dataclass(frozen=True)
class _Violation:
    """Where a planned motion would break a limit: the arm stops there (protective stop)."""

    time: float          # motion time of the last feasible point
    q: tuple             # joints there (rad)
    qd: tuple            # joint speeds there, on motion time (rad/s)
    text: str            # the message


class _Superposition:
    """Blocks of motion blended in joint space: ``q(t) = q0 + Σ_k (q_k(t) − q_k(start))``.

    Used for blends between different kinds of move (``movej`` ↔
    ``movel``/``movep``): each block is its own trajectory on one time line,
    the next starting ``overlap`` seconds before the previous one ends, and
    the joint displacements add up over the overlap (the joint-space corner
    cut of a mixed blend).

    >>> from ur3dq.mock.motion import JointChain, Trapezoid
    >>> p = Trapezoid.plan(0.5, 1.0, 0.5)                     # 1.5 s, ramps of 0.5 s
    >>> a = JointChain((0,) * 6, 0.0, [((0.5, 0, 0, 0, 0, 0), p, 0.0)])
    >>> b = JointChain((0.5, 0, 0, 0, 0, 0), 1.0, [((0.5, 0.5, 0, 0, 0, 0), p, 0.0)])
    >>> s = _Superposition([(a, (0,) * 6), (b, (0.5, 0, 0, 0, 0, 0))])
    >>> s.t1, s.state(1.25)[1][:2], s.state(2.5)[0] is s.q_end
    (2.5, (0.25, 0.25), True)
    """

    def __init__(self, parts):
        self._parts = [(traj, np.asarray(start, dtype=float)) for traj, start in parts]
        self.q0 = self._parts[0][1]
        self.t0 = float(self._parts[0][0].t0)
        self.t1 = float(max(traj.t1 for traj, _ in self._parts))
        self.q_end = tuple(self._parts[-1][0].q_end)

    def state(self, t):
        if t >= self.t1:
            return self.q_end, _ZERO6
        q = self.q0.copy()
        qd = np.zeros(6)
        for traj, start in self._parts:
            qk, qdk = traj.state(t)
            q += np.asarray(qk) - start
            qd += np.asarray(qdk)
        return tuple(q.tolist()), tuple(qd.tolist())

    def peak_speeds(self):
        peak = np.zeros(6)
        for traj, _ in self._parts:
            peak = np.maximum(peak, traj.peak_speeds())
        return tuple(peak.tolist())


class _CartesianPath:
    """The TCP path of consecutive ``movel``/``movep``: lines joined by circular blends, one speed law.

    Path model (the mock's, see the module docstring "Cartesian moves"):
    each move is a straight line of the TCP, orientation slerped along it
    in proportion to the distance covered.  A corner whose move has
    ``r > 0`` is cut by a circular arc tangent to both lines, entering
    ``r' = min(r, half of each line)`` before the corner and leaving ``r'``
    after it (orientation slerped across the arc from its entry to its exit
    orientation).  The pieces (lines, arcs) are *intervals* of a path
    parameter ``u`` whose length is ``max(TCP distance [m], rotation
    [rad])`` per interval, and ``u`` runs with one time-optimal speed law
    over the whole run: speed at most the move's ``v`` (``min`` of both
    neighbours on an arc; a ``movel`` at most the peak its own trapezoid
    would reach alone), accelerating and decelerating at ``a``, at rest
    only at the ends and at corners with ``r = 0`` (or a reversal).  So a
    blended ``movep`` run keeps its speed through the blends: after the
    initial ramp the TCP moves at exactly ``v`` when consecutive moves share
    ``v``.

    Parameters
    ----------
    p0 : array (3,)
        Start position (m).
    r0 : array (4,)
        Start orientation (unit quaternion w, x, y, z).
    moves : list of dict
        Per move: ``p`` (3,), ``rot`` (4,), ``a``, ``v``, ``r``, optional
        ``movel`` (True: the move's speed is at most the peak of its own
        trapezoid, ``min(v, √(a·D))``, D its length).

    Examples
    --------
    Two 0.1 m moves at right angles, ``r = 0.02``: the corner arc has radius
    0.02 m (a quarter circle), the speed stays 0.1 m/s through it:

    >>> q = np.array([1.0, 0, 0, 0])
    >>> path = _CartesianPath(np.zeros(3), q, [
    ...     dict(p=np.array([0.1, 0, 0]), rot=q, a=1.0, v=0.1, r=0.02),
    ...     dict(p=np.array([0.1, 0.1, 0]), rot=q, a=1.0, v=0.1, r=0.0)])
    >>> [iv["kind"] for iv in path.intervals]
    ['line', 'arc', 'line']
    >>> round(path.intervals[1]["L"], 6) == round(0.02 * math.pi / 2, 6)
    True
    >>> t_mid = path.starts[1] + path.intervals[1]["duration"] / 2
    >>> pos, _ = path.poses_at(np.array([t_mid]))
    >>> round(float(np.linalg.norm(pos[0] - [0.08, 0.02, 0])), 9)     # on the arc of radius 0.02
    0.02
    >>> round(path.speed_at(t_mid), 12)
    0.1

    and the whole run is one trapezoid, ``T = L/v + v/a`` with ``L = 2·0.08 + 0.01π``:

    >>> round(path.duration, 9) == round((0.16 + 0.01 * math.pi) / 0.1 + 0.1, 9)
    True
    """

    def __init__(self, p0, r0, moves):
        dq = _dq()
        pts = [np.asarray(p0, dtype=float)] + [np.asarray(m["p"], dtype=float) for m in moves]
        rots = [np.asarray(r0, dtype=float)] + [np.asarray(m["rot"], dtype=float) for m in moves]
        n = len(moves)
        dirs, lens, ws = [], [], []
        for k in range(n):
            d = pts[k + 1] - pts[k]
            length = float(np.linalg.norm(d))
            lens.append(length)
            dirs.append(d / length if length > 0 else np.zeros(3))
            ws.append(dq.rotation_vector_from_quat(dq.quat_multiply(dq.quat_conjugate(rots[k]), rots[k + 1])))
        # corners: tangent length of the blend at the end of move k (0: stop, None: straight on)
        cut = [0.0] * (n + 1)         # cut[k]: trimmed length at the start of move k (= end of move k-1)
        corner = ["stop"] * (n + 1)   # corner[k] between move k-1 and move k (k = 1..n-1)
        for k in range(1, n):
            r = moves[k - 1]["r"]
            if r <= 0 or lens[k - 1] <= 0 or lens[k] <= 0:
                continue
            cos_turn = float(np.clip(np.dot(dirs[k - 1], dirs[k]), -1.0, 1.0))
            turn = math.acos(cos_turn)
            if turn > math.pi - 1e-3:
                continue                          # a reversal: the arm must stop there
            if turn < 1e-9:
                corner[k] = "straight"
                continue
            corner[k] = "arc"
            cut[k] = min(r, 0.5 * lens[k - 1], 0.5 * lens[k])
        self.intervals = []
        self._junction = [0.0]        # speed limit at the start of each interval (then at the end)

        def add(iv, limit):
            iv["L"] = max(iv["lin"], iv["ang"])
            if iv["L"] <= 0:
                return
            if self.intervals:
                self._junction.append(min(limit, iv["vmax"], self.intervals[-1]["vmax"]))
            self.intervals.append(iv)

        speeds = []                   # each move's speed limit: v, for movel at most its own trapezoid's peak
        for k, m in enumerate(moves):
            piece = max(lens[k], float(np.linalg.norm(ws[k])))
            speeds.append(min(m["v"], math.sqrt(m["a"] * piece)) if m.get("movel") else m["v"])
        for k in range(n):
            m = moves[k]
            length = lens[k]
            f_a = cut[k] / length if length > 0 else 0.0
            f_b = 1.0 - cut[k + 1] / length if length > 0 else 1.0
            rot_a = dq.quat_multiply(rots[k], dq.quat_from_rotation_vector(f_a * ws[k]))
            limit_in = 0.0 if corner[k] == "stop" else math.inf
            add({"kind": "line", "pa": pts[k] + f_a * (pts[k + 1] - pts[k]),
                 "dp": (f_b - f_a) * (pts[k + 1] - pts[k]), "ra": rot_a, "w": (f_b - f_a) * ws[k],
                 "lin": (f_b - f_a) * length, "ang": (f_b - f_a) * float(np.linalg.norm(ws[k])),
                 "vmax": speeds[k], "acc": m["a"]}, limit_in)
            if k + 1 < n and corner[k + 1] == "arc":
                t = cut[k + 1]
                d1, d2 = dirs[k], dirs[k + 1]
                turn = math.acos(float(np.clip(np.dot(d1, d2), -1.0, 1.0)))
                rho = t / math.tan(turn / 2)
                perp = d2 - np.dot(d2, d1) * d1
                perp = perp / np.linalg.norm(perp)
                entry = pts[k + 1] - t * d1
                rot_e = dq.quat_multiply(rots[k], dq.quat_from_rotation_vector((1.0 - t / length) * ws[k]))
                rot_x = dq.quat_multiply(rots[k + 1], dq.quat_from_rotation_vector((t / lens[k + 1]) * ws[k + 1]))
                w = dq.rotation_vector_from_quat(dq.quat_multiply(dq.quat_conjugate(rot_e), rot_x))
                nxt = moves[k + 1]
                add({"kind": "arc", "centre": entry + rho * perp, "perp": perp, "d1": d1, "rho": rho,
                     "turn": turn, "ra": rot_e, "w": w, "lin": rho * turn, "ang": float(np.linalg.norm(w)),
                     "vmax": min(speeds[k], speeds[k + 1]), "acc": min(m["a"], nxt["a"])}, math.inf)
        self._junction.append(0.0)
        self.end_position = pts[-1]
        self.end_rotation = rots[-1]
        self._plan_speed()

    def _plan_speed(self):
        """Time-optimal speed over the intervals (forward and backward passes), then each interval's law."""
        ivs = self.intervals
        m = len(ivs)
        if m == 0:
            self.starts, self.rest_flags, self.duration = [], [], 0.0
            return
        limit = self._junction
        fwd = [0.0] * (m + 1)
        for j in range(m):
            fwd[j + 1] = min(limit[j + 1], math.sqrt(fwd[j] ** 2 + 2 * ivs[j]["acc"] * ivs[j]["L"]))
        speed = list(fwd)
        speed[m] = 0.0
        for j in range(m - 1, -1, -1):
            speed[j] = min(fwd[j], math.sqrt(speed[j + 1] ** 2 + 2 * ivs[j]["acc"] * ivs[j]["L"]))
        self.starts = []
        self.rest_flags = [v == 0.0 for v in speed[:m]]     # the interval starts at rest
        t = 0.0
        for j, iv in enumerate(ivs):
            a, L = iv["acc"], iv["L"]
            b_in, b_out = speed[j], speed[j + 1]
            peak = min(iv["vmax"], math.sqrt(a * L + 0.5 * (b_in ** 2 + b_out ** 2)))
            peak = max(peak, b_in, b_out)
            d_up = (peak ** 2 - b_in ** 2) / (2 * a)
            d_down = (peak ** 2 - b_out ** 2) / (2 * a)
            d_cruise = max(0.0, L - d_up - d_down)
            iv.update(b_in=b_in, b_out=b_out, peak=peak, t_up=(peak - b_in) / a, t_down=(peak - b_out) / a,
                      d_up=d_up, t_cruise=d_cruise / peak if peak > 0 else 0.0)
            iv["duration"] = iv["t_up"] + iv["t_cruise"] + iv["t_down"]
            self.starts.append(t)
            t += iv["duration"]
        self.duration = t

    @staticmethod
    def _u(iv, tau):
        """Path parameter covered ``tau`` (array) seconds into an interval."""
        a, b_in, peak = iv["acc"], iv["b_in"], iv["peak"]
        t_up, t_c = iv["t_up"], iv["t_cruise"]
        tau = np.clip(tau, 0.0, iv["duration"])
        up = b_in * tau + 0.5 * a * tau * tau
        cruise = iv["d_up"] + peak * (tau - t_up)
        s = tau - t_up - t_c
        down = iv["d_up"] + peak * t_c + peak * s - 0.5 * a * s * s
        u = np.where(tau < t_up, up, np.where(s < 0, cruise, down))
        return np.clip(u, 0.0, iv["L"])

    def speed_at(self, t):
        """Path speed ``t`` seconds after the start (m/s of ``u``)."""
        j = max(0, int(np.searchsorted(self.starts, t, side="right")) - 1)
        iv = self.intervals[j]
        tau = t - self.starts[j]
        if tau < iv["t_up"]:
            return iv["b_in"] + iv["acc"] * tau
        s = tau - iv["t_up"] - iv["t_cruise"]
        return iv["peak"] if s < 0 else max(0.0, iv["peak"] - iv["acc"] * s)

    def poses_at(self, times):
        """TCP positions (N, 3) and orientations (N, 4) at ``times`` (N,) seconds after the start (sorted)."""
        dq = _dq()
        times = np.asarray(times, dtype=float)
        n = len(times)
        pos = np.empty((n, 3))
        rot = np.empty((n, 4))
        if not self.intervals:
            return pos, rot
        bounds = np.searchsorted(times, self.starts[1:], side="left")
        lo = 0
        for j, iv in enumerate(self.intervals):
            hi = int(bounds[j]) if j < len(bounds) else n
            if hi <= lo:
                continue
            frac = self._u(iv, times[lo:hi] - self.starts[j]) / iv["L"]
            if iv["kind"] == "line":
                pos[lo:hi] = iv["pa"][None, :] + frac[:, None] * iv["dp"][None, :]
            else:
                ang = frac * iv["turn"]
                pos[lo:hi] = (iv["centre"][None, :] - iv["rho"] * np.cos(ang)[:, None] * iv["perp"][None, :]
                              + iv["rho"] * np.sin(ang)[:, None] * iv["d1"][None, :])
            rot[lo:hi] = dq.quat_multiply(np.repeat(iv["ra"][None, :], hi - lo, axis=0),
                                          dq.quat_from_rotation_vector(frac[:, None] * iv["w"][None, :]))
            lo = hi
        return pos, rot

    def peak_tool_speeds(self):
        """Largest linear (m/s) and angular (rad/s) TCP speed on the path."""
        lin = max((iv["peak"] * iv["lin"] / iv["L"] for iv in self.intervals), default=0.0)
        ang = max((iv["peak"] * iv["ang"] / iv["L"] for iv in self.intervals), default=0.0)
        return lin, ang

    def time_for_last(self, r):
        """How long the path takes for its last ``r`` metres of TCP travel (within its last interval)."""
        if not self.intervals:
            return 0.0
        iv = self.intervals[-1]
        if iv["lin"] <= 0 or r >= iv["lin"]:
            return iv["duration"]
        remaining = r * iv["L"] / iv["lin"]
        # the last interval ends at rest: decelerating at acc for t_down
        d_down = iv["peak"] ** 2 / (2 * iv["acc"])
        if remaining <= d_down:
            return math.sqrt(2 * remaining / iv["acc"])
        rest = remaining - d_down
        if rest <= iv["peak"] * iv["t_cruise"]:
            return iv["t_down"] + rest / iv["peak"]
        return iv["duration"]


# ---------------------------------------------------------------------------
# small quaternion helpers on numpy (thin wrappers over ur3dq.dualquat kernels)
# ---------------------------------------------------------------------------

def _dq():
    from ur3dq import dualquat

    return dualquat


def _kin():
    from ur3dq import kinematics

    return kinematics


class Machine:
    """The simulated arm.  See the module docstring for the semantics.

    Parameters
    ----------
    robot : ur3dq.robots.Robot or str
        The model (limits, kinematics).
    joints : sequence of 6 float
        Initial joints (rad).
    clock : callable
        Seconds, monotonic (default ``time.monotonic``); tests pass a fake.
    on_message : callable
        ``on_message(kind, text)`` with kind ``"runtime_exception"``,
        ``"text"`` or ``"popup"``.  Called without the machine's lock held,
        in order, from whichever thread caught up with the program.
    can_move : callable
        ``can_move() -> bool``; False refuses motion.  Called without the
        machine's lock held (from ``submit`` and the worker thread): make it
        cheap and non-blocking.
    on_event : callable
        ``on_event(kind, info)`` for the events of the module docstring
        ("Events"), delivered like ``on_message`` and in order with it.
    digital_out, digital_in : int
        Initial output and input bit masks (a replaced arm keeps the cell's I/O).

    Examples
    --------
    >>> class Clock:
    ...     t = 0.0
    ...     def __call__(self):
    ...         return self.t
    >>> clock = Clock()
    >>> m = Machine("UR3", [0] * 6, clock=clock)
    >>> m.submit("movej([0.5, 0, 0, 0, 0, 0], a=1, v=0.5)")    # T = D/v + v/a = 1.5 s
    >>> m.sample().program_running
    True
    >>> clock.t = 0.75; m.sample().q_actual[0]
    0.25
    >>> clock.t = 1.5; s = m.sample(); s.q_actual, s.program_running
    ((0.5, 0.0, 0.0, 0.0, 0.0, 0.0), False)
    >>> m.close()
    """

    def __init__(self, robot, joints, clock=time.monotonic, on_message=None, can_move=None, on_event=None,
                 digital_out=0, digital_in=0, calibration=None):
        self.robot = get_robot(robot)
        #: a ur3dq.calibrated.CalibratedRobot: get_forward_kin, get_actual_tcp_pose, get_inverse_kin and
        #: movej(p[...]) answer in it (movel/movep interpolate on the nominal model: see the controller)
        self.calibration = None if calibration is None or calibration.is_nominal else calibration
        q = tuple(float(v) for v in joints)
        if len(q) != 6 or not all(math.isfinite(v) for v in q):
            raise ValueError(f"joints must be 6 finite numbers, got {joints!r}")
        self._clock = clock
        self._on_message = on_message or (lambda kind, text: None)
        self._can_move_fn = can_move or (lambda: True)
        self._on_event = on_event or (lambda kind, info: None)
        self._can_move = True
        self._lock = threading.RLock()
        self._deliver_lock = threading.RLock()
        self._wake = threading.Event()
        self._messages = deque()
        now = clock()
        self._motion = Still(q, now)
        self._stops = [(now, "j", 1.4)]     # (start time, "j"|"l", deceleration) of the current motion's parts
        self._halt_motion = None
        self._run = None
        self._vt = now
        self._secondary = False
        self._tcp = _ZERO6
        self._payload_mass = 0.0
        self._payload_cog = (0.0, 0.0, 0.0)
        self._dout = int(digital_out) & _IO_MASK
        self._din = int(digital_in) & _IO_MASK
        self._in_motion = False          # a motion_started was reported and its motion_ended not yet
        self._segments = deque([(now, now, 1.0)], maxlen=16)   # recent (t, τ, dτ/dt) of the motion time line
        self._speed_fraction = 1.0
        self._reduced = None             # per-joint speed limits (rad/s) while in reduced mode
        self._stalled = False
        self._peak = None                # the current motion's peak τ-speeds if not its own (stop ramps)
        self._scaling = 1.0              # slider × reduced factor (what speedScaling reports)
        self._rate = 1.0                 # dτ/dt: the scaling, 0 while stalled
        self._map_t = now                # motion time τ = map_tau + rate·(t − map_t)
        self._map_tau = now
        self._last_error = None
        self._pose_hint = None           # (q_end tuple, pose tuple)
        self._closed = False
        self._functions = self._builtins()
        self._thread = threading.Thread(target=self._worker, name="ur3dq-mock-machine", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------
    # public API
    def submit(self, program_text):
        """Run a program (aborting the running one unless it is a ``sec`` program).  Never raises."""
        try:
            text = str(program_text)
            error = None
            program = None
            try:
                program = parse(program_text if isinstance(program_text, OversizedProgram) else text,
                                KNOWN_FUNCTIONS)
            except ScriptError as exc:
                error = exc
            except RecursionError:
                error = ScriptError(1, "program too deeply nested")
            secondary = program.is_secondary if program is not None else text.lstrip().startswith("sec ")
            self._refresh_can_move()
            with self._lock:
                if self._closed:
                    return
                now = self._clock()
                self._catch_up(now)
                if secondary:
                    if error is not None:
                        self._report(error)
                    else:
                        self._run_secondary(program)
                else:
                    mode, acc = self._leading_stop(program)
                    start = self._abort(self._tau(now), mode, acc)
                    if error is not None:
                        self._report(error)
                    else:
                        interp = self._interpreter(program)
                        self._run = _Run(interp.run(), start, program)
                        self._catch_up(now)
            self._wake.set()
        except Exception as exc:  # never raise to the I/O thread
            self._queue("runtime_exception", f"1: internal error of the mock: {exc!r}")
        finally:
            self._flush()

    def sample(self):
        """The arm's state now (:class:`MachineSample`)."""
        with self._lock:
            now = self._clock()
            self._catch_up(now)
            s = self._sample_locked(now)
        self._flush()
        return s

    def stopj(self, a):
        """Abort the program and stop, leading joint decelerating at ``a`` rad/s²."""
        a = float(a)
        if not (a > 0 and math.isfinite(a)):
            raise ValueError(f"deceleration must be a positive number, got {a!r}")
        with self._lock:
            now = self._clock()
            self._catch_up(now)
            self._abort(self._tau(now), "j", a)
        self._flush()
        self._wake.set()

    def pause(self):
        """Abort the program as a new program would (the running move's own deceleration).

        Returns the joint target (6-tuple) of the joint move that was under
        way, or None (no joint move running); the operator program's
        ``pause`` resumes from it.
        """
        with self._lock:
            now = self._clock()
            self._catch_up(now)
            tau = self._tau(now)
            motion = self._motion
            heading = motion.q_end if isinstance(motion, JointChain) and tau < motion.t1 else None
            self._abort(tau)
        self._flush()
        self._wake.set()
        return heading

    def halt(self):
        """Safety stop: abort the program, every joint decelerating at its maximum acceleration."""
        with self._lock:
            now = self._clock()
            self._catch_up(now)
            self._halt_locked(self._tau(now))
        self._flush()
        self._wake.set()

    def set_speed_fraction(self, f):
        """Set the speed slider (clamped to [0.01, 1]); acts at once, on the running motion too."""
        f = float(f)
        if not math.isfinite(f):
            raise ValueError(f"speed fraction must be a number, got {f!r}")
        self._change(lambda: setattr(self, "_speed_fraction", min(1.0, max(0.01, f))))

    @property
    def speed_fraction(self):
        return self._speed_fraction

    def set_reduced(self, limits):
        """Reduced mode: no joint faster than ``limits[i]`` rad/s (6 positive numbers); None ends it."""
        if limits is not None:
            limits = tuple(float(v) for v in limits)
            if len(limits) != 6 or not all(v > 0 and math.isfinite(v) for v in limits):
                raise ValueError(f"reduced joint speeds must be 6 positive numbers, got {limits!r}")
        self._change(lambda: setattr(self, "_reduced", limits))

    @property
    def reduced_limits(self):
        """The reduced-mode joint speed limits (rad/s), or None when not reduced."""
        return self._reduced

    def set_digital_outputs(self, mask, bits, source="rtde"):
        """Set the output bits under ``mask`` to those of ``bits`` (0-7 standard, 8-15 configurable, 16-17 tool).

        The running program first catches up to now; each changed bit is a
        ``"digital_output"`` event (``source`` names who set it).
        """
        mask, bits = int(mask) & _IO_MASK, int(bits)
        with self._lock:
            now = self._clock()
            if not self._closed:
                self._catch_up(now)
            new = (self._dout & ~mask) | (bits & mask)
            self._io_events("digital_output", self._dout, new, now, source)
            self._dout = new
        self._flush()
        self._wake.set()

    def set_digital_inputs(self, mask, bits, source="outside", quiet=False):
        """Set the input bits under ``mask`` to those of ``bits`` (the world outside the controller).

        The running program first catches up to now with the old values
        (see "Digital I/O"); each changed bit is a ``"digital_input"`` event
        unless ``quiet``.
        """
        mask, bits = int(mask) & _IO_MASK, int(bits)
        with self._lock:
            now = self._clock()
            if not self._closed:
                self._catch_up(now)
            new = (self._din & ~mask) | (bits & mask)
            if not quiet:
                self._io_events("digital_input", self._din, new, now, source)
            self._din = new
        self._flush()
        self._wake.set()

    @property
    def digital_out(self):
        """The output bit mask now."""
        with self._lock:
            if not self._closed:
                self._catch_up(self._clock())
            bits = self._dout
        self._flush()
        return bits

    @property
    def digital_in(self):
        """The input bit mask now."""
        return self._din

    def stall(self, on=True):
        """Freeze the arm's motion where it is (``on=False`` lets it go on); the program keeps running."""
        self._change(lambda: setattr(self, "_stalled", bool(on)))

    @property
    def stalled(self):
        return self._stalled

    @property
    def speed_scaling(self):
        """Effective speed scaling now: slider × reduced-mode factor."""
        return self._scaling

    def _change(self, setter):
        with self._lock:
            if not self._closed:
                self._catch_up(self._clock())
            setter()
            self._retime()
        self._flush()
        self._wake.set()

    def close(self):
        """Stop the worker thread and the program; idempotent.  No thread remains afterwards."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._run is not None:
                self._run.gen.close()
                self._run = None
        self._wake.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------
    # time line
    def _tau(self, now):
        """Motion time at clock time ``now`` (``now`` itself while nothing ever scaled time)."""
        if self._rate == 1.0 and self._map_tau == self._map_t:
            return now
        return self._map_tau + self._rate * (now - self._map_t)

    def _current_peak(self):
        return self._peak if self._peak is not None else self._motion.peak_speeds()

    def _retime(self, tau_at=None):
        """Recompute the scaling; a change of dτ/dt takes effect at motion time ``tau_at`` (default: now).

        Scaling = slider × reduced factor, the factor being the largest
        number <= 1 that keeps every joint of the current motion at or below
        its reduced limit (1 while standing).
        """
        now = self._clock()
        tau = self._tau(now) if tau_at is None else tau_at
        scaling = self._speed_fraction
        if self._reduced is not None and tau < self._motion.t1:
            for limit, peak in zip(self._reduced, self._current_peak()):
                if peak * scaling > limit:
                    scaling = limit / peak
        self._scaling = scaling
        rate = 0.0 if self._stalled else scaling
        if rate == self._rate:
            return
        if tau_at is None or self._rate == 0.0 or tau_at >= self._tau(now):
            t_at, tau_at = now, self._tau(now)
        elif tau_at <= self._map_tau:
            t_at, tau_at = self._map_t, self._map_tau
        else:
            t_at = self._map_t + (tau_at - self._map_tau) / self._rate
        self._map_t, self._map_tau, self._rate = t_at, tau_at, rate
        if self._segments and self._segments[-1][1] >= tau_at:
            self._segments.pop()
        self._segments.append((t_at, tau_at, rate))

    def _clock_at(self, tau, now):
        """The clock time at which motion time ``tau`` was (is) reached, at most ``now``.

        Exact over the last few changes of the time line's rate; a frozen
        segment (stall) maps to ``now``, where whatever happens at the
        frozen motion time is being done.
        """
        if self._rate == 1.0 and self._map_tau == self._map_t:
            return min(tau, now)
        for t, start, rate in reversed(self._segments):
            if tau >= start:
                return now if rate <= 0 else min(now, t + (tau - start) / rate)
        t, start, _ = self._segments[0]
        return min(now, t + (tau - start))

    def _settle(self, now, before):
        """Reduced mode: back to the slider's rate when the motion ends (at its end, if not after ``before``)."""
        if self._reduced is None or self._scaling == self._speed_fraction:
            return
        t1 = self._motion.t1
        if (before is None or t1 <= before) and self._tau(now) >= t1:
            self._retime(t1)

    def _catch_up(self, now):
        run = self._run
        deadline = None
        while True:
            self._settle(now, run.wake if run is not None else None)
            if run is None or run.wake > self._tau(now):
                break
            self._note_end(run.wake, now)       # a move's end comes before the statement after it
            self._vt = run.wake
            try:
                wake = next(run.gen)
                if wake is None:        # a pause in zero virtual time (long computation)
                    if deadline is None:
                        deadline = time.perf_counter() + _SLICE
                    elif time.perf_counter() > deadline:
                        self._wake.set()    # the worker continues; callers get the lock back
                        return
                    continue
            except StopIteration:
                self._run = None
            except _ProtectiveStop:
                self._run = None            # the message is queued; the arm ramps down
            except ScriptError as exc:
                self._run = None
                self._report(exc)
            except RecursionError:
                self._run = None
                self._report(ScriptError(1, "program too deeply nested"))
            except Exception as exc:  # a bug of the mock: report, never raise
                self._run = None
                self._report(ScriptError(1, f"internal error of the mock: {exc!r}"))
            else:
                run.wake = max(float(wake), self._vt)
            run = self._run
        self._note_end(self._tau(now), now)

    def _note_end(self, upto, now):
        """Report ``motion_ended`` if the reported motion has come to rest by motion time ``upto``."""
        motion = self._motion
        if self._in_motion and motion.t1 <= upto:
            self._in_motion = False
            self._queue_event("motion_ended", joints=tuple(motion.q_end), time=self._clock_at(motion.t1, now))

    def _sample_locked(self, now):
        tau = self._tau(now)
        q, qd = self._motion.state(tau)
        if self._rate != 1.0:
            qd = tuple(v * self._rate for v in qd)
        moving = tau < self._motion.t1
        hint = None
        if self._pose_hint is not None and not moving and self._pose_hint[0] == q:
            hint = self._pose_hint[1]
        return MachineSample(
            time=now, q_actual=q, q_target=q, qd_actual=qd,
            program_running=self._run is not None or moving,
            tcp=self._tcp, payload_mass=self._payload_mass, payload_cog=self._payload_cog,
            digital_out=self._dout, speed_scaling=self._scaling, last_error=self._last_error,
            moving=moving, pose_hint=hint, speed_fraction=self._speed_fraction, digital_in=self._din)

    def _state(self, t=None):
        return self._motion.state(self._vt if t is None else t)

    def _set_motion(self, motion, stops, keep_peak=False):
        """Make ``motion`` the arm's; ``keep_peak`` (stop ramps): keep the reduced-mode factor."""
        now = self._clock()
        self._note_end(motion.t0, now)
        moves = motion.t1 > motion.t0
        if moves != self._in_motion:
            kind = "motion_started" if moves else "motion_ended"
            self._queue_event(kind, joints=tuple(motion.state(motion.t0)[0]), time=self._clock_at(motion.t0, now))
            self._in_motion = moves
        peak = None
        if keep_peak:
            peak = tuple(max(a, b) for a, b in zip(self._current_peak(), motion.peak_speeds()))
        self._motion = motion
        self._peak = peak
        self._stops = stops
        self._halt_motion = None
        self._pose_hint = None
        if self._reduced is not None or self._scaling != self._speed_fraction:
            self._retime(motion.t0)

    def _abort(self, now, mode=None, acc=None):
        """Abort the program; ramp the arm down; return when the arm is still (>= now, motion time)."""
        if self._run is not None:
            self._run.gen.close()
            self._run = None
        motion = self._motion
        if now >= motion.t1:
            return now
        q, qd = motion.state(now)
        if self._stalled:            # a stalled arm stands already
            self._set_motion(Still(q, now), [(now, "j", 1.4)])
            return now
        if mode is None:
            mode, acc = self._stops[0][1], self._stops[0][2]
            for start, m, a in self._stops:
                if start <= now:
                    mode, acc = m, a
        duration = self._stop_duration(q, qd, mode, acc)
        if duration <= 0:
            self._set_motion(Still(q, now), [(now, "j", 1.4)])
            return now
        self._set_motion(JointRamp(q, qd, now, duration), [(now, mode, acc)], keep_peak=True)
        return self._motion.t1

    def _halt_locked(self, now):
        if self._run is not None:
            self._run.gen.close()
            self._run = None
        motion = self._motion
        if now >= motion.t1 or motion is self._halt_motion:
            return
        q, qd = motion.state(now)
        # every joint at its maximum acceleration in real time: a/s² on motion time
        s = self._rate
        duration = s * s * max(abs(v) / a for v, a in zip(qd, self.robot.max_joint_acc)) if s > 0 else 0.0
        if duration <= 0:
            self._set_motion(Still(q, now), [(now, "j", 1.4)])
        else:
            self._set_motion(JointRamp(q, qd, now, duration), [(now, "j", float(max(self.robot.max_joint_acc)))],
                             keep_peak=True)
        self._halt_motion = self._motion

    def _stop_duration(self, q, qd, mode, acc):
        if not any(qd):
            return 0.0
        if mode == "l":
            lin, ang = self._tool_speed(q, qd)
            speed = lin if lin > 1e-9 else ang
            return speed / acc if speed > 0 else ramp_duration(qd, acc)
        return ramp_duration(qd, acc)

    def _tool_speed(self, q, qd):
        """TCP linear (m/s) and angular (rad/s) speed at joints q moving at qd."""
        dq = _dq()
        h = 1e-4
        qa = np.asarray(q, dtype=float)
        qv = np.asarray(qd, dtype=float)
        c = _kin().fk_batch(np.stack([qa - h * qv, qa + h * qv]), self.robot, tcp=self._tcp_or_none())
        p = dq.dq_translation(c)
        lin = float(np.linalg.norm(p[1] - p[0]) / (2 * h))
        rel = dq.quat_multiply(dq.quat_conjugate(c[0, :4]), c[1, :4])
        ang = float(np.linalg.norm(dq.rotation_vector_from_quat(rel)) / (2 * h))
        return lin, ang

    def _leading_stop(self, program):
        """(mode, acc) if the program starts with stopj(a)/stopl(a) with a constant a, else (None, None)."""
        from .script import ExprStmt, Num

        if program is None or not program.body:
            return None, None
        first = program.body[0]
        if isinstance(first, ExprStmt) and first.call.name in ("stopj", "stopl"):
            call = first.call
            arg = call.args[0] if call.args else call.kwargs.get("a")
            if isinstance(arg, Num) and not isinstance(arg.value, bool) and arg.value > 0:
                return ("j" if call.name == "stopj" else "l"), float(arg.value)
        return None, None

    # ------------------------------------------------------------------
    # messages and the worker
    def _queue(self, kind, text):
        if len(text) > _MAX_MESSAGE:
            text = text[:_MAX_MESSAGE - 1] + "…"
        self._messages.append((kind, text))

    def _queue_event(self, event, **info):
        self._messages.append((_EVENT, (event, info)))

    def _io_events(self, event, old, new, t, source):
        """Queue one ``event`` per bit that differs between masks ``old`` and ``new`` (clock time ``t``)."""
        changed = (old ^ new) & _IO_MASK
        bit = 0
        while changed >> bit:
            if changed >> bit & 1:
                kind, number = io_name(bit)
                self._queue_event(event, kind=kind, number=number, value=bool(new >> bit & 1), source=source,
                                  time=t)
            bit += 1

    def _report(self, error):
        text = str(error)
        if len(text) > _MAX_MESSAGE:
            text = text[:_MAX_MESSAGE - 1] + "…"
        self._last_error = text
        self._queue("runtime_exception", text)

    def _flush(self):
        with self._deliver_lock:
            while True:
                try:
                    kind, text = self._messages.popleft()
                except IndexError:
                    return
                try:
                    if kind is _EVENT:
                        self._on_event(*text)
                    else:
                        self._on_message(kind, text)
                except Exception:
                    pass

    def _refresh_can_move(self):
        try:
            self._can_move = bool(self._can_move_fn())
        except Exception:
            self._can_move = False
        return self._can_move

    def _worker(self):
        while True:
            can = self._refresh_can_move()
            with self._lock:
                if self._closed:
                    return
                now = self._clock()
                self._catch_up(now)
                tau = self._tau(now)
                moving = tau < self._motion.t1
                if moving and not can:
                    self._halt_locked(tau)
                    tau = self._tau(now)
                    moving = tau < self._motion.t1
                if self._run is not None:
                    wait = self._run.wake - tau
                elif moving:
                    wait = self._motion.t1 - tau
                else:
                    wait = _IDLE_POLL
                if (self._run is not None or moving) and self._rate != 1.0:
                    wait = wait / self._rate if self._rate > 0 else _POLL
                wait = min(max(wait, 0.001), _POLL if (self._run is not None or moving) else _IDLE_POLL)
            self._flush()
            self._wake.wait(wait)
            self._wake.clear()

    # ------------------------------------------------------------------
    # interpreter wiring
    def _interpreter(self, program, secondary=False):
        return Interpreter(program, self._functions, index_setters={"digital_out": self._legacy_digital_out},
                           chain=self._chain, blend_radius=self._blend_radius, blendable=("movej", "movel", "movep"),
                           max_steps=_SEC_STEPS if secondary else MAX_STEPS,
                           pause_every=0 if secondary else _PAUSE_EVERY)

    def _run_secondary(self, program):
        interp = self._interpreter(program, secondary=True)
        gen = interp.run()
        self._secondary = True
        try:
            next(gen)
        except StopIteration:
            return
        except ScriptError as exc:
            self._report(exc)
            return
        except Exception as exc:
            self._report(ScriptError(1, f"internal error of the mock: {exc!r}"))
            return
        finally:
            self._secondary = False
        gen.close()
        self._report(ScriptError(1, "a secondary program may not wait"))  # pragma: no cover - builtins refuse first

    def _no_secondary(self, name, line):
        if self._secondary:
            raise ScriptError(line, f"{name}() is not allowed in a secondary program (it takes time)")

    def _check_can_move(self, name, line):
        self._no_secondary(name, line)
        if not self._can_move:
            raise ScriptError(line, f"{name}(): the robot cannot move (not RUNNING, or stopped by the safety system)")

    def _wait_still(self):
        """Generator: wait until the arm is still (e.g. after speedj's deceleration)."""
        if self._vt < self._motion.t1:
            yield self._motion.t1

    def _builtins(self):
        f = {
            "movej": self._fn_movej,
            "movel": self._fn_movel,
            "movep": self._fn_movep,
            "movec": self._fn_movec,
            "speedj": self._fn_speedj,
            "speedl": self._fn_speedl,
            "stopj": self._fn_stopj,
            "stopl": self._fn_stopl,
            "sleep": self._fn_sleep,
            "sync": self._fn_sync,
            "textmsg": self._fn_textmsg,
            "popup": self._fn_popup,
            "set_tcp": self._fn_set_tcp,
            "set_payload": self._fn_set_payload,
            "set_payload_mass": self._fn_set_payload_mass,
            "set_payload_cog": self._fn_set_payload_cog,
            "set_standard_digital_out": self._digital_setter("set_standard_digital_out", 0, 8),
            "set_configurable_digital_out": self._digital_setter("set_configurable_digital_out", 8, 8),
            "set_tool_digital_out": self._digital_setter("set_tool_digital_out", 16, 2),
            "set_digital_out": self._fn_set_digital_out,
            "get_standard_digital_out": self._digital_getter("get_standard_digital_out", False, 0, 8),
            "get_configurable_digital_out": self._digital_getter("get_configurable_digital_out", False, 8, 8),
            "get_tool_digital_out": self._digital_getter("get_tool_digital_out", False, 16, 2),
            "get_standard_digital_in": self._digital_getter("get_standard_digital_in", True, 0, 8),
            "get_configurable_digital_in": self._digital_getter("get_configurable_digital_in", True, 8, 8),
            "get_tool_digital_in": self._digital_getter("get_tool_digital_in", True, 16, 2),
            "get_digital_out": self._legacy_getter("get_digital_out", False),
            "get_digital_in": self._legacy_getter("get_digital_in", True),
            "get_actual_joint_positions": self._fn_get_joints,
            "get_target_joint_positions": self._fn_get_joints,
            "get_actual_joint_speeds": self._fn_get_joint_speeds,
            "get_actual_tcp_pose": self._fn_get_tcp_pose,
            "get_target_tcp_pose": self._fn_get_tcp_pose,
            "get_forward_kin": self._fn_get_forward_kin,
            "get_inverse_kin": self._fn_get_inverse_kin,
            "is_steady": lambda args, kw, line: self._vt >= self._motion.t1,
            "pose_trans": self._fn_pose_trans,
            "pose_inv": self._fn_pose_inv,
        }
        for name in ("set_gravity", "set_analog_out", "set_standard_analog_out", "set_tool_voltage",
                     "freedrive_mode", "end_freedrive_mode", "teach_mode", "end_teach_mode"):
            f[name] = lambda args, kw, line: None
        for name, fn, n in (("sqrt", math.sqrt, 1), ("sin", math.sin, 1), ("cos", math.cos, 1),
                            ("tan", math.tan, 1), ("asin", math.asin, 1), ("acos", math.acos, 1),
                            ("atan", math.atan, 1), ("atan2", math.atan2, 2), ("floor", math.floor, 1),
                            ("ceil", math.ceil, 1), ("pow", math.pow, 2), ("d2r", math.radians, 1),
                            ("r2d", math.degrees, 1)):
            f[name] = self._math(name, fn, n)
        f["norm"] = self._fn_norm
        return f

    # ------------------------------------------------------------------
    # motion built-ins
    def _blend_radius(self, name, args, kwargs, line):
        spec = _MOVE_SPECS[name]
        b = _bind(name, spec, args, kwargs, line)
        return _number(b["r"], f"{name}(): r", line)

    def _chain(self, calls, line):
        """Run consecutive moves blended with r > 0 (generator); see the module docstring, "Blends"."""
        blocks = []
        for call in calls:
            kind = "j" if call[0] == "movej" else "l"
            if blocks and blocks[-1][0] == kind:
                blocks[-1][1].append(call)
            else:
                blocks.append((kind, [call]))
        return self._run_blocks(blocks)

    def _fn_movej(self, args, kwargs, line):
        return self._run_blocks([("j", [("movej", args, kwargs, line)])])

    def _fn_movel(self, args, kwargs, line):
        return self._run_blocks([("l", [("movel", args, kwargs, line)])])

    def _fn_movep(self, args, kwargs, line):
        return self._run_blocks([("l", [("movep", args, kwargs, line)])])

    def _run_blocks(self, blocks):
        """Plan blocks of moves (movej runs, movel/movep runs) joined by blends, then run them.

        Everything is planned before the arm moves (argument errors, joint
        targets outside the limits: runtime exception, no motion).  A path
        the joints cannot follow (joint speed above the limit, leaving the
        workspace or the joint limits on the way) is run up to the last point
        that can be followed and ends there in a protective stop.
        """
        name0, line0 = blocks[0][1][0][0], blocks[0][1][0][3]
        self._check_can_move(name0, line0)
        yield from self._wait_still()
        q_start = tuple(self._state()[0])
        t_end = self._vt
        parts, stops, windows = [], [], []
        previous = None          # (kind, plan) of the block before
        violation = None
        hint = None
        for kind, calls in blocks:
            plan = self._plan_joint(calls, q_start) if kind == "j" else self._plan_linear(calls, q_start)
            if plan["empty"]:
                hint = plan["hint"] if plan["hint"] is not None else hint
                continue
            overlap = 0.0
            if previous is not None and previous[1]["r_last"] > 0:
                overlap = min(self._decel_time(*previous), self._accel_time(kind, plan),
                              self._time_for_last(*previous))
            start = t_end - overlap
            if kind == "j":
                traj = JointChain(q_start, start, [(m[0], m[1], m[2]) for m in plan["moves"]])
                stops += [(s, "j", m[1].acc) for s, m in zip(traj.starts, plan["moves"])]
                found = None
            else:
                traj, found = self._follow_path(plan, q_start, start)
                stops += [(start + s, "l", iv["acc"]) for s, iv in zip(plan["path"].starts, plan["path"].intervals)]
            if overlap > 0:
                windows.append((start, t_end, plan["calls"][0][3]))
            parts.append((traj, q_start))
            hint = plan["hint"]
            if found is not None:
                violation = found
                break
            q_start, t_end = traj.q_end, traj.t1
            previous = (kind, plan)
        if not parts:
            return None
        motion = parts[0][0] if len(parts) == 1 else _Superposition(parts)
        for w_start, w_end, line in windows:
            found = self._check_blend(motion, w_start, min(w_end, violation.time if violation else w_end), line)
            if found is not None:
                violation = found
                break
        yield from self._execute(motion, sorted(stops), violation, hint)
        return None

    def _execute(self, motion, stops, violation, hint):
        """Make ``motion`` the arm's and wait for its end, or for its protective stop (generator)."""
        self._set_motion(motion, stops or [(motion.t0, "j", 1.4)])
        if violation is not None:
            yield violation.time
            if self._motion is motion:
                self._protective_halt(violation)
            return
        yield motion.t1
        if hint is not None and self._motion is motion:
            self._pose_hint = (motion.q_end, hint)

    def _protective_halt(self, violation):
        """Protective stop at ``violation``: every joint decelerates at its maximum acceleration; the program ends."""
        q, qd = violation.q, violation.qd
        s = self._rate
        duration = s * s * max(abs(v) / a for v, a in zip(qd, self.robot.max_joint_acc)) if s > 0 else 0.0
        if duration <= 0:
            self._set_motion(Still(q, violation.time), [(violation.time, "j", 1.4)])
        else:
            self._set_motion(JointRamp(q, qd, violation.time, duration),
                             [(violation.time, "j", float(max(self.robot.max_joint_acc)))], keep_peak=True)
        self._halt_motion = self._motion
        self._queue("protective_stop", violation.text)
        raise _ProtectiveStop(violation.text)

    def _check_blend(self, motion, t_a, t_b, line):
        """The first point of a mixed blend (motion time ``t_a..t_b``) where a joint is too fast, or None."""
        if t_b <= t_a:
            return None
        vmax = np.asarray(self.robot.max_joint_speed) * (1 + 1e-6)
        times = np.linspace(t_a, t_b, max(2, int(math.ceil((t_b - t_a) / 0.002)) + 1))
        last = None
        for t in times:
            q, qd = motion.state(float(t))
            over = np.nonzero(np.abs(qd) > vmax)[0]
            if len(over):
                i = int(over[0])
                q_at, qd_at, t_at = last if last is not None else (q, qd, float(t))
                return _Violation(t_at, tuple(q_at), tuple(qd_at),
                                  f"C{PROTECTIVE_STOP_CODE}: Protective stop: joint speed limit: {JOINT_NAMES[i]} "
                                  f"(joint {i}) would move at {abs(qd[i]):.3g} rad/s, above its limit of "
                                  f"{self.robot.max_joint_speed[i]:.3g} rad/s, in the blend into line {line}")
            last = (q, qd, float(t))
        return None

    @staticmethod
    def _decel_time(kind, plan):
        if kind == "j":
            return plan["moves"][-1][1].ramp_time
        return plan["path"].intervals[-1]["t_down"]

    @staticmethod
    def _accel_time(kind, plan):
        if kind == "j":
            return plan["moves"][0][1].ramp_time
        return plan["path"].intervals[0]["t_up"]

    def _time_for_last(self, kind, plan):
        """How long the block takes for the last ``r`` metres of its TCP travel (r of its last move)."""
        r = plan["r_last"]
        if kind == "l":
            return plan["path"].time_for_last(r)
        last = plan["moves"][-1]
        if last[1].distance == 0:
            return 0.0
        remaining = self._remaining_within(last[3], np.array(last[0]), r)
        return last[1].time_before_end(remaining * last[1].distance)

    def _plan_joint(self, calls, q_start):
        """Arguments, targets and blended profiles of consecutive movej (no motion yet)."""
        prev = np.array(q_start)
        moves = []
        radii = []
        hint = None
        for name, args, kwargs, line in calls:
            b = _bind(name, _MOVE_SPECS["movej"], args, kwargs, line)
            a = _number(b["a"], "movej(): a", line)
            v = _number(b["v"], "movej(): v", line)
            t = _number(b["t"], "movej(): t", line)
            r = _number(b["r"], "movej(): r", line)
            if a <= 0 or v <= 0 or t < 0 or r < 0:
                raise ScriptError(line, f"movej(): need a > 0, v > 0, t >= 0, r >= 0 (got a={a:g}, v={v:g}, t={t:g}, r={r:g})")
            target = b["q"]
            if isinstance(target, Pose):
                pose = tuple(target)
                target = self._solve(pose, prev, self._tcp, line, "movej")
                hint = pose
            else:
                target = _joints_arg(target, "movej(): q", line)
                hint = None
            self._check_limits(target, "movej", line)
            profile = self._joint_profile(prev, np.array(target), a, v, t, line, "movej")
            moves.append([target, profile, 0.0, prev])
            radii.append(r)
            prev = np.array(target)
        for k in range(1, len(moves)):
            before, after = moves[k - 1], moves[k]
            r = radii[k - 1]
            if r <= 0 or before[1].distance == 0 or after[1].distance == 0:
                continue
            remaining = self._remaining_within(before[3], np.array(before[0]), r)
            t_r = before[1].time_before_end(remaining * before[1].distance)
            after[2] = min(before[1].ramp_time, after[1].ramp_time, t_r)
        moving = [m for m in moves if m[1].distance > 0]
        return {"kind": "j", "calls": calls, "moves": moving, "empty": not moving, "hint": hint,
                "r_last": radii[-1] if moving and moving[-1] is moves[-1] else 0.0}

    def _joint_profile(self, q_from, q_to, a, v, t, line, name):
        delta = q_to - q_from
        distance = float(np.max(np.abs(delta)))
        if distance == 0:
            return Trapezoid.plan(0.0, a, v)
        profile = Trapezoid.plan(distance, a, v)
        if t > 0:
            profile = profile.stretched(t)
            v_cmd, a_cmd = profile.peak, profile.acc
        else:
            v_cmd, a_cmd = v, a
        ratio = np.abs(delta) / distance
        for i in range(6):
            if ratio[i] == 0:
                continue
            vi, ai = v_cmd * ratio[i], a_cmd * ratio[i]
            vmax, amax = float(self.robot.max_joint_speed[i]), float(self.robot.max_joint_acc[i])
            if vi > vmax * (1 + _LIMIT_TOL):
                raise ScriptError(line, f"{name}(): joint {i} would move at {vi:.4g} rad/s, above its limit of {vmax:.4g} rad/s")
            if ai > amax * (1 + _LIMIT_TOL):
                raise ScriptError(line, f"{name}(): joint {i} would accelerate at {ai:.4g} rad/s², above its limit of {amax:.4g} rad/s²")
        return profile

    def _check_limits(self, q, name, line):
        lim = self.robot.joint_limits
        for i, v in enumerate(q):
            lo, hi = float(lim[i, 0]), float(lim[i, 1])
            if not lo <= v <= hi:
                raise ScriptError(line, f"{name}(): joint {i} target {v:.6g} rad is outside its limits [{lo:.6g}, {hi:.6g}] rad")

    def _remaining_within(self, q_a, q_b, r):
        """Fraction of the joint line a→b, counted back from b, whose TCP points lie within r of b's."""
        kin = _kin()
        dq = _dq()
        lam = np.linspace(1.0, 0.0, 65)
        qs = q_a[None, :] + (q_b - q_a)[None, :] * lam[:, None]
        p = dq.dq_translation(kin.fk_batch(qs, self.robot, tcp=self._tcp_or_none()))
        dist = np.linalg.norm(p - p[0], axis=1)
        outside = np.nonzero(dist >= r)[0]
        if len(outside) == 0:
            return 1.0
        j = int(outside[0])
        lo, hi = lam[j], lam[j - 1]       # dist(lo) >= r > dist(hi)
        pb = p[0]
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            qm = q_a + (q_b - q_a) * mid
            pm = dq.dq_translation(kin.fk_batch(qm[None, :], self.robot, tcp=self._tcp_or_none()))[0]
            if np.linalg.norm(pm - pb) >= r:
                lo = mid
            else:
                hi = mid
        return 1.0 - 0.5 * (lo + hi)

    def _tcp_or_none(self):
        return None if not any(self._tcp) else self._tcp

    def _solve(self, pose, near, tcp, line, name):
        kin = _kin()
        dq = _dq()
        from ur3dq.errors import UnreachableError

        try:
            target = dq.DualQuaternion.from_pose_vector(pose)
            if self.calibration is not None:
                # the controller solves poses in its own calibrated model (get_inverse_kin, movej(p[...]))
                from ur3dq.calibrated import inverse_kinematics_calibrated

                sols = inverse_kinematics_calibrated(target, self.calibration, near=near,
                                                     tcp=None if not any(tcp) else tcp)
            else:
                sols = kin.inverse_kinematics(target, self.robot, near=near, tcp=None if not any(tcp) else tcp)
        except ValueError as exc:
            raise ScriptError(line, f"{name}(): invalid pose {_fmt(pose)}: {exc}") from None
        if len(sols) == 0:
            raise ScriptError(line, f"{name}(): no inverse-kinematics solution for p{_fmt(pose)}")
        try:
            q = kin.choose(sols, np.asarray(near, dtype=float), self.robot.joint_limits)
        except UnreachableError:
            raise ScriptError(line, f"{name}(): p{_fmt(pose)} is reachable only outside the joint limits") from None
        return tuple(float(v) for v in q)

    # Cartesian moves ------------------------------------------------------
    def _tcp_pose_arrays(self, q):
        """(position (3,), quaternion (4,)) of the TCP at joints q."""
        dq = _dq()
        c = _kin().fk_batch(np.asarray(q, dtype=float)[None, :], self.robot, tcp=self._tcp_or_none())[0]
        return dq.dq_translation(c), c[:4].copy()

    def _target_pose_arrays(self, value, what, line, prev_joints):
        """A movel target (pose or joints) as (position, quaternion, joint target or None, pose hint)."""
        dq = _dq()
        if isinstance(value, Pose):
            pose = tuple(value)
            return np.array(pose[:3]), dq.quat_from_rotation_vector(np.array(pose[3:])), None, pose
        joints = _joints_arg(value, what, line)
        self._check_limits(joints, what.split("(")[0], line)
        p, r = self._tcp_pose_arrays(joints)
        return p, r, joints, None

    def _plan_linear(self, calls, q_start):
        """Arguments and the TCP path (:class:`_CartesianPath`) of consecutive movel/movep (no motion yet)."""
        dq = _dq()
        p0, r0 = self._tcp_pose_arrays(q_start)
        p_prev, r_prev = p0, r0
        moves = []
        targets = []       # pose targets: (position, quaternion, name, line, pose)
        joint_target = None
        hint = None
        for k, (name, args, kwargs, line) in enumerate(calls):
            if k % 32 == 31:
                time.sleep(0)           # let the state stream's threads in (see _joint_table)
            b = _bind(name, _MOVE_SPECS[name], args, kwargs, line)
            a = _number(b["a"], f"{name}(): a", line)
            v = _number(b["v"], f"{name}(): v", line)
            t = _number(b.get("t", 0.0), f"{name}(): t", line)
            r = _number(b["r"], f"{name}(): r", line)
            if a <= 0 or v <= 0 or t < 0 or r < 0:
                raise ScriptError(line, f"{name}(): need a > 0, v > 0, t >= 0, r >= 0 (got a={a:g}, v={v:g}, t={t:g}, r={r:g})")
            p, rq, joint_target, hint = self._target_pose_arrays(b["pose"], f"{name}(): pose", line, q_start)
            if joint_target is None:
                targets.append((p, rq, name, line, tuple(b["pose"])))
            if t > 0:     # movel(..., t): the move's own trapezoid stretched to t sets its speed and acceleration
                w = dq.rotation_vector_from_quat(dq.quat_multiply(dq.quat_conjugate(r_prev), rq))
                D = max(float(np.linalg.norm(p - p_prev)), float(np.linalg.norm(w)))
                if D > 0:
                    stretched = Trapezoid.plan(D, a, v).stretched(t)
                    a, v = stretched.acc, stretched.peak
            moves.append({"p": p, "rot": rq, "a": a, "v": v, "r": r, "movel": name == "movel"})
            p_prev, r_prev = p, rq
        if targets:                         # an unreachable target is refused before motion, as for movej
            coeffs = dq.dq_from_rotation_translation(np.array([t[1] for t in targets]), np.array([t[0] for t in targets]))
            _, valid = _kin().ik_batch(coeffs, self.robot, tcp=self._tcp_or_none(), reference=np.asarray(q_start))
            for (_, _, name, line, pose), ok in zip(targets, valid.any(axis=1)):
                if not ok:
                    raise ScriptError(line, f"{name}(): no inverse-kinematics solution for p{_fmt(pose)}")
        path = _CartesianPath(p0, r0, moves)
        empty = not path.intervals
        if empty and joint_target is not None and tuple(joint_target) != tuple(q_start):
            raise ScriptError(calls[-1][3], f"{calls[-1][0]}(): the joint target is the current pose in another configuration")
        return {"kind": "l", "calls": calls, "path": path, "empty": empty, "hint": hint,
                "joint_target": joint_target, "r_last": moves[-1]["r"] if moves else 0.0}

    def _follow_path(self, plan, q_start, t_start):
        """Joints along a planned TCP path from ``q_start`` at ``t_start``: (trajectory, violation or None)."""
        path = plan["path"]
        name, line = plan["calls"][-1][0], plan["calls"][-1][3]
        lin, ang = path.peak_tool_speeds()
        rel = self._table_times(path.duration, lin, ang)
        # the arm comes to rest at the ends and at every r = 0 corner: nodes there and every 1 ms
        # within 20 ms of it, so that the tabulated speed goes down to (almost) zero where it stops
        rests = [0.0, path.duration] + [t for t, b in zip(path.starts, path.rest_flags) if b]
        extra = [np.clip(t + np.arange(-_REST_SPAN, _REST_SPAN + 1e-12, _REST_STEP), 0.0, path.duration) for t in rests]
        rel = np.unique(np.concatenate([rel, np.asarray(path.starts)] + extra))
        rel = rel[np.concatenate([[True], np.diff(rel) > 1e-9])]
        rel[-1] = path.duration
        pos, rot = path.poses_at(rel)
        pos[-1], rot[-1] = path.end_position, path.end_rotation
        return self._joint_table(q_start, t_start + rel, pos, rot, plan["joint_target"], name, line)

    @staticmethod
    def _table_times(duration, max_lin, max_ang):
        """Node times (from 0) of a Cartesian table: <= 1 mm, 0.01 rad and 20 ms apart (at most 5000 nodes)."""
        dt = _STEP_T
        if max_lin > 0:
            dt = min(dt, _STEP_POS / max_lin)
        if max_ang > 0:
            dt = min(dt, _STEP_ROT / max_ang)
        n = int(min(_MAX_TABLE, max(2, math.ceil(duration / dt) + 1)))
        return np.linspace(0.0, duration, n)

    def _joint_table(self, q0, times, pos, rot, joint_target, name, line):
        """Follow TCP poses with IK near the previous point: (trajectory, violation or None).

        The joints are checked node by node: a step that needs a joint faster
        than ``robot.max_joint_speed`` (on motion time, before the speed
        slider), a pose without IK solution or a joint leaving its limits ends
        the table at the last good node with a :class:`_Violation` there.
        """
        dq = _dq()
        kin = _kin()
        n = len(times)
        coeffs = dq.dq_from_rotation_translation(rot, pos)
        sols, valid = kin.ik_batch(coeffs, self.robot, tcp=self._tcp_or_none(), reference=np.asarray(q0, dtype=float))
        joints = np.empty((n, 6))
        joints[0] = q0
        prev = np.asarray(q0, dtype=float)
        lim = self.robot.joint_limits
        vmax = np.asarray(self.robot.max_joint_speed, dtype=float)
        where = f"the {name}() path of line {line}"
        for k in range(1, n):
            if k % 64 == 0:
                # a long path is planned in the program's thread; give the GIL to the threads that
                # stream the state now and then, as a controller streams while it plans
                time.sleep(0)
            cand = sols[k][valid[k]]
            best = self._nearest(cand, prev)
            step_t = times[k] - times[k - 1]
            speed = np.abs(best - prev) / step_t if best is not None else None
            if best is None or np.any(speed > vmax * (1 + 1e-6)):
                # the batch takes a singular θ6 from q0; retry this point with the previous joints
                cand = kin.inverse_kinematics(coeffs[k], self.robot, near=prev, tcp=self._tcp_or_none())
                best = self._nearest(cand, prev)
                if best is None:
                    return self._stopped_table(times, joints, k, (
                        f"C{PROTECTIVE_STOP_CODE}: Protective stop: {where} leaves the workspace at "
                        f"p{_fmt(pos[k])} m (no inverse-kinematics solution)"))
                speed = np.abs(best - prev) / step_t
            over = np.nonzero(speed > vmax * (1 + 1e-6))[0]
            if len(over):
                i = int(over[0])
                return self._stopped_table(times, joints, k, (
                    f"C{PROTECTIVE_STOP_CODE}: Protective stop: joint speed limit: {JOINT_NAMES[i]} (joint {i}) "
                    f"would move at {speed[i]:.3g} rad/s, above its limit of {vmax[i]:.3g} rad/s, on {where} "
                    f"near p{_fmt(pos[k])} m (singularity or configuration change)"))
            outside = np.nonzero((best < lim[:, 0]) | (best > lim[:, 1]))[0]
            if len(outside):
                i = int(outside[0])
                return self._stopped_table(times, joints, k, (
                    f"C{PROTECTIVE_STOP_CODE}: Protective stop: joint position limit: {JOINT_NAMES[i]} (joint {i}) "
                    f"would leave [{lim[i, 0]:.6g}, {lim[i, 1]:.6g}] rad on {where} near p{_fmt(pos[k])} m"))
            joints[k] = best
            prev = best
        q_end = tuple(float(v) for v in joints[-1])
        if joint_target is not None:
            if float(np.max(np.abs(np.array(joint_target) - joints[-1]))) > 1e-6:
                raise ScriptError(line, f"{name}(): the joint target {_fmt(joint_target)} cannot be reached on a straight line "
                                  "without a configuration change")
            q_end = tuple(joint_target)
        return TableTrajectory(times, joints, q_end), None

    @staticmethod
    def _stopped_table(times, joints, k, text):
        """The table up to node ``k - 1`` (the last that can be followed) and the violation there."""
        last = k - 1
        q = tuple(float(v) for v in joints[last])
        if last == 0:
            return Still(q, float(times[0])), _Violation(float(times[0]), q, _ZERO6, text)
        qd = tuple(((joints[last] - joints[last - 1]) / (times[last] - times[last - 1])).tolist())
        return TableTrajectory(times[:k], joints[:k]), _Violation(float(times[last]), q, qd, text)

    @staticmethod
    def _nearest(cand, prev):
        """The candidate (2π-shifted towards prev) closest to prev (max-abs), or None."""
        cand = np.asarray(cand, dtype=float).reshape(-1, 6)
        if len(cand) == 0:
            return None
        cand = cand + _TWO_PI * np.round((prev[None, :] - cand) / _TWO_PI)
        err = np.max(np.abs(cand - prev[None, :]), axis=1)
        return cand[int(np.argmin(err))]

    def _fn_movec(self, args, kwargs, line):
        dq = _dq()
        self._check_can_move("movec", line)
        yield from self._wait_still()
        b = _bind("movec", _MOVEC_SPEC, args, kwargs, line)
        a = _number(b["a"], "movec(): a", line)
        v = _number(b["v"], "movec(): v", line)
        _number(b["r"], "movec(): r", line)
        mode = _number(b["mode"], "movec(): mode", line)
        if a <= 0 or v <= 0 or mode not in (0, 1):
            raise ScriptError(line, "movec(): need a > 0, v > 0, mode 0 or 1")
        q0 = self._state()[0]
        p0, r0 = self._tcp_pose_arrays(q0)
        p1, _, _, _ = self._target_pose_arrays(b["pose_via"], "movec(): pose_via", line, q0)
        p2, r2, joint_target, hint = self._target_pose_arrays(b["pose_to"], "movec(): pose_to", line, q0)
        ea, eb = p1 - p0, p2 - p0
        nrm = np.cross(ea, eb)
        nn = float(np.dot(nrm, nrm))
        if nn < 1e-18:
            raise ScriptError(line, "movec(): the start, via and end points lie on one line (no circle)")
        centre = p0 + (np.dot(ea, ea) * np.cross(eb, nrm) + np.dot(eb, eb) * np.cross(nrm, ea)) / (2.0 * nn)
        axis = nrm / math.sqrt(nn)
        u0, u2 = p0 - centre, p2 - centre
        radius = float(np.linalg.norm(u0))
        angle = math.atan2(float(np.dot(np.cross(u0, u2), axis)), float(np.dot(u0, u2)))
        if angle <= 0:
            angle += _TWO_PI
        rel = dq.quat_multiply(dq.quat_conjugate(r0), r2)
        w = dq.rotation_vector_from_quat(rel)
        Lp = radius * angle
        Lr = float(np.linalg.norm(w)) if mode == 0 else angle
        D = max(Lp, Lr)
        profile = Trapezoid.plan(D, a, v)
        t0 = self._vt
        t1 = t0 + profile.duration

        def poses_at(times):
            frac = np.array([profile.position(float(u)) for u in (times - t0)]) / D
            phi = frac * angle
            rot_arc = dq.quat_from_rotation_vector(phi[:, None] * axis[None, :])
            pos = centre[None, :] + dq.quat_rotate(rot_arc, np.repeat(u0[None, :], len(times), axis=0))
            if mode == 0:
                rot = dq.quat_multiply(np.repeat(r0[None, :], len(times), axis=0),
                                       dq.quat_from_rotation_vector(frac[:, None] * w[None, :]))
            else:
                rot = dq.quat_multiply(rot_arc, np.repeat(r0[None, :], len(times), axis=0))
            return pos, rot

        if mode == 1 and joint_target is None:
            hint = None  # the end orientation follows the arc, not pose_to's
        rel = self._table_times(t1 - t0, profile.peak * Lp / D, profile.peak * Lr / D)
        pos, rot = poses_at(t0 + rel)
        table, violation = self._joint_table(q0, t0 + rel, pos, rot, joint_target if mode == 0 else None,
                                             "movec", line)
        yield from self._execute(table, [(t0, "l", a)], violation, hint)

    def _fn_speedj(self, args, kwargs, line):
        self._check_can_move("speedj", line)
        yield from self._wait_still()
        b = _bind("speedj", [("qd", _REQUIRED), ("a", _REQUIRED), ("t", 0.0)], args, kwargs, line,
                  aliases={"t_min": "t"})
        qd = np.array(_joints_arg(b["qd"], "speedj(): qd", line))
        a = _number(b["a"], "speedj(): a", line)
        t = _number(b["t"], "speedj(): t", line)
        if a <= 0 or t < 0:
            raise ScriptError(line, f"speedj(): need a > 0 and t >= 0 (got a={a:g}, t={t:g})")
        lead = float(np.max(np.abs(qd)))
        if lead == 0:
            if t > 0:
                yield self._vt + t
            return None
        ratio = np.abs(qd) / lead
        for i in range(6):
            if abs(qd[i]) > self.robot.max_joint_speed[i] * (1 + _LIMIT_TOL):
                raise ScriptError(line, f"speedj(): joint {i} speed {qd[i]:.4g} rad/s is above its limit of {self.robot.max_joint_speed[i]:.4g} rad/s")
            if a * ratio[i] > self.robot.max_joint_acc[i] * (1 + _LIMIT_TOL):
                raise ScriptError(line, f"speedj(): joint {i} would accelerate at {a * ratio[i]:.4g} rad/s², above its limit of {self.robot.max_joint_acc[i]:.4g} rad/s²")
        ramp = lead / a
        hold = max(0.0, t - ramp)
        distance = lead * (ramp + hold)
        profile = Trapezoid(distance, a, lead, 2 * ramp + hold)
        q0 = self._state()[0]
        target = tuple((np.array(q0) + qd / lead * distance).tolist())
        try:
            self._check_limits(target, "speedj", line)
        except ScriptError as exc:
            raise ScriptError(line, f"{exc.what} (where it would stop)") from None
        chain = JointChain(q0, self._vt, [(target, profile, 0.0)])
        self._set_motion(chain, [(self._vt, "j", a)])
        yield self._vt + ramp + hold
        return None

    def _fn_speedl(self, args, kwargs, line):
        self._check_can_move("speedl", line)
        yield from self._wait_still()
        dq = _dq()
        b = _bind("speedl", [("xd", _REQUIRED), ("a", _REQUIRED), ("t", 0.0), ("aRot", None)], args, kwargs, line,
                  aliases={"t_min": "t"})
        xd = np.array(_vector(b["xd"], 6, "speedl(): xd", line))
        a = _number(b["a"], "speedl(): a", line)
        t = _number(b["t"], "speedl(): t", line)
        if a <= 0 or t < 0:
            raise ScriptError(line, f"speedl(): need a > 0 and t >= 0 (got a={a:g}, t={t:g})")
        lin, ang = xd[:3], xd[3:]
        lead = max(float(np.linalg.norm(lin)), float(np.linalg.norm(ang)))
        if lead == 0:
            if t > 0:
                yield self._vt + t
            return None
        ramp = lead / a
        hold = max(0.0, t - ramp)
        profile = Trapezoid(lead * (ramp + hold), a, lead, 2 * ramp + hold)
        q0 = self._state()[0]
        p0, r0 = self._tcp_pose_arrays(q0)
        t0 = self._vt

        def poses_at(times):
            dist = np.array([profile.position(float(u)) for u in (times - t0)]) / lead
            pos = p0[None, :] + dist[:, None] * lin[None, :]
            turn = dq.quat_from_rotation_vector(dist[:, None] * ang[None, :])     # base-frame angular velocity
            rot = dq.quat_multiply(turn, np.repeat(r0[None, :], len(times), axis=0))
            return pos, rot

        rel = self._table_times(profile.duration, float(np.linalg.norm(lin)), float(np.linalg.norm(ang)))
        pos, rot = poses_at(t0 + rel)
        table, violation = self._joint_table(q0, t0 + rel, pos, rot, None, "speedl", line)
        if violation is not None:          # the program waits for the protective stop
            yield from self._execute(table, [(t0, "l", a)], violation, None)
            return None
        self._set_motion(table, [(t0, "l", a)])
        yield t0 + ramp + hold
        return None

    def _fn_stopj(self, args, kwargs, line):
        return self._stop("stopj", "j", args, kwargs, line)

    def _fn_stopl(self, args, kwargs, line):
        return self._stop("stopl", "l", args, kwargs, line)

    def _stop(self, name, mode, args, kwargs, line):
        self._no_secondary(name, line)
        b = _bind(name, [("a", _REQUIRED)], args, kwargs, line)
        a = _number(b["a"], f"{name}(): a", line)
        if a <= 0:
            raise ScriptError(line, f"{name}(): a must be > 0, got {a:g}")
        if self._vt < self._motion.t1:
            q, qd = self._state()
            duration = 0.0 if self._stalled else self._stop_duration(q, qd, mode, a)
            if duration > 0:
                self._set_motion(JointRamp(q, qd, self._vt, duration), [(self._vt, mode, a)], keep_peak=True)
            else:
                self._set_motion(Still(q, self._vt), [(self._vt, "j", a)])
        yield from self._wait_still()

    def _fn_sleep(self, args, kwargs, line):
        self._no_secondary("sleep", line)
        b = _bind("sleep", [("t", _REQUIRED)], args, kwargs, line)
        t = _number(b["t"], "sleep(): t", line)
        if t < 0:
            raise ScriptError(line, f"sleep(): t must be >= 0, got {t:g}")
        yield self._vt + t

    def _fn_sync(self, args, kwargs, line):
        self._no_secondary("sync", line)
        _bind("sync", [], args, kwargs, line)
        yield self._vt + _CYCLE

    # ------------------------------------------------------------------
    # other built-ins
    def _fn_textmsg(self, args, kwargs, line):
        b = _bind("textmsg", [("s1", _REQUIRED), ("s2", "")], args, kwargs, line)
        self._queue("text", format_value(b["s1"]) + format_value(b["s2"]))

    def _fn_popup(self, args, kwargs, line):
        b = _bind("popup", [("s", _REQUIRED), ("title", "Popup"), ("warning", False), ("error", False),
                            ("blocking", False)], args, kwargs, line)
        self._queue("popup", format_value(b["s"]))

    def _fn_set_tcp(self, args, kwargs, line):
        b = _bind("set_tcp", [("pose", _REQUIRED)], args, kwargs, line)
        pose = b["pose"]
        if not isinstance(pose, Pose):
            raise ScriptError(line, f"set_tcp(): expected a pose p[x, y, z, rx, ry, rz], got {format_value(pose)}")
        self._tcp = tuple(pose)
        self._pose_hint = None

    def _fn_set_payload(self, args, kwargs, line):
        b = _bind("set_payload", [("m", _REQUIRED), ("cog", None)], args, kwargs, line, aliases={"CoG": "cog"})
        mass = _number(b["m"], "set_payload(): m", line)
        if mass < 0:
            raise ScriptError(line, f"set_payload(): mass must be >= 0 kg, got {mass:g}")
        self._payload_mass = mass
        if b["cog"] is not None:
            self._payload_cog = _vector(b["cog"], 3, "set_payload(): cog", line)

    def _fn_set_payload_mass(self, args, kwargs, line):
        b = _bind("set_payload_mass", [("m", _REQUIRED)], args, kwargs, line)
        mass = _number(b["m"], "set_payload_mass(): m", line)
        if mass < 0:
            raise ScriptError(line, f"set_payload_mass(): mass must be >= 0 kg, got {mass:g}")
        self._payload_mass = mass

    def _fn_set_payload_cog(self, args, kwargs, line):
        b = _bind("set_payload_cog", [("cog", _REQUIRED)], args, kwargs, line, aliases={"CoG": "cog"})
        self._payload_cog = _vector(b["cog"], 3, "set_payload_cog(): cog", line)

    def _set_bit(self, bit, value):
        new = self._dout | (1 << bit) if value else self._dout & ~(1 << bit)
        if new != self._dout:
            now = self._clock()
            tau = self._tau(now) if self._secondary else self._vt    # a sec program runs now
            self._io_events("digital_output", self._dout, new, self._clock_at(tau, now), "program")
            self._dout = new

    def _digital_setter(self, name, base, count):
        def setter(args, kwargs, line):
            b = _bind(name, [("n", _REQUIRED), ("b", _REQUIRED)], args, kwargs, line)
            n = _number(b["n"], f"{name}(): n", line)
            if n != int(n) or not 0 <= n < count:
                raise ScriptError(line, f"{name}(): n must be an integer 0..{count - 1}, got {format_value(b['n'])}")
            self._set_bit(base + int(n), _bool(b["b"], f"{name}(): b", line))
        return setter

    def _legacy_bit(self, n, name, line):
        n = _number(n, f"{name}: n", line)
        if n != int(n) or not 0 <= n <= 9:
            raise ScriptError(line, f"{name}: n must be an integer 0..9, got {format_value(n)}")
        n = int(n)
        return n if n < 8 else 16 + (n - 8)

    def _legacy_digital_out(self, index, value, line):
        self._set_bit(self._legacy_bit(index, "digital_out[n]", line), _bool(value, "digital_out[n]", line))

    def _fn_set_digital_out(self, args, kwargs, line):
        b = _bind("set_digital_out", [("n", _REQUIRED), ("b", _REQUIRED)], args, kwargs, line)
        self._set_bit(self._legacy_bit(b["n"], "set_digital_out()", line), _bool(b["b"], "set_digital_out(): b", line))

    def _digital_getter(self, name, inputs, base, count):
        def getter(args, kwargs, line):
            b = _bind(name, [("n", _REQUIRED)], args, kwargs, line)
            n = _number(b["n"], f"{name}(): n", line)
            if n != int(n) or not 0 <= n < count:
                raise ScriptError(line, f"{name}(): n must be an integer 0..{count - 1}, got {format_value(b['n'])}")
            return bool((self._din if inputs else self._dout) >> (base + int(n)) & 1)
        return getter

    def _legacy_getter(self, name, inputs):
        def getter(args, kwargs, line):
            b = _bind(name, [("n", _REQUIRED)], args, kwargs, line)
            return bool((self._din if inputs else self._dout) >> self._legacy_bit(b["n"], f"{name}()", line) & 1)
        return getter

    def _fn_get_joints(self, args, kwargs, line):
        _bind("get_actual_joint_positions", [], args, kwargs, line)
        return list(self._state()[0])

    def _fn_get_joint_speeds(self, args, kwargs, line):
        _bind("get_actual_joint_speeds", [], args, kwargs, line)
        return [v * self._rate for v in self._state()[1]]

    def _fk_pose(self, q, tcp):
        dq = _dq()
        q = np.asarray(q, dtype=float)[None, :]
        tcp = None if not any(tcp) else tcp
        if self.calibration is not None:
            from ur3dq.calibrated import fk_batch_calibrated

            c = fk_batch_calibrated(q, self.calibration, tcp=tcp)[0]
        else:
            c = _kin().fk_batch(q, self.robot, tcp=tcp)[0]
        return Pose(dq.dq_to_pose_vector(c).tolist())

    def _fn_get_tcp_pose(self, args, kwargs, line):
        _bind("get_actual_tcp_pose", [], args, kwargs, line)
        q = self._state()[0]
        if self._pose_hint is not None and self._pose_hint[0] == q and self.calibration is None:
            return Pose(self._pose_hint[1])
        return self._fk_pose(q, self._tcp)

    def _fn_get_forward_kin(self, args, kwargs, line):
        b = _bind("get_forward_kin", [("q", None), ("tcp", None)], args, kwargs, line)
        q = self._state()[0] if b["q"] is None else _joints_arg(b["q"], "get_forward_kin(): q", line)
        tcp = self._tcp if b["tcp"] is None else _vector(b["tcp"], 6, "get_forward_kin(): tcp", line)
        return self._fk_pose(q, tcp)

    def _fn_get_inverse_kin(self, args, kwargs, line):
        b = _bind("get_inverse_kin", [("x", _REQUIRED), ("qnear", None), ("maxPositionError", 1e-10),
                                      ("maxOrientationError", 1e-10), ("tcp", None)], args, kwargs, line)
        x = b["x"]
        if not isinstance(x, Pose):
            raise ScriptError(line, f"get_inverse_kin(): x must be a pose, got {format_value(x)}")
        near = self._state()[0] if b["qnear"] is None else _joints_arg(b["qnear"], "get_inverse_kin(): qnear", line)
        tcp = self._tcp if b["tcp"] is None else _vector(b["tcp"], 6, "get_inverse_kin(): tcp", line)
        return list(self._solve(tuple(x), near, tcp, line, "get_inverse_kin"))

    def _fn_pose_trans(self, args, kwargs, line):
        dq = _dq()
        b = _bind("pose_trans", [("p_from", _REQUIRED), ("p_from_to", _REQUIRED)], args, kwargs, line)
        a = dq.dq_from_pose_vector(_vector(b["p_from"], 6, "pose_trans(): p_from", line))
        c = dq.dq_from_pose_vector(_vector(b["p_from_to"], 6, "pose_trans(): p_from_to", line))
        return Pose(dq.dq_to_pose_vector(dq.dq_multiply(a, c)).tolist())

    def _fn_pose_inv(self, args, kwargs, line):
        dq = _dq()
        b = _bind("pose_inv", [("p_from", _REQUIRED)], args, kwargs, line)
        a = dq.dq_from_pose_vector(_vector(b["p_from"], 6, "pose_inv(): p", line))
        return Pose(dq.dq_to_pose_vector(dq.dq_conjugate(a)).tolist())

    @staticmethod
    def _math(name, fn, n):
        def call(args, kwargs, line):
            if kwargs or len(args) != n:
                raise ScriptError(line, f"{name}() takes {n} argument{'s' if n > 1 else ''}")
            values = [_number(v, f"{name}()", line) for v in args]
            try:
                return fn(*values)
            except (ValueError, OverflowError) as exc:
                raise ScriptError(line, f"{name}(): {exc}") from None
        return call

    @staticmethod
    def _fn_norm(args, kwargs, line):
        if kwargs or len(args) != 1:
            raise ScriptError(line, "norm() takes 1 argument")
        v = args[0]
        if isinstance(v, (list, tuple)):
            return math.sqrt(sum(_number(x, "norm()", line) ** 2 for x in v))
        return abs(_number(v, "norm()", line))


_MOVE_SPECS = {
    "movej": [("q", _REQUIRED), ("a", 1.4), ("v", 1.05), ("t", 0.0), ("r", 0.0)],
    "movel": [("pose", _REQUIRED), ("a", 1.2), ("v", 0.25), ("t", 0.0), ("r", 0.0)],
    "movep": [("pose", _REQUIRED), ("a", 1.2), ("v", 0.25), ("r", 0.0)],
}
_MOVEC_SPEC = [("pose_via", _REQUIRED), ("pose_to", _REQUIRED), ("a", 1.2), ("v", 0.25), ("r", 0.0), ("mode", 0)]

#: Every function name a program may call (the compiler rejects the others).
KNOWN_FUNCTIONS = frozenset({
    "movej", "movel", "movep", "movec", "speedj", "speedl", "stopj", "stopl", "sleep", "sync", "textmsg", "popup",
    "set_tcp", "set_payload", "set_payload_mass", "set_payload_cog", "set_standard_digital_out",
    "set_configurable_digital_out", "set_tool_digital_out", "set_digital_out", "get_standard_digital_out",
    "get_configurable_digital_out", "get_tool_digital_out", "get_standard_digital_in", "get_configurable_digital_in",
    "get_tool_digital_in", "get_digital_out", "get_digital_in",
    "get_actual_joint_positions", "get_target_joint_positions", "get_actual_joint_speeds",
    "get_actual_tcp_pose", "get_target_tcp_pose", "get_forward_kin", "get_inverse_kin", "is_steady",
    "pose_trans", "pose_inv", "set_gravity", "set_analog_out", "set_standard_analog_out", "set_tool_voltage",
    "freedrive_mode", "end_freedrive_mode", "teach_mode", "end_teach_mode", "sqrt", "sin", "cos", "tan",
    "asin", "acos", "atan", "atan2", "floor", "ceil", "pow", "d2r", "r2d", "norm",
})
