"""open_in_paraview.py in the real ParaView client: a short avalanche run's own script,
run by ``pvbatch`` under a virtual X server, saves a picture that shows the domain.

Needs ``pvbatch`` and ``xvfb-run`` (Debian: ``apt-get install paraview xvfb``; ``.ci/run``
installs them); skips without them."""

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pft_fem.cli import main

ROOT = Path(__file__).resolve().parents[1]
MISSING = [t for t in ("pvbatch", "xvfb-run") if shutil.which(t) is None]

pytestmark = pytest.mark.skipif(
    bool(MISSING), reason=f"{' and '.join(MISSING)} not installed (Debian: apt-get install "
                          "paraview xvfb)")


def _clean_env(**extra):
    """The environment for ParaView's own Python: none of this venv's Python settings."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("PYTHON") and k not in ("VIRTUAL_ENV", "MPLBACKEND")}
    return {**env, **extra}


def test_open_in_paraview_saves_a_picture(tmp_path):
    from PIL import Image

    out = tmp_path / "run"
    assert main(["run", str(ROOT / "cases" / "solitary_small.toml"), "--out", str(out), "-q",
                 "--set", "time.t_end=2", "--set", "output.plots=false"]) == 0
    picture = tmp_path / "paraview.png"
    for attempt in range(3):  # xvfb-run -a can hand pvbatch a server not yet up (load)
        first = str(100 + (os.getpid() + 97 * attempt) % 800)  # not :99, where all start
        res = subprocess.run(["xvfb-run", "-a", "-n", first, "pvbatch", "open_in_paraview.py"],
                             cwd=out, env=_clean_env(PFT_SCREENSHOT=str(picture)),
                             capture_output=True, text=True, timeout=300)
        if "bad X server connection" not in res.stderr:
            break
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stdout + res.stderr
    img = np.asarray(Image.open(picture).convert("RGB"))
    assert img.shape[:2] == (500, 1600)
    colours = np.unique(img.reshape(-1, 3), axis=0)
    assert len(colours) > 50, f"{len(colours)} colours: a blank picture"
    background = img[0, 0]
    drawn = np.any(img != background, axis=2).mean()
    assert drawn > 0.1, f"only {drawn:.1%} of the picture differs from the background"
