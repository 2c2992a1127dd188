"""The run folder: one run at a time, never mixed with the files of another run.

:class:`RunFolder` is entered by :func:`~pft_fem.app.runner.run_case` around every
run of every kind:

* the folder is created (a clear :class:`FolderError` when ``--out`` is a file,
  lies under a file, or cannot be written);
* it is locked (``.pft.lock``, an advisory ``flock`` released by the operating
  system when the holder dies, with the holder's pid and host): a second run into
  it stops at once and says who holds it;
* temporary files left by a killed run (``.pft-tmp.*``) are removed;
* a folder that holds anything else is refused unless ``overwrite`` (the files
  this package wrote there are removed first, listed in ``.pft_files``; files it
  did not write are never removed, and they make the folder unusable) or
  ``resume`` (the folder's run, ``.pft_run.json``, must be of the same kind and
  case: a key that changed is named, unless the kind lets it change on resume); a
  folder whose run stopped before its first output (refused while reading its
  inputs, or killed then: only its ``case.toml`` and ``provenance.toml`` are there)
  is taken by the next run as it is; a resumed run is refused before it writes
  anything when a file its run wrote is now a folder or a pipe, or when a file it
  would write (``case.toml``, ``provenance.toml``, and the kind's ``writes``) is there
  and not its run's;
* only the entries of ``.pft_files`` that lie inside the folder (not absolute, not
  through ``..`` or a symbolic link to another folder) are the run's; an
  ``--overwrite`` removes them and then only the folders that held them and are left
  empty (a user's empty folder is kept);
* a bookkeeping file (``.pft.lock``, ``.pft_files``, ``.pft_run.json``) that is a
  symbolic link, a folder, a pipe or a device (or, the lock and the list, written in
  place, has another hard link) is a clear :class:`FolderError` naming it;
* every file written while the run holds the folder is added to ``.pft_files``
  before it is renamed into place (see :func:`pft_fem.io.add_recorder`); a write over
  a file that is there and not in that list (the run did not write it) is refused
  then, a :class:`FolderError` naming it, and the file is left as it was.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from pathlib import Path

from ..io import TMP_PREFIX, add_recorder, atomic_write, describe_os_error, remove_recorder
from .schema import CaseError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

__all__ = ["RunFolder", "FolderError", "LOCK", "JOURNAL", "RECORD", "INPUT_FILES", "journal",
           "clear",
           "changed_keys", "prepare_folder"]

LOCK = ".pft.lock"
JOURNAL = ".pft_files"
RECORD = ".pft_run.json"
OWN = frozenset({LOCK, JOURNAL, RECORD})
#: the files that describe a run rather than being its outputs (written by
#: :func:`pft_fem.app.provenance.record` before the run starts): a folder whose
#: unfinished run left only these is taken by the next run without ``--overwrite``
DESCRIPTIONS = frozenset({"case.toml", "provenance.toml"})
#: the entry of a run's case that holds the content digests of the files it reads
INPUT_FILES = "input_files"


class FolderError(CaseError):
    """An output folder that cannot be used (a file, unwritable, busy, holding a run)."""


#: what each bookkeeping file holds (for the messages)
_HOLDS = {LOCK: "the lock of the folder's run", JOURNAL: "the list of the files a run wrote",
          RECORD: "the record of the folder's run"}


def _bookkeeping(path: Path) -> bool:
    """Whether the bookkeeping file ``path`` (``.pft.lock``, ``.pft_files``,
    ``.pft_run.json``) exists; a :class:`FolderError` naming it when it is a symbolic
    link (pft would write the lock or the list through it, into the file it points at),
    a folder, a pipe or a device (pft reads and writes only a regular file there, and a
    pipe would block the read) or cannot be looked at."""
    import stat

    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return False
    except OSError as e:
        raise FolderError(f"output folder {path.parent}: cannot read {path}: "
                          f"{e.strerror or e}") from None
    if stat.S_ISREG(st.st_mode) and (st.st_nlink == 1 or path.name == RECORD):
        return True
    if stat.S_ISREG(st.st_mode):  # the lock and the list are written in place
        holds = _HOLDS.get(path.name, "its bookkeeping")
        raise FolderError(f"output folder {path.parent}: {path.name} has {st.st_nlink - 1} "
                          "other hard link(s): it is also another file, which pft would "
                          f"write {holds} into; replace it by a copy of its own (cp, then "
                          "mv over it), or choose another --out")
    what = ("a symbolic link" if stat.S_ISLNK(st.st_mode) else
            "a folder" if stat.S_ISDIR(st.st_mode) else
            "not a regular file (a pipe or device)")
    raise FolderError(f"output folder {path.parent}: {path.name} is {what}, but pft keeps "
                      f"{_HOLDS.get(path.name, 'its bookkeeping')} in a file of that name: "
                      "remove it, or choose another --out")


def _open_bookkeeping(path: Path, mode: str):
    """``path`` opened for appending (``mode`` ``"a"`` or ``"a+"``), created if missing,
    never through a symbolic link (``O_NOFOLLOW``) and never blocking on a pipe put
    there since :func:`_bookkeeping` looked; an ``OSError`` else."""
    import stat

    flags = (os.O_CREAT | os.O_APPEND | (os.O_RDWR if "+" in mode else os.O_WRONLY)
             | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    fd = os.open(path, flags, 0o666)
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise OSError(0, "not a regular file")
    return os.fdopen(fd, mode)


def _read_bookkeeping(path: Path) -> str | None:
    """The text of a bookkeeping file (None if there is none), or a :class:`FolderError`."""
    if not _bookkeeping(path):
        return None
    try:
        return path.read_text(errors="replace")
    except OSError as e:
        raise FolderError(f"output folder {path.parent}: cannot read {path}: "
                          f"{e.strerror or e}") from None


def _refuse_special(out: Path):
    """A file-system root or the home folder is never a run folder (a run would lock
    it and an ``--overwrite`` would judge everything below it)."""
    try:
        real = out.resolve()
        home = Path.home().resolve()
    except (OSError, RuntimeError):
        return
    if real == Path(real.anchor):
        raise FolderError(f"output folder {out} is the root of the file system: choose a "
                          "folder of its own for the run (e.g. --out out/run)")
    if real == home:
        raise FolderError(f"output folder {out} is the home folder: choose a folder of its "
                          "own for the run (e.g. --out ~/pft-runs/run)")


def prepare_folder(out: Path) -> Path:
    """Create ``out`` (and its parents) or say clearly why it cannot be."""
    out = Path(out)
    _refuse_special(out)
    if out.exists() and not out.is_dir():
        raise FolderError(f"output folder {out} is a file, not a folder: choose another --out")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise FolderError(f"output folder {out}: {parent} is a file, not a folder")
            break
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise FolderError(f"output folder {out}: " + describe_os_error(e, out)) from None
    return out


def _files(folder: Path, top_only=False):
    """Entries of ``folder`` that are not this package's bookkeeping files."""
    return sorted(p.name for p in folder.iterdir() if p.name not in OWN
                  and not p.name.startswith(TMP_PREFIX))


