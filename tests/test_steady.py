"""1-D steady finite-element solver: forms, convergence, profiles, velocities."""

import math

import numpy as np
import pytest
import skfem as fem
from scipy.integrate import quad, solve_bvp
from skfem.helpers import dot, grad

from pft_fem import (
    ConvergenceError,
    FirstIntegral,
    Material,
    NoFlowError,
    Scales,
    SoftGrainLaw,
    laws,
    steady_profile,
)
from pft_fem.fem.assembly import Assembler
from pft_fem.steady import ChuteProblem
from pft_fem.steady.chute import flow_rule, h_stop

M = Material()


def test_assembler_matches_scikit_fem_forms():
    """Every kind of term of the pattern-reusing assembler against skfem asm, on the
    factorized path (P1: constant gradients; all: element-independent values) and on
    the table path."""
    skew = fem.MeshTri.init_tensor(np.linspace(0, 2, 5), np.linspace(0, 1, 4))
    skew = fem.MeshTri(skew.p + 0.05 * np.sin(3 * skew.p[::-1]), skew.t)  # non-uniform cells
    for mesh, elem in [(fem.MeshLine(np.linspace(0, 1, 9)), fem.ElementLineP2()),
                       (fem.MeshLine(np.linspace(0, 1, 9) ** 1.5), fem.ElementLineP1()),
                       (skew, fem.ElementTriP1()),
                       (fem.MeshTri.init_tensor(np.linspace(0, 2, 5), np.linspace(0, 1, 4)),
                        fem.ElementTriP2()),
                       (fem.MeshQuad.init_tensor(np.linspace(0, 2, 4), np.linspace(0, 1, 3)),
                        fem.ElementQuad2()),
                       (fem.MeshQuad.init_tensor(np.linspace(0, 2, 5) ** 1.3,
                                                 np.linspace(0, 1, 3)), fem.ElementQuad1()),
                       (fem.MeshHex.init_tensor(np.linspace(0, 2, 4) ** 1.4, np.linspace(0, 1, 3),
                                                np.linspace(0, 1, 3) ** 2), fem.ElementHex1()),
                       (fem.MeshHex.init_tensor(np.linspace(0, 2, 3) ** 1.4, np.linspace(0, 1, 3),
                                                np.linspace(0, 1, 3)), fem.ElementHex2())]:
        b = fem.Basis(mesh, elem)
        A = Assembler(b)
        rng = np.random.default_rng(0)
        x = rng.normal(size=b.N)
        c = 1.0 + np.asarray(b.global_coordinates())[0] ** 2
        dim = mesh.dim()
        bvec = np.stack([np.sin(np.asarray(b.global_coordinates())[i]) for i in range(dim)])
        D = np.zeros((dim, dim) + c.shape)
        for i in range(dim):
            D[i, i] = 1.0 + i + c
        if dim >= 2:
            D[0, 1] = D[1, 0] = 0.3 * c
        if dim == 3:
            D[0, 2], D[2, 0], D[1, 2] = 0.2 * c, -0.1 * c, 0.25

        @fem.BilinearForm
        def ref(u, v, w):
            out = w["c"] * u * v
            for i in range(dim):
                out = out + v * w["b"][i] * u.grad[i] + u * w["g"][i] * v.grad[i]
                for j in range(dim):
                    out = out + w["D"][i, j] * u.grad[j] * v.grad[i]
            return out

        @fem.LinearForm
        def refv(v, w):
            return w["c"] * w["x"] * v + dot(w["b"], grad(v))

        gvec = np.stack([np.cos(np.asarray(b.global_coordinates())[i]) + i for i in range(dim)])
        Kref = ref.assemble(b, c=c, b=bvec, D=D, g=gvec).toarray()
        K = A.matrix(mass=c, advection=bvec, diffusion=D, test_gradient=gvec).toarray()
        assert np.max(np.abs(K - Kref)) < 1e-12 * np.max(np.abs(Kref))
        A.factorized = False
        Kt = A.matrix(mass=c, advection=bvec, diffusion=D, test_gradient=gvec).toarray()
        A.factorized = True
        assert np.max(np.abs(Kt - Kref)) < 1e-12 * np.max(np.abs(Kref))
        assert A._phi0 is not None  # Lagrange values never depend on the element
        assert (A._dphi0 is not None) == (elem.maxdeg == 1 and not isinstance(
            elem, (fem.ElementQuad1, fem.ElementHex1)))
        # axis-aligned boxes: the gradients are the reference element's scaled per element
        boxes = isinstance(mesh, (fem.MeshLine, fem.MeshQuad, fem.MeshHex))
        assert (A._gscale is not None) == (boxes and A._dphi0 is None)
        xq = A.values(x)
        assert np.allclose(xq, np.asarray(b.interpolate(x)))
        assert np.allclose(A.gradients(x), b.interpolate(x).grad)
        vref = refv.assemble(b, c=c, x=b.interpolate(x), b=bvec)
        assert np.allclose(A.vector(value=c * xq, grad=bvec), vref, atol=1e-12)
        assert np.allclose(A.value_operator() @ x, xq.ravel())


