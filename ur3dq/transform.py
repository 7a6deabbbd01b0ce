"""Move a whole taught path by one rigid motion: the behaviour behind ``ur3dq transform``.

When a fixture moves, every pose taught relative to it must move with it.
Each pose is a unit dual quaternion σ, so the whole path moves by one
dual-quaternion product per pose::

    from ur3dq import posefile, transform
    pf = posefile.read("poses/pick_and_place.ur3dq")
    moved = transform.transform_posefile(pf, by=transform.parse_motion("0.02 0 0 0 0 0.1"))

Units and frames
----------------
Metres and radians.  A rigid motion ``T`` is written as on the pendant:
``x y z rx ry rz`` (position in m, then a rotation vector in rad), or as
URScript's ``p[x,y,z,rx,ry,rz]`` (:func:`parse_motion`).

* ``by=T``: ``σ' = T ⊗ σ``.  T is a motion *of the base frame*: every pose
  is moved (and turned about the base origin) by T, as the fixture was.
* ``tool=T``: ``σ' = σ ⊗ T``.  T is a motion *in the frame of each pose*:
  the flange frame, or the TCP frame when the file has a TCP offset
  (``frame: base -> tcp``: the stored poses are TCP poses, so ``tool=T``
  moves the TCP target by T in the TCP's own axes; the ``tcp`` header is
  kept: the tool did not change, its targets did).
* Plane features as PolyScope teaches them (:func:`plane_frame`): three
  points A1 (the origin), A2 (a point on +X) and A3 (a point in the plane on
  the +Y side); X points from A1 to A2, ``Z = X × (A3 − A1)`` normalised
  (the right-hand rule: Z, and so the approach side, follows from the order
  of the points), ``Y = Z × X``.  Only the *positions* of the three poses
  count (of the TCP when the file has a TCP offset), as on the pendant.
  Moving from plane A to plane B is ``T = P_B ⊗ P_A⁻¹`` applied ``by``
  (:func:`plane_motion`); it takes A1 onto B1, the direction A1→A2 onto
  B1→B2 and plane A onto plane B.

Recorded joints
---------------
A moved pose keeps its name, its motion attributes (``move``, ``v``,
``a``, ``r``), its actions, its recorded joints and every other field
(``dataclasses.replace``); only the pose changes.  The joints no longer
reach the moved pose, and that is what makes them safe to keep: ``ur3dq
run`` replays recorded joints bit for bit only when their forward
kinematics reproduces the pose within
:data:`ur3dq.runner.IK_CHECK_TOLERANCE` (1e-9 m, 1e-9 rad), and otherwise
solves IK for the pose and takes the solution nearest them (same
shoulder/elbow/wrist configuration where it exists, 2π-shift aware).  So
they stop being replay targets and stay IK references, as recorded: no
joints computed offline in ur3dq's nominal model are written in their
place.  The identity motion (or one far below the tolerance) leaves them
exact, and ``run`` replays them as before.

Examples
--------
>>> import numpy as np
>>> T = parse_motion("p[0.1, 0, 0, 0, 0, 1.5707963267948966]")     # 0.1 m along x, a quarter turn about z
>>> np.round(T.transform_point([0.2, 0, 0]), 12) + 0.0
array([0.1, 0.2, 0. ])
>>> P = plane_frame([0.3, 0, 0], [0.4, 0, 0], [0.25, 0.1, 0])    # origin, +X, +Y side: the base axes
>>> np.round(P.as_matrix(), 12) + 0.0
array([[1. , 0. , 0. , 0.3],
       [0. , 1. , 0. , 0. ],
       [0. , 0. , 1. , 0. ],
       [0. , 0. , 0. , 1. ]])
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from ur3dq.dualquat import DualQuaternion
from ur3dq.errors import EXIT_OK, EXIT_UNREACHABLE, UR3DQError, UsageError

__all__ = [
    "MIN_PLANE_SPAN",
    "RESIDUAL_NOTE",
    "parse_motion",
    "plane_frame",
    "plane_motion",
    "PlanePoint",
    "plane_points",
    "transform_posefile",
    "PoseMove",
    "TransformReport",
    "transform_file",
]

#: The three points of a plane must be at least this far apart [m]: A2 from A1, and A3 from the line A1–A2.
#: Closer points are refused as degenerate (coincident or collinear): their axes would be mostly teaching noise.
MIN_PLANE_SPAN = 1e-3
#: A plane-to-plane move notes each B point that the moved A point misses by more than this [m] (the two
#: triangles were taught with different shapes: the move still takes A1 onto B1 and plane A onto plane B).
RESIDUAL_NOTE = 1e-3

_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_VECTOR_RE = re.compile(r"^\s*p?\s*\[(.*)\]\s*$", re.IGNORECASE)
_NUMBER_RE = re.compile(rf"^{_NUMBER}$")


# --------------------------------------------------------------------------
# rigid motions


def parse_motion(text, option="--by") -> DualQuaternion:
    """A rigid motion written ``x y z rx ry rz`` or ``p[x,y,z,rx,ry,rz]`` as a unit dual quaternion.

    Parameters
    ----------
    text : str
        Six numbers: the position [m] and a rotation vector [rad] (axis ×
        angle, as on the pendant), separated by blanks or commas; or
        URScript's pose ``p[x,y,z,rx,ry,rz]`` (blanks allowed).
    option : str
        The option the text came from, named in error messages.

    Returns
    -------
    DualQuaternion

    Raises
    ------
    UsageError
        Not six finite numbers (one sentence naming the option).

    Examples
    --------
    >>> parse_motion("0.1 0 0 0 0 0").translation.tolist()
    [0.1, 0.0, 0.0]
    >>> parse_motion("p[0,0,0.05,0,0,3.141592653589793]").isclose(parse_motion("0 0 0.05 0 0 -3.141592653589793"))
    True
    >>> parse_motion("0.1 0 0")
    Traceback (most recent call last):
    ...
    ur3dq.errors.UsageError: --by '0.1 0 0' has 3 numbers; a rigid motion is 6: x y z [m] rx ry rz [rad], or p[x,y,z,rx,ry,rz].
    """
    raw = str(text)
    m = _VECTOR_RE.match(raw)
    body = m.group(1) if m else raw
    tokens = [t for t in re.split(r"[\s,]+", body.strip()) if t]
    shape = "x y z [m] rx ry rz [rad], or p[x,y,z,rx,ry,rz]"
    if len(tokens) != 6:
        raise UsageError(f"{option} {raw!r} has {len(tokens)} number{'s' if len(tokens) != 1 else ''}; "
                         f"a rigid motion is 6: {shape}.")
    values = []
    for i, tok in enumerate(tokens, 1):
        value = float(tok) if _NUMBER_RE.match(tok) else math.nan
        if not math.isfinite(value):
            raise UsageError(f"{option} {raw!r}: value {i} ({tok!r}) is not a finite number; "
                             f"a rigid motion is 6 numbers: {shape}.")
        values.append(value)
    return DualQuaternion.from_pose_vector(values)


def _position(point, what):
    p = np.asarray(point, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise UsageError(f"{what} must be 3 finite numbers x y z [m].")
    return p


def _fmt_point(p):
    return "(" + ", ".join(f"{float(v):.6g}" for v in p) + ")"


def plane_frame(a1, a2, a3, option="plane", labels=("A1", "A2", "A3")) -> DualQuaternion:
    """The frame of a plane feature taught by three points, as PolyScope builds it.

    Parameters
    ----------
    a1, a2, a3 : array_like, shape (3,)
        Positions in the base frame [m]: the origin, a point on +X, a point
        in the plane on the +Y side.
    option, labels : str, tuple of 3 str
        How error messages name the plane and its points.

    Returns
    -------
    DualQuaternion
        The plane frame in the base frame: origin at ``a1``, ``X = (a2 − a1)/|a2 − a1|``,
        ``Z = X × (a3 − a1)`` normalised, ``Y = Z × X``.

    Raises
    ------
    UsageError
        ``a2`` within :data:`MIN_PLANE_SPAN` of ``a1``, or ``a3`` within it
        of the line through them (the points do not define a plane).

    Examples
    --------
    >>> P = plane_frame([0, 0, 0], [0, 0.2, 0], [-0.1, 0.1, 0])   # X along base +y, A3 on its left: Z up
    >>> np.round(P.as_matrix()[:3, :3], 12) + 0.0
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    >>> plane_frame([0, 0, 0], [0.1, 0, 0], [0.3, 0.0002, 0], option="--to-plane")
    Traceback (most recent call last):
    ...
    ur3dq.errors.UsageError: --to-plane: A3 (0.3, 0.0002, 0) is 0.0002 m from the line through A1 (0, 0, 0) and A2 (0.1, 0, 0); the three points are (nearly) collinear: teach A3 at least 0.001 m off that line.
    """
    p1, p2, p3 = (_position(p, f"{option} {label}") for p, label in zip((a1, a2, a3), labels))
    l1, l2, l3 = labels
    span = p2 - p1
    length = float(np.linalg.norm(span))
    if length < MIN_PLANE_SPAN:
        raise UsageError(f"{option}: {l1} {_fmt_point(p1)} and {l2} {_fmt_point(p2)} are {length:.3g} m apart; "
                         f"the X axis needs them at least {MIN_PLANE_SPAN:g} m apart.")
    x = span / length
    normal = np.cross(x, p3 - p1)
    off = float(np.linalg.norm(normal))          # the distance of a3 from the line through a1 and a2
    if off < MIN_PLANE_SPAN:
        raise UsageError(f"{option}: {l3} {_fmt_point(p3)} is {off:.3g} m from the line through {l1} "
                         f"{_fmt_point(p1)} and {l2} {_fmt_point(p2)}; the three points are (nearly) collinear: "
                         f"teach {l3} at least {MIN_PLANE_SPAN:g} m off that line.")
    z = normal / off
    y = np.cross(z, x)
    matrix = np.eye(4)
    matrix[:3, 0], matrix[:3, 1], matrix[:3, 2], matrix[:3, 3] = x, y, z, p1
    return DualQuaternion.from_matrix(matrix)


def plane_motion(from_points, to_points) -> DualQuaternion:
    """The base-frame motion ``T = P_B ⊗ P_A⁻¹`` that carries plane A onto plane B.

    Parameters
    ----------
    from_points, to_points : array_like, shape (3, 3)
        A1 A2 A3 and B1 B2 B3 (rows, m), each as :func:`plane_frame` takes them.

    Returns
    -------
    DualQuaternion
        Apply it as ``by``: ``σ' = T ⊗ σ``.

    Examples
    --------
    A fixture shifted 0.05 m along y and turned a quarter turn about its own corner:

    >>> A = [[0.3, 0, 0], [0.4, 0, 0], [0.3, 0.1, 0]]
    >>> B = [[0.3, 0.05, 0], [0.3, 0.15, 0], [0.2, 0.05, 0]]
    >>> T = plane_motion(A, B)
    >>> [np.round(T.transform_point(a), 12).tolist() for a in A] == [[0.3, 0.05, 0.0], [0.3, 0.15, 0.0], [0.2, 0.05, 0.0]]
    True
    """
    a = np.asarray(from_points, dtype=float).reshape(3, 3)
    b = np.asarray(to_points, dtype=float).reshape(3, 3)
    pa = plane_frame(*a, option="--from-plane")
    pb = plane_frame(*b, option="--to-plane", labels=("B1", "B2", "B3"))
    return pb * pa.inverse()


def _apply(by, tool, c):
    """``by ⊗ c ⊗ tool`` of coefficient rows ``c`` (N, 8); ``by``/``tool`` may be None."""
    from ur3dq.dualquat import dq_multiply

    if by is not None:
        c = dq_multiply(np.asarray(by.coefficients)[None, :], c)
    if tool is not None:
        c = dq_multiply(c, np.asarray(tool.coefficients)[None, :])
    return c


# --------------------------------------------------------------------------
# plane points named in pose files


@dataclass(frozen=True)
class PlanePoint:
    """One point of a plane, taken from a pose.

    Attributes
    ----------
    spec : str
        As given: ``NAME`` (a pose of the input file) or ``FILE:NAME``.
    path : str
        The pose file it was found in.
    name : str
        The pose's name.
    line : int
        The pose's line in that file.
    position : tuple of 3 float
        The pose's position in the base frame [m] (its TCP's when the file has a TCP offset).
    """

    spec: str
    path: str
    name: str
    line: int
    position: tuple

    def to_dict(self):
        return {"spec": self.spec, "file": self.path, "name": self.name, "line": self.line,
                "position_m": [float(v) for v in self.position]}


def plane_points(specs, posefile, option="--from-plane", files=None) -> list:
    """Look up the three points of a plane: pose names in ``posefile`` or ``FILE:NAME`` in other files.

    Parameters
    ----------
    specs : sequence of 3 str
        ``NAME`` is a pose of ``posefile``; ``FILE:NAME`` (split at the last
        ``:``) a pose recorded in another pose file, typically the new plane
        recorded into a new file.
    posefile : ur3dq.posefile.PoseFile
        The file being transformed.
    option : str
        Named in error messages.
    files : dict, optional
        ``{path: PoseFile}`` of files already read (filled in as files are read).

    Returns
    -------
    list of PlanePoint

    Raises
    ------
    UsageError
        Not three specs, no such pose, or a file for another robot model.
    PoseFileError
        The other file is not a valid pose file.
    """
    from ur3dq import posefile as posefiles

    specs = list(specs)
    if len(specs) != 3:
        raise UsageError(f"{option} takes 3 poses (origin, +X, +Y side), not {len(specs)}.")
    files = {} if files is None else files
    points = []
    for spec in specs:
        spec = str(spec)
        path, sep, name = spec.rpartition(":")
        if not sep:
            source = posefile
        else:
            if not path or not name:
                raise UsageError(f"{option} {spec!r}: write a pose of the input file as NAME, "
                                 f"or one in another file as FILE:NAME.")
            source = files.get(path)
            if source is None:
                source = files[path] = posefiles.read(path)
            if source.robot.name != posefile.robot.name:
                raise UsageError(f"{option} {spec!r}: {path} holds {source.robot.name} poses, but "
                                 f"{posefile.path} holds {posefile.robot.name} poses; a plane must be taught "
                                 f"in the same robot's base frame.")
        pose = source[name]            # UsageError naming the file and its poses when there is none
        points.append(PlanePoint(spec, str(source.path), pose.name, pose.line,
                                 tuple(float(v) for v in pose.pose.translation)))
    return points


# --------------------------------------------------------------------------
# a whole pose file


def _tcp_of(pf):
    return np.zeros(6) if pf.tcp is None else np.asarray(pf.tcp, dtype=float)


def _joint_status(poses, robot, tcp):
    """What ``run`` will do with each moved pose's recorded joints (they are never changed).

    ``"replayed"``: they still reproduce the moved pose within
    :data:`ur3dq.runner.IK_CHECK_TOLERANCE` (the identity, or a motion far
    below it), so ``run`` replays them bit for bit; ``"reference"``: they
    do not, so ``run`` solves IK for the moved pose and takes the solution
    nearest them; ``"none"``: no joints were recorded.
    """
    from ur3dq import runner

    return ["none" if p.joints is None else
            "replayed" if runner.replays_exactly(p.joints, p.pose, robot, None if not np.any(tcp) else tcp)
            else "reference" for p in poses]


def _transform(pf, by=None, tool=None):
    """transform_posefile plus the joints' status per pose."""
    for value, option in ((by, "by"), (tool, "tool")):
        if value is not None and not isinstance(value, DualQuaternion):
            raise UsageError(f"{option} must be a DualQuaternion (see parse_motion), not {type(value).__name__}.")
    poses = list(pf.poses)
    if not poses:
        return dataclasses.replace(pf, poses=[]), []
    c = np.array([np.asarray(p.pose.coefficients, dtype=float) for p in poses]).reshape(-1, 8)
    moved = _apply(by, tool, c)
    new = [dataclasses.replace(p, pose=DualQuaternion._from_array(row)) for p, row in zip(poses, moved)]
    status = _joint_status(new, pf.robot, _tcp_of(pf))
    version = pf.version
    if any(p.actions or p.move != "j" or p.v is not None or p.a is not None or p.r is not None
           for p in new):
        version = max(version, 2)
    return dataclasses.replace(pf, poses=new, version=version), status


