"""The ``ur3dq`` command line: a thin click layer over the library.

Each command lives in its own module of this package and is imported only
when it runs, so ``ur3dq --help`` stays fast (numpy, urx and matplotlib are
loaded lazily).  Behaviour lives in the library (``ur3dq.kinematics``,
``ur3dq.posefile``, ``ur3dq.link``, ``ur3dq.runner``, ``ur3dq.mock``); the
commands parse options, call it, and render the result with rich (people)
or JSON on stdout (scripts, ``--json``).

Errors reach the user as one sentence on stderr with the exit code of
``ur3dq.errors`` (no traceback unless ``-v``).
"""

from __future__ import annotations

import _thread
import importlib
import os
import sys
import threading
from dataclasses import dataclass, field

import click

from ur3dq.errors import EXIT_CODES, EXIT_INTERRUPTED, EXIT_USAGE, UR3DQError

#: command name -> ("module:function" relative to ur3dq.cli, one-line summary).
#: The summaries are listed by ``ur3dq --help`` without importing the
#: commands; a test checks each equals its command's own ``short_help``.
COMMANDS = {
    "record": ("robot:record", "Record poses from the robot into a pose file."),
    "run": ("robot:run", "Play a pose file back: solve IK for every pose, then movej."),
    "check": ("offline:check", "Validate and solve every pose of a file offline."),
    "export": ("export:export", "Write a pose file as one standalone URScript program."),
    "fk": ("kin:fk", "Forward kinematics: joint angles to the flange pose."),
    "ik": ("kin:ik", "Inverse kinematics: a dual quaternion to every joint solution."),
    "convert": ("convert:convert", "Convert a UR pose vector to a dual quaternion, or back."),
    "sim": ("sim:sim", "Run the mock UR controller in the foreground."),
    "status": ("status:status", "Show the robot's mode, safety state, joints and pose."),
    "show": ("offline:show", "Draw the arm at each pose of a file (PNG, SVG or PDF)."),
    "transform": ("transform:transform", "Move a whole taught path by one rigid motion (fixture moved)."),
}

_EXIT_TABLE = "\n".join(f"  {code:<4} {text}" for code, text in EXIT_CODES.items())

EPILOG = f"""\b
Exit codes:
{_EXIT_TABLE}

\b
Environment:
  UR3DQ_HOST  the controller's address when --host is not given
"""


@dataclass
class Session:
    """What the global options say, handed to every command as ``ctx.obj``.

    The options may stand before or after the command name
    (``ur3dq --sim status`` and ``ur3dq status --sim``); each one given is
    merged in with :meth:`give`, in any order, with the same result.
    """

    host: str | None = None
    sim: bool = False
    robot: str = "UR3"
    verbose: bool = False
    sim_options: dict = field(default_factory=dict)
    #: the host came only from UR3DQ_HOST (an explicit --sim overrides it)
    host_from_env: bool = False
    #: --robot was given (otherwise a pose file or the controller decides the model)
    robot_given: bool = False

    def give(self, *, host=None, host_from_env=False, sim=False, robot=None, verbose=False):
        """Merge options that were given; an explicit ``--sim`` wins over a host from ``UR3DQ_HOST``.

        >>> s = Session(); s.give(host="10.0.0.5", host_from_env=True); s.give(sim=True); (s.host, s.sim)
        (None, True)
        >>> s = Session(); s.give(sim=True); s.give(host="10.0.0.5"); (s.host, s.sim)
        ('10.0.0.5', True)
        """
        if host is not None and not (host_from_env and self.host is not None and not self.host_from_env):
            self.host, self.host_from_env = host, host_from_env
        if sim:
            self.sim = True
        if robot is not None:
            self.robot, self.robot_given = robot, True
        if verbose:
            self.verbose = True
        if self.sim and self.host_from_env:
            self.host, self.host_from_env = None, False


