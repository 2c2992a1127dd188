"""The 3-D avalanche problem (pft_fem.avalanche.problem3d): it reduces to the 2-D solver
where nothing varies across the slope, its Jacobian is the derivative of its residual,
it conserves the mass, and its order-parameter equation converges at the elements' rates
on a manufactured solution."""

import math

import numpy as np
import pytest
import sympy as sy

from pft_fem import Material, Scales, h_stop
from pft_fem.avalanche.frame import FrameController, FrameOptions
from pft_fem.avalanche.initial import initial_state
from pft_fem.avalanche.mesh import structured_mesh
from pft_fem.avalanche.mesh3d import ReferenceMesh3D, extruded_mesh
from pft_fem.avalanche.problem import AvalancheProblem, AvalancheState, Prescribed, StepContext
from pft_fem.avalanche.problem3d import AvalancheProblem3D
from pft_fem.avalanche.stepper import TimeStepper
from pft_fem.params import ParameterError

SLOPE = 0.633


def _residual(p, rho, h, ctx, frozen=None):
    """Both residuals; ``frozen`` = (Q, Psi): the velocity's column integrals held (the
    part of the Jacobian that is lagged)."""
    Q, Psi, Ihat = p.column_integrals(rho)
    if frozen is not None:
        Q, Psi = frozen
    F = p.fields(rho, h, ctx, Q, Psi)
    return np.concatenate([p.rho_residual(rho, F, ctx), p.h_residual(h, ctx, Ihat)]), F, Ihat


def _layer(ref, X, Y=None, height=2.0, width=5.0):
    """A thickness with a bump and an order parameter flowing near the surface."""
    across = 0.0 if Y is None else ((Y - 5.0) / 4.0) ** 2
    h = 3.0 + height * np.exp(-((X - 15.0) / width) ** 2 - across)
    rng = np.random.default_rng(0)
    rho = 1.0 - 0.6 * np.sin(np.pi * ref.s_dof / 2) * h[ref.col] / 5.0
    rho = np.clip(rho + 0.02 * rng.standard_normal(ref.N), 0.0, 1.0)
    rho[ref.bed] = 1.0
    return rho, h


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("open_bed", [False, True])
def test_a_y_uniform_state_has_the_2d_residual_and_jacobian(degree, open_bed):
    """Every row of a y-uniform state's 3-D residual, and of its Jacobian applied to a
    y-uniform vector, is the 2-D solver's on quadrilaterals times the row's width; on an
    open bed in a moving frame (the upwind term, the inflow plane, the outflow line) and
    the boundary rates too."""
    ref2 = structured_mesh(30.0, 10, 4, "quad", degree, periodic=not open_bed)
    ref3 = extruded_mesh(ref2, np.linspace(0.0, 3.0, 4))
    bed = {"inflow_thickness": 3.0} if open_bed else {}
    p2 = AvalancheProblem(ref2, SLOPE, surface_condition="dz", **bed)
    p3 = AvalancheProblem3D(ref3, SLOPE, surface_condition="dz", **bed)
    # a bump steeper than the plane at its rear (there delta = slope - h_x < 0)
    rho2, h2 = _layer(ref2, ref2.x_col, height=4.0, width=3.0)
    assert np.min(p2.recovered_slope(h2)) < 0
    b_rho, b_h = -0.9 * rho2, -0.95 * h2
    rho3, h3 = ref3.y_uniform(rho2.reshape(ref2.ncol, ref2.nlev), h2)
    br3, bh3 = ref3.y_uniform(b_rho.reshape(ref2.ncol, ref2.nlev), b_h)
    frame = 0.7 if open_bed else 0.0
    ctx2 = StepContext(1.0, 0.5, 1.0, b_rho, b_h, frame=frame)
    ctx3 = StepContext(1.0, 0.5, 1.0, br3, bh3, frame=frame)
    R2, F2, I2 = _residual(p2, rho2, h2, ctx2)
    R3, F3, I3 = _residual(p3, rho3, h3, ctx3)
    v2 = np.random.default_rng(3).standard_normal(R2.size)
    v3 = np.concatenate(ref3.y_uniform(v2[:ref2.N].reshape(ref2.ncol, ref2.nlev), v2[ref2.N:]))
    w2 = p2.coupled_jacobian(rho2, h2, F2, ctx2, I2) @ v2
    w3 = p3.coupled_jacobian(rho3, h3, F3, ctx3, I3) @ v3
    if open_bed:  # the plane is 3 wide
        np.testing.assert_allclose(p3.boundary_rates(rho3, h3, ctx3),
                                   3.0 * np.array(p2.boundary_rates(rho2, h2, ctx2)),
                                   rtol=1e-12)
    for iy in range(ref3.ncy):
        # the integral of the row's basis function across the slope (cells 1 wide): 1 for
        # Q1; Simpson's 1/3 (vertex) and 2/3 (midpoint) for Q2
        width = np.full(R2.size, 1.0 if degree == 1 else (1 / 3 if iy % 2 == 0 else 2 / 3))
        width[p2.rho_dirichlet] = 1.0  # the rows rho = 1 on the bed (and the inflow)
        if open_bed:
            width[ref2.N + p2.h_in_col] = 1.0  # the inflow's h
        rows = np.concatenate([ref3.grid[ref3.iy == iy].ravel(),
                               ref3.N + np.nonzero(ref3.iy == iy)[0]])
        np.testing.assert_allclose(R3[rows], width * R2, rtol=0, atol=1e-12 * np.abs(R2).max())
        np.testing.assert_allclose(w3[rows], width * w2, rtol=0, atol=1e-12 * np.abs(w2).max())


