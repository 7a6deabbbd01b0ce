"""The README's promises: its first code block and its Python example work."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")


def code_blocks(lang):
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


#: Each set-up line first makes and enters a virtual environment, so that it
#: works on a system Python that refuses ``pip install`` (PEP 668).
VENV = "python3 -m venv .venv && . .venv/bin/activate && "
TEST_COMMAND = "pip install '.[test,plot]' && pytest"


def first_block():
    return re.search(r"```\w*\n(.*?)```", README, flags=re.S).group(1).strip().splitlines()


def test_first_code_block_holds_the_two_setup_commands():
    first = first_block()
    assert len(first) == 2, first
    assert first[0].startswith(VENV + "pip install . && ur3dq run poses/"), first[0]
    assert "--sim" in first[0] and "--yes" in first[0]
    # the second line makes the venv too, so it also works alone in a fresh clone
    assert first[1] == VENV + TEST_COMMAND
    example = first[0].split("ur3dq run ", 1)[1].split()[0]
    assert (ROOT / example).is_file(), f"the README's example {example} is missing"


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    readme_test_command = first_block()[1].split(" && . .venv/bin/activate && ", 1)[1]
    assert readme_test_command == TEST_COMMAND
    assert TEST_COMMAND in ci
    # in a virtual environment of its own, activated before the install
    assert ci.index("python3 -m venv .venv-ci") < ci.index(". .venv-ci/bin/activate") < ci.index(TEST_COMMAND)


@pytest.mark.timeout(120)
def test_python_example_runs_and_records_then_replays(tmp_path):
    (block,) = [b for b in code_blocks("python") if "import ur3dq" in b]
    done = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, capture_output=True,
                          text=True, timeout=110)
    assert done.returncode == 0, done.stderr
    lines = [line for line in (tmp_path / "taught.ur3dq").read_text().splitlines() if not line.startswith("#")]
    assert len(lines) == 1 and lines[0].split()[0] == "p1"
    # the last printed line is the replayed pose and its position error [mm]
    name, error_mm = done.stdout.strip().splitlines()[-1].split()
    assert name == "p1" and float(error_mm) < 0.1


@pytest.mark.timeout(120)
def test_own_urx_robot_example_runs_against_the_simulator(make_mock, tmp_path):
    # The README's urx.Robot example, as written, with the mock's address for
    # the simulator's default one (tests bind an address of their own).
    (block,) = [b for b in code_blocks("python") if "urx.Robot(" in b]
    assert '"127.0.0.1"' in block
    mock = make_mock()
    script = block.replace('"127.0.0.1"', repr(mock.host)) + "\nprint(pose)\n"
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                          text=True, timeout=110)
    assert done.returncode == 0, done.stderr[-2000:]
    pose = [float(v) for v in done.stdout.strip().splitlines()[-1].strip("[]").split(",")]
    assert len(pose) == 6
    programs = [p for p in mock.programs_on() if p.startswith("movel(")]
    assert len(programs) == 1, mock.programs_on()
    assert mock.wait_for(lambda: not mock.program_running, timeout=10)
    import numpy as np
    from ur3dq.dualquat import dq_to_pose_vector
    from ur3dq.kinematics import fk_batch
    from ur3dq.robots import get_robot

    now = dq_to_pose_vector(fk_batch(np.array([mock.joints]), get_robot("UR3")))[0]
    np.testing.assert_allclose(now[:3], np.array(pose[:3]) - [0, 0, 0.01], atol=1e-4)   # 1 cm down


@pytest.mark.timeout(120)
def test_segment_check_example_prints_what_the_readme_says(tmp_path):
    (block,) = [b for b in code_blocks("python") if "check_segment(" in b]
    done = subprocess.run([sys.executable, "-c", block], cwd=tmp_path, capture_output=True, text=True, timeout=110)
    assert done.returncode == 0, done.stderr
    first, second = done.stdout.strip().splitlines()
    said = re.search(r"It prints `(.*?)`", README, flags=re.S).group(1)
    def words(text):                                # numpy pads the printed array: "[0.   0.06 … 0.  ]"
        return " ".join(text.replace("[", "[ ").replace("]", " ]").split())
    assert words(first) == words(said)
    closest, max_speed = second.rsplit(" ", 1)
    degrees, where = (float(v) for v in closest.strip("()").split(","))
    assert round(degrees) == 88 and round(100 * where) == 22 and max_speed == "inf"