def explicit_robot(ctx):
    """The --robot model when the user gave it (before or after the command name), else None."""
    session = ctx.find_object(Session)
    return session.robot if session is not None and session.robot_given else None


def _give_option(key):
    def callback(ctx, param, value):
        session = ctx.ensure_object(Session)     # the group's callbacks create it before any command parses
        if value is None or value is False:
            return value
        if key == "host":
            source = ctx.get_parameter_source(param.name)
            session.give(host=value, host_from_env=source == click.core.ParameterSource.ENVIRONMENT)
        else:
            session.give(**{key: value})
        return value
    return callback


def global_options(group=False):
    """The options that may stand before or after any command name, as click options.

    The group takes them (``group=True``: ``--host`` also reads
    ``UR3DQ_HOST``), and :class:`LazyGroup` adds them to every command;
    each merges its value into the :class:`Session` (``ctx.obj``).
    """
    where = "" if group else "; also before the command name"
    return [
        click.Option(["--host"], envvar="UR3DQ_HOST" if group else None, metavar="HOST", expose_value=False,
                     callback=_give_option("host"),
                     help="The controller's IP address or host name, without a port (or set UR3DQ_HOST)" + where
                          + "."),
        click.Option(["--sim"], is_flag=True, default=False, expose_value=False, callback=_give_option("sim"),
                     help="Start the bundled mock controller in-process on a free loopback address and use it; "
                          "wins over UR3DQ_HOST" + where + "."),
        click.Option(["--robot"], default=None, metavar="MODEL", expose_value=False, callback=_give_option("robot"),
                     help="Robot model: UR3, UR5, UR10, UR3e, UR5e, UR10e, UR16e.  Connected, the default is the "
                          "model the controller reports, and a different one is refused; offline it is UR3"
                          + where + "."),
        click.Option(["-v", "--verbose"], is_flag=True, default=False, expose_value=False,
                     callback=_give_option("verbose"), help="Show tracebacks and debug messages" + where + "."),
    ]


class LazyGroup(click.Group):
    """A group whose commands are imported on first use and all take the global options."""

    def list_commands(self, ctx):
        return list(COMMANDS)

    def get_command(self, ctx, name):
        entry = COMMANDS.get(name)
        if entry is None:
            return None
        module_name, attr = entry[0].split(":")
        module = importlib.import_module(f"ur3dq.cli.{module_name}")
        command = getattr(module, attr)
        if not getattr(command, "_ur3dq_global_options", False):
            command.params.extend(global_options())
            command._ur3dq_global_options = True
        return command

    def resolve_command(self, ctx, args):
        name = click.utils.make_str(args[0]) if args else None
        if name is not None and name not in COMMANDS and not name.startswith("-"):
            import difflib

            close = difflib.get_close_matches(name, list(COMMANDS), n=1, cutoff=0.6)
            hint = f" Did you mean '{close[0]}'?" if close else f" Commands: {', '.join(COMMANDS)}."
            ctx.fail(f"No such command '{name}'.{hint}")
        return super().resolve_command(ctx, args)

    def format_commands(self, ctx, formatter):
        rows = [(name, summary) for name, (_, summary) in COMMANDS.items()]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(cls=LazyGroup, epilog=EPILOG, context_settings={"help_option_names": ["-h", "--help"]},
             params=global_options(group=True))
@click.version_option(package_name="ur3dq")
@click.pass_context
def cli(ctx):
    """Record Universal Robots poses as dual quaternions and play them back.

    Poses are unit dual quaternions of the flange (or TCP) in the robot's
    base frame, stored in plain text files; playback solves inverse
    kinematics in closed form and moves with movej.

    --host, --sim, --robot and -v may also stand after the command name.
    """
    ctx.ensure_object(Session)