@pytest.mark.parametrize("y_boundary", ["periodic", "symmetry"])
@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("condition,open_bed", [("dz", False), ("dn", False), ("dz", True)])
def test_the_3d_jacobian_is_the_derivative_of_the_residual(y_boundary, degree, condition,
                                                           open_bed):
    """Central differences of the residual of a state varying in x, y and s, in a random
    direction of rho and h, with the velocity's column integrals held (the part the
    Jacobian lags): equal to the assembled Jacobian to 1e-8 (also on an open bed in a
    moving frame)."""
    ref = ReferenceMesh3D(np.linspace(0, 30, 7), np.linspace(0, 12, 4), np.linspace(0, 1, 4),
                          degree, periodic_x=not open_bed, y_boundary=y_boundary)
    p = AvalancheProblem3D(ref, SLOPE, surface_condition=condition,
                           inflow_thickness=3.0 if open_bed else None)
    rho, h = _layer(ref, ref.x_col[ref.ix], ref.y_col[ref.iy])
    ctx = StepContext(1.0, 0.5, 1.0, -0.9 * rho, -0.95 * h, frame=0.7 if open_bed else 0.0)
    Q, Psi, _ = p.column_integrals(rho)
    x = np.concatenate([rho, h])
    _, F, Ihat = _residual(p, rho, h, ctx)
    J = p.coupled_jacobian(rho, h, F, ctx, Ihat)
    d = np.random.default_rng(1).standard_normal(x.size)
    d[p.rho_dirichlet] = 0.0
    if open_bed:
        d[ref.N + p.h_in] = 0.0
    eps = 1e-6
    N = ref.N
    Rp = _residual(p, (x + eps * d)[:N], (x + eps * d)[N:], ctx, (Q, Psi))[0]
    Rm = _residual(p, (x - eps * d)[:N], (x - eps * d)[N:], ctx, (Q, Psi))[0]
    fd = (Rp - Rm) / (2 * eps)
    assert np.max(np.abs(fd - J @ d)) < 1e-8 * np.max(np.abs(fd))
    # the transverse terms are in it: without the y-slope of h the test would fail
    assert np.max(np.abs(np.diff(h.reshape(ref.ncx, ref.ncy), axis=1))) > 0.1


