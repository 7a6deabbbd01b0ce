"""Every command has help; ``ur3dq --help`` shows exit codes and UR3DQ_HOST and loads no heavy module."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from ur3dq.cli import COMMANDS
from ur3dq.cli import cli as group
from ur3dq.errors import EXIT_CODES

ROOT = Path(__file__).resolve().parent.parent

#: Commands that print results, so take --json (design.md, "Command line").
RESULT_COMMANDS = ("record", "run", "check", "fk", "ik", "status", "show")


def command(name):
    ctx = click.Context(group)
    cmd = group.get_command(ctx, name)
    assert cmd is not None, name
    return cmd


def test_group_help_lists_commands_exit_codes_and_host():
    result = CliRunner().invoke(group, ["--help"], prog_name="ur3dq")
    assert result.exit_code == 0
    out = result.output
    for name, (_, summary) in COMMANDS.items():
        assert name in out and summary[:40] in " ".join(out.split())
    assert "Exit codes:" in out
    for code, meaning in EXIT_CODES.items():
        assert any(line.split()[:1] == [str(code)] and meaning[:25] in line for line in out.splitlines()), code
    assert "UR3DQ_HOST" in out
    assert CliRunner().invoke(group, ["-h"], prog_name="ur3dq").output == out


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_has_help(name):
    cmd = command(name)
    assert cmd.help and len(cmd.help.strip()) > 40, f"{name} needs a help text"
    assert cmd.short_help == COMMANDS[name][1], "COMMANDS' summary must equal the command's short_help"
    result = CliRunner().invoke(group, [name, "-h"], prog_name="ur3dq")
    assert result.exit_code == 0 and f"Usage: ur3dq {name}" in result.output
    for param in cmd.params:
        if isinstance(param, click.Option) and not param.hidden:
            assert param.help, f"{name} {param.opts[0]} has no help text"


@pytest.mark.parametrize("name", list(COMMANDS))
def test_short_flags_are_unique(name):
    flags = [opt for p in command(name).params for opt in getattr(p, "opts", []) + getattr(p, "secondary_opts", [])
             if opt.startswith("-") and not opt.startswith("--")]
    assert len(flags) == len(set(flags)), flags
    assert "-h" not in flags                                   # -h is help everywhere


@pytest.mark.parametrize("name", RESULT_COMMANDS)
def test_result_commands_take_json(name):
    opts = [opt for p in command(name).params for opt in getattr(p, "opts", [])]
    assert "--json" in opts


def _loaded_after(args):
    code = ("import sys\nfrom ur3dq.cli import main\n"
            "try:\n    main(sys.argv[1:])\nexcept SystemExit as e:\n    code = e.code\n"
            "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'numpy', 'urx', 'matplotlib', 'math3d', 'rich'})\n"
            "print('LOADED', ','.join(heavy) or '-', code, file=sys.stderr)\n")
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    line = [x for x in proc.stderr.splitlines() if x.startswith("LOADED")]
    assert line, proc.stderr
    _, heavy, code = line[-1].split()
    return heavy, code


def test_group_help_imports_nothing_heavy():
    heavy, code = _loaded_after(["--help"])
    assert (heavy, code) == ("-", "0")


@pytest.mark.parametrize("name", ["check", "show", "status"])
def test_my_commands_help_imports_nothing_heavy(name):
    heavy, code = _loaded_after([name, "--help"])
    assert (heavy, code) == ("-", "0")
