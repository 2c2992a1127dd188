"""Build hook (the project's metadata is in pyproject.toml): a package built from a git
clone records the clone's commit in ``pft_fem/_build_info.py``, so that a non-editable
install (``pip install .``) writes it into every run's ``provenance.toml``.  An editable
install reads the clone itself at run time and gets no such file."""

import importlib.util
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

HERE = Path(__file__).resolve().parent


def _gitinfo():
    """``pft_fem/buildinfo.py``, loaded by path (the package's dependencies may be absent)."""
    spec = importlib.util.spec_from_file_location("_pft_gitinfo", HERE / "pft_fem" / "buildinfo.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _write_build_info(package_dir):
    g = _gitinfo()
    text = g.build_info_text(HERE)
    if text is not None:  # not a clone (e.g. an unpacked sdist): keep the sdist's file
        (Path(package_dir) / g.BUILD_INFO).write_text(text)


class BuildPy(build_py):
    def run(self):
        super().run()
        if not getattr(self, "editable_mode", False):
            _write_build_info(Path(self.build_lib) / "pft_fem")


class SDist(sdist):
    def make_release_tree(self, base_dir, files):
        super().make_release_tree(base_dir, files)
        _write_build_info(Path(base_dir) / "pft_fem")


setup(cmdclass={"build_py": BuildPy, "sdist": SDist})