def _uniform_runs(steps=50):
    ref2 = structured_mesh(60.0, 30, 8, "quad", 1)
    p2 = AvalancheProblem(ref2, SLOPE, surface_condition="dz")
    s2 = initial_state(p2, height=4.0, width=12.0, center=30.0)
    ref3 = extruded_mesh(ref2, np.linspace(0.0, 4.0, 3))
    p3 = AvalancheProblem3D(ref3, SLOPE, surface_condition="dz")
    s3 = AvalancheState(0.0, *ref3.y_uniform(s2.rho.reshape(ref2.ncol, ref2.nlev), s2.h))
    # the same steps and Newton starts: fixed steps, the predictor (a 2-D run may also
    # start from the translated wave and move its LU with it, which 3-D does not)
    opts = dict(dt=0.5, adaptive=False, newton_tol=1e-10, newton_max=40,
                newton_start="extrapolation", translate_lu=False)
    out = []
    for p, s in ((p2, s2), (p3, s3)):
        ts = TimeStepper(p, s, "bdf2", **opts)
        for _ in ts.advance(0.5 * steps):
            pass
        assert ts.nstep == steps  # (no step cut: fixed steps that Newton solves)
        out.append((ts, p.mass(s.h), s.h))
    return ref3, out


def test_a_y_uniform_3d_run_is_the_2d_run():
    """50 BDF2 steps of the paper's bump on a periodic bed: the 3-D run (GMRES) stays
    uniform across the slope and equal to the 2-D run (sparse LU), h to 1e-8, and both
    conserve the mass to round-off."""
    ref3, ((ts2, m2, h2), (ts3, m3, _)) = _uniform_runs()
    assert ts3.t == pytest.approx(ts2.t, abs=1e-12) and ts2.t == pytest.approx(25.0)
    H = ts3.state.h.reshape(ref3.ncx, ref3.ncy)
    assert np.max(np.abs(H - ts2.state.h[:, None])) < 1e-8
    assert np.max(np.abs(ts2.state.h - h2)) > 1.0  # the bump flowed: not a trivial state
    assert abs(ts3.problem.mass(ts3.state.h) - m3) < 1e-12 * m3
    assert ts3.stats["newton_iterations"] == ts2.stats["newton_iterations"]


@pytest.mark.slow  # 2 s (the y-uniform runs check the mass in the default run)
def test_a_3d_bump_conserves_its_mass_and_spreads():
    """A bump finite across the slope on a y-periodic bed: the integral of h is
    conserved to round-off while the bump spreads sideways."""
    ref = ReferenceMesh3D(np.linspace(0, 60, 25), np.linspace(0, 30, 11), np.linspace(0, 1, 7),
                          1, periodic_x=True, y_boundary="periodic")
    p = AvalancheProblem3D(ref, SLOPE, surface_condition="dz")
    X, Y = ref.x_col[ref.ix], ref.y_col[ref.iy]
    h = 5.8 + 4.0 * np.exp(-((X - 30.0) / 8.0) ** 2 - ((Y - 15.0) / 6.0) ** 2)
    rho = np.ones(ref.N)
    rho[:] = 1.0 - 0.8 * np.maximum(h[ref.col] - 5.8, 0.0) / 4.0 * np.sin(
        np.pi * ref.s_dof / 2.0)
    m0 = p.mass(h)
    ts = TimeStepper(p, AvalancheState(0.0, rho, h), "bdf2", dt=0.5)
    for _ in ts.advance(20.0):
        pass
    H = ts.state.h.reshape(ref.ncx, ref.ncy)
    assert abs(p.mass(ts.state.h) - m0) < 1e-12 * m0
    assert np.ptp(H.max(axis=0)) < np.ptp(h.reshape(ref.ncx, ref.ncy).max(axis=0))


