"""The ur3dq pose file, format versions 1 and 2: read, validate, append, write.

A pose file is plain UTF-8 text, one pose a line, so a person can read,
diff and edit it::

    # ur3dq poses v1
    # robot: UR3
    # units: m rad
    # frame: base -> flange
    # tcp: 0.0 0.0 0.0 0.0 0.0 0.0
    # name  rw rx ry rz  dw dx dy dz  [j1 j2 j3 j4 j5 j6 as recorded, rad]
    home  0.0 0.0 0.7071067811865475 -0.7071067811865476  0.3140968322030644 -0.17674133995757757 0.0 0.0  0.0 -1.5707963267948966 0.0 -1.5707963267948966 0.0 0.0

Units and frames
----------------
Metres and radians (``units: m rad``, the only units this build reads).
Each pose is the unit dual quaternion ``σ = r + ε d`` (``d = ½ t ⊗ r``) of
the flange in the base frame (``frame: base -> flange``), or of the TCP
when the ``tcp`` header (``x y z rx ry rz``, m and rad, as on the pendant)
is non-zero (then the frame is written ``base -> tcp``).  The optional six
joint angles are the robot's joints when the pose was recorded (rad, base
to wrist 3), the IK reference on replay.

Rules
-----
* Line 1 is the magic ``# ur3dq poses v1`` or ``# ur3dq poses v2``; other
  versions are refused.
* ``#`` starts a comment.  ``# key: value`` lines before the first pose are
  headers (``robot``, ``units``, ``frame``, ``tcp``); other keys are plain
  comments.  ``robot`` is required; ``units``, ``frame`` and ``tcp`` default
  to ``m rad``, ``base -> flange`` and zero.
* A pose line is a name (``[A-Za-z_][A-Za-z0-9_.-]*``, unique in the file)
  and 8 or 14 numbers.  In version 2 the 8 coefficients may instead be one
  UR pose vector token ``p[x,y,z,rx,ry,rz]`` (m, rotation vector in rad,
  as on the pendant; commas, no spaces), optionally followed by the 6
  joints: it is converted on reading
  (:func:`ur3dq.posevector.pose_vector_to_coefficients`, ``rw ≥ 0``) and
  checked as the coefficients are; a pose vector in a v1 file, one with
  spaces inside, other than 6 finite numbers, or a rotation vector longer
  than 2π (degrees typed for radians) is a ``FILE:LINE`` problem.  The
  :class:`Pose` holds the converted coefficients only (it does not
  remember how the line wrote the pose).
* Version 2 adds motion attributes after the numbers, ``key=value`` tokens,
  each key at most once: ``move`` = ``j`` (joint move, the default), ``l``
  (straight TCP line) or ``s`` (screw motion), the move *into* the pose;
  ``v`` and ``a`` (> 0), the speed and acceleration of that move (rad/s and
  rad/s² of the leading joint for ``j``, m/s and m/s² of the TCP for ``l``
  and ``s``); ``r`` (≥ 0), the blend radius at the pose (m).  A pose
  without them keeps ``move=j`` and leaves ``v``, ``a``, ``r`` to the run's
  options (``None``).  This module checks their syntax, finiteness and
  sign; whether a value suits the model is the runner's question.
* Version 2 adds **action lines**, ``!`` and one action, run in file order
  once the pose before them has been reached (that pose is a stop point, so
  it may not have ``r`` > 0): ``! do N 0|1`` (standard digital output N,
  0-7), ``! tool_do N 0|1`` (tool digital output N, 0-1), ``! wait S``
  (seconds, 0 < S ≤ 3600) and ``! wait_di N 0|1 timeout S`` (wait for
  standard digital input N, at most S seconds).  An action before the
  first pose is an error.  They become :class:`Action` s in
  :attr:`Pose.actions`.
* Any v2 feature in a v1 file is a ``FILE:LINE`` error that names it.
* Reading checks everything and reports *every* problem as
  ``FILE:LINE: what is wrong`` in one :class:`ur3dq.errors.PoseFileError`;
  a file with any problem is rejected whole.  Either sign of a dual
  quaternion is accepted (``σ`` and ``−σ`` are the same pose).
* Writing uses the sign with ``rw ≥ 0`` and ``repr`` floats (lossless), and
  appending flushes and fsyncs every line and never rewrites earlier ones.
  Poses are always written as their 8 coefficients (lossless), also those
  read from a ``p[...]`` line: a pose vector would not read back bit for
  bit (see :mod:`ur3dq.posevector`).
  :func:`write` writes the version of the :class:`PoseFile` (attributes
  included, only those given); :func:`append` writes plain pose lines,
  valid in both versions, and new files as v1.

Example
-------
>>> pf = parse('''# ur3dq poses v1
... # robot: UR3
... a  1 0 0 0  0 0.05 0 0
... ''', path="demo.ur3dq")
>>> pf.robot.name, pf.names(), pf.poses[0].line
('UR3', ['a'], 3)
>>> pf.poses[0].pose.translation.tolist()
[0.1, 0.0, 0.0]
>>> try:
...     parse("# ur3dq poses v1\\n# robot: UR3\\nb 1 0 0 nan 0 0 0 0\\n", path="bad.ur3dq")
... except PoseFileError as e:
...     print(e.problems)
['bad.ur3dq:3: value 4 of the pose is nan; every number must be finite']
>>> pf = parse('''# ur3dq poses v2
... # robot: UR3
... a  1 0 0 0  0 0.05 0 0
... b  1 0 0 0  0 0.05 0 -0.025  move=l v=0.1 r=0.005
... ''', path="demo.ur3dq")
>>> pf.version, pf.poses[0].move, pf.poses[0].v, pf.poses[1].move, pf.poses[1].v, pf.poses[1].r
(2, 'j', None, 'l', 0.1, 0.005)
>>> pf = parse('''# ur3dq poses v2
... # robot: UR3
... c  p[0.1,0,0,0,0,0]  move=l
... ''', path="demo.ur3dq")
>>> pf.poses[0].coefficients.tolist(), pf.poses[0].move
([1.0, 0.0, 0.0, 0.0, 0.0, 0.05, 0.0, 0.0], 'l')
"""

from __future__ import annotations

import array
import errno
import gc
import math
import os
import re
import stat
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ur3dq.dualquat import DualQuaternion, canonical_sign
from ur3dq.errors import PoseFileError, UR3DQError, UsageError
from ur3dq.files import write_whole
from ur3dq.posevector import is_pose_vector_text, parse_pose_vector, pose_vector_to_coefficients
from ur3dq.robots import ROBOTS, Robot, get_robot

__all__ = [
    "MAGIC",
    "MAGIC_V2",
    "VERSION",
    "VERSIONS",
    "MOVES",
    "UNITS",
    "FRAMES",
    "Pose",
    "PoseFile",
    "PoseFileWriteError",
    "read",
    "read_bytes",
    "parse",
    "append",
    "PoseFileAppender",
    "write",
    "format_pose_line",
    "format_action_line",
    "Action",
    "ACTIONS",
    "header_lines",
    "canonical_sign",
    "NAME_PATTERN",
]

#: The version written by default (``append``, ``header_lines``); every v1 file is a valid v2 file too.
VERSION = 1
#: The versions this build reads and writes.
VERSIONS = (1, 2)
MAGIC = f"# ur3dq poses v{VERSION}"
MAGIC_V2 = "# ur3dq poses v2"
#: The kinds of move into a pose (v2 ``move=``): joint move, straight TCP line, screw motion.
MOVES = ("j", "l", "s")
UNITS = "m rad"
FRAME_FLANGE = "base -> flange"
FRAME_TCP = "base -> tcp"
FRAMES = (FRAME_FLANGE, FRAME_TCP)
NAME_PATTERN = r"[A-Za-z_][A-Za-z0-9_.-]*"
COLUMNS = "# name  rw rx ry rz  dw dx dy dz  [j1 j2 j3 j4 j5 j6 as recorded, rad]"
COLUMNS_V2 = COLUMNS + "  [move=j|l|s v=SPEED a=ACCELERATION r=BLEND_M]"

#: tolerance of the unit (|r| = 1) and rigidity (r·d = 0) checks.
TOLERANCE = 1e-6
#: at most this many problems are listed; the rest are counted.
MAX_PROBLEMS = 100