def transform_posefile(posefile, by=None, tool=None):
    """Every pose of a pose file moved: ``σ' = by ⊗ σ ⊗ tool``.

    Parameters
    ----------
    posefile : ur3dq.posefile.PoseFile
    by : DualQuaternion, optional
        A motion in the base frame (applied on the left).
    tool : DualQuaternion, optional
        A motion in each pose's own frame (flange, or TCP with a TCP offset;
        applied on the right).

    Returns
    -------
    ur3dq.posefile.PoseFile
        A new PoseFile (the input is not changed): the same header, every
        pose with its name, line, attributes and actions (every field but
        ``pose`` and ``joints`` carried by ``dataclasses.replace``); the
        joints as the module docstring says ("Recorded joints").  Version 2
        when the input is version 2 or a pose has attributes or actions.

    Examples
    --------
    >>> from ur3dq import posefile
    >>> from ur3dq.kinematics import forward_kinematics
    >>> q = [0.5, -1.2, 1.1, -0.7, 0.9, 0.3]
    >>> pf = posefile.parse("# ur3dq poses v2\\n# robot: UR3\\n"
    ...                     + posefile.format_pose_line("a", forward_kinematics(q), q, move="l", v=0.1))
    >>> moved = transform_posefile(pf, by=parse_motion("0 0 0.01 0 0 0"))
    >>> p = moved.poses[0]
    >>> p.name, p.move, p.v, round(float(p.pose.translation[2] - pf.poses[0].pose.translation[2]), 12)
    ('a', 'l', 0.1, 0.01)
    >>> from ur3dq.plan_model import pose_error
    >>> p.joints is pf.poses[0].joints                  # the recorded joints, kept ...
    True
    >>> round(float(pose_error(forward_kinematics(p.joints), p.pose)[0]), 12)   # ... 1 cm off: an IK reference now
    0.01
    """
    return _transform(posefile, by, tool)[0]


