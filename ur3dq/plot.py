"""Pictures of poses and arm configurations: PNG, SVG or PDF files drawn with matplotlib.

This is the optional ``plot`` extra (``pip install 'ur3dq[plot]'``);
matplotlib is imported only when a picture is drawn, headless (the Agg
canvas, no pyplot, no display needed), and a missing matplotlib is a
:class:`ur3dq.errors.UsageError` that says how to install it.

What is drawn (base frame, metres; the view is matplotlib's 3D camera with
``elev``/``azim`` in degrees, z up):

* the arm as straight segments between the joint origins of
  :func:`ur3dq.kinematics.joint_positions` (base, shoulder, elbow, wrist 1,
  wrist 2, wrist 3, flange) and on to the tool point (TCP) when a TCP offset
  is given, with a dot on every joint;
* the base frame's axes (x red, y green, z blue, 0.1 m) and a small tool
  frame (same colours, 0.05 m) at the TCP;
* the floor: the plane z = 0 of the base frame, shaded grey;
* a filled red X on any elbow below that plane (the arm would reach through the
  surface the robot stands on), and "elbow below base" in the legend or the
  panel's title;
* x, y and z tick labels in metres on every panel;
* :func:`draw_poses`: every pose of a file in one view, in file order from
  dark to light, with the planned path of the tool point into each pose
  (:class:`PathDrawing`, below), the pose names at the tool points (poses
  at the same place share one label, "ready, done"; labels are moved apart
  so that none covers another) and a legend from arm colour to pose name
  and from line style to kind of move;
* :func:`draw_solutions`: one panel per IK solution of one pose, each
  titled with its label (configuration and joint angles);
* :func:`draw_configuration`: one joint vector, titled with the model and
  the TCP position.

The path into a pose is drawn as it would be moved (:func:`planned_paths`):

* a straight (``move=l``) or screw (``move=s``) move from the samples its
  check followed (:attr:`ur3dq.segments.SegmentCheck.poses`): orange solid
  for a line, magenta dash-dotted for a screw (a helix where it turns);
* a joint move (``move=j``, every move of a version 1 file) as the TCP path
  of the joint-space interpolation from the previous pose's joints to this
  pose's (:data:`JOINT_MOVE_SAMPLES` samples through forward kinematics),
  grey dotted: a curve, not the chord;
* a refused Cartesian path red and dashed, with a red ✕ where the check
  stopped (the first sample it could not follow, or the sample of the
  highest joint speed or acceleration relative to its limit);
* a black-edged yellow diamond where a checked path comes within the
  check's "near" range of a singularity (:data:`NEAR_SINGULARITY`: wrist
  < 5°, shoulder and elbow < 20 mm), with the distance written beside it.

The format is the output file's extension (:data:`FORMATS`); any other
extension is a :class:`~ur3dq.errors.UsageError`, checked before drawing
(:func:`output_format`).  The layout is matplotlib's constrained layout, so
titles, axis labels and the legend stay inside the picture at any size
from a few hundred pixels up, and the file is exactly the size asked for.

Every function returns a :class:`Picture` that records, for each arm drawn,
its 3D points and where they landed in the image (:attr:`ArmDrawing.screen`,
pixels, x to the right and y *down* from the image's top-left corner, as in
the PNG), the same for each path and label of :func:`draw_poses`
(:attr:`PathDrawing.screen`, :attr:`LabelDrawing.box`), and keeps the
matplotlib figure, so tests and scripts can check what a picture shows.
Pose labels are placed after the layout, in image pixels: each takes the
nearest free place around its tool point (:func:`_place_labels`), so no
label covers another or the legend.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from ur3dq.errors import UsageError
from ur3dq.segments import NEAR_SINGULARITY

__all__ = [
    "DEFAULT_SIZE", "DPI", "MAX_PIXELS", "ArmDrawing", "Picture", "require_matplotlib", "parse_size",
    "FORMATS", "output_format", "configuration_title", "draw_poses", "draw_solutions", "draw_configuration",
    "JOINT_MOVE_SAMPLES", "NEAR_SINGULARITY", "PATH_STYLES", "PathDrawing", "LabelDrawing", "joint_move_path",
    "segment_path", "planned_paths", "merged_labels",
]

#: Default picture size (width, height) in pixels.
DEFAULT_SIZE = (900, 700)
#: Resolution the figure is laid out at (pixels per inch).
DPI = 100
#: Largest width or height accepted, pixels.
MAX_PIXELS = 8000
#: Smallest width or height accepted, pixels.
MIN_PIXELS = 64
#: Default camera: elevation and azimuth in degrees (matplotlib's convention).
ELEV, AZIM = 20.0, -60.0

BASE_AXIS_LENGTH = 0.1
TOOL_AXIS_LENGTH = 0.05
_AXIS_COLOURS = ("tab:red", "tab:green", "tab:blue")

INSTALL_HINT = "pip install 'ur3dq[plot]'"

#: Picture formats by file extension (lower case) -> matplotlib format name.
FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}
#: The matplotlib ``gid`` of the elbow-below-base mark and of the floor plane.
ELBOW_MARK_GID, FLOOR_GID = "elbow-below-base", "floor"
ELBOW_WARNING = "elbow below base"
_FLOOR_COLOUR = (0.5, 0.5, 0.5, 0.18)

#: Samples of the joint-space interpolation drawn for a joint move (start and target included).
JOINT_MOVE_SAMPLES = 50
#: ``NEAR_SINGULARITY`` (from ``ur3dq.segments``): the check's "near" range of each singularity (mm,
#: mm, degrees); a checked path that comes closer is marked at its closest approach.
_SINGULARITY_UNITS = {"shoulder": " mm", "elbow": " mm", "wrist": "°"}
#: Colour, line style and legend text of each kind of move, and of a refused Cartesian path.
PATH_STYLES = {"j": ("0.35", ":", "joint move"), "l": ("tab:orange", "-", "line"),
               "s": ("magenta", "-.", "screw"), "refused": ("red", "--", "refused path")}
#: The legend texts (and matplotlib ``gid``) of the mark where a refused path's check stopped and of a
#: close approach to a singularity.
PROBLEM_MARK, NEAR_MARK = "refused here", "near singularity"
#: Tool points closer than this [m] share one label.
SAME_PLACE = 1e-3
#: With more poses than this the legend names only the first and the last (the colours run between them).
LEGEND_POSES = 16
#: With more labelled places than this only the first and the last pose are labelled (more would be unreadable).
MAX_LABELS = 30


def output_format(path):
    """The picture format of ``path`` from its extension, or a UsageError naming the ones there are.

    >>> output_format("a/b.PNG"), output_format("x.svg"), output_format("x.pdf")
    ('png', 'svg', 'pdf')
    >>> output_format("s.jpg")
    Traceback (most recent call last):
    ...
    ur3dq.errors.UsageError: Cannot write s.jpg: the picture format comes from the file name, and '.jpg' is not one of .png, .svg, .pdf.
    """
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext not in FORMATS:
        shown = repr(ext) if ext else "no extension"
        raise UsageError(f"Cannot write {os.fspath(path)}: the picture format comes from the file name, and "
                         f"{shown} is not one of {', '.join(FORMATS)}.")
    return FORMATS[ext]


def require_matplotlib():
    """Import matplotlib's Agg canvas and 3D axes, or raise a UsageError that says how to install them.

    Returns
    -------
    (Figure, FigureCanvasAgg, proj3d)
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from mpl_toolkits.mplot3d import proj3d  # noqa: F401 (registers the 3d projection)
    except ImportError as exc:
        raise UsageError(f"Drawing pictures needs matplotlib, which is not installed ({exc}); "
                         f"install it with: {INSTALL_HINT}") from None
    return Figure, FigureCanvasAgg, proj3d


