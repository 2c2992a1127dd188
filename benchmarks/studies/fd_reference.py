"""Independent explicit finite-difference reference for the 2-D avalanche problem.

This file does not import pft_fem: it is a separate implementation of the same
model, meant as a cross-check of the finite-element solver.

Model (lengths in grains d, times in sqrt(d/g), tau = l = 1)
-----------------------------------------------------------
Unknowns rho(x, z, t) on 0 < z < h(x, t), x periodic in [0, L), and h(x, t):

    d_t rho + v . grad rho = d_xx rho + d_zz rho - (rho - 1) f(rho, delta)     (29)
    delta = S - d_x h
    zeta = A (delta^2 - delta0^2)
    f = rho^2 - 2 rho rho* + rho*^2 (1 - zeta)        if zeta < 1
    f = rho^2 - rho rho* (1 + sqrt(zeta))             if zeta >= 1
    q(rho) = max(1 - rho, 0)^u
    v_x = C (delta/S) int_0^z q(rho) sqrt(h - z') dz',
    C = sin(phi0) / (mu0 sqrt(cos phi0)),  S = tan(phi0)
    psi = int_0^z v_x dz',  v_z = -d_x psi|_z  (incompressible, v_z = 0 on the bed)
    d_t h = -d_x J,  J = psi(x, h) = C (delta/S) int_0^h q(rho) (h - z)^{3/2} dz     (30, 31)

rho = 1 on the bed z = 0.  At the free surface z = h either
    "dz":  d_z rho = 0                (the paper, Sec. V), or
    "dn":  d_n rho = 0                (n the normal of the inclined surface, n ~ (-h_x, 1)).
Material: rho* = 0.6, A = 5.5, delta0 = 0.6, u = 2.7, mu0 = 2; slope S = 0.633.

Discretization
--------------
* Mapped coordinates z = s h(x, t), s in [0, 1]; uniform grid x_i = i dx (i = 0..Nx-1,
  dx = L/Nx, periodic) and s_j = j ds (j = 0..Nz, ds = 1/Nz; Nz cells, Nz+1 levels).
  With R(x, s, t) = rho(x, s h, t) and a = -s h_x / h:
      d_x|_z = d_x|_s + a d_s,   d_z = d_s / h,
      lap rho = R_xx + 2 a R_xs + (a^2 + 1/h^2) R_ss + s (2 h_x^2/h^2 - h_xx/h) R_s,
      d_t R|_s = -v_x R_x - W R_s + lap rho - (R - 1) f,
      W = (v_z - s h_x v_x - s h_t) / h = -(d_x Psi|_s + s h_t) / h,
  where Psi(x, s) = psi(x, s h).  W = 0 on the bed and, since h_t = -d_x Psi(x, 1), also on
  the surface (discretely exactly, the same difference is used for both).
* All derivatives by second-order central differences (3-point; R_xs as the central x
  difference of the central s difference).  The surface conditions use a ghost level
  j = Nz+1:  "dz": R_s = 0;  "dn": R_s = h h_x R_x / (1 + h_x^2) at s = 1 (from
  -h_x d_x rho|_z + d_z rho = 0), with R_x the central difference along the surface.
* Column integrals: q is taken piecewise linear in s on each cell and integrated exactly
  against the weights sqrt(1 - s) and s sqrt(1 - s) (product integration, so the
  sqrt(1 - s) end point is exact), giving at every level
      Acum(s) = int_0^s q sqrt(1 - s') ds',   Bcum(s) = int_0^s q s' sqrt(1 - s') ds',
      v_x = C (delta/S) h^{3/2} Acum,    Psi = C (delta/S) h^{5/2} (s Acum - Bcum).
* v_x and the delta in f use the node slope h_x = (h_{i+1} - h_{i-1}) / (2 dx).
  The stream function used for h_t and W is staggered: at x_{i+1/2},
      Psi_{i+1/2}(s) = C (delta_{i+1/2}/S) (P_i(s) + P_{i+1}(s)) / 2,
      delta_{i+1/2} = S - (h_{i+1} - h_i)/dx,
  P = h^{5/2} (s Acum - Bcum), and d_x Psi at x_i = (Psi_{i+1/2} - Psi_{i-1/2}) / dx.  So
  h_t = -(J_{i+1/2} - J_{i-1/2}) / dx is a compact flux difference: int h dx is conserved to
  round-off, and the 2 dx mode of h is damped by the slope dependence of J.
* Column integrals are linear maps of q at the levels: they are applied as one matrix
  product per evaluation (g.MAP @ q: Acum at levels 1..nz and s Acum - Bcum at all levels).
* Time: Heun's method (explicit RK2, SSP) with a fixed step dt.  The step is bounded by the
  explicit diffusion limit, ~ 1 / (2/dx^2 + 2 (1 + s^2 h_x^2) / (h ds)^2): the erosion front
  steepens to |h_x| ~ 1.5 within t ~ 10, which triples the mapped vertical diffusivity, so
  at 800 x 50 dt = 0.005 blows up at t ~ 8 and dt = 0.0025 is stable (measured); and by the
  diffusive character of the thickness equation (D_h = dJ/d(-h_x) = C/S int q (h-z)^{3/2} dz,
  up to ~ 20 during the collapse of the bump: dt < dx^2 / (2 D_h)).
* Idle columns: where rho = 1 exactly in a column and its neighbours, every term vanishes
  exactly, so each block of WINDOW_BLOCK steps integrates only the periodic arc of columns
  that can change in it (active_window; the results are identical, run(window=False) or
  --all-columns integrates everything).  It saves time only while the jammed bed ahead is
  untouched (here until t ~ 150: the weak precursor rho < 1 ahead of the front decays over
  ~ 3.5 grains only, so it reaches the tail of the wave across the periodic domain).
* Initial state: a jammed bed h_stop plus a Gaussian bump (periodic distance); columns with
  h > 1.001 h_stop start from the steady 1-D fluidized profile of their depth (computed by
  the first integral rho'^2/2 = F(rho) - F(rho(h)), F(rho) = int_1^rho (s-1) f(s, S) ds:
  rho(h) is the root, on the branch with the smaller rho(h), of
      h = int_{rho(h)}^1 dr / sqrt(2 (F(r) - F(rho(h))));
  the profile is then integrated from the surface to the bed), the other columns rho = 1.

Diagnostics (every output time): h_max; x_peak (argmax column of h, unwrapped in time);
x_front (from the peak column walk towards +x to the first column with
h <= h_stop + 0.1, linear interpolation with the previous column, unwrapped in time);
vs_max = max_x v_x(x, h); mass = dx sum h.  Front speed = least-squares slope of x_front(t)
over a window (default t = 100..200).

Command line (prints the front speed over --window, h_max and the mass drift at t_end):
    python benchmarks/studies/fd_reference.py --nx 800 --nz 50 --dt 0.0025 --t-end 200 \
        --surface dn --out /tmp/fd.csv
Python:
    from fd_reference import run, front_speed
    ts = run(800, 50, 0.0025, 200.0, surface="dn")   # dict of numpy arrays
    c = front_speed(ts["t"], ts["x_front"], 100.0, 200.0)
"""

