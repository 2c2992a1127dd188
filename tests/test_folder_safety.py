"""A run never deletes or changes a file it did not write, round three: a resume that
would replace a user's file named like an output, bookkeeping files that are symbolic
links, ``.pft_files`` entries outside the folder, a user's empty folder, a run's own
file replaced by a pipe, and a sweep's ``points`` folders replaced by files.  Each is
refused with one clear line (exit 2) before anything is written, or, where it is the
run's own, kept as it was."""

import os
import shutil
import signal
import stat
from pathlib import Path

import pytest
from clihelp import QUICK, cli, one_clear_line

from pft_fem.app.folder import JOURNAL
from pft_fem.app.runner import run_point

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"
SMALL = str(CASES / "solitary_small.toml")
STEADY = str(CASES / "steady_32deg.toml")


def _tree(folder: Path) -> dict:
    """Every entry under ``folder`` (the lock aside): its kind and its bytes."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        if p.name == ".pft.lock":
            continue
        if p.is_symlink():
            out[rel] = ("link", os.readlink(p))
        elif p.is_dir():
            out[rel] = ("folder",)
        elif stat.S_ISFIFO(p.lstat().st_mode):
            out[rel] = ("fifo",)
        else:
            out[rel] = ("file", p.read_bytes())
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One finished quick avalanche run and one steady run, copied by each test."""
    base = tmp_path_factory.mktemp("runs")
    from pft_fem.cli import main

    assert main(["run", SMALL, "--out", str(base / "av"), *QUICK, "-q"]) == 0
    assert main(["run", STEADY, "--out", str(base / "st"), "-q"]) == 0
    return base


def _copy(runs, name, tmp_path) -> Path:
    out = tmp_path / name
    shutil.copytree(runs / name, out, symlinks=True)
    return out


def _unlist(out: Path, name: str):
    """Take ``name`` off the folder's list of its run's files (as if a user made it)."""
    lines = (out / JOURNAL).read_text().splitlines()
    (out / JOURNAL).write_text("".join(f"{n}\n" for n in lines if n != name))


@pytest.fixture
def no_hang():
    """Fail, rather than hang, a run that blocks (on a pipe)."""
    def stop(*_):
        raise TimeoutError("the run blocked")
    old = signal.signal(signal.SIGALRM, stop)
    signal.alarm(120)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


# -- F1: a resume never replaces (or removes) a file its run did not write --------------

# (id, run, the user's file, made by taking it off the list (True) or new, resume's args)
FOREIGN = [
    ("a figure the first segment did not draw", "av", "wave.png", False,
     [*QUICK, "--set", "output.plots=true"]),
    ("a VTU past the checkpoint's", "av", "avalanche_00009.vtu", False,
     [*QUICK, "--set", "time.t_end=3"]),
    ("a surface VTU, with the same end time", "av", "avalanche_surface_00031.vtu", False, QUICK),
    ("case.toml the run did not write", "av", "case.toml", True, QUICK),
    ("a steady run's provenance.toml", "st", "provenance.toml", True, []),
]


@pytest.mark.parametrize("what,run,name,unlist,args", FOREIGN, ids=[f[0] for f in FOREIGN])
def test_resume_refuses_a_file_it_would_replace_before_writing(
        runs, tmp_path, capsys, what, run, name, unlist, args):
    out = _copy(runs, run, tmp_path)
    if unlist:
        _unlist(out, name)
    (out / name).write_text("mine")
    before = _tree(out)
    case = SMALL if run == "av" else STEADY
    rc, _, err = cli(["run", case, "--out", str(out), "--resume", *args, "-q"], capsys)
    assert rc == 2, err
    one_clear_line(err, [str(out / name), "not a file of the run", "move it away"])
    assert _tree(out) == before  # nothing written: not the record, not the list


def test_a_write_over_a_file_the_run_did_not_write_is_refused(runs, tmp_path, capsys):
    """A file no kind names in advance (a steady run's figure, taken off the list): its
    resume (run again, the run's own files cleared) stops when it comes to write it."""
    out = _copy(runs, "st", tmp_path)
    _unlist(out, "profile.png")
    (out / "profile.png").write_text("mine")
    rc, _, err = cli(["run", STEADY, "--out", str(out), "--resume", "-q"], capsys)
    assert rc == 2, err
    one_clear_line(err, ["profile.png is there but this run did not write it", "move it away"])
    assert (out / "profile.png").read_text() == "mine"
    assert "profile.png" not in (out / JOURNAL).read_text().splitlines()
    rc, _, err = cli(["run", STEADY, "--out", str(out), "--overwrite", "-q"], capsys)
    assert rc == 2 and "profile.png" in err and (out / "profile.png").read_text() == "mine"


def test_a_resume_still_rewrites_its_own_files(runs, tmp_path, capsys):
    out = _copy(runs, "av", tmp_path)
    (out / "avalanche_my_edit.vtu").write_text("a ParaView export")  # no output's name
    rc, _, err = cli(["run", SMALL, "--out", str(out), "--resume", *QUICK,
                      "--set", "time.t_end=3", "-q"], capsys)
    assert rc == 0, err
    assert (out / "avalanche_my_edit.vtu").read_text() == "a ParaView export"
    assert "avalanche_00006.vtu" in (out / JOURNAL).read_text().splitlines()


