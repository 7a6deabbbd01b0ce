"""A user's own ``urx.Robot`` script works in the environment ur3dq is installed in.

urx 0.11.0's ``urx.Robot`` passes every pose through math3d.  With math3d 4
``getl()`` fails ("'PoseVector' object has no attribute 'tolist'"), and with
math3d 3.x on Python 3.10+ it fails on ``collections.Iterable``.  ur3dq pins
math3d < 4 and installs ``_ur3dq_math3d_compat`` as a start-up hook (a
``.pth``).  These tests run a plain script in a child interpreter of this
environment, one that never imports ur3dq, against the mock controller, and
check what the controller did.
"""

from __future__ import annotations

import json
import os
import site
import subprocess
import sys
import types

import numpy as np
import pytest

from ur3dq.kinematics import fk_batch
from ur3dq.robots import get_robot
from ur3dq.dualquat import dq_to_pose_vector

PTH = "ur3dq-math3d-compat.pth"
ROOT = __import__("pathlib").Path(__file__).resolve().parent.parent

USER_SCRIPT = r"""
import json, sys
import math3d as m3d
import urx

robot = urx.Robot(sys.argv[1])
out = {}
try:
    out["getl"] = robot.getl()
    out["getj"] = robot.getj()
    target = list(out["getl"])
    target[2] += 0.01
    robot.movel(target, acc=0.5, vel=0.1)                      # wait=True: urx polls getl
    out["after_movel"] = robot.getl()
    robot.translate((0.0, 0.005, 0.0), acc=0.5, vel=0.1)
    out["after_translate"] = robot.getl()
    robot.set_tcp(m3d.Transform((0, 0, 0.1, 0, 0, 0)))         # a Transform: uses pose_vector
    out["modules"] = sorted(m for m in ("ur3dq", "math3d", "numpy") if m in sys.modules)
finally:
    robot.close()
print(json.dumps(out))
"""


def _hook_installed() -> bool:
    dirs = site.getsitepackages() + [site.getusersitepackages()]
    return any(os.path.exists(os.path.join(d, PTH)) for d in dirs)


def _run(code, *args, tmp_path, extra_env=None, timeout=60):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "UR3DQ_NO_MATH3D_COMPAT")}
    env.update(extra_env or {})
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def require_install():
    assert _hook_installed(), (
        f"{PTH} is not in this environment's site-packages: install ur3dq into it "
        "(pip install '.[test,plot]', as the README says), not only onto sys.path")


def test_the_environment_resolves_math3d_3(require_install):
    from importlib.metadata import version

    major = int(version("math3d").split(".")[0])
    assert major == 3, f"math3d {version('math3d')}: urx 0.11.0 needs array pose vectors (math3d 3.x)"


def test_users_own_urx_robot_script_reads_and_moves(require_install, make_mock, tmp_path):
    mock = make_mock(joints=[0.0, -1.2, 1.2, -1.57, -1.57, 0.0])    # a working pose, not stretched upright
    proc = _run(USER_SCRIPT, mock.host, tmp_path=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])

    robot = get_robot("UR3")
    start = dq_to_pose_vector(fk_batch(np.array([out["getj"]]), robot))[0]
    np.testing.assert_allclose(out["getl"][:3], start[:3], atol=1e-6)      # getl is the flange pose
    np.testing.assert_allclose(out["after_movel"][:3], start[:3] + [0, 0, 0.01], atol=1e-4)
    np.testing.assert_allclose(out["after_translate"][:3], start[:3] + [0, 0.005, 0.01], atol=1e-4)
    now = dq_to_pose_vector(fk_batch(np.array([mock.joints]), robot))[0]
    np.testing.assert_allclose(now[:3], start[:3] + [0, 0.005, 0.01], atol=1e-4)  # the arm really moved there
    assert any("set_tcp(p[0.0, 0.0, 0.1, 0.0, 0.0, 0.0])" in p for p in mock.programs_on())
    assert "ur3dq" not in out["modules"] and "math3d" in out["modules"]   # the user's script, not ours