def _interrupt_once(signum, frame):
    """SIGINT handler: the first Ctrl-C raises KeyboardInterrupt, later ones are ignored.

    People press Ctrl-C several times; a second KeyboardInterrupt could
    land inside the ``stopj`` that the first one triggered, or in the
    interpreter's shutdown (a traceback, exit -2 instead of 130).  Every
    wait on the way out has a timeout, so ignoring them cannot hang.  A
    Ctrl-C that lands in code exec'd from a string is delivered again
    5 ms later (see the comment inside).
    """
    import signal

    global _deferred
    if _deferred < _MAX_DEFERRALS and _inside_text_exec(frame):
        # CPython (3.11) marks a KeyboardInterrupt that leaves code run by exec()/eval() of a string
        # as unhandled even when ur3dq catches it later, and the process then ends by SIGINT (exit -2,
        # not 130).  dataclasses and namedtuple build their methods that way, so a Ctrl-C during a
        # lazy import (rich's tables) hit it.  Deliver the interrupt a moment later, outside.
        _deferred += 1
        timer = threading.Timer(_DEFER_S, _thread.interrupt_main)
        timer.daemon = True
        timer.start()
        return
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


#: A Ctrl-C that lands in exec'd text is delivered again after this [s], at most this many times
#: (code that runs long inside exec'd text is interrupted there all the same).
_DEFER_S = 0.005
_MAX_DEFERRALS = 40
_deferred = 0


def _inside_text_exec(frame):
    """Whether ``frame`` or a caller runs code compiled from a string by exec()/eval() (``<string>``)."""
    while frame is not None:
        if frame.f_code.co_filename == "<string>":
            return True
        frame = frame.f_back
    return False


def _install_interrupt_once():
    """Install :func:`_interrupt_once` (main thread only); returns the previous handler or None."""
    import signal

    try:
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            return signal.signal(signal.SIGINT, _interrupt_once)
    except ValueError:      # not the main thread
        pass
    return None


def main(argv=None):
    """Entry point of the ``ur3dq`` script: run the CLI, map errors to exit codes."""
    import signal

    args = sys.argv[1:] if argv is None else list(argv)
    verbose = "-v" in args or "--verbose" in args or bool(os.environ.get("UR3DQ_DEBUG"))
    hide_debug = _show_debug_messages() if verbose else None
    previous = _install_interrupt_once()
    try:
        _main(args, verbose)
    finally:
        if hide_debug is not None:
            hide_debug()
        # in-process callers (tests, scripts) get their handler back; the console
        # script keeps it (Ctrl-C after the first is ignored) until the process ends
        if previous is not None and argv is not None:
            signal.signal(signal.SIGINT, previous)


def _show_debug_messages():
    """``-v``: ur3dq's debug messages (what was sent, what was held back and why) go to stderr, timed.

    Returns the function that takes them away again (an in-process caller gets its logging back).
    """
    import logging

    logger = logging.getLogger("ur3dq")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("debug %(relativeCreated)8.1f ms %(name)s: %(message)s"))
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)

    def hide():
        logger.removeHandler(handler)
        logger.setLevel(level)

    return hide


def _main(args, verbose):
    try:
        rv = cli.main(args=args, prog_name="ur3dq", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("Interrupted.", err=True)
        sys.exit(EXIT_INTERRUPTED)
    except click.ClickException as exc:
        exc.show()
        sys.exit(EXIT_USAGE if exc.exit_code == 2 else exc.exit_code)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except UR3DQError as exc:
        if verbose:
            import traceback

            traceback.print_exc()
        click.echo(f"Error: {exc}", err=True)
        for problem in getattr(exc, "problems", [])[1:]:   # PoseFileError: list every problem
            click.echo(f"  {problem}", err=True)
        sys.exit(exc.exit_code)
    except KeyboardInterrupt:
        click.echo("Interrupted.", err=True)
        sys.exit(EXIT_INTERRUPTED)
    except Exception as exc:  # a bug of ours: still one sentence unless -v
        if verbose:
            raise
        click.echo(f"Error: unexpected {type(exc).__name__}: {exc} (run with -v for the traceback).", err=True)
        sys.exit(1)
    sys.exit(rv if isinstance(rv, int) else 0)
