"""The git commit of a clone (standard library only: ``setup.py`` loads this file at
build time, before the package's dependencies exist).

:func:`commit_of` reads a clone's commit; ``setup.py`` writes it into the built
package as ``pft_fem/_build_info.py`` (:func:`build_info_text`), so that a
non-editable install from a clone (``pip install .``) still knows the commit it
was built from (:func:`pft_fem.app.provenance.versions`).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

__all__ = ["commit_of", "build_info_text", "BUILD_INFO"]

#: the module ``setup.py`` writes into the built package
BUILD_INFO = "_build_info.py"


def commit_of(folder) -> tuple:
    """``(commit, dirty)`` of the git clone whose top folder is ``folder`` (``dirty``:
    tracked files differ from the commit), or ``(None, None)``: not a clone, or no
    git."""
    folder = Path(folder)
    if not (folder / ".git").exists():
        return None, None
    try:
        head = subprocess.run(["git", "-C", str(folder), "rev-parse", "HEAD"],
                              capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return None, None
        # (no optional locks: a read-only status must not take index.lock, which a
        # status killed by the timeout would leave behind)
        st = subprocess.run(["git", "--no-optional-locks", "-C", str(folder), "status",
                             "--porcelain", "--untracked-files=no"], capture_output=True,
                            text=True, timeout=10)
        return head.stdout.strip(), bool(st.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return None, None


def build_info_text(folder) -> str | None:
    """The text of ``_build_info.py`` for a package built from the clone ``folder``
    (None if ``folder`` is not a clone)."""
    commit, dirty = commit_of(folder)
    if commit is None:
        return None
    return ('"""Written by setup.py when this package was built: the git commit of the '
            'clone it was\nbuilt from."""\n\n'
            f"GIT_COMMIT = {commit!r}\nGIT_DIRTY = {dirty!r}\nBUILT_FROM = {str(folder)!r}\n")