def parse_size(size=None, width=None, height=None):
    """The picture size in pixels from ``--size WxH`` or ``--width``/``--height``.

    A missing width or height keeps the default aspect ratio.

    >>> parse_size("640x480"), parse_size(width=400), parse_size(), parse_size(width=300, height=200)
    ((640, 480), (400, 311), (900, 700), (300, 200))
    >>> parse_size("big")
    Traceback (most recent call last):
    ...
    ur3dq.errors.UsageError: --size 'big': expected WIDTHxHEIGHT in pixels, e.g. 800x600.
    """
    if size is not None:
        if width is not None or height is not None:
            raise UsageError("Give either --size or --width/--height, not both.")
        parts = str(size).lower().replace("×", "x").split("x")
        try:
            width, height = (int(p) for p in parts)
        except ValueError:
            raise UsageError(f"--size {size!r}: expected WIDTHxHEIGHT in pixels, e.g. 800x600.") from None
    w0, h0 = DEFAULT_SIZE
    if width is None and height is None:
        width, height = w0, h0
    elif height is None:
        height = round(width * h0 / w0)
    elif width is None:
        width = round(height * w0 / h0)
    for label, value in (("width", width), ("height", height)):
        if not isinstance(value, int) or not MIN_PIXELS <= value <= MAX_PIXELS:
            raise UsageError(f"The picture {label} must be a whole number of pixels from {MIN_PIXELS} to "
                             f"{MAX_PIXELS}, not {value!r}.")
    return int(width), int(height)


@dataclass
class ArmDrawing:
    """One arm as drawn.

    Attributes
    ----------
    label : str
    joints : ndarray, shape (6,)
        Joint angles [rad].
    points : ndarray, shape (8, 3)
        Base, shoulder, elbow, wrist 1, wrist 2, wrist 3, flange origins
        (:func:`ur3dq.kinematics.joint_positions`) and the tool point (TCP;
        the flange when there is no offset), base frame [m].
    screen : ndarray, shape (8, 2)
        The same points in the image [px]: x right, y down from the top-left.
    """

    label: str
    joints: np.ndarray
    points: np.ndarray
    screen: np.ndarray | None = None

    BASE, SHOULDER, ELBOW, WRIST1, WRIST2, WRIST3, FLANGE, TOOL = range(8)

    @property
    def elbow_below_base(self):
        """True when the elbow is below the base plane (z < 0); such an arm carries the warning mark."""
        return bool(self.points[self.ELBOW, 2] < 0.0)


@dataclass
class Picture:
    """A written picture and what is in it.

    ``panels`` is a list (one per 3D view) of lists of :class:`ArmDrawing`;
    ``axes`` the matching matplotlib 3D axes and ``figure`` the figure
    (for inspection; the file is already written); ``format`` is ``png``,
    ``svg`` or ``pdf``.  :func:`draw_poses` also records the ``paths``
    drawn (:class:`PathDrawing`) and the ``labels`` written
    (:class:`LabelDrawing`), with their places in the image.
    """

    path: str
    width: int
    height: int
    panels: list = field(default_factory=list)
    titles: list = field(default_factory=list)
    format: str = "png"
    figure: object = None
    axes: list = field(default_factory=list)
    paths: list = field(default_factory=list)
    labels: list = field(default_factory=list)

    @property
    def arms(self):
        """Every arm drawn, panel by panel."""
        return [arm for panel in self.panels for arm in panel]


