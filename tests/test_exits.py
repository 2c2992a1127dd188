"""Exit codes and one clear line for the inputs a hostile review found ending in a
traceback, a wrong exit code or a folder that refuses the corrected rerun: huge bump
heights, names and paths too long, broken manifests, pft new into a file or an
unwritable folder, bookkeeping files that are folders, PFT_DEBUG=0, damaged mesh files,
deep steady profiles, and sweeps whose every point failed or that repeat a point."""

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from clihelp import cli, make_files, one_clear_line

from pft_fem.cli import debug_enabled, main

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"
SMALL = str(CASES / "solitary_small.toml")
MESH = ROOT / "meshes" / "graded_tri_200x30.vtu"
STEADY = 'kind = "steady"\n[steady]\nslope = 0.633\nh = 10.0\neigenvalue = false\n'
LONG_NAME = "a" * 300
LONG_PATH = "/".join(["abcdefgh"] * 600)  # 5399 bytes
NO_OUT = "<no --out>"
SWEEP = ('kind = "sweep"\n[sweep]\nbase = "base.toml"\nmode = "{mode}"\nworkers = 1\n'
         'axes = {axes}\n')
MESH_CASE = ('kind = "avalanche"\n[avalanche]\nslope = 0.633\nL = 100.0\nmesh = "{mesh}"\n'
             '[bump]\nheight = 6.0\nwidth = 10.0\ncenter = 25.0\n[time]\nt_end = 0.2\n'
             '[output]\ninterval = 0.1\nplots = false\nvtu_every = 0\n')




def _unwritable_folder(tmp):
    """A folder this process cannot create files in (root ignores the mode bits: /sys)."""
    if os.geteuid() != 0:
        d = tmp / "ro"
        d.mkdir()
        d.chmod(0o555)
        return d
    if not Path("/sys").is_dir():
        pytest.skip("needs /sys (running as root)")
    return Path("/sys")


