"""The 2-D avalanche solver: consistency with 1-D, conservation, periodicity,
time order, diagnostics, meshes, outputs, resume and bad input."""

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pft_fem import Material, steady_profile
from pft_fem.avalanche.diagnostics import WaveSnapshot, WaveTracker, stationary_status
from pft_fem.avalanche.initial import column_profiles, initial_state
from pft_fem.avalanche.mesh import MeshError, load_reference_mesh, structured_mesh
from pft_fem.avalanche.problem import AvalancheProblem, AvalancheState, StepContext
from pft_fem.avalanche.stepper import SolverStop, TimeStepper
from pft_fem.cli import main
from pft_fem.plots.avalanche import wave_frame, wave_state
from pft_fem.steady.chute import h_stop

ROOT = Path(__file__).resolve().parents[1]
M = Material()
SLOPE = 0.633


@pytest.mark.parametrize("kind,degree,nz", [("tri", 1, 40), ("quad", 2, 20)])
def test_uniform_layer_relaxes_to_the_1d_profile(kind, degree, nz):
    """h uniform: the 2-D solution relaxes to the 1-D steady profile of the same
    h, slope and s-levels, to well within the discretization error."""
    h0 = 10.0
    ref = structured_mesh(8.0, 8, nz, kind, degree)
    prob = AvalancheProblem(ref, SLOPE, M)
    r, _ = column_profiles(np.full(ref.ncol, h0), ref.s_lev, SLOPE, M, prob.scales)
    r = np.clip(r + 0.05 * (ref.s_lev > 0), 0, 1)  # start away from it
    ts = TimeStepper(prob, AvalancheState(0.0, r.ravel(), np.full(ref.ncol, h0)), "bdf2",
                     dt=0.1, newton_tol=1e-10)
    for _ in ts.advance(600.0):
        pass
    rr = ts.state.rho.reshape(ref.ncol, ref.nlev)
    same = steady_profile(h0, SLOPE, M, degree=degree, n_elements=nz)
    fine = steady_profile(h0, SLOPE, M, degree=2, n_elements=400)
    z = ref.s_lev * h0
    d_same = np.max(np.abs(rr - same.rho_at(z)[None]))
    disc = np.max(np.abs(same.rho_at(z) - fine.rho_at(z)))  # discretization error of 1-D
    d_fine = np.max(np.abs(rr - fine.rho_at(z)[None]))
    assert d_same < 0.1 * disc  # quadrature orders differ (2-D: 2p, 1-D: 2p + 2)
    assert d_fine < 1.1 * disc
    assert np.max(np.abs(ts.state.h - h0)) < 1e-8
    vx, J, _, _ = prob.column_velocity(ts.state.rho, ts.state.h)
    assert vx[0, -1] == pytest.approx(fine.surface_velocity, rel=5e-3)
    assert J[0] == pytest.approx(fine.flux, rel=5e-3)


def _bump_problem(L=40.0, nx=80, nz=10, height=4.0, width=5.0, center=10.0, degree=1,
                  h_bed=None):
    ref = structured_mesh(L, nx, nz, "tri", degree)
    prob = AvalancheProblem(ref, SLOPE, M)
    st = initial_state(prob, h_bed, height, width, center)
    return prob, st


def test_initial_bump_on_a_jammed_bed_thicker_than_h_stop():
    """rho = "bump": on a bed at 1.2 h_stop the bed is jammed and the bump's columns
    carry the steady profile of their depth (the 1-D solver's, as with "profile")."""
    ref = structured_mesh(40.0, 80, 10, "tri", 1)
    prob = AvalancheProblem(ref, SLOPE, M)
    hs = h_stop(SLOPE, M)
    prof = initial_state(prob, 1.2 * hs, 4.0, 5.0, 20.0, rho="profile")
    bump = initial_state(prob, 1.2 * hs, 4.0, 5.0, 20.0, rho="bump")
    rp, rb = prof.rho.reshape(ref.ncol, ref.nlev), bump.rho.reshape(ref.ncol, ref.nlev)
    bed = bump.h <= 1.2 * hs + 0.04
    assert bed.any() and (~bed).any() and np.all(rb[bed] == 1.0)
    assert np.all(rp[bed, -1] < 0.99)  # "profile" makes the thick bed flow
    assert np.array_equal(rb[~bed], rp[~bed])
    c = int(np.argmax(bump.h))
    want = steady_profile(float(bump.h[c]), SLOPE, M).rho_at(ref.s_lev * bump.h[c])
    assert np.max(np.abs(rb[c] - want)) < 1e-3


