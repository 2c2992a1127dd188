"""pft_fem.io.read_text_file: the one bounded reader of text inputs (case files,
measurement tables).  Whatever the path is, it returns the text or raises one clear
error naming the file, and never blocks or reads without bound."""

import os
import signal
import stat
from pathlib import Path

import pytest

from pft_fem.app.runner import load_case
from pft_fem.app.schema import CaseError
from pft_fem.io import read_text_file

LIMIT = 1000


class Refused(ValueError):
    pass


def _fifo(tmp):
    p = tmp / "pipe.toml"
    os.mkfifo(p)
    return p


def _folder(tmp):
    p = tmp / "folder.toml"
    p.mkdir()
    return p


def _large(tmp):
    p = tmp / "large.toml"
    p.write_bytes(b"# x\n" * LIMIT)
    return p


def _not_utf8(tmp):
    p = tmp / "latin1.toml"
    p.write_bytes(b'name = "ok"\nlabel = "caf\xe9"\n')
    return p


def _missing(tmp):
    return tmp / "absent.toml"


CASES = [  # (what the path is, make it, fragments of the one-line error)
    ("/dev/zero (a device, st_size 0)", lambda tmp: Path("/dev/zero"),
     ["/dev/zero", "not a regular file"]),
    ("a FIFO nobody writes to", _fifo, ["pipe.toml", "not a regular file"]),
    ("a directory", _folder, ["folder.toml", "is a folder"]),
    ("a file over the limit", _large, ["large.toml", f"{4 * LIMIT} bytes",
                                       f"more than the limit of {LIMIT}"]),
    ("a file not in UTF-8", _not_utf8, ["latin1.toml, line 2", "not UTF-8", "0xe9"]),
    ("a missing file", _missing, ["absent.toml", "not found"]),
]


def _alarm(signum, frame):
    raise TimeoutError("read_text_file blocked")


@pytest.mark.parametrize("label,make,fragments", CASES, ids=[c[0] for c in CASES])
def test_refused_with_one_line_naming_the_file(tmp_path, label, make, fragments):
    path = make(tmp_path)
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(5)  # a FIFO opened for reading without O_NONBLOCK would block here
    try:
        with pytest.raises(Refused) as e:
            read_text_file(path, "case file", LIMIT, Refused)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    msg = str(e.value)
    assert "\n" not in msg
    for f in fragments:
        assert f in msg, (label, msg)


def test_the_bound_holds_when_the_size_is_not_known(tmp_path):
    """A regular file whose st_size says 0 but that holds more (files of /proc) is
    read only up to the limit and refused."""
    p = Path("/proc/self/maps")
    if not p.exists() or p.stat().st_size != 0 or not stat.S_ISREG(p.stat().st_mode):
        pytest.skip("no /proc file of size 0 here")
    with pytest.raises(Refused, match=r"maps is more than 10 bytes, the limit"):
        read_text_file(p, "table", 10, Refused)
    assert len(read_text_file(p, "table", 10**7, Refused)) > 10  # the same file, a larger bound


def test_what_is_read_is_the_text(tmp_path):
    p = tmp_path / "ok.toml"
    p.write_bytes("\ufeffname = \"Ünïcode\"\n".encode())  # a byte-order mark is dropped
    assert read_text_file(p, limit=LIMIT) == 'name = "Ünïcode"\n'
    exact = tmp_path / "exact.toml"
    exact.write_bytes(b"x" * LIMIT)  # the limit itself is allowed
    assert len(read_text_file(exact, limit=LIMIT)) == LIMIT
    exact.write_bytes(b"x" * (LIMIT + 1))
    with pytest.raises(ValueError, match="more than the limit"):
        read_text_file(exact, limit=LIMIT)


@pytest.mark.parametrize("path", ["/dev/zero", "FIFO"])
def test_case_files_use_it(tmp_path, path):
    """pft run of a device or a pipe stops with a CaseError at once."""
    if path == "FIFO":
        path = _fifo(tmp_path)
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(5)
    try:
        with pytest.raises(CaseError, match="not a regular file"):
            load_case(path)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