def _remove_temporaries(folder: Path):
    """The temporaries a killed run of this folder left, in the folder itself (not
    below it: a folder inside may be another run's, writing now)."""
    for p in folder.iterdir():
        if p.name.startswith(TMP_PREFIX) and p.is_file():
            with contextlib.suppress(OSError):
                p.unlink()


def _part_of(run_folder: Path, folder: Path) -> bool:
    """Whether the run in ``run_folder`` was made as a part of the run of ``folder``
    (a sweep's point: its record names the sweep's folder, relative to its own)."""
    try:
        rec = json.loads(_read_bookkeeping(run_folder / RECORD) or "null")
        parent = rec.get("part_of") if isinstance(rec, dict) else None
        return (isinstance(parent, str) and bool(parent)
                and os.path.realpath(run_folder / parent) == os.path.realpath(folder))
    except (OSError, ValueError):  # (a FolderError too: not a record of a part)
        return False


def _other_runs(folder: Path):
    """Folders below ``folder`` that hold a run of their own (a ``.pft_run.json``) that
    is not a part of the run of ``folder``."""
    return sorted(Path(root) for root, _, names in os.walk(folder)
                  if RECORD in names and Path(root) != folder
                  and not _part_of(Path(root), folder))


def _own_files(folder: Path):
    """The files this package wrote for the run of ``folder``: those its ``.pft_files``
    lists and those of the folders inside it that are parts of it (a sweep's points:
    a ``.pft_files`` and no run record of their own), with the bookkeeping files.
    A folder inside that holds a run of its own is another run's, never its."""
    own = []
    others = _other_runs(folder)
    for root, _, names in os.walk(folder):
        r = Path(root)
        if JOURNAL not in names or any(r == o or o in r.parents for o in others):
            continue
        for rel in (_read_bookkeeping(r / JOURNAL) or "").splitlines():
            p = _entry(r, rel)
            if p is not None and (p.is_file() or p.is_symlink()):
                own.append(p)
        keep = (LOCK,) if r == folder else ()  # the top folder's lock is held by this run
        own += [r / n for n in (RECORD, JOURNAL, LOCK) if n in names and n not in keep]
    return own