_NAME_RE = re.compile(rf"^{NAME_PATTERN}$")
_MAGIC_RE = re.compile(r"^#\s*ur3dq\s+poses\s+v(\S*)\s*$", re.IGNORECASE)
_HEADER_RE = re.compile(r"^#\s*([A-Za-z][A-Za-z0-9_-]*)\s*:\s*(.*?)\s*$")
_NUMBER_RE = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")
_NONFINITE_RE = re.compile(r"^[+-]?(nan|inf|infinity)$", re.IGNORECASE)
_HEADER_KEYS = ("robot", "units", "frame", "tcp", "kinematics")
_CONTROL_RE = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")
_DEFAULT_NAME_RE = re.compile(r"^p(\d+)$")
_ATTRIBUTE_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)=(.*)$")
_ATTRIBUTE_KEYS = ("move", "v", "a", "r")


class PoseFileWriteError(UR3DQError):
    """A pose file could not be written (read-only, disk full...; exit code 1).

    Raised by :func:`append` and :func:`write`; whatever the file held
    before the call is left as it was.
    """


#: The actions of a v2 file (``! KIND ...`` lines): kind -> (what it does, how it is written).
ACTIONS = {
    "do": ("set standard digital output N (0-7) to 0 or 1", "do N 0|1"),
    "tool_do": ("set tool digital output N (0-1) to 0 or 1", "tool_do N 0|1"),
    "wait": ("wait S seconds (0 < S <= 3600)", "wait S"),
    "wait_di": ("wait until standard digital input N (0-7) is 0 or 1, at most S seconds", "wait_di N 0|1 timeout S"),
}
#: Outputs / inputs an action may name: kind -> count (numbers 0 … count-1).
ACTION_CHANNELS = {"do": 8, "tool_do": 2, "wait_di": 8}
#: Longest ``wait`` and ``wait_di`` timeout [s].
MAX_WAIT = 3600.0


@dataclass(frozen=True, slots=True)
class Action:
    """One action of a v2 pose file (a ``!`` line), run after the pose before it has been reached.

    Attributes
    ----------
    kind : str
        ``"do"`` (standard digital output), ``"tool_do"`` (tool digital
        output), ``"wait"`` (seconds) or ``"wait_di"`` (wait for a standard
        digital input, with a timeout).
    number : int or None
        The output (``do``: 0-7, ``tool_do``: 0-1) or input (``wait_di``:
        0-7); None for ``wait``.
    value : bool or None
        The value set or waited for; None for ``wait``.
    seconds : float or None
        ``wait``: its duration; ``wait_di``: its timeout [s]; None for
        ``do`` and ``tool_do``.
    line : int
        1-based line in the file (0 when not from a file).

    Examples
    --------
    >>> Action("wait_di", 2, True, 5.0).text()
    'wait_di 2 1 timeout 5.0'
    >>> Action("do", 0, False).text(), Action("wait", seconds=0.5).text()
    ('do 0 0', 'wait 0.5')
    """

    kind: str
    number: int | None = None
    value: bool | None = None
    seconds: float | None = None
    line: int = 0

    def text(self, exact=True) -> str:
        """The action as the file writes it, without the ``!`` (``exact=False``: seconds as ``%g``, for messages)."""
        seconds = (_num if exact else "{:g}".format)
        if self.kind == "wait":
            return f"wait {seconds(self.seconds)}"
        bit = "1" if self.value else "0"
        if self.kind == "wait_di":
            return f"wait_di {self.number} {bit} timeout {seconds(self.seconds)}"
        return f"{self.kind} {self.number} {bit}"

    def describe(self) -> str:
        """The action for people, e.g. ``"set tool output 0 to 1"``, ``"wait 0.5 s"``."""
        if self.kind == "wait":
            return f"wait {self.seconds:g} s"
        bit = "1" if self.value else "0"
        if self.kind == "wait_di":
            return f"wait for input {self.number} = {bit} (at most {self.seconds:g} s)"
        where = "tool output" if self.kind == "tool_do" else "output"
        return f"set {where} {self.number} to {bit}"


@dataclass(slots=True)        # slots: a 100,000-pose file holds 100,000 of them
class Pose:
    """One pose of a pose file.

    Attributes
    ----------
    name : str
        Unique name, ``[A-Za-z_][A-Za-z0-9_.-]*``.
    pose : DualQuaternion
        Flange (or TCP) pose in the base frame, coefficients exactly as read.
    joints : ndarray, shape (6,), or None
        Joint angles recorded with the pose (rad), the IK reference.
    line : int
        1-based line number in the file (0 when not from a file).
    move : str
        The move *into* this pose (v2 ``move=``): ``"j"`` joint move (the
        default, and the only move of v1), ``"l"`` straight TCP line, ``"s"``
        screw motion.
    v, a : float or None
        Speed and acceleration of that move (v2 ``v=``, ``a=``; > 0): rad/s
        and rad/s² of the leading joint for ``j``, m/s and m/s² of the TCP
        for ``l`` and ``s``.  None: not given, the run's options apply.
    r : float or None
        Blend radius at this pose (v2 ``r=``, m, ≥ 0; 0 stops there).  None:
        not given, the run's ``--blend`` applies.
    actions : tuple of Action
        The v2 actions written after this pose (``!`` lines), in file order;
        they run once the pose has been reached, so the pose is a stop point.
    """

    name: str
    pose: DualQuaternion
    joints: np.ndarray | None = None
    line: int = 0
    move: str = "j"
    v: float | None = None
    a: float | None = None
    r: float | None = None
    actions: tuple = ()

    @property
    def coefficients(self) -> np.ndarray:
        """``rw rx ry rz dw dx dy dz``, ndarray shape (8,)."""
        return np.asarray(self.pose.coefficients, dtype=float)


@dataclass
class PoseFile:
    """A validated pose file.

    Attributes
    ----------
    path : str
        Where it was read from (``"<string>"`` for :func:`parse`).
    robot : Robot
        The model named by the ``robot`` header.
    tcp : ndarray, shape (6,)
        TCP offset ``x y z rx ry rz`` (m, rad); zero for flange poses.
    units : str
        Always ``"m rad"`` (versions 1 and 2).
    frame : str
        ``"base -> flange"`` or ``"base -> tcp"``.
    poses : list of Pose
        In file order.
    version : int
        The format version named on line 1, 1 or 2 (:data:`VERSIONS`);
        :func:`write` writes this version.
    kinematics : None, "nominal" or tuple of 6 int
        The model the poses were recorded in (v2 header ``# kinematics:``):
        ``"nominal"`` the nominal DH table, a tuple the six KinematicsInfo
        checksums of a calibrated arm (``# kinematics: calibrated C1 … C6``,
        8 hex digits each), None when the file does not say (v1 files,
        files written by hand): read as nominal.
    """

    path: str
    robot: Robot
    tcp: np.ndarray = field(default_factory=lambda: np.zeros(6))
    units: str = UNITS
    frame: str = FRAME_FLANGE
    poses: list = field(default_factory=list)
    version: int = VERSION
    kinematics: object = None

    def names(self) -> list:
        """Pose names in file order."""
        return [p.name for p in self.poses]

    def index(self, name: str) -> int:
        """Position of the pose called ``name``.

        Raises
        ------
        UsageError
            (a ValueError) when there is no such pose; the message lists the names.
        """
        for i, p in enumerate(self.poses):
            if p.name == name:
                return i
        known = ", ".join(self.names()) or "none"
        raise UsageError(f"{self.path} has no pose named {name!r} (poses: {known}).")

    def __getitem__(self, name: str) -> Pose:
        return self.poses[self.index(name)]

    def __len__(self) -> int:
        return len(self.poses)

    def coefficients(self) -> np.ndarray:
        """All poses as an ndarray of shape (N, 8)."""
        return np.array([p.coefficients for p in self.poses], dtype=float).reshape(-1, 8)


# --------------------------------------------------------------------------
# reading


def _read_error(name, exc: OSError) -> PoseFileError:
    """The one-sentence error for a pose file that cannot be opened or read."""
    if isinstance(exc, FileNotFoundError):
        return PoseFileError([f"{name}: no such file"])
    if isinstance(exc, IsADirectoryError):
        return PoseFileError([f"{name}: is a directory, not a pose file"])
    return PoseFileError([f"{name}: cannot read it ({exc.strerror or exc})"])


def read_bytes(path) -> bytes:
    """The bytes of the pose file at ``path``, or the one-sentence PoseFileError of :func:`read` (exit code 2).

    For callers that need the bytes too (``ur3dq export`` hashes them); :func:`parse` then validates them.
    """
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            return f.read()
    except OSError as exc:
        raise _read_error(name, exc) from None


