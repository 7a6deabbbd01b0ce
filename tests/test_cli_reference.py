"""The README's command reference and docs/json.md cannot drift from the code."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from e2e_helpers import cli
from ur3dq.cli import COMMANDS
from ur3dq.cli import cli as group
from ur3dq.errors import EXIT_CODES

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
JSON_DOC = ROOT / "docs" / "json.md"
EXAMPLE = ROOT / "poses" / "pick_and_place.ur3dq"


def reference_section():
    text = README.read_text()
    start = text.index("<!-- BEGIN command reference")
    end = text.index("<!-- END command reference -->")
    return text[start:end]


def test_readme_reference_is_what_cog_generates(capsys):
    from cogapp import Cog

    status = Cog().main(["cog", "--check", "--diff", str(README)])
    out = capsys.readouterr()
    assert status == 0, ("README.md's command reference is out of date; regenerate it with `cog -r README.md`.\n"
                         + out.out + out.err)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_has_its_help_in_the_readme(name):
    section = reference_section()
    assert f"### ur3dq {name}\n" in section
    result = CliRunner().invoke(group, [name, "--help"], prog_name="ur3dq", terminal_width=90)
    assert result.exit_code == 0, result.output
    assert result.output.rstrip() in section


def test_readme_reference_has_exit_codes_host_and_completion():
    section = reference_section()
    for code, meaning in EXIT_CODES.items():
        assert re.search(rf"^\s+{code}\s+{re.escape(meaning[:30])}", section, re.M), code
    assert "UR3DQ_HOST" in section
    assert '_UR3DQ_COMPLETE=bash_source ur3dq' in section
    assert "docs/json.md" in section


def test_readme_example_picture_is_committed():
    section = reference_section()
    pictures = re.findall(r"!\[[^\]]*\]\(([^)]+\.png)\)", section)
    assert pictures, "the reference shows an example picture"
    for rel in pictures:
        data = (ROOT / rel).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and 1_000 < len(data) < 300_000


# --------------------------------------------------------------------------
# docs/json.md


def documented_fields():
    """{table name: [field, ...]} from the tables marked ``<!-- fields: NAME -->``."""
    tables = {}
    current = None
    for line in JSON_DOC.read_text().splitlines():
        m = re.match(r"<!-- fields: (\S+) -->", line.strip())
        if m:
            current = tables.setdefault(m.group(1), [])
            continue
        if current is not None:
            row = re.match(r"\|\s*`([^`]+)`\s*\|", line)
            if row:
                current.append(row.group(1))
            elif not line.startswith("|"):
                current = None
    return tables


def test_json_doc_lists_each_field_once():
    tables = documented_fields()
    assert {"check", "check.poses", "status", "show", "show.poses", "show-solutions",
            "show-solutions.solutions"} <= set(tables)
    for name, fields in tables.items():
        assert fields and len(fields) == len(set(fields)), name


def _same_keys(obj, fields, name):
    assert set(obj) == set(fields), f"{name}: undocumented {set(obj) - set(fields)}, missing {set(fields) - set(obj)}"


def test_check_json_matches_the_doc():
    tables = documented_fields()
    data = cli("check", EXAMPLE, "--json").json()
    _same_keys(data, tables["check"], "check")
    for pose in data["poses"]:
        _same_keys(pose, tables["check.poses"], "check.poses")


def test_status_json_matches_the_doc(make_mock):
    mock = make_mock()
    data = cli("--host", mock.host, "status", "--json").json()
    _same_keys(data, documented_fields()["status"], "status")


def test_show_json_matches_the_doc(tmp_path):
    tables = documented_fields()
    data = cli("show", EXAMPLE, "-o", tmp_path / "a.png", "--size", "320x240", "--json").json()
    _same_keys(data, tables["show"], "show")
    for pose in data["poses"]:
        _same_keys(pose, tables["show.poses"], "show.poses")
        assert set(pose["screen_px"]) == {"base", "flange", "tool"}
    data = cli("show", EXAMPLE, "--solutions", "pick", "-o", tmp_path / "b.png", "--size", "320x240",
               "--json").json()
    _same_keys(data, tables["show-solutions"], "show-solutions")
    for sol in data["solutions"]:
        _same_keys(sol, tables["show-solutions.solutions"], "show-solutions.solutions")