# -- F2: a bookkeeping file that is a symbolic link is refused, never followed ----------

LINKS = [(name, target) for name in (".pft.lock", ".pft_files", ".pft_run.json")
         for target in ("victim.txt", "missing.txt")]


@pytest.mark.parametrize("name,target", LINKS, ids=[f"{n} -> {t}" for n, t in LINKS])
@pytest.mark.parametrize("mode", ["new", "--overwrite", "--resume"])
def test_a_bookkeeping_file_that_is_a_link_is_refused(tmp_path, capsys, name, target, mode):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "o"
    if mode != "new":
        assert cli(["run", STEADY, "--out", str(out), "-q"], capsys)[0] == 0
        (out / name).unlink()
    out.mkdir(exist_ok=True)
    (out / name).symlink_to(os.path.join("..", target))
    args = [] if mode == "new" else [mode]
    rc, _, err = cli(["run", STEADY, "--out", str(out), *args, "-q"], capsys)
    assert rc == 2, err
    one_clear_line(err, [name, "is a symbolic link", "remove it"])
    assert victim.read_text() == "precious" and not (tmp_path / "missing.txt").exists()
    assert (out / name).is_symlink()


@pytest.mark.parametrize("name", [".pft.lock", ".pft_files"])
def test_a_lock_or_list_with_another_hard_link_is_refused(runs, tmp_path, capsys, name):
    """Both are written in place: through a hard link, into another file."""
    out = _copy(runs, "st", tmp_path)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (out / name).unlink()
    os.link(victim, out / name)
    rc, _, err = cli(["run", STEADY, "--out", str(out), "--resume", "-q"], capsys)
    assert rc == 2, err
    one_clear_line(err, [name, "other hard link", "a copy of its own"])
    assert victim.read_text() == "precious"


# -- F3: --overwrite removes only entries that lie inside the folder ---------------------

def _outside_absolute(out, tmp_path):
    p = tmp_path / "absolute.txt"
    p.write_text("keep")
    return str(p), p


def _through_a_linked_folder(out, tmp_path):
    (tmp_path / "elsewhere").mkdir()
    p = tmp_path / "elsewhere" / "x.txt"
    p.write_text("keep")
    (out / "sub").symlink_to(tmp_path / "elsewhere")
    return "sub/x.txt", p


def _through_dotdot(out, tmp_path):
    p = tmp_path / "up.txt"
    p.write_text("keep")
    return "../up.txt", p


def _with_nul(out, tmp_path):
    p = tmp_path / "nul.txt"
    p.write_text("keep")
    return "profile.csv\0" + str(p), p


ENTRIES = [("absolute path", _outside_absolute), ("through a linked folder",
                                                  _through_a_linked_folder),
           ("through ..", _through_dotdot), ("with a NUL byte", _with_nul)]


@pytest.mark.parametrize("what,make", ENTRIES, ids=[e[0] for e in ENTRIES])
def test_overwrite_removes_only_entries_inside_the_folder(runs, tmp_path, capsys, what, make):
    out = _copy(runs, "st", tmp_path)
    entry, victim = make(out, tmp_path)
    with open(out / JOURNAL, "a") as fh:
        fh.write(entry + "\n")
    rc, _, err = cli(["run", STEADY, "--out", str(out), "--overwrite", "-q"], capsys)
    assert rc == 0, err
    assert victim.read_text() == "keep"
    assert (out / "profile.csv").is_file()


# -- F4: --overwrite keeps the folders the run did not make -------------------------------

def test_overwrite_keeps_a_users_empty_folders(runs, tmp_path, capsys):
    out = _copy(runs, "st", tmp_path)
    (out / "mine" / "deeper").mkdir(parents=True)
    (out / "also_mine").mkdir()
    rc, _, err = cli(["run", STEADY, "--out", str(out), "--overwrite", "-q"], capsys)
    assert rc == 0, err
    assert (out / "mine" / "deeper").is_dir() and (out / "also_mine").is_dir()


def test_overwrite_of_a_sweep_removes_only_the_point_folders_it_made(tmp_path, capsys):
    case = tmp_path / "s.toml"
    text = (f'kind = "sweep"\n[sweep]\nbase = "{STEADY}"\nmode = "list"\nworkers = 1\n'
            'axes = {{ "steady.h_over_h_stop" = {} }}\noutputs = ["surface_velocity"]\n')
    case.write_text(text.format("[1.5, 2.5]"))
    out = tmp_path / "o"
    assert cli(["run", str(case), "--out", str(out), "-q"], capsys)[0] == 0
    old = sorted(p.name for p in (out / "points").iterdir())
    (out / "points" / "my_empty").mkdir()
    case.write_text(text.format("[1.5]"))
    rc, _, err = cli(["run", str(case), "--out", str(out), "--overwrite", "-q"], capsys)
    assert rc == 0, err
    now = sorted(p.name for p in (out / "points").iterdir())
    assert len(old) == 2 and len(now) == 2 and "my_empty" in now  # one point, and mine
    assert set(old) - set(now)  # the point of 2.5, the sweep's own, is gone