# (id, files (None: a folder), arguments ({t}: the test's folder), fragments of the message)
BAD = [
    # 1. a bump no steady profile can hold
    ("bump 1e308 high", {}, ["run", SMALL, "--set", "bump.height=1e308"],
     ["1e+308", "too deep", "the initial steady profiles"]),
    ("bump 1e308 on a bed 1e308", {}, ["run", SMALL, "--set", "bump.height=1e308", "--set",
                                       "bed.thickness=1e308"], ["too deep"]),
    # 2. names and paths too long for the file system
    ("--out name of 300 bytes", {"c.toml": STEADY}, ["run", "{t}/c.toml", "--out", LONG_NAME],
     ["--out: the name 'aaaa", "300 bytes long", "limit of 255"]),
    ("--out path of 5399 bytes", {"c.toml": STEADY}, ["run", "{t}/c.toml", "--out", LONG_PATH],
     ["--out: the path is", "bytes long", "limit of 4095"]),
    ("output_dir name of 300 bytes", {"c.toml": f'output_dir = "{LONG_NAME}"\n' + STEADY},
     ["run", "{t}/c.toml", NO_OUT], ["too long for the file system", "aaaa"]),
    ("reproduce --out name of 300 bytes", {}, ["reproduce", "--out", "{t}/" + LONG_NAME],
     ["--out: the name 'aaaa", "300 bytes long"]),
    ("new: name of 300 bytes", {}, ["new", "steady", "{t}/" + LONG_NAME],
     ["pft new: the name 'aaaa", "300 bytes long"]),
    ("new: path of 5399 bytes", {}, ["new", "steady", LONG_PATH], ["pft new: the path is"]),
    # 4. a manifest that is not one
    ("manifest not TOML", {"m.toml": "a = [\n"}, ["reproduce", "--manifest", "{t}/m.toml"],
     ["manifest", "m.toml: not valid TOML", "Invalid value"]),
    ("manifest not TOML, --check", {"m.toml": "a = [\n"},
     ["reproduce", "--check", "--manifest", "{t}/m.toml"], ["m.toml: not valid TOML"]),
    ("manifest a folder", {"m": None}, ["reproduce", "--manifest", "{t}/m"],
     ["manifest", "is a folder, not a file"]),
    ("manifest not UTF-8", {"m.toml": b'[[figure]]\nid = "\x82"\n'},
     ["reproduce", "--manifest", "{t}/m.toml"], ["m.toml, line 2: not UTF-8"]),
    ("manifest figure id a number", {"m.toml": '[[figure]]\nid = 3\ncase = "x.toml"\n'},
     ["reproduce", "--manifest", "{t}/m.toml"], ["a [[figure]]'s 'id' must be a non-empty "
                                                 "string, got 3"]),
    ("manifest figure a number", {"m.toml": "figure = 3\n"},
     ["reproduce", "--manifest", "{t}/m.toml"], ["'figure' must be a list of [[figure]]"]),
    # 5. pft new where no file can be
    ("new under a file", {"f": "x"}, ["new", "steady", "{t}/f/c.toml"],
     ["cannot write", "f/c.toml", "is a file, not a folder"]),
    ("new two below a file", {"f": "x"}, ["new", "steady", "{t}/f/a/c.toml"],
     ["is a file, not a folder"]),
    ("new over a file", {"c.toml": "x"}, ["new", "steady", "{t}/c.toml"],
     ["c.toml exists: pft new does not overwrite"]),
    ("new over a folder", {"d": None}, ["new", "steady", "{t}/d"], ["d exists"]),
]
# 6. bookkeeping files that are folders, with each folder option
BAD += [(f"{name} a folder {opt}".strip(), {"c.toml": STEADY, f"o/{name}": None},
         ["run", "{t}/c.toml", "--out", "{t}/o", *([opt] if opt else [])],
         [f"{name} is a folder", "pft keeps", "remove it"])
        for name in (".pft_files", ".pft_run.json", ".pft.lock")
        for opt in ("", "--overwrite", "--resume")]
# 10. a sweep that repeats a point
BAD += [
    ("sweep list repeats a point", {"base.toml": STEADY, "s.toml": SWEEP.format(
        mode="list", axes='{ "steady.h" = [10.0, 11.0, 10.0], "steady.degree" = [2, 1, 2] }')},
     ["run", "{t}/s.toml"], ["[sweep] points 0 and 2", "are the same case",
                             "steady.h = 10.0, steady.degree = 2"]),
    ("sweep grid repeats a value", {"base.toml": STEADY, "s.toml": SWEEP.format(
        mode="grid", axes='{ "steady.h" = [10.0, 10.0] }')},
     ["run", "{t}/s.toml"], ["[sweep] points 0 and 1", "are the same case"]),
]

# 11. a stability table whose h_start and h_stop columns are swapped; sweep outputs that
# no point gives (checked on the first point that ran)
CALIBRATE = ('kind = "calibrate"\n[calibrate]\nfree = ["A"]\nmax_nfev = 2\n'
             '[[calibrate.data]]\nfile = "st.csv"\nkind = "stability"\n')
BAD += [
    ("stability h_start below h_stop on every row", {"c.toml": CALIBRATE, "st.csv": (
        "angle_deg,h_stop,h_start\n34.1,8.05,3.58\n34.7,5.53,3.37\n32.0,7.0,\n")},
     ["calibrate", "{t}/c.toml", "--out", "{t}/o"],
     ["st.csv, line 2: h_start = 3.58 is below h_stop = 8.05", "look swapped"]),
    ("sweep outputs no point gives", {"base.toml": STEADY, "s.toml": SWEEP.format(
        mode="grid", axes='{ "steady.h" = [10.0] }') + 'outputs = ["flux", "fluxx"]\n'},
     ["run", "{t}/s.toml"], ["[sweep] outputs: 'fluxx' is not in the summary",
                             "did you mean 'flux'", "they give: A,"]),
]


