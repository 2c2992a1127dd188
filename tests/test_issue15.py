"""Nothing lost, nothing silently wrong (issue 15): the run-folder policy, whole
outputs, settings that must not be ignored, and bad inputs that get one clear line
(exit 2) instead of a traceback or a hang."""

import errno
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from clihelp import QUICK, cli, make_files, one_clear_line

from pft_fem.cli import main

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"
SMALL = str(CASES / "solitary_small.toml")
STEADY = 'kind = "steady"\n[steady]\nslope = 0.633\nh = 10.0\n'




# -- bad inputs: one clear line, exit 2 ----------------------------------------------------

def _chain(tmp, n):
    """n case files, each including the next."""
    for i in range(n):
        inc = f'include = ["c{i + 1}.toml"]\n' if i + 1 < n else STEADY
        (tmp / f"c{i}.toml").write_text(inc)
    return "c0.toml"


CAL = 'kind = "calibrate"\n[calibrate]\nfree = {free}\n[[calibrate.data]]\nfile = "{file}"\n' \
      'kind = "{kind}"\n'
STAB = 'kind = "stability"\n[stability]\nangles_deg = [32.0, 33.0]\ndata = "{file}"\n'
SWEEP = 'kind = "sweep"\n[sweep]\nbase = "{base}"\naxes = {{ "material.u" = [1.0] }}\n'