from __future__ import annotations

import argparse
import ctypes
import math
import sys
import time

import numpy as np
from numpy.polynomial import Polynomial
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq, minimize_scalar

# ----------------------------------------------------------------------------- parameters
RHO_STAR = 0.6
A_MAT = 5.5
DELTA0 = 0.6
U_EXP = 2.7
MU0 = 2.0
SLOPE = 0.633
PHI0 = math.atan(SLOPE)
C_VEL = math.sin(PHI0) / (MU0 * math.sqrt(math.cos(PHI0)))
H_STOP = 5.78171035  # h_stop at S = 0.633 (checked by h_stop_1d())

BUMP_HEIGHT = 6.0
BUMP_WIDTH = 20.0
BUMP_CENTER = 100.0
FRONT_THRESHOLD = 0.1


def zeta_of(delta):
    return A_MAT * (delta * delta - DELTA0 * DELTA0)


def f_rate(rho, zeta):
    """f(rho, delta) of Eq. 20 (zeta = A (delta^2 - delta0^2)); arrays broadcast."""
    low = rho * rho - 2.0 * rho * RHO_STAR + RHO_STAR**2 * (1.0 - zeta)
    high = rho * rho - rho * RHO_STAR * (1.0 + np.sqrt(np.maximum(zeta, 1.0)))
    return np.where(zeta < 1.0, low, high)


