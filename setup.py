"""Build hook: a wheel carries the shipped data (policy cards, suites, configs, recipes) inside the package, under
`mavland/data/`, where `mavland.resources` finds it. The folders stay at the top of the tree in a checkout (an
editable install reads them there), so the copy is made only for a real build. Everything else is in pyproject.toml."""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

DATA_DIRS = ("policies", "suites", "configs", "recipes")  # mavland.resources.KINDS
HERE = Path(__file__).resolve().parent


class BuildPyWithData(build_py):
    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        dest = Path(self.build_lib) / "mavland" / "data"
        for name in DATA_DIRS:
            src = HERE / name
            if not src.is_dir():
                raise SystemExit(f"setup.py: {src} is missing; a wheel without its {name} would not run")
            shutil.rmtree(dest / name, ignore_errors=True)
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


setup(cmdclass={"build_py": BuildPyWithData})