@dataclass
class PathDrawing:
    """The planned path of the tool point into one pose, as drawn by :func:`draw_poses`.

    Attributes
    ----------
    kind : str
        ``"j"`` (joint move), ``"l"`` (line) or ``"s"`` (screw).
    names : tuple of 2 str
        The poses it runs between (from, to).
    points : ndarray, shape (N, 3)
        TCP positions along the path, base frame [m].
    refused : bool
        A Cartesian path its check refused (drawn red, dashed).
    problem : str or None
        The check's sentence saying why.
    problem_point : ndarray, shape (3,), or None
        Where the check stopped: the first sample it could not follow, or
        the sample of the highest joint speed or acceleration relative to
        its limit [m].
    near : list of (str, float, ndarray (3,))
        ``(singularity, distance, point)``: each close approach within
        :data:`NEAR_SINGULARITY` (mm for shoulder and elbow, degrees for
        the wrist) and where it is [m].
    screen : ndarray, shape (N, 2), or None
        ``points`` in the image [px], x right, y down (after drawing).
    """

    kind: str
    names: tuple
    points: np.ndarray
    refused: bool = False
    problem: str | None = None
    problem_point: np.ndarray | None = None
    near: list = field(default_factory=list)
    screen: np.ndarray | None = None


@dataclass
class LabelDrawing:
    """One label as written: ``text``, the ``names`` of the poses it labels (names joined by ", " are
    the text; empty for a ``kind`` ``"near"`` label, the distance written at a close approach to a
    singularity), the labelled ``point`` [m] (3,), its ``anchor`` in the image [px] (2,) and the text's
    ``box`` (x0, y0, x1, y1) [px], x right, y down (both set after drawing)."""

    text: str
    names: list
    point: np.ndarray
    kind: str = "pose"
    anchor: np.ndarray | None = None
    box: tuple | None = None


def joint_move_path(q_start, q_end, robot="UR3", tcp=None, samples=JOINT_MOVE_SAMPLES):
    """TCP positions along the joint-space interpolation from ``q_start`` to ``q_end`` (a ``movej``).

    Every joint moves linearly (the controller's ``movej`` scales all joints
    to one trapezoid, so the path does not depend on the timing).

    Parameters
    ----------
    q_start, q_end : array_like, shape (6,)
        Joints [rad].
    robot : str or Robot
    tcp : array_like, shape (6,), optional
        TCP offset ``x y z rx ry rz`` [m, rad].
    samples : int
        Number of points, start and end included (≥ 2).

    Returns
    -------
    ndarray, shape (samples, 3)
        TCP positions in the base frame [m].

    Examples
    --------
    Turning only the base by 90° from the home position swings the tool
    point on a circle about the z axis (0.194 m off it), not along the chord:

    >>> home = [0, -math.pi / 2, 0, -math.pi / 2, 0, 0]
    >>> p = joint_move_path(home, [math.pi / 2] + home[1:], samples=3)
    >>> (p.round(4) + 0.0).tolist()
    [[0.0, -0.1943, 0.6942], [0.1374, -0.1374, 0.6942], [0.1943, 0.0, 0.6942]]
    >>> round(float(np.hypot(*p[1, :2])), 4)     # the middle sample is on the circle too
    0.1943
    """
    from ur3dq.dualquat import dq_translation
    from ur3dq.kinematics import fk_batch

    a = np.asarray(q_start, dtype=float).reshape(6)
    b = np.asarray(q_end, dtype=float).reshape(6)
    f = np.linspace(0.0, 1.0, max(int(samples), 2))[:, None]
    offset = None if tcp is None or not np.any(tcp) else tcp
    return dq_translation(fk_batch(a + f * (b - a), robot, tcp=offset))


def _problem_index(segment, robot):
    """The sample where a refused segment's check found its problem (``SegmentCheck.at``)."""
    return 0 if segment.at is None else int(segment.at)


def segment_path(segment, robot="UR3"):
    """The :class:`PathDrawing` of a checked Cartesian segment (:class:`ur3dq.segments.SegmentCheck`).

    The points are the positions of the segment's samples (``poses``), the
    whole planned path also where it is refused; the problem point and the
    close approaches come from the check (see :class:`PathDrawing`).
    """
    from ur3dq.dualquat import dq_translation
    from ur3dq.robots import get_robot

    rob = get_robot(robot)
    points = dq_translation(np.asarray(segment.poses, dtype=float))
    near = []
    for name, (distance, at) in segment.closest.items():
        if math.isfinite(distance) and distance < NEAR_SINGULARITY.get(name, -math.inf):
            i = int(np.argmin(np.abs(segment.s - at)))
            near.append((name, float(distance), points[i].copy()))
    drawing = PathDrawing(segment.kind, tuple(segment.names), points, near=near)
    if not segment.ok:
        drawing.refused, drawing.problem = True, segment.problem
        drawing.problem_point = points[_problem_index(segment, rob)].copy()
    return drawing


def planned_paths(checks, robot="UR3", tcp=None, samples=JOINT_MOVE_SAMPLES):
    """The path into each pose as it would be moved, from :func:`ur3dq.check.check_poses`' verdicts.

    Parameters
    ----------
    checks : sequence of ur3dq.check.PoseCheck
        The reachable poses in path order (``joints``, ``move`` and
        ``segment`` set).
    robot, tcp
        The report's model and TCP offset.
    samples : int
        Samples of a joint move (:func:`joint_move_path`).

    Returns
    -------
    list of PathDrawing or None
        One per pose: None for the first pose (nothing before it) and for a
        Cartesian move without a checked segment (offline, the first move
        starts wherever the arm is).
    """
    out = []
    for k, c in enumerate(checks):
        if k == 0:
            out.append(None)
        elif c.move == "j":
            prev = checks[k - 1]
            points = joint_move_path(prev.joints, c.joints, robot, tcp, samples)
            out.append(PathDrawing("j", (prev.name, c.name), points))
        elif c.segment is not None:
            out.append(segment_path(c.segment, robot))
        else:
            out.append(None)
    return out