@pytest.mark.parametrize("degree", [1, 2])
def test_jacobian_taylor(degree):
    """|R(x + e v) - R(x) - e J v| = O(e^2); also dR/dh."""
    prob = ChuteProblem(0.7, M, degree=degree, n_elements=20)
    rng = np.random.default_rng(1)
    x = 0.5 + 0.3 * rng.random(prob.N)
    x[prob.bed] = 1.0
    v = rng.normal(size=prob.N)
    v[prob.bed] = 0.0
    h = 4.0
    R0, J = prob.residual(x, h), prob.jacobian(x, h)
    errs = []
    for e in (1e-2, 5e-3, 2.5e-3, 1.25e-3):
        errs.append(np.linalg.norm(prob.residual(x + e * v, h) - R0 - e * (J @ v)))
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(rates - 2) < 0.05), rates
    errs = [np.linalg.norm(prob.residual(x, h + e) - R0 - e * prob.dresidual_dh(x, h))
            for e in (1e-2, 5e-3, 2.5e-3)]
    assert np.all(np.abs(np.log2(np.array(errs[:-1]) / np.array(errs[1:])) - 2) < 0.05)


@pytest.mark.parametrize("degree,rate", [(1, 2.0), (2, 3.0)])
def test_manufactured_solution_rates(degree, rate):
    r"""rho_e = 1 - a sin(pi z / 2h) solves the problem with the source
    S = (rho_e - 1) f(rho_e) - lam^2 rho_e''; L2 error rate P1 ~ 2, P2 ~ 3."""
    a, h, slope, lam = 0.6, 5.0, 0.7, 1.3
    k = math.pi / (2 * h)
    exact = lambda z: 1 - a * np.sin(k * z)
    d2 = lambda z: a * k * k * np.sin(k * z)  # rho_e''

    def source(z, h_):
        r = exact(z)
        return laws.reaction(r, slope, M) - lam**2 * d2(z)  # S = g - lam^2 rho_e''

    errs, sizes = [], []
    for n in (8, 16, 32, 64):
        prob = ChuteProblem(slope, M, degree=degree, n_elements=n, scales=Scales(lam),
                            source=source, intorder=8)
        # start near the exact solution: the problem has several solutions
        res = prob.solve(h, exact(prob.s * h) + 0.05 * prob.s * (1 - prob.s))
        rq = prob.asm.values(res.x)
        e2 = np.sum((rq - exact(prob.s_q * h)) ** 2 * prob.asm.dx) * h
        errs.append(math.sqrt(e2))
        sizes.append(h / n)
    fitted = np.polyfit(np.log(sizes), np.log(errs), 1)[0]
    assert fitted == pytest.approx(rate, abs=0.1), (fitted, errs)


def _bvp_profile(h, slope, m=M, guess=None, lam=1.0):
    """Independent solution of Eq. (21) with scipy.integrate.solve_bvp."""
    z = np.linspace(0, h, 400)
    y0 = np.vstack([guess(z), np.gradient(guess(z), z)])

    def rhs(z, y):
        return np.vstack([y[1], laws.reaction(y[0], slope, m) / lam**2])

    def bc(ya, yb):
        return np.array([ya[0] - 1.0, yb[1]])

    sol = solve_bvp(rhs, bc, z, y0, tol=1e-10, max_nodes=200000)
    assert sol.success
    return sol


