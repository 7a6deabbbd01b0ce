"""The URScript motion commands of planned moves: one place that turns plan steps into program lines.

Both executors use it: pose by pose (``ur3dq.runner.execute``, one program
per move) and blended (``ur3dq.blend``, one program per path).

How each kind of move is executed (decision)
---------------------------------------------
* ``j``: ``movej(q, a, v, r)`` to the chosen joints (rad; rad/s, rad/s²).
* ``l``: ``movel(q, a, v, r)`` with the target given as the chosen *joints*:
  the controller's straight TCP line (``movel`` semantics: position linear,
  orientation by slerp), its target the forward kinematics of those joints
  in the controller's own (calibrated) model.  ur3dq checked the same line
  sample by sample on one IK branch from the start joints, so the
  controller, which also follows the line continuously from the current
  joints, ends on the same branch; the arrival check confirms it.
* ``s``: a screw motion is not a line, so the controller's ``movel`` cannot
  follow it.  ur3dq sends its own samples of the ScLERP path as a chain of
  ``movep`` (process moves: constant TCP speed ``v`` through the blends),
  each to the followed branch's joints at that sample, with a blend radius
  of a quarter of the shorter neighbouring piece (at most 2 mm) between the
  pieces.  The samples are chosen so that the chain of chords stays within
  :data:`SCREW_CHORD_TOLERANCE` of the dense samples of the helix.
* Both Cartesian kinds move the controller's *active* TCP, so a program
  with one of them sets it first: ``set_tcp(p[x, y, z, rx, ry, rz])`` to
  the plan's TCP offset (m, rad).  Joint moves do not depend on it.

A standalone program (``ur3dq export``, :mod:`ur3dq.export`) is written
with ``linear="pose"``: its ``l`` moves carry the stored TCP *pose*, and the
controller's own (calibrated) model turns it into joints near the planned
ones, ``movel(get_inverse_kin(p[x, y, z, rx, ry, rz], qnear=[q]), a, v, r)``
(PolyScope replays a waypoint the same way).  With ``joint="pose"`` (a
file recorded in a calibrated model) its ``j`` moves do the same,
``movej(get_inverse_kin(p[…], qnear=[q]), a, v, r)``, so the program
brings any arm's TCP to the recorded place in that arm's own model.  Its
actions after a pose are :func:`action_lines`.

Programs hold only numbers (joints, speeds, radii, the TCP offset), never
a pose name or other text from a file.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SCREW_CHORD_TOLERANCE", "PIECE_BLEND_MAX", "WAIT_POLL", "step_lines", "screw_pieces", "program",
           "needs_tcp", "pose_text", "joints_text", "tcp_line", "action_lines"]

#: Largest distance of a ``movep`` chain's chords from the sampled screw path [m].
SCREW_CHORD_TOLERANCE = 1e-4
#: Largest blend radius between the ``movep`` pieces of a screw motion [m].
PIECE_BLEND_MAX = 0.002
#: How often a ``wait_di`` loop of :func:`action_lines` looks at its input [s].
WAIT_POLL = 0.01


def _fmt(x) -> str:
    from ur3dq.link.urscript import format_number

    return format_number(x)


def _joints(q) -> str:
    return "[" + ",".join(_fmt(x) for x in np.asarray(q, dtype=float).reshape(6)) + "]"


def joints_text(q) -> str:
    """Six joint angles [rad] as a URScript list, lossless numbers.

    >>> joints_text([0, -1.5707963267948966, 0, -1.5707963267948966, 0, 1e-05])
    '[0.0,-1.5707963267948966,0.0,-1.5707963267948966,0.0,0.00001]'
    """
    return _joints(q)


def pose_text(coefficients) -> str:
    """A unit dual quaternion (8,) as a URScript pose ``p[x,y,z,rx,ry,rz]`` (m, rad; lossless numbers).

    A translation by (0.1, 0.2, 0.3) m (dual part ½·t), then a half turn about z:

    >>> pose_text([1, 0, 0, 0, 0, 0.05, 0.1, 0.15])
    'p[0.1,0.2,0.3,0.0,0.0,0.0]'
    >>> pose_text([0, 0, 0, 1, 0, 0, 0, 0])
    'p[0.0,0.0,0.0,0.0,0.0,3.141592653589793]'
    """
    from ur3dq.dualquat import dq_to_pose_vector

    v = np.asarray(dq_to_pose_vector(np.asarray(coefficients, dtype=float).reshape(8)), dtype=float)
    return "p[" + ",".join(_fmt(x) for x in v.reshape(6)) + "]"


def tcp_line(tcp) -> str:
    """``set_tcp(p[x,y,z,rx,ry,rz])`` for a TCP offset (6,) [m, rad].

    >>> tcp_line([0, 0, 0.1, 0, 0, 0])
    'set_tcp(p[0.0,0.0,0.1,0.0,0.0,0.0])'
    """
    return "set_tcp(p[" + ",".join(_fmt(x) for x in np.asarray(tcp, dtype=float).reshape(6)) + "])"


def _segment_distance(points, a, b):
    """Distance of each of ``points`` (M, 3) from the segment a-b."""
    ab = b - a
    nn = float(ab @ ab)
    if nn == 0.0:
        return np.linalg.norm(points - a, axis=1)
    t = np.clip((points - a) @ ab / nn, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def screw_pieces(positions, tolerance=SCREW_CHORD_TOLERANCE):
    """Indices of the samples a ``movep`` chain goes through (first and last included).

    Greedy: from each chosen sample, the farthest next one whose chord keeps
    every sample in between within ``tolerance`` [m].

    Parameters
    ----------
    positions : array_like (N, 3)
        TCP positions of the dense samples [m].

    Returns
    -------
    list of int

    Examples
    --------
    A straight line needs no intermediate point; a quarter circle of radius
    R = 0.1 m needs ``⌈(π/2) / (2·acos(1 − tol/R))⌉`` = ⌈17.6⌉ chords (a
    chord of angle φ bows ``R·(1 − cos(φ/2))`` off the arc):

    >>> import numpy as np
    >>> line = np.linspace([0, 0, 0], [0.1, 0, 0], 101)
    >>> screw_pieces(line)
    [0, 100]
    >>> t = np.linspace(0, np.pi / 2, 1001)
    >>> arc = np.stack([0.1 * np.cos(t), 0.1 * np.sin(t), 0 * t], axis=1)
    >>> len(screw_pieces(arc)) - 1
    18
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    n = len(p)
    if n <= 2:
        return list(range(n))
    chosen = [0]
    i = 0
    while i < n - 1:
        lo, hi = i + 1, n - 1          # find the farthest j with every sample between i and j near the chord
        if float(np.max(_segment_distance(p[i:hi + 1], p[i], p[hi]))) <= tolerance:
            j = hi
        else:
            j = lo
            step = 1
            while j + step <= hi and float(np.max(_segment_distance(p[i:j + step + 1], p[i], p[j + step]))) <= tolerance:
                j += step
                step *= 2
            while step > 1:           # refine between j and j + step
                step //= 2
                if j + step <= hi and float(np.max(_segment_distance(p[i:j + step + 1], p[i], p[j + step]))) <= tolerance:
                    j += step
        chosen.append(j)
        i = j
    return chosen


