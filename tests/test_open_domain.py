"""The open co-moving domain: exact Jacobian, mass budget, frame invariance,
front-graded meshes, the lap flag of periodic runs, resume."""

import numpy as np
import pytest

from pft_fem import Material
from pft_fem.avalanche.diagnostics import WaveTracker, column_profiles_of
from pft_fem.avalanche.frame import FrameController, FrameOptions, front_position
from pft_fem.avalanche.initial import initial_state
from pft_fem.avalanche.mesh import MeshError, front_graded_vertices, structured_mesh
from pft_fem.avalanche.problem import AvalancheProblem, StepContext
from pft_fem.avalanche.stepper import TimeStepper
from pft_fem.steady import h_stop

M = Material()
SLOPE = 0.633
HS = h_stop(SLOPE, M)


def _open(L=30.0, nx=60, nz=6, surface="dn", xv=None):
    ref = structured_mesh(L, nx, nz, "tri", 1, periodic=False, x_vertices=xv)
    return AvalancheProblem(ref, SLOPE, M, surface_condition=surface, inflow_thickness=HS)


def _taylor(prob, st, ctx, exact=True, off_bed=False):
    """Relative remainders of the coupled Jacobian's Taylor test at two steps (``off_bed``:
    the order parameter perturbed only where it is below 1, where q is smooth for every
    mixing function)."""
    N = prob.ref.N

    def R(x):
        rho, h = x[:N], x[N:]
        Q, Psi, Ih = prob.column_integrals(rho)
        F = prob.fields(rho, h, ctx, Q, Psi)
        return np.concatenate([prob.rho_residual(rho, F, ctx), prob.h_residual(h, ctx, Ih)])

    x = np.concatenate([st.rho, st.h])
    rng = np.random.default_rng(5)
    v = np.concatenate([rng.normal(size=N), rng.normal(size=prob.ref.ncol)])
    if off_bed:
        v[:N][st.rho >= 1.0 - 1e-9] = 0.0
    prob.velocity_jacobian = exact
    Q, Psi, Ih = prob.column_integrals(st.rho)
    J = prob.coupled_jacobian(st.rho, st.h, prob.fields(st.rho, st.h, ctx, Q, Psi), ctx, Ih)
    return [np.linalg.norm((R(x + e * v) - R(x - e * v)) / (2 * e) - J @ v)
            / np.linalg.norm(J @ v) for e in (1e-3, 5e-4)]


@pytest.mark.parametrize("surface", ["dn", "dz"])
def test_open_domain_jacobian_is_exact(surface):
    """Inflow and outflow rows, the outflow flux and the paper's surface term are in
    the Jacobian exactly (O(e^2) remainder; the lab frame, no upwinding)."""
    prob = _open(surface=surface)
    st = initial_state(prob, None, 3.0, 3.0, 15.0)
    errs = _taylor(prob, st, StepContext(0.3, 0.3, 1.0, -st.rho, -st.h))
    assert errs[-1] < 1e-5 and errs[0] / errs[1] == pytest.approx(4.0, rel=0.2), errs


@pytest.mark.parametrize("surface", ["dn", "dz"])
def test_moving_frame_jacobian_is_exact(surface):
    """With the frame terms and the upwinded thickness equation (its weights
    differentiated too)."""
    prob = _open(surface=surface)
    st = initial_state(prob, None, 3.0, 3.0, 15.0)
    errs = _taylor(prob, st, StepContext(0.3, 0.3, 1.0, -st.rho, -st.h, frame=0.9))
    assert errs[-1] < 1e-5 and errs[0] / errs[1] == pytest.approx(4.0, rel=0.2), errs


@pytest.mark.parametrize("kw", [dict(mixing="logistic", mixing_width=0.08, mixing_center=0.45),
                                dict(mixing="two_exponent", u=2.2, mixing_a=2.5)],
                         ids=["logistic", "two_exponent"])
