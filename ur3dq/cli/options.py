"""Options, help texts and epilogs that several commands share: one definition each.

``run`` and ``export`` plan a pose file the same way, so they take the
same planning options with the same names, units, defaults and limits
(:func:`planning_options`); ``run``, ``record`` and ``export`` list the
exit codes in their help (:func:`exit_epilog`).
"""

from __future__ import annotations

import click

__all__ = ["CALIBRATION_HELP", "TCP_HELP", "calibration_option", "exit_epilog", "planning_options"]

TCP_HELP = 'TCP offset "x y z rx ry rz" (m, rad, as on the pendant; spaces or commas).'


CALIBRATION_HELP = ("Compute in the arm's calibrated model from FILE: the JSON of `ur3dq status --save-calibration`, "
                    "the output of `ur3dq status --json`, or the controller's calibration.conf (needs --robot or "
                    "the file's model).  Default: the nominal model.")


def calibration_option(command):
    """Add ``--calibration FILE`` (:data:`CALIBRATION_HELP`; read by :mod:`ur3dq.calibration_file`)."""
    return click.option("--calibration", "calibration", metavar="FILE", type=click.Path(dir_okay=False),
                        default=None, help=CALIBRATION_HELP)(command)


def exit_epilog() -> str:
    """The exit-code table of a command's ``--help``."""
    from ur3dq.errors import EXIT_CODES

    return "\b\nExit codes:\n" + "\n".join(f"  {code:<4} {text}" for code, text in EXIT_CODES.items())


_PLANNING = [
    click.option("--speed", type=float, default=None, metavar="RAD/S",
                 help="Leading-axis joint speed in rad/s [default: 0.5; the pendant uses 1.05; at most the "
                      "model's limit, UR3: 3.14]."),
    click.option("--acc", type=float, default=None, metavar="RAD/S²",
                 help="Leading-axis joint acceleration in rad/s² [default: 1.0; the pendant uses 1.4; at most "
                      "40]."),
    click.option("--start-at", metavar="NAME", help="Start at this pose (earlier ones are skipped, still checked)."),
    click.option("--tcp", metavar='"X Y Z RX RY RZ"', help=TCP_HELP + " Default: the file's tcp header."),
    click.option("--tcp-speed", type=float, default=None, metavar="M/S",
                 help="TCP speed of straight (move=l) and screw (move=s) moves without their own v=, m/s "
                      "[default: 0.25, PolyScope's; at most 1]."),
    click.option("--tcp-acc", type=float, default=None, metavar="M/S²",
                 help="TCP acceleration of those moves without their own a=, m/s² [default: 1.2; at most 12]."),
]


def planning_options(command):
    """Add ``--speed --acc --start-at --tcp --tcp-speed --tcp-acc`` (in that order) to a click command."""
    for option in reversed(_PLANNING):
        command = option(command)
    return command