# (id, files (None: a folder), arguments ({t}: the test's folder), fragments of the message)
BAD = [
    ("case is a folder", {"d": None}, ["run", "{t}/d"], ["case file", "is a folder"]),
    ("include a folder", {"d": None, "c.toml": 'include = ["d"]\n' + STEADY},
     ["run", "{t}/c.toml"], ["include 'd' is a folder"]),
    ("include dot", {"c.toml": 'include = ["."]\n' + STEADY}, ["run", "{t}/c.toml"],
     ["include '.' is a folder"]),
    ("include empty", {"c.toml": 'include = [""]\n' + STEADY}, ["run", "{t}/c.toml"],
     ["include '' is empty"]),
    ("stability data a folder", {"d": None, "c.toml": STAB.format(file="d")},
     ["run", "{t}/c.toml"], ["[stability] data", "is a folder"]),
    ("calibration data a folder", {"d": None, "c.toml": CAL.format(free='["A"]', file="d",
                                                                    kind="stability")},
     ["calibrate", "{t}/c.toml"], ["[[calibrate.data]] #1", "is a folder"]),
    ("sweep base a folder", {"d": None, "c.toml": SWEEP.format(base="d")},
     ["run", "{t}/c.toml"], ["[sweep] base", "is a folder"]),
    ("sweep base itself", {"c.toml": SWEEP.format(base="c.toml")}, ["run", "{t}/c.toml"],
     ["is itself a sweep"]),
    ("out is a file", {"c.toml": STEADY, "f": "x"}, ["run", "{t}/c.toml", "--out", "{t}/f"],
     ["output folder", "is a file"]),
    ("out under a file", {"c.toml": STEADY, "f": "x"},
     ["run", "{t}/c.toml", "--out", "{t}/f/o"], ["f is a file, not a folder"]),
    ("steady h = 1e9", {"c.toml": STEADY}, ["run", "{t}/c.toml", "--set", "steady.h=1e9"],
     ["[steady] h = 1e+09 needs", "elements"]),
    ("steady n_elements = 1e6", {"c.toml": STEADY},
     ["run", "{t}/c.toml", "--set", "steady.n_elements=1000000"],
     ["n_elements = 1000000 is out of range"]),
    ("range num = 1e11", {"c.toml": 'kind = "stability"\n[stability]\n'
                                    'angles_deg = {start = 31, stop = 40, num = 100000000000}\n'},
     ["run", "{t}/c.toml"], ["[stability] angles_deg", "num = 100000000000", "limit"]),
    ("range stop = inf", {"c.toml": 'kind = "stability"\n[stability]\n'
                                    'angles_deg = {start = 31, stop = inf, step = 1}\n'},
     ["run", "{t}/c.toml"], ["start and stop must be finite", "stop = inf"]),
    ("l_over_d = 1e300", {"c.toml": STEADY},
     ["run", "{t}/c.toml", "--set", "scales.l_over_d=1e300"], ["l_over_d = 1e+300"]),
    ("CSV field over 131072", {"x.csv": "angle_deg,h_stop\n32," + "1" * 140_000 + "\n",
                               "c.toml": STAB.format(file="x.csv")},
     ["run", "{t}/c.toml"], ["x.csv, line 2", "field larger than field limit"]),
    ("every depth empty", {"x.csv": "angle_deg,h_stop,h_start\n32,,\n33,,\n",
                           "c.toml": CAL.format(free='["A"]', file="x.csv", kind="stability")},
     ["calibrate", "{t}/c.toml"], ["x.csv", "every h_stop and h_start is empty"]),
    ("include chain of 1200", {}, ["run", "{t}/CHAIN"], ["nested more than 32 deep"]),
    ("dt_max below dt_min", {}, ["run", SMALL, "--set", "time.dt_max=1e-6"],
     ["dt_min = 1e-05 exceeds dt_max = 1e-06"]),
    ("dt above dt_max", {}, ["run", SMALL, "--set", "time.dt_max=0.01"],
     ["[time] dt = 0.05 exceeds dt_max = 0.01", "dt_min <= dt <= dt_max"]),
    ("bed 1e6 deep", {}, ["run", SMALL, "--set", "bed.thickness=1e6"],
     ["[bed] thickness = 1e+06", "too deep"]),
    ("huge mesh", {}, ["run", SMALL, "--set", "avalanche.Nx=1000000"], ["Nx = 1000000", "limit"]),
    ("10 MB case file", {"c.toml": STEADY + 'name = "' + "x" * 10_000_000 + '"\n'},
     ["run", "{t}/c.toml"], ["bytes, more than the limit"]),
    ("long name", {"c.toml": 'name = "' + "x" * 5000 + '"\n' + STEADY}, ["run", "{t}/c.toml"],
     ["name is 5000 characters long"]),
    ("non-UTF-8 case", {"c.toml": b'kind = "steady"\nname = "\x82"\n'}, ["run", "{t}/c.toml"],
     ["c.toml, line 2: not UTF-8", "0x82"]),
    ("non-UTF-8 include", {"i.toml": b'name = "\x82"\n', "c.toml": 'include = ["i.toml"]\n'
                           + STEADY}, ["run", "{t}/c.toml"], ["i.toml, line 1: not UTF-8"]),
    ("non-UTF-8 CSV", {"x.csv": b"angle_deg,h_stop\n32,\x825\n",
                       "c.toml": STAB.format(file="x.csv")},
     ["run", "{t}/c.toml"], ["x.csv, line 2: not UTF-8"]),
    ("slope 2", {"c.toml": STEADY}, ["run", "{t}/c.toml", "--set", "steady.slope=2"],
     ["[steady] slope = 2 (63.43 deg) is above", "between delta_stop = 0.607436", "and 1.16"]),
    ("slope 1.2", {"c.toml": STEADY}, ["run", "{t}/c.toml", "--set", "steady.slope=1.2"],
     ["[steady] slope = 1.2", "above"]),
    ("A = 1e300", {"c.toml": STEADY}, ["run", "{t}/c.toml", "--set", "material.A=1e300"],
     ["[steady] slope = 0.633", "no slope has steady flowing profiles"]),
    ("slope 1e308", {"c.toml": STEADY}, ["run", "{t}/c.toml", "--set", "steady.slope=1e308"],
     ["slope = 1e+308", "is above the steepest slope"]),
    ("slope below delta_stop", {"c.toml": STEADY},
     ["run", "{t}/c.toml", "--set", "steady.slope=0.5"], ["slope = 0.5", "below delta_stop"]),
    ("flow rule slope 2", {"c.toml": 'kind = "flow_rule"\n[flow_rule]\nslopes = [0.7, 2.0]\n'
                                     'h_over_h_stop = [2.0]\n'},
     ["run", "{t}/c.toml"], ["[flow_rule] slopes: slope = 2", "above"]),
    ("duplicated CSV column", {"x.csv": "angle_deg,h_stop,h_stop\n32,5,5\n",
                               "c.toml": STAB.format(file="x.csv")},
     ["run", "{t}/c.toml"], ["column 'h_stop' appears more than once"]),
    ("--set include", {"c.toml": STEADY}, ["run", "{t}/c.toml", "--set", "include=x.toml"],
     ["override include", "--set cannot add one"]),
    ("angle_deg and contradicting slope",
     {"x.csv": "angle_deg,slope,h_stop\n32.386,0.9,5.5\n33,0.65,4\n",
      "c.toml": CAL.format(free='["A"]', file="x.csv", kind="stability")},
     ["calibrate", "{t}/c.toml"], ["x.csv, line 2", "'angle_deg'", "'slope'", "contradict"]),
    ("one row, two free parameters", {"x.csv": "angle_deg,h_stop\n32.386,5.50594\n",
                                      "c.toml": CAL.format(free='["A", "delta0"]', file="x.csv",
                                                           kind="stability")},
     ["calibrate", "{t}/c.toml"], ["1 residual", "2 free parameters", "underdetermined"]),
    ("soft law in an avalanche", {}, ["run", SMALL, "--set", 'fluid_law.kind="soft"'],
     ["[fluid_law] kind = 'soft' cannot be applied by a avalanche case"]),
    ("soft law in a travelling wave", {},
     ["run", str(CASES / "travelling_wave_32deg.toml"), "--set", 'fluid_law.kind="soft"'],
     ["cannot be applied by a travelling_wave case"]),
    ("soft law in a stability diagram", {},
     ["run", str(CASES / "fig6_stability.toml"), "--set", 'fluid_law.kind="soft"'],
     ["has no effect on a stability diagram"]),
    ("scheduler on a steady case", {"c.toml": STEADY},
     ["run", "{t}/c.toml", "--scheduler", "tcp://127.0.0.1:1"], ["--scheduler applies only to "
                                                                 "sweeps", "kind 'steady'"]),
    ("workers on a steady case", {"c.toml": STEADY}, ["run", "{t}/c.toml", "--workers", "2"],
     ["--workers applies only to sweeps"]),
    ("bad value type in a data table", {"c.toml": 'kind = "calibrate"\n[calibrate]\n'
                                                  'data = [{ file = 3, kind = ["x"] }]\n'},
     ["calibrate", "{t}/c.toml"], ["[[calibrate.data]] #1"]),
    ("kind not a string", {"c.toml": "kind = [1]\n"}, ["run", "{t}/c.toml"],
     ["kind = [1] is not valid"]),
]