# --------------------------------------------------------------------------
# the command's whole job: read, move, write, check


@dataclass
class PoseMove:
    """What happened to one pose.

    Attributes
    ----------
    name, line : str, int
        The pose and its line in the written file.
    moved : float
        How far its position moved [m].
    turned : float
        How far its orientation turned [rad].
    joints : str
        ``"replayed"``, ``"reference"`` or ``"none"`` (module docstring, "Recorded joints").
    reachable : bool
        ``ur3dq check`` finds it within reach.
    reason : str or None
        Why not.
    path_problem : str or None
        Why the straight or screw path into it can no longer be followed.
    """

    name: str
    line: int
    moved: float
    turned: float
    joints: str
    reachable: bool
    reason: str | None = None
    path_problem: str | None = None

    def to_dict(self):
        return {"name": self.name, "line": self.line, "moved_m": self.moved, "turned_rad": self.turned,
                "joints": self.joints, "reachable": self.reachable, "reason": self.reason,
                "path_problem": self.path_problem}


@dataclass
class TransformReport:
    """The result of :func:`transform_file`.

    Attributes
    ----------
    source, output : str
        The file read and the file written.
    kind : str
        ``"by"``, ``"tool"`` or ``"plane"`` (a plane move is applied as ``by``).
    motion : DualQuaternion
        The motion T.
    version : int
        The version of the written file.
    poses : list of PoseMove
        In file order.
    plane_from, plane_to : list of PlanePoint or None
        The plane points of a plane move.
    residuals : list of float or None
        Distances [m] from each moved A point to its B point (0 for A1).
    check : ur3dq.check.CheckReport
        ``ur3dq check`` of the written file.
    notes : list of str
        Sentences for the user (misfit planes, moves the run would refuse).
    """

    source: str
    output: str
    kind: str
    motion: DualQuaternion
    version: int
    poses: list = field(default_factory=list)
    plane_from: list | None = None
    plane_to: list | None = None
    residuals: list | None = None
    check: object = None
    notes: list = field(default_factory=list)

    @property
    def unreachable(self) -> list:
        """The poses out of reach, or whose path in can no longer be followed."""
        return [p for p in self.poses if not p.reachable or p.path_problem]

    @property
    def exit_code(self) -> int:
        """0: every pose reachable (and every checked path followable); 3 otherwise (the file is written either way)."""
        return EXIT_UNREACHABLE if self.unreachable else EXIT_OK

    def to_dict(self):
        """JSON form (docs/json.md, ``transform``)."""
        return {
            "input": self.source,
            "output": self.output,
            "kind": self.kind,
            "motion_m_rad": [float(v) for v in self.motion.to_pose_vector()],
            "motion_dual_quaternion": [float(v) for v in self.motion.coefficients],
            "version": self.version,
            "plane": None if self.plane_from is None else {
                "from": [p.to_dict() for p in self.plane_from],
                "to": [p.to_dict() for p in self.plane_to],
                "residuals_m": [float(v) for v in self.residuals]},
            "pose_count": len(self.poses),
            "reachable_count": sum(1 for p in self.poses if p.reachable),
            "all_reachable": not self.unreachable,
            "exit_code": self.exit_code,
            "notes": list(self.notes),
            "poses": [p.to_dict() for p in self.poses],
        }