def _label_text(names, most=4):
    """'a, b, c' for a few names, 'a, b, c, … (9 poses)' for many."""
    if len(names) <= most:
        return ", ".join(names)
    return ", ".join(names[:most - 1]) + f", … ({len(names)} poses)"


def merged_labels(names, points, distance=SAME_PLACE):
    """Group poses whose tool points are within ``distance`` [m]: one label per place, in first-seen order.

    A pose joins the first label whose point (its first pose's tool point)
    is within ``distance``; unnamed poses are not labelled.  More than four
    names at one place are written as the first three and the count.

    >>> labels = merged_labels(["ready", "pick", "done"], [[0, 0, 0.3], [0.1, 0, 0], [0, 0, 0.3]])
    >>> [(lab.text, lab.names) for lab in labels]
    [('ready, done', ['ready', 'done']), ('pick', ['pick'])]
    >>> merged_labels(list("abcdef"), [[0, 0, 0]] * 6)[0].text
    'a, b, c, … (6 poses)'
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    labels = []
    cells = {}                      # grid cell of side `distance` -> labels whose point is in it
    for name, p in zip(names, pts):
        if not name:
            continue
        cell = tuple(np.floor(p / distance).astype(int)) if distance > 0 else tuple(p)
        found = None
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    for order, lab in cells.get((cell[0] + dx, cell[1] + dy, cell[2] + dz), ()):
                        if (found is None or order < found[0]) and np.linalg.norm(lab.point - p) <= distance:
                            found = (order, lab)
        if found is not None:
            found[1].names.append(name)
            found[1].text = _label_text(found[1].names)
        else:
            lab = LabelDrawing(name, [name], p.copy())
            cells.setdefault(cell, []).append((len(labels), lab))
            labels.append(lab)
    return labels


def _arm_points(q, robot, tcp):
    from ur3dq.kinematics import forward_kinematics, joint_positions

    pts = joint_positions(q, robot)
    tool = pts[-1] if tcp is None or not np.any(tcp) else np.asarray(
        forward_kinematics(q, robot=robot, tcp=tcp).translation, dtype=float)
    return np.vstack([pts, tool])


def _tool_axes(q, robot, tcp):
    """Unit axes of the tool frame (columns x, y, z) in the base frame."""
    from ur3dq.kinematics import forward_kinematics

    pose = forward_kinematics(q, robot=robot, tcp=None if tcp is None or not np.any(tcp) else tcp)
    return np.asarray(pose.as_matrix(), dtype=float)[:3, :3]


def _limits(points):
    """Cube bounds (x, y, z ranges) around ``points`` (N, 3) and the base origin."""
    pts = np.vstack([points, np.zeros((1, 3))])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2
    half = max(float(np.max(hi - lo)) / 2 * 1.15, 0.15)
    return [(c - half, c + half) for c in centre]


def _draw_arm(ax, arm, colour, robot, tcp, linewidth=3.0):
    p = arm.points
    chain = p[:7] if np.allclose(p[7], p[6]) else p
    ax.plot(chain[:, 0], chain[:, 1], chain[:, 2], "-", color=colour, linewidth=linewidth, solid_capstyle="round")
    ax.plot(p[:7, 0], p[:7, 1], p[:7, 2], "o", color=colour, markersize=4)
    axes = _tool_axes(arm.joints, robot, tcp)
    for k in range(3):
        end = p[7] + TOOL_AXIS_LENGTH * axes[:, k]
        ax.plot([p[7, 0], end[0]], [p[7, 1], end[1]], [p[7, 2], end[2]], "-", color=_AXIS_COLOURS[k], linewidth=1.5)
    if arm.elbow_below_base:
        e = p[ArmDrawing.ELBOW]
        ax.plot([e[0]], [e[1]], [e[2]], "X", color="red", markeredgecolor="darkred", markersize=11,
                gid=ELBOW_MARK_GID, zorder=10)


def _draw_floor(ax, limits):
    """The plane z = 0 of the base frame across the panel's x/y range."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    (x0, x1), (y0, y1), _ = limits
    floor = Poly3DCollection([[(x0, y0, 0.0), (x1, y0, 0.0), (x1, y1, 0.0), (x0, y1, 0.0)]],
                             facecolor=_FLOOR_COLOUR, edgecolor=(0.4, 0.4, 0.4, 0.5), linewidth=0.8)
    floor.set_gid(FLOOR_GID)
    ax.add_collection3d(floor)


def _draw_base(ax):
    for k in range(3):
        end = np.zeros(3)
        end[k] = BASE_AXIS_LENGTH
        ax.plot([0, end[0]], [0, end[1]], [0, end[2]], "-", color=_AXIS_COLOURS[k], linewidth=2.0)
        ax.text(*(end * 1.15), "xyz"[k], color=_AXIS_COLOURS[k], fontsize=8)


def _font_sizes(width, height, panels=1):
    """(tick, label, title) font sizes [pt] for a panel of a picture this size."""
    side = min(width, height) / math.sqrt(panels)
    if side < 170:
        return 4, 4.5, 5
    if side < 260:
        return 5, 6, 7
    if side < 420:
        return 6, 7, 8
    if side < 650:
        return 7, 8, 9
    if side < 900:
        return 8, 10, 11
    return 10, 12, 13