def read(path) -> PoseFile:
    """Read and validate a pose file.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    PoseFile

    Raises
    ------
    PoseFileError
        With every problem as ``"FILE:LINE: what is wrong"`` (exit code 2),
        also when the file does not exist or cannot be read.
    """
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise _read_error(name, exc) from None
    owned = [data]
    del data                       # the reader frees the bytes once it has split them into lines
    return _parse_bytes(owned, name)


def parse(text, path: str = "<string>") -> PoseFile:
    """Validate pose-file text (``str`` or ``bytes``) held in memory; see :func:`read`."""
    data = text.encode("utf-8") if isinstance(text, str) else bytes(text)
    return _parse_bytes(data, path)


class _Problems:
    """Problems found so far, reported in line order, at most MAX_PROBLEMS listed."""

    def __init__(self, path):
        self.path = path
        self.items = []  # (line, message)

    def add(self, line, what):
        self.items.append((line, f"{self.path}:{line}: {what}"))

    def raise_if_any(self):
        if self.items:
            ordered = [m for _, m in sorted(self.items, key=lambda item: item[0])]
            listed, dropped = ordered[:MAX_PROBLEMS], len(ordered) - MAX_PROBLEMS
            if dropped > 0:
                listed.append(f"{self.path}: ... and {dropped} more problem{'s' if dropped > 1 else ''}")
            raise PoseFileError(listed)


def _shorten(text, limit=40):
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _numbers(tokens, what, line, problems):
    """Parse tokens as finite floats; report each bad one; None if any is bad."""
    values, ok = [], True
    for i, tok in enumerate(tokens, 1):
        if _NONFINITE_RE.match(tok):
            problems.add(line, f"value {i} of the {what} is {tok}; every number must be finite")
            ok = False
        elif not _NUMBER_RE.match(tok):
            problems.add(line, f"value {i} of the {what} is {_shorten(tok)}, not a number")
            ok = False
        else:
            v = float(tok)
            if not math.isfinite(v):
                problems.add(line, f"value {i} of the {what} is {tok}, too large to be a finite number")
                ok = False
            values.append(v)
    return values if ok else None


#: Bytes a pose line may hold to take the reader's fast path: ASCII letters and digits, ``_ . + -``,
#: blanks, and carriage returns at the end of the line.  Every other line (comments, headers,
#: control characters, non-ASCII text) goes through the line rules of :class:`_Scan` one by one.
_PLAIN_BYTES = bytes(range(0x30, 0x3A)) + bytes(range(0x41, 0x5B)) + bytes(range(0x61, 0x7B)) + b"_.+- \t\r"
#: The vectorised checks of plain pose lines accept ``| |r| - 1 |`` and ``|r·d|`` up to TOLERANCE minus
#: this (their sums may round differently from ``math.hypot``); lines nearer the limit, and every line
#: with a problem, are judged (and reported) by the line-by-line rules.
_FAST_MARGIN = 1e-12
_NAN6 = (math.nan,) * 6
_new_dq = DualQuaternion.__new__
_set_dq = object.__setattr__


@contextmanager
def _gc_paused():
    """The cyclic garbage collector paused (the reader creates a few objects per line, none cyclic)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


class _Scan:
    """The line rules of the reader (magic, bad bytes, headers, comments) applied to one line at a time."""

    def __init__(self, problems, last, ends_with_newline):
        self.problems = problems
        self.last = last
        self.ends_with_newline = ends_with_newline
        self.header = {}
        self.header_line = {}
        self.seen_pose = False
        self.magic_ok = False
        self.version = VERSION

    def line(self, lineno, raw):
        """Scan one raw line (bytes without its newline): None, or the pose entry ``(name, tokens, truncated)``."""
        problems = self.problems
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            problems.add(
                lineno,
                f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at column {exc.start + 1}); is this a binary file?",
            )
            return None
        if lineno == 1:
            text = text.lstrip("\ufeff")
        text = text.rstrip("\r")
        bad = _CONTROL_RE.search(text)
        if bad:
            problems.add(
                lineno,
                f"control character U+{ord(bad.group()):04X} at column {bad.start() + 1}; is this a binary file?",
            )
            return None

        if lineno == 1:
            m = _MAGIC_RE.match(text.strip())
            if m is None:
                problems.add(1, f"not a ur3dq pose file: expected the first line {MAGIC!r}, found {_shorten(text.strip())}")
            elif m.group(1) not in [str(v) for v in VERSIONS]:
                # the rest of an unknown version's format is unknown too: stop here
                known = " and ".join(f"v{v}" for v in VERSIONS)
                problems.add(
                    1, f"unknown pose file version {'v' + m.group(1)!r}; this build of ur3dq reads {known} only"
                )
                problems.raise_if_any()
            else:
                self.magic_ok = True
                self.version = int(m.group(1))
                return None

        stripped = text.strip()
        if stripped.startswith("#"):
            m = _HEADER_RE.match(stripped)
            if m and m.group(1).lower() in _HEADER_KEYS:
                key = m.group(1).lower()
                if self.seen_pose:
                    problems.add(lineno, f"header {key!r} after the first pose; headers must come before the poses")
                elif key in self.header:
                    problems.add(lineno, f"header {key!r} given twice (first on line {self.header_line[key]})")
                else:
                    self.header[key] = m.group(2)
                    self.header_line[key] = lineno
            return None
        body = text.split("#", 1)[0].strip()
        if not body:
            return None
        if body.startswith("!"):
            if self.version < 2:
                problems.add(lineno, f"the action {_shorten(body)} needs a v2 file: make line 1 {MAGIC_V2!r}")
                return None
            return None, body[1:].strip(), False            # an action: no name
        self.seen_pose = True
        tokens = body.split()
        numbers = len(tokens) - 1
        if "=" in body:                     # v2 attributes after the numbers: count the numbers only
            numbers = next((k for k, tok in enumerate(tokens[1:]) if "=" in tok), numbers)
        truncated = lineno == self.last and not self.ends_with_newline and _looks_cut(tokens, numbers)
        return tokens[0], tokens[1:], truncated


def _action_number(lineno, kind, token, problems):
    """The output / input number of an action (an int in range), or None after a problem."""
    count = ACTION_CHANNELS[kind]
    what = "tool output" if kind == "tool_do" else ("input" if kind == "wait_di" else "output")
    if token is None or not re.fullmatch(r"\d+", token) or int(token) >= count:
        shown = "nothing" if token is None else _shorten(token)
        problems.add(lineno, f"{kind}: the {what} number is 0 to {count - 1}, not {shown}")
        return None
    return int(token)


def _action_bit(lineno, kind, token, problems):
    """The value of a do / tool_do / wait_di action (a bool), or None after a problem."""
    if token in ("0", "1"):
        return token == "1"
    shown = "nothing" if token is None else _shorten(token)
    problems.add(lineno, f"{kind}: the value is 0 or 1, not {shown}")
    return None


def _action_seconds(lineno, kind, token, problems, what="the time"):
    """A wait's seconds (0 < S <= MAX_WAIT, finite), or None after a problem."""
    shown = "nothing" if token is None else _shorten(token)
    if token is None or not _NUMBER_RE.match(token):
        problems.add(lineno, f"{kind}: {what} is a number of seconds, not {shown}")
        return None
    x = float(token)
    if not 0.0 < x <= MAX_WAIT:
        problems.add(lineno, f"{kind}: {what} is {shown} s; it must be more than 0 and at most {MAX_WAIT:g} s")
        return None
    return x


def _parse_action(lineno, body, problems):
    """One action line's text after the ``!``: the :class:`Action`, or None after a problem."""
    toks = body.split()
    kind = toks[0] if toks else ""
    if kind not in ACTIONS:
        known = "; ".join(f"'! {form}'" for _, form in ACTIONS.values())
        what = f"unknown action {_shorten(body)}" if body else "no action"
        problems.add(lineno, f"{what} after '!' (known: {known})")
        return None
    form = ACTIONS[kind][1]
    sizes = {"do": 3, "tool_do": 3, "wait": 2, "wait_di": 5}
    if len(toks) != sizes[kind] or (kind == "wait_di" and toks[3] != "timeout"):
        problems.add(lineno, f"bad {kind} action {_shorten(body)}: it is written '! {form}'")
        return None
    if kind == "wait":
        seconds = _action_seconds(lineno, kind, toks[1], problems)
        return None if seconds is None else Action(kind, None, None, seconds, lineno)
    number = _action_number(lineno, kind, toks[1], problems)
    value = _action_bit(lineno, kind, toks[2], problems)
    seconds = _action_seconds(lineno, kind, toks[4], problems, "the timeout") if kind == "wait_di" else None
    if number is None or value is None or (kind == "wait_di" and seconds is None):
        return None
    return Action(kind, number, value, seconds, lineno)