def _entry(folder: Path, rel: str):
    """The file a line ``rel`` of ``folder``'s ``.pft_files`` names, or None when it does
    not name a file inside ``folder``: empty, absolute, through ``..``, or through a
    folder that is a symbolic link to somewhere else (the folder that holds it must
    resolve inside ``folder``; the file itself may be a link, removed as a link)."""
    if not rel or "\0" in rel or os.path.isabs(rel) or ".." in Path(rel).parts:
        return None
    p = folder / rel
    top = os.path.realpath(folder)
    where = os.path.realpath(p.parent)
    if where != top and not where.startswith(top.rstrip(os.sep) + os.sep):
        return None
    return p


def _foreign_files(folder: Path):
    """Files under ``folder`` that this package did not write (relative names)."""
    own = {os.path.abspath(p) for p in _own_files(folder)}
    out = []
    for root, _, names in os.walk(folder):
        if root != str(folder) and not names and not os.listdir(root):
            continue
        for n in names:
            p = os.path.join(root, n)
            if os.path.abspath(p) in own or n.startswith(TMP_PREFIX):
                continue
            if root == str(folder) and n == LOCK:
                continue
            out.append(os.path.relpath(p, folder))
    return sorted(out)


def clear(folder: Path):
    """Remove the files this package wrote in ``folder`` (and in the run folders
    inside it), as listed in their ``.pft_files``; then the folders that held them
    and are left empty (a folder the run did not put a file in is kept, even empty)."""
    folder = Path(folder)
    top = os.path.abspath(folder)
    held = set()
    for p in _own_files(folder):
        with contextlib.suppress(OSError):
            p.unlink()
        d = os.path.dirname(os.path.abspath(p))
        while d != top and d.startswith(top + os.sep) and d not in held:
            held.add(d)  # the file's folder, and the folders above it up to ``folder``
            d = os.path.dirname(d)
    for d in sorted(held, key=len, reverse=True):  # the deepest first
        with contextlib.suppress(OSError):
            os.rmdir(d)  # only if empty


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def changed_keys(old: dict, new: dict, may_change=()) -> list:
    """``[(key, old value, new value)]`` of the keys that differ (dotted names),
    except those in ``may_change``."""
    a, b = _flatten(old), _flatten(new)
    out = []
    for k in sorted(set(a) | set(b)):
        if k in may_change or k.split(".")[0] in may_change:
            continue
        if a.get(k, "<not set>") != b.get(k, "<not set>"):
            out.append((k, a.get(k, "<not set>"), b.get(k, "<not set>")))
    return out


