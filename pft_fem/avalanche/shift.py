"""Following a travelling wave on the periodic grid: its measured translation,
the periodic shift of column data, and the mesh's shift period (used by the
stepper's Newton start and by its kept factorization)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["column_period", "periodic_shift", "translation"]


def column_period(ref):
    """Smallest shift by whole columns (1 or 2) that maps the mesh onto itself
    (element dof sets), or None."""
    e = ref.asm.dofs
    col, lev = ref.col[e], ref.lev[e]

    def canon(c):
        key = np.sort(c * ref.nlev + lev, axis=1)
        return key[np.lexsort(key.T[::-1])]

    base = canon(col)
    for p in (1, 2):
        if ref.ncol % p == 0 and np.array_equal(canon((col + p) % ref.ncol), base):
            return p
    return None


def periodic_shift(a, shift, dx):
    """Column data ``a`` (first axis along x, periodic, spacing ``dx``) moved by
    ``shift`` towards +x: ``b(x) = a(x - shift)``, linear interpolation."""
    k = shift / dx
    k0 = math.floor(k)
    f = k - k0
    return (1.0 - f) * np.roll(a, k0, axis=0) + f * np.roll(a, k0 + 1, axis=0)


def translation(h1, h0, dx):
    """Shift ``sigma`` with ``h1(x) ~ h0(x - sigma)`` on the periodic grid (None if
    ``h`` is uniform), ``|sigma| <= L/2``."""
    a, b = h1 - h1.mean(), h0 - h0.mean()
    if not (np.any(a) and np.any(b)):
        return None
    n = len(a)
    cc = np.fft.irfft(np.fft.rfft(a) * np.conj(np.fft.rfft(b)), n=n)
    j = int(np.argmax(cc))
    y0, y1, y2 = cc[(j - 1) % n], cc[j], cc[(j + 1) % n]
    den = y0 - 2.0 * y1 + y2
    k = j + (0.5 * (y0 - y2) / den if den < 0 else 0.0)
    if k > n / 2:
        k -= n
    return k * dx