def q_of(rho):
    """q = max(1 - rho, 0)^u.  (pow is evaluated only where 1 - rho > 1e-30: pow(0, u) and
    underflowing results take a very slow path in libm; q < 1e-81 is dropped.)"""
    x = 1.0 - rho
    q = np.zeros_like(x)
    np.power(x, U_EXP, out=q, where=x > 1e-30)
    return q


# ----------------------------------------------------------------------------- 1-D steady profiles
def _F_poly(delta=SLOPE):
    """F(r) = int_1^r (s - 1) f(s) ds as a polynomial (zeta < 1 branch)."""
    z = zeta_of(delta)
    assert z < 1.0
    f = Polynomial([RHO_STAR**2 * (1.0 - z), -2.0 * RHO_STAR, 1.0])
    g = Polynomial([-1.0, 1.0]) * f
    G = g.integ()
    return G - G(1.0)


def _G2(rho_h, F):
    """(F(r) - F(rho_h)) / w^2 with r = rho_h + (1 - rho_h) w^2, as a polynomial in w."""
    comp = F(Polynomial([rho_h, 0.0, 1.0 - rho_h])) - F(rho_h)
    c = comp.coef
    return Polynomial(c[2:])


def depth_of_surface_value(rho_h, F=None):
    """h(rho_h) = int_{rho_h}^1 dr / sqrt(2 (F(r) - F(rho_h))) (smooth integrand in w)."""
    F = _F_poly() if F is None else F
    G2 = _G2(rho_h, F)
    integrand = lambda w: 2.0 * (1.0 - rho_h) / math.sqrt(2.0 * max(G2(w), 1e-300))
    val, _ = quad(integrand, 0.0, 1.0, epsabs=1e-13, epsrel=1e-12, limit=200)
    return val


def _branch_bounds(delta=SLOPE):
    z = zeta_of(delta)
    r1 = RHO_STAR * (1.0 - math.sqrt(z))  # smaller root of f
    F = _F_poly(delta)
    # rho_c: F(rho_c) = 0 between the roots (the upper end of admissible rho_h)
    r2 = RHO_STAR * (1.0 + math.sqrt(z))
    rc = brentq(F, r1 + 1e-12, r2)
    res = minimize_scalar(lambda r: depth_of_surface_value(r, F), bounds=(r1 + 1e-6, rc - 1e-6),
                          method="bounded", options={"xatol": 1e-12})
    return r1, res.x, res.fun, F


_BRANCH = None


def _branch():
    global _BRANCH
    if _BRANCH is None:
        _BRANCH = _branch_bounds()
    return _BRANCH


def h_stop_1d():
    """Minimum depth of the nontrivial 1-D steady solutions at S (= h_stop)."""
    return _branch()[2]


def steady_profile(H, s):
    """Fluidized-branch steady profile rho(z = s H) of depth H on the levels s (rho(0) = 1)."""
    r1, r_min, h_min, F = _branch()
    if H <= h_min:
        raise ValueError(f"depth {H} below h_stop {h_min}")
    rho_h = brentq(lambda r: depth_of_surface_value(r, F) - H, r1 + 1e-13, r_min, xtol=1e-14)
    G2 = _G2(rho_h, F)
    # w(z): r = rho_h + (1 - rho_h) w^2, dw/dz = -sqrt(2 G2(w)) / (2 (1 - rho_h)), w(H) = 0
    rhs = lambda z, w: [-math.sqrt(2.0 * max(G2(w[0]), 0.0)) / (2.0 * (1.0 - rho_h))]
    z_eval = (s * H)[::-1]
    sol = solve_ivp(rhs, (H, 0.0), [0.0], t_eval=z_eval, rtol=1e-11, atol=1e-13, method="DOP853")
    w = sol.y[0][::-1]
    rho = rho_h + (1.0 - rho_h) * w * w
    if abs(rho[0] - 1.0) > 1e-6:
        raise RuntimeError(f"profile of depth {H}: rho(0) = {rho[0]}")
    rho[0] = 1.0
    if np.all(np.abs(rho - 1.0) < 1e-8):
        raise RuntimeError("trivial profile")
    return rho


