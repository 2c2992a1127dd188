"""Manufactured solutions for the order-parameter equation on a moving domain.

The thickness h(x, t) and the velocity are prescribed; the exact solution

    rho_e = 1 - A(t) sin(pi z / (2 h(x, t)))

satisfies rho = 1 on the bed and d rho/dn = 0 on the moving surface z = h
(both derivatives of rho_e vanish there), so the ALE, advection, anisotropic
diffusion and reaction terms of the reference-domain form are all exercised.
The source S = T (rho_t + v . grad rho) - lam^2 lap rho + (rho - 1) f(rho,
slope - h_x) is derived with sympy.
"""

import math

import numpy as np
import pytest
import sympy as sy

from pft_fem import Material, Scales
from pft_fem.avalanche.mesh import structured_mesh
from pft_fem.avalanche.problem import AvalancheProblem, AvalancheState, Prescribed
from pft_fem.avalanche.stepper import TimeStepper

M = Material()
SLOPE = 0.61
L = 4.0
SCALES = Scales(l_over_d=1.1, tau=0.8)


def _manufactured(w, surface_x=0):
    """Exact solution with time frequency ``w``; ``surface_x`` > 0 makes rho vary
    along the surface (then d rho/dz = 0 there but d rho/dn != 0: the paper's
    condition "dz" holds and the natural one "dn" does not)."""
    x, z, t = sy.symbols("x z t", real=True)
    k = 2 * sy.pi / L
    h = 2 + sy.Rational(1, 20) * sy.sin(k * x) * (1 + sy.sin(w * t) / 2)
    A = sy.Rational(1, 2) * (1 + sy.Rational(2, 5) * sy.sin(w * t))
    rho = 1 - A * sy.sin(sy.pi * z / (2 * h)) * (1 + surface_x * sy.sin(k * x))
    vx = 1 + sy.Rational(3, 10) * sy.sin(k * x) * z / 2
    vz = sy.Rational(1, 5) * z * sy.cos(k * x)
    hx = sy.diff(h, x)
    delta = SLOPE - hx
    zeta = M.A * (delta**2 - M.delta0**2)  # zeta < 1 for this h (checked below)
    f = rho**2 - 2 * rho * M.rho_star + M.rho_star**2 * (1 - zeta)
    T, lam = SCALES.tau, SCALES.l_over_d
    S = (T * (sy.diff(rho, t) + vx * sy.diff(rho, x) + vz * sy.diff(rho, z))
         - lam**2 * (sy.diff(rho, x, 2) + sy.diff(rho, z, 2)) + (rho - 1) * f)
    mods = ["numpy"]
    fn = {name: sy.lambdify((x, z, t), e, mods) for name, e in
          [("rho", rho), ("S", S), ("vx", vx), ("vz", vz), ("zeta", zeta)]}
    fh = {name: sy.lambdify((x, t), e, mods) for name, e in
          [("h", h), ("hx", hx), ("ht", sy.diff(h, t))]}
    return fn, fh


SLOW = _manufactured(sy.Rational(1, 2))  # spatial rates: time error negligible
SURFACE = _manufactured(sy.Rational(1, 2), surface_x=sy.Rational(3, 10))
FAST = _manufactured(4)  # time orders


def _prescribed(FN, FH):
    def thickness(xq, t):
        return FH["h"](xq, t), FH["hx"](xq, t), FH["ht"](xq, t)

    def velocity(xq, zq, t):
        return (np.broadcast_to(FN["vx"](xq, zq, t), np.shape(xq)),
                np.broadcast_to(FN["vz"](xq, zq, t), np.shape(xq)))

    def source(xq, zq, t):
        return FN["S"](xq, zq, t)

    return Prescribed(thickness, velocity, source)