def _fit_lines(text, width_px, fontsize):
    """Break each line of ``text`` at spaces so that it fits ``width_px`` at ``fontsize`` [pt] (roughly)."""
    per_line = max(8, int(width_px / (0.6 * fontsize * DPI / 72)))
    out = []
    for line in text.split("\n"):
        words, current = line.split(" "), ""
        for word in words:
            if current and len(current) + 1 + len(word) > per_line:
                out.append(current)
                current = word
            else:
                current = f"{current} {word}" if current else word
        out.append(current)
    return "\n".join(out)


def _setup_axes(ax, points, elev, azim, title=None, fonts=(7, 8, 9), nticks=5, zoom=0.9):
    from matplotlib.ticker import MaxNLocator

    limits = _limits(points)
    (x0, x1), (y0, y1), (z0, z1) = limits
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_zlim(z0, z1)
    ax.set_box_aspect((1, 1, 1), zoom=zoom)
    ax.view_init(elev=elev, azim=azim)
    tick, label, title_size = fonts
    for axis, name in ((ax.xaxis, "x"), (ax.yaxis, "y"), (ax.zaxis, "z")):
        axis.set_major_locator(MaxNLocator(nticks))
        axis.set_label_text(f"{name} [m]", fontsize=label)
        axis.labelpad = 0 if tick < 7 else 2
    ax.tick_params(labelsize=tick, pad=0 if tick < 7 else 1)
    if title:
        ax.set_title(title, fontsize=title_size)
    return limits


def _project(ax, points, proj3d, height):
    """3D points (N, 3) to image pixels (N, 2), y down from the top (after the figure is drawn)."""
    xs, ys, _ = proj3d.proj_transform(points[:, 0], points[:, 1], points[:, 2], ax.get_proj())
    disp = ax.transData.transform(np.column_stack([xs, ys]))
    return np.column_stack([disp[:, 0], height - disp[:, 1]])


def _new_figure(width, height):
    Figure, FigureCanvasAgg, proj3d = require_matplotlib()
    fig = Figure(figsize=(width / DPI, height / DPI), dpi=DPI, facecolor="white", layout="constrained")
    pad = 2 / DPI if min(width, height) < 500 else 4 / DPI
    fig.get_layout_engine().set(w_pad=pad, h_pad=pad, wspace=0.0, hspace=0.0)
    FigureCanvasAgg(fig)
    return fig, proj3d


def _save(fig, path, proj3d, width, height, panels_axes, picture, after_layout=None):
    """Lay out, project what was drawn into the image, run ``after_layout()`` (labels), write the file."""
    fmt = output_format(path)
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise UsageError(f"Cannot write {path}: the folder {directory} does not exist.")
    fig.canvas.draw()
    fig.canvas.draw()                    # again: the 3D axis labels are placed by the first draw, then laid out
    _keep_text_inside(fig, width, height)
    fig.set_layout_engine("none")        # freeze the layout just computed: the file is what was measured
    for ax, arms in panels_axes:
        for arm in arms:
            arm.screen = _project(ax, arm.points, proj3d, height)
    if after_layout is not None:
        after_layout()
    try:
        fig.savefig(path, format=fmt, dpi=DPI, facecolor="white")
    except OSError as exc:
        raise UsageError(f"Cannot write {path}: {exc.strerror or exc}.") from None
    picture.format, picture.figure, picture.axes = fmt, fig, [ax for ax, _ in panels_axes]
    return picture


def _legend_line(colour, label, linestyle="-", linewidth=3.0):
    from matplotlib.lines import Line2D

    return Line2D([], [], color=colour, linestyle=linestyle, linewidth=linewidth, label=label)


def _legend_mark(label=ELBOW_WARNING):
    from matplotlib.lines import Line2D

    if label == PROBLEM_MARK:
        return Line2D([], [], linestyle="none", marker="x", color="red", markersize=8, markeredgewidth=2.2,
                      label=label)
    if label == NEAR_MARK:
        return Line2D([], [], linestyle="none", marker="D", color="gold", markeredgecolor="black", markersize=5,
                      markeredgewidth=0.8, label=label)
    return Line2D([], [], linestyle="none", marker="X", color="red", markeredgecolor="darkred", markersize=8,
                  label=label)


def _texts(fig):
    """Every visible, non-empty title and axis label of the figure."""
    out = [fig._suptitle] if fig._suptitle is not None else []
    for ax in fig.axes:
        out.append(ax.title)
        out.extend(axis.label for axis in (ax.xaxis, ax.yaxis, ax.zaxis))
    return [t for t in out if t.get_visible() and t.get_text()]


def _keep_text_inside(fig, width, height, margin=2, rounds=3):
    """Shrink the constrained layout's area until no label sticks out of the picture.

    Constrained layout does not see where the 3D axes put their axis labels
    (they follow the projection), so a small picture could cut off a
    z label on the right or an x label at the bottom.
    """
    renderer = fig.canvas.get_renderer()
    rect = [0.0, 0.0, 1.0, 1.0]
    for _ in range(rounds):
        boxes = [t.get_window_extent(renderer) for t in _texts(fig)]
        if not boxes:
            return
        left = max(0.0, margin - min(b.x0 for b in boxes))
        right = max(0.0, max(b.x1 for b in boxes) - (width - margin))
        bottom = max(0.0, margin - min(b.y0 for b in boxes))
        top = max(0.0, max(b.y1 for b in boxes) - (height - margin))
        if not (left or right or bottom or top):
            return
        new = [rect[0] + left / width, rect[1] + bottom / height,
               rect[2] - (left + right) / width, rect[3] - (bottom + top) / height]
        if new[2] < 0.6 or new[3] < 0.6:          # a label far outside: not worth a much smaller drawing
            return
        rect = new
        fig.get_layout_engine().set(rect=tuple(rect))
        fig.canvas.draw()