def test_the_jacobian_is_exact_with_every_mixing_function(kw):
    """q and q' of the other mixing families enter the residual and the Jacobian
    consistently (moving frame, the paper's surface condition).  The jammed bed's order
    parameter is not perturbed: q has a kink at rho = 1 for the logistic (as the power
    law has for u <= 1), and q'' blows up there for u < 2."""
    ref = structured_mesh(30.0, 60, 6, "tri", 1, periodic=False)
    prob = AvalancheProblem(ref, SLOPE, Material(**kw), surface_condition="dz",
                            inflow_thickness=HS)
    st = initial_state(prob, None, 3.0, 3.0, 15.0)
    errs = _taylor(prob, st, StepContext(0.3, 0.3, 1.0, -st.rho, -st.h, frame=0.9),
                   off_bed=True)
    assert errs[-1] < 1e-5 and errs[0] / errs[1] == pytest.approx(4.0, rel=0.2), errs


def test_upwind_jacobian_stays_finite_on_jammed_columns():
    """Where a column is jammed (its integral I -> 0) the upwind weight's Peclet number
    P -> infinity; its derivatives reach their limits (d(tau a)/dD -> -sgn(a)/|a|)
    instead of 1e296 from 1/sinh^2 of the capped P (a singular Q2 Jacobian in a moving
    frame).  Checked against central differences at a moderate P and for continuity
    down to I = 0."""
    from pft_fem.fem import forms
    h, hdot, hx, Ix = np.array([5.8]), np.array([0.02]), np.array([-0.05]), np.array([0.0])
    C, size, c, rate = 0.4, 0.5, 0.9, 1.5

    def supg(I):
        return forms.avalanche.h_supg(h, hdot, hx, np.array([I]), Ix, C, SLOPE, c, size, rate)

    I0, e = 1e-4, 1e-7
    fd = (supg(I0 + e)[0] - supg(I0 - e)[0]) / (2 * e)
    assert supg(I0)[1]["I"] == pytest.approx(fd, rel=1e-6)
    limit = supg(0.0)[1]["I"]
    assert np.all(np.isfinite(limit))
    assert supg(1e-9)[1]["I"] == pytest.approx(limit, rel=1e-6)
    assert supg(1e-9)[1]["h"] == pytest.approx(supg(0.0)[1]["h"], rel=1e-6)


def test_q2_moving_frame_jacobian_is_exact():
    """Q2 quadrilaterals on the open bed in a moving frame, a bump on a jammed bed (the
    columns ahead have I = 0 at some quadrature points)."""
    ref = structured_mesh(40.0, 20, 3, "quad", 2, periodic=False)
    prob = AvalancheProblem(ref, SLOPE, M, surface_condition="dz", inflow_thickness=HS)
    st = initial_state(prob, None, 3.0, 4.0, 20.0)
    errs = _taylor(prob, st, StepContext(0.3, 0.3, 1.0, -st.rho, -st.h, frame=0.9))
    assert errs[-1] < 1e-5 and errs[0] / errs[1] == pytest.approx(4.0, rel=0.2), errs


def _comoving_run(prob, t_end, fo=None, center=20.0, tol=3e-3):
    st = initial_state(prob, None, 5.0, 6.0, center)
    fc = FrameController(fo or FrameOptions(mode="front", speed=1.0), prob.ref.x_col,
                         prob.ref.L, HS)
    return TimeStepper(prob, st, "bdf2", frame=fc, rtol=tol, atol=tol), st


def test_mass_budget_closes_to_round_off():
    """d/dt int h = inflow - outflow for the discrete equations: the mass integrated
    from the boundary rates equals int h to round-off, while int h itself changes."""
    prob = _open(L=40.0, nx=80)
    ts, st = _comoving_run(prob, 20.0, center=25.0)
    m0 = prob.mass(st.h)
    worst, change = 0.0, 0.0
    for _ in ts.advance(20.0):
        m = prob.mass(ts.state.h)
        worst = max(worst, abs(m - ts.budget[0]) / m0)
        change = max(change, abs(m - m0) / m0)
    assert worst < 1e-13
    assert change > 1e-4  # material did enter and leave
    inflow, outflow = ts.rates
    assert inflow == pytest.approx(ts.frame_speed * HS, rel=1e-6)  # the jammed bed enters
    assert outflow > 0