# 12. inputs read without a bound or a check of what they are (F16, F27): devices, and
# files that are not there
STABILITY = ('kind = "stability"\n[stability]\nangles_deg = [33.0, 35.0]\n'
             'check_continuation = 0\n')
FIG6 = str(CASES / "fig6_stability.toml")
FIG6_SHORT = ["--set", "stability.angles_deg=[33,35]", "--set", "stability.check_continuation=0"]
ST_CSV = "angle_deg,h_stop,sigma_h_stop\n34.1,3.58,{sigma}\n34.7,{h},0.1\n"
BAD += [
    ("stability data a device", {}, ["run", FIG6, *FIG6_SHORT, "--set",
                                     'stability.data="/dev/zero"'],
     ["data file /dev/zero is not a regular file"]),
    ("calibrate data a device", {"c.toml": CALIBRATE.replace("st.csv", "/dev/zero")},
     ["calibrate", "{t}/c.toml", "--out", "{t}/o"], ["data file /dev/zero is not a regular file"]),
    ("findings --registry a device", {}, ["findings", "--registry", "/dev/zero"],
     ["findings registry /dev/zero is not a regular file"]),
    ("findings --render a device", {}, ["findings", "--render", "/dev/zero"],
     ["file to render /dev/zero is not a regular file"]),
    ("findings --render a missing file", {}, ["findings", "--render", "{t}/nonexist.md"],
     ["file to render not found", "nonexist.md"]),
    ("findings --render a folder", {"d": None}, ["findings", "--render", "{t}/d"],
     ["file to render", "is a folder"]),
    ("findings --render not UTF-8", {"r.md": b"<!-- pft:finding x -->\xff<!-- /pft:finding -->"},
     ["findings", "--render", "{t}/r.md"], ["r.md, line 1: not UTF-8"]),
    ("findings --registry missing", {}, ["findings", "--registry", "{t}/f.toml"],
     ["findings registry not found", "f.toml"]),
]
# 13. bytes that are not UTF-8 where no file name is (F22): the argument is named
BAD += [
    ("--set value not UTF-8", {"c.toml": STEADY}, ["run", "{t}/c.toml", "--set",
                                                   "name=" + os.fsdecode(b"\xff")],
     ["argument --set 'name=\\xff'", "the byte 0xff is not UTF-8"]),
    ("--set string value not UTF-8", {"c.toml": STEADY}, ["run", "{t}/c.toml", "--set",
                                                        'description="' + os.fsdecode(b"a\xe9")
                                                        + '"'], ["argument --set", "0xe9"]),
    ("--only not UTF-8", {}, ["reproduce", "--only", os.fsdecode(b"f\xff")],
     ["argument --only 'f\\xff'"]),
    ("data path under a folder whose name is not UTF-8",
     {os.fsdecode(b"d\xff/c.toml"): STABILITY + 'data = "m.csv"\n',
      os.fsdecode(b"d\xff/m.csv"): "angle_deg,h_stop\n33,5\n"},
     ["run", "{t}/" + os.fsdecode(b"d\xff/c.toml")],
     ["[stability] data = '", "d\\xff/m.csv' holds the byte 0xff", "case.toml"]),
]
# 14. manifest figure ids that are not plain names, or repeat (F20, F21)
FIGURE = '[[figure]]\nid = {id}\ncase = "c.toml"\n'
BAD += [(f"manifest figure id {fid}", {"m.toml": FIGURE.format(id=json.dumps(fid)),
                                        "c.toml": STEADY},
         ["reproduce", "--manifest", "{t}/m.toml"],
         [f"figure id {fid!r} is not a plain name", "OUT/<id>"])
        for fid in ("../../escaped_run", ".", "..", "a/b", "/abs", ".hidden", "x" * 101)]