def _label_candidates(w, h):
    """Offsets [px] of a label's lower-left corner from its anchor (y up), nearest first."""
    out = []
    for r in (4, 12, 22, 34, 48):
        lift = 0.3 * r
        out += [(r, lift), (r, -h - lift), (-w - r, lift), (-w - r, -h - lift), (-w / 2, r + 2), (-w / 2, -h - r - 2)]
    return out


def _overlaps(boxes, others):
    """Total overlap area (C,) of each of ``boxes`` (C, 4) with ``others`` (M, 4); boxes are (x0, y0, x1, y1)."""
    if not len(others):
        return np.zeros(len(boxes))
    wx = np.minimum(boxes[:, None, 2], others[None, :, 2]) - np.maximum(boxes[:, None, 0], others[None, :, 0])
    wy = np.minimum(boxes[:, None, 3], others[None, :, 3]) - np.maximum(boxes[:, None, 1], others[None, :, 1])
    return (np.maximum(wx, 0.0) * np.maximum(wy, 0.0)).sum(axis=1)


def _place_labels(fig, ax, labels, proj3d, width, height, fontsize, obstacles=(), lines=()):
    """Write ``labels`` (LabelDrawing) near their points so that no two cover each other (after the layout).

    Each label takes the nearest of a ring of places around its point that
    overlaps no label already placed, no obstacle (the legend) and no other
    labelled point and stays inside the picture (the least overlap if there
    is none), and covers as little as it can of ``lines`` (screen points
    (N, 2), y down, of the paths drawn); one set off from its point gets a
    thin leader line.
    """
    from matplotlib.lines import Line2D

    if not labels:
        return
    renderer = fig.canvas.get_renderer()
    anchors = _project(ax, np.array([lab.point for lab in labels]), proj3d, height)
    ups = np.column_stack([anchors[:, 0], height - anchors[:, 1]])          # display pixels, y up
    dots = np.column_stack([ups - 3, ups + 3])                              # (K, 4) boxes about the points
    taken = np.array([tuple(b) for b in obstacles], dtype=float).reshape(-1, 4)
    line_points = np.vstack([np.column_stack([p[:, 0], height - p[:, 1]]) for p in lines] or [np.zeros((0, 2))])
    for k, (lab, (x, y)) in enumerate(zip(labels, ups)):
        near = lab.kind == "near"
        text = fig.text(0, 0, lab.text, fontsize=fontsize - (1 if near else 0), color="0.15" if near else "black",
                        ha="left", va="bottom", zorder=20,
                        bbox=dict(boxstyle="square,pad=0.1", facecolor="white", edgecolor="none", alpha=0.75))
        ext = text.get_window_extent(renderer)
        w, h = ext.width, ext.height
        offsets = np.array(_label_candidates(w, h))
        boxes = np.column_stack([x + offsets[:, 0], y + offsets[:, 1], x + offsets[:, 0] + w, y + offsets[:, 1] + h])
        outside = (np.maximum(0.0, 1 - boxes[:, 0]) + np.maximum(0.0, boxes[:, 2] - width + 1)
                   + np.maximum(0.0, 1 - boxes[:, 1]) + np.maximum(0.0, boxes[:, 3] - height + 1)) * h
        others = np.delete(dots, k, axis=0)
        covered = ((line_points[None, :, 0] > boxes[:, None, 0]) & (line_points[None, :, 0] < boxes[:, None, 2])
                   & (line_points[None, :, 1] > boxes[:, None, 1]) & (line_points[None, :, 1] < boxes[:, None, 3]))
        score = (outside * 10 + _overlaps(boxes, taken) * 10 + _overlaps(boxes, others) + covered.sum(axis=1) * 4)
        free = np.flatnonzero(score == 0)
        best = int(free[0]) if free.size else int(np.argmin(score))         # the nearest free place, else the least bad
        box, (dx, dy) = boxes[best], offsets[best]
        text.set_position((box[0] / width, box[1] / height))
        taken = np.vstack([taken, box[None]])
        if math.hypot(dx + (w / 2 if dx < 0 else 0), dy + (h if dy < 0 else 0)) > 10:   # set off: a leader line
            ex = min(max(x, box[0]), box[2])
            ey = min(max(y, box[1]), box[3])
            fig.add_artist(Line2D([x / width, ex / width], [y / height, ey / height], transform=fig.transFigure,
                                  color="0.4", linewidth=0.6, zorder=19))
        lab.anchor = np.array([x, height - y])
        lab.box = (float(box[0]), float(height - box[3]), float(box[2]), float(height - box[1]))


def _draw_path(ax, drawing):
    colour, style, _ = PATH_STYLES["refused" if drawing.refused else drawing.kind]
    p = drawing.points
    ax.plot(p[:, 0], p[:, 1], p[:, 2], style, color=colour, linewidth=2.2 if drawing.refused else 1.8,
            gid=f"path-{'refused' if drawing.refused else drawing.kind}", zorder=8)
    if drawing.problem_point is not None:
        x, y, z = drawing.problem_point
        ax.plot([x], [y], [z], "x", color="red", markersize=11, markeredgewidth=2.8, gid=PROBLEM_MARK, zorder=12)
    for _, _, (x, y, z) in drawing.near:
        ax.plot([x], [y], [z], "D", color="gold", markeredgecolor="black", markersize=6, markeredgewidth=0.8,
                gid=NEAR_MARK, zorder=11)


def _colours(n):
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(0.85 * k / max(n - 1, 1)) for k in range(n)]


