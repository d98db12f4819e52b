"""Build hook: ship the top-level ``robots/`` and ``scenarios/`` folders inside the wheel.

The repository keeps ``robots/`` and ``scenarios/`` at the top level (DESIGN.md §1). When a wheel is
built they are copied to ``coopsim/data/`` so an installed coopsim finds them too; see
``coopsim.resources`` for the lookup order.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).parent.resolve()
DATA_DIRS = ("robots", "scenarios")


class BuildPyWithData(build_py):
    def run(self) -> None:
        super().run()
        for name in DATA_DIRS:
            src = ROOT / name
            if not src.is_dir():
                continue
            dst = Path(self.build_lib) / "coopsim" / "data" / name
            if dst.exists():
                shutil.rmtree(dst)
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


setup(cmdclass={"build_py": BuildPyWithData})