def _solve(nx, nz, kind, degree, scheme="bdf2", dt=0.01, t_end=0.2, sol=SLOW, surface="dn"):
    FN, FH = sol
    ref = structured_mesh(L, nx, nz, kind, degree)
    prob = AvalancheProblem(ref, SLOPE, M, SCALES, _prescribed(FN, FH),
                            surface_condition=surface)
    h0 = FH["h"](ref.x_col, 0.0)
    rho0 = FN["rho"](ref.x_dof, ref.s_dof * h0[ref.col], 0.0)
    st = AvalancheState(0.0, np.asarray(rho0, float), np.asarray(h0, float))
    ts = TimeStepper(prob, st, scheme, dt=dt, adaptive=False, newton_tol=1e-12, newton_max=30)
    # the first step of BDF2 is backward Euler: start from the exact previous value
    if scheme == "bdf2":
        hm = FH["h"](ref.x_col, -dt)
        rm = FN["rho"](ref.x_dof, ref.s_dof * hm[ref.col], -dt)
        ts.history.append((-dt, np.asarray(rm, float), np.asarray(hm, float)))
    for _ in ts.advance(t_end):
        pass
    s = ts.state
    hq = FH["h"](ref.x_q, s.t)
    err = (prob.asm.values(s.rho) - FN["rho"](ref.x_q, ref.s_q * hq, s.t)) ** 2
    return math.sqrt(float(np.sum(err * hq * prob.asm.dx))), (prob, s)


def test_manufactured_zeta_below_one():
    xs = np.linspace(0, L, 101)
    for FN, _ in (SLOW, FAST):
        for t in np.linspace(0, 1, 11):
            assert np.all(FN["zeta"](xs, 0.0, t) < 1)


@pytest.mark.parametrize("kind", ["tri", "quad"])
@pytest.mark.parametrize("degree,rate", [(1, 2.0), (2, 3.0)])
def test_spatial_rates_on_moving_domain(kind, degree, rate):
    sizes, errs = [], []
    for n in (4, 8, 16):
        e, _ = _solve(2 * n, n, kind, degree, dt=0.0025 if degree == 2 else 0.01)
        errs.append(e)
        sizes.append(1.0 / n)
    fitted = np.polyfit(np.log(sizes), np.log(errs), 1)[0]
    assert fitted == pytest.approx(rate, abs=0.25), (fitted, errs)


@pytest.mark.parametrize("degree,rate", [(1, 2.0),
                                         pytest.param(2, 3.0, marks=pytest.mark.slow)])
def test_spatial_rates_with_the_papers_surface_condition(degree, rate):
    """rho varying along the surface with d rho/dz = 0 there: the "dz" condition
    converges at the element's rate; the natural "dn" condition solves another
    problem and its error stalls."""
    sizes, errs, errs_dn = [], [], []
    for n in (4, 8, 16):
        dt = 0.0025 if degree == 2 else 0.01
        errs.append(_solve(2 * n, n, "tri", degree, dt=dt, sol=SURFACE, surface="dz")[0])
        errs_dn.append(_solve(2 * n, n, "tri", degree, dt=dt, sol=SURFACE, surface="dn")[0])
        sizes.append(1.0 / n)
    fitted = np.polyfit(np.log(sizes), np.log(errs), 1)[0]
    assert fitted == pytest.approx(rate, abs=0.25), (fitted, errs)
    assert errs_dn[-1] > 3 * errs[-1] and errs_dn[-1] > 0.8 * errs_dn[-2], errs_dn


@pytest.mark.parametrize("scheme,order", [("backward_euler", 1), ("bdf2", 2)])
def test_time_order_of_each_scheme_mms(scheme, order):
    """Fixed P2 mesh, t = 0.5: the error against the exact solution, with the
    spatial error (the dt -> 0 limit) removed, falls at the scheme's order."""
    dts = [0.1, 0.05, 0.025, 0.0125]
    runs = [_solve(8, 4, "tri", 2, scheme, dt=dt, t_end=0.5, sol=FAST)[1] for dt in dts]
    prob = runs[0][0]
    diffs = []
    for (_, a), (_, b) in zip(runs[:-1], runs[1:], strict=True):
        d = prob.asm.values(a.rho - b.rho) ** 2 * prob.asm.values(prob.to_dofs(a.h))
        diffs.append(math.sqrt(float(np.sum(d * prob.asm.dx))))
    fitted = np.polyfit(np.log(dts[:-1]), np.log(diffs), 1)[0]
    assert fitted == pytest.approx(order, abs=0.15), (fitted, diffs)