def step_lines(step, radius, speed, acc, radius_in=0.0, linear="joints", joint="joints") -> list:
    """The URScript lines of one plan step (see the module docstring).

    Parameters
    ----------
    step : ur3dq.runner.PlanStep
    radius : float
        Blend radius at the step's pose [m] (0: stop there).
    speed, acc : float
        The plan's speed and acceleration, used where the step has none of its own.
    radius_in : float
        Blend radius at the pose the move starts from [m]: a screw's ``movep``
        chain has no intermediate point within twice it of the start (nor
        within twice ``radius`` of the end), so a blend sphere never holds
        a point of the chain (the controller would skip the blend).
    linear, joint : {"joints", "pose"}
        What ``l`` and ``j`` moves carry: the chosen joints, or the stored
        pose solved by the controller near them (``get_inverse_kin``).

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> step = SimpleNamespace(move="j", target=[0.1, -1.4, 1.2, -1.3, -1.5, 0.2], speed=None, acc=None, segment=None)
    >>> step_lines(step, 0.0, 0.5, 1.0)
    ['movej([0.1,-1.4,1.2,-1.3,-1.5,0.2], a=1.0, v=0.5, r=0.0)']
    >>> step = SimpleNamespace(move="l", target=[0.1, -1.4, 1.2, -1.3, -1.5, 0.2], speed=0.1, acc=0.5, segment=None)
    >>> step_lines(step, 0.01, 0.5, 1.0)
    ['movel([0.1,-1.4,1.2,-1.3,-1.5,0.2], a=0.5, v=0.1, r=0.01)']
    >>> step.pose = SimpleNamespace(coefficients=[1, 0, 0, 0, 0, 0.05, 0.1, 0.15])
    >>> step_lines(step, 0.0, 0.5, 1.0, linear="pose")
    ['movel(get_inverse_kin(p[0.1,0.2,0.3,0.0,0.0,0.0], qnear=[0.1,-1.4,1.2,-1.3,-1.5,0.2]), a=0.5, v=0.1, r=0.0)']
    """
    v = speed if step.speed is None else step.speed
    a = acc if step.acc is None else step.acc
    tail = f"a={_fmt(a)}, v={_fmt(v)}, r={_fmt(radius)})"
    kind = step.move
    if kind == "j":
        if joint == "pose":
            return [f"movej(get_inverse_kin({pose_text(step.pose.coefficients)}, qnear={_joints(step.target)}), {tail}"]
        if joint != "joints":
            raise ValueError(f"joint must be 'joints' or 'pose', not {joint!r}")
        return [f"movej({_joints(step.target)}, {tail}"]
    if kind == "l":
        if linear == "pose":
            return [f"movel(get_inverse_kin({pose_text(step.pose.coefficients)}, qnear={_joints(step.target)}), {tail}"]
        if linear != "joints":
            raise ValueError(f"linear must be 'joints' or 'pose', not {linear!r}")
        return [f"movel({_joints(step.target)}, {tail}"]
    if kind != "s":
        raise ValueError(f"unknown kind of move {kind!r}")
    seg = step.segment
    if seg is None:
        raise ValueError("a screw move needs its checked segment (plan it with the robot's current joints)")
    from ur3dq.dualquat import dq_translation

    positions = dq_translation(np.asarray(seg.poses, dtype=float))
    picks = screw_pieces(positions)
    if len(picks) > 2:                 # keep the chain's points out of both blend spheres
        first, last = positions[0], positions[-1]
        inner = [k for k in picks[1:-1] if np.linalg.norm(positions[k] - first) >= 2.0 * radius_in
                 and np.linalg.norm(positions[k] - last) >= 2.0 * radius]
        picks = [picks[0], *inner, picks[-1]]
    lengths = np.linalg.norm(np.diff(positions[picks], axis=0), axis=1)
    lines = []
    for k, idx in enumerate(picks[1:]):
        last = k == len(picks) - 2
        if last:
            r = radius
            q = step.target
        else:
            r = min(PIECE_BLEND_MAX, 0.25 * float(min(lengths[k], lengths[k + 1])))
            q = seg.joints[idx]
        if joint == "pose":
            c = step.pose.coefficients if last else seg.poses[idx]
            lines.append(f"movep(get_inverse_kin({pose_text(c)}, qnear={_joints(q)}), a={_fmt(a)}, v={_fmt(v)}, "
                         f"r={_fmt(r)})")
        else:
            lines.append(f"movep({_joints(q)}, a={_fmt(a)}, v={_fmt(v)}, r={_fmt(r)})")
    return lines