# ----------------------------------------------------------------------------- grid and quadrature
class Grid:
    def __init__(self, nx, nz, L=400.0):
        self.nx, self.nz, self.L = nx, nz, L
        self.dx = L / nx
        self.ds = 1.0 / nz
        self.x = np.arange(nx) * self.dx
        self.s = np.linspace(0.0, 1.0, nz + 1)
        a, b = self.s[:-1], self.s[1:]
        ta, tb = 1.0 - a, 1.0 - b
        d = lambda p: ta**p - tb**p  # int_a^b ... with t = 1 - s
        # moments M_n = int_a^b s^n sqrt(1 - s) ds, in t = 1 - s
        M0 = (2.0 / 3.0) * d(1.5)
        M1 = M0 - 0.4 * d(2.5)
        M2 = (2.0 / 3.0) * d(1.5) - 0.8 * d(2.5) + (2.0 / 7.0) * d(3.5)
        ds = self.ds
        # hat functions phi_L = (b - s)/ds, phi_R = (s - a)/ds on each cell
        self.wA0 = (b * M0 - M1) / ds  # int phi_L sqrt(1-s)
        self.wA1 = (M1 - a * M0) / ds  # int phi_R sqrt(1-s)
        self.wB0 = (b * M1 - M2) / ds  # int phi_L s sqrt(1-s)
        self.wB1 = (M2 - a * M1) / ds  # int phi_R s sqrt(1-s)
        # the same column integrals as matrices acting on q at the levels:
        # Acum = MA @ q, Bcum = MB @ q; MAP = [MA[1:]; s MA - MB] gives the velocity
        # integral at levels 1..nz and P = s Acum - Bcum at all levels in one product.
        n = nz + 1
        MA = np.zeros((n, n))
        MB = np.zeros((n, n))
        for k in range(nz):
            MA[k + 1:, k] += self.wA0[k]
            MA[k + 1:, k + 1] += self.wA1[k]
            MB[k + 1:, k] += self.wB0[k]
            MB[k + 1:, k + 1] += self.wB1[k]
        self.MA, self.MB = MA, MB
        self.MAP = np.vstack([MA[1:], self.s[:, None] * MA - MB])


def column_integrals(q, g):
    """Acum, Bcum at all levels (shape (nz+1) x nx) from q at the levels (reference form of
    the matrices g.MA, g.MB used by rhs)."""
    cA = g.wA0[:, None] * q[:-1] + g.wA1[:, None] * q[1:]
    cB = g.wB0[:, None] * q[:-1] + g.wB1[:, None] * q[1:]
    Acum = np.zeros_like(q)
    Bcum = np.zeros_like(q)
    np.cumsum(cA, axis=0, out=Acum[1:])
    np.cumsum(cB, axis=0, out=Bcum[1:])
    return Acum, Bcum