def draw_poses(joints, names, path, robot="UR3", tcp=None, size=DEFAULT_SIZE, title=None, elev=ELEV, azim=AZIM,
               paths=None):
    """Draw the arm at every pose in one 3D view, with the path of the tool point; write a picture.

    Parameters
    ----------
    joints : array_like, shape (N, 6)
        Joint angles of each pose [rad], in path order.
    names : sequence of str, length N
        Labels written at each tool point (poses within :data:`SAME_PLACE`
        of each other share one label, their names joined by ", "; with
        more than :data:`MAX_LABELS` places only the first and the last
        pose are labelled, and with more than :data:`LEGEND_POSES` poses
        the legend names only the first and the last).
    path : str or os.PathLike
        The picture to write; its extension (.png, .svg, .pdf) is the format.
    robot : str or Robot
    tcp : array_like, shape (6,), optional
        TCP offset ``x y z rx ry rz`` [m, rad]; the tool point is the TCP.
    size : (int, int)
        Width and height in pixels (exactly those of the PNG; SVG and PDF at 100 px per inch).
    title : str, optional
    elev, azim : float
        Camera elevation and azimuth [deg].
    paths : sequence of PathDrawing or None, length N, optional
        The path into each pose (:func:`planned_paths`; None: nothing drawn
        into that pose).  Default: joint moves from each pose to the next
        (:func:`joint_move_path`), as a version 1 file is run.

    Returns
    -------
    Picture
        One panel with one :class:`ArmDrawing` per pose, the paths drawn
        (``paths``, with their screen points) and the labels (``labels``).

    Examples
    --------
    >>> import tempfile, os
    >>> out = os.path.join(tempfile.mkdtemp(), "home.png")
    >>> pic = draw_poses([[0, -math.pi / 2, 0, -math.pi / 2, 0, 0]], ["home"], out, size=(320, 240))
    >>> (pic.width, pic.height), (pic.arms[0].points[ArmDrawing.FLANGE].round(4) + 0.0).tolist()
    ((320, 240), [0.0, -0.1942, 0.6942])
    >>> bool(pic.arms[0].screen[ArmDrawing.FLANGE, 1] < pic.arms[0].screen[ArmDrawing.BASE, 1])  # up is up
    True
    """
    from ur3dq.robots import get_robot

    rob = get_robot(robot)
    qs = np.asarray(joints, dtype=float).reshape(-1, 6)
    names = [str(n) for n in names]
    if len(names) != len(qs):
        raise UsageError(f"draw_poses: {len(qs)} joint vectors but {len(names)} names.")
    if len(qs) == 0:
        raise UsageError("There is no pose to draw.")
    if paths is None:
        paths = [None] + [PathDrawing("j", (names[k - 1], names[k]), joint_move_path(qs[k - 1], qs[k], rob, tcp))
                          for k in range(1, len(qs))]
    paths = list(paths)
    if len(paths) != len(qs):
        raise UsageError(f"draw_poses: {len(qs)} joint vectors but {len(paths)} paths.")
    drawn_paths = [d for d in paths if d is not None and len(d.points)]
    width, height = size
    output_format(path)
    fig, proj3d = _new_figure(width, height)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    arms = [ArmDrawing(n, q.copy(), _arm_points(q, rob, tcp)) for n, q in zip(names, qs)]
    allpts = np.vstack([a.points for a in arms] + [d.points for d in drawn_paths])
    fonts = _font_sizes(width, height)
    limits = _setup_axes(ax, allpts, elev, azim, title, fonts)
    ax.computed_zorder = False          # drawn in order: floor, arms, then the paths and their marks on top
    _draw_floor(ax, limits)
    _draw_base(ax)
    handles = []
    colours = _colours(len(arms))
    for arm, colour in zip(arms, colours):
        _draw_arm(ax, arm, colour, rob, tcp, linewidth=2.5 if len(arms) > 1 else 3.5)
    if len(arms) <= LEGEND_POSES:
        handles += [_legend_line(colour, arm.label) for arm, colour in zip(arms, colours)]
    else:
        handles += [_legend_line(colours[0], f"{arms[0].label} (first of {len(arms)})"),
                    _legend_line(colours[-1], f"{arms[-1].label} (last)")]
    for drawing in drawn_paths:
        _draw_path(ax, drawing)
    for key in ("j", "l", "s", "refused"):
        if any((d.refused and key == "refused") or (not d.refused and d.kind == key) for d in drawn_paths):
            colour, style, text = PATH_STYLES[key]
            handles.append(_legend_line(colour, text, linestyle=style, linewidth=1.8))
    if any(d.problem_point is not None for d in drawn_paths):
        handles.append(_legend_mark(PROBLEM_MARK))
    if any(d.near for d in drawn_paths):
        handles.append(_legend_mark(NEAR_MARK))
    if any(a.elbow_below_base for a in arms):
        handles.append(_legend_mark())
    legend = None
    if any(a.label for a in arms) or len(handles) > 1:
        handles = [h for h in handles if h.get_label()]
        rows = max(1, int((height - 40) / (fonts[1] * 2.2)))          # entries that fit one column
        if len(handles) > 1 and width >= 1.2 * height:    # landscape: right of the view (past the z label)
            place = dict(loc="upper left", bbox_to_anchor=(1.1, 1.0), ncols=math.ceil(len(handles) / rows))
        elif len(handles) > 1 and height >= 1.2 * width:  # portrait: below the view
            place = dict(loc="upper center", bbox_to_anchor=(0.5, -0.04), ncols=max(1, min(4, int(width / 130))))
        else:                                             # one entry, or a square picture: in the corner
            place = dict(loc="upper left", ncols=math.ceil(len(handles) / rows))
        legend = ax.legend(handles=handles, fontsize=fonts[1] - 1, framealpha=0.8, borderaxespad=0.2,
                           handlelength=1.8, columnspacing=0.8, **place)
    labels = merged_labels(names, [a.points[ArmDrawing.TOOL] for a in arms])
    if len(labels) > MAX_LABELS:
        ends = [arms[0], arms[-1]]
        labels = merged_labels([a.label for a in ends], [a.points[ArmDrawing.TOOL] for a in ends])
    for drawing in drawn_paths:
        for name, distance, point in drawing.near:
            labels.append(LabelDrawing(f"{name} {distance:.1f}{_SINGULARITY_UNITS[name]}", [], point, kind="near"))
    picture = Picture(os.fspath(path), width, height, [arms], [title or ""], paths=drawn_paths, labels=labels)

    def after_layout():
        for drawing in drawn_paths:
            drawing.screen = _project(ax, drawing.points, proj3d, height)
        renderer = fig.canvas.get_renderer()
        obstacles = [] if legend is None else [tuple(legend.get_window_extent(renderer).extents)]
        _place_labels(fig, ax, labels, proj3d, width, height, fonts[1], obstacles,
                      [d.screen for d in drawn_paths if d.kind != "j" or d.refused])

    return _save(fig, os.fspath(path), proj3d, width, height, [(ax, arms)], picture, after_layout)


