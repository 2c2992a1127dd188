"""Every snippet of the README runs as pasted.

* Python blocks are pasted into the interactive prompt (``python -i``, which parses as
  the prompt does: a compound statement ends at a blank line) in an empty folder
  elsewhere: no error, from any folder.
* Shell blocks: every ``pft`` command parses (the CLI's own parser), names files that
  exist in the clone, and runs as written, from a folder holding ``cases/`` of the
  clone, when it takes seconds (the kinds and cases in ``RUN``); the commands that take
  minutes (the paper's avalanches, sweeps, the full reproduction, benchmarks) are
  checked without running.  The install lines are those of ``.ci/run``.
"""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from pft_fem.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
PYPROJECT = (ROOT / "pyproject.toml").read_text()  # (its pytest markers)
BLOCKS = re.findall(r"^```(\w+)\n(.*?)^```", README, flags=re.S | re.M)
# the user guide's snippets are held to the same standard (its commands are parsed and
# its Python is pasted; only the README's fast commands are run)
GUIDE = [b for p in sorted((ROOT / "docs" / "guide").glob("*.md"))
         for b in re.findall(r"^```(\w+)\n(.*?)^```", p.read_text(), flags=re.S | re.M)]
PYTHON = [code for lang, code in BLOCKS + GUIDE if lang == "python"]
SHELL = [code for lang, code in BLOCKS if lang == "bash"]
GUIDE_SHELL = [code for lang, code in GUIDE if lang == "bash"]

# shell commands run by this test: fast kinds, the small avalanche, the listings
RUN_KINDS = {"steady", "stability", "flow_rule", "calibrate"}
RUN_CASES = {"cases/solitary_small.toml"}
# cases of those kinds that take minutes (the neutral curves of four materials: 2 min;
# the joint fits, whose wave tables take 3-11 min; test_cli runs them on short settings)
SLOW_CASES = {"cases/fig6_neutral.toml",
              "cases/fig7_flow_rule.toml",  # (8 s; test_cli runs it on short settings)
              *(f"cases/paper/{c}.toml" for c in ("joint_fit", "joint_fit_total_mass",
                                                  "joint_fit_scales", "joint_fit_two_exponent"))}


def _commands(blocks=None):
    """Every command line of the shell blocks (default: the README's)."""
    out = []
    for block in SHELL if blocks is None else blocks:
        for line in block.splitlines():
            line = line.split("  #")[0].strip()
            if line and not line.startswith("#"):
                out.append(line)
    return out


def test_readme_has_snippets():
    assert len(PYTHON) >= 1 and len(SHELL) >= 3


@pytest.mark.parametrize("i", range(len(PYTHON)))
def test_python_snippet_pastes_into_the_prompt(i, tmp_path):
    code = PYTHON[i]
    r = subprocess.run([sys.executable, "-i", "-q"], input=code + "\n\nexit()\n",
                       capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert "Traceback" not in r.stderr and "Error" not in r.stderr, r.stderr[-3000:]


def _kind(case):
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    return tomllib.loads((ROOT / case).read_text()).get("kind")


def _pft(parts):
    """The pft argv of a command line, or None."""
    for prefix in (["pft"], [".venv/bin/pft"], ["python", "-m", "pft_fem"]):
        if parts[: len(prefix)] == prefix:
            return parts[len(prefix):]
    return None


def test_shell_commands_parse_and_name_existing_files():
    ci = (ROOT / ".ci" / "run").read_text()
    parser = build_parser()
    seen = 0
    for line in _commands(SHELL + GUIDE_SHELL):
        for part in line.split("&&"):
            parts = shlex.split(part.strip())
            if parts[0] in (".", "source"):  # activating the environment
                continue
            argv = _pft(parts)
            if argv is not None:
                args = parser.parse_args(argv)  # exits (fails the test) on a bad command
                case = getattr(args, "case", None)
                if case:
                    assert (ROOT / case).exists(), line
                seen += 1
            elif parts[0] in ("python3", ".venv/bin/pip", ".venv/bin/python"):
                files = [p for p in parts if p.endswith(".py") or p.startswith("benchmarks/")]
                for f in files:
                    assert (ROOT / f).exists(), line
                if "pytest" in part and "pip install" in line:  # the test command
                    assert part.strip() in ci, part
                elif "pytest" in part:  # another run of the tests: a tier by its marker
                    marks = [parts[i + 1] for i, p in enumerate(parts[:-1]) if p == "-m"]
                    assert all(m in PYPROJECT for m in marks), line
    assert seen >= 40


def _fast(argv):
    if argv[0] in ("keys", "new") or argv[0].startswith("--"):
        return True
    if argv[0] == "run":
        return argv[1] in RUN_CASES or (_kind(argv[1]) in RUN_KINDS
                                        and argv[1] not in SLOW_CASES)
    return False


FAST = [line for line in _commands()
        if (a := _pft(shlex.split(line))) is not None and _fast(a)]


@pytest.mark.parametrize("line", FAST)
def test_fast_shell_command_runs_as_written(line, tmp_path):
    (tmp_path / "cases").symlink_to(ROOT / "cases")
    argv = _pft(shlex.split(line))
    r = subprocess.run([sys.executable, "-m", "pft_fem", *argv, *(["-q"] if argv[0] == "run"
                                                                   else [])],
                       capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    if argv[0] == "run":
        out = argv[argv.index("--out") + 1] if "--out" in argv else \
            Path("out") / Path(argv[1]).stem
        assert (tmp_path / out / "case.toml").exists()
