"""Draw independent figures on two cores: a share of them in a forked child process.

Matplotlib and VTK hold the GIL, so threads would not overlap them; a child made
by ``fork`` shares the parent's imported modules and data without pickling them
and writes its figures itself.  Each job is ``(function, args, kwargs)``; the
outcome of each is ``(value, error)``, in the order of the jobs, whichever
process drew it.  Without ``fork`` (not Linux), with one core, or with a single
job, everything is drawn in this process, one after the other.
"""

from __future__ import annotations

import os
import pickle
import sys

__all__ = ["draw"]


def _run(job):
    fn, args, kwargs = job
    try:
        return fn(*args, **kwargs), None
    except Exception as e:  # handed to the caller, who decides
        return None, e


def _can_fork(njobs: int) -> bool:
    return (njobs > 1 and sys.platform.startswith("linux") and hasattr(os, "fork")
            and (os.cpu_count() or 1) > 1)


def _portable(error):
    """``error`` if it pickles, else a RuntimeError with its text."""
    try:
        pickle.loads(pickle.dumps(error))
        return error
    except Exception:
        return RuntimeError(f"{type(error).__name__}: {error}")


def _child(jobs, idx, wfd):
    """In the forked child: draw ``jobs[i]`` for ``i`` in ``idx``, send the outcomes."""
    code = 0
    try:
        out = [(i, *_run(jobs[i])) for i in idx]
        data = pickle.dumps([(i, v, None if e is None else _portable(e)) for i, v, e in out])
        with os.fdopen(wfd, "wb") as fh:
            fh.write(data)
    except BaseException:
        code = 1
    finally:
        os._exit(code)


def draw(jobs, child_share=None):
    """Draw ``jobs`` and return their outcomes ``[(value, error), ...]`` in order.

    ``child_share``: the indices of the jobs the child process draws (default: every
    other one); the others are drawn here meanwhile."""
    jobs = list(jobs)
    if not _can_fork(len(jobs)):
        return [_run(j) for j in jobs]
    idx = list(range(0, len(jobs), 2)) if child_share is None else sorted(child_share)
    mine = [i for i in range(len(jobs)) if i not in idx]
    sys.stdout.flush()
    sys.stderr.flush()
    rfd, wfd = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        os.close(rfd)
        os.close(wfd)
        return [_run(j) for j in jobs]
    if pid == 0:  # the child
        os.close(rfd)
        _child(jobs, idx, wfd)
    os.close(wfd)
    outcomes = {i: _run(jobs[i]) for i in mine}
    with os.fdopen(rfd, "rb") as fh:
        data = fh.read()
    _, status = os.waitpid(pid, 0)
    try:
        got = pickle.loads(data) if data else None
    except Exception:
        got = None
    if got is None or os.waitstatus_to_exitcode(status) != 0:
        # the child died: draw its share here
        got = [(i, *_run(jobs[i])) for i in idx]
    for i, v, e in got:
        outcomes[i] = (v, e)
    return [outcomes[i] for i in range(len(jobs))]