@pytest.mark.parametrize("slope,ratio", [(0.633, 1.5), (0.7, 2.5), (0.9, 1.2)])
def test_profile_matches_solve_bvp(slope, ratio):
    hs = h_stop(slope, M)
    h = ratio * hs
    p = steady_profile(h, slope, M, n_elements=400)
    sol = _bvp_profile(h, slope, guess=lambda z: p.rho_at(z))
    z = np.linspace(0, h, 57)
    # P2 pointwise error ~ dz^3: 1.4e-9 at 400 elements on h = 8.7
    assert np.max(np.abs(sol.sol(z)[0] - p.rho_at(z))) < 1e-8
    # velocity and flux from the BVP profile by adaptive quadrature (Eqs. 27, 28)
    C = math.sin(math.atan(slope)) / (M.mu0 * math.sqrt(math.cos(math.atan(slope))))
    q = lambda zz: laws.stress_partition(sol.sol(zz)[0], M.u)
    J = C * quad(lambda zz: q(zz) * (h - zz) ** 1.5, 0, h, limit=400, epsabs=1e-13)[0]
    Vs = C * quad(lambda zz: q(zz) * math.sqrt(h - zz), 0, h, limit=400, epsabs=1e-13)[0]
    assert p.flux == pytest.approx(J, rel=1e-8)
    assert p.mean_velocity == pytest.approx(J / h, rel=1e-8)
    assert p.surface_velocity == pytest.approx(Vs, rel=1e-8)
    zm = 0.37 * h
    vm = C * quad(lambda zz: q(zz) * math.sqrt(h - zz), 0, zm, limit=400, epsabs=1e-13)[0]
    assert p.velocity_at(zm)[0] == pytest.approx(vm, rel=1e-8)
    # the static layer: v(z_stat) = 0.1 V_s
    assert p.velocity_at(p.static_layer)[0] == pytest.approx(0.1 * p.surface_velocity, rel=1e-9)
    assert p.froude == pytest.approx(J / h / math.sqrt(h * math.cos(math.atan(slope))))


@pytest.mark.parametrize("kw", [dict(mixing="logistic", mixing_width=0.05, mixing_center=0.4),
                                dict(mixing="logistic", mixing_width=2.0, mixing_center=0.6),
                                dict(mixing="two_exponent", u=2.7, mixing_a=3.0),
                                dict(mixing="two_exponent", u=0.7, mixing_a=0.5)],
                         ids=["logistic-sharp", "logistic-wide", "two-exp-3", "two-exp-0.5"])
@pytest.mark.parametrize("slope,ratio", [(0.633, 1.5), (0.9, 1.2)])
def test_every_mixing_function_s_velocity_is_the_quadrature_of_its_rate(kw, slope, ratio):
    """The flux, surface velocity, a partial velocity and the static layer of a steady
    flow with each mixing family against adaptive quadrature of Eqs. (27), (28) over the
    same order-parameter profile (which q does not enter), q written out here."""
    m = Material(**kw)
    h = ratio * h_stop(slope, m)
    p = steady_profile(h, slope, m, n_elements=400)
    p0 = steady_profile(h, slope, M, n_elements=400)
    assert np.allclose(p.rho_at(np.linspace(0, h, 9)), p0.rho_at(np.linspace(0, h, 9)))
    if m.mixing == "logistic":
        w, c = m.mixing_width, m.mixing_center
        g = lambda r: 1.0 / (1.0 + np.exp((r - c) / w))  # noqa: E731
        q = lambda zz: (g(p.rho_at(np.atleast_1d(zz))[0]) - g(1.0)) / (g(0.0) - g(1.0))  # noqa: E731
    else:
        q = lambda zz: (1.0 - max(p.rho_at(np.atleast_1d(zz))[0], 0.0) ** m.mixing_a) ** m.u  # noqa: E731
    C = math.sin(math.atan(slope)) / (m.mu0 * math.sqrt(math.cos(math.atan(slope))))
    J = C * quad(lambda zz: q(zz) * (h - zz) ** 1.5, 0, h, limit=400, epsabs=1e-13)[0]
    Vs = C * quad(lambda zz: q(zz) * math.sqrt(h - zz), 0, h, limit=400, epsabs=1e-13)[0]
    assert p.flux == pytest.approx(J, rel=1e-7)
    assert p.surface_velocity == pytest.approx(Vs, rel=1e-7)
    zm = 0.37 * h
    vm = C * quad(lambda zz: q(zz) * math.sqrt(h - zz), 0, zm, limit=400, epsabs=1e-13)[0]
    assert p.velocity_at(zm)[0] == pytest.approx(vm, rel=1e-7)
    assert p.velocity_at(p.static_layer)[0] == pytest.approx(0.1 * p.surface_velocity, rel=1e-9)
    assert p.flux != pytest.approx(p0.flux, rel=1e-3)  # the mixing does change the flow


