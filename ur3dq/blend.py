"""Blended paths: the behaviour behind ``ur3dq run --blend R`` (and poses with their own ``r=``).

The names scripts use, in one place: the blend radii and the program of a
plan (:mod:`ur3dq.blend_path`: how the radii are clamped, what the program
holds) and :func:`execute_blended`, which runs it through the one executor
(:mod:`ur3dq.executor`: ready check, tracking of the last pose passed,
``stopj`` on every failure, the last pose verified)::

    from ur3dq import blend, runner
    plan = runner.plan("poses/pick_and_place.ur3dq", reference=link.joints())
    print(blend.prepare(plan, 0.02).program)
    blend.execute_blended(plan, link, 0.02)

Units: m (radii), rad, rad/s, s.
"""

from __future__ import annotations

from typing import Callable

from ur3dq import executor
from ur3dq.blend_path import (
    PROGRAM_NAME,
    UR_BLEND_MAX,
    BlendedPath,
    blend_radii,
    blended_program,
    check_blend,
    prepare,
    requested_radii,
)
from ur3dq.executor import PathTracker
from ur3dq.plan_model import POSITION_TOLERANCE, ROTATION_TOLERANCE, Plan, Progress

__all__ = ["UR_BLEND_MAX", "PROGRAM_NAME", "BlendedPath", "check_blend", "blend_radii", "requested_radii", "prepare",
           "blended_program", "execute_blended", "PathTracker"]


def execute_blended(plan: Plan, link, blend, on_progress: Callable[[Progress], None] | None = None,
                    joint_tolerance=None, position_tolerance=POSITION_TOLERANCE,
                    rotation_tolerance=ROTATION_TOLERANCE, timeout=None) -> list:
    """Run ``plan`` with blend radius ``blend`` [m]: :func:`ur3dq.executor.execute` with ``blend``.

    Blended when some pose but the last asks for a radius above 0 (its own
    ``r=`` or ``blend``), else pose by pose (every arrival verified).  The
    results, progress events and errors are those of the executor: one
    :class:`ur3dq.plan_model.StepResult` for the last pose of a blended path.
    """
    return executor.execute(plan, link, on_progress=on_progress, joint_tolerance=joint_tolerance,
                            position_tolerance=position_tolerance, rotation_tolerance=rotation_tolerance,
                            timeout=timeout, blend=blend)