def _check_name(lineno, name, first_line, problems) -> bool:
    """The name rules of one pose line (valid, unique); records the first use in ``first_line``."""
    if not _NAME_RE.match(name):
        problems.add(
            lineno,
            f"bad name {_shorten(name)}: a name starts with a letter or '_' and holds only letters, digits, '_', '.', '-'",
        )
        return False
    if name in first_line:
        problems.add(lineno, f"duplicate name {name!r} (first used on line {first_line[name]})")
        return False
    first_line[name] = lineno
    return True


def _plain(token, limit=40):
    """A token of the file as it is written (no quotes), cut at ``limit`` characters."""
    return token if len(token) <= limit else token[:limit] + "..."


def _check_attribute_value(lineno, key, value, problems):
    """The value of one ``key=value`` attribute: the str (move) or float (v, a, r), or None after a problem."""
    shown = f"{key}={_plain(value)}"
    if key == "move":
        if value in MOVES:
            return value
        problems.add(lineno, f"{shown} is not a move: move is j (joint move), l (straight line) or s (screw motion)")
        return None
    if _NONFINITE_RE.match(value):
        problems.add(lineno, f"{shown} is not finite; every number must be finite")
        return None
    if not _NUMBER_RE.match(value):
        problems.add(lineno, f"{shown} is not a number")
        return None
    x = float(value)
    if not math.isfinite(x):
        problems.add(lineno, f"{shown} is too large to be a finite number")
        return None
    if key == "r":
        if x >= 0.0:
            return x
        problems.add(lineno, f"{shown}: the blend radius must be 0 or more (m)")
        return None
    if x > 0.0:
        return x
    what = "speed" if key == "v" else "acceleration"
    problems.add(lineno, f"{shown}: the {what} of the move must be greater than 0")
    return None


def _check_attributes(lineno, tokens, version, problems):
    """The ``key=value`` tokens of one pose line: a dict of the Pose fields they give, or None after a problem."""
    if version < 2:
        problems.add(lineno, f"{_plain(tokens[0])} needs a v2 file: make line 1 {MAGIC_V2!r}")
        return None
    found, seen, ok = {}, set(), True
    for tok in tokens:
        m = _ATTRIBUTE_RE.match(tok)
        if m is None or not m.group(2):
            problems.add(lineno, f"bad attribute {_shorten(tok)}: an attribute is key=value without spaces, "
                                 "e.g. move=l or v=0.1")
            ok = False
            continue
        key, value = m.groups()
        if key not in _ATTRIBUTE_KEYS:
            problems.add(lineno, f"unknown attribute {_shorten(key)} (known: {', '.join(_ATTRIBUTE_KEYS)})")
            ok = False
        elif key in seen:
            problems.add(lineno, f"attribute {key!r} given twice; each key at most once per pose")
            ok = False
        else:
            seen.add(key)
            x = _check_attribute_value(lineno, key, value, problems)
            if x is None:
                ok = False
            else:
                found[key] = x
    return found if ok else None


def _check_entry(lineno, name, toks, truncated, ok, robot, problems, version=VERSION):
    """The rules of one pose line after its name (numbers, unit, rigid, joints, v2 attributes): the Pose, or None."""
    attributes = {}
    for k, tok in enumerate(toks):
        if "=" in tok:
            toks, attribute_tokens = toks[:k], toks[k:]
            stray = [t for t in attribute_tokens if "=" not in t]
            if stray:
                problems.add(lineno, f"{_shorten(stray[0])} after the attribute {_shorten(attribute_tokens[0])}: "
                                     "a pose line is the name, the 8 (or 14) numbers, then key=value attributes")
                return None
            attributes = _check_attributes(lineno, attribute_tokens, version, problems)
            if attributes is None:
                ok = False
            break
    if toks and is_pose_vector_text(toks[0]):
        return _pose_vector_entry(lineno, name, toks, truncated, ok, robot, problems, version, attributes)
    misplaced = next((k for k, tok in enumerate(toks) if is_pose_vector_text(tok)), None)
    if misplaced is not None:
        problems.add(lineno, f"the pose vector {_shorten(toks[misplaced])} comes after {misplaced} "
                             f"number{'s' if misplaced != 1 else ''}: a pose line is the name, the pose (8 "
                             "coefficients or one p[x,y,z,rx,ry,rz]), the optional 6 joints, then the attributes")
        return None
    if truncated:
        problems.add(
            lineno,
            f"truncated last line: no newline at the end and {len(toks)} numbers instead of 8 or 14",
        )
        return None
    if len(toks) not in (8, 14):
        problems.add(
            lineno,
            f"wrong field count: expected a name and 8 numbers (or 14 with joints), found {len(toks)} numbers",
        )
        return None
    coeffs = _numbers(toks[:8], "pose", lineno, problems)
    joints = _numbers(toks[8:], "joints", lineno, problems) if len(toks) == 14 else []
    if coeffs is None or joints is None:
        return None
    c = np.array(coeffs, dtype=float)
    # math.hypot and Python floats: huge finite values (1e308) give a large
    # norm or inf, never numpy's overflow warning on the user's terminal
    norm = math.hypot(*c[:4].tolist())
    if not abs(norm - 1.0) <= TOLERANCE:
        problems.add(lineno, f"|r| = {norm!r}, not 1 within {TOLERANCE:g}: the rotation is not a unit quaternion")
        ok = False
    dot = sum(a * b for a, b in zip(c[:4].tolist(), c[4:].tolist()))
    if not abs(dot) <= TOLERANCE:
        problems.add(lineno, f"r·d = {dot!r}, not 0 within {TOLERANCE:g}: not a rigid motion")
        ok = False
    q, joints_ok = _joints_within_limits(lineno, joints, robot, problems)
    if ok and joints_ok:
        return Pose(name=name, pose=DualQuaternion.from_coefficients(c), joints=q, line=lineno, **attributes)
    return None


def _joints_within_limits(lineno, joints, robot, problems):
    """The recorded joints of a pose line (list of floats, may be empty) as (ndarray or None, within the limits)."""
    if not joints:
        return None, True
    q = np.array(joints, dtype=float)
    ok = True
    if robot is not None:
        lim = np.asarray(robot.joint_limits, dtype=float)
        for i in range(6):
            if not lim[i, 0] <= q[i] <= lim[i, 1]:
                problems.add(
                    lineno,
                    f"joint {i + 1} = {float(q[i])!r} rad is outside the {robot.name} range "
                    f"[{float(lim[i, 0])!r}, {float(lim[i, 1])!r}]",
                )
                ok = False
    return q, ok


def _looks_cut(tokens, numbers) -> bool:
    """Whether a pose line's ``tokens`` (the name first; ``numbers`` of them before the attributes) look cut short.

    A pose is 8 coefficients (8 or 14 numbers with the joints) or one
    ``p[...]`` token (1 or 7 with the joints) that ends in ``]``.
    """
    if len(tokens) > 1 and is_pose_vector_text(tokens[1]):
        return numbers not in (1, 7) or not tokens[1].endswith("]")
    return numbers not in (8, 14)


def _pose_vector_entry(lineno, name, toks, truncated, ok, robot, problems, version, attributes):
    """The rules of a pose line whose pose is a UR pose vector ``p[x,y,z,rx,ry,rz]`` (v2): the Pose, or None.

    The vector is converted to the 8 coefficients in the written sign
    (``rw ≥ 0``, :func:`ur3dq.posevector.pose_vector_to_coefficients`) and
    then checked as a coefficient line is (unit, rigid, joints).
    """
    first = toks[0]
    if version < 2:
        problems.add(lineno, f"the pose vector {_shorten(first)} needs a v2 file: make line 1 {MAGIC_V2!r}")
        ok = False
    if "]" not in first:
        closing = next((k for k, tok in enumerate(toks) if "]" in tok), None)
        if closing is not None:
            problems.add(lineno, f"the pose vector {_shorten(' '.join(toks[:closing + 1]))} has spaces inside; "
                                 "write p[x,y,z,rx,ry,rz] as one token without spaces")
            return None
    if truncated:
        cut = (f"the pose vector {_shorten(first)} has no closing ']'" if not first.endswith("]")
               else f"{len(toks) - 1} joints after the pose vector instead of 0 or 6")
        problems.add(lineno, f"truncated last line: no newline at the end and {cut}")
        return None
    try:
        vector = parse_pose_vector(first)
    except UsageError as exc:
        problems.add(lineno, str(exc))
        vector = None
    if len(toks) not in (1, 7):
        problems.add(lineno, f"wrong field count: expected a name, the pose vector and 6 joints or none, "
                             f"found {len(toks) - 1} numbers after the pose vector")
        return None
    joints = _numbers(toks[1:], "joints", lineno, problems) if len(toks) == 7 else []
    if vector is None or joints is None:
        return None
    c = pose_vector_to_coefficients(vector)
    q, joints_ok = _joints_within_limits(lineno, joints, robot, problems)
    if ok and joints_ok:
        return Pose(name=name, pose=DualQuaternion.from_coefficients(c), joints=q, line=lineno, **attributes)
    return None