class _Journal:
    """Appends the paths written under ``folder`` to its ``.pft_files``; and refuses (a
    :class:`FolderError` naming it, raised before the file is replaced) a write over a
    file that is there and is not in that list: the run did not write it (a folder
    below with a ``.pft_files`` of its own is that folder's run's to judge)."""

    def __init__(self, folder: Path):
        self.top = os.path.abspath(folder)
        self.folder = self.top + os.sep
        self.path = Path(folder) / JOURNAL
        self.seen = set((_read_bookkeeping(self.path) or "").splitlines())
        try:
            self.fh = _open_bookkeeping(self.path, "a+")  # kept open while the run writes
        except OSError as e:
            raise FolderError(f"output folder {folder}: " + describe_os_error(e, self.path)) \
                from None

    def __call__(self, path):
        p = os.path.abspath(path)
        if not p.startswith(self.folder):
            return
        rel = p[len(self.folder):]
        if rel in self.seen or os.path.basename(rel) in OWN:
            return
        if os.path.lexists(p) and not self._listed(rel) and not self._nested(p):
            raise FolderError(
                f"output folder {self.top}: {rel} is there but this run did not write it "
                f"(it is not in the folder's {JOURNAL}), and the run would replace it: move "
                "it away (or choose another --out); pft replaces only its own files")
        self.seen.add(rel)
        self.fh.write(rel + "\n")
        self.fh.flush()

    def _listed(self, rel) -> bool:
        """Whether ``rel`` is in the list on disk (a forked child of this run, drawing
        figures, appends there)."""
        with contextlib.suppress(OSError, ValueError):  # (pread: the offset is shared)
            fd = self.fh.fileno()
            text = os.pread(fd, os.fstat(fd).st_size, 0).decode(errors="replace")
            self.seen |= set(text.splitlines())
        return rel in self.seen

    def _nested(self, p) -> bool:
        """Whether ``p`` lies in a folder below this one that keeps a list of its own."""
        d = os.path.dirname(p)
        while d.startswith(self.folder):
            if os.path.lexists(os.path.join(d, JOURNAL)):
                return True
            d = os.path.dirname(d)
        return False

    def close(self):
        self.fh.close()


@contextlib.contextmanager
def journal(folder):
    """Record the files written under ``folder`` in its ``.pft_files`` (for a write
    outside a :class:`RunFolder`, e.g. a sweep point's ``result.json``)."""
    j = _Journal(Path(folder))
    add_recorder(j)
    try:
        yield
    finally:
        remove_recorder(j)
        j.close()


def _holder(path: Path) -> str:
    try:
        info = json.loads(path.read_text())
        return (f"pid {info.get('pid')} on host {info.get('host')}, since "
                f"{info.get('since')} ({info.get('what', 'a run')})")
    except (OSError, ValueError, AttributeError):
        return "another process"


def _try_flock(fh, wait: float = 2.0) -> bool:
    """Take the lock, waiting up to ``wait`` seconds for a holder that is just ending."""
    t0 = time.monotonic()
    while True:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except OSError:
            if time.monotonic() - t0 > wait:
                return False
            time.sleep(0.1)