BAD += [
    ("manifest figure id reserved", {"m.toml": FIGURE.format(id='"findings_check.csv"'),
                                     "c.toml": STEADY}, ["reproduce", "--manifest", "{t}/m.toml"],
     ["'findings_check.csv' is the name of a file pft reproduce writes"]),
    ("manifest figure id twice", {"m.toml": FIGURE.format(id='"a"') + FIGURE.format(id='"b"')
                                  + FIGURE.format(id='"a"'), "c.toml": STEADY},
     ["reproduce", "--manifest", "{t}/m.toml"], ["figure id 'a' appears twice",
                                                 "replace the first's outputs"]),
    ("manifest figure ids differ in case", {"m.toml": FIGURE.format(id='"a"')
                                            + FIGURE.format(id='"A"'), "c.toml": STEADY},
     ["reproduce", "--manifest", "{t}/m.toml"], ["figure ids 'a' and 'A' differ only in case"]),
    ("manifest figure id twice, --check", {"m.toml": FIGURE.format(id='"a"') * 2,
                                           "c.toml": STEADY},
     ["reproduce", "--check", "--manifest", "{t}/m.toml"], ["figure id 'a' appears twice"]),
]
# 15. messages (F29): sigmas whose weight overflows and values too large, named with
# file, line and column and without warnings before; inf where the range is open
BAD += [
    ("stability sigma 1e-308", {"c.toml": CALIBRATE, "st.csv": ST_CSV.format(sigma="1e-308",
                                                                             h=3.37)},
     ["calibrate", "{t}/c.toml", "--out", "{t}/o"],
     ["st.csv, line 2, column 'sigma_h_stop': 1e-308 is too small", "at least 1e-50"]),
    ("stability sigma 1e-60", {"c.toml": CALIBRATE, "st.csv": ST_CSV.format(sigma="1e-60",
                                                                            h=3.37)},
     ["calibrate", "{t}/c.toml", "--out", "{t}/o"], ["line 2, column 'sigma_h_stop'"]),
    ("stability h_stop 1e300", {"c.toml": CALIBRATE, "st.csv": ST_CSV.format(sigma="1",
                                                                             h="1e300")},
     ["calibrate", "{t}/c.toml", "--out", "{t}/o"],
     ["st.csv, line 3, column 'h_stop': 1e+300 is too large"]),
    ("dt_max inf", {}, ["run", SMALL, "--set", "time.dt_max=inf"],
     ["[time] dt_max = inf is not a finite number", "valid range is (0, inf)"]),
    ("scan_to inf", {}, ["run", str(CASES / "travelling_wave_32deg.toml"), "--set",
                         "travelling_wave.scan_to=inf"],
     ["[travelling_wave] scan_to = inf", "valid range is [0, inf)"]),
]
# 16. --workers checked as the [sweep] workers key (F30)
SWEEP_ONE = {"base.toml": STEADY, "s.toml": SWEEP.format(mode="list",
                                                         axes='{ "steady.h" = [10.0] }')}
BAD += [(f"--workers {w}", SWEEP_ONE, ["run", "{t}/s.toml", "--workers", w],
         [f"--workers = {w} is out of range", "[0, 4096]"])
        for w in ("-1", "4097", "99999999999999999999")]