def _plain_rows_clean(values, has_joints, robot):
    """Which plain pose lines (rows of 14 numbers, NaN joints where there are none) certainly pass every check."""
    c = values[:, :8]
    j = values[:, 8:]
    with np.errstate(all="ignore"):           # 1e308² is inf here: such rows fail and are judged line by line
        ok = np.isfinite(c).all(axis=1) & (np.isfinite(j).all(axis=1) | ~has_joints)
        r0, r1, r2, r3, d0, d1, d2, d3 = c.T
        norm = np.sqrt(((r0 * r0 + r1 * r1) + r2 * r2) + r3 * r3)
        dot = ((r0 * d0 + r1 * d1) + r2 * d2) + r3 * d3
        ok &= np.abs(norm - 1.0) <= TOLERANCE - _FAST_MARGIN
        ok &= np.abs(dot) <= TOLERANCE - _FAST_MARGIN
    if robot is not None:
        lim = np.asarray(robot.joint_limits, dtype=float)
        ok &= ((j >= lim[:, 0]) & (j <= lim[:, 1])).all(axis=1) | ~has_joints
    return ok


def _parse_bytes(data: bytes, path: str, fast: bool = True) -> PoseFile:
    """Validate pose-file bytes.

    Lines after the first pose that hold nothing but a name and 8 or 14
    plain numbers are read with one ``split`` and ``float`` per number and
    checked together (numpy); every other line, and every line that may
    have a problem, goes through the line-by-line rules, which word the
    problems.  Both give the same PoseFile and the same problems
    (``fast=False``: every line by the rules, for the tests).
    """
    if type(data) is list:          # [bytes]: handed over, freed after the split
        data = data.pop()
    problems = _Problems(path)
    if not data.strip():
        problems.add(1, f"empty file (expected the first line {MAGIC!r})")
        problems.raise_if_any()

    raw_lines = data.split(b"\n")
    del data
    ends_with_newline = raw_lines[-1] == b""
    if ends_with_newline:
        raw_lines.pop()
    last = len(raw_lines)

    scan = _Scan(problems, last, ends_with_newline)
    # (line, name, tokens, truncated); tokens is an int for a plain line: its row in `values`
    entries = []
    values = array.array("d")          # 14 numbers per plain line (NaN joints when it has none)
    has_joints = bytearray()
    row_lines = array.array("q")       # the line of each plain row
    plain = _PLAIN_BYTES
    with _gc_paused():
        lineno = 0
        for raw in raw_lines:
            lineno += 1
            if fast and scan.seen_pose and not raw.translate(None, plain) and (b"\r" not in raw
                                                                     or b"\r" not in raw.rstrip(b"\r")):
                toks = raw.split()
                if not toks:
                    continue
                n = len(toks) - 1
                name = toks[0]
                if (n == 14 or n == 8) and raw.count(b"_") == name.count(b"_"):   # float() takes 1_0, the rules not
                    mark = len(values)
                    try:
                        values.extend(map(float, toks[1:]))
                    except ValueError:
                        del values[mark:]
                    else:
                        if n == 8:
                            values.extend(_NAN6)
                        has_joints.append(n == 14)
                        row_lines.append(lineno)
                        entries.append((lineno, name.decode("ascii"), len(has_joints) - 1, False))
                        continue
                entries.append((lineno, name.decode("ascii"), [t.decode("ascii") for t in toks[1:]],
                                lineno == last and not ends_with_newline and n not in (8, 14)))
                continue
            entry = scan.line(lineno, raw)
            if entry is not None:
                entries.append((lineno, *entry))

    if not scan.magic_ok and not problems.items:        # (the data is not blank: checked above)
        problems.add(1, f"not a ur3dq pose file: expected the first line {MAGIC!r}")

    header, header_line = scan.header, scan.header_line
    version = scan.version
    # ---- headers
    robot = None
    if "robot" not in header:
        problems.add(1 if not entries else entries[0][0], "missing header '# robot: MODEL' before the first pose")
    else:
        value = header["robot"]
        key = value.strip().upper()
        match = [r for n, r in ROBOTS.items() if n.upper() == key]
        if match:
            robot = match[0]
        else:
            problems.add(header_line["robot"], f"unknown robot {_shorten(value)} (known: {', '.join(ROBOTS)})")

    units = UNITS
    if "units" in header:
        u = " ".join(header["units"].split())
        if u != UNITS:
            problems.add(header_line["units"], f"unsupported units {_shorten(header['units'])}; this build reads {UNITS!r} only")
        units = u

    tcp = np.zeros(6)
    if "tcp" in header:
        toks = header["tcp"].split()
        if len(toks) != 6:
            problems.add(
                header_line["tcp"],
                f"bad tcp: expected 6 numbers 'x y z rx ry rz' (m, rad), found {len(toks)}",
            )
        else:
            vals = _numbers(toks, "tcp", header_line["tcp"], problems)
            if vals is not None:
                tcp = np.array(vals, dtype=float)

    frame = FRAME_FLANGE
    if "frame" in header:
        f = re.sub(r"\s*->\s*", " -> ", " ".join(header["frame"].split())).lower()
        if f not in FRAMES:
            problems.add(
                header_line["frame"],
                f"unsupported frame {_shorten(header['frame'])}; this build reads {FRAME_FLANGE!r} or {FRAME_TCP!r}",
            )
        elif f == FRAME_FLANGE and np.any(tcp != 0.0):
            problems.add(
                header_line["frame"],
                f"frame {FRAME_FLANGE!r} contradicts the non-zero tcp; poses with a TCP are {FRAME_TCP!r}",
            )
        frame = f
    elif np.any(tcp != 0.0):
        frame = FRAME_TCP

    kinematics = None
    if "kinematics" in header:
        kinematics = _parse_kinematics(header["kinematics"], header_line["kinematics"], version, problems)

    # ---- poses
    table = np.frombuffer(values, dtype=float).reshape(-1, 14)
    mask = np.frombuffer(bytes(has_joints), dtype=np.uint8).astype(bool)
    clean = _plain_rows_clean(table, mask, robot)
    # the plain lines that may have a problem are judged by the rules: keep those lines, free the others
    recheck = {row_lines[row]: raw_lines[row_lines[row] - 1] for row in np.flatnonzero(~clean).tolist()}
    del raw_lines
    coefficients = table[:, :8].copy()              # the poses' coefficients (read-only views below)
    coefficients.setflags(write=False)
    joint_rows = table[:, 8:].copy()
    del table
    poses = []
    first_line = {}
    name_re = _NAME_RE.match
    previous = None          # the pose line before an action: its Pose, or False when the line had a problem
    with _gc_paused():
        for lineno, name, toks, truncated in entries:
            if name is None:                        # an action line
                action = _parse_action(lineno, toks, problems)
                if previous is None:
                    problems.add(lineno, "an action must follow a pose: it runs once the pose before it is reached")
                elif action is not None and previous:
                    _attach_action(previous, action, path, problems)
                continue
            previous = False
            # _check_name inlined for the common case (a new, valid name)
            if name_re(name) and name not in first_line:
                first_line[name] = lineno
                ok = True
            else:
                ok = _check_name(lineno, name, first_line, problems)
            if type(toks) is int:
                row = toks
                if clean[row]:
                    if ok:
                        dq = _new_dq(DualQuaternion)
                        _set_dq(dq, "_c", coefficients[row])
                        previous = Pose(name, dq, joint_rows[row] if mask[row] else None, lineno)
                        poses.append(previous)
                    continue
                toks = recheck[lineno].decode("ascii").split()[1:]   # judged by the rules below
            pose = _check_entry(lineno, name, toks, truncated, ok, robot, problems, version)
            if pose is not None:
                poses.append(pose)
                previous = pose

    problems.raise_if_any()
    return PoseFile(path=path, robot=robot, tcp=tcp, units=units, frame=frame, poses=poses, version=version,
                    kinematics=kinematics)