def test_fluidized_branch_is_stable_weak_branch_is_not():
    for slope in (0.62, 0.633, 0.7, 0.8):
        hs = h_stop(slope, M)
        for r in (1.05, 1.5):
            f = steady_profile(r * hs, slope, M, n_elements=120)
            assert f.branch == "fluidized" and f.stable and f.eigenvalue < 0
            try:
                w = steady_profile(r * hs, slope, M, n_elements=120, branch="weak")
            except NoFlowError:  # above delta_start the weak branch ends at h_start
                assert r * hs >= FirstIntegral(slope, M).height(1 - 1e-12)
                continue
            assert not w.stable and w.eigenvalue > 0
            assert w.surface_value > f.surface_value


def test_errors_below_h_stop_and_below_delta_stop():
    hs = h_stop(0.633, M)
    with pytest.raises(NoFlowError, match=r"h = 5 is below h_stop = 5\.78171") as e:
        steady_profile(5.0, 0.633, M)
    assert e.value.h_stop == pytest.approx(hs)
    with pytest.raises(NoFlowError, match="delta_stop"):
        steady_profile(10.0, 0.6, M)
    with pytest.raises(ValueError, match="branch"):
        steady_profile(10.0, 0.633, M, branch="stable")
    with pytest.raises(ValueError, match="h = -1"):
        steady_profile(-1.0, 0.633, M)


def test_newton_failure_reports_history():
    prob = ChuteProblem(0.7, M, n_elements=30)
    with pytest.raises(ConvergenceError, match="residual history") as e:
        prob.solve(5.0, np.full(prob.N, 50.0), maxiter=2, line_search=False)
    assert len(e.value.residuals) >= 2


def test_trivial_state_never_returned():
    prob = ChuteProblem(0.7, M, n_elements=30)
    # Newton from rho = 1 stays there; steady_profile refuses it
    res = prob.solve(5.0, np.ones(prob.N))
    assert np.max(np.abs(res.x - 1)) < 1e-12
    from pft_fem.steady import solve_on_branch

    with pytest.raises(ConvergenceError, match="jammed state"):
        solve_on_branch(prob, 5.0, np.ones(prob.N), "fluidized", None, FirstIntegral(0.7, M))


def test_velocity_ratio_statements_of_the_paper():
    """r ~ 0.3 near h_stop rising towards 0.45 (u = 2.7), higher for u = 0.1."""
    depths = [1.02, 1.5, 2.0, 3.0]
    for slope in (0.63, 0.7):
        a = flow_rule([slope], depths, M)
        r = a["velocity_ratio"]
        assert 0.28 <= r[0] <= 0.36
        assert 0.42 <= r[-1] <= 0.5
        assert np.all(np.diff(r) > 0)
        b = flow_rule([slope], depths, M.replace(u=0.1))
        assert np.all(b["velocity_ratio"] > r + 0.1)


def test_flow_rule_path_equals_independent_solves():
    fr = flow_rule([0.65], [1.05, 1.6, 2.4], M, n_elements=150)
    hs = h_stop(0.65, M)
    for i, ratio in enumerate([1.05, 1.6, 2.4]):
        p = steady_profile(ratio * hs, 0.65, M, n_elements=150)
        assert fr["mean_velocity"][i] == pytest.approx(p.mean_velocity, rel=1e-10)
        assert fr["static_layer"][i] == pytest.approx(p.static_layer, rel=1e-8)
    assert fr["froude"][0] < fr["froude"][1] < fr["froude"][2]
    # Fr scales as 1/mu0 (Eq. 27)
    fr2 = flow_rule([0.65], [1.05, 1.6, 2.4], M.replace(mu0=0.5), n_elements=150)
    assert np.allclose(fr2["froude"], 4 * fr["froude"], rtol=1e-12)