def test_without_the_hook_urx_robot_getl_fails_as_users_report(require_install, make_mock, tmp_path):
    # The opt-out shows what the hook mends: the same call, the stale name.
    mock = make_mock()
    code = ("import sys, urx\nr = urx.Robot(sys.argv[1])\n"
            "try:\n    r.getl()\nexcept AttributeError as e:\n    print('AttributeError:', e)\n"
            "finally:\n    r.close()\n")
    proc = _run(code, mock.host, tmp_path=tmp_path, extra_env={"UR3DQ_NO_MATH3D_COMPAT": "1"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "AttributeError: module 'collections' has no attribute 'Iterable'" in proc.stdout


def test_start_up_imports_nothing_and_the_patch_is_local(require_install, tmp_path):
    code = (
        "import sys\n"
        "before = sorted(m for m in ('numpy', 'math3d', 'ur3dq', 'urx') if m in sys.modules)\n"
        "finders = [type(f).__name__ for f in sys.meta_path]\n"
        "import collections, math3d.utils\n"
        "print(before)\n"
        "print('_Math3dUtilsFinder' in finders)\n"
        "print(hasattr(collections, 'Iterable'))\n"
        "print(math3d.utils.collections is collections, math3d.utils.is_sequence([1, 2]))\n"
        "print(any(type(f).__name__ == '_Math3dUtilsFinder' for f in sys.meta_path))\n"
    )
    proc = _run(code, tmp_path=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split("\n")[:5] == [
        "[]",            # start-up imports none of them
        "True",          # the finder waits for math3d.utils
        "False",         # the real collections module is untouched
        "False True",    # math3d.utils has its own mended copy, and works
        "False",         # the finder removed itself after the one import
    ]


def test_patch_mends_only_a_module_that_uses_stdlib_collections():
    import collections
    import collections.abc

    import _ur3dq_math3d_compat as compat

    uses = types.ModuleType("fake_utils")
    uses.collections = collections
    assert compat.patch_math3d_utils(uses) is (not hasattr(collections, "Iterable"))
    assert uses.collections.Iterable is collections.abc.Iterable
    assert uses.collections.OrderedDict is collections.OrderedDict     # the rest of the module is there
    assert not hasattr(collections, "Iterable") or sys.version_info < (3, 10)

    other = types.ModuleType("fake_utils_2")
    other.collections = types.SimpleNamespace()                        # not the stdlib module
    assert compat.patch_math3d_utils(other) is False
    assert not hasattr(other.collections, "Iterable")


def test_opt_out_and_repeat_install_do_nothing(monkeypatch):
    import _ur3dq_math3d_compat as compat

    # a meta path of our own, without the finder the .pth put there at start-up
    monkeypatch.setattr(sys, "meta_path", [f for f in sys.meta_path if not isinstance(f, compat._Math3dUtilsFinder)])
    monkeypatch.setenv(compat.OPT_OUT, "1")
    assert compat.install() is False
    monkeypatch.delenv(compat.OPT_OUT)
    monkeypatch.delitem(sys.modules, compat.TARGET, raising=False)
    first = compat.install()
    assert first is (sys.version_info >= (3, 10))
    assert compat.install() is False                                    # never twice
    assert sum(isinstance(f, compat._Math3dUtilsFinder) for f in sys.meta_path) == int(first)


def test_the_pth_line_is_silent_when_its_module_is_gone(tmp_path):
    # e.g. an editable install whose checkout was deleted: Python must start without an error
    line = (ROOT / PTH).read_text()
    site_dir = tmp_path / "site"
    site_dir.mkdir()
    (site_dir / PTH).write_text(line)
    code = f"import site, sys; site.addsitedir({str(site_dir)!r}); print('started')"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, "-S", "-c", code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "started", proc.stderr
    assert proc.stderr == ""
    # and with the module on the path, the same line installs the finder
    code = (f"import sys; sys.path.insert(0, {str(ROOT)!r}); import site; site.addsitedir({str(site_dir)!r}); "
            "print(any(type(f).__name__ == '_Math3dUtilsFinder' for f in sys.meta_path))")
    proc = subprocess.run([sys.executable, "-S", "-c", code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.stdout.strip() == "True", proc.stderr