def _parse_kinematics(value, line, version, problems):
    """The ``# kinematics:`` header: "nominal", a tuple of 6 checksums, or None after a problem."""
    toks = value.split()
    if version < 2:
        problems.add(line, "header 'kinematics' needs a version 2 pose file ('# ur3dq poses v2' on line 1)")
        return None
    if toks == ["nominal"]:
        return "nominal"
    if toks[:1] == ["calibrated"] and len(toks) == 7 and all(re.fullmatch(r"[0-9a-fA-F]{8}", t) for t in toks[1:]):
        return tuple(int(t, 16) for t in toks[1:])
    problems.add(line, f"bad kinematics {_shorten(value)}: expected 'nominal' or 'calibrated' and the arm's six "
                       f"KinematicsInfo checksums (8 hex digits each)")
    return None


def kinematics_text(kinematics) -> str:
    """The value of a ``# kinematics:`` header for :attr:`PoseFile.kinematics` (None: "nominal").

    >>> kinematics_text((0x5eaba860, 1, 2, 3, 4, 0xffffffff))
    'calibrated 5eaba860 00000001 00000002 00000003 00000004 ffffffff'
    >>> kinematics_text(None)
    'nominal'
    """
    if kinematics is None or kinematics == "nominal":
        return "nominal"
    sums = tuple(int(c) for c in kinematics)
    if len(sums) != 6 or not all(0 <= c <= 0xFFFFFFFF for c in sums):
        raise UsageError(f"kinematics: expected 'nominal' or six 32-bit checksums, got {kinematics!r}.")
    return "calibrated " + " ".join(f"{c:08x}" for c in sums)


def _attach_action(pose, action, path, problems):
    """Add ``action`` to the actions after ``pose``; a pose with its own blend radius cannot have any."""
    if pose.r is not None and pose.r > 0.0 and not pose.actions:
        problems.add(action.line, f"the action '! {action.text(exact=False)}' follows pose '{pose.name}' (line {pose.line}), "
                                  f"which has r={pose.r:g}: a pose with actions is a stop point; remove its r= or "
                                  "make it r=0")
    pose.actions = pose.actions + (action,)


# --------------------------------------------------------------------------
# writing


def _coefficients_of(pose) -> np.ndarray:
    if isinstance(pose, DualQuaternion):
        c = np.asarray(pose.coefficients, dtype=float)
    else:
        c = np.asarray(pose, dtype=float)
    if c.shape != (8,):
        raise UsageError(f"a pose is 8 coefficients rw rx ry rz dw dx dy dz, got shape {c.shape}.")
    if not np.all(np.isfinite(c)):
        raise UsageError("the pose has a NaN or infinite coefficient.")
    norm = math.sqrt(float(c[:4] @ c[:4]))
    if abs(norm - 1.0) > TOLERANCE:
        raise UsageError(f"the pose is not a unit dual quaternion (|r| = {norm!r}).")
    dot = float(c[:4] @ c[4:])
    if abs(dot) > TOLERANCE:
        raise UsageError(f"the pose is not a rigid motion (r·d = {dot!r}).")
    return c


def _num(x) -> str:
    return repr(float(x))