def needs_tcp(steps) -> bool:
    """Whether any step is a Cartesian move (then the program sets the active TCP first)."""
    return any(s.move in ("l", "s") for s in steps)


def program(name, steps, radii, speed, acc, tcp) -> str:
    """A whole program ``def NAME(): … end`` (newline-terminated) for ``steps`` with blend ``radii`` [m].

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> a = SimpleNamespace(move="j", target=[0, -1.5, 1.5, -1.5, -1.5, 0], speed=None, acc=None, segment=None)
    >>> b = SimpleNamespace(move="l", target=[0, -1.4, 1.5, -1.6, -1.5, 0], speed=0.05, acc=0.5, segment=None)
    >>> print(program("ur3dq_path", [a, b], [0.01, 0.0], 0.5, 1.0, [0, 0, 0.1, 0, 0, 0]), end="")
    def ur3dq_path():
      set_tcp(p[0.0,0.0,0.1,0.0,0.0,0.0])
      movej([0.0,-1.5,1.5,-1.5,-1.5,0.0], a=1.0, v=0.5, r=0.01)
      movel([0.0,-1.4,1.5,-1.6,-1.5,0.0], a=0.5, v=0.05, r=0.0)
    end
    """
    lines = [f"def {name}():"]
    if needs_tcp(steps):
        lines.append("  " + tcp_line(tcp))
    before = 0.0
    for step, r in zip(steps, radii):
        lines.extend("  " + line for line in step_lines(step, float(r), speed, acc, radius_in=before))
        before = float(r)
    lines.append("end")
    return "\n".join(lines) + "\n"