def rhs(R, h, g, surface="dn"):
    """Time derivatives of the semi-discrete system.

    R has shape (nz+1, nx) (levels x columns), h shape (nx,).  Returns (dR/dt at fixed s,
    dh/dt, surface velocity v_x(x, h)).  (Grid factors such as 1/(2 ds) are folded into the
    coefficients to save array operations.)
    """
    dx, ds, nz = g.dx, g.ds, g.nz
    si = g.s[1:, None]  # levels 1..nz
    hp = np.roll(h, -1)
    hm = np.roll(h, 1)
    hx = (hp - hm) / (2.0 * dx)
    hxx = (hp - 2.0 * h + hm) / (dx * dx)
    delta = SLOPE - hx

    # column integrals, stream function and velocities
    AP = g.MAP @ q_of(R)
    # psi / (C delta/S) = h^{5/2} int_0^s q (s - s') sqrt(1 - s') ds' at levels 0..nz:
    P = AP[nz:] * h**2.5
    k_half = (0.5 * C_VEL / SLOPE / dx) * (SLOPE - (hp - h) / dx)  # C delta_{i+1/2} / (2 S dx)
    Psi_half = (P + np.roll(P, -1, axis=1)) * k_half  # psi at x_{i+1/2}, divided by dx
    Psi_x = Psi_half - np.roll(Psi_half, 1, axis=1)  # d_x psi at fixed s, at the nodes
    ht = -Psi_x[-1]
    vs = AP[nz - 1] * (C_VEL / SLOPE * delta * h**1.5)  # v_x at the surface
    # v_x at levels 1..nz, times 1/(2 dx) (multiplies the x difference of R):
    vx_ = AP[:nz] * ((0.5 / dx) * C_VEL / SLOPE * delta * h**1.5)

    # ghost level nz+1 from the surface condition, then periodic ghost columns
    if surface == "dn":
        Rs_surf = h * hx * (np.roll(R[-1], -1) - np.roll(R[-1], 1)) / (2.0 * dx * (1.0 + hx * hx))
    elif surface == "dz":
        Rs_surf = 0.0
    else:
        raise ValueError(f"surface must be 'dn' or 'dz', not {surface!r}")
    Re = np.empty((nz + 2, R.shape[1] + 2))  # levels 0..nz+1, columns -1..nx
    Re[:-1, 1:-1] = R
    Re[-1, 1:-1] = R[-2] + 2.0 * ds * Rs_surf
    Re[:, 0] = Re[:, -2]
    Re[:, -1] = Re[:, 1]

    # undivided central differences at levels 1..nz (level 0, the bed, is Dirichlet rho = 1)
    Ri = Re[1:-1, 1:-1]
    Rn, Rsth = Re[2:, 1:-1], Re[:-2, 1:-1]  # s neighbours
    Re_, Rw = Re[1:-1, 2:], Re[1:-1, :-2]  # x neighbours
    D_s = Rn - Rsth  # 2 ds R_s
    D_ss = Rn + Rsth - 2.0 * Ri  # ds^2 R_ss
    D_x = Re_ - Rw  # 2 dx R_x
    D_xx = Re_ + Rw - 2.0 * Ri  # dx^2 R_xx
    D_xs = Re[2:, 2:] - Re[2:, :-2] - Re[:-2, 2:] + Re[:-2, :-2]  # 4 dx ds R_xs

    # lap rho = R_xx + 2 a R_xs + (a^2 + 1/h^2) R_ss + s (2 h_x^2/h^2 - h_xx/h) R_s,  a = -s h_x/h;
    # transport: -v_x R_x - W R_s with W = -(d_x psi|_s + s h_t)/h (0 on bed and surface)
    hxh = hx / h
    c_xs = si * (-0.5 / (dx * ds) * hxh)  # 2 a / (4 dx ds)
    c_ss = (si * si) * (hxh * hxh / ds**2) + 1.0 / (h * ds) ** 2  # (a^2 + 1/h^2) / ds^2
    # (s (2 h_x^2/h^2 - h_xx/h) - W) / (2 ds):
    c_s = si * ((0.5 / ds) * (2.0 * hxh * hxh - hxx / h + ht / h)) + Psi_x[1:] * (0.5 / ds / h)

    # reaction: f = R (R - b) + c with b, c per column (zeta depends on the column only);
    # this is f_rate(R, zeta) written per column
    zeta = zeta_of(delta)
    low = zeta < 1.0
    b = np.where(low, 2.0 * RHO_STAR, RHO_STAR * (1.0 + np.sqrt(np.maximum(zeta, 1.0))))
    c = np.where(low, RHO_STAR**2 * (1.0 - zeta), 0.0)

    dR = np.empty_like(R)
    dR[0] = 0.0
    np.add(D_xx * (1.0 / dx**2) + c_xs * D_xs + c_ss * D_ss + c_s * D_s - vx_ * D_x,
           (1.0 - Ri) * (Ri * (Ri - b) + c), out=dR[1:])
    return dR, ht, vs


# ----------------------------------------------------------------------------- initial state
def initial_state(g, h_bed=H_STOP):
    dxp = (g.x - BUMP_CENTER + 0.5 * g.L) % g.L - 0.5 * g.L  # periodic distance
    h = h_bed + BUMP_HEIGHT * np.exp(-((dxp / BUMP_WIDTH) ** 2))
    R = np.ones((g.nz + 1, g.nx))
    for i in np.nonzero(h > 1.001 * h_bed)[0]:
        R[:, i] = steady_profile(h[i], g.s)
    return R, h


