"""Universal Robots models: nominal DH parameters, joint limits, speed limits.

Units: metres, radians, rad/s, rad/s².  The DH convention is the standard
one of UR's "parameters for calculations of kinematics" (``docs/kinematics.md``
§2): ``A_i = Rz(θ_i) · Tz(d_i) · Tx(a_i) · Rx(α_i)`` with
``α = (π/2, 0, 0, π/2, −π/2, 0)``, ``a = (0, a2, a3, 0, 0, 0)``,
``d = (d1, 0, 0, d4, d5, d6)``.

Maximum joint speeds are the values of Universal Robots' datasheets
("Speed" row; base, shoulder, elbow, wrist 1, wrist 2, wrist 3):

=======  ===================================================
UR3      180°/s base/shoulder/elbow, 360°/s wrists (CB3)
UR3e     180°/s base/shoulder/elbow, 360°/s wrists
UR5      180°/s all joints (CB3)
UR5e     180°/s all joints
UR10     120°/s base/shoulder, 180°/s elbow and wrists (CB3)
UR10e    120°/s base/shoulder, 180°/s elbow and wrists
UR16e    120°/s base/shoulder, 180°/s elbow and wrists
=======  ===================================================

These are at or below the values the project brief called acceptable, so
a speed check against them errs on the safe side.  The maximum joint
acceleration used for checks is 40 rad/s² on every joint (the
controller's ``movej`` limit, ``docs/design.md``).  Joint limits are
``±2π`` on every joint (wrist 3 of the CB3 UR3 is unlimited on the real
robot; ur3dq treats it as ``±2π`` too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ur3dq.errors import UsageError

__all__ = ["Robot", "ROBOTS", "DEFAULT_ROBOT", "get_robot"]

PI = math.pi
ALPHA = (PI / 2, 0.0, 0.0, PI / 2, -PI / 2, 0.0)
DEFAULT_ROBOT = "UR3"


def _readonly(values, shape):
    arr = np.array(values, dtype=float).reshape(shape)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Robot:
    """One UR model (immutable).

    Attributes
    ----------
    name : str
        Model name, e.g. ``"UR3"``.
    d, a, alpha : tuple of 6 float
        DH parameters (m, m, rad).
    joint_limits : ndarray (6, 2)
        ``[lower, upper]`` of each joint, rad (read-only).
    max_joint_speed : ndarray (6,)
        Datasheet maximum joint speeds, rad/s (read-only).
    max_joint_acc : ndarray (6,)
        Maximum joint accelerations used for checks, rad/s² (read-only).
    description : str
        A one-line description.

    Examples
    --------
    >>> ur3 = get_robot("ur3")
    >>> ur3.d1, ur3.a2, ur3.a3, ur3.d4, ur3.d5, ur3.d6
    (0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819)
    >>> round(ur3.reach, 6)
    0.635667
    """

    name: str
    d: tuple
    a: tuple
    alpha: tuple = ALPHA
    joint_limits: np.ndarray = field(default_factory=lambda: _readonly([[-2 * PI, 2 * PI]] * 6, (6, 2)))
    max_joint_speed: np.ndarray = field(default_factory=lambda: _readonly([PI] * 6, (6,)))
    max_joint_acc: np.ndarray = field(default_factory=lambda: _readonly([40.0] * 6, (6,)))
    description: str = ""

    def __post_init__(self):
        for attr in ("d", "a", "alpha"):
            value = tuple(float(v) for v in getattr(self, attr))
            if len(value) != 6:
                raise ValueError(f"Robot {self.name}: {attr} needs 6 values, got {len(value)}")
            object.__setattr__(self, attr, value)
        object.__setattr__(self, "joint_limits", _readonly(self.joint_limits, (6, 2)))
        object.__setattr__(self, "max_joint_speed", _readonly(self.max_joint_speed, (6,)))
        object.__setattr__(self, "max_joint_acc", _readonly(self.max_joint_acc, (6,)))

    # the six lengths that matter, by their usual names
    @property
    def d1(self):
        return self.d[0]

    @property
    def a2(self):
        return self.a[1]

    @property
    def a3(self):
        return self.a[2]

    @property
    def d4(self):
        return self.d[3]

    @property
    def d5(self):
        return self.d[4]

    @property
    def d6(self):
        return self.d[5]

    @property
    def reach(self):
        """Largest distance (m) of the flange origin from the shoulder centre ``(0, 0, d1)``.

        ``hypot(|a2| + |a3| + d5, d4) + d6``: the wrist-2 point lies at most
        ``|a2| + |a3| + d5`` from the shoulder in the arm's plane and ``d4``
        off it; the flange is ``d6`` further.  Used to scale tolerances.
        """
        return math.hypot(abs(self.a2) + abs(self.a3) + self.d5, self.d4) + self.d6

    def __eq__(self, other):
        if not isinstance(other, Robot):
            return NotImplemented
        return (self.name, self.d, self.a, self.alpha) == (other.name, other.d, other.a, other.alpha) and all(
            np.array_equal(getattr(self, f), getattr(other, f)) for f in ("joint_limits", "max_joint_speed", "max_joint_acc")
        )

    def __hash__(self):
        return hash((self.name, self.d, self.a, self.alpha))

    def __repr__(self):
        return f"Robot({self.name!r})"


def _model(name, d1, a2, a3, d4, d5, d6, speeds_deg, description):
    return Robot(
        name=name,
        d=(d1, 0.0, 0.0, d4, d5, d6),
        a=(0.0, a2, a3, 0.0, 0.0, 0.0),
        max_joint_speed=[math.radians(v) for v in speeds_deg],
        description=description,
    )


_CB3_UR3 = (180, 180, 180, 360, 360, 360)
_ALL_180 = (180,) * 6
_BIG = (120, 120, 180, 180, 180, 180)

#: The known models by canonical name (insertion order: UR3 first, the default).
ROBOTS = {
    r.name: r
    for r in (
        _model("UR3", 0.1519, -0.24365, -0.21325, 0.11235, 0.08535, 0.0819, _CB3_UR3, "UR3 (CB3), the default"),
        _model("UR5", 0.089159, -0.425, -0.39225, 0.10915, 0.09465, 0.0823, _ALL_180, "UR5 (CB3)"),
        _model("UR10", 0.1273, -0.612, -0.5723, 0.163941, 0.1157, 0.0922, _BIG, "UR10 (CB3)"),
        _model("UR3e", 0.15185, -0.24355, -0.2132, 0.13105, 0.08535, 0.0921, _CB3_UR3, "UR3e (e-Series)"),
        _model("UR5e", 0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996, _ALL_180, "UR5e (e-Series)"),
        _model("UR10e", 0.1807, -0.6127, -0.57155, 0.17415, 0.11985, 0.11655, _BIG, "UR10e (e-Series)"),
        _model("UR16e", 0.1807, -0.4784, -0.36, 0.17415, 0.11985, 0.11655, _BIG, "UR16e (e-Series)"),
    )
}

_BY_LOWER = {name.lower(): robot for name, robot in ROBOTS.items()}


def get_robot(robot=DEFAULT_ROBOT):
    """The :class:`Robot` for a model name (case-insensitive) or a ``Robot`` itself.

    Raises
    ------
    ur3dq.errors.UsageError
        For an unknown name; the message lists the known names.

    >>> get_robot("ur5e").name
    'UR5e'
    >>> get_robot("UR4")
    Traceback (most recent call last):
    ...
    ur3dq.errors.UsageError: unknown robot model 'UR4'; known models: UR3, UR5, UR10, UR3e, UR5e, UR10e, UR16e
    """
    if isinstance(robot, Robot):
        return robot
    if robot is None:
        return ROBOTS[DEFAULT_ROBOT]
    key = str(robot).strip().lower()
    try:
        return _BY_LOWER[key]
    except KeyError:
        raise UsageError(f"unknown robot model {robot!r}; known models: {', '.join(ROBOTS)}") from None
