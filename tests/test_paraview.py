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


def _pvbatch_picture(out, picture):
    """Run the folder's open_in_paraview.py in pvbatch; the picture as an RGB array."""
    from PIL import Image

    for attempt in range(3):  # xvfb-run -a can hand pvbatch a server not yet up (load)
        first = str(100 + (os.getpid() + 97 * attempt) % 800)  # not :99, where all start
        res = subprocess.run(["xvfb-run", "-a", "-n", first, "pvbatch", "open_in_paraview.py"],
                             cwd=out, env=_clean_env(PFT_SCREENSHOT=str(picture)),
                             capture_output=True, text=True, timeout=300)
        if "bad X server connection" not in res.stderr:
            break
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stdout + res.stderr
    return np.asarray(Image.open(picture).convert("RGB"))


def _shows_something(img):
    colours = np.unique(img.reshape(-1, 3), axis=0)
    assert len(colours) > 50, f"{len(colours)} colours: a blank picture"
    background = img[0, 0]
    drawn = np.any(img != background, axis=2).mean()
    assert drawn > 0.1, f"only {drawn:.1%} of the picture differs from the background"


def test_open_in_paraview_saves_a_picture(tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(ROOT / "cases" / "solitary_small.toml"), "--out", str(out), "-q",
                 "--set", "time.t_end=2", "--set", "output.plots=false"]) == 0
    img = _pvbatch_picture(out, tmp_path / "paraview.png")
    assert img.shape[:2] == (500, 1600)
    _shows_something(img)


@pytest.mark.slow  # 6 s
def test_a_3d_runs_script_saves_a_picture_of_its_surface(tmp_path):
    """The avalanche3d kind's own script: the layer and its surface series load (the
    hexahedra and quadrilaterals of the VTU files) and the surface is drawn."""
    out = tmp_path / "run3d"
    assert main(["run", str(ROOT / "cases" / "solitary_3d_32deg.toml"), "--out", str(out),
                 "-q", "--set", "avalanche.L=40", "--set", "avalanche.Nx=20", "--set",
                 "avalanche.Nz=4", "--set", 'avalanche.x_grading="uniform"', "--set",
                 "width.W=12", "--set", "width.Ny=6", "--set", "width.half_width=5", "--set",
                 "bump.center=12", "--set", "bump.width=5", "--set", "bump.height=4",
                 "--set", "time.t_end=2", "--set", "output.interval=2", "--set",
                 "output.plots=false"]) == 0
    img = _pvbatch_picture(out, tmp_path / "paraview3d.png")
    assert img.shape[:2] == (700, 1400)
    _shows_something(img)
