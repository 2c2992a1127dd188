r"""The transverse growth rate sigma(k) against a nonlinear 3-D time-dependent run.

:mod:`pft_fem.travelling.transverse` gives the leading eigenvalues :math:`\sigma(k)` of
perturbations :math:`(\rho_1, h_1)\,e^{iky + \sigma t}` of a 2-D travelling wave from
the linear operator :math:`\sigma M q = -(J_0 + k^2 J_2) q`.  This study checks them
against a run of the *nonlinear* 3-D equations, seeded with the mode:

* **The residual.**  The 3-D residual of ``tests/test_transverse_fd.py`` (written from
  ``model.md``, "Three dimensions", not from :mod:`pft_fem.fem.forms.avalanche3d`;
  copied here, not imported): the wave's 2-D mesh times a ``y``-period
  :math:`2\pi/k` sampled at ``NY`` equal points, every ``y``-derivative an FFT
  derivative, in the frame moving at the wave's speed ``c`` (fixed: no frame
  controller), plus the time-derivative terms the 2-D problem carries in a
  :class:`~pft_fem.avalanche.problem.StepContext` (:math:`\dot y = (a_0 y + b)/\Delta t`):
  :math:`T h\dot\rho` in the order-parameter equation, :math:`\dot h` in the mesh
  velocity ``W``, :math:`\dot h` in the thickness equation and in its streamline-upwind
  residual.  At a ``y``-uniform state with these rates this is, sample by sample, the
  2-D co-moving residual (:meth:`~pft_fem.avalanche.problem.AvalancheProblem.rho_residual`
  and ``h_residual``; :func:`check_uniform` checks it to round-off).
* **The time stepping.**  Implicit Euler or BDF2 (the first step implicit Euler) with a
  fixed ``dt``; Newton's method on all ``NY`` samples at once, its Jacobian the exact
  linearization about the ``y``-uniform wave, block diagonal in the ``y``-Fourier modes:
  mode ``m`` gets :math:`J(mk) + (a_0/\Delta t) M` (``transverse_operator(...).jacobian``
  and ``.M``), one real ``splu`` per mode for the whole run, applied to the real and
  imaginary parts of the mode's residual (the Nyquist mode of an even ``NY``, whose FFT
  derivative is dropped, gets :math:`J(0)`).  About a perturbation of amplitude
  ``1e-4`` Newton then converges linearly at a rate of order the amplitude: two or three
  iterations per step.
* **The start.**  The wave plus :math:`\epsilon\,\mathrm{Re}(q\,e^{iky})`, ``q`` the
  chosen eigenvector at ``k`` (the leading one by default) and :math:`\epsilon` such
  that the largest change of ``h`` is ``--amplitude``.  The unperturbed wave is checked
  first: its ``y``-uniform 3-D residual is at the Newton tolerance of its 2-D solve.
* **The measurement.**  At each step the ``cos ky`` / ``sin ky`` Fourier coefficient
  :math:`\hat X_1 = (2/N_Y)\sum_j X(y_j)\,e^{-iky_j}` of ``h`` and of ``rho``: its norm
  (L2 over the dofs; also the largest entry), and its projection on ``q``,
  :math:`p(t) = q^* \hat X_1 / q^* q`, whose modulus grows at :math:`\mathrm{Re}\,\sigma`
  and whose phase turns at :math:`\mathrm{Im}\,\sigma`.  A least-squares line of
  :math:`\log` amplitude against ``t`` over a window after the start (default the last
  three quarters of the run) is compared with :math:`\mathrm{Re}\,\sigma(k)`; the rate
  the time scheme itself gives to an exact eigenmode (implicit Euler
  :math:`-\log(1 - \sigma\Delta t)/\Delta t`, BDF2 the log of its principal root over
  :math:`\Delta t`) is printed beside it.

Waves (``--wave``): ``small``, the fixture of ``tests/test_transverse.py`` (250-grain open
mesh, 1-grain columns, 8 levels; a co-moving run to t = 200, then Newton), stable at
every k (its 2-D leading eigenvalue is -0.0023); ``32deg``, the wave of
``cases/transverse_32deg.toml`` (excess mass 130, from
``cases/waves/travelling_wave_32deg_M130.npz``) on a coarser mesh (``--set`` keys, by
default ``avalanche.Nz=12 avalanche.dx_far=4``), unstable at k = 0 through its mass mode
and at small ``k``.

  PYTHONPATH=. python benchmarks/studies/transverse_growth.py --wave small --k 0.1
  PYTHONPATH=. python benchmarks/studies/transverse_growth.py --wave 32deg --k 0.034 \
      --dt 20 --t-end 600 --halve

writes ``transverse_growth_<wave>_k<k>_dt<dt>.csv`` and ``.png`` into ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse.linalg as spla

ROOT = Path(__file__).resolve().parents[2]

#: the small wave's mesh and bump (tests/test_transverse.py's fixture)
SMALL = {"L": 250.0, "Nx": 250, "Nz": 8, "bump": (4.0, 10.0, 190.0), "t": 200.0}
#: the 32.3 deg wave's case, start file and default coarser mesh
CASE_32 = ROOT / "cases" / "transverse_32deg.toml"
START_32 = ROOT / "cases" / "waves" / "travelling_wave_32deg_M130.npz"
KEYS_32 = ("avalanche.Nz=12", "avalanche.dx_far=4")


# -- the waves ----------------------------------------------------------------------------

def small_wave(cells: str = "tri"):
    """``(twp, wave)``: a co-moving run of a bump on the small open domain to t = 200,
    then Newton onto the travelling wave of its excess mass (as tests/test_transverse.py);
    ``cells = "quad"``: on quadrilaterals (the columns and levels the 3-D solver extrudes)."""
    from pft_fem import Material
    from pft_fem.avalanche.frame import FrameController, FrameOptions
    from pft_fem.avalanche.initial import initial_state
    from pft_fem.avalanche.mesh import structured_mesh
    from pft_fem.avalanche.problem import AvalancheProblem
    from pft_fem.avalanche.stepper import TimeStepper
    from pft_fem.steady import h_stop
    from pft_fem.travelling.wave import TravellingWaveProblem

    m, slope = Material(), 0.633
    hb = 1.045 * h_stop(slope, m)
    ref = structured_mesh(SMALL["L"], SMALL["Nx"], SMALL["Nz"], cells, 1, periodic=False)
    prob = AvalancheProblem(ref, slope, m, inflow_thickness=hb)
    st = initial_state(prob, hb, *SMALL["bump"])
    fc = FrameController(FrameOptions(mode="front", speed=1.0, target=0.85), ref.x_col,
                         ref.L, hb)
    ts = TimeStepper(prob, st, "bdf2", frame=fc, rtol=3e-3, atol=3e-3)
    for _ in ts.advance(SMALL["t"]):
        pass
    s = ts.state
    mass = float(ref.column_weights() @ (s.h - hb))
    twp = TravellingWaveProblem(prob, fixed="excess_mass", mass=mass)
    w = twp.solve(twp.start_from(s.rho, s.h, ts.frame_speed))
    twp.problem.inflow_thickness = w.h_bed  # (solve leaves it at its last iterate's)
    return twp, w


def wave_32deg(keys=KEYS_32):
    """``(twp, wave)``: the 32.3 deg wave of excess mass 130 re-solved on the mesh of
    ``cases/transverse_32deg.toml`` with ``keys`` set (as benchmarks/suite/transverse.py)."""
    from pft_fem.app.builder import build_problem
    from pft_fem.app.runner import load_case
    from pft_fem.travelling.wave import TravellingWaveProblem, transfer
    from pft_fem.travelling.wavefile import load_wave

    prob = build_problem(load_case(CASE_32, list(keys)))[0]
    w0 = load_wave(START_32, need=("speed", "h_bed", "grid"))
    rho, h = transfer(w0.rho, w0.h, w0.x_col, w0.s_lev, prob.ref)
    hb = float(w0.h_bed)
    mass = float(prob.ref.column_weights() @ (h - hb))
    twp = TravellingWaveProblem(prob, 0.85 * prob.ref.L, 0.1, "excess_mass", mass)
    w = twp.solve(twp.start_from(rho, h, float(w0.speed), hb))
    twp.problem.inflow_thickness = w.h_bed
    return twp, w


# -- the 3-D residual, pseudo-spectral in y (after tests/test_transverse_fd.py) ------------

def ddy(a, k):
    """FFT derivative along axis 0 of samples at ``y_j = 2 pi j / (k NY)`` (the Nyquist
    mode of an even ``NY`` dropped)."""
    n = a.shape[0]
    m = np.fft.fftfreq(n, 1.0 / n)
    if n % 2 == 0:
        m[n // 2] = 0.0
    shape = (n,) + (1,) * (a.ndim - 1)
    return np.real(np.fft.ifft(1j * k * m.reshape(shape) * np.fft.fft(a, axis=0), axis=0))


def residual3d(p, RHO, H, c, k, RHOdot=None, Hdot=None, upwind_y=True):
    r"""``(NY, N + nc)``: the 3-D residual at every ``y``-sample of the state
    ``RHO (NY, N)``, ``H (NY, nc)`` in the frame moving at ``c``, with the time
    derivatives ``RHOdot (NY, N)`` (nodal), ``Hdot (NY, nc)`` (at the columns; None: 0,
    the steady residual of tests/test_transverse_fd.py).  ``upwind_y``: with
    :math:`\partial_y J_y` in the streamline-upwind residual."""
    from pft_fem.fem.forms import avalanche as forms2d
    from pft_fem.laws import reaction

    asm, hasm, ref = p.asm, p.hasm, p.ref
    T, lam2, m, C, d0 = p.T, p.lam2, p.material, p.C, p.slope
    ny = RHO.shape[0]
    RHOy, Hy = ddy(RHO, k), ddy(H, k)
    sq = p.s_q
    dof = p.to_dofs
    size = p.element_size()
    parts, psiy, gy, Jy = [], [], [], []
    for j in range(ny):
        rho, h, hy, rhoy = RHO[j], H[j], Hy[j], RHOy[j]
        Q, Psi, Ihat = p.column_integrals(rho)  # q(rho) integrated along each column
        sx = d0 - p.slope_op @ h  # the recovered slope of the columns, as in 2-D
        sy = -hy
        delta_col = np.hypot(sx, sy)
        vx = ((C / d0) * sx * h**1.5)[:, None] * Q
        vy = ((C / d0) * sy * h**1.5)[:, None] * Q
        px = ((C / d0) * sx * h**2.5)[:, None] * Psi
        py = ((C / d0) * sy * h**2.5)[:, None] * Psi
        hq, hxq, hyq = asm.values(dof(h)), asm.gradient(dof(h), 0), asm.values(dof(hy))
        r = asm.values(rho)
        rx, rs = asm.gradients(rho)
        ry = asm.values(rhoy)
        A11, A13, A22, A23 = hq, -sq * hxq, hq, -sq * hyq
        A33 = (1.0 + (sq * hxq) ** 2 + (sq * hyq) ** 2) / hq
        gx = lam2 * (A11 * rx + A13 * rs)
        gs = lam2 * (A13 * rx + A23 * ry + A33 * rs)
        gy.append(lam2 * (A22 * ry + A23 * rs))
        psiy.append(py.ravel())
        h1, hx1, hy1 = hasm.values(h), hasm.gradient(h, 0), hasm.values(hy)
        I1, Ix1 = hasm.values(Ihat), hasm.gradient(Ihat, 0)
        K = C / d0 * I1 * np.maximum(h1, 0.0) ** 2.5
        Jy.append(-K * hy1)
        # the time derivatives: 2-D quadrature (rho equation), 1-D (thickness equation)
        if Hdot is None:
            rdot, hdotq, hdot1 = 0.0, 0.0, np.zeros_like(h1)
        else:
            rdot = asm.values(RHOdot[j])
            hdotq = asm.values(dof(Hdot[j]))
            hdot1 = hasm.values(Hdot[j])
        parts.append(dict(rho=rho, h=h, hq=hq, hxq=hxq, r=r, rx=rx, rs=rs, ry=ry, gx=gx,
                          gs=gs, vx=asm.values(vx.ravel()), vy=asm.values(vy.ravel()),
                          psix_x=asm.gradient(px.ravel(), 0), delta=asm.values(dof(delta_col)),
                          h1=h1, hx1=hx1, hy1=hy1, I1=I1, Ix1=Ix1, Jx=K * (d0 - hx1),
                          Ihat=Ihat, rhoy=rhoy, hy=hy, rdot=rdot, hdotq=hdotq, hdot1=hdot1))
    psiy_y = ddy(np.array(psiy), k)
    gy_y = ddy(np.array(gy), k)
    Jy_y = ddy(np.array(Jy), k)
    out = []
    for j, P in enumerate(parts):
        rho, h = P["rho"], P["h"]
        W = -(P["psix_x"] + asm.values(psiy_y[j]) + sq * (P["hdotq"] - c * P["hxq"])) / P["hq"]
        val = P["hq"] * (T * (P["rdot"] + (P["vx"] - c) * P["rx"] + P["vy"] * P["ry"]
                              + W * P["rs"]) + reaction(P["r"], P["delta"], m))
        val = val - gy_y[j]  # int g_y phi_y dy = -int (d_y g_y) phi dy
        Rr = asm.vector(value=val, grad=np.stack([P["gx"], P["gs"]]))
        top, topy = rho[ref.surface], P["rhoy"][ref.surface]
        Rr[ref.surface] += hasm.vector(value=lam2 * (P["hx1"] * hasm.gradient(top, 0)
                                                     + P["hy1"] * hasm.values(topy)))
        d = p.rho_dirichlet
        Rr[d] = rho[d] - 1.0
        # thickness: conservation form, the 2-D upwind residual (with h_t) plus d_y J_y
        hdot1 = P["hdot1"]
        ta_r = forms2d.h_supg(P["h1"], hdot1, P["hx1"], P["I1"], P["Ix1"], C, d0, c, size,
                              0.0)[0]
        ta = forms2d.upwind_weight(P["h1"], P["hx1"], P["I1"], C, d0, c, size)
        grd = -(P["Jx"] - c * P["h1"]) + ta_r + (ta * Jy_y[j] if upwind_y else 0.0)
        Rh = hasm.vector(value=hdot1 + Jy_y[j], grad=grd[None])
        Rh[0] -= p.outflow_flux(h, P["Ihat"], c)[0]  # J_x - c h leaving at xi = 0
        Rh[p.h_in_col] = h[p.h_in_col] - p.inflow_thickness
        out.append(np.concatenate([Rr, Rh]))
    return np.array(out)


def check_uniform(twp, w, ny, k, seed=1):
    """``(|R3(wave)|_max, |R2(wave)|_max, |R3 - R2|_max at a y-uniform state off the
    wave with time derivatives, its scale)``: the 3-D residual of the tiled wave (its
    2-D residual, at Newton's tolerance) and, off the wave with nonzero rates, the
    difference from the 2-D co-moving residual with the same rates (round-off)."""
    from pft_fem.avalanche.problem import StepContext

    p = twp.problem
    N, nc = p.ref.N, p.ref.ncol
    R3 = residual3d(p, np.tile(w.rho, (ny, 1)), np.tile(w.h, (ny, 1)), w.speed, k)
    R2 = twp.steady_residual(w.rho, w.h, w.speed)
    rng = np.random.default_rng(seed)
    rho = np.minimum(w.rho + 0.01 * rng.standard_normal(N), 1.0)
    h = w.h * (1.0 + 0.01 * rng.standard_normal(nc))
    a0, dt = 1.5, 3.0  # a BDF2 step, histories off the state: nonzero rates
    b_rho = -a0 * w.rho + 0.02 * rng.standard_normal(N)
    b_h = -a0 * w.h + 0.02 * rng.standard_normal(nc)
    ctx = StepContext(0.0, dt, a0, b_rho, b_h, frame=w.speed)
    Q, Psi, Ihat = p.column_integrals(rho)
    F = p.fields(rho, h, ctx, Q, Psi)
    R2t = np.concatenate([p.rho_residual(rho, F, ctx), p.h_residual(h, ctx, Ihat)])
    R3t = residual3d(p, np.tile(rho, (ny, 1)), np.tile(h, (ny, 1)), w.speed, k,
                     np.tile((a0 * rho + b_rho) / dt, (ny, 1)),
                     np.tile((a0 * h + b_h) / dt, (ny, 1)))
    return (float(np.max(np.abs(R3))), float(np.max(np.abs(R2))),
            float(np.max(np.abs(R3t - R2t[None, :]))), float(np.max(np.abs(R2t))))


# -- the run ------------------------------------------------------------------------------

@dataclass
class Run:
    """A seeded 3-D run: per step the time, the ``cos/sin ky`` amplitudes (L2 and largest
    entry) of ``h`` and ``rho``, the projection on the seed, Newton's iterations and its
    last residual."""

    k: float
    dt: float
    scheme: str
    ny: int
    sigma: complex
    eps: float
    t: list = field(default_factory=list)
    amp_h: list = field(default_factory=list)
    amp_rho: list = field(default_factory=list)
    max_h: list = field(default_factory=list)
    proj: list = field(default_factory=list)
    iterations: list = field(default_factory=list)
    residual: list = field(default_factory=list)
    seconds: float = 0.0
    setup_seconds: float = 0.0

    def arrays(self):
        return {name: np.asarray(getattr(self, name)) for name in
                ("t", "amp_h", "amp_rho", "max_h", "proj", "iterations", "residual")}


def pick_mode(ts, i, mode):
    """``(sigma, q)`` at ``ts.k[i]``: ``mode`` "leading", "bending" or an index into the
    eigenvalues (largest real part first)."""
    if mode == "leading":
        return ts.leading(i)
    j = ts.bending[i] if mode == "bending" else int(mode)
    return ts.eigenvalues[i][j], ts.vectors[i][:, j]


def normalized(q, N):
    """``q`` with its largest ``h`` entry real positive (a real eigenvalue's eigenvector
    becomes real to round-off)."""
    j = N + int(np.argmax(np.abs(q[N:])))
    return q * (np.abs(q[j]) / q[j])


def mode_coefficient(X, ny):
    r""":math:`\hat X_1 = (2/N_Y)\sum_j X(y_j)e^{-iky_j}`: ``X = wave + Re(Xhat_1 e^{iky})
    + ...``."""
    return 2.0 / ny * np.fft.rfft(X, axis=0)[1]


def discrete_rate(sigma, dt, scheme):
    """The rate the scheme gives an exact eigenmode of ``sigma``: implicit Euler
    ``-log(1 - sigma dt)/dt``; BDF2 ``log(z)/dt``, ``z`` its principal root of
    ``(1.5 - sigma dt) z^2 - 2 z + 0.5 = 0``."""
    x = complex(sigma) * dt
    if scheme == "euler":
        return -np.log(1.0 - x) / dt
    z = np.roots([1.5 - x, -2.0, 0.5])
    return np.log(z[np.argmin(np.abs(z - np.exp(x)))]) / dt


def run3d(twp, w, k, dt, t_end, ny=8, scheme="bdf2", amplitude=1e-4, mode="leading",
          op=None, ts=None, xtol=1e-8, maxiter=12, seed="mode", progress=None) -> Run:
    """The 3-D run seeded with the mode ``mode`` at ``k`` (see the module docstring),
    ``t_end / dt`` fixed steps of ``scheme`` ("bdf2", its first step implicit Euler, or
    "euler") on ``ny`` samples across one period.  Newton stops when its largest
    correction is below ``xtol * amplitude + 1e-13`` (the residual recorded is the one
    before that last correction).  ``seed``: "mode", the eigenvector; "translation", the 2-D wave's
    translation mode (a front displaced by ``cos ky``: not an eigenvector at ``k > 0``, a
    mixture whose leading mode takes over).  ``progress(run)`` after each step."""
    from pft_fem.travelling.transverse import transverse_operator, transverse_spectrum

    t0 = time.perf_counter()
    p = twp.problem
    N = p.ref.N
    if op is None:
        op = transverse_operator(twp, w)
    if ts is None:
        ts = transverse_spectrum(twp, w, [k], n=10)
    i = int(np.argmin(np.abs(ts.k - k)))
    sigma, q = pick_mode(ts, i, mode)
    q = normalized(np.asarray(q, complex), N)
    if abs(sigma.imag) < 1e-12 * max(1.0, abs(sigma)):
        q = q.real.astype(complex)
    if seed == "mode":
        q0 = q
    elif seed == "translation":
        q0 = normalized(np.asarray(ts.vectors[0][:, ts.bending[0]], complex), N).real
    else:
        raise ValueError(f"seed {seed!r}: 'mode' or 'translation'")
    eps = amplitude / float(np.max(np.abs(q0[N:])))
    y = 2.0 * np.pi / k * np.arange(ny) / ny
    base = np.concatenate([w.rho, w.h])
    X = base[None, :] + eps * np.real(np.exp(1j * k * y)[:, None] * q0[None, :])
    R_wave = residual3d(p, np.tile(w.rho, (ny, 1)), np.tile(w.h, (ny, 1)), w.speed, k)
    modes = ny // 2 + 1
    kk = [m * k if not (ny % 2 == 0 and m == ny // 2) else 0.0 for m in range(modes)]
    lus = {}

    def factors(a0):
        if a0 not in lus:
            rate = a0 / dt
            lus[a0] = [spla.splu((op.jacobian(km) + rate * op.M).tocsc()) for km in kk]
        return lus[a0]

    run = Run(k, dt, scheme, ny, complex(sigma), eps)
    qn = np.vdot(q, q).real

    def record(t, X, its, res):
        Xh = mode_coefficient(X, ny)
        run.t.append(t)
        run.amp_h.append(float(np.linalg.norm(Xh[N:])))
        run.amp_rho.append(float(np.linalg.norm(Xh[:N])))
        run.max_h.append(float(np.max(np.abs(Xh[N:]))))
        run.proj.append(complex(np.vdot(q, Xh) / qn))
        run.iterations.append(its)
        run.residual.append(res)

    record(0.0, X, 0, float(np.max(np.abs(R_wave))))
    run.setup_seconds = time.perf_counter() - t0
    prev = None
    nsteps = int(round(t_end / dt))
    for step in range(1, nsteps + 1):
        if scheme == "bdf2" and prev is not None:
            a0, B = 1.5, -2.0 * X + 0.5 * prev
        else:
            a0, B = 1.0, -X
        lu = factors(a0)
        Y = X.copy()  # the start: the last state
        its = 0
        while its < maxiter:
            its += 1
            R = residual3d(p, Y[:, :N], Y[:, N:], w.speed, k,
                           (a0 * Y[:, :N] + B[:, :N]) / dt, (a0 * Y[:, N:] + B[:, N:]) / dt)
            r = float(np.max(np.abs(R)))
            Rh = np.fft.rfft(R, axis=0)
            dYh = np.empty_like(Rh)
            for m in range(modes):
                sol = lu[m].solve(np.stack([Rh[m].real, Rh[m].imag], axis=1))
                dYh[m] = sol[:, 0] + 1j * sol[:, 1]
            dY = np.fft.irfft(dYh, n=ny, axis=0)
            Y = Y - dY
            if float(np.max(np.abs(dY))) <= xtol * amplitude + 1e-13:  # (+ round-off)
                break
        else:  # (no break)
            raise RuntimeError(f"Newton did not converge at step {step} (t = {step * dt:g}): "
                               f"residual {r:.3e}, correction {np.max(np.abs(dY)):.3e}")
        prev, X = X, Y
        record(step * dt, X, its, r)
        if progress is not None:
            progress(run)
    run.seconds = time.perf_counter() - t0
    return run


def run3d_fem(twp, w, k, dt, t_end, ny=16, amplitude=1e-4, mode="leading", ts=None):
    """The same seeded run with the 3-D finite-element solver
    (:class:`~pft_fem.avalanche.problem3d.AvalancheProblem3D` on the wave's columns and
    levels extruded over one period ``2 pi / k`` with ``ny`` Q1 cells, periodic across
    the slope, the frame fixed at the wave's speed, BDF2 steps of ``dt``): ``(t, a,
    sigma)``, ``a`` the L2 norm over the columns of the ``cos/sin ky`` coefficient of
    ``h`` (:func:`mode_coefficient`).  The wave must be on quadrilaterals
    (``small_wave("quad")``)."""
    from pft_fem.avalanche.frame import FrameController, FrameOptions
    from pft_fem.avalanche.mesh3d import extruded_mesh
    from pft_fem.avalanche.problem import AvalancheState
    from pft_fem.avalanche.problem3d import AvalancheProblem3D
    from pft_fem.avalanche.stepper import TimeStepper
    from pft_fem.travelling.transverse import transverse_spectrum

    p2 = twp.problem
    ref2 = p2.ref
    if ts is None:
        ts = transverse_spectrum(twp, w, [k], n=10)
    sigma, q = pick_mode(ts, int(np.argmin(np.abs(ts.k - k))), mode)
    q = normalized(np.asarray(q, complex), ref2.N)
    ref = extruded_mesh(ref2, np.linspace(0.0, 2.0 * np.pi / k, ny + 1), "periodic")
    p = AvalancheProblem3D(ref, p2.slope, p2.material, p2.scales,
                           surface_condition=p2.surface_condition, inflow_thickness=w.h_bed)
    eps = amplitude / float(np.max(np.abs(q[ref2.N:])))
    E = np.exp(1j * k * ref.y_col)
    qr = q[:ref2.N].reshape(ref2.ncol, 1, ref2.nlev)
    rho = (w.rho.reshape(ref2.ncol, 1, ref2.nlev) + eps * np.real(qr * E[None, :, None]))
    h = w.h[:, None] + eps * np.real(q[ref2.N:, None] * E[None, :])
    frame = FrameController(FrameOptions(mode="fixed", speed=w.speed), ref.x_col, ref.L,
                            w.h_bed)
    stepper = TimeStepper(p, AvalancheState(0.0, rho.ravel(), h.ravel()), "bdf2",
                          frame=frame, dt=dt, adaptive=False, newton_tol=1e-12,
                          newton_max=30)

    def amplitude_of(hh):
        return float(np.linalg.norm(mode_coefficient(hh.reshape(ref.ncx, ny).T, ny)))

    t, a = [0.0], [amplitude_of(h.ravel())]
    for _ in stepper.advance(t_end):
        t.append(stepper.t)
        a.append(amplitude_of(stepper.state.h))
    return np.array(t), np.array(a), complex(sigma)


def fit(t, a, window):
    """``(rate, intercept)`` of the least-squares line of ``log a`` against ``t`` in
    ``window = (t0, t1)``."""
    t, a = np.asarray(t), np.asarray(a)
    sel = (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)
    if sel.sum() < 2:
        raise ValueError(f"the window {window} holds fewer than two samples")
    c = np.polyfit(t[sel], np.log(a[sel]), 1)
    return float(c[0]), float(c[1])


def phase_rate(t, proj, window):
    """The rate at which the projection's phase turns in ``window`` (Im sigma)."""
    t, ph = np.asarray(t), np.unwrap(np.angle(np.asarray(proj)))
    sel = (t >= window[0] - 1e-9) & (t <= window[1] + 1e-9)
    return float(np.polyfit(t[sel], ph[sel], 1)[0])


def rates(run: Run, window):
    """The fitted rates in ``window``: of the L2 amplitudes of ``h`` and ``rho``, the
    largest ``h`` entry, the projection's modulus and its phase."""
    A = run.arrays()
    return {"h": fit(A["t"], A["amp_h"], window)[0],
            "rho": fit(A["t"], A["amp_rho"], window)[0],
            "h_max": fit(A["t"], A["max_h"], window)[0],
            "proj": fit(A["t"], np.abs(A["proj"]), window)[0],
            "phase": phase_rate(A["t"], A["proj"], window)}


# -- output -------------------------------------------------------------------------------

def write_csv(run: Run, path):
    A = run.arrays()
    with open(path, "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["t", "amp_h", "amp_rho", "max_h", "proj_re", "proj_im", "newton_iterations",
                     "newton_residual", "sigma_line_h"])
        a0 = A["amp_h"][0]
        for j in range(len(A["t"])):
            wr.writerow([f"{A['t'][j]:.10g}", f"{A['amp_h'][j]:.10e}", f"{A['amp_rho'][j]:.10e}",
                         f"{A['max_h'][j]:.10e}", f"{A['proj'][j].real:.10e}",
                         f"{A['proj'][j].imag:.10e}", int(A["iterations"][j]),
                         f"{A['residual'][j]:.3e}",
                         f"{a0 * math.exp(run.sigma.real * A['t'][j]):.10e}"])