def _lab_and_comoving(dx=1.0, nz=8, t_end=60.0):
    """Front speed over t = 30..t_end of the same bump in the lab (periodic, before the
    lap) and in the co-moving open frame."""
    out = {}
    ref = structured_mesh(200.0, int(200 / dx), nz, "tri", 1)
    lab = AvalancheProblem(ref, SLOPE, M, surface_condition="dn")  # as _open
    ts = TimeStepper(lab, initial_state(lab, None, 5.0, 6.0, 40.0), "bdf2", front_cfl=1.0)
    co = _open(L=120.0, nx=int(120 / dx), nz=nz)
    tc, _ = _comoving_run(co, t_end, center=75.0)
    for name, stepper, prob in (("lab", ts, lab), ("frame", tc, co)):
        tr = WaveTracker(prob, HS, HS)
        rows = []
        for t_out in np.arange(5.0, t_end + 1e-9, 5.0):
            for _ in stepper.advance(t_out):
                pass
            frame = None if name == "lab" else (stepper.frame_position, stepper.frame_speed,
                                                stepper.budget[0], *stepper.rates)
            snap = tr.observe(stepper.state, column_profiles_of(prob, stepper.state), frame)
            rows.append((snap.t, snap.x_front, snap.h_max))
        r = np.array(rows)
        sel = r[:, 0] >= 30.0
        out[name] = (np.polyfit(r[sel, 0], r[sel, 1], 1)[0], r[-1, 2], stepper.nstep)
    return out


def test_comoving_frame_gives_the_lab_frame_wave():
    """The same equations in a frame that follows the front: the wave's speed and
    height agree with the lab-frame run (periodic, before its lap) within their
    discretization errors at this coarse resolution (1 grain, 8 levels: about 0.5 %
    in h_max, 0.2 % in the speed between step sizes), in fewer steps."""
    out = _lab_and_comoving()
    (c_lab, h_lab, n_lab), (c_fr, h_fr, n_fr) = out["lab"], out["frame"]
    assert c_fr == pytest.approx(c_lab, rel=5e-3), out
    assert h_fr == pytest.approx(h_lab, rel=1e-2), out
    assert n_fr < n_lab


def test_front_is_held_at_its_target():
    prob = _open(L=60.0, nx=120)
    fo = FrameOptions(mode="front", speed=0.5, target=0.7, gain=0.1)
    ts, _ = _comoving_run(prob, 80.0, fo, center=36.0)
    offsets = []
    for t_out in (40.0, 80.0):
        for _ in ts.advance(t_out):
            pass
        offsets.append(front_position(prob.ref.x_col, ts.state.h, HS, 0.1) - 0.7 * 60.0)
    assert abs(offsets[1]) < 1.0 and abs(offsets[1]) < abs(offsets[0]) + 0.2, offsets
    assert ts.frame_position > 20.0  # the frame did travel with the wave


def _closed_loop(front_speed, dt, t_end=300.0, L=700.0, target=0.85):
    """The controller against a front that moves exactly at ``front_speed(t)`` (a
    tanh step of height 2 on the bed, sampled on 0.5-grain columns): the front's
    position in the frame after each step."""
    x = np.linspace(0.0, L, int(2 * L) + 1)
    fc = FrameController(FrameOptions(mode="front", speed=0.5, target=target), x, L, HS)
    lab, t, out = target * L, 0.0, []

    def h(front):
        return HS + 1.0 - np.tanh((x - front + fc.position + 4.42) / 3.0)

    fc.observe(t, h(lab))
    while t < t_end - 1e-9:
        c = fc.speed_for_step(t, h(lab))
        s = np.linspace(t, t + dt, 41)  # the front's path over the step (trapezoids)
        v = np.array([front_speed(si) for si in s])
        lab += float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(s)))
        fc.advance(c, dt)
        t += dt
        fc.observe(t, h(lab))
        out.append((t, fc.front(h(lab)) - target * L, c))
    return np.array(out)


