"""Process settings of the solvers: BLAS threads and the memory allocator.

The dense products in the solvers are small (a few columns against tens of
thousands of rows), where OpenBLAS's threads cost more than they give: measured
on the 2-core machine, the paper's avalanche case runs 5 % faster on one BLAS
thread at half the CPU time, and two sweep workers, each with threaded BLAS,
were no faster than one process.  The command line and the sweep workers
therefore run with ``PFT_BLAS_THREADS`` BLAS threads (default 1); the Python
API leaves the caller's setting alone.

Each Newton iteration of the avalanche solver allocates and frees arrays of
a few megabytes; glibc hands such blocks back to the kernel on every free and
the next allocation faults its pages in again (41 million minor page faults
and 17 % of the wall time in the kernel on the paper's case).  The command
line and the sweep workers therefore keep freed memory in the process
(:func:`keep_freed_memory`; ``PFT_MALLOC_TUNE=0`` leaves the allocator alone):
measured 10-12 % less wall time on the paper's case.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

from .params import ParameterError

__all__ = ["limit_blas_threads", "keep_freed_memory"]


def limit_blas_threads():
    """Limit BLAS to ``PFT_BLAS_THREADS`` (default 1) threads in this process.

    Returns the ``threadpoolctl`` limiter (which can restore the previous
    setting), or None when the variable is ``0`` (no limit).  A value that is not
    a whole number >= 0 raises ``ValueError`` naming the variable."""
    from threadpoolctl import threadpool_limits

    raw = os.environ.get("PFT_BLAS_THREADS", "1")
    try:
        n = int(raw)
    except ValueError:
        n = -1
    if n < 0:
        raise ParameterError(f"PFT_BLAS_THREADS = {raw!r}: expected a whole number >= 0 "
                         "(0 = no limit)")
    if n == 0:
        return None
    return threadpool_limits(limits=n, user_api="blas")


def keep_freed_memory():
    """Make glibc's malloc keep freed blocks for reuse (mmap threshold 32 MB,
    trim threshold 1 GB, top pad 64 MB).  Returns True when applied, False when
    ``PFT_MALLOC_TUNE=0`` or the C library has no ``mallopt`` (not glibc); any
    other value of the variable raises ``ValueError``."""
    raw = os.environ.get("PFT_MALLOC_TUNE", "1")
    if raw not in ("0", "1"):
        raise ParameterError(f"PFT_MALLOC_TUNE = {raw!r}: expected 1 (keep freed memory) or 0")
    if raw == "0":
        return False
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    return all(mallopt(k, v) == 1 for k, v in ((M_MMAP_THRESHOLD, 32 << 20),
                                               (M_TRIM_THRESHOLD, 1 << 30),
                                               (M_TOP_PAD, 64 << 20)))