@pytest.mark.parametrize("files,args,fragments", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_one_clear_line(files, args, fragments, tmp_path, capsys):
    make_files(tmp_path, files)
    chain = _chain(tmp_path, 1200) if "{t}/CHAIN" in args else ""
    args = [a.replace("{t}/CHAIN", str(tmp_path / chain)).replace("{t}", str(tmp_path))
            for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "out")]
    rc, _, err = cli(args + ["-q"], capsys)
    one_clear_line(err, fragments)
    assert rc == 2


@pytest.mark.slow  # waits for the Dask connection timeout (11 s)
def test_unreachable_scheduler_is_one_line(tmp_path, capsys):
    pytest.importorskip("dask.distributed")
    (tmp_path / "s.toml").write_text(SWEEP.format(base=CASES / "steady_32deg.toml"))
    rc, _, err = cli(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "-q",
                       "--scheduler", "tcp://127.0.0.1:1"], capsys)
    assert rc == 2
    one_clear_line(err, ["cannot reach the Dask scheduler at 'tcp://127.0.0.1:1'"])


def test_include_diamond_reads_each_file_once(tmp_path, monkeypatch):
    import builtins
    import io
    import os

    from pft_fem.app.runner import load_case

    reads = {}

    def counting(real):
        def opener(file, *a, **kw):
            p = Path(os.fsdecode(file)) if isinstance(file, (str, bytes, os.PathLike)) else None
            if p is not None and p.suffix == ".toml" and p.parent == tmp_path:
                reads[p.name] = reads.get(p.name, 0) + 1
            return real(file, *a, **kw)
        return opener

    # level k includes both files of level k + 1: 2^22 paths, 44 files
    for k in range(22):
        for side in "ab":
            inc = (f'include = ["l{k + 1}a.toml", "l{k + 1}b.toml"]\n' if k < 21 else "")
            (tmp_path / f"l{k}{side}.toml").write_text(inc + f"[material]\nu = {1 + k / 10}\n")
    (tmp_path / "c.toml").write_text('include = ["l0a.toml", "l0b.toml"]\n' + STEADY)
    # every way a file can be opened (the loader reads each file through one of them)
    monkeypatch.setattr(builtins, "open", counting(builtins.open))
    monkeypatch.setattr(io, "open", counting(io.open))
    monkeypatch.setattr(os, "open", counting(os.open))
    case = load_case(tmp_path / "c.toml")
    assert case.material().u == pytest.approx(1.0)
    assert len(reads) == 45 and max(reads.values()) == 1, reads  # 44 includes + the case