def _attribute_number(key, value, what, minimum_ok) -> str:
    """``key=value`` of one numeric attribute, lossless; UsageError for a value the reader would refuse."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if not (math.isfinite(x) and minimum_ok(x)):
        raise UsageError(f"{key} must be {what}, not {value!r}.")
    return f"{key}={_num(x)}"


def _attribute_text(move="j", v=None, a=None, r=None) -> str:
    """The v2 attributes of a pose line (``""`` when there are none): only those given, ``move`` only when not j."""
    if move not in MOVES:
        raise UsageError(f"move must be j (joint move), l (straight line) or s (screw motion), not {move!r}.")
    parts = [] if move == "j" else [f"move={move}"]
    if v is not None:
        parts.append(_attribute_number("v", v, "a finite speed greater than 0", lambda x: x > 0.0))
    if a is not None:
        parts.append(_attribute_number("a", a, "a finite acceleration greater than 0", lambda x: x > 0.0))
    if r is not None:
        parts.append(_attribute_number("r", r, "a finite blend radius of 0 m or more", lambda x: x >= 0.0))
    return " ".join(parts)


def format_pose_line(name: str, pose, joints=None, move="j", v=None, a=None, r=None) -> str:
    """One pose line (with its newline), in the written sign, lossless floats.

    Parameters
    ----------
    name : str
    pose : DualQuaternion or array_like, shape (8,)
        Unit dual quaternion ``rw rx ry rz dw dx dy dz``.
    joints : array_like, shape (6,), optional
        Recorded joints (rad).
    move : {"j", "l", "s"}
        The move into the pose; written (``move=l``) only when not ``"j"``.
    v, a, r : float, optional
        Speed (> 0), acceleration (> 0) and blend radius (≥ 0, m) of the
        move, each written (``v=0.1``) only when given.  A line with any
        attribute belongs in a version 2 file (:func:`header_lines` with
        ``version=2``).

    Raises
    ------
    UsageError
        A pose that is not a unit rigid dual quaternion, or an attribute the
        reader would refuse (unknown move, non-finite or out-of-range value).

    Examples
    --------
    >>> format_pose_line("a", [-1, 0, 0, 0, 0, -0.05, 0, 0])
    'a  1.0 -0.0 -0.0 -0.0  -0.0 0.05 -0.0 -0.0\\n'
    >>> format_pose_line("b", [1, 0, 0, 0, 0, 0.05, 0, 0], move="l", v=0.1, r=0)
    'b  1.0 0.0 0.0 0.0  0.0 0.05 0.0 0.0  move=l v=0.1 r=0.0\\n'
    """
    c = canonical_sign(_coefficients_of(pose))
    parts = [name, " ".join(map(_num, c[:4])), " ".join(map(_num, c[4:]))]
    if joints is not None:
        parts.append(" ".join(map(_num, np.asarray(joints, dtype=float).reshape(6))))
    if move != "j" or v is not None or a is not None or r is not None:
        parts.append(_attribute_text(move, v, a, r))
    return "  ".join(parts) + "\n"


def format_action_line(action: Action) -> str:
    """One action line (with its newline), as a v2 file holds it.

    Raises
    ------
    UsageError
        An action the reader would refuse (unknown kind, number out of
        range, value not a bool, seconds not in (0, 3600]).

    Examples
    --------
    >>> format_action_line(Action("tool_do", 0, True))
    '! tool_do 0 1\\n'
    >>> format_action_line(Action("wait_di", 3, False, 2.5))
    '! wait_di 3 0 timeout 2.5\\n'
    """
    problems = _Problems("<action>")
    try:
        text = Action.text(action) if isinstance(action, Action) else ""
    except (TypeError, ValueError):
        text = ""
    back = _parse_action(0, text, problems) if text else None
    if back is None or back.text() != text or (action.kind != "wait" and not isinstance(action.value, bool)):
        raise UsageError(f"not an action a pose file can hold: {action!r}.")
    return f"! {text}\n"


def _check_version(version) -> int:
    if version not in VERSIONS:
        raise UsageError(f"pose file version {version!r} is not one this build writes (1 or 2).")
    return int(version)


def header_lines(robot="UR3", tcp=None, version=VERSION, kinematics=None) -> str:
    """The header of a new pose file (magic, robot, units, frame, tcp, column legend).

    ``version=2`` writes the v2 magic ``# ur3dq poses v2`` (needed by pose
    lines with attributes) and a legend that names the attributes.
    ``kinematics`` (:attr:`PoseFile.kinematics`, version 2 only) adds the
    ``# kinematics:`` line: the model the poses are in.

    >>> header_lines("UR3", version=2).splitlines()[0]
    '# ur3dq poses v2'
    """
    version = _check_version(version)
    rob = get_robot(robot)
    t = np.zeros(6) if tcp is None else np.asarray(tcp, dtype=float).reshape(6)
    frame = FRAME_TCP if np.any(t != 0.0) else FRAME_FLANGE
    magic, columns = (MAGIC, COLUMNS) if version == 1 else (MAGIC_V2, COLUMNS_V2)
    kin = ""
    if kinematics is not None:
        if version < 2:
            raise UsageError("the kinematics header needs a version 2 pose file.")
        kin = f"# kinematics: {kinematics_text(kinematics)}\n"
    return (
        f"{magic}\n# robot: {rob.name}\n# units: {UNITS}\n# frame: {frame}\n"
        f"# tcp: {' '.join(map(_num, t))}\n{kin}{columns}\n"
    )


def _check_tcp(tcp) -> np.ndarray:
    if tcp is None:
        return np.zeros(6)
    if isinstance(tcp, DualQuaternion):
        tcp = tcp.to_pose_vector()
    t = np.asarray(tcp, dtype=float)
    if t.shape != (6,) or not np.all(np.isfinite(t)):
        raise UsageError("a TCP offset is 6 finite numbers x y z rx ry rz (m, rad).")
    return t


def _check_joints(joints, robot: Robot):
    if joints is None:
        return None
    q = np.asarray(joints, dtype=float)
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise UsageError("joints are 6 finite angles in rad.")
    lim = np.asarray(robot.joint_limits, dtype=float)
    for i in range(6):
        if not lim[i, 0] <= q[i] <= lim[i, 1]:
            raise UsageError(
                f"joint {i + 1} = {float(q[i])!r} rad is outside the {robot.name} range "
                f"[{float(lim[i, 0])!r}, {float(lim[i, 1])!r}]."
            )
    return q


def _next_default_name(names) -> str:
    taken = set(names)
    numbers = [int(m.group(1)) for n in names if (m := _DEFAULT_NAME_RE.match(n))]
    k = max(numbers, default=0) + 1
    while f"p{k}" in taken:
        k += 1
    return f"p{k}"


def _write_error(path, exc, action="nothing was written") -> PoseFileWriteError:
    reason = exc.strerror or str(exc)
    if exc.errno == errno.ENOSPC:
        reason = "the disk is full"
    return PoseFileWriteError(f"Cannot write {path}: {reason}; {action}.")


def _lock(fd):
    try:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX)
    except (ImportError, OSError):
        pass


def _create_whole(path, data: bytes) -> bool:
    """Create ``path`` holding exactly ``data`` (fsynced) in one step; False if it exists already.

    :func:`ur3dq.files.write_whole`: a hidden temporary file in the same
    folder, hard-linked to ``path`` (atomic, never replaces an existing
    file).  A crash can leave only that temporary file behind.
    """
    try:
        write_whole(path, data)
    except FileExistsError:
        return False
    except OSError as exc:
        raise _write_error(path, exc, "no file was left behind") from None
    return True


#: Bytes of the file's end an append index remembers and compares (with the file's identity and
#: times) before it trusts what it knows about the file.
_TAIL = 64
#: At most this many files' append indexes are kept by :func:`append`.
_INDEX_CACHE_SIZE = 8


def _file_key(st):
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


class _AppendIndex:
    """What appending to one pose file needs to know about it, taken from one full read.

    ``names`` maps every pose name to its line; ``lines`` counts the newlines,
    ``max_p`` is the largest k of the ``p<k>`` names.  ``key`` (device, inode,
    size, modification and change times) and ``tail`` (its last bytes) say
    which state of the file this describes.
    """

    __slots__ = ("key", "tail", "robot", "tcp", "names", "max_p", "lines", "ends_with_newline", "kinematics")

    def __init__(self, data: bytes, pf, st):
        self.key = _file_key(st)
        self.tail = data[-_TAIL:]
        self.robot = pf.robot.name
        self.tcp = np.asarray(pf.tcp, dtype=float)
        self.kinematics = None if pf.kinematics in (None, "nominal") else pf.kinematics
        self.names = {p.name: p.line for p in pf.poses}
        self.max_p = max((int(m.group(1)) for n in self.names if (m := _DEFAULT_NAME_RE.match(n))), default=0)
        self.lines = data.count(b"\n")
        self.ends_with_newline = data.endswith(b"\n")

    def describes(self, fd, st) -> bool:
        """True when the open file ``fd`` (fstat ``st``) is still exactly the state this index was taken from."""
        if self.key != _file_key(st):
            return False
        n = min(_TAIL, st.st_size)
        try:
            return os.pread(fd, n, st.st_size - n) == self.tail
        except OSError:
            return False

    def next_name(self) -> str:
        k = self.max_p + 1
        while f"p{k}" in self.names:     # never true, kept as _next_default_name has it
            k += 1
        return f"p{k}"

    def add(self, name, text: bytes, st):
        """Record that ``text`` (ending in a newline, holding the pose ``name``) was appended; ``st`` the new fstat."""
        if not self.ends_with_newline:
            self.lines += 1
        self.lines += 1
        self.names[name] = self.lines
        m = _DEFAULT_NAME_RE.match(name)
        if m:
            self.max_p = max(self.max_p, int(m.group(1)))
        self.ends_with_newline = True
        self.tail = (self.tail + text)[-_TAIL:]
        self.key = _file_key(st)


def _read_fd(fd, size) -> bytes:
    parts = []
    offset = 0
    while offset < size:
        chunk = os.pread(fd, size - offset, offset)
        if not chunk:
            break
        parts.append(chunk)
        offset += len(chunk)
    return b"".join(parts)


def _read_indexed(path):
    """:func:`read` and the append index of the bytes read (None if the file changed while it was read)."""
    name = os.fspath(path)
    try:
        fd = os.open(name, os.O_RDONLY)
    except OSError as exc:
        raise _read_error(name, exc) from None
    try:
        before = os.fstat(fd)
        if stat.S_ISDIR(before.st_mode):
            raise PoseFileError([f"{name}: is a directory, not a pose file"])
        try:
            data = _read_fd(fd, before.st_size)
            after = os.fstat(fd)
        except IsADirectoryError:
            raise PoseFileError([f"{name}: is a directory, not a pose file"]) from None
        except OSError as exc:
            raise PoseFileError([f"{name}: cannot read it ({exc.strerror or exc})"]) from None
    finally:
        os.close(fd)
    pf = _parse_bytes(data, name)
    same = _file_key(before) == _file_key(after) and len(data) == before.st_size
    return pf, (_AppendIndex(data, pf, after) if same and data else None)


_INDEXES = {}   # (st_dev, st_ino) -> _AppendIndex, for append()


class _CacheSlot:
    """Where :func:`append` keeps the index of a file: a small cache keyed by device and inode."""

    def get(self, st):
        return _INDEXES.get((st.st_dev, st.st_ino))

    def put(self, index):
        key = index.key[:2]
        _INDEXES.pop(key, None)
        while len(_INDEXES) >= _INDEX_CACHE_SIZE:
            _INDEXES.pop(next(iter(_INDEXES)))
        _INDEXES[key] = index


class PoseFileAppender:
    """Appends poses to one pose file without reading the whole file for every pose.

    The fast path of :func:`append` for recording many poses (``ur3dq record``
    uses one per run).  The file is read and validated whole once (at the
    first append, or by whoever made the appender from a read); after that
    each append checks, under the file lock, that the file is still in the
    state it last saw (same device and inode, size, modification and change
    time, and the same last 64 bytes: one ``fstat`` and one small read) and
    then only writes.  If anyone else changed the file meanwhile (another
    appender, an editor) it reads and validates the whole file again first,
    exactly as :func:`append` always did.  Durability is :func:`append`'s:
    every line is flushed and fsynced before the call returns, a new file
    appears whole (header and first pose) or not at all, and a failed write
    leaves the file as it was.

    Parameters
    ----------
    path : str or os.PathLike
    robot : str or Robot
        Model; must equal the file's ``robot`` header.
    tcp : array_like, shape (6,), optional
        TCP offset (m, rad); must equal the file's ``tcp`` header.
    kinematics : None or tuple of 6 int, optional
        The calibrated model the poses are in (the arm's KinematicsInfo
        checksums): a new file is then version 2 with a ``# kinematics:``
        header, and an existing file must name the same checksums.  None:
        the nominal model (an existing file must not name a calibration).

    Examples
    --------
    >>> import tempfile, os
    >>> folder = tempfile.mkdtemp()
    >>> log = PoseFileAppender(os.path.join(folder, "log.ur3dq"))
    >>> log.append([1, 0, 0, 0, 0, 0.05, 0, 0]), log.append([1, 0, 0, 0, 0, 0.1, 0, 0], name="b")
    ('p1', 'b')
    >>> log.line_of("b")
    8
    """

    def __init__(self, path, robot="UR3", tcp=None, _index=None, kinematics=None):
        self.path = os.fspath(path)
        self.robot = get_robot(robot)
        self.tcp = _check_tcp(tcp)
        self._index = _index
        self.kinematics = None if kinematics in (None, "nominal") else tuple(int(c) for c in kinematics)

    def get(self, st):
        return self._index

    def put(self, index):
        self._index = index

    def append(self, pose, name=None, joints=None) -> str:
        """Append one pose (see :func:`append`); returns the name written."""
        return _append(self.path, pose, name, joints, self.robot, self.tcp, self)

    def line_of(self, name) -> int:
        """The line of a pose this appender wrote or found in the file (KeyError if there is none).

        Known without reading the file, except after a race it could not
        follow (the file changed between its creation and its first look).
        """
        if self._index is None or name not in self._index.names:
            pf, index = _read_indexed(self.path)
            if index is not None:
                self._index = index
            for pose in pf.poses:
                if pose.name == name:
                    return pose.line
            raise KeyError(name)
        return self._index.names[name]


def append(path, pose, name=None, joints=None, robot="UR3", tcp=None) -> str:
    """Append one pose to a pose file, creating the file (with header) if needed.

    Earlier lines are never rewritten: the line is appended, flushed and
    fsynced before this returns, so a crash loses at most this pose.

    The file is validated whole at the first append; later appends to the
    same file trust what they learnt while the file stays as they left it
    (see :class:`PoseFileAppender`, whose index this keeps for a few files),
    so appending N poses reads the file once, not N times.

    Parameters
    ----------
    path : str or os.PathLike
    pose : DualQuaternion or array_like, shape (8,)
        Unit dual quaternion (flange or TCP pose in the base frame).
    name : str, optional
        Defaults to ``p<k>``, continuing the file's ``p1, p2, ...`` numbering.
    joints : array_like, shape (6,), optional
        Joint angles the robot had (rad), stored as the IK reference.
    robot : str or Robot
        Model; must equal the existing file's ``robot`` header.
    tcp : array_like, shape (6,), optional
        TCP offset (m, rad); must equal the existing file's ``tcp`` header
        (``None`` means zero).

    Returns
    -------
    str
        The name written.

    Raises
    ------
    PoseFileError
        The existing file is not a valid pose file (exit code 2).
    UsageError
        Bad pose, name, joints, or a robot/tcp that differs from the file's (exit 2).
    PoseFileWriteError
        The file cannot be written (read-only, disk full; exit code 1); the
        file keeps exactly what it held before.
    """
    return _append(os.fspath(path), pose, name, joints, get_robot(robot), tcp, _CacheSlot())


def _append(path, pose, name, joints, rob, tcp, slot) -> str:
    """append() with the index kept in ``slot`` (get(fstat) -> index or None, put(index))."""
    c = _coefficients_of(pose)
    q = _check_joints(joints, rob)
    t = _check_tcp(tcp)
    kin = getattr(slot, "kinematics", None)
    if name is not None and not _NAME_RE.match(str(name)):
        raise UsageError(
            f"bad pose name {name!r}: a name starts with a letter or '_' and holds only letters, digits, '_', '.', '-'."
        )
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_APPEND)
            break
        except FileNotFoundError:
            # A new file appears whole (header and first pose) or not at all: a
            # crash between creating it and writing it must not leave an empty
            # file that every later read refuses.
            first = name or "p1"
            data = (_new_file_header(rob, t, kin) + format_pose_line(first, c, q)).encode("utf-8")
            if _create_whole(path, data):
                _remember_new(path, data, slot)
                return first
            # another process created it meanwhile: append to theirs
        except OSError as exc:
            raise _write_error(path, exc) from None
    try:
        _lock(fd)
        st = os.fstat(fd)
        size = st.st_size
        index = None
        if size:
            index = slot.get(st)
            if index is None or not index.describes(fd, st):
                existing = _read_fd(fd, size)
                pf = _parse_bytes(existing, path)
                index = _AppendIndex(existing, pf, st)
                size = len(existing)
                slot.put(index)
            if index.robot != rob.name:
                raise UsageError(f"{path} holds {index.robot} poses; cannot append a {rob.name} pose.")
            if not np.array_equal(index.tcp, t):
                raise UsageError(
                    f"{path} was recorded with tcp {' '.join(map(_num, index.tcp))}, not {' '.join(map(_num, t))}."
                )
            if index.kinematics != kin:
                raise UsageError(f"{path} holds poses in {kinematics_words(index.kinematics)}, not in "
                                 f"{kinematics_words(kin)}; record into a new file.")
            if name is None:
                name = index.next_name()
            elif name in index.names:
                raise UsageError(f"{path} already has a pose named {name!r} (line {index.names[name]}).")
            line = format_pose_line(name, c, q).encode("utf-8")
            data = line if index.ends_with_newline else b"\n" + line
        else:
            name = name or "p1"
            data = (_new_file_header(rob, t, kin) + format_pose_line(name, c, q)).encode("utf-8")
        try:
            written = 0
            while written < len(data):
                written += os.write(fd, data[written:])
            os.fsync(fd)
        except OSError as exc:
            try:
                os.ftruncate(fd, size)
                os.fsync(fd)
            except OSError:
                pass
            raise _write_error(path, exc, "the file is unchanged") from None
        try:
            after = os.fstat(fd)
        except OSError:
            after = None
        if after is not None:          # else the index is left stale: the next append reads the file again
            if index is not None:
                index.add(name, data, after)
                slot.put(index)
            else:
                slot.put(_AppendIndex(data, _parse_bytes(data, path), after))
    finally:
        os.close(fd)
    return name


def _new_file_header(rob, tcp, kinematics):
    """A new file's header: today's (version 1) for nominal poses, version 2 naming a calibration."""
    if kinematics is None:
        return header_lines(rob, tcp)
    return header_lines(rob, tcp, version=2, kinematics=kinematics)


def kinematics_words(kinematics) -> str:
    """'the nominal model' or 'the calibrated model with checksums …', for sentences."""
    if kinematics in (None, "nominal"):
        return "the nominal model"
    return "the calibrated model with checksums " + kinematics_text(kinematics)[len("calibrated "):]


def _remember_new(path, data, slot):
    """Index a file just created whole with ``data`` (if it is still that file when looked at)."""
    try:
        st = os.stat(path)
    except OSError:
        return
    if st.st_size == len(data):
        slot.put(_AppendIndex(data, _parse_bytes(data, path), st))


def write(path, posefile: PoseFile, replace: bool = False) -> None:
    """Write a whole new pose file; refuses to overwrite an existing one unless ``replace``.

    The file has the version of ``posefile`` (``posefile.version``); a v2
    file keeps every pose's attributes (``move`` when not ``"j"``, ``v``,
    ``a``, ``r`` when given) and actions, so reading it back gives the same
    poses.  Every pose is written as its 8 coefficients, also one read from
    a ``p[x,y,z,rx,ry,rz]`` line (the coefficients are lossless; a pose
    vector is not, see :mod:`ur3dq.posevector`).

    The text goes to a temporary file in the same folder, is fsynced and
    then linked to ``path`` (``replace``: renamed over it) in one step
    (:func:`ur3dq.files.write_whole`), so ``path`` never holds half a file.

    Raises
    ------
    UsageError
        ``path`` exists (without ``replace``), a pose is invalid /
        duplicate, or a pose of a version 1 PoseFile has motion attributes
        or actions (they need version 2).
    PoseFileWriteError
        The folder is not writable or the disk is full (exit code 1).
    """
    path = os.fspath(path)
    if os.path.lexists(path) and not replace:
        raise UsageError(f"{path} already exists; write() only creates new pose files.")
    if replace and os.path.isdir(path):
        raise UsageError(f"{path} is a folder, not a pose file.")
    version = _check_version(posefile.version)
    rob = get_robot(posefile.robot)
    t = _check_tcp(posefile.tcp)
    seen = set()
    lines = [header_lines(rob, t, version=version, kinematics=posefile.kinematics)]
    for p in posefile.poses:
        if not _NAME_RE.match(p.name) or p.name in seen:
            raise UsageError(f"bad or duplicate pose name {p.name!r}.")
        seen.add(p.name)
        attributes = _attribute_text(p.move, p.v, p.a, p.r)
        if attributes and version < 2:
            raise UsageError(f"pose {p.name!r} has {attributes}, which needs a version 2 pose file; "
                             "set the PoseFile's version to 2.")
        lines.append(format_pose_line(p.name, p.pose, _check_joints(p.joints, rob), p.move, p.v, p.a, p.r))
        if p.actions and version < 2:
            raise UsageError(f"pose {p.name!r} has actions, which need a version 2 pose file; "
                             "set the PoseFile's version to 2.")
        if p.actions and p.r is not None and p.r > 0.0:
            raise UsageError(f"pose {p.name!r} has r={p.r:g} and actions; a pose with actions is a stop point.")
        lines.extend(format_action_line(action) for action in p.actions)
    data = "".join(lines).encode("utf-8")
    try:
        write_whole(path, data, replace=replace)
    except FileExistsError:
        raise UsageError(f"{path} already exists; write() only creates new pose files.") from None
    except OSError as exc:
        raise _write_error(path, exc, "it was left as it was" if replace else "nothing was written") from None