# ----------------------------------------------------------------------------- diagnostics
def front_position(h, x_peak, g, h_ahead=H_STOP, threshold=FRONT_THRESHOLD):
    """Front ahead of the peak column (in the peak's unwrapped frame: >= x_peak)."""
    ip = int(np.argmax(h))
    thr = h_ahead + threshold
    if h[ip] <= thr:
        return x_peak
    for n in range(1, g.nx):
        i = (ip + n) % g.nx
        if h[i] <= thr:
            hprev = h[(i - 1) % g.nx]
            frac = (hprev - thr) / (hprev - h[i])
            return x_peak + (n - 1 + frac) * g.dx
    return x_peak + g.L


def _unwrap(value, previous, L):
    if previous is None:
        return value
    return value + L * round((previous - value) / L)


def front_speed(t, x_front, t0=100.0, t1=200.0):
    t = np.asarray(t)
    m = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
    if m.sum() < 2:
        return float("nan")
    return float(np.polyfit(t[m], np.asarray(x_front)[m], 1)[0])


# ----------------------------------------------------------------------------- driver
def _tune_malloc():
    """Keep freed numpy temporaries on the heap (glibc): without this every temporary of a
    few 100 kB is a fresh mmap and its page faults cost ~60 % of the run time (measured).
    Only affects speed; silently skipped where glibc's mallopt is unavailable."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 32 * 1024 * 1024)  # M_MMAP_THRESHOLD
        libc.mallopt(-1, 256 * 1024 * 1024)  # M_TRIM_THRESHOLD
    except (OSError, AttributeError):
        pass


def heun_step(R, h, g, dt, surface):
    """One step of Heun's method (explicit RK2)."""
    dR1, dh1, _ = rhs(R, h, g, surface)
    R1 = R + dt * dR1
    h1 = h + dt * dh1
    dR2, dh2, _ = rhs(R1, h1, g, surface)
    return 0.5 * (R + R1 + dt * dR2), 0.5 * (h + h1 + dt * dh2)