def test_read_only_and_full_disk_name_the_path(tmp_path, capsys, monkeypatch):
    (tmp_path / "c.toml").write_text(STEADY)
    orig_mkdir = Path.mkdir

    def read_only(self, *a, **k):
        if "ro" in self.parts:
            raise OSError(errno.EROFS, "Read-only file system", str(self))
        return orig_mkdir(self, *a, **k)

    monkeypatch.setattr(Path, "mkdir", read_only)
    rc, _, err = cli(["run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "ro" / "x"),
                       "-q"], capsys)
    assert rc == 2
    one_clear_line(err, ["read-only file system", str(tmp_path / "ro" / "x")])
    monkeypatch.setattr(Path, "mkdir", orig_mkdir)
    # a full disk: the files written before stay whole, the message names the file
    out = tmp_path / "o"
    assert main(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q"]) == 0
    before = (out / "summary.csv").read_bytes()
    capsys.readouterr()

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    rc, _, err = cli(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q",
                       "--overwrite"], capsys)
    assert rc == 2
    one_clear_line(err, ["disk full: cannot write", str(out)])
    assert not list(out.glob(".pft-tmp.*"))
    monkeypatch.undo()
    assert main(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q", "--overwrite"]) == 0
    assert (out / "summary.csv").read_bytes() == before


# -- the run folder ------------------------------------------------------------------------

def test_rerun_is_refused_and_overwrite_clears_the_old_run(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", SMALL, "--out", str(out), *QUICK, "-q"]) == 0
    n_first = len(list(out.glob("avalanche_0*.vtu")))
    capsys.readouterr()
    rc, _, err = cli(["run", SMALL, "--out", str(out), *QUICK, "--set", "time.t_end=1",
                       "-q"], capsys)
    assert rc == 2
    one_clear_line(err, ["already holds a finished run", "--overwrite", "--resume"])
    # a different case kind into it: refused too (no mixing)
    rc, _, err = cli(["run", str(CASES / "steady_32deg.toml"), "--out", str(out), "-q"], capsys)
    assert rc == 2 and "already holds" in err
    assert main(["run", SMALL, "--out", str(out), *QUICK, "--set", "time.t_end=1",
                 "--overwrite", "-q"]) == 0
    vtus = sorted(p.name for p in out.glob("avalanche_0*.vtu"))
    assert len(vtus) < n_first
    pvd = (out / "avalanche.pvd").read_text()
    assert all(v in pvd for v in vtus) and pvd.count("<DataSet") == len(vtus)
    # a file pft did not write is never removed, and it makes --overwrite refuse
    (out / "notes.txt").write_text("mine")
    rc, _, err = cli(["run", SMALL, "--out", str(out), *QUICK, "--overwrite", "-q"], capsys)
    assert rc == 2 and "notes.txt" in err and "did not write" in err
    assert (out / "notes.txt").read_text() == "mine" and (out / "avalanche.pvd").exists()


def test_a_second_run_into_a_locked_folder_says_who_holds_it(tmp_path, capsys):
    from pft_fem.app.folder import RunFolder

    (tmp_path / "c.toml").write_text(STEADY)
    out = tmp_path / "o"
    script = ("import sys, time; from pft_fem.app.folder import RunFolder\n"
              f"with RunFolder({str(out)!r}, 'steady', {{}}, what='holder'):\n"
              "    print('locked', flush=True); time.sleep(60)\n")
    holder = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        rc, _, err = cli(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q"], capsys)
        assert rc == 2
        one_clear_line(err, ["is in use by another run", f"pid {holder.pid}", "host"])
    finally:
        holder.kill()
        holder.wait()
    # the holder died: the lock is free again, the folder is empty of outputs
    with RunFolder(out, "steady", {}):
        pass


def test_outputs_are_whole_respect_the_umask_and_stale_temporaries_go(tmp_path, monkeypatch):
    from pft_fem.io import save_npz

    out = tmp_path / "o"
    (tmp_path / "c.toml").write_text(STEADY)
    old = os.umask(0o027)
    try:
        assert main(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q"]) == 0
    finally:
        os.umask(old)
    for p in out.iterdir():
        if not p.name.startswith("."):
            assert p.stat().st_mode & 0o777 == 0o640, p
    # a write killed midway leaves the previous file whole and a temporary file, which
    # the next run removes
    save_npz(out / "state.npz", a=np.arange(3))

    def killed(fh, **arrays):
        fh.write(b"PK\x03\x04 half")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", killed)
    with pytest.raises(KeyboardInterrupt):
        save_npz(out / "state.npz", a=np.arange(5))
    monkeypatch.undo()
    with np.load(out / "state.npz") as z:
        assert list(z["a"]) == [0, 1, 2]
    (out / ".pft-tmp.final_state.npz.abc.npz").write_bytes(b"PK half")  # as a kill leaves it
    assert main(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q", "--resume"]) == 0
    assert not list(out.glob(".pft-tmp.*"))


def test_reproduce_quick_has_its_own_folder():
    from pft_fem.cli import build_parser, reproduce_folder

    args = build_parser().parse_args(["reproduce", "--quick"])
    assert reproduce_folder(args.out, args.quick) == "out/reproduction-quick"
    args = build_parser().parse_args(["reproduce"])
    assert reproduce_folder(args.out, args.quick) == "out/reproduction"


# -- resume --------------------------------------------------------------------------------

def _summary(folder):
    import csv

    with open(folder / "summary.csv", newline="") as fh:
        return next(csv.DictReader(fh))


def test_resume_refuses_changed_outputs_and_gives_the_uninterrupted_summary(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", SMALL, "--out", str(out), *QUICK, "-q"]) == 0
    capsys.readouterr()
    first = _summary(out)
    for key, value in (("output.interval", "0.25"), ("output.vtu_every", "2"),
                       ("checkpoint.every", "2"), ("material.mu0", "1.0")):
        rc, _, err = cli(["run", SMALL, "--out", str(out), *QUICK, "--set", f"{key}={value}",
                           "--resume", "-q"], capsys)
        assert rc == 2, key
        one_clear_line(err, [f"--resume: {key} changed from"])
    # the kill came after the last checkpoint: resuming redoes nothing and reports the same
    (out / "summary.csv").unlink()
    assert main(["run", SMALL, "--out", str(out), *QUICK, "--resume", "-q"]) == 0
    again = _summary(out)
    for k, v in first.items():
        if k not in ("wall_seconds", "seconds_per_newton_iteration", "resumed_from"):
            assert again[k] == v, k
    ts = (out / "timeseries.csv").read_text().splitlines()
    assert len(ts) == len(set(ts))  # no repeated rows


def test_resume_of_a_different_kind_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", str(CASES / "steady_32deg.toml"), "--out", str(out), "-q"]) == 0
    capsys.readouterr()
    rc, _, err = cli(["run", SMALL, "--out", str(out), *QUICK, "--resume", "-q"], capsys)
    assert rc == 2
    one_clear_line(err, ["holds a run of kind 'steady'", "'avalanche'"])


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "o"
    assert main(["run", SMALL, "--out", str(out), *QUICK, "-q"]) == 0
    return out


def _truncate(p):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 3])


def _flip(p):
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0x40
    p.write_bytes(bytes(b))


def _without(key):
    def f(p):
        with np.load(p) as z:
            d = {k: z[k] for k in z.files if k != key}
        np.savez(p, **d)
    return f


def _nan(p):
    with np.load(p) as z:
        d = {k: z[k] for k in z.files}
    d["rho0"] = np.full_like(d["rho0"], np.nan)
    np.savez(p, **d)


DAMAGE = [
    ("truncated", "checkpoint.npz", _truncate),
    ("empty", "checkpoint.npz", lambda p: p.write_bytes(b"")),
    ("flipped bit", "checkpoint.npz", _flip),
    ("missing key", "checkpoint.npz", _without("nhist")),
    ("NaN state", "checkpoint.npz", _nan),
    ("truncated profiles", "profiles.npz", _truncate),
]


@pytest.mark.parametrize("name,damage", [d[1:] for d in DAMAGE], ids=[d[0] for d in DAMAGE])
def test_bad_checkpoint_on_resume(finished_run, tmp_path, capsys, name, damage):
    out = tmp_path / "o"
    shutil.copytree(finished_run, out)
    damage(out / name)
    rc, _, err = cli(["run", SMALL, "--out", str(out), *QUICK, "--set", "time.t_end=3",
                       "--resume", "-q"], capsys)
    assert rc == 2
    one_clear_line(err, [str(out / name), "unreadable", "--overwrite"])


def test_newton_failure_before_the_first_checkpoint(tmp_path, capsys):
    rc, out, err = cli(["run", SMALL, "--out", str(tmp_path / "o"), "-q", "--set", "time.dt=1.0",
                         "--set", "time.dt_min=1.0", "--set", "time.newton_max=2",
                         "--set", "time.newton_tol=1e-14"], capsys)
    assert rc == 1 and "Traceback" not in err
    assert "no checkpoint was written yet" in out and "checkpoint.npz" not in out


# -- the soft fluid law is applied or refused, per kind --------------------------------------

SOFT = ["--set", 'fluid_law.kind="soft"']


def _first_row(path, key):
    import csv

    with open(path, newline="") as fh:
        return float(next(csv.DictReader(fh))[key])


@pytest.mark.parametrize("case,csv_name,key,extra", [
    ("steady_32deg.toml", "summary.csv", "mean_velocity", []),
    ("fig7_flow_rule.toml", "flow_rule.csv", "froude",
     ["--set", "flow_rule.slopes=[0.7]", "--set", "flow_rule.h_over_h_stop=[2.0]",
      "--set", "flow_rule.variants=[]"]),
])
def test_soft_law_is_applied(tmp_path, case, csv_name, key, extra):
    path = str(CASES / case)
    assert main(["run", path, "--out", str(tmp_path / "rigid"), "-q", *extra]) == 0
    assert main(["run", path, "--out", str(tmp_path / "soft"), "-q", *extra, *SOFT]) == 0
    a, b = _first_row(tmp_path / "rigid" / csv_name, key), _first_row(
        tmp_path / "soft" / csv_name, key)
    assert abs(a - b) > 0.05 * abs(a), (a, b)


@pytest.mark.slow  # 24 s; the soft-law fit itself: tests/test_calibrate.py
def test_soft_law_reaches_the_calibration(tmp_path):
    (tmp_path / "fr.csv").write_text("angle_deg,h_over_h_stop,froude\n32.5,1.5,0.1\n"
                                     "32.5,2.0,0.19\n")
    (tmp_path / "c.toml").write_text(CAL.format(free='["mu0"]', file="fr.csv", kind="flow_rule"))
    few = ["--set", "calibrate.max_nfev=4"]  # far enough from the start to tell them apart
    assert main(["calibrate", str(tmp_path / "c.toml"), "--out", str(tmp_path / "r"), "-q",
                 *few]) == 0
    assert main(["calibrate", str(tmp_path / "c.toml"), "--out", str(tmp_path / "s"), "-q",
                 *few, *SOFT]) == 0
    a = _first_row(tmp_path / "r" / "calibration.csv", "value")
    b = _first_row(tmp_path / "s" / "calibration.csv", "value")
    assert abs(a - b) > 0.05 * a, (a, b)
    # the fitted file carries the law it was fitted with, so that including it gives it
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib

    assert "fluid_law" not in tomllib.loads((tmp_path / "r" / "fitted_material.toml").read_text())
    law = tomllib.loads((tmp_path / "s" / "fitted_material.toml").read_text())["fluid_law"]
    assert law["kind"] == "soft" and law["beta"] == 2.25
    # its parameters are free only with it, said before anything runs
    (tmp_path / "d.toml").write_text(CAL.format(free='["mu0", "beta"]', file="fr.csv",
                                                kind="flow_rule"))
    assert main(["calibrate", str(tmp_path / "d.toml"), "--out", str(tmp_path / "t"), "-q"]) == 2


# -- sweeps ----------------------------------------------------------------------------------

def test_sweep_cache_follows_the_data_files(tmp_path, capsys):
    data = tmp_path / "d.csv"
    data.write_text("angle_deg,h_stop\n32,7\n33,5\n")
    (tmp_path / "base.toml").write_text(STAB.format(file="d.csv"))
    (tmp_path / "s.toml").write_text(SWEEP.format(base="base.toml"))
    out = str(tmp_path / "o")
    assert main(["run", str(tmp_path / "s.toml"), "--out", out, "-q"]) == 0
    assert main(["run", str(tmp_path / "s.toml"), "--out", out, "-q", "--resume"]) == 0
    assert "(1 cached, 0 run" in capsys.readouterr().out
    data.write_text("angle_deg,h_stop\n32,10.5\n33,7.5\n")
    assert main(["run", str(tmp_path / "s.toml"), "--out", out, "-q", "--resume"]) == 0
    assert "(0 cached, 1 run" in capsys.readouterr().out


@pytest.mark.parametrize("cached", [pytest.param("[1, 2]", marks=pytest.mark.slow),  # 8 s
                                    # the other two damages: 15 s each
                                    pytest.param("{not json", marks=pytest.mark.slow),
                                    pytest.param("", marks=pytest.mark.slow)])
def test_unreadable_cached_point_is_computed_again(tmp_path, capsys, cached):
    (tmp_path / "s.toml").write_text(SWEEP.format(base=CASES / "steady_32deg.toml"))
    out = tmp_path / "o"
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(out), "-q"]) == 0
    next((out / "points").glob("*/result.json")).write_text(cached)
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(out), "-q", "--resume"]) == 0
    assert "(0 cached, 1 run, 0 failed)" in capsys.readouterr().out