@pytest.mark.parametrize("files,args,fragments", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_one_clear_line(files, args, fragments, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    make_files(tmp_path, files)
    args = [a.replace("{t}", str(tmp_path)) for a in args]
    if args[0] in ("run", "reproduce") and "--out" not in args and NO_OUT not in args:
        args += ["--out", str(tmp_path / "out")]
    args = [a for a in args if a != NO_OUT]  # (the case's own output_dir)
    quiet = ["-q"] if args[0] in ("run", "reproduce", "calibrate") else []
    rc, _, err = cli(args + quiet, capsys)
    one_clear_line(err, fragments)
    assert rc == 2


def test_new_into_an_unwritable_folder(tmp_path, capsys):
    folder = _unwritable_folder(tmp_path)
    rc, _, err = cli(["new", "steady", str(folder / "c.toml")], capsys)
    one_clear_line(err, ["cannot write", "c.toml", "permission denied"])
    assert rc == 2
    assert not (folder / "c.toml").exists()


# -- 7. PFT_DEBUG ---------------------------------------------------------------------

@pytest.mark.parametrize("value,on", [("1", True), ("true", True), ("YES", True),
                                      (" yes ", True), ("0", False), ("false", False),
                                      ("no", False), ("", False), ("2", False)])
def test_debug_only_for_1_true_yes(value, on):
    assert debug_enabled({"PFT_DEBUG": value}) is on
    assert debug_enabled({}) is False


@pytest.mark.parametrize("value", ["0", "false", "no", "off"])
def test_debug_off_values_keep_one_line(value, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PFT_DEBUG", value)
    rc, _, err = cli(["run", str(tmp_path / "missing.toml"), "-q"], capsys)
    one_clear_line(err, ["missing.toml"])
    assert rc == 2


def test_debug_on_shows_the_traceback(tmp_path, monkeypatch):
    from pft_fem.app.schema import CaseError

    monkeypatch.setenv("PFT_DEBUG", "1")
    with pytest.raises(CaseError, match="missing.toml"):
        main(["run", str(tmp_path / "missing.toml"), "-q"])


# -- 8. damaged mesh files, and the folder of a run refused while it read them ---------

def _damaged(tmp):
    good = tmp / "good.vtu"
    shutil.copy(MESH, good)
    data = good.read_bytes()
    (tmp / "trunc.vtu").write_bytes(data[: len(data) // 3])
    (tmp / "bad.vtu").write_bytes(np.random.default_rng(1).bytes(4000))
    (tmp / "empty.vtu").write_bytes(b"")
    (tmp / "folder.vtu").mkdir()
    return good


@pytest.mark.parametrize("name,fragments", [
    ("trunc.vtu", ["cannot read mesh file", "trunc.vtu", "damaged"]),
    ("bad.vtu", ["cannot read mesh file", "bad.vtu"]),
    ("empty.vtu", ["cannot read mesh file", "empty.vtu"]),
    ("folder.vtu", ["[avalanche] mesh", "folder.vtu is a folder"]),
    ("missing.vtu", ["[avalanche] mesh", "missing.vtu"]),
])
def test_damaged_mesh_one_line(name, fragments, tmp_path, capsys):
    _damaged(tmp_path)
    (tmp_path / "c.toml").write_text(MESH_CASE.format(mesh=name))
    rc, out, err = cli(["run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o"), "-q"],
                        capsys)
    one_clear_line(err, fragments)
    assert rc == 2
    assert "Error:" not in out  # meshio's own report is in the message, not printed


def test_mesh_reader_stops_meshio_exit(tmp_path):
    from pft_fem.avalanche.mesh import MeshError, load_reference_mesh

    _damaged(tmp_path)
    for name in ("trunc.vtu", "bad.vtu"):
        with pytest.raises(MeshError, match=f"cannot read mesh file .*{name}"):
            load_reference_mesh(tmp_path / name, 100.0)  # not SystemExit
    ref = load_reference_mesh(tmp_path / "good.vtu", 100.0)
    assert (ref.Nx, ref.Nz) == (200, 30)


def test_rerun_after_a_refused_mesh_takes_the_folder(tmp_path, capsys):
    """A run refused while it read its mesh leaves only its case.toml and
    provenance.toml: the corrected rerun into the same --out is accepted (no
    --overwrite), and the finished run's folder is then refused as before."""
    _damaged(tmp_path)
    out = tmp_path / "o"
    for name in ("trunc.vtu", "bad.vtu"):
        (tmp_path / "c.toml").write_text(MESH_CASE.format(mesh=name))
        rc, _, err = cli(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q"], capsys)
        one_clear_line(err, ["cannot read mesh file", name])  # not "already holds"
        assert rc == 2
        assert json.loads((out / ".pft_run.json").read_text())["status"] == "unfinished"
    (tmp_path / "c.toml").write_text(MESH_CASE.format(mesh="good.vtu"))
    rc, _, err = cli(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q"], capsys)
    assert rc == 0, err
    assert (out / "summary.csv").is_file()
    assert json.loads((out / ".pft_run.json").read_text())["status"] == "finished"
    rc, _, err = cli(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q"], capsys)
    one_clear_line(err, ["already holds a finished run", "--overwrite"])
    assert rc == 2


def test_unfinished_run_with_outputs_is_still_refused(tmp_path, capsys):
    (tmp_path / "c.toml").write_text(STEADY)
    out = tmp_path / "o"
    assert cli(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q"], capsys)[0] == 0
    rec = json.loads((out / ".pft_run.json").read_text())
    rec["status"] = "unfinished"  # as if it had stopped after its first outputs
    (out / ".pft_run.json").write_text(json.dumps(rec))
    rc, _, err = cli(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q"], capsys)
    one_clear_line(err, ["already holds a unfinished run", "profile.csv"])
    assert rc == 2
    (out / "profile.csv").unlink()
    (out / "mine.txt").write_text("not pft's")  # a file pft did not write: never replaced
    rc, _, err = cli(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q"], capsys)
    one_clear_line(err, ["already holds"])
    assert rc == 2


# -- 10. a sweep whose every point failed ------------------------------------------------

@pytest.mark.parametrize("depths,rc,failed", [([1.0, 2.0], 1, 2), pytest.param(
    [1.0, 10.0], 0, 1, marks=pytest.mark.slow)])  # (one point runs: 5 s)
def test_sweep_exit_code_counts_failures(depths, rc, failed, tmp_path, capsys):
    (tmp_path / "base.toml").write_text(STEADY)
    (tmp_path / "s.toml").write_text(SWEEP.format(mode="list", axes=f'{{ "steady.h" = '
                                                  f'{depths} }}'))
    args = ["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "-q"]
    got, out, err = cli(args, capsys)
    assert got == rc
    assert f"{failed} failed" in out
    if rc:
        one_clear_line(err, ["sweep failed: every point failed (2 of 2", "sweep.csv"])
        # the cached failures on --resume: still every point failed
        got, _, err = cli(args + ["--resume"], capsys)
        assert got == 1
        one_clear_line(err, ["every point failed (2 of 2"])
    else:
        assert "Traceback" not in err and "sweep failed" not in err


# -- 12. FIFOs are refused, not read (a read would block): in a subprocess, with a timeout -

def _pft(args, cwd, timeout=120, **kw):
    """``pft ARGS`` in a child process: ``(exit code, stderr)``."""
    p = subprocess.run([sys.executable, "-m", "pft_fem", *args], cwd=cwd, timeout=timeout,
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, **kw)
    return p.returncode, p.stderr


@pytest.mark.parametrize("what,args,fragment", [
    ("registry", ["findings", "--registry", "{fifo}"], "findings registry"),
    ("render", ["findings", "--render", "{fifo}"], "file to render"),
    ("stability data", ["run", FIG6, *FIG6_SHORT, "--set", 'stability.data="{fifo}"', "--out",
                        "o", "-q"], "data file"),
    ("calibrate data", ["calibrate", "c.toml", "--out", "o", "-q"], "data file"),
])
def test_fifo_input_refused_without_blocking(what, args, fragment, tmp_path):
    fifo = tmp_path / "ff"
    os.mkfifo(fifo)
    (tmp_path / "c.toml").write_text(CALIBRATE.replace("st.csv", str(fifo)))
    rc, err = _pft([a.replace("{fifo}", str(fifo)) for a in args], tmp_path, timeout=60)
    one_clear_line(err, [f"{fragment} {fifo} is not a regular file"])
    assert rc == 2


def test_registry_output_fifo_refused(tmp_path):
    """A value the registry reads from an output that is a FIFO: refused, not read."""
    from pft_fem.app import findings as registry
    from pft_fem.app.schema import CaseError

    os.mkfifo(tmp_path / "summary.csv")
    f = registry.Finding("x", "result", "steady", 1.0, "fig", {"file": "summary.csv",
                                                               "column": "h"}, tolerance=0.1)
    with pytest.raises(CaseError, match="output file .*summary.csv is not a regular file"):
        registry.read_value(f, tmp_path)


# -- 13. output piped into a reader that has gone (F25) ---------------------------------

@pytest.mark.parametrize("args", [["keys"], ["keys", "steady"], ["new", "steady"], ["--help"],
                                  ["run", str(CASES / "steady_32deg.toml"), "--out", "o", "-q"]],
                         ids=["keys", "keys steady", "new", "--help", "run"])
def test_closed_pipe_ends_quietly(args, tmp_path):
    read, write = os.pipe()
    os.close(read)  # the reader is gone before pft writes a byte
    try:
        p = subprocess.run([sys.executable, "-m", "pft_fem", *args], cwd=tmp_path, timeout=120,
                           stdout=write, stderr=subprocess.PIPE, text=True)
    finally:
        os.close(write)
    assert p.stderr == ""  # no traceback, no "Exception ignored"
    assert p.returncode in (0, 141)


def test_other_broken_pipe_is_a_bug(monkeypatch, capsys):
    """A BrokenPipeError that is not the output's (its reader is there) is not hidden."""
    import pft_fem.app.tomlout as tomlout

    def broken(*args, **kwargs):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(tomlout, "key_line", broken)  # as pft keys writes its first key
    with pytest.raises(BrokenPipeError):
        main(["keys"])


# -- 14. file names with bytes that are not UTF-8 (F22): the run works, records escaped -

def test_names_not_utf8_run_and_are_recorded_escaped(tmp_path, capsys, monkeypatch):
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    monkeypatch.chdir(tmp_path)
    case = tmp_path / os.fsdecode(b"s\xff.toml")
    case.write_text(STEADY)
    out = tmp_path / os.fsdecode(b"o/\xfe")
    rc, _, err = cli(["run", str(case), "--out", str(out), "-q"], capsys)
    assert rc == 0, err
    prov = (out / "provenance.toml").read_text(encoding="utf-8")
    run = tomllib.loads(prov)["run"]
    assert run["case_file"].endswith("s\\xff.toml")
    assert run["output_folder"].endswith("o/\\xfe")
    assert "\\xff" in run["command"]
    # case.toml runs the same case again
    rc, _, err = cli(["run", str(out / "case.toml"), "--out", str(tmp_path / "again"), "-q"],
                     capsys)
    assert rc == 0, err
    new = tmp_path / os.fsdecode(b"n\xff.toml")
    rc, out_text, err = cli(["new", "steady", str(new)], capsys)
    assert rc == 0, err
    assert "pft run n\\xff.toml" in new.read_text(encoding="utf-8")


# -- 15. every printed range is the range checked (F29): an infinite bound is open ------

def test_infinite_bounds_are_open():
    """A number key's check refuses inf (and nan): where a bound is infinite, the key
    declares it open, so `pft keys` and the error print the range that is checked."""
    from pft_fem.app.registry import SCHEMAS

    closed = [f"{kind}: [{sec}] {k} {spec.range_text()}"
              for kind, secs in SCHEMAS.items() for sec, keys in secs.items()
              for k, spec in keys.items() if spec.type in ("float", "int") and spec.bounded
              and ((math.isinf(spec.high) and not spec.high_open)
                   or (math.isinf(spec.low) and not spec.low_open))]
    assert not closed
