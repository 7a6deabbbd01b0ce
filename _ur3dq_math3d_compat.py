"""Let a user's own ``urx.Robot`` script work beside ur3dq on Python 3.10+.

urx 0.11.0, the last release of urx, is written against math3d 3.x, where a
pose vector is a numpy array.  math3d 4 made it an object without
``tolist()`` or iteration, which breaks ``urx.Robot.getl()``, ``movel()``,
``translate()``, ``set_tcp(Transform)`` and every other call that passes a
pose through math3d (python-urx issue 117).  ur3dq therefore requires
``math3d>=3.4.1,<4``.  math3d 3.x in turn tests for sequences with
``collections.Iterable``, an alias that Python 3.10 removed (it lives in
``collections.abc``), so on Python 3.10+ the same calls fail there with
``module 'collections' has no attribute 'Iterable'``.

This module mends exactly that one name, and only for math3d:

* ur3dq's wheel installs ``ur3dq-math3d-compat.pth`` into site-packages, and
  Python runs its one line at start-up: ``install()`` below.  The line does
  nothing when this module cannot be imported (a checkout installed with
  ``pip install -e`` and then deleted), so Python never starts with an error.
* ``install()`` puts a finder on ``sys.meta_path`` that does nothing until
  ``math3d.utils`` is first imported.  Nothing else is imported at start-up
  (no numpy, no math3d, no ur3dq, not even ``collections``): it costs about
  0.3 ms per interpreter start.
* When ``math3d.utils`` has been executed, its module-level name
  ``collections`` is replaced by a copy of the ``collections`` module that
  also has ``Iterable = collections.abc.Iterable``.  The real ``collections``
  module, and every other module, are not touched.  The finder then removes
  itself.
* It does nothing on a Python that still has ``collections.Iterable``, nor on
  a math3d whose ``utils`` does not use the stdlib ``collections`` module
  under that name, nor when the environment variable
  ``UR3DQ_NO_MATH3D_COMPAT`` is set (to any non-empty value).

This is a top-level module (not part of the ``ur3dq`` package) so that
start-up never imports ``ur3dq`` itself.
"""

import os
import sys

__all__ = ["install", "patch_math3d_utils", "TARGET", "OPT_OUT"]

TARGET = "math3d.utils"
OPT_OUT = "UR3DQ_NO_MATH3D_COMPAT"


def patch_math3d_utils(module):
    """Give ``module`` (an executed ``math3d.utils``) a ``collections`` with ``Iterable``.

    Returns True when the module was changed, False when there was nothing to
    do (the alias exists, or the module does not use ``collections``).
    """
    import collections
    import collections.abc
    import types

    if hasattr(collections, "Iterable"):
        return False
    if getattr(module, "collections", None) is not collections:
        return False
    mended = types.ModuleType("collections", collections.__doc__)
    mended.__dict__.update(collections.__dict__)
    mended.Iterable = collections.abc.Iterable
    module.collections = mended
    return True


class _Math3dUtilsFinder:
    """Meta-path finder that wraps the loading of ``math3d.utils`` once."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != TARGET:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                break
        else:
            return None
        self.remove()
        loader = spec.loader
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        exec_module = loader.exec_module

        def exec_and_patch(module):
            exec_module(module)
            patch_math3d_utils(module)

        loader.exec_module = exec_and_patch  # this loader instance serves this one module
        return spec

    def remove(self):
        try:
            sys.meta_path.remove(self)
        except ValueError:
            pass


def install():
    """Put the finder on ``sys.meta_path`` (called from the ``.pth`` at start-up).

    Returns True when it was installed.  Never raises: a start-up hook must
    not stop the interpreter.
    """
    try:
        if os.environ.get(OPT_OUT):
            return False
        if sys.version_info < (3, 10):  # collections.Iterable still exists there
            return False
        if TARGET in sys.modules or any(isinstance(f, _Math3dUtilsFinder) for f in sys.meta_path):
            return False
        sys.meta_path.insert(0, _Math3dUtilsFinder())
        return True
    except Exception:  # pragma: no cover - defensive, see docstring
        return False