def _manufactured():
    """rho_e = 1 - A(t) sin(pi z / 2h) (1 + a sin(k x) cos(k y)) on h(x, y, t): rho = 1 on
    the bed and d rho / dz = 0 on the surface (the paper's condition, "dz"), varying along
    the surface (so the 3-D surface term is exercised); velocity prescribed."""
    x, y, z, t = sy.symbols("x y z t", real=True)
    m, sc, L = Material(), Scales(l_over_d=1.1, tau=0.8), 4.0
    k = 2 * sy.pi / L
    h = 2 + sy.Rational(1, 20) * sy.sin(k * x) * (1 + sy.sin(t / 2) / 2) + \
        sy.Rational(1, 25) * sy.cos(k * y)
    A = sy.Rational(1, 2) * (1 + sy.Rational(2, 5) * sy.sin(t / 2))
    rho = 1 - A * sy.sin(sy.pi * z / (2 * h)) * (1 + sy.Rational(3, 10) * sy.sin(k * x)
                                                  * sy.cos(k * y))
    vx = 1 + sy.Rational(3, 10) * sy.sin(k * x) * z / 2
    vy = sy.Rational(1, 4) * sy.cos(k * x) * sy.sin(k * y) * z / 2
    vz = sy.Rational(1, 5) * z * sy.cos(k * x)
    hx, hy = sy.diff(h, x), sy.diff(h, y)
    delta = sy.sqrt((SLOPE - hx) ** 2 + hy**2)
    zeta = m.A * (delta**2 - m.delta0**2)
    f = rho**2 - 2 * rho * m.rho_star + m.rho_star**2 * (1 - zeta)
    T, lam = sc.tau, sc.l_over_d
    S = (T * (sy.diff(rho, t) + vx * sy.diff(rho, x) + vy * sy.diff(rho, y)
              + vz * sy.diff(rho, z))
         - lam**2 * (sy.diff(rho, x, 2) + sy.diff(rho, y, 2) + sy.diff(rho, z, 2))
         + (rho - 1) * f)
    lam4 = {n: sy.lambdify((x, y, z, t), e, "numpy") for n, e in
            (("rho", rho), ("S", S), ("vx", vx), ("vy", vy), ("vz", vz), ("zeta", zeta))}
    lam3 = {n: sy.lambdify((x, y, t), e, "numpy") for n, e in
            (("h", h), ("hx", hx), ("hy", hy), ("ht", sy.diff(h, t)))}
    return m, sc, L, lam4, lam3