def test_l_over_d_scales_lengths():
    s = 0.7
    lam = 1.7
    p1 = steady_profile(2 * h_stop(s, M), s, M)
    p2 = steady_profile(2 * h_stop(s, M, Scales(lam)), s, M, scales=Scales(lam))
    assert p2.h == pytest.approx(lam * p1.h, rel=1e-12)
    assert p2.static_layer == pytest.approx(lam * p1.static_layer, rel=1e-7)
    assert p2.velocity_ratio == pytest.approx(p1.velocity_ratio, rel=1e-7)
    assert p2.froude == pytest.approx(lam * p1.froude, rel=1e-7)


def test_soft_grain_law_velocity():
    """Eq. (19): stiff grains recover Eq. (26); soft grains flow slower; and the
    soft-law velocity matches a direct quadrature of the shear rate."""
    s, h = 0.7, 8.0
    rigid = steady_profile(h, s, M)
    stiff = steady_profile(h, s, M, fluid_law=SoftGrainLaw(xi=1e-12))
    assert stiff.mean_velocity == pytest.approx(rigid.mean_velocity, rel=1e-4)
    law = SoftGrainLaw(xi=0.05)
    soft = steady_profile(h, s, M, fluid_law=law)
    assert soft.mean_velocity < rigid.mean_velocity
    cphi = math.cos(math.atan(s))

    def rate(z):
        mu_f = laws.stress_partition(rigid.rho_at(np.atleast_1d(z)), M.u) * s
        inertial = laws.soft_grain_inertial_number(mu_f, cphi * (h - z), M.mu0, law)
        return float(inertial[0] * math.sqrt(cphi * (h - z)))

    Vs = quad(rate, 0, h, limit=400, epsabs=1e-12)[0]
    assert soft.surface_velocity == pytest.approx(Vs, rel=1e-5)


def _adaptive_gauss(f, a, b, tol, start=97):
    """Integral of a vectorised ``f`` over [a, b]: ``start`` equal intervals, each
    bisected until its 10-point Gauss-Legendre value agrees with the sum of those of
    its halves to ``tol`` times its share of [a, b] (or is 1e-12 of [a, b] wide: an
    integrable singularity that close costs less than ``tol``).  It knows nothing of where ``f``
    jumps or has a root singularity (comparing a rule with its halves, not two rules on
    the same interval, so that a jump close to an end is not missed by both)."""
    x, w = np.polynomial.legendre.leggauss(10)

    def gauss(lo, hi):
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        return np.sum(f(mid[:, None] + half[:, None] * x) * w, axis=1) * half

    edges = np.linspace(a, b, start + 1)
    lo, hi, total = edges[:-1], edges[1:], 0.0
    whole = gauss(lo, hi)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        left, right = gauss(lo, mid), gauss(mid, hi)
        done = ((np.abs(left + right - whole) <= tol * (hi - lo) / (b - a))
                | (hi - lo <= 1e-12 * (b - a)))  # a jump or root that narrow: below tol
        total += np.sum((left + right)[done])
        lo, hi = np.concatenate([lo[~done], mid[~done]]), np.concatenate([mid[~done], hi[~done]])
        whole = np.concatenate([left[~done], right[~done]])
        if lo.size == 0:
            return total
    raise RuntimeError("adaptive quadrature did not converge")


def test_soft_grain_law_branch_switch_is_integrated_exactly():
    """Where Eq. (19) is not monotone in I the shear rate jumps between its branches at
    one depth of the column; the column integrals split there, so the velocities match
    an adaptive quadrature of the jumping rate and move smoothly with the parameters
    (a fixed Gauss rule across the jump made Fr jump by 9e-4 under A x (1 + 1e-6); on
    the upper side of the jump the rate has the square root of a fold, I - I_b ~
    sqrt(mu_f - mu_min), and at the surface that of the pressure).
    The material is the first soft-law steady fit (docs/research_log.md, 2026-12-17)."""
    m = Material(A=5.473435322378423, delta0=0.5996203401445405, u=0.587737952249466,
                 mu0=1.1633609622768086)
    law = SoftGrainLaw(beta=0.5641209532872589)
    s = 0.63217376
    h = 1.5 * h_stop(s, m)
    prof = steady_profile(h, s, m, fluid_law=law)
    cphi = math.cos(math.atan(s))
    z = np.linspace(0.0, h, 2001)[:-1]
    margin = laws.soft_grain_branch_margin(
        laws.stress_partition(prof.rho_at(z), m.u) * s, cphi * (h - z), m.mu0, law)
    sign = np.sign(margin[np.isfinite(margin)])
    assert np.any(sign > 0) and np.any(sign < 0)  # the column does cross the switch

    def rate(zz):
        mu_f = laws.stress_partition(prof.rho_at(zz.ravel()), m.u) * s
        p = cphi * (h - zz.ravel())
        return (laws.soft_grain_inertial_number(mu_f, p, m.mu0, law)
                * np.sqrt(p)).reshape(zz.shape)

    Vs = _adaptive_gauss(rate, 0.0, h, 1e-11)
    J = _adaptive_gauss(lambda zz: rate(zz) * (h - zz), 0.0, h, 1e-11)
    assert prof.surface_velocity == pytest.approx(Vs, rel=1e-9)
    assert prof.mean_velocity == pytest.approx(J / h, rel=1e-9)
    fr = [steady_profile(h, s, m.replace(A=m.A * (1 + e)), fluid_law=law).froude
          for e in (-1e-6, 0.0, 1e-6)]
    assert abs(fr[2] - fr[0]) <= 1e-5 * fr[1]  # was a jump of 9e-4 where A crossed it
    assert fr[2] - fr[1] == pytest.approx(fr[1] - fr[0], rel=1e-2)  # smooth: linear