def _same_file(a, b) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def _write(path, pf, force):
    """posefile.write, or (``force``) a complete new file put in the place of ``path`` in one rename."""
    from ur3dq import posefile as posefiles

    if force and os.path.isdir(path):
        raise UsageError(f"{path} is a folder; give -o the name of the pose file to write.")
    posefiles.write(path, pf, replace=force)


def transform_file(source, output, *, by=None, tool=None, from_plane=None, to_plane=None, force=False,
                   robot=None) -> TransformReport:
    """Read a pose file, move every pose, write the result and check it offline.

    Parameters
    ----------
    source, output : str or os.PathLike
        The file to read and the new file to write.
    by, tool : str or DualQuaternion, optional
        The motion (text as :func:`parse_motion` reads it), in the base
        frame or in each pose's frame.
    from_plane, to_plane : sequence of 3 str, optional
        Plane points as :func:`plane_points` reads them; the move is
        ``by = P_B ⊗ P_A⁻¹``.
    force : bool
        Replace ``output`` if it exists.  The input file and the files the
        plane points come from are never replaced.
    robot : str, optional
        Must match the file's model when given.

    Exactly one of ``by``, ``tool`` or the pair ``from_plane``/``to_plane``.

    Returns
    -------
    TransformReport
        ``exit_code`` 0 when every moved pose is reachable, 3 when some is
        not (the file is written either way).

    Raises
    ------
    UsageError
        Bad motion, degenerate plane, unknown pose, an output that exists
        (without ``force``) or is an input; nothing is written.
    PoseFileError
        An input is not a valid pose file; nothing is written.
    """
    from ur3dq import posefile as posefiles
    from ur3dq.check import check_poses
    from ur3dq.plan_model import pose_error
    from ur3dq.robots import get_robot

    chosen = [name for name, value in (("--by", by), ("--tool", tool), ("--from-plane", from_plane),
                                       ("--to-plane", to_plane)) if value is not None]
    planes = from_plane is not None or to_plane is not None
    if planes and (from_plane is None or to_plane is None):
        raise UsageError("A plane move needs both --from-plane A1 A2 A3 and --to-plane B1 B2 B3.")
    if len(chosen) - planes != 1:
        raise UsageError("Give exactly one motion: --by \"x y z rx ry rz\", --tool \"x y z rx ry rz\", "
                         "or --from-plane A1 A2 A3 --to-plane B1 B2 B3.")
    source, output = os.fspath(source), os.fspath(output)
    pf = posefiles.read(source)
    if robot is not None and get_robot(robot).name != pf.robot.name:
        raise UsageError(f"{source} holds {pf.robot.name} poses, not {get_robot(robot).name} poses.")
    if not pf.poses:
        raise UsageError(f"{source} holds no poses; there is nothing to transform.")
    files = {}
    plane_from = plane_to = residuals = None
    notes = []
    if planes:
        plane_from = plane_points(from_plane, pf, "--from-plane", files)
        plane_to = plane_points(to_plane, pf, "--to-plane", files)
        a = [p.position for p in plane_from]
        b = [p.position for p in plane_to]
        motion = plane_motion(a, b)
        residuals = [float(np.linalg.norm(motion.transform_point(pa) - np.asarray(pb))) for pa, pb in zip(a, b)]
        for k in (1, 2):
            if residuals[k] > RESIDUAL_NOTE:
                notes.append(f"A{k + 1} '{plane_from[k].spec}' lands {residuals[k] * 1000:.1f} mm from B{k + 1} "
                             f"'{plane_to[k].spec}': the two planes were taught with different point spacings "
                             f"(the move still takes A1 onto B1, the A1→A2 direction onto B1→B2 and plane A onto "
                             f"plane B).")
        for path, other in files.items():
            if not np.array_equal(_tcp_of(other), _tcp_of(pf)):
                notes.append(f"{path} has another TCP offset than {source} "
                             f"({' '.join(f'{v:g}' for v in _tcp_of(other))} vs "
                             f"{' '.join(f'{v:g}' for v in _tcp_of(pf))}): its plane points are where that "
                             f"file's TCP was.")
        kind, left, right = "plane", motion, None
    elif by is not None:
        motion = by if isinstance(by, DualQuaternion) else parse_motion(by, "--by")
        kind, left, right = "by", motion, None
    else:
        motion = tool if isinstance(tool, DualQuaternion) else parse_motion(tool, "--tool")
        kind, left, right = "tool", None, motion
    inputs = [source, *files]
    for path in inputs:
        if _same_file(output, path):
            raise UsageError(f"-o {output} is {'the input file' if path == source else 'where a plane point comes from'}"
                             f" ({path}); write the moved path to a new file (the original is the only exact "
                             f"copy of what was taught).")
    if os.path.lexists(output) and not force:
        raise UsageError(f"{output} already exists; choose another -o, or add --force to replace it.")
    moved, status = _transform(pf, left, right)
    written = dataclasses.replace(moved, path=output)
    _write(output, written, force)
    try:
        report_check = check_poses(output)
    except UR3DQError as exc:        # e.g. a v= above the model's limit, which the input had too
        exc.args = (f"Wrote {output}, but it cannot be checked: {exc}",)
        raise
    by_name = {c.name: c for c in report_check.poses}
    moved_m, turned_rad = pose_error(pf.coefficients(), moved.coefficients())
    rows = []
    for new, joints, dp, dr in zip(moved.poses, status, moved_m.tolist(), turned_rad.tolist()):
        c = by_name[new.name]
        problem = c.segment.problem if c.path_refused else None
        rows.append(PoseMove(new.name, c.line, dp, dr, joints, c.reachable, c.reason, problem))
    too_large = report_check.too_large
    if too_large:
        names = ", ".join(f"'{p.name}'" for p in too_large[:5]) + (" …" if len(too_large) > 5 else "")
        notes.append(f"{len(too_large)} move{'s' if len(too_large) > 1 else ''} into {names} turn a joint by more "
                     f"than {math.degrees(report_check.max_joint_move):.0f}°: run would refuse "
                     f"{'them' if len(too_large) > 1 else 'it'} (see ur3dq check {output}).")
    return TransformReport(source=source, output=output, kind=kind, motion=motion, version=written.version,
                           poses=rows, plane_from=plane_from, plane_to=plane_to, residuals=residuals,
                           check=report_check, notes=notes)
