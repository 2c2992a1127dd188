"""BLAS threads of the solvers.

The dense products in the solvers are small (a few columns against tens of
thousands of rows), where OpenBLAS's threads cost more than they give: measured
on the 2-core machine, the paper's avalanche case runs 5 % faster on one BLAS
thread at half the CPU time, and two sweep workers, each with threaded BLAS,
were no faster than one process.  The command line and the sweep workers
therefore run with ``PFT_BLAS_THREADS`` BLAS threads (default 1); the Python
API leaves the caller's setting alone.
"""

from __future__ import annotations

import os

__all__ = ["limit_blas_threads"]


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
        raise ValueError(f"PFT_BLAS_THREADS = {raw!r}: expected a whole number >= 0 "
                         "(0 = no limit)")
    if n == 0:
        return None
    return threadpool_limits(limits=n, user_api="blas")