def _killer_point(raw, base_path, folder):
    """A sweep point whose worker process dies (as if killed) for one of the points."""
    if raw["material"]["u"] == 2.0:
        os.kill(os.getpid(), signal.SIGKILL)
    return {"status": "ok", "error": "", "u": float(raw["material"]["u"])}


def test_a_killed_worker_fails_its_point_only():
    from pft_fem.app.sweep import local_pool

    jobs = [(i, {}, {"material": {"u": u}}, f"h{i}", f"/nonexistent/{i}")
            for i, u in enumerate([1.0, 2.0, 3.0, 4.0])]
    rows = {job[0]: row for job, row in local_pool(jobs, "", 2, _killer_point)}
    assert sorted(rows) == [0, 1, 2, 3]
    assert rows[1]["status"] == "failed" and "died" in rows[1]["error"]
    assert all(rows[i]["status"] == "ok" for i in (0, 2, 3))


def _children(pid):
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                pass
    return out


@pytest.mark.slow  # 4 s
@pytest.mark.skipif(not Path("/proc").exists(), reason="needs /proc")
def test_workers_end_with_the_sweep_and_sweep_csv_grows(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(f'kind = "sweep"\n[sweep]\nbase = "{SMALL}"\nmode = "list"\n'
                 'axes = { "time.t_end" = [1.0, 20.0, 20.0, 20.0], "material.mu0" = '
                 '[2.0, 2.0, 2.1, 2.2], "output.plots" = [false, false, false, false] }\n'
                 'outputs = ["h_max"]\nworkers = 2\n')
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "pft_fem", "run", str(p), "--out", str(out),
                             "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.time()
        while time.time() - t0 < 120:
            csv_path = out / "sweep.csv"
            if csv_path.exists() and len(csv_path.read_text().splitlines()) >= 2:
                break
            time.sleep(0.1)
        assert len((out / "sweep.csv").read_text().splitlines()) >= 2  # the first point's row
        workers = _children(proc.pid)
        assert workers
    finally:
        proc.kill()
        proc.wait()
    t0 = time.time()
    while time.time() - t0 < 10 and any(Path(f"/proc/{w}").exists() and
                                        "Z" not in Path(f"/proc/{w}/stat").read_text().split()[2]
                                        for w in workers):
        time.sleep(0.1)
    alive = [w for w in workers if Path(f"/proc/{w}").exists()
             and Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"]
    assert not alive


def test_a_case_names_the_same_files_from_any_working_folder(monkeypatch):
    """Path keys are resolved: the case loaded from the clone's root and from cases/
    is the same case (so --resume and the checkpoint's hash accept it)."""
    from pft_fem.app.runner import load_case

    a = load_case(ROOT / "cases" / "solitary_graded_mesh.toml")
    monkeypatch.chdir(ROOT / "cases")
    b = load_case("solitary_graded_mesh.toml")
    assert a.section("avalanche")["mesh"] == b.section("avalanche")["mesh"]
    assert Path(a.section("avalanche")["mesh"]).is_absolute()