def active_window(R, margin):
    """Columns on which to integrate for the next steps (an exact shortcut, not a model change).

    Where rho = 1 exactly in a column and its two neighbours, every term of rhs vanishes
    exactly (q = 0, so v = psi = 0 and J = 0; all differences of rho are 0), so those columns
    do not change.  The support of rho != 1 grows by at most one column per stage, so the
    columns of rho != 1 dilated by `margin` >= 2 (stages) + 1 are the only ones that can change
    in that many stages.  Returns the indices of one periodic arc containing them (the
    complement of the largest idle gap), in order; the full domain if there is no gap.  The
    ends of the arc are idle with idle neighbours, so the periodic wrap inside rhs applied to
    the arc changes nothing.
    """
    nx = R.shape[1]
    act = np.any(R != 1.0, axis=0)
    if not act.any():
        return np.arange(0)
    dil = act.copy()
    for k in range(1, margin + 1):
        dil |= np.roll(act, k) | np.roll(act, -k)
    if dil.all():
        return np.arange(nx)
    j0 = int(np.flatnonzero(dil)[0])
    idle = np.roll(~dil, -j0).astype(np.int8)  # idle[0] = 0
    edges = np.diff(np.concatenate([[0], idle, [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    longest = int(np.argmax(ends - starts))
    a, b = starts[longest], ends[longest]  # largest idle gap [a, b) in rotated indices
    return (j0 + np.arange(b, a + nx)) % nx


WINDOW_BLOCK = 10  # steps between updates of the active window


def run(nx, nz, dt, t_end, surface="dn", L=400.0, output_every=1.0, verbose=False, window=True):
    """Integrate to t_end; return a dict of time series (t, h_max, x_peak, x_front, vs_max,
    mass, and slope_max = max |d_x h|; numpy arrays) and the wall time of the time loop
    ("wall", seconds).

    window=True integrates only the columns that can change (see active_window; the result
    is the same as window=False up to round-off)."""
    if surface not in ("dn", "dz"):
        raise ValueError(f"surface must be 'dn' or 'dz', not {surface!r}")
    _tune_malloc()
    g = Grid(nx, nz, L)
    R, h = initial_state(g)
    steps_per_out = int(round(output_every / dt))
    if abs(steps_per_out * dt - output_every) > 1e-9 * output_every:
        raise ValueError("output_every must be a multiple of dt")
    n_out = int(round(t_end / output_every))
    out = {k: [] for k in ("t", "h_max", "x_peak", "x_front", "vs_max", "mass", "slope_max")}
    state = {"xp": None, "xf": None}

    def record(t, R, h):
        _, _, vs = rhs(R, h, g, surface)
        ip = int(np.argmax(h))
        xp = _unwrap(g.x[ip], state["xp"], L)
        xf = front_position(h, xp, g)
        xf = _unwrap(xf, state["xf"], L)
        state["xp"], state["xf"] = xp, xf
        out["t"].append(t)
        out["h_max"].append(float(h[ip]))
        out["x_peak"].append(xp)
        out["x_front"].append(xf)
        out["vs_max"].append(float(vs.max()))
        out["mass"].append(float(h.sum() * g.dx))
        out["slope_max"].append(float(np.abs(np.roll(h, -1) - np.roll(h, 1)).max() / (2.0 * g.dx)))

    record(0.0, R, h)
    wall0 = time.perf_counter()
    for k in range(1, n_out + 1):
        done = 0
        while done < steps_per_out:
            n = min(WINDOW_BLOCK, steps_per_out - done)
            idx = active_window(R, 2 * n + 2) if window else np.arange(nx)
            Rw, hw = R[:, idx], h[idx]
            for _ in range(n):
                Rw, hw = heun_step(Rw, hw, g, dt, surface)
            R[:, idx] = Rw
            h[idx] = hw
            done += n
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(R))) or h.min() <= 0.0:
            raise FloatingPointError(f"unstable at t = {k * output_every} (dt = {dt})")
        record(k * output_every, R, h)
        if verbose and k % 10 == 0:
            el = time.perf_counter() - wall0
            print(f"t={k * output_every:7.1f}  h_max={out['h_max'][-1]:.5f}"
                  f"  x_front={out['x_front'][-1]:.3f}"
                  f"  vs_max={out['vs_max'][-1]:.4f}  max|h_x|={out['slope_max'][-1]:.3f}"
                  f"  active={idx.size}/{nx}  wall={el:.1f}s",
                  file=sys.stderr, flush=True)
    res = {k: np.asarray(v) for k, v in out.items()}
    res["wall"] = time.perf_counter() - wall0
    return res


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--nx", type=int, default=800)
    p.add_argument("--nz", type=int, default=50)
    p.add_argument("--dt", type=float, default=0.0025)
    p.add_argument("--t-end", type=float, default=200.0)
    p.add_argument("--surface", choices=("dn", "dz"), default="dn")
    p.add_argument("--L", type=float, default=400.0)
    p.add_argument("--output-every", type=float, default=1.0)
    p.add_argument("--window", type=float, nargs=2, default=(100.0, 200.0),
                   metavar=("T0", "T1"), help="time window of the front speed")
    p.add_argument("--out", default=None, help="CSV of the time series")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--all-columns", action="store_true",
                   help="integrate all columns every step, not only those that can change "
                        "(slower; same result)")
    a = p.parse_args(argv)
    ts = run(a.nx, a.nz, a.dt, a.t_end, a.surface, a.L, a.output_every, verbose=not a.quiet,
             window=not a.all_columns)
    if a.out:
        cols = ("t", "h_max", "x_peak", "x_front", "vs_max", "mass")
        np.savetxt(a.out, np.column_stack([ts[c] for c in cols]), delimiter=",",
                   header=",".join(cols), comments="", fmt="%.15g")
    c = front_speed(ts["t"], ts["x_front"], *a.window)
    drift = (ts["mass"][-1] - ts["mass"][0]) / ts["mass"][0]
    print(f"nx={a.nx} nz={a.nz} dt={a.dt} surface={a.surface} t_end={a.t_end}")
    print(f"front speed over t={a.window[0]:g}..{a.window[1]:g}: {c:.5f}")
    print(f"h_max(t_end) = {ts['h_max'][-1]:.5f}   x_front(t_end) = {ts['x_front'][-1]:.3f}"
          f"   vs_max(t_end) = {ts['vs_max'][-1]:.5f}")
    print(f"mass drift = {drift:.3e}   wall = {ts['wall']:.1f} s"
          f" ({ts['wall'] / max(a.t_end, 1e-300):.3f} s per time unit)")


if __name__ == "__main__":
    main()
