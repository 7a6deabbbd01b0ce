"""Connecting the way the global command-line options say (``--host`` / ``--sim``).

Library code shared by every command that talks to a robot, so that the
command modules stay thin::

    from ur3dq.session import connect_from_session
    with connect_from_session(ctx.obj) as link:
        print(link.joints())

``--sim`` starts the bundled mock controller (``ur3dq.link.simulated``) on a
free loopback address for the duration of the ``with`` block and connects
to it through the real sockets and urx, exactly as to a robot.
"""

from __future__ import annotations

from contextlib import contextmanager

from ur3dq.errors import UsageError

#: Seconds allowed for reaching a controller before giving up (exit code 1).
CONNECT_TIMEOUT = 5.0


@contextmanager
def connect_from_session(session, robot=None, joints=None, firmware=None, timeout=CONNECT_TIMEOUT):
    """Yield a connected :class:`ur3dq.link.Link` for ``--host`` or ``--sim``.

    Parameters
    ----------
    session : ur3dq.cli.Session
        ``host``, ``sim``, ``robot`` and ``sim_options`` (extra keyword
        arguments for the mock) are used.
    robot : str or Robot, optional
        Model to connect as (and to simulate); default ``session.robot``.
    joints : array_like, shape (6,), optional
        With ``--sim``: the simulated arm's initial joints [rad].
    firmware : str, optional
        With ``--sim``: the mock's firmware flavour (default the mock's).
    timeout : float
        Connection timeout [s].

    Raises
    ------
    UsageError
        Neither or both of ``--host`` and ``--sim`` were given.
    ConnectionFailure
        The controller refused or did not answer (from ``Link.connect``).
    """
    from ur3dq.link import Link, simulated

    robot = robot or session.robot
    host = session.host
    if session.sim and host:
        raise UsageError("Give either --host (or UR3DQ_HOST) or --sim, not both.")
    if session.sim:
        options = dict(getattr(session, "sim_options", None) or {})
        if joints is not None:
            options["joints"] = [float(x) for x in joints]
        if firmware is not None:
            options["firmware"] = firmware
        with simulated(robot=robot, **options) as (mock, sim_host):
            with Link.connect(sim_host, robot=robot, timeout=timeout) as link:
                yield link
        return
    if not host:
        raise UsageError(
            "No robot to talk to: give --host HOST (or set UR3DQ_HOST), or --sim for the bundled simulator."
        )
    with Link.connect(host, robot=robot, timeout=timeout) as link:
        yield link