def _mms_error(n, degree, dt, t_end=0.2):
    m, sc, L, FN, FH = _manufactured()

    def thickness(xq, yq, t):
        return tuple(np.broadcast_to(FH[k](xq, yq, t), np.shape(xq))
                     for k in ("h", "hx", "hy", "ht"))

    def velocity(xq, yq, zq, t):
        return tuple(np.broadcast_to(FN[k](xq, yq, zq, t), np.shape(xq))
                     for k in ("vx", "vy", "vz"))

    ref = ReferenceMesh3D(np.linspace(0, L, n + 1), np.linspace(0, L, n + 1),
                          np.linspace(0, 1, n // 2 + 1), degree, periodic_x=True)
    p = AvalancheProblem3D(ref, SLOPE, m, sc, Prescribed(thickness, velocity,
                                                          lambda xq, yq, zq, t: FN["S"](
                                                              xq, yq, zq, t)))
    hc = FH["h"](ref.x_dof[ref.grid[:, 0]], ref.y_dof[ref.grid[:, 0]], 0.0)

    def exact(t):
        hh = FH["h"](ref.x_dof, ref.y_dof, t)
        return np.asarray(FN["rho"](ref.x_dof, ref.y_dof, ref.s_dof * hh, t), float)

    ts = TimeStepper(p, AvalancheState(0.0, exact(0.0), hc), "bdf2", dt=dt, adaptive=False,
                     newton_tol=1e-12, newton_max=30)
    ts.history.append((-dt, exact(-dt), hc))  # BDF2 from its first step
    for _ in ts.advance(t_end):
        pass
    hq = FH["h"](ref.x_q, ref.y_q, ts.t)
    err = (p.asm.values(ts.state.rho)
           - FN["rho"](ref.x_q, ref.y_q, ref.s_q * hq, ts.t)) ** 2
    assert np.all(FN["zeta"](ref.x_q, ref.y_q, 0.0, 0.0) < 1)
    return math.sqrt(float(np.sum(err * hq * p.asm.dx)))


@pytest.mark.slow  # 5 s and 9 s
@pytest.mark.parametrize("degree,rate,sizes", [(1, 2.0, (4, 8, 16)), (2, 3.0, (4, 6, 8))])
def test_manufactured_solution_converges_at_the_elements_rate_in_3d(degree, rate, sizes):
    errs = [_mms_error(n, degree, dt=0.01 if degree == 1 else 0.0025) for n in sizes]
    fitted = np.polyfit(np.log(1.0 / np.array(sizes)), np.log(errs), 1)[0]
    assert fitted == pytest.approx(rate, abs=0.25), (fitted, errs)


def test_bad_3d_settings_are_clear_errors():
    ref = ReferenceMesh3D(np.linspace(0, 10, 4), np.linspace(0, 4, 3), np.linspace(0, 1, 3),
                          periodic_x=False)
    with pytest.raises(ParameterError, match="inflow_thickness"):
        AvalancheProblem3D(ref, SLOPE)
    ref = ReferenceMesh3D(np.linspace(0, 10, 4), np.linspace(0, 4, 3), np.linspace(0, 1, 3),
                          periodic_x=True)
    with pytest.raises(ParameterError, match="preconditioner.*'rows', 'columns', 'lines'"):
        AvalancheProblem3D(ref, SLOPE, preconditioner="ilu")
    with pytest.raises(ParameterError, match="surface_condition"):
        AvalancheProblem3D(ref, SLOPE, surface_condition="dx")


@pytest.mark.slow  # 4 s
def test_a_symmetry_plane_is_half_of_the_mirrored_periodic_domain():
    """A bump symmetric about y = 0 on a plane periodic across the slope (width 2 W) and
    the half plane 0 < y < W with symmetry planes at both sides: the same evolution on
    the half, h to 1e-10 after 10 steps (measured 2e-12): the natural conditions of both
    weak forms are the mirror's, and the projected transverse slope vanishes on the
    planes (a one-sided projection there differed by 2e-4)."""
    W, n = 12.0, 6
    runs = []
    for y_vertices, boundary in ((np.linspace(-W, W, 2 * n + 1), "periodic"),
                                 (np.linspace(0.0, W, n + 1), "symmetry")):
        ref = ReferenceMesh3D(np.linspace(0, 40, 21), y_vertices - y_vertices[0],
                              np.linspace(0, 1, 7), 1, periodic_x=True, y_boundary=boundary)
        p = AvalancheProblem3D(ref, SLOPE, krylov_rtol=1e-12)
        X, Y = ref.x_col[ref.ix], ref.y_col[ref.iy] + y_vertices[0]
        h = 5.8 + 4.0 * np.exp(-((X - 20.0) / 6.0) ** 2 - (Y / 5.0) ** 2)
        rho = 1.0 - 0.2 * (h[ref.col] - 5.8) * np.sin(np.pi * ref.s_dof / 2.0)
        ts = TimeStepper(p, AvalancheState(0.0, rho, h), "bdf2", dt=0.5, adaptive=False,
                         newton_tol=1e-11, newton_max=40)
        for _ in ts.advance(5.0):
            pass
        runs.append((ref, ts.state.h.reshape(ref.ncx, ref.ncy), h.reshape(ref.ncx, ref.ncy)))
    (_, H_full, h_full), (_, H_half, _) = runs
    np.testing.assert_allclose(H_full[:, n:], H_half[:, :n], rtol=0, atol=1e-10)
    assert np.max(np.abs(H_full - h_full)) > 0.1  # the bump flowed


def _step_both(pair2, pair3, t_end, tol=1e-10, fo=None, h_bed=None):
    """The 2-D run ``(problem, state)`` and its 3-D extrusion stepped alike (fixed
    steps of 0.5, the predictor's start, the LU not moved with the wave); ``fo``: a
    frame (the 3-D one following the centreline's front); their two steppers."""
    opts = dict(dt=0.5, adaptive=False, newton_tol=tol, newton_max=40,
                newton_start="extrapolation", translate_lu=False)
    runs = []
    for (p, s), profile in ((pair2, None), (pair3, pair3[0].ref.centreline)):
        frame = (None if fo is None else
                 FrameController(fo, pair2[0].ref.x_col, p.ref.L, h_bed, profile=profile))
        ts = TimeStepper(p, s, "bdf2", frame=frame, **opts)
        for _ in ts.advance(t_end):
            pass
        runs.append(ts)
    return runs


@pytest.mark.slow  # 5 s (tests/test_avalanche3d.py runs the open bed through the CLI)
def test_a_y_uniform_3d_run_on_the_open_bed_is_the_2d_run():
    """30 steps of a bump on the open bed in a frame that follows the centreline front:
    the 3-D run (symmetry planes, GMRES) is the 2-D run (band LU in single precision), h
    and the frame's position to 1e-9, and its mass equals its budget of inflow and
    outflow to 1e-10."""
    hb = h_stop(SLOPE)
    ref2 = structured_mesh(120.0, 60, 10, "quad", 1, periodic=False)
    p2 = AvalancheProblem(ref2, SLOPE, surface_condition="dz", inflow_thickness=hb)
    s2 = initial_state(p2, height=5.0, width=10.0, center=70.0)
    ref3 = extruded_mesh(ref2, np.linspace(0.0, 4.0, 3), "symmetry")
    p3 = AvalancheProblem3D(ref3, SLOPE, surface_condition="dz", inflow_thickness=hb)
    s3 = AvalancheState(0.0, *ref3.y_uniform(s2.rho.reshape(ref2.ncol, ref2.nlev), s2.h))
    fo = FrameOptions(mode="front", speed=0.8, target=0.75)
    ts2, ts3 = _step_both((p2, s2), (p3, s3), 15.0, fo=fo, h_bed=hb)
    H = ts3.state.h.reshape(ref3.ncx, ref3.ncy)
    assert np.max(np.abs(H - ts2.state.h[:, None])) < 1e-9
    assert np.max(np.abs(ts2.state.h - s2.h)) > 1.0 and ts2.frame_position > 10.0
    assert ts3.frame_position == pytest.approx(ts2.frame_position, abs=1e-9)
    m3 = p3.mass(ts3.state.h)
    assert abs(ts3.budget[0] - m3) < 1e-10 * m3
    assert ts3.rates[0] > 0 and ts3.rates[1] > 0  # bed entering, deposit leaving


def test_q2_on_the_open_bed_in_a_moving_frame_steps_as_the_2d_run():
    """Q2 hexahedra on the open bed, a bump on a jammed bed, a frame moving at 0.8: the
    upwind weight's derivatives stay finite where the columns' interpolated I is zero or
    undershoots (they were 1e293 there: a singular Jacobian), and ten steps of the 3-D
    run are the 2-D Q2 run's to 1e-9."""
    hb = h_stop(SLOPE)
    ref2 = structured_mesh(60.0, 20, 4, "quad", 2, periodic=False)
    p2 = AvalancheProblem(ref2, SLOPE, surface_condition="dz", inflow_thickness=hb)
    s2 = initial_state(p2, height=4.0, width=8.0, center=35.0)
    ref3 = extruded_mesh(ref2, np.linspace(0.0, 4.0, 2), "symmetry")
    p3 = AvalancheProblem3D(ref3, SLOPE, surface_condition="dz", inflow_thickness=hb)
    s3 = AvalancheState(0.0, *ref3.y_uniform(s2.rho.reshape(ref2.ncol, ref2.nlev), s2.h))
    fo = FrameOptions(mode="fixed", speed=0.8)
    ts2, ts3 = _step_both((p2, s2), (p3, s3), 5.0, fo=fo, h_bed=hb)
    H = ts3.state.h.reshape(ref3.ncx, ref3.ncy)
    assert np.max(np.abs(H - ts2.state.h[:, None])) < 1e-9
    assert np.max(np.abs(ts2.state.h - s2.h)) > 0.1


def test_a_prescribed_velocity_with_a_free_thickness_steps_as_the_2d_run():
    """A prescribed velocity (the order parameter carried by a given field) with the
    thickness evolving: uniform across the slope, ten steps of the 3-D run are the 2-D
    run's (it raised a KeyError in the Jacobian); a prescribed thickness without a
    prescribed velocity is refused in both, naming why."""
    vel2 = Prescribed(velocity=lambda x, z, t: (0.3 * z / 5.0 + 0.0 * x, 0.02 * np.sin(x / 5.0)))
    vel3 = Prescribed(velocity=lambda x, y, z, t: (0.3 * z / 5.0 + 0.0 * x, 0.0 * y,
                                                   0.02 * np.sin(x / 5.0)))
    ref2 = structured_mesh(30.0, 15, 4, "quad", 1)
    p2 = AvalancheProblem(ref2, SLOPE, prescribed=vel2)
    s2 = initial_state(p2, height=3.0, width=6.0, center=15.0)
    ref3 = extruded_mesh(ref2, np.linspace(0.0, 4.0, 3))
    p3 = AvalancheProblem3D(ref3, SLOPE, prescribed=vel3)
    s3 = AvalancheState(0.0, *ref3.y_uniform(s2.rho.reshape(ref2.ncol, ref2.nlev), s2.h))
    out = [ts.state for ts in _step_both((p2, s2), (p3, s3), 5.0, tol=1e-11)]
    R = out[1].rho.reshape(ref2.ncol, ref3.ncy, ref2.nlev)
    np.testing.assert_allclose(R, out[0].rho.reshape(ref2.ncol, 1, ref2.nlev)
                               * np.ones((1, ref3.ncy, 1)), atol=1e-9)
    assert np.max(np.abs(out[0].h - s2.h)) > 1e-3  # the thickness evolved
    th3 = Prescribed(thickness=lambda x, y, t: (5.0 + 0 * x, 0 * x, 0 * x, 0 * x))
    with pytest.raises(ParameterError, match="prescribed thickness needs a prescribed "
                                             "velocity"):
        AvalancheProblem3D(ref3, SLOPE, prescribed=th3)
    with pytest.raises(ParameterError, match="prescribed thickness needs a prescribed "
                                             "velocity"):
        AvalancheProblem(ref2, SLOPE, prescribed=Prescribed(thickness=lambda x, t: (x,) * 3))


def test_an_unresolved_3d_front_stops_the_run_naming_its_row():
    """The stepper's check of a front undershooting the bed ahead of it looks along every
    row of columns of a 3-D bed and names the place (x and y)."""
    from pft_fem.avalanche.stepper import SolverStop

    ref = ReferenceMesh3D(np.linspace(0, 30, 31), np.linspace(0, 8, 5), np.linspace(0, 1, 4),
                          periodic_x=False, y_boundary="symmetry")
    p = AvalancheProblem3D(ref, SLOPE, inflow_thickness=5.8)
    h = np.full(ref.ncol, 5.8)
    H = h.reshape(ref.ncx, ref.ncy)
    H[10, :] = 8.0  # a bump at x = 10 ...
    H[20, 3] = 5.0  # ... and, ahead of it in the row y = 6, the bed 0.8 too thin
    ts = TimeStepper(p, AvalancheState(0.0, np.ones(ref.N), H.ravel()), "bdf2")
    with pytest.raises(SolverStop, match=r"front is not resolved: h = 5 at x = 20, y = 6"):
        ts._check_front(H.ravel())


def test_the_front_line_is_unwrapped_on_a_periodic_bed():
    """A bump moving through x = L on a bed periodic along the slope: the front found a
    whole period ahead of the highest column and unwrapped from the last output, so it
    moves on past L (7.5 grains ahead of the centre each time)."""
    from pft_fem.avalanche.layer3d import layer_snapshot

    ref = ReferenceMesh3D(np.linspace(0, 100, 101), np.linspace(0, 4, 3), np.linspace(0, 1, 3),
                          periodic_x=True)
    p = AvalancheProblem3D(ref, SLOPE)
    X, prev, fronts = ref.x_col[ref.ix], None, []
    for centre in (80.0, 90.0, 95.0, 99.0, 103.0):
        d = (X - centre + 50.0) % 100.0 - 50.0
        h = 5.8 + 3.0 * np.exp(-(d / 4.0) ** 2)
        prev = layer_snapshot(p, AvalancheState(0.0, np.ones(ref.N), h), 5.8, 0.1, 0.0, 0.0,
                              prev)
        fronts.append(prev["x_front"] - centre)
    np.testing.assert_allclose(fronts, fronts[0], atol=1e-9)
    assert 7.0 < fronts[0] < 8.0