def test_soft_grain_law_two_branch_switches_in_the_top_element():
    """Two jumps of the shear rate inside the top element (whose Gauss points run from
    the surface down): its velocity and flux integrals against an adaptive quadrature
    that does not know where the jumps are (unsorted cuts gave 7 % here)."""
    from pft_fem.steady import ChuteProblem

    m = Material(A=5.473435322378423, delta0=0.5996203401445405, u=0.587737952249466,
                 mu0=1.1633609622768086)
    law = SoftGrainLaw(beta=0.5641209532872589)
    s, h, ne = 0.63217376, 13.0, 4
    P = ChuteProblem(s, m, 2, ne, fluid_law=law)
    top = {0.75: 0.7, 0.875: 0.9, 1.0: 0.5}  # rho: linear below, this quadratic on top

    def rho(q):
        q = np.asarray(q, float)
        lag = sum(y * np.prod([(q - xj) / (xi - xj) for xj in top if xj != xi], axis=0)
                  for xi, y in top.items())
        return np.where(q > 0.75, lag, 1 - 0.3 * q / 0.75)

    x = P.dof_values_from(rho)
    cphi = 1 / math.sqrt(1 + s * s)
    ss = np.linspace(0.75, 1.0, 20001)[:-1]
    margin = laws.soft_grain_branch_margin(laws.stress_partition(P.line(x, ss), m.u) * s,
                                           cphi * h * (1 - ss), m.mu0, law)
    sign = np.sign(margin)
    assert np.count_nonzero(sign[1:] * sign[:-1] < 0) == 2  # two jumps on top

    def rate(q):
        r = P.line(x, q.ravel())
        p = cphi * h * (1 - q.ravel())
        mu_f = laws.stress_partition(r, m.u) * s
        return (laws.soft_grain_inertial_number(mu_f, p, m.mu0, law)
                * np.sqrt(p)).reshape(q.shape)

    for kind, k in (("velocity", 0), ("flux", 1)):
        got = P.columns._element_integrals(x, kind, h, cphi, s)[-1]
        ref = _adaptive_gauss(lambda q, k=k: rate(q) * (1 - q) ** k, 0.75, 1.0, 1e-13)
        assert got == pytest.approx(ref, rel=1e-7), kind


def _read_table(path):
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for k in rows[0]:
        try:
            out[k] = np.array([float(r[k]) for r in rows])
        except ValueError:
            out[k] = np.array([r[k] for r in rows])
    return out