def test_mass_conserved_to_round_off():
    prob, st = _bump_problem()
    m0 = prob.mass(st.h)
    ts = TimeStepper(prob, st, "bdf2", dt=0.05)
    worst = 0.0
    for _ in ts.advance(10.0):
        worst = max(worst, abs(prob.mass(ts.state.h) - m0) / m0)
    assert worst < 1e-13
    assert np.max(ts.state.h) < np.max(st.h)  # something happened


@pytest.mark.slow  # 13 s; the translated starts across x = L: tests/test_newton_start.py
def test_periodicity_wave_crossing_x_equals_L():
    """A run whose wave crosses x = L equals the same run shifted by half the
    domain (where it does not cross), up to the solver tolerance."""
    L, nx = 40.0, 80
    a_prob, a = _bump_problem(L, nx, center=30.0)  # front crosses x = L
    b_prob, b = _bump_problem(L, nx, center=10.0)
    outs = []
    for prob, st in ((a_prob, a), (b_prob, b)):
        ts = TimeStepper(prob, st, "bdf2", dt=0.05, adaptive=False, newton_tol=1e-11, newton_max=40)
        for _ in ts.advance(6.0):
            pass
        outs.append(ts.state)
    shift = nx // 2
    ha, hb = outs[0].h, np.roll(outs[1].h, shift)
    assert np.max(np.abs(ha - hb)) < 1e-7
    ra = outs[0].rho.reshape(nx, -1)
    rb = np.roll(outs[1].rho.reshape(nx, -1), shift, axis=0)
    assert np.max(np.abs(ra - rb)) < 1e-7
    # and the wave did cross: the front of run a is now beyond x = 0
    assert np.max(outs[0].h[: nx // 4]) > np.max(a.h[: nx // 4]) + 0.1


@pytest.mark.parametrize("scheme,order", [("backward_euler", 1), ("bdf2", 2)])
def test_time_order_of_the_coupled_scheme(scheme, order):
    """Self-convergence of the coupled (rho, h) solution in dt (smooth flow on a
    thick flowing layer with a small bump)."""
    hs = h_stop(SLOPE, M)
    prob, st = _bump_problem(L=20.0, nx=20, nz=8, height=1.0, width=4.0, center=10.0,
                             h_bed=2.0 * hs)
    dts = [0.04, 0.02, 0.01, 0.005]
    res = []
    for dt in dts:
        ts = TimeStepper(prob, st, scheme, dt=dt, adaptive=False, newton_tol=1e-12, newton_max=40)
        for _ in ts.advance(1.0):
            pass
        res.append(ts.state)
    dh = [np.max(np.abs(a.h - b.h)) for a, b in zip(res[:-1], res[1:], strict=True)]
    dr = [np.max(np.abs(a.rho - b.rho)) for a, b in zip(res[:-1], res[1:], strict=True)]
    for d in (dh, dr):
        rate = np.polyfit(np.log(dts[:-1]), np.log(d), 1)[0]
        assert rate == pytest.approx(order, abs=0.2), (rate, d)


def test_coupled_jacobian_taylor():
    """The coupled Jacobian is the derivative of the residuals except for the
    lagged velocity; with velocity_jacobian=True it is exact."""
    prob, st = _bump_problem(L=20.0, nx=40, nz=6)
    N = prob.ref.N
    ctx = StepContext(0.3, 0.3, 1.0, -st.rho, -st.h)

    def R(x):
        rho, h = x[:N], x[N:]
        Q, Psi, Ih = prob.column_integrals(rho)
        F = prob.fields(rho, h, ctx, Q, Psi)
        return np.concatenate([prob.rho_residual(rho, F, ctx), prob.h_residual(h, ctx, Ih)])

    x = np.concatenate([st.rho, st.h])
    rng = np.random.default_rng(3)
    v = np.concatenate([rng.normal(size=N) * (prob.ref.lev > 0), rng.normal(size=prob.ref.ncol)])
    for exact in (False, True):
        prob.velocity_jacobian = exact
        Q, Psi, Ih = prob.column_integrals(st.rho)
        F = prob.fields(st.rho, st.h, ctx, Q, Psi)
        J = prob.coupled_jacobian(st.rho, st.h, F, ctx, Ih)
        errs = []
        for e in (1e-3, 5e-4):
            errs.append(np.linalg.norm((R(x + e * v) - R(x - e * v)) / (2 * e) - J @ v)
                        / np.linalg.norm(J @ v))
        if exact:
            assert errs[-1] < 1e-5
            assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.2)  # O(e^2) remainder
        else:
            assert 1e-5 < errs[-1] < 0.1  # the lagged velocity term, small


def test_the_tracker_counts_the_separate_moving_bodies():
    """pieces: one wave is one body; two humps whose moving stretches are apart by more
    than PIECE_GAP grains of ground that rests or is bare are two, unless one moves
    slower than BODY_FRACTION of the other (a draining tail); a moving stretch
    across the periodic boundary is one; a dip within the gap does not split a body;
    a hump at rest is not a body."""
    from pft_fem.avalanche.diagnostics import PIECE_GAP, moving_pieces

    prob, _ = _bump_problem(L=200.0, nx=400, nz=4)
    x = prob.ref.x_col

    def hump(c, w):
        d = (x - c + 100.0) % 200.0 - 100.0
        return np.where(np.abs(d) < w, 1.0, 0.0)

    class FakeState:
        t = 0.0

    def pieces(h_add, moving):
        h = 5.0 + 3.0 * h_add
        fs = FakeState()
        fs.h = h
        tr = WaveTracker(prob, h_bed=5.0, h_stop=5.0)
        cols = {"h": h, "surface_velocity": np.asarray(moving, float), "static_layer": 0.5 * h}
        return tr.observe(fs, cols).pieces

    one = hump(60.0, 20.0)
    assert pieces(one, one) == 1
    two = hump(60.0, 20.0) + hump(130.0, 20.0)  # 30 grains of bed between them
    assert pieces(two, two) == 2
    assert pieces(two, hump(60.0, 20.0)) == 1  # the second hump rests
    assert pieces(two, hump(60.0, 20.0) + 0.1 * hump(130.0, 20.0)) == 1  # it drains slowly
    assert pieces(two, hump(60.0, 20.0) + 0.3 * hump(130.0, 20.0)) == 2  # it moves
    near = hump(60.0, 20.0) + hump(60.0 + 40.0 + 0.5 * PIECE_GAP, 20.0)
    assert pieces(near, near) == 1  # a gap narrower than PIECE_GAP
    wrap = hump(0.0, 20.0)  # across x = 0 = L
    assert pieces(wrap, wrap) == 1
    # the function alone, on an open row (no wrap): the two ends are two bodies
    assert moving_pieces(x, 5.0 + 3 * wrap, wrap, 5.0, 0.1, 0.5) == 2
    assert moving_pieces(x, 5.0 + 3 * wrap, wrap, 5.0, 0.1, 0.5, L=200.0) == 1
    assert moving_pieces(x, np.full_like(x, 5.0), np.ones_like(x), 5.0, 0.1, 0.5) == 0


def test_wave_tracker_on_a_synthetic_travelling_wave():
    prob, st = _bump_problem(L=100.0, nx=200, nz=4)
    x = prob.ref.x_col
    tr = WaveTracker(prob, h_bed=5.0, h_stop=5.0, threshold=0.1, window=20.0, tolerance=0.01)

    class FakeState:
        pass

    c = 1.5
    for k in range(25):
        t = 2.0 * k
        xf = (30.0 + c * t) % 100.0
        d = (x - xf + 50.0) % 100.0 - 50.0  # signed distance to the front
        h = 5.0 + np.where((d <= 0) & (d > -30), 4.0 * (1 + d / 30.0), 0.0)
        vs = np.where((d <= 0) & (d > -25), 1.0, 0.0)
        cols = {"h": h, "surface_velocity": vs, "static_layer": 0.5 * h}
        fs = FakeState()
        fs.t, fs.h = t, h
        snap = tr.observe(fs, cols)
    assert snap.exists
    assert snap.width == pytest.approx(25.0, abs=1.0)
    assert snap.h_max == pytest.approx(9.0, abs=0.2)
    assert snap.front_speed == pytest.approx(c, rel=1e-6)
    assert tr.stationary()
    rates = tr.rates()
    assert rates["front_speed"] == pytest.approx(c, rel=1e-6)
    assert abs(rates["dh_max_dt"]) < 1e-6
    # an accelerating wave is not stationary
    tr2 = WaveTracker(prob, 5.0, 5.0, window=20.0, tolerance=0.01)
    for k in range(25):
        t = 2.0 * k
        xf = (30.0 + 0.5 * t + 0.02 * t * t) % 100.0
        d = (x - xf + 50.0) % 100.0 - 50.0
        h = 5.0 + np.where((d <= 0) & (d > -30), 4.0 * (1 + d / 30.0), 0.0)
        fs = FakeState()
        fs.t, fs.h = t, h
        tr2.observe(fs, {"h": h, "surface_velocity": np.where((d <= 0) & (d > -25), 1.0, 0.0),
                         "static_layer": 0.5 * h})
    assert not tr2.stationary()
    assert tr2.rates()["front_acceleration"] == pytest.approx(0.04, rel=0.1)  # grid-limited
    assert isinstance(tr.snapshots[0], WaveSnapshot)
    # the Fig. 10b plots put the front at 0 with the wave behind it
    xs, _ = wave_frame(prob, tr)
    i = int(np.argmin(np.abs((x - snap.x_front % 100.0 + 50.0) % 100.0 - 50.0)))
    assert abs(xs[i]) <= 0.5 * (x[1] - x[0]) + 1e-12
    assert xs.min() >= -75.0 and xs.max() < 25.0
    # its title: before the lap, the fate of the excess mass over the window
    assert not snap.lapped
    said = wave_state(tr)
    assert said.startswith("on the bed, before its front reaches its own deposit: steady "
                           "(excess mass ") and said.endswith("per time unit over the last 20)")
    # ... and once the front has run onto ground it passed over, that it rides it
    for k in range(25, 36):
        t = 2.0 * k
        xf = (30.0 + c * t) % 100.0
        d = (x - xf + 50.0) % 100.0 - 50.0
        h = 5.0 + np.where((d <= 0) & (d > -30), 4.0 * (1 + d / 30.0), 0.0)
        fs = FakeState()
        fs.t, fs.h = t, h
        last = tr.observe(fs, {"h": h, "surface_velocity": np.where((d <= 0) & (d > -25), 1.0, 0.0),
                               "static_layer": 0.5 * h})
    assert last.lapped and last.width < 0.95 * 100.0
    t_lap = next(s.t for s in tr.snapshots if s.lapped)
    dep = last.deposit - 5.0
    assert wave_state(tr) == ("a wave of the periodic domain on its own deposit (reached at "
                              f"t = {t_lap:.4g}, deposit\u00a0−\u00a0bed = {dep:+.2g}), "
                              "not a solitary wave on the bed")
    # what a stationary wave is: solitary, riding its own deposit, or a flowing layer
    solitary = dataclasses.replace(snap, deposit=5.05, width=25.0)
    assert stationary_status(solitary, 100.0, 5.0, 0.1) == "stationary solitary wave"
    own = stationary_status(dataclasses.replace(solitary, deposit=5.3), 100.0, 5.0, 0.1)
    assert own.startswith("stationary on its own deposit (deposit - bed = +0.3)")
    layer = stationary_status(dataclasses.replace(solitary, width=100.0), 100.0, 5.0, 0.1)
    assert "whole layer flows" in layer


def test_mesh_file_equals_structured_graded_mesh(tmp_path):
    """The shipped graded mesh file read with meshio gives the same discrete
    problem as the structured mesh with the same levels."""
    ref_f = load_reference_mesh(ROOT / "meshes" / "graded_tri_200x30.vtu", 50.0)
    ref_s = structured_mesh(50.0, 200, 30, "tri", 1, np.linspace(0, 1, 31) ** 1.5)
    assert np.allclose(ref_f.s_lev, ref_s.s_lev)
    assert np.allclose(ref_f.x_col, ref_s.x_col)
    pf, ps = AvalancheProblem(ref_f, SLOPE, M), AvalancheProblem(ref_s, SLOPE, M)
    sf = initial_state(pf, None, 4.0, 5.0, 12.0)
    ss = initial_state(ps, None, 4.0, 5.0, 12.0)
    ctx = StepContext(0.1, 0.1, 1.0, -sf.rho, -sf.h)
    Rf = pf.rho_residual(sf.rho, pf.fields(sf.rho, sf.h, ctx, *pf.column_integrals(sf.rho)[:2]),
                         ctx)
    Rs = ps.rho_residual(ss.rho, ps.fields(ss.rho, ss.h, ctx, *ps.column_integrals(ss.rho)[:2]),
                         ctx)
    assert np.max(np.abs(Rf - Rs)) < 1e-10 * np.max(np.abs(Rs))


def test_non_columnar_mesh_is_refused(tmp_path):
    import meshio

    pts = np.array([[0, 0], [1, 0], [0.5, 0.4], [0, 1], [1, 1]], float)
    cells = [("triangle", np.array([[0, 1, 2], [0, 2, 3], [1, 4, 2], [2, 4, 3]]))]
    p = tmp_path / "bad.vtu"
    meshio.write(p, meshio.Mesh(np.column_stack([pts, np.zeros(5)]), cells))
    with pytest.raises(MeshError, match="not columnar"):
        load_reference_mesh(p, 10.0)
    with pytest.raises(MeshError, match="not found"):
        load_reference_mesh(tmp_path / "none.vtu", 10.0)


def test_small_case_through_the_cli_and_outputs_read_back(tmp_path, capsys):
    import meshio
    import pyvista as pv

    out = tmp_path / "run"
    assert main(["run", str(ROOT / "cases" / "solitary_small.toml"), "--out", str(out),
                 "-q"]) == 0
    text = capsys.readouterr().out
    assert "mass conserved to" in text and "front speed" in text
    reader = pv.get_reader(str(out / "avalanche.pvd"))
    times = reader.time_values
    assert times[0] == 0.0 and times[-1] == pytest.approx(20.0)
    reader.set_active_time_value(times[-1])
    mesh = reader.read()[0]
    assert {"rho", "velocity", "q", "delta", "h", "J"} <= set(mesh.point_data)
    fin = np.load(out / "final_state.npz")
    # the deformed geometry: top of the mesh is h
    assert mesh.points[:, 1].max() == pytest.approx(fin["h"].max(), rel=1e-12)
    m = meshio.read(out / sorted(p.name for p in out.glob("avalanche_surface_*.vtu"))[-1])
    assert {"h", "J", "surface_velocity", "static_layer"} <= set(m.point_data)
    for name in ("wave.png", "wave_history.png", "spacetime.png", "timeseries.png", "rho.png",
                 "summary.csv", "timeseries.csv"):
        assert (out / name).exists(), name
    ts = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    assert np.max(np.abs(ts["mass_drift"])) < 1e-13
    # the surface-velocity peak (Fig. 10): its distance behind the front, from the last
    # recorded profile and the front of the time series
    import csv

    with open(out / "summary.csv", newline="") as fh:
        row = next(csv.DictReader(fh))
    prof = np.load(out / "profiles.npz")
    assert prof["t"][-1] == pytest.approx(ts["t"][-1])
    xv = prof["x"][int(np.argmax(prof["surface_velocity"][-1]))]
    behind = (ts["x_front"][-1] - xv) % float(prof["L"])
    assert float(row["vmax_behind_front"]) == pytest.approx(behind, abs=1e-6)  # CSV digits
    assert 0.0 < behind < float(row["width"])


def _run_cli(args, **kw):
    return subprocess.Popen([sys.executable, "-m", "pft_fem", "run", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.slow  # 8 s; tests/test_stepper_checkpoint.py restores a stepper bitwise
def test_resume_after_kill_gives_the_uninterrupted_result(tmp_path):
    case = str(ROOT / "cases" / "solitary_small.toml")
    over = ["--set", "checkpoint.every=1", "--set", "output.plots=false", "-q"]
    full = tmp_path / "full"
    p = _run_cli([case, "--out", str(full), *over])
    assert p.wait(timeout=600) == 0, p.stderr.read()
    part = tmp_path / "part"
    p = _run_cli([case, "--out", str(part), *over], start_new_session=True)
    ck = part / "checkpoint.npz"
    t0 = time.time()
    killed_at = None
    while time.time() - t0 < 300:
        if ck.exists() and (part / "timeseries.csv").exists():
            rows = (part / "timeseries.csv").read_text().strip().splitlines()
            if len(rows) >= 4:  # header + initial + 2 outputs
                os.killpg(p.pid, signal.SIGKILL)
                killed_at = len(rows)
                break
        if p.poll() is not None:
            break
        time.sleep(0.05)
    p.wait(timeout=60)
    assert killed_at is not None, "the run finished before it could be killed"
    assert not (part / "final_state.npz").exists()
    q = _run_cli([case, "--out", str(part), "--resume", *over])
    assert q.wait(timeout=600) == 0, q.stderr.read()
    a, b = np.load(full / "final_state.npz"), np.load(part / "final_state.npz")
    assert float(a["t"]) == float(b["t"]) == 20.0
    assert np.array_equal(a["h"], b["h"]) and np.array_equal(a["rho"], b["rho"])
    assert "resumed from checkpoint" in (part / "run.log").read_text()
    ta = (full / "timeseries.csv").read_text()
    tb = (part / "timeseries.csv").read_text()
    assert ta == tb


def test_collapsing_mesh_stops_with_time_and_place(tmp_path, capsys):
    case = str(ROOT / "cases" / "solitary_small.toml")
    rc = main(["run", case, "--out", str(tmp_path), "-q", "--set", "bed.thickness=0.0005",
               "--set", "bump.height=0.001"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "collapsing mesh" in err and "t = " in err and "x = " in err
    assert (tmp_path / "avalanche.pvd").exists()


def test_newton_failure_at_the_smallest_step(tmp_path, capsys):
    case = str(ROOT / "cases" / "solitary_small.toml")
    rc = main(["run", case, "--out", str(tmp_path), "-q", "--set", "time.dt=1.0",
               "--set", "time.dt_min=1.0", "--set", "time.newton_max=2",
               "--set", "time.newton_tol=1e-14"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "at the smallest time step" in err and "t = " in err and "x = " in err
    assert "residual history: [" in err


def test_nan_stops_the_run_and_leaves_valid_outputs(tmp_path, monkeypatch):
    import pyvista as pv

    from pft_fem.app.runner import load_case, run_case
    from pft_fem.avalanche import problem as P
    from pft_fem.avalanche.observers import Checkpoint

    orig = P.AvalancheProblem.rho_residual

    def poisoned(self, rho, F, ctx):
        R = orig(self, rho, F, ctx)
        if ctx.t > 5.0:
            R[len(R) // 2] = np.nan
        return R

    monkeypatch.setattr(P.AvalancheProblem, "rho_residual", poisoned)
    case = load_case(ROOT / "cases" / "solitary_small.toml", ["checkpoint.every=1",
                                                              "output.plots=false"])
    with pytest.raises(SolverStop, match=r"NaN.*x = ") as e:
        run_case(case, tmp_path)
    assert e.value.time > 5.0
    d, extra = Checkpoint(tmp_path / "checkpoint.npz").load()
    assert float(d["t0"]) <= 5.0 + 1e-9
    reader = pv.get_reader(str(tmp_path / "avalanche.pvd"))
    reader.set_active_time_value(reader.time_values[-1])
    assert reader.read()[0].n_points > 0


def test_stepper_rejects_unknown_scheme():
    prob, st = _bump_problem(L=10.0, nx=10, nz=2)
    with pytest.raises(ValueError, match="valid values: 'backward_euler', 'bdf2'"):
        TimeStepper(prob, st, "rk4")
    for scheme in ("backward_euler", "bdf2"):  # the valid names it lists are accepted
        assert TimeStepper(prob, st, scheme).scheme.name == scheme
