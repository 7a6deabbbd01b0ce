"""The timing law of a joint move: one trapezoid formula for the planner and the link.

``ur3dq.runner`` estimates each move's duration with it and ``ur3dq.link``
derives the move's time budget from it, so both live below them here (the
link does not import the planner).  Units: rad, rad/s, rad/s², s.
"""

from __future__ import annotations

import math

__all__ = ["move_duration"]


def move_duration(distance, speed, acc):
    """Duration of a URScript ``movej`` trapezoid [s].

    Parameters
    ----------
    distance : float
        Largest joint change D [rad].
    speed, acc : float
        Leading-axis speed v [rad/s] and acceleration a [rad/s²].

    Returns
    -------
    float
        ``D/v + v/a`` when the cruise speed is reached (D ≥ v²/a), else the
        triangular ``2·√(D/a)``.

    Examples
    --------
    >>> move_duration(1.0, 0.5, 1.0)          # 1/0.5 + 0.5/1
    2.5
    >>> round(move_duration(0.04, 1.0, 1.0), 12)   # 2·√0.04
    0.4
    >>> move_duration(0.0, 1.0, 1.0)
    0.0
    """
    distance = abs(float(distance))
    if distance == 0.0:
        return 0.0
    if distance >= speed * speed / acc:
        return distance / speed + speed / acc
    return 2.0 * math.sqrt(distance / acc)