def test_flow_rule_kind_writes_the_fits_and_the_profile_shapes(tmp_path):
    """flow_rule_summary.csv / flow_rule_fit.csv: the slope of Fr = a (h/h_stop - 1)
    (least squares through (1, 0), here by numpy's lstsq), per slope and over all, the
    ranges of r and z_stat, the line z_stat = a + b h_stop through the per-slope medians
    (here by scipy's linregress); velocity_profiles_summary.csv: the distance of each
    profile from a straight line above z_stat, and that of Bagnold's profile (here on a
    fine grid)."""
    from scipy.stats import linregress

    from pft_fem.app.kinds.flow_rule import linear_deviation
    from pft_fem.cli import main

    case = tmp_path / "case.toml"
    case.write_text('kind = "flow_rule"\n[flow_rule]\nslopes = [0.633, 0.8]\n'
                    "h_over_h_stop = [1.05, 1.5, 2.0, 3.0]\nprofiles_slope = 0.7\n"
                    "profiles_h_over_h_stop = [1.05, 2.0]\n"
                    'variants = [{label = "a"}, {label = "b", mu0 = 0.5}]\n')
    out = tmp_path / "out"
    assert main(["run", str(case), "--out", str(out), "-q"]) == 0
    t = _read_table(out / "flow_rule.csv")
    fit = _read_table(out / "flow_rule_fit.csv")
    summ = _read_table(out / "flow_rule_summary.csv")
    for j, label in enumerate(("a", "b")):
        v = t["variant"] == label
        x = t["h_over_h_stop"][v] - 1.0
        a = np.linalg.lstsq(x[:, None], t["froude"][v], rcond=None)[0][0]
        assert summ["froude_slope"][j] == pytest.approx(a, rel=1e-9)
        assert summ["reference_over_fit"][j] == pytest.approx(0.8 / a, rel=1e-9)
        assert summ["slopes"][j] == 2 and summ["depths"][j] == 4
        per = []
        for s in (0.633, 0.8):
            m = v & np.isclose(t["slope"], s)
            f = (fit["variant"] == label) & np.isclose(fit["slope"], s)
            xs = t["h_over_h_stop"][m] - 1.0
            per.append(np.linalg.lstsq(xs[:, None], t["froude"][m], rcond=None)[0][0])
            assert fit["froude_slope"][f][0] == pytest.approx(per[-1], rel=1e-9)
            zs = t["static_layer"][m]
            assert fit["static_layer_median"][f][0] == pytest.approx(np.median(zs), rel=1e-9)
            assert fit["static_layer_spread"][f][0] == pytest.approx(zs.max() / zs.min(),
                                                                     rel=1e-9)
        assert summ["froude_slope_min"][j] == pytest.approx(min(per), rel=1e-9)
        assert summ["froude_slope_max"][j] == pytest.approx(max(per), rel=1e-9)
        assert summ["velocity_ratio_max"][j] == pytest.approx(t["velocity_ratio"][v].max())
        f = fit["variant"] == label
        lr = linregress(fit["h_stop"][f], fit["static_layer_median"][f])
        assert summ["static_layer_intercept"][j] == pytest.approx(lr.intercept, rel=1e-8)
        assert summ["static_layer_slope"][j] == pytest.approx(lr.slope, rel=1e-8)
    assert summ["froude_slope"][1] == pytest.approx(4 * summ["froude_slope"][0], rel=1e-9)
    # the profiles' distance from a straight line above z_stat, from the written profiles
    ps = _read_table(out / "velocity_profiles_summary.csv")
    prof = _read_table(out / "velocity_profiles.csv")
    for i in range(len(ps["h"])):
        sel = (prof["variant"] == ps["variant"][i]) & np.isclose(prof["h"], ps["h"][i])
        z, vel = prof["z"][sel], prof["velocity"][sel]
        above = z >= ps["static_layer"][i]
        A = np.column_stack([z[above], np.ones(above.sum())])
        c = np.linalg.lstsq(A, vel[above], rcond=None)[0]
        dev = np.max(np.abs(A @ c - vel[above])) / vel[np.argmax(z)]
        assert ps["linear_deviation"][i] == pytest.approx(dev, rel=1e-6)
        assert 0.0 < ps["linear_deviation"][i] < ps["bagnold_linear_deviation"][i]
    # Bagnold's profile 1 - (1 - s)^1.5 above s0, where it is 0.1: on a fine grid
    s0 = 1.0 - 0.9 ** (2.0 / 3.0)
    s = np.linspace(s0, 1.0, 200_001)
    vb = 1.0 - (1.0 - s) ** 1.5
    c = np.polyfit(s, vb, 1)
    assert ps["bagnold_linear_deviation"][0] == pytest.approx(
        np.max(np.abs(np.polyval(c, s) - vb)), rel=2e-2)
    zz = np.linspace(0.0, 5.0, 101)
    assert linear_deviation(zz, 0.3 * zz, 1.0) == pytest.approx(0.0, abs=1e-12)
