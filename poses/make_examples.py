"""Regenerate the example pose files of this folder with the ur3dq library.

    python poses/make_examples.py        # rewrites pick_and_place.ur3dq, wrist_singular.ur3dq,
                                         # example_calibration.json

pick_and_place.ur3dq (UR3, flange poses, metres/radians, pose file v2): from
a ready position the tool (flange z pointing down) goes above a pick point,
8 cm down in a straight line (``move=l``), closes the gripper (tool digital
output 0) and waits 0.5 s, goes straight back up, over to a place point,
straight down, opens the gripper, waits, straight up and back to ready.
The Cartesian poses are solved with ``ur3dq.kinematics`` (solution nearest
the previous pose's joints) and stored with those joints, as ``ur3dq
record`` would store them.

wrist_singular.ur3dq (UR3): joint vectors through a wrist singularity
(θ5 = 0, wrist 1 and wrist 3 axes aligned); the pose at θ5 = 0 replays to
exactly its recorded joints because θ6 is taken from them.

example_calibration.json (UR3): a factory calibration of realistic size
(``ur3dq.calibrated.perturbed_calibration(seed=1)``: sub-mm, sub-mrad joint
frame errors, so joints 2–4 carry d values of tens of metres that cancel),
with the checksums the mock computes for it, for ``ur3dq sim --calibration``
and ``--calibration`` on the offline commands.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ur3dq import posefile
from ur3dq.dualquat import DualQuaternion
from ur3dq.kinematics import choose, forward_kinematics, solve
from ur3dq.robots import get_robot

HERE = Path(__file__).resolve().parent
DOWN = (math.pi / math.sqrt(2), math.pi / math.sqrt(2), 0.0)   # rotation vector: flange z towards -z (base)
READY = (0.0, -1.8, 1.7, -1.47, -math.pi / 2, 0.0)

#: (name, position [m], move into it, actions after it): the gripper is tool digital output 0 (1 = closed).
PICK_AND_PLACE = [
    ("above_pick", (-0.30, 0.05, 0.18), "j", ()),
    ("pick", (-0.30, 0.05, 0.10), "l", (posefile.Action("tool_do", 0, True), posefile.Action("wait", seconds=0.5))),
    ("lift", (-0.30, 0.05, 0.18), "l", ()),
    ("above_place", (-0.15, -0.28, 0.18), "j", ()),
    ("place", (-0.15, -0.28, 0.10), "l", (posefile.Action("tool_do", 0, False), posefile.Action("wait", seconds=0.5))),
    ("retreat", (-0.15, -0.28, 0.18), "l", ()),
]
#: Speed of the straight approach and retreat lines [m/s].
LINE_SPEED = 0.25

WRIST_SINGULAR = [
    ("start", (0.3, -1.4, 1.3, -1.5, -0.8, 0.2)),
    ("singular", (0.5, -1.3, 1.2, -1.4, 0.0, 0.6)),
    ("through", (0.7, -1.2, 1.1, -1.3, 0.8, 1.0)),
    ("singular_again", (0.4, -1.35, 1.25, -1.45, 0.0, -0.3)),
]


def _fresh(path: Path):
    if path.exists():
        path.unlink()


def _add_comment(path: Path, comment: str):
    lines = path.read_text().splitlines(keepends=True)
    lines.insert(1, "".join(f"# {c}\n" for c in comment.splitlines()))
    path.write_text("".join(lines))


def make_pick_and_place(path: Path):
    _fresh(path)
    previous = np.array(READY)
    poses = [posefile.Pose("ready", forward_kinematics(READY), np.array(READY))]
    for name, xyz, move, actions in PICK_AND_PLACE:
        pose = DualQuaternion.from_pose_vector([*xyz, *DOWN])
        q = choose(solve(pose, reference=previous).solutions, previous, "UR3")
        poses.append(posefile.Pose(name, pose, np.asarray(q), move=move, v=LINE_SPEED if move == "l" else None,
                                   actions=actions))
        previous = q
    poses.append(posefile.Pose("done", forward_kinematics(READY), np.array(READY)))
    posefile.write(path, posefile.PoseFile(str(path), get_robot("UR3"), poses=poses, version=2))
    _add_comment(path, "Example for ur3dq and a UR3 - pick and place with the tool pointing down: straight\n"
                       "lines down to the part and back up, the gripper (tool output 0) closed at pick and\n"
                       "opened at place, half a second after each to let it act.\n"
                       "Made by poses/make_examples.py; try  ur3dq run poses/pick_and_place.ur3dq --sim --yes")


def make_wrist_singular(path: Path):
    _fresh(path)
    for name, q in WRIST_SINGULAR:
        posefile.append(path, forward_kinematics(q), name=name, joints=q)
    _add_comment(path, "Example for ur3dq and a UR3 - two poses at the wrist singularity (wrist 2 = 0).\n"
                       "Made by poses/make_examples.py; ur3dq run shows them as singular in its plan.")


def make_calibration(path: Path):
    import dataclasses

    from ur3dq.calibrated import perturbed_calibration
    from ur3dq.calibration_file import write_calibration
    from ur3dq.mock.protocol import calibration_checksums

    cal = perturbed_calibration("UR3", seed=1)
    cal = dataclasses.replace(cal, checksums=tuple(calibration_checksums(cal.theta, cal.a, cal.d, cal.alpha)),
                              status=2)
    write_calibration(path, cal)


if __name__ == "__main__":
    make_calibration(HERE / "example_calibration.json")
    make_pick_and_place(HERE / "pick_and_place.ur3dq")
    make_wrist_singular(HERE / "wrist_singular.ur3dq")
    for name in ("pick_and_place.ur3dq", "wrist_singular.ur3dq"):
        pf = posefile.read(HERE / name)
        print(f"{os.path.relpath(HERE / name)}: {len(pf.poses)} poses ({', '.join(pf.names())})")