def draw_solutions(solutions, labels, path, robot="UR3", tcp=None, size=DEFAULT_SIZE, title=None,
                   elev=ELEV, azim=AZIM, highlight=None):
    """Draw several joint vectors of one pose side by side (one 3D panel each); write a picture.

    Parameters
    ----------
    solutions : array_like, shape (K, 6)
        Joint vectors [rad], e.g. every IK solution of a pose.
    labels : sequence of str, length K
        Panel titles (configuration and joint angles).
    path, robot, tcp, size, elev, azim
        As :func:`draw_poses`.
    title : str, optional
        Figure title.
    highlight : int, optional
        Index of a solution drawn in a stronger colour (the chosen one).

    Returns
    -------
    Picture
        One panel per solution, each with one :class:`ArmDrawing`.
    """
    from ur3dq.robots import get_robot

    rob = get_robot(robot)
    qs = np.asarray(solutions, dtype=float).reshape(-1, 6)
    labels = [str(x) for x in labels]
    if len(qs) == 0:
        raise UsageError("There is no solution to draw.")
    if len(labels) != len(qs):
        raise UsageError(f"draw_solutions: {len(qs)} joint vectors but {len(labels)} labels.")
    width, height = size
    output_format(path)
    fig, proj3d = _new_figure(width, height)
    k = len(qs)
    cols = min(k, 4) if width >= height else min(k, 2)
    rows = math.ceil(k / cols)
    arms = [ArmDrawing(lab, q.copy(), _arm_points(q, rob, tcp)) for lab, q in zip(labels, qs)]
    allpts = np.vstack([a.points for a in arms])     # the same scale in every panel
    panel_w, panel_h = width / cols, height / rows
    fonts = _font_sizes(panel_w, panel_h)
    small = min(panel_w, panel_h) < 200
    panels = []
    for i, arm in enumerate(arms):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        panel_title = f"⚠ {ELBOW_WARNING}\n{arm.label}" if arm.elbow_below_base else arm.label
        panel_title = _fit_lines(panel_title, panel_w * 0.95, fonts[2])
        limits = _setup_axes(ax, allpts, elev, azim, panel_title, fonts, nticks=2 if small else 3,
                             zoom=0.62 if small else 0.8)
        if arm.elbow_below_base:
            ax.title.set_color("darkred")
        _draw_floor(ax, limits)
        _draw_base(ax)
        colour = "tab:purple" if highlight is not None and i == highlight else "tab:blue"
        _draw_arm(ax, arm, colour, rob, tcp)
        panels.append((ax, [arm]))
    if title:
        fig.suptitle(title, fontsize=fonts[2] + 2)
    picture = Picture(os.fspath(path), width, height, [[a] for a in arms], labels)
    return _save(fig, os.fspath(path), proj3d, width, height, panels, picture)


def configuration_title(q, robot="UR3", tcp=None):
    """The ``fk --plot`` title: the model and the TCP position [mm], then the joints [deg].

    >>> print(configuration_title([0, -math.pi / 2, 0, -math.pi / 2, 0, 0]))
    UR3: TCP at x 0.0, y -194.3, z 694.2 mm
    joints 0.0 -90.0 0.0 -90.0 0.0 0.0 deg
    """
    from ur3dq.kinematics import forward_kinematics
    from ur3dq.robots import get_robot

    rob = get_robot(robot)
    offset = None if tcp is None or not np.any(tcp) else tcp
    x, y, z = (round(1000.0 * float(v), 1) + 0.0 for v in forward_kinematics(q, robot=rob, tcp=offset).translation)
    joints = " ".join(f"{math.degrees(float(v)):.1f}" for v in np.asarray(q, dtype=float).reshape(6))
    return f"{rob.name}: TCP at x {x:.1f}, y {y:.1f}, z {z:.1f} mm\njoints {joints} deg"


def draw_configuration(q, path, robot="UR3", tcp=None, size=DEFAULT_SIZE, title=None, elev=ELEV, azim=AZIM):
    """Draw one joint vector (``ur3dq fk … --plot``); write a picture.  Returns a :class:`Picture`.

    The title (unless given) is :func:`configuration_title`: the model, the
    TCP position in millimetres and the joint angles in degrees.
    """
    label = title or configuration_title(q, robot=robot, tcp=tcp)
    return draw_poses([q], [""], path, robot=robot, tcp=tcp, size=size, title=label, elev=elev, azim=azim)