# -- F17: a resumed run's own file replaced by a pipe or a folder ------------------------

SPECIAL = [(name, kind) for name in ("checkpoint.npz", "profiles.npz", "provenance.toml",
                                     "run.log", "timeseries.csv")
           for kind in ("fifo", "folder")]


@pytest.mark.parametrize("name,kind", SPECIAL, ids=[f"{n} a {k}" for n, k in SPECIAL])
def test_resume_refuses_its_own_file_replaced_by_a_pipe(runs, tmp_path, capsys, no_hang,
                                                        name, kind):
    out = _copy(runs, "av", tmp_path)
    (out / name).unlink()
    os.mkfifo(out / name) if kind == "fifo" else (out / name).mkdir()
    before = _tree(out)
    rc, _, err = cli(["run", SMALL, "--out", str(out), "--resume", *QUICK, "-q"], capsys)
    assert rc == 2, err
    one_clear_line(err, [str(out / name), "not a regular file" if kind == "fifo"
                         else "is a folder", "remove it"])
    assert _tree(out) == before


@pytest.mark.parametrize("name", ["checkpoint.npz", "profiles.npz"])
def test_the_checkpoint_reader_refuses_a_pipe(runs, tmp_path, capsys, monkeypatch, no_hang,
                                              name):
    """The avalanche's own check, should a pipe get past the folder's (put there after
    it looked)."""
    from pft_fem.app.folder import RunFolder

    monkeypatch.setattr(RunFolder, "_check_resumed_files", lambda self: None)
    out = _copy(runs, "av", tmp_path)
    (out / name).unlink()
    os.mkfifo(out / name)
    rc, _, err = cli(["run", SMALL, "--out", str(out), "--resume", *QUICK, "-q"], capsys)
    assert rc == 2, err
    one_clear_line(err, [str(out / name), "not a regular file"])


# -- F26: a sweep's points folder replaced by a file ------------------------------------

POINTS = ["points/<hash> a file",  # (the others: 4 s each, with --runslow)
          pytest.param("points a file", marks=pytest.mark.slow),
          pytest.param("points a link", marks=pytest.mark.slow),
          pytest.param("points/<hash> a link", marks=pytest.mark.slow)]


def _sweep(tmp_path, capsys):
    case = tmp_path / "s.toml"
    case.write_text(f'kind = "sweep"\n[sweep]\nbase = "{STEADY}"\nmode = "list"\nworkers = 1\n'
                    'axes = { "steady.h_over_h_stop" = [1.5, 2.5] }\n')
    out = tmp_path / "o"
    assert cli(["run", str(case), "--out", str(out), "-q"], capsys)[0] == 0
    return case, out


@pytest.mark.parametrize("what", POINTS)
def test_a_sweep_refuses_a_points_folder_that_is_not_one(tmp_path, capsys, what):
    case, out = _sweep(tmp_path, capsys)
    point = sorted((out / "points").iterdir())[0]
    target = point if "<hash>" in what else out / "points"
    shutil.rmtree(target)
    if "file" in what:
        target.write_text("mine")
    else:
        (tmp_path / "elsewhere").mkdir()
        target.symlink_to(tmp_path / "elsewhere")
    rc, _, err = cli(["run", str(case), "--out", str(out), "--resume", "-q"], capsys)
    assert rc == 2, err
    one_clear_line(err, [str(target), "a file" if "file" in what else "a symbolic link",
                         "keeps"])
    assert target.read_text() == "mine" if "file" in what else not any(
        (tmp_path / "elsewhere").iterdir())


def test_a_point_whose_folder_is_a_file_fails_without_raising(tmp_path):
    from pft_fem.app.runner import raw_case

    folder = tmp_path / "points" / "abc"
    folder.parent.mkdir()
    folder.write_text("mine")
    row = run_point(raw_case(STEADY), STEADY, str(folder))
    assert row["status"] == "failed" and str(folder) in row["error"], row
    assert folder.read_text() == "mine"


@pytest.mark.parametrize("kind", ["fifo", pytest.param("folder", marks=pytest.mark.slow)])
def test_a_sweep_refuses_a_points_result_that_is_not_a_file(tmp_path, capsys, no_hang, kind):
    """As a sweep run on several processes leaves it: the sweep's own list does not
    name its points' files (each point's folder lists them)."""
    case, out = _sweep(tmp_path, capsys)
    lines = (out / JOURNAL).read_text().splitlines()
    (out / JOURNAL).write_text("".join(f"{n}\n" for n in lines if not n.startswith("points")))
    result = sorted((out / "points").iterdir())[0] / "result.json"
    result.unlink()
    os.mkfifo(result) if kind == "fifo" else result.mkdir()
    rc, _, err = cli(["run", str(case), "--out", str(out), "--resume", "-q"], capsys)
    assert rc == 2, err
    one_clear_line(err, [str(result), "not a regular file", "remove it"])
