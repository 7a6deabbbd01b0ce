"""Which arm is this? The controller's own word on its model, and a cross-check.

A UR3 pose file replayed on a UR10 with the UR3's kinematics sends the
TCP somewhere else entirely, and every joint-space check still passes.  So
ur3dq asks the controller what it is, from every source it offers
(protocol reference §4.6, §4.7, §12):

* the dashboard's ``get robot model`` (``UR3``, ``UR5``, ``UR10``,
  ``UR16``; e-Series controllers answer without the ``e``);
* ConfigurationData's ``robotType`` (1 UR5, 2 UR10, 3 UR3, 4 UR16);
* KinematicsInfo's DH parameters, compared with each model's nominal
  ``d1``, ``d5``, ``d6``: the parameters calibration changes by at most a
  millimetre (calibration.md §2.3: the parallel joints 2–4 carry
  compensating offsets of metres, so ``a2``, ``a3``, ``d4`` are not used);
* the series (CB3 or e-Series) from the software version (major ≥ 5) or
  the e-Series-only sub-packages of the state stream, used where the DH
  leaves it open (the DH tells a UR3 from a UR3e by d6, 10 mm apart).

:func:`identify` combines them; sources that disagree are reported, never
silently resolved.  :func:`fk_gap` is the independent cross-check: the
distance between ur3dq's forward kinematics of the reported joints (with
the reported TCP offset) and the controller's own TCP pose.  Calibration
alone makes them differ by up to ~5 mm on a UR3 and ~15 mm on larger
arms (calibration.md §2.3), so :func:`fk_gap_limit` allows
``max(10 mm, 1.5 % of the reach)`` (UR3 10 mm, UR5 15 mm, UR10 21 mm,
UR16e 16.4 mm), far below what any mix-up of models produces.

Units: metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ur3dq.robots import ROBOTS, get_robot

__all__ = ["ROBOT_TYPES", "ControllerIdentity", "identify", "model_from_dh", "fk_gap", "fk_gap_limit"]

#: ConfigurationData.robotType → model family.
ROBOT_TYPES = {1: "UR5", 2: "UR10", 3: "UR3", 4: "UR16"}
#: How far d1, d5, d6 may be from a model's nominal values to count as that model [m].
DH_MATCH_TOLERANCE = 0.003


def _family(name: str) -> str:
    """``"UR3e"`` → ``"UR3"``."""
    n = get_robot(name).name
    return n[:-1] if n.endswith("e") else n


def _model_name(family: str, eseries: bool | None) -> str | None:
    """The model for a family and a series (None when the series is unknown and it matters)."""
    if family == "UR16":
        return "UR16e"
    if eseries is None:
        return None
    return family + ("e" if eseries else "")


def model_from_dh(d, eseries=None) -> list:
    """Models whose nominal d1, d5, d6 match ``d`` (6 values, m) within 3 mm.

    >>> model_from_dh([0.1519, 0, 0, 0.11235, 0.08535, 0.0819])
    ['UR3']
    >>> model_from_dh([0.1807, 0, 0, 0.17415, 0.11985, 0.11655])
    ['UR10e', 'UR16e']
    """
    d = np.asarray(d, dtype=float).reshape(6)
    out = []
    for name, robot in ROBOTS.items():
        if eseries is not None and name.endswith("e") != bool(eseries) and name != "UR16e":
            continue
        nominal = np.asarray(robot.d, dtype=float)
        if np.all(np.abs(d[[0, 4, 5]] - nominal[[0, 4, 5]]) <= DH_MATCH_TOLERANCE):
            out.append(name)
    return out


@dataclass(frozen=True)
class ControllerIdentity:
    """What the controller says it is.

    Attributes
    ----------
    model : str or None
        The model all available sources agree on (``"UR5e"``), or None.
    sources : dict
        ``{source: what it said}``, e.g. ``{"dashboard get robot model": "UR5",
        "ConfigurationData robotType": "UR5", "KinematicsInfo DH": "UR5e",
        "series": "e-Series"}``.
    conflict : str or None
        A sentence naming sources that disagree.
    """

    model: str | None
    sources: dict = field(default_factory=dict)
    conflict: str | None = None

    @property
    def evidence(self) -> str:
        """The sources as one short phrase, for messages."""
        return ", ".join(f"{k}: {v}" for k, v in self.sources.items()) or "no source"

    def as_dict(self) -> dict:
        return {"model": self.model, "sources": dict(self.sources), "conflict": self.conflict}


def identify(dashboard_model=None, robot_type=None, dh_d=None, eseries=None) -> ControllerIdentity:
    """Combine the controller's statements about its model.

    Parameters
    ----------
    dashboard_model : str, optional
        The reply to ``get robot model`` (``"UR3"``, ``"UR16"``, …); other
        replies (older software: ``could not understand``) are ignored.
    robot_type : int, optional
        ConfigurationData.robotType.
    dh_d : array_like, shape (6,), optional
        KinematicsInfo's DH ``d`` [m].
    eseries : bool, optional
        True for e-Series software (5.x), False for CB3, None unknown.

    Examples
    --------
    >>> identify("UR5", 1, [0.1625, 0, 0, 0.1333, 0.0997, 0.0996], eseries=True).model
    'UR5e'
    >>> ident = identify("UR10", 3, None, eseries=False)
    >>> ident.model is None, ident.conflict
    (True, 'the controller contradicts itself: dashboard get robot model says UR10, ConfigurationData robotType says UR3')
    """
    sources = {}
    families = {}
    text = (dashboard_model or "").strip().upper()
    if text in ("UR3", "UR5", "UR10", "UR16", "UR20", "UR30"):
        sources["dashboard get robot model"] = text
        families["dashboard get robot model"] = text
    if robot_type in ROBOT_TYPES:
        sources["ConfigurationData robotType"] = ROBOT_TYPES[robot_type]
        families["ConfigurationData robotType"] = ROBOT_TYPES[robot_type]
    dh_models = []
    if dh_d is not None:
        dh_models = model_from_dh(dh_d)          # d1, d5, d6 tell CB3 and e-Series models apart
        if dh_models:
            sources["KinematicsInfo DH"] = " or ".join(dh_models)
    if eseries is not None:
        sources["series"] = "e-Series" if eseries else "CB3"

    fams = set(families.values())
    if dh_models:
        dh_fams = {_family(m) for m in dh_models}
        if fams and not (fams & dh_fams):
            said = ", ".join(f"{k} says {v}" for k, v in sources.items() if k != "series")
            return ControllerIdentity(None, sources, f"the controller contradicts itself: {said}")
        if not fams:
            fams = dh_fams
    if len(fams) > 1:
        said = ", ".join(f"{k} says {v}" for k, v in families.items())
        return ControllerIdentity(None, sources, f"the controller contradicts itself: {said}")
    if not fams:
        return ControllerIdentity(None, sources, None)
    family = next(iter(fams))
    if family not in {_family(n) for n in ROBOTS}:
        return ControllerIdentity(None, sources, f"the controller is a {family}, a model ur3dq does not know")
    in_family = [m for m in dh_models if _family(m) == family]
    if len(in_family) == 1:
        return ControllerIdentity(in_family[0], sources, None)     # the DH is the sharpest source
    return ControllerIdentity(_model_name(family, eseries), sources, None)


def fk_gap(joints, tcp_pose, robot, tcp_offset=None) -> float:
    """Distance [m] between ur3dq's FK of ``joints`` and the controller's ``tcp_pose``.

    ``tcp_pose`` is ``[x, y, z, rx, ry, rz]`` as the controller reports it,
    with its active TCP offset ``tcp_offset`` (same form; None = flange).

    >>> from ur3dq.kinematics import forward_kinematics
    >>> q = [0.1, -1.2, 1.0, -1.4, -1.5, 0.3]
    >>> fk_gap(q, forward_kinematics(q, robot="UR3").to_pose_vector(), "UR3") < 1e-12
    True
    >>> round(fk_gap(q, forward_kinematics(q, robot="UR10").to_pose_vector(), "UR3"), 3)
    0.643
    """
    from ur3dq.kinematics import forward_kinematics

    tcp = None if tcp_offset is None else np.asarray(tcp_offset, dtype=float)
    pose = forward_kinematics(np.asarray(joints, dtype=float), robot=robot, tcp=tcp)
    p = np.asarray(tcp_pose, dtype=float).reshape(6)[:3]
    return float(np.linalg.norm(np.asarray(pose.translation, dtype=float) - p))


def fk_gap_limit(robot) -> float:
    """The largest FK gap [m] ur3dq accepts for ``robot``: max(10 mm, 1.5 % of its reach).

    >>> round(fk_gap_limit("UR3"), 4), round(fk_gap_limit("UR10"), 4)
    (0.01, 0.021)
    """
    return max(0.010, 0.015 * float(get_robot(robot).reach))