@pytest.mark.fast
@pytest.mark.parametrize("dt", [0.5, 2.0])
@pytest.mark.parametrize("ramp", [0.0, 20.0, 100.0])
def test_the_frame_follows_a_front_accelerating_from_half_to_two(ramp, dt):
    """A front that goes from 0.5 to 2 at once (ramp 0, at t = 10) or over 20 or 100
    time units, the frame starting at 0.5: the front stays within 12 grains of its
    target (the room ahead of it is 105), returns to it, and the frame ends at the
    front's speed."""
    def speed(t):
        return 0.5 + 1.5 * (float(t > 10.0) if ramp == 0.0 else min(t / ramp, 1.0))

    run = _closed_loop(speed, dt)
    off = run[:, 1]
    assert off.max() < 12.0 and off.min() > -2.0, (off.max(), off.min())
    assert abs(off[-1]) < 0.2
    assert run[-1, 2] == pytest.approx(2.0, abs=0.01)
    assert off.max() > 1.0  # the front did run ahead while the frame caught up


def test_a_front_that_leaves_the_frame_stops_the_run(tmp_path, capsys):
    """A front closer to the inflow boundary than a tenth of the room ahead of its
    target stops the run at the step that takes it there, with the time and place: the
    bump set with its front 3 grains from the inflow of a 60-grain frame whose target
    is 0.5 (the limit: 57)."""
    prob = _open(L=60.0, nx=120)
    fo = FrameOptions(mode="front", speed=0.5, target=0.5)
    ts, st = _comoving_run(prob, 5.0, fo, center=50.0)
    assert ts.frame.escaping(st.h) is not None  # the front starts past 57
    from pft_fem.avalanche.stepper import SolverStop

    with pytest.raises(SolverStop, match=r"the front left the frame: it is at x = 5[789].*"
                                         r"from the inflow boundary at x = 60 .*behind x = 57"):
        for _ in ts.advance(5.0):
            pass
    # the same bump with its front behind x = 45 runs
    ts, st = _comoving_run(prob, 2.0, fo, center=30.0)
    assert ts.frame.escaping(st.h) is None
    for _ in ts.advance(2.0):
        pass
    assert ts.t == pytest.approx(2.0)


def test_front_graded_vertices():
    x = front_graded_vertices(300.0, 225.0, 0.5, 4.0, 40.0, 10.0, 1.1)
    d = np.diff(x)
    assert x[0] == 0.0 and x[-1] == 300.0 and np.all(d > 0)
    fine = (x[:-1] >= 185.0) & (x[1:] <= 235.0)
    assert np.allclose(d[fine], 0.5, rtol=1e-6)
    assert d.max() <= 4.0 * (1 + 1e-9) and d.max() > 3.0
    assert np.all(d[1:] / d[:-1] <= 1.1 * (1 + 1e-6) + 1e-12)
    assert np.all(d[:-1] / d[1:] <= 1.1 * (1 + 1e-6) + 1e-12)
    assert len(x) < 0.4 * 300 / 0.5  # far fewer columns than uniform at the front's spacing
    with pytest.raises(MeshError, match="dx_front <= dx_far"):
        front_graded_vertices(300.0, 225.0, 5.0, 4.0, 40.0, 10.0)


def test_periodic_run_flags_measurements_after_the_lap():
    """On the periodic domain the front reaches ground it already passed over after
    about (L - initial extent) / speed; from then on every snapshot says so."""
    ref = structured_mesh(40.0, 80, 6, "tri", 1)
    prob = AvalancheProblem(ref, SLOPE, M)
    ts = TimeStepper(prob, initial_state(prob, None, 4.0, 4.0, 10.0), "bdf2")
    tr = WaveTracker(prob, HS, HS)
    flags = []
    for t_out in np.arange(2.0, 40.0, 2.0):
        for _ in ts.advance(t_out):
            pass
        snap = tr.observe(ts.state, column_profiles_of(prob, ts.state))
        flags.append((snap.lapped, snap.x_front - tr.snapshots[0].x_tail))
    lapped = [f for f, _ in flags]
    assert not lapped[0] and lapped[-1]
    k = lapped.index(True)
    assert all(lapped[k:])  # once lapped, always lapped
    assert flags[k][1] >= 40.0 > flags[k - 1][1]


