"""ur3dq: Universal Robots poses as dual quaternions, closed-form IK, a mock controller.

The public API (stable names)::

    from ur3dq import DualQuaternion, forward_kinematics, inverse_kinematics
    ur3dq.kinematics.fk_batch(q)          # (N, 6) -> (N, 8)
    ur3dq.kinematics.ik_batch(poses)      # (N, 8) -> (N, 8, 6), (N, 8)
    ur3dq.kinematics.choose(sols, reference, limits)
    ur3dq.posefile.read(path) / ur3dq.posefile.append(path, pose, name=..., joints=...)
    from ur3dq.mock import MockController

Units: metres and radians.  Names are imported lazily so that the command
line starts quickly.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {
    "DualQuaternion": "ur3dq.dualquat",
    "forward_kinematics": "ur3dq.kinematics",
    "inverse_kinematics": "ur3dq.kinematics",
    "fk_batch": "ur3dq.kinematics",
    "ik_batch": "ur3dq.kinematics",
    "choose": "ur3dq.kinematics",
    "get_robot": "ur3dq.robots",
}

_SUBMODULES = {"dualquat", "robots", "kinematics", "posefile", "link", "runner", "mock", "errors", "plot"}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in _SUBMODULES:
        return importlib.import_module(f"ur3dq.{name}")
    raise AttributeError(f"module 'ur3dq' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | _SUBMODULES)
