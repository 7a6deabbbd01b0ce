"""Build hook: ship ``ur3dq-math3d-compat.pth`` at the top of site-packages.

Everything else about the package is in pyproject.toml.  The ``.pth`` runs
``_ur3dq_math3d_compat.install()`` at interpreter start-up so that a user's
own ``urx.Robot`` script works beside ur3dq on Python 3.10+; the module's
docstring says what it changes (one name, for math3d only) and how to turn
it off.  setuptools has no declarative way to put a file at the wheel's top
level, hence this small command.  Also the optional C extension
``_ur3dq_calik`` (src/_ur3dq_calik.c), the kernel of the calibrated IK.
"""

import os

from setuptools import Extension, setup
from setuptools.command.build_py import build_py

PTH = "ur3dq-math3d-compat.pth"


class build_py_with_pth(build_py):
    """``build_py`` that also copies the start-up ``.pth`` into the build."""

    def run(self):
        super().run()
        self.copy_file(PTH, os.path.join(self.build_lib, PTH), preserve_mode=0)
        if getattr(self, "editable_mode", False):
            # An editable wheel (pip install -e) is made of what lands in the
            # install directory, not of build_lib: put the hook there too.
            install_lib = self.get_finalized_command("install").install_lib
            self.copy_file(PTH, os.path.join(install_lib, PTH), preserve_mode=0)

    def get_outputs(self, include_bytecode=1):
        return super().get_outputs(include_bytecode) + [os.path.join(self.build_lib, PTH)]


# The compiled kernel of the calibrated IK (ur3dq.calibrated_kernel): a top-level module, so that it is
# importable both from an installed package and beside a checkout.  Optional: without a compiler the
# install still works and ur3dq.calibrated uses its numpy path.
CALIK = Extension("_ur3dq_calik", sources=["src/_ur3dq_calik.c"], extra_compile_args=["-O3", "-std=c99", "-pthread"],
                  extra_link_args=["-pthread"], libraries=["m"], optional=True)

setup(cmdclass={"build_py": build_py_with_pth}, ext_modules=[CALIK])