def test_unresolved_front_stops_the_run_with_time_and_place(tmp_path, capsys):
    """The jammed bed ahead of a front cannot thin: where h there falls more than
    max_undershoot below the bed the run stops, naming the time, the place and the fall
    of its last state (the mu0 = 0.5 bump at 36 deg on 1.2 h_stop, columns of 1 grain
    at the front and 6 levels: its front dips 0.25 below the bed by t = 2.3)."""
    from pft_fem.cli import main

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    args = ["run", str(root / "cases" / "sweeps" / "fate_point.toml"), "-q"]
    for s in ("avalanche.slope=0.7265", "bed.thickness_over_h_stop=1.2", "material.mu0=0.5",
              "avalanche.dx_front=1.0", "avalanche.dx_far=4.0", "avalanche.Nz=6",
              "avalanche.L=300", "frame.target=0.7", "bump.center=150", "time.t_end=3",
              "output.interval=1"):
        args += ["--set", s]
    assert main(args + ["--out", str(tmp_path / "a"), "--set", "time.max_undershoot=0.2"]) == 1
    msg = capsys.readouterr()
    assert "the front is not resolved" in msg.err and "refine the columns" in msg.err
    import re

    m = re.search(r"stopped at t = ([\d.]+): .*?h = ([\d.]+) at x = ([\d.]+), .*falls ([\d.]+) "
                  r"below the bed h_bed = ([\d.]+)", msg.err)
    t, h, x, fall, hb = map(float, m.groups())
    last = np.load(tmp_path / "a" / "final_state.npz")
    assert float(last["t"]) == pytest.approx(t, rel=1e-5) and t < 3.0
    cols = np.load(tmp_path / "a" / "profiles.npz")["x"]
    hc = last["h"]  # P1: one thickness per column
    ip = int(np.argmax(hc))
    j = ip + int(np.argmin(hc[ip:]))
    assert cols[j] == pytest.approx(x, abs=0.5) and hc[j] == pytest.approx(h, abs=1e-3)
    assert fall == pytest.approx(hb - h, abs=2e-3) and fall > 0.2
    # off: the same run goes on to its end
    assert main(args + ["--out", str(tmp_path / "b"), "--set", "time.max_undershoot=0"]) == 0


def test_fate_is_undecided_where_the_excess_mass_jumps():
    """The fate map's point at 32.8 deg on 0.9 h_stop (mu0 = 2): the end of the moving
    layer moved back 80 grains between two outputs (t = 270 -> 280) and the excess mass
    jumped 147 -> 194; its trend over t = 200-400 ("grows") says nothing about the wave.
    Smooth growth or decay at the fastest rates of the map, and noise, are no jump."""
    from pft_fem.avalanche.diagnostics import excess_mass_jumps

    series = [177.0, 171.5, 167.5, 163.6, 159.8, 155.0, 151.4, 146.9, 194.4, 194.3, 194.3,
              194.3, 194.3, 194.4, 194.6, 193.0, 193.3, 193.5, 193.9, 192.5, 192.9]
    assert excess_mass_jumps(series)
    t = np.arange(0.0, 201.0, 10.0)
    for rate in (4e-3, -4e-3, 1e-4, 0.0):
        assert not excess_mass_jumps(200.0 * np.exp(rate * t))
    assert not excess_mass_jumps(200.0 + 0.5 * np.sin(t))


