"""Arrival tolerances that agree with each other at the TCP.

Used by the planner's arrival check (``ur3dq.runner.verify_arrival``) and
by the link's "the program ended at its target" check, so both mean the
same thing.  Units: metres and radians.

* :data:`POSITION_TOLERANCE`: 0.1 mm, the UR3's specified repeatability.
* :data:`ROTATION_TOLERANCE`: 1e-3 rad.
* The joint tolerance follows from the position one
  (:func:`joint_tolerance`): a joint error of that size moves the TCP by at
  most :data:`POSITION_TOLERANCE` on the given model (UR3 1.6e-4 rad, UR10
  7.1e-5 rad).  :data:`JOINT_TOLERANCE` is its upper bound for every model.
"""

from __future__ import annotations

import numpy as np

__all__ = ["JOINT_TOLERANCE", "POSITION_TOLERANCE", "ROTATION_TOLERANCE", "joint_tolerance"]

JOINT_TOLERANCE = 1e-3
POSITION_TOLERANCE = 1e-4
ROTATION_TOLERANCE = 1e-3


def joint_tolerance(robot, tcp=None, position_tolerance=POSITION_TOLERANCE) -> float:
    """The joint tolerance [rad] that agrees with ``position_tolerance`` [m] at the TCP.

    A rotation of any one joint by ε moves the TCP by at most ε times its
    distance from that joint's axis, which is below the model's reach plus
    the TCP offset's length; so ``position_tolerance / (reach + |tcp|)``
    (capped at :data:`JOINT_TOLERANCE`).

    Parameters
    ----------
    robot : str or Robot
    tcp : array_like, shape (6,), optional
        TCP offset ``x y z rx ry rz`` [m, rad].
    position_tolerance : float
        [m].

    Examples
    --------
    >>> round(joint_tolerance("UR3"), 7), round(joint_tolerance("UR10"), 8)
    (0.0001573, 7.13e-05)
    """
    from ur3dq.robots import get_robot

    lever = float(get_robot(robot).reach)
    if tcp is not None:
        lever += float(np.linalg.norm(np.asarray(tcp, dtype=float).reshape(6)[:3]))
    return min(JOINT_TOLERANCE, float(position_tolerance) / lever)
