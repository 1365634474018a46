"""Build hook: ship ``sb3_qtopt.pth`` into site-packages (everything else lives in setup.cfg).

The .pth file makes ``python -m rl_zoo3.train --algo qtopt`` and ``gym.make("Excavation-v0")`` work
without a wrapper script: it imports a tiny start-up hook (``_sb3_qtopt_autoload``) that registers
QtOpt with the RL Zoo and Excavation-v0 with Gymnasium when those packages are imported
(see ``sb3_qtopt/zoo.py``). setuptools has no declarative way to install a top-level .pth file,
hence these two overrides: one for regular wheels, one for editable installs (``pip install -e .``).
"""

import os
import shutil

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.editable_wheel import editable_wheel

PTH_FILE = "sb3_qtopt.pth"
HERE = os.path.dirname(os.path.abspath(__file__))


class BuildPyWithPth(build_py):
    def run(self) -> None:
        super().run()
        if not self.editable_mode:
            self.mkpath(self.build_lib)
            shutil.copyfile(os.path.join(HERE, PTH_FILE), os.path.join(self.build_lib, PTH_FILE))

    def get_outputs(self, include_bytecode: bool = True) -> list:
        outputs = super().get_outputs(include_bytecode)
        return outputs if self.editable_mode else [*outputs, os.path.join(self.build_lib, PTH_FILE)]


class EditableWheelWithPth(editable_wheel):
    def _run_build_commands(self, dist_name, unpacked_wheel, build_lib, tmp_dir):  # type: ignore[no-untyped-def]
        result = super()._run_build_commands(dist_name, unpacked_wheel, build_lib, tmp_dir)
        # Files at the root of the unpacked wheel land in site-packages.
        shutil.copyfile(os.path.join(HERE, PTH_FILE), os.path.join(unpacked_wheel, PTH_FILE))
        return result


setup(cmdclass={"build_py": BuildPyWithPth, "editable_wheel": EditableWheelWithPth})