def test_band_order_makes_the_open_jacobian_a_band():
    """Column by column (rho's levels, then h), the coupled Jacobian of an open
    domain couples only neighbouring columns: its bandwidth is below three columns'
    unknowns (the periodic mesh's last column couples to its first)."""
    prob = _open(L=30.0, nx=60, nz=6, surface="dz")
    st = initial_state(prob, None, 3.0, 3.0, 15.0)
    ctx = StepContext(0.3, 0.3, 1.0, -st.rho, -st.h, frame=0.9)
    prob.velocity_jacobian = True
    Q, Psi, Ih = prob.column_integrals(st.rho)
    J = prob.coupled_jacobian(st.rho, st.h, prob.fields(st.rho, st.h, ctx, Q, Psi), ctx, Ih)
    order = prob.ref.band_order()
    assert np.array_equal(np.sort(order), np.arange(J.shape[0]))
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    coo = J.tocoo()
    width = int(np.max(np.abs(inv[coo.row] - inv[coo.col])))
    assert width < 3 * (prob.ref.nlev + 1), width
    per = structured_mesh(30.0, 60, 6, "tri", 1)
    pp = AvalancheProblem(per, SLOPE, M)
    sp_ = initial_state(pp, None, 3.0, 3.0, 15.0)
    Q, Psi, Ih = pp.column_integrals(sp_.rho)
    Jp = pp.coupled_jacobian(sp_.rho, sp_.h, pp.fields(sp_.rho, sp_.h, ctx, Q, Psi), ctx, Ih)
    o = per.band_order()
    inv = np.empty_like(o)
    inv[o] = np.arange(len(o))
    coo = Jp.tocoo()
    assert int(np.max(np.abs(inv[coo.row] - inv[coo.col]))) > 0.9 * Jp.shape[0]


def test_ordered_lu_solves_as_the_default_lu():
    """The LU in another order solves the same systems (random band-like matrix and
    the open avalanche's steps: the same states to round-off)."""
    import scipy.sparse as sp

    from pft_fem.nonlinear.linear import OrderedLU, splu

    rng = np.random.default_rng(2)
    n = 300
    A = sp.random(n, n, density=0.02, random_state=3) + sp.diags(np.full(n, 4.0))
    b = rng.normal(size=n)
    order = rng.permutation(n)
    x = OrderedLU(A, order).solve(b)
    assert np.linalg.norm(A @ x - b) < 1e-12 * np.linalg.norm(b)
    assert np.allclose(x, splu(A).solve(b), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="permutation of the 300 unknowns"):
        OrderedLU(A, np.zeros(n, int))

    def run(factorize):
        prob = _open(L=40.0, nx=80)
        ts, _ = _comoving_run(prob, 10.0, center=25.0)
        if factorize is not None:
            ts.linear.factorize = factorize
        for _ in ts.advance(10.0):
            pass
        return ts.state.h, ts.linear.factorize

    h_band, used = run(None)
    n = 81 * 7 + 81  # rho on 81 columns x 7 levels, h on 81 columns
    assert isinstance(used(sp.eye(n).tocsc()), OrderedLU)  # open P1: in band order
    h_mmd, _ = run(splu)
    assert np.max(np.abs(h_band - h_mmd)) < 1e-8


def test_surface_velocity_peak_is_measured_from_the_front_in_the_frame():
    """summary.csv's ``vmax_behind_front`` on an open domain: the front's lab position
    minus the frame's travel, minus the column of the largest surface velocity."""
    import dataclasses

    from pft_fem.app.kinds.avalanche_summary import vmax_behind_front

    prob = _open(L=60.0, nx=120)
    st = initial_state(prob, None, 4.0, 4.0, 30.0)
    tr = WaveTracker(prob, HS, HS)
    snap = tr.observe(st, column_profiles_of(prob, st), (12.5, 0.8, None, 0.0, 0.0))
    vs = column_profiles_of(prob, st)["surface_velocity"]
    xv = prob.ref.x_col[int(np.argmax(vs))]
    assert snap.exists and snap.x_front > 12.5 + xv  # lab coordinates, ahead of the peak
    got = vmax_behind_front(prob, st, snap)
    assert got == pytest.approx(snap.x_front - 12.5 - xv, abs=1e-12)
    assert 0.0 < got < snap.width
    assert np.isnan(vmax_behind_front(prob, st, dataclasses.replace(snap, exists=False)))