def plot(runs, window, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for run in runs:
        A = run.arrays()
        ax.plot(A["t"], np.log(A["amp_h"] / A["amp_h"][0]), "o-", ms=3,
                label=f"|h_1|, dt = {run.dt:g}")
        ax.plot(A["t"], np.log(A["amp_rho"] / A["amp_rho"][0]), "s--", ms=2,
                label=f"|rho_1|, dt = {run.dt:g}")
    r = runs[0]
    tt = np.array([0.0, r.t[-1]])
    ax.plot(tt, r.sigma.real * tt, "k-", lw=1, label=f"Re sigma t, sigma = {r.sigma.real:.5g}")
    ax.axvspan(*window, color="0.9", zorder=0, label="fit window")
    ax.set_xlabel("t")
    ax.set_ylabel("log(amplitude / amplitude(0))")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


class Printer:
    """``progress`` of :func:`run3d`: a row of the table every ``every`` steps and at the
    last step ``last``."""

    def __init__(self, every, last):
        self.every, self.last = every, last

    def __call__(self, run):
        j = len(run.t) - 1
        if j % self.every and j != self.last:
            return
        print(f"{run.t[j]:8.2f} {run.amp_h[j]:12.6e} {run.amp_rho[j]:12.6e} "
              f"{run.max_h[j]:12.6e} {abs(run.proj[j]):12.6e} "
              f"{np.angle(run.proj[j]):9.2e} {run.iterations[j]:6d} {run.residual[j]:9.2e}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--wave", choices=("small", "32deg"), default="small")
    ap.add_argument("--set", action="append", default=None, metavar="KEY=VALUE",
                    help=f"32deg: case keys (default {' '.join(KEYS_32)})")
    ap.add_argument("--k", type=float, default=0.1, help="wavenumber (1/grain)")
    ap.add_argument("--mode", default="leading",
                    help="the seed: 'leading', 'bending' or an eigenvalue index")
    ap.add_argument("--seed", choices=("mode", "translation"), default="mode",
                    help="the seed's shape: the eigenvector, or the 2-D translation mode")
    ap.add_argument("--dt", type=float, default=10.0)
    ap.add_argument("--t-end", type=float, default=200.0)
    ap.add_argument("--ny", type=int, default=8, help="samples across one y-period")
    ap.add_argument("--scheme", choices=("bdf2", "euler"), default="bdf2")
    ap.add_argument("--amplitude", type=float, default=1e-4,
                    help="the largest change of h of the seed")
    ap.add_argument("--window", type=float, nargs=2, default=None, metavar=("T0", "T1"),
                    help="fit window (default: the last three quarters of the run)")
    ap.add_argument("--halve", action="store_true", help="run at dt / 2 too")
    ap.add_argument("--every", type=int, default=0, help="print every this many steps")
    ap.add_argument("--out", default=".", help="folder for the CSV and PNG")
    ap.add_argument("--tag", default="", help="appended to the file names")
    a = ap.parse_args(argv)

    from pft_fem.travelling.transverse import transverse_operator, transverse_spectrum

    t0 = time.perf_counter()
    twp, w = small_wave() if a.wave == "small" else wave_32deg(a.set or KEYS_32)
    t_wave = time.perf_counter() - t0
    p = twp.problem
    print(f"wave {a.wave}: {p.ref.N} + {p.ref.ncol} unknowns, c = {w.speed:.6g}, "
          f"h_bed = {w.h_bed:.6g}, h_max = {np.max(w.h):.4g} ({t_wave:.1f} s)")
    t1 = time.perf_counter()
    op = transverse_operator(twp, w)
    ts = transverse_spectrum(twp, w, [a.k], n=10)
    i = int(np.argmin(np.abs(ts.k - a.k)))
    sigma, _ = pick_mode(ts, i, a.mode)
    print(f"spectrum ({time.perf_counter() - t1:.1f} s): 2-D leading sigma(0) = "
          f"{ts.leading(0)[0].real:+.6g}; at k = {a.k:g}: " +
          ", ".join(f"{x.real:+.6g}{x.imag:+.2g}j" for x in ts.eigenvalues[i][:5]) +
          f" (bending branch {ts.bending_rate[i]:+.6g}); seed ({a.mode}) "
          f"sigma = {sigma.real:+.6g}{sigma.imag:+.3g}j")
    u = check_uniform(twp, w, a.ny, a.k)
    print(f"unperturbed wave: |R3(wave)|_max = {u[0]:.2e} (2-D residual {u[1]:.2e}); "
          f"y-uniform 3-D vs 2-D co-moving residual with rates: {u[2]:.1e} of {u[3]:.2e}")
    window = tuple(a.window) if a.window else (0.25 * a.t_end, a.t_end)
    every = a.every or max(1, int(round(a.t_end / a.dt)) // 10)
    dts = [a.dt, a.dt / 2] if a.halve else [a.dt]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    suffix = ("" if a.seed == "mode" else f"_{a.seed}") + (f"_{a.tag}" if a.tag else "")
    runs = []
    for dt in dts:
        print(f"\n-- dt = {dt:g}, {a.scheme}, NY = {a.ny}, t_end = {a.t_end:g}, "
              f"seed: {a.seed}, amplitude {a.amplitude:g} in h")
        print(f"{'t':>8} {'|h_1|':>12} {'|rho_1|':>12} {'max|h_1|':>12} {'|proj|':>12} "
              f"{'arg proj':>9} {'newton':>6} {'residual':>9}")

        show = Printer(max(1, int(every * a.dt / dt)), int(round(a.t_end / dt)))
        run = run3d(twp, w, a.k, dt, a.t_end, a.ny, a.scheme, a.amplitude, a.mode, op, ts,
                    seed=a.seed, progress=show)
        runs.append(run)
        r = rates(run, window)
        sd = discrete_rate(sigma, dt, a.scheme)
        print(f"fit window [{window[0]:g}, {window[1]:g}]: rate of |h_1| {r['h']:+.6g}, of "
              f"|rho_1| {r['rho']:+.6g}, of max|h_1| {r['h_max']:+.6g}, of |proj| "
              f"{r['proj']:+.6g}; phase rate {r['phase']:+.3g}")
        print(f"Re sigma(k) = {sigma.real:+.6g} (Im {sigma.imag:+.3g}); the scheme's rate "
              f"of the exact mode {sd.real:+.6g}; fitted / sigma - 1: h "
              f"{r['h'] / sigma.real - 1:+.2e}, rho {r['rho'] / sigma.real - 1:+.2e}; "
              f"run {run.seconds:.1f} s (setup {run.setup_seconds:.1f} s), Newton "
              f"iterations per step {np.mean(run.iterations[1:]):.2f}")
        stem = f"transverse_growth_{a.wave}_k{a.k:g}_dt{dt:g}" + suffix
        write_csv(run, out / f"{stem}.csv")
        print(f"wrote {out / (stem + '.csv')}")
    if len(runs) == 2:
        r1, r2 = rates(runs[0], window)["h"], rates(runs[1], window)["h"]
        print(f"\ndt -> dt/2: the rate of |h_1| moves by {r2 - r1:+.3e} "
              f"({(r2 - r1) / sigma.real:+.2e} of sigma)")
    png = out / f"transverse_growth_{a.wave}_k{a.k:g}_dt{a.dt:g}{suffix}.png"
    plot(runs, window, png, f"{a.wave} wave, k = {a.k:g}: seeded 3-D run vs sigma(k)")
    print(f"wrote {png} ({time.perf_counter() - t0:.1f} s in all)")
    return runs


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