class RunFolder:
    """``with RunFolder(out, kind, case_dict, ...):`` the run of one case in ``out``.

    ``may_change``: keys (dotted, or whole sections) a resumed run may change;
    ``"*"``: any.  ``rerun``: on ``resume``, the kind has nothing to continue from,
    so the folder's files are cleared (the case must still be the same).  ``part_of``:
    the folder of the run this one is a part of (a sweep's point), which an
    ``--overwrite`` of that run then removes with it.  ``writes``: whether the run
    writes (or removes) a file of a given name in the folder; on ``resume`` a file of
    such a name that the folder's run did not write is refused before anything is
    written (without ``writes``, only ``case.toml`` and ``provenance.toml`` are known
    in advance; any other such file is refused when the run comes to write it)."""

    def __init__(self, out, kind: str, case: dict, resume=False, overwrite=False,
                 may_change=(), rerun=False, what="", part_of=None, writes=None):
        self.out = Path(out)
        self.writes = writes  # name -> whether the run writes (or removes) a file of that name
        self.part_of = part_of  # the folder of the run this one is a part of (a sweep)
        self.kind, self.case = kind, case
        self.resume, self.overwrite = resume, overwrite
        self.may_change = set(may_change) | {"name", "description", "output_dir"}
        self.rerun = rerun
        self.what = what
        self._lock_fh = None
        self._journal = None

    # -- the lock -------------------------------------------------------------------
    def _lock(self):
        path = self.out / LOCK
        _bookkeeping(path)
        try:
            fh = _open_bookkeeping(path, "a+")  # held for the run
        except OSError as e:
            raise FolderError(f"output folder {self.out}: " + describe_os_error(e, path)) from None
        if fcntl is not None and not _try_flock(fh):
            fh.close()
            raise FolderError(f"output folder {self.out} is in use by another run: "
                              f"{_holder(path)}; wait for it or choose another --out")
        info = {"pid": os.getpid(), "host": socket.gethostname(),
                "since": time.strftime("%Y-%m-%d %H:%M:%S"), "what": self.what or self.kind}
        try:
            fh.seek(0)
            fh.truncate()
            fh.write(json.dumps(info))
            fh.flush()
        except OSError as e:
            fh.close()
            raise FolderError(f"output folder {self.out}: " + describe_os_error(e, path)) from None
        self._lock_fh = fh
        try:  # the other bookkeeping files, before anything reads or replaces them
            for name in (JOURNAL, RECORD):
                _bookkeeping(self.out / name)
        except FolderError:
            self._unlock()
            raise

    def _unlock(self):
        if self._lock_fh is not None:
            with contextlib.suppress(OSError):
                self._lock_fh.seek(0)
                self._lock_fh.truncate()
            self._lock_fh.close()  # releases the flock
            self._lock_fh = None

    # -- what the folder holds --------------------------------------------------------
    def _record(self):
        text = _read_bookkeeping(self.out / RECORD)
        if text is None:
            return None
        try:
            rec = json.loads(text)
        except ValueError:
            return None
        return rec if isinstance(rec, dict) else None

    def _examine(self):
        names = _files(self.out)
        if not names:
            return
        shown = ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")
        if self.overwrite:
            if self._record() is None:
                others = _other_runs(self.out)
                runs = ", ".join(str(o.relative_to(self.out)) for o in others[:3])
                what = (f"runs of their own ({runs}{', ...' if len(others) > 3 else ''})"
                        if others else f"files ({shown})")
                raise FolderError(
                    f"output folder {self.out} is not a run's folder: it holds {what} and no "
                    "run of pft; --overwrite replaces only a run made into that folder: "
                    "choose a folder of its own (or the run's folder itself)")
            left = _foreign_files(self.out)
            if not left:
                clear(self.out)
            else:
                raise FolderError(
                    f"output folder {self.out} holds files that pft did not write there "
                    f"({', '.join(left[:4])}{', ...' if len(left) > 4 else ''}); --overwrite "
                    "removes only a run's own files: remove them or choose another --out")
            return
        rec = self._record()
        if not self.resume and self._left_nothing(rec):
            clear(self.out)  # a run that stopped before any output: nothing to keep
            return
        if not self.resume:
            state = f"a {rec.get('status', 'unfinished')} run" if rec else "files"
            raise FolderError(f"output folder {self.out} already holds {state} ({shown}): use "
                              "--overwrite to replace it, --resume to continue it, or choose "
                              "another --out")
        if rec is None:
            raise FolderError(f"output folder {self.out} holds files but no run of pft ({shown}); "
                              "--resume continues only a run of pft: choose another --out")
        if rec.get("kind") != self.kind:
            raise FolderError(f"--resume: output folder {self.out} holds a run of kind "
                              f"{rec.get('kind')!r}, this case is of kind {self.kind!r}: use "
                              "--overwrite to replace it or choose another --out")
        self._check_same_case(rec)
        self._check_resumed_files()
        if self.rerun:
            clear(self.out)

    def _check_resumed_files(self):
        """Before a resumed run writes anything: every file the folder's run wrote that
        is still there is a regular file (a pipe put in its place would block the
        resume reading it), and no file the run will write or remove is one it did not
        write (a user's ``wave.png``)."""
        import stat

        listed = [rel for rel in (_read_bookkeeping(self.out / JOURNAL) or "").splitlines()
                  if _entry(self.out, rel) is not None]
        for rel in listed:
            try:
                st = os.stat(self.out / rel)
            except OSError:  # gone (the run writes it again) or a dangling link
                continue
            if not stat.S_ISREG(st.st_mode):
                what = "a folder" if stat.S_ISDIR(st.st_mode) else \
                    "not a regular file (a pipe, device or socket)"
                raise FolderError(f"--resume: {self.out / rel}, a file of the run in "
                                  f"{self.out}, is {what} now: the resume would read or "
                                  "replace it; remove it (or choose another --out)")
        own = set(listed) | OWN
        writes = self.writes or (lambda name: False)
        for name in _files(self.out):
            if name not in own and (name in DESCRIPTIONS or writes(name)):
                raise FolderError(f"--resume: {self.out / name} is not a file of the run "
                                  f"in {self.out} (it is not in its {JOURNAL}), and the "
                                  "resumed run would replace or remove it: move it away, "
                                  "or choose another --out; pft replaces only its own files")

    def _left_nothing(self, rec) -> bool:
        """Whether the folder holds only what a run that stopped before its first output
        left (a run refused while it read its inputs, or killed then): its record says
        it did not finish, and every file in it is that run's :data:`DESCRIPTIONS`."""
        if rec is None or rec.get("status") not in ("unfinished", "running"):
            return False
        own = {os.path.relpath(p, self.out) for p in _own_files(self.out)}
        return (not _foreign_files(self.out) and not _other_runs(self.out)
                and own - OWN <= DESCRIPTIONS)

    def _check_same_case(self, rec):
        if "*" in self.may_change:
            return
        old_case = rec.get("case", {})
        old_files = old_case.get(INPUT_FILES, {}) if isinstance(old_case, dict) else {}
        files = self.case.get(INPUT_FILES, {})
        changed = sorted(f for f in set(old_files) & set(files) if old_files[f] != files[f])
        if changed:
            raise FolderError(
                f"--resume: the file {changed[0]} changed since the run began (its contents "
                f"differ{f'; also {len(changed) - 1} more' if len(changed) > 1 else ''}); "
                "a resumed run must read what the run it continues read: restore the file, "
                "or use --overwrite to start again with it")
        diff = changed_keys(old_case, self.case, self.may_change | {INPUT_FILES})
        if diff:
            k, a, b = diff[0]
            more = f" (and {len(diff) - 1} more: {', '.join(d[0] for d in diff[1:4])})" \
                if len(diff) > 1 else ""
            allowed = sorted(self.may_change - {"name", "description", "output_dir"})
            raise FolderError(
                f"--resume: {k} changed from {_short(a)} to {_short(b)}{more}; a resumed run "
                "must have the settings of the run it continues"
                + (f" (it may change only {', '.join(allowed)})" if allowed else "")
                + ": use --overwrite to start again or choose another --out")

    def _write_record(self, status):
        rec = {"kind": self.kind, "status": status, "case": self.case}
        if self.part_of is not None:
            rec["part_of"] = os.path.relpath(os.path.abspath(self.part_of),
                                             os.path.abspath(self.out))
        try:
            with atomic_write(self.out / RECORD, "w") as fh:
                json.dump(rec, fh, default=str)
        except OSError:
            if status == "running":
                raise

    # -- entering and leaving -------------------------------------------------------
    def __enter__(self):
        prepare_folder(self.out)
        self._lock()
        try:
            self._examine()
            _remove_temporaries(self.out)
            self._write_record("running")
            self._journal = _Journal(self.out)
            add_recorder(self._journal)
        except BaseException:
            self._unlock()
            raise
        return self

    def __exit__(self, etype, e, tb):
        if self._journal is not None:
            remove_recorder(self._journal)
            self._journal.close()
        self._write_record("finished" if etype is None else "unfinished")
        self._unlock()
        return False


def _short(v):
    s = json.dumps(v, default=str)
    return s if len(s) <= 60 else s[:57] + "..."