def _message(text) -> str:
    """A URScript string literal of ur3dq's own fixed text (never text from a file)."""
    if not all(32 <= ord(ch) < 127 for ch in text) or '"' in text or "\\" in text:
        raise ValueError(f"not a plain message: {text!r}")
    return '"' + text + '"'


def action_lines(action, counter="ur3dq_n", poll=WAIT_POLL) -> list:
    """The URScript lines of one action after a pose (``posefile.Action``), numbers only.

    * ``do N V``: ``set_standard_digital_out(N, True|False)``;
    * ``tool_do N V``: ``set_tool_digital_out(N, True|False)``;
    * ``wait S``: ``sleep(S)``;
    * ``wait_di N V timeout S``: a loop that looks at
      ``get_standard_digital_in(N)`` every ``poll`` seconds; when it has not
      had the value V after ⌈S / poll⌉ looks (at least S seconds: each look
      sleeps ``poll``) it tells the operator (``textmsg`` and an error
      ``popup``, fixed text and numbers) and stops the program (``halt``).

    Lines are indented two spaces per block level, relative to the caller's.

    Examples
    --------
    >>> from types import SimpleNamespace as A
    >>> action_lines(A(kind="do", number=3, value=True, seconds=None, line=7))
    ['set_standard_digital_out(3, True)']
    >>> action_lines(A(kind="wait", number=None, value=None, seconds=0.5, line=8))
    ['sleep(0.5)']
    >>> print("\\n".join(action_lines(A(kind="wait_di", number=2, value=False, seconds=0.05, line=9))))
    ur3dq_n = 0
    while get_standard_digital_in(2):
      if ur3dq_n >= 5:
        textmsg("ur3dq: timed out waiting for standard digital input 2 to be 0 (pose file line 9); stopped after s: ", 0.05)
        popup("ur3dq: standard digital input 2 did not become 0 within 0.05 s (pose file line 9); the program stopped.", title="ur3dq", error=True)
        halt
      end
      sleep(0.01)
      ur3dq_n = ur3dq_n + 1
    end
    """
    kind = action.kind
    if kind in ("do", "tool_do"):
        from ur3dq.link.urscript import digital_out_call

        return [digital_out_call(action.number, action.value, tool=kind == "tool_do")]
    if kind == "wait":
        return [f"sleep({_fmt(action.seconds)})"]
    if kind != "wait_di":
        raise ValueError(f"unknown kind of action {kind!r}")
    n = int(action.number)
    want = 1 if action.value else 0
    seconds = float(action.seconds)
    looks = max(1, int(math.ceil(seconds / poll - 1e-9)))
    where = f"pose file line {int(action.line)}"
    condition = f"not get_standard_digital_in({n})" if action.value else f"get_standard_digital_in({n})"
    tell = _message(f"ur3dq: timed out waiting for standard digital input {n} to be {want} ({where}); "
                    f"stopped after s: ")
    pop = _message(f"ur3dq: standard digital input {n} did not become {want} within {_fmt(seconds)} s ({where}); "
                   f"the program stopped.")
    return [
        f"{counter} = 0",
        f"while {condition}:",
        f"  if {counter} >= {looks}:",
        f"    textmsg({tell}, {_fmt(seconds)})",
        f'    popup({pop}, title="ur3dq", error=True)',
        "    halt",
        "  end",
        f"  sleep({_fmt(poll)})",
        f"  {counter} = {counter} + 1",
        "end",
    ]
