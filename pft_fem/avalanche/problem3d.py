r"""The coupled (rho, h) avalanche problem in three dimensions: a layer on an inclined
plane, ``x`` down the slope, ``y`` across it (``model.md``, "Three dimensions").

Unknowns :math:`\rho(x, y, z, t)` on :math:`0 < z < h(x, y, t)` and :math:`h(x, y, t)`, on
the reference domain :math:`(x, y, s)`, :math:`z = s\,h`, of a
:class:`~pft_fem.avalanche.mesh3d.ReferenceMesh3D` (hexahedra, Q1/Q2).  The equations are
the 2-D solver's (:mod:`pft_fem.avalanche.problem`) with the local slope vector
:math:`\mathbf s = (\delta_0 - \partial_x h, -\partial_y h)`, :math:`\delta = |\mathbf s|`
(of the slope vector interpolated to the quadrature points: ``f`` depends on
:math:`\delta^2`, which is then the 2-D :math:`(\delta_0 - h_x)^2` where nothing varies
in ``y``, and smooth where :math:`s_x` changes sign),
the horizontal velocity and the flux parallel to it, the full Laplacian and the
transverse flux in the thickness equation; their pointwise terms and Jacobian terms are
the pure functions of :mod:`pft_fem.fem.forms.avalanche3d`, which reduce to the 2-D ones
of :mod:`pft_fem.fem.forms.avalanche` term by term where nothing varies in ``y``.  This
module supplies the geometry, the column velocity and the assembly, as the 2-D problem
does:

* the velocity at the dof grid from the exact column integrals
  (:class:`~pft_fem.avalanche.columns.ColumnWeights`) with the local slope vector at the
  columns from the 2-D problem's lumped :math:`L^2` projection of :math:`\partial_x h`
  along each row of columns and its like across the slope
  (:meth:`ReferenceMesh3D.slope_operators`; the same smooth slope enters ``f``;
  :math:`\partial_y h = 0` on the columns of a symmetry plane or a wall);
* the flux with the exact slopes of the finite-element ``h`` at the bed's quadrature
  points;
* the coupled Jacobian exact except for the velocity's dependence on rho (lagged, as in
  2-D), so Newton converges linearly but fast.

So a state uniform in ``y`` evolves as the 2-D solver's state of the same columns and
levels on quadrilaterals (``tests/test_problem3d.py`` checks residual, Jacobian and 50
time steps).

Across the slope (``ReferenceMesh3D.y_boundary``): periodic, or sides with the natural
conditions of both weak forms, :math:`\partial_n\rho = 0` and :math:`J_y = 0` (a symmetry
plane; a wall without friction, which the model does not have, is the same condition).
Along the slope the domain is periodic, or open in a frame moving down the slope as in
2-D: the jammed bed of ``inflow_thickness`` enters through the plane ``x = L_x``
(:math:`\rho = 1` and :math:`h = h_{in}` there), the deposit leaves through the line
``x = 0`` with the flux of the interior, and the thickness equation has the 2-D
streamline-upwind term along the frame's motion, its residual with the transverse
divergence (:func:`~pft_fem.fem.forms.avalanche.h_supg`).  A frame that follows the
front follows the centreline's (:meth:`ReferenceMesh3D.centreline`).

The linear solves of the Newton iterations are GMRES preconditioned by an exact solve of
each row of columns along the slope (:func:`~pft_fem.nonlinear.krylov.krylov`,
:meth:`AvalancheProblem3D.factorizer`): a sparse LU of the whole does not fit in 3-D at
useful sizes, and the slabs hold everything that runs along the slope.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..fem import GroupedTrial, set_dirichlet_rows
from ..fem.forms import avalanche as forms2d
from ..fem.forms import avalanche3d as forms
from ..fem.forms.avalanche3d import Fields3D
from ..laws import stress_partition, stress_partition_derivative
from ..nonlinear.krylov import krylov
from ..params import Material, ParameterError, Scales
from .columns import ColumnWeights
from .mesh3d import ReferenceMesh3D
from .problem import (
    SURFACE_CONDITION,
    AvalancheBase,
    Prescribed,
    StepContext,
    conservation_shift,
)

__all__ = ["AvalancheProblem3D", "KRYLOV_RTOL", "PRECONDITIONERS"]

#: the relative residual of the Newton iterations' GMRES solves
KRYLOV_RTOL = 1e-8
#: the blocks the GMRES preconditioner solves exactly, one after the other
#: (multiplicative), each followed by the exact solve of the thickness plane (every
#: column's h: the coupling of h across the slope): each row of columns along the slope
#: (a 2-D slab at one y, exact along the flow's advection and the front; the default,
#: the fastest on cases/solitary_3d_32deg.toml), each column alone (its levels and its h:
#: the cheapest set-up and solve, more iterations as the time step grows), or the rows
#: and then the lines of columns across the slope (the fewest iterations as the columns
#: close up, the dearest set-up)
PRECONDITIONERS = ("rows", "columns", "lines")


class AvalancheProblem3D(AvalancheBase):
    """Spatial discretization of the 3-D equations on a :class:`ReferenceMesh3D`.

    The interface of :class:`~pft_fem.avalanche.problem.AvalancheProblem` (what the time
    stepper :class:`~pft_fem.avalanche.stepper.TimeStepper` calls): ``fields``,
    ``rho_residual``, ``h_residual``, ``coupled_jacobian``, ``mass``, ...  ``prescribed``
    (:class:`~pft_fem.avalanche.problem.Prescribed`) takes ``thickness(x, y, t) -> (h,
    h_x, h_y, h_t)``, ``velocity(x, y, z, t) -> (v_x, v_y, v_z)`` and ``source(x, y, z,
    t)`` (manufactured solutions)."""

    velocity_jacobian = False  # the velocity's rho-dependence is lagged (module docstring)

    def __init__(self, ref: ReferenceMesh3D, slope: float, material: Material | None = None,
                 scales: Scales | None = None, prescribed: Prescribed | None = None,
                 surface_condition: str = SURFACE_CONDITION, krylov_rtol: float = KRYLOV_RTOL,
                 preconditioner: str = "rows", inflow_thickness: float | None = None):
        if preconditioner not in PRECONDITIONERS:
            raise ParameterError(f"preconditioner = {preconditioner!r} is not valid; valid "
                                 f"values: {', '.join(map(repr, PRECONDITIONERS))}")
        self.preconditioner = preconditioner
        self._set_boundaries(surface_condition, ref.periodic_x, inflow_thickness)
        self.ref = ref
        self.krylov_rtol = float(krylov_rtol)
        self._set_parameters(slope, material or Material(), scales or Scales())
        self.k = self.C / self.slope  # the factor of the velocity per unit slope
        self._set_prescribed(prescribed)
        self.weights = ColumnWeights(ref.s_lev, ref.degree)
        self.asm = ref.asm
        self.hasm = ref.bed_asm
        self.rho_dirichlet = (ref.bed if ref.periodic_x
                              else np.union1d(ref.bed, ref.inflow))  # rows set to rho = 1
        # the inflow plane's columns (x = L_x), where h is the bed's
        self.h_in = None if ref.periodic_x else np.nonzero(ref.ix == ref.ncx - 1)[0]
        self._bed_rows = self.asm.row_positions(self.rho_dirichlet)
        N, nc = ref.N, ref.ncol
        self._column_trial = GroupedTrial(self.asm, ref.col, nc)
        mask = np.ones(N)
        mask[self.rho_dirichlet] = 0.0
        self._interior_rows = sp.diags(mask)
        self.col_of_dof = ref.col
        self.s_q = ref.s_q
        hq = self.hasm
        self.slope_ops = ref.slope_operators()  # h -> nodal dh/dx, dh/dy
        if not ref.periodic_y:  # on a symmetry plane or a wall dh/dy = 0 (the mirror's
            # value; a one-sided projection there would give the flow a v_y through it)
            side = (ref.iy == 0) | (ref.iy == ref.ncy - 1)
            self.slope_ops = (self.slope_ops[0],
                              (sp.diags((~side).astype(float)) @ self.slope_ops[1]).tocsr())
        self.P_top = sp.csr_matrix((np.ones(nc), (ref.surface, np.arange(nc))), shape=(N, nc))
        self.x_hq, self.y_hq = np.asarray(hq.basis.global_coordinates())
        bm = ref.bed_mesh  # the bed cells' lengths along the slope (the upwind term's)
        xs = bm.p[0, bm.t]
        self._element_size = np.broadcast_to((xs.max(axis=0) - xs.min(axis=0))[:, None],
                                             hq.dx.shape).copy()
        self._outflow_operators()

    def _outflow_operators(self):
        r"""On an open domain, the outflow line ``x = 0`` of the bed: value and slope
        operators from the columns to its quadrature points (``V, Gx``) and the test
        operator ``W`` (:math:`\int_{x=0}\phi_i\,\cdot\,dy`)."""
        self.outflow = None
        ref = self.ref
        if ref.periodic_x:
            return
        import skfem as fem

        bm, bb = ref.bed_mesh, ref.bed_basis
        facets = bm.facets_satisfying(lambda x: x[0] < 1e-9 * max(ref.Lx, 1.0))
        fb = fem.FacetBasis(bm, bb.elem, facets=facets, intorder=2 * ref.degree + 2)
        dofs = ref.bed_map[np.asarray(fb.element_dofs)]  # (nloc, nfacets) -> columns
        nf, nq = np.asarray(fb.dx).shape
        rows = np.arange(nf * nq).reshape(nf, nq)

        def operator(table):
            r = np.broadcast_to(rows[None], (dofs.shape[0], nf, nq)).ravel()
            c = np.broadcast_to(dofs[:, :, None], (dofs.shape[0], nf, nq)).ravel()
            return sp.csr_matrix((table.ravel(), (r, c)), shape=(nf * nq, ref.ncol))

        V = operator(np.stack([np.asarray(b[0]) for b in fb.basis]))
        Gx = operator(np.stack([np.asarray(b[0].grad[0]) for b in fb.basis]))
        W = (sp.diags(np.asarray(fb.dx).ravel()) @ V).T.tocsr()
        self.outflow = (V, Gx, W)

    def factorizer(self):
        """The linear solver of the Newton iterations: GMRES to ``krylov_rtol``
        preconditioned by the exact solve of each block of :data:`PRECONDITIONERS`
        (``preconditioner``), its unknowns column by column."""
        th = self.prescribed.thickness is None
        ref, pc = self.ref, self.preconditioner
        blocks = ref.column_blocks(th) if pc == "columns" else ref.row_blocks(th)
        lines = ref.ix[ref.column_blocks(th)] if pc == "lines" else None
        plane = ref.N + np.arange(ref.ncol) if th else None
        # a block's couplings join columns at most four apart in its order (a Q2 cell's
        # two and the slope operators' two), except where a periodic row or line closes
        # into a ring: those the blocks drop (:class:`~pft_fem.nonlinear.krylov.ColumnBlocks`)
        band = 5 * (ref.nlev + th) - 1
        return krylov(blocks, rtol=self.krylov_rtol, order=ref.band_order(th), lines=lines,
                      subspace=plane, band=band)

    # -- thickness-related fields --------------------------------------------------
    def to_dofs(self, col_values):
        """Broadcast column values to every dof of the column."""
        return np.asarray(col_values)[self.col_of_dof]

    def recovered_slope(self, h):
        r"""The local slope vector at the columns, :math:`(\delta_0 - \Pi\partial_x h,
        -\Pi\partial_y h)`, and its length."""
        return forms.local_slope(self.slope_ops[0] @ h, self.slope_ops[1] @ h, self.slope)

    def column_integrals(self, rho):
        """``(Q, Psi, I)`` of every column: arrays ``(ncol, nlev)`` twice and ``(ncol,)``."""
        q = stress_partition(rho[self.ref.grid], self.material)
        return self.weights.apply(q)

    def velocity_dofs(self, Q, Psi, h, sx, sy):
        """Nodal ``(v_x, v_y, psi_x, psi_y)`` on the dof grid and the factors per unit
        slope ``(G, Phi)``: :math:`\\mathbf v = \\mathbf s\\,G`, :math:`\\boldsymbol\\psi =
        \\mathbf s\\,\\Phi`."""
        G = ((self.k * h**1.5)[:, None] * Q).ravel()
        Phi = ((self.k * h**2.5)[:, None] * Psi).ravel()
        sxd, syd = self.to_dofs(sx), self.to_dofs(sy)
        return sxd * G, syd * G, sxd * Phi, syd * Phi, G, Phi

    # -- fields at the quadrature points -----------------------------------------------
    def fields(self, rho_cols, h, ctx: StepContext, Q=None, Psi=None) -> Fields3D:
        """Coefficients of the rho equation for the current (rho, h) iterate (``Q``,
        ``Psi`` the column integrals of rho, ``h`` at the columns)."""
        asm, pre, sq, ref = self.asm, self.prescribed, self.s_q, self.ref
        extra = {}
        if pre.thickness is not None:
            hq, hxq, hyq, htq = (np.broadcast_to(a, sq.shape)
                                 for a in pre.thickness(ref.x_q, ref.y_q, ctx.t))
            delta_q = forms.local_slope(hxq, hyq, self.slope)[2]
        else:
            h_dof = self.to_dofs(h)
            hq = asm.values(h_dof)
            hxq, hyq = asm.gradient(h_dof, 0), asm.gradient(h_dof, 1)
            hbq = ctx.at_quadrature("b_h", asm, self.to_dofs(ctx.b_h))
            htq = (ctx.a0 * hq + hbq) / ctx.dt
            sx, sy, _ = self.recovered_slope(h)
            sxq, syq = asm.values(self.to_dofs(sx)), asm.values(self.to_dofs(sy))
            delta_q = np.hypot(sxq, syq)
            extra.update(sx=sx, sy=sy, sxq=sxq, syq=syq, h_col=h)
        if pre.velocity is not None:
            vxq, vyq, vzq = pre.velocity(ref.x_q, ref.y_q, sq * hq, ctx.t)
            W = (vzq - sq * hxq * (vxq - ctx.frame) - sq * hyq * vyq - sq * htq) / hq
        else:
            vx, vy, px, py, G, Phi = self.velocity_dofs(Q, Psi, h, extra["sx"], extra["sy"])
            vxq, vyq = asm.values(vx), asm.values(vy)
            W = forms.contravariant_velocity3d(asm.gradient(px, 0), asm.gradient(py, 1), sq,
                                               htq, hxq, hq, ctx.frame)
            extra.update(vx_dofs=vx, vy_dofs=vy, psix_dofs=px, psiy_dofs=py, G=G, Phi=Phi)
        rest = ctx.at_quadrature("b_rho", asm, ctx.b_rho) / ctx.dt
        F = Fields3D(hq, hxq, hyq, htq, delta_q, vxq, vyq, W, sq, ctx.rate, rest, ctx.frame)
        F.extra = extra
        F.source = (None if pre.source is None
                    else pre.source(ref.x_q, ref.y_q, sq * hq, ctx.t))
        return F

    def _surface_slopes(self, F: Fields3D, ctx: StepContext):
        """``(h_x, h_y)`` at the bed's quadrature points (the surface term's)."""
        hcol = F.extra.get("h_col")
        if hcol is not None:
            return self.hasm.gradient(hcol, 0), self.hasm.gradient(hcol, 1)
        _, hx, hy, _ = self.prescribed.thickness(self.x_hq, self.y_hq, ctx.t)
        shape = self.hasm.dx.shape
        return np.broadcast_to(hx, shape), np.broadcast_to(hy, shape)

    # -- the rho equation ----------------------------------------------------------------
    def rho_residual(self, rho, F: Fields3D, ctx: StepContext):
        asm = self.asm
        r = asm.values(rho)
        rx, ry, rs = asm.gradients(rho)
        val, grd = forms.rho_residual3d(r, rx, ry, rs, F, self.material, self.T, self.lam2)
        if F.source is not None:
            val = val - F.h * F.source
        R = asm.vector(value=val, grad=np.stack(grd))
        if self.surface_condition == "dz":
            top = rho[self.ref.surface]
            hx, hy = self._surface_slopes(F, ctx)
            R[self.ref.surface] += self.hasm.vector(value=forms.surface_residual3d(
                hx, hy, self.hasm.gradient(top, 0), self.hasm.gradient(top, 1), self.lam2))
        d = self.rho_dirichlet
        R[d] = rho[d] - 1.0
        return R

    def _surface_blocks(self, rho, F: Fields3D, ctx: StepContext):
        """``(d/d rho, d/d h)`` of the surface term of the ``dz`` condition (the second
        None with a prescribed thickness)."""
        top = rho[self.ref.surface]
        hasm = self.hasm
        hx, hy = self._surface_slopes(F, ctx)
        a_rho, a_h = forms.surface_jacobian3d(hx, hy, hasm.gradient(top, 0),
                                              hasm.gradient(top, 1), self.lam2)
        P, rows = self.P_top, self._interior_rows
        A = rows @ (P @ hasm.matrix(advection=a_rho) @ P.T)
        B = None if F.extra.get("h_col") is None else rows @ (P @ hasm.matrix(advection=a_h))
        return A, B

    def rho_jacobian(self, rho, F: Fields3D, ctx: StepContext) -> sp.csr_matrix:
        terms = forms.rho_jacobian_rho3d(self.asm.values(rho), F, self.material, self.T,
                                         self.lam2)
        J = set_dirichlet_rows(self.asm.matrix(**terms), self._bed_rows)
        if self.surface_condition == "dz":
            J = J + self._surface_blocks(rho, F, ctx)[0]
        return J.tocsr()

    def _rho_h_block(self, rho, h, F: Fields3D):
        r"""``dR_rho/dh``: through the geometry, the local slope in ``f`` and the
        velocity's ``h``-factors and slopes.  Assembled from the element matrices into
        three matrices of the trial ``h`` at the columns (:class:`~pft_fem.fem.assembly.
        GroupedTrial`: a nodal factor of the velocity scales the trial functions, the sum
        over each column's dofs happens in the scatter), of ``h``, :math:`\Pi\partial_x h`
        and :math:`\Pi\partial_y h`, before the products with the slope operators."""
        asm, m, T = self.asm, self.material, self.T
        g = self._column_trial
        r = asm.values(rho)
        rx, ry, rs = asm.gradients(rho)
        e = F.extra
        K_h = g.locals(**forms.rho_jacobian_h3d(r, rx, ry, rs, F, m, T, self.lam2))
        f_delta = forms2d.rho_jacobian_delta(r, F, m)  # h (rho - 1) df/d(delta)
        sxq, syq, dq = e["sxq"], e["syq"], F.delta
        # d(sx)/dh = -Px, d(sy)/dh = -Py at the columns, interpolated; at the quadrature
        # points d(delta) = (sx d(sx) + sy d(sy)) / delta;
        # v = s G, psi = s Phi with G ~ h^1.5, Phi ~ h^2.5 at fixed slope
        safe = np.where(dq != 0.0, dq, 1.0)  # (at delta = 0: d(delta) = d(sx))
        B = [K_h, -g.locals(mass=f_delta * np.where(dq != 0.0, sxq / safe, 1.0)),
             -g.locals(mass=f_delta * np.where(dq != 0.0, syq / safe, 0.0))]
        if "vx_dofs" in e:  # a prescribed velocity does not depend on h
            kvx, kvy, kpx, kpy = forms.rho_jacobian_velocity3d(rx, ry, rs, F, T)
            inv_h = 1.0 / self.to_dofs(h)
            G, Phi = g.weights(e["G"]), g.weights(e["Phi"])
            work = np.empty_like(K_h)  # (the products in place: 9 million entries each)
            for d, (v, p, kv, kp) in enumerate(((e["vx_dofs"], e["psix_dofs"], kvx, kpx),
                                               (e["vy_dofs"], e["psiy_dofs"], kvy, kpy))):
                for loc, w0, w1 in ((g.locals(mass=kv), g.weights(1.5 * v * inv_h), G),
                                    (g.locals(advection=kp), g.weights(2.5 * p * inv_h), Phi)):
                    B[0] += np.multiply(loc, w0, out=work)
                    B[1 + d] -= np.multiply(loc, w1, out=work)
        mats = [self._interior_rows @ g.matrix(b) for b in B]
        Px, Py = self.slope_ops
        return mats[0] + mats[1] @ Px + mats[2] @ Py

    # -- the thickness equation ----------------------------------------------------------
    def flux_at_quadrature(self, h, Ihat_col):
        """``(J_x, J_y, K, s_x, s_y)`` at the bed's quadrature points: :math:`\\mathbf J =
        K\\mathbf s` with the exact slopes of ``h``."""
        hasm = self.hasm
        hx, hy = hasm.gradient(h, 0), hasm.gradient(h, 1)
        Jx, Jy, K = forms.flux3d(hasm.values(h), hx, hy, hasm.values(Ihat_col), self.C,
                                 self.slope)
        sx, sy, _ = forms.local_slope(hx, hy, self.slope)
        return Jx, Jy, K, sx, sy

    def outflow_flux(self, h, Ihat_col, frame):
        r"""The flux :math:`J_x - c\,h` through the outflow line at its quadrature points
        and its derivatives ``(F, dF/dh, dF/dh_x, dF/dI)`` (open domain)."""
        V, Gx, _ = self.outflow
        hq, hx, Iq = V @ h, Gx @ h, V @ Ihat_col
        K = self.k * Iq * np.maximum(hq, 0.0) ** 2.5
        sx = self.slope - hx
        K_h = 2.5 * self.k * Iq * np.maximum(hq, 0.0) ** 1.5
        return K * sx - frame * hq, K_h * sx - frame, -K, self.k * np.maximum(hq, 0.0) ** 2.5 * sx

    def _supg(self, h, hdot, ctx: StepContext, Ihat_col):
        """The streamline-upwind term of the thickness equation in a moving frame
        (:func:`~pft_fem.fem.forms.avalanche.h_supg` with the transverse divergence)."""
        hasm = self.hasm
        return forms2d.h_supg(hasm.values(h), hdot, hasm.gradient(h, 0), hasm.values(Ihat_col),
                              hasm.gradient(Ihat_col, 0), self.C, self.slope, ctx.frame,
                              self._element_size, ctx.rate, hy=hasm.gradient(h, 1),
                              Iy=hasm.gradient(Ihat_col, 1))

    def _hdot(self, h, ctx: StepContext):
        hb = ctx.at_quadrature("b_h_bed", self.hasm, ctx.b_h)
        return (ctx.a0 * self.hasm.values(h) + hb) / ctx.dt

    def h_residual(self, h, ctx: StepContext, Ihat_col, raw=False):
        """Residual of the thickness equation; ``raw``: without the inflow rows'
        replacement (their values are then the inflow rates)."""
        hasm = self.hasm
        Jx, Jy, _, _, _ = self.flux_at_quadrature(h, Ihat_col)
        hdot = self._hdot(h, ctx)
        val, grd = forms.h_residual3d(hdot, Jx, Jy, hasm.values(h), ctx.frame)
        grd = np.stack(grd)
        if ctx.frame:
            grd[0] += self._supg(h, hdot, ctx, Ihat_col)[0]
        R = hasm.vector(value=val, grad=grd)
        if self.outflow is not None:
            R -= self.outflow[2] @ self.outflow_flux(h, Ihat_col, ctx.frame)[0]
            if not raw:
                R[self.h_in] = h[self.h_in] - self.inflow_thickness
        return R

    def _supg_jacobian(self, h, ctx: StepContext, Ihat_col):
        return self._supg(h, self._hdot(h, ctx), ctx, Ihat_col)[1]

    @staticmethod
    def _x_test(a, b=None):
        """Coefficients of a term tested with the x-slope only: ``(test_gradient,
        diffusion)`` from the value coefficient ``a`` and the trial-slope coefficients
        ``b = (b_x, b_y)``."""
        zero = np.zeros_like(a)
        tg = np.stack([a, zero])
        if b is None:
            return tg, None
        D = np.zeros((2, 2) + a.shape)
        D[0, 0], D[0, 1] = b
        return tg, D

    def _inflow_rows(self, M, identity: bool = False) -> sp.csr_matrix:
        """``M`` with the inflow plane's rows emptied (those rows of the identity with
        ``identity``): the rows of ``h = h_bed`` there (CSR row scaling, not LIL: 5 against
        90 ms at 7 200 columns)."""
        keep = np.ones(M.shape[0])
        keep[self.h_in] = 0.0
        M = (sp.diags(keep) @ sp.csr_matrix(M)).tocsr()
        M.eliminate_zeros()
        if identity:
            M = M + sp.csr_matrix((np.ones(self.h_in.size), (self.h_in, self.h_in)),
                                  shape=M.shape)
        return M

    def h_jacobian(self, h, ctx: StepContext, Ihat_col):
        hasm = self.hasm
        _, _, K, sx, sy = self.flux_at_quadrature(h, Ihat_col)
        K_h = 2.5 * K / np.maximum(hasm.values(h), 1e-300)
        J = hasm.matrix(**forms.h_jacobian3d(ctx.rate, K, K_h, sx, sy, ctx.frame))
        if ctx.frame:
            jac = self._supg_jacobian(h, ctx, Ihat_col)
            tg, D = self._x_test(jac["h"], (jac["hx"], jac["hy"]))
            J = J + hasm.matrix(test_gradient=tg, diffusion=D)
        if self.outflow is not None:
            V, Gx, W = self.outflow
            _, dF_h, dF_hx, _ = self.outflow_flux(h, Ihat_col, ctx.frame)
            J = self._inflow_rows(J - W @ (sp.diags(dF_h) @ V + sp.diags(dF_hx) @ Gx),
                                  identity=True)
        return J.tocsc()

    def _h_rho_block(self, rho, h, Ihat, ctx: StepContext):
        """``dR_h/drho``: through I-hat of the columns."""
        hasm = self.hasm
        _, _, _, sx, sy = self.flux_at_quadrature(h, Ihat)
        K_I = self.k * np.maximum(hasm.values(h), 0.0) ** 2.5  # dK/dI
        G = hasm.matrix(test_gradient=np.stack([K_I * sx, K_I * sy]))
        if ctx.frame:  # the upwind term, through I and its slopes
            jac = self._supg_jacobian(h, ctx, Ihat)
            tg, D = self._x_test(jac["I"], (jac["Ix"], jac["Iy"]))
            G = G - hasm.matrix(test_gradient=tg, diffusion=D)
        if self.outflow is not None:
            V, _, W = self.outflow
            G = self._inflow_rows(G + W @ sp.diags(self.outflow_flux(h, Ihat, ctx.frame)[3])
                                  @ V)
        qp = stress_partition_derivative(rho, self.material) * self.weights.I[self.ref.lev]
        Sw = sp.csr_matrix((qp, (self.ref.col, np.arange(self.ref.N))),
                           shape=(self.ref.ncol, self.ref.N))
        return -(sp.csr_matrix(G) @ Sw)

    def coupled_jacobian(self, rho, h, F: Fields3D, ctx: StepContext, Ihat) -> sp.csr_matrix:
        """Jacobian of ``[R_rho; R_h]`` with respect to ``[rho; h]`` (the velocity's
        dependence on rho lagged)."""
        Jrr = self.rho_jacobian(rho, F, ctx)
        Jrh = self._rho_h_block(rho, h, F)
        if self.surface_condition == "dz":
            Jrh = Jrh + self._surface_blocks(rho, F, ctx)[1]
        Jhr = self._h_rho_block(rho, h, Ihat, ctx)
        Jhh = self.h_jacobian(h, ctx, Ihat)
        # stacked row blocks (CSR throughout): 0.05 s against 0.19 s for bmat's COO at
        # 161 040 unknowns
        return sp.vstack([sp.hstack([Jrr, Jrh], format="csr"),
                          sp.hstack([Jhr, Jhh.tocsr()], format="csr")], format="csr")

    # -- the budget -------------------------------------------------------------------------
    def mass(self, h) -> float:
        r""":math:`\int\int h\,dx\,dy`."""
        return float(np.sum(self.hasm.values(h) * self.hasm.dx))

    def boundary_rates(self, rho, h, ctx: StepContext):
        r"""``(inflow, outflow)``: the rates at which thickness enters through the plane
        ``x = L_x`` and leaves through the line ``x = 0`` (zero when periodic; the sides
        carry no flux).  With them :math:`\frac{d}{dt}\iint h = \mathrm{inflow} -
        \mathrm{outflow}` holds for the discrete equations exactly."""
        if self.outflow is None:
            return 0.0, 0.0
        Ihat = self.column_integrals(rho)[2]
        R = self.h_residual(h, ctx, Ihat, raw=True)
        F = self.outflow_flux(h, Ihat, ctx.frame)[0]
        return float(np.sum(R[self.h_in])), -float(np.sum(self.outflow[2] @ F))

    def restore_conservation(self, rho, h, ctx: StepContext, iterations: int = 2):
        """``h`` shifted uniformly in its free columns so that the thickness equation
        summed over them vanishes to round-off (open domain; a secant iteration, as in
        2-D); unchanged on a periodic one, where the stepper restores the mass itself."""
        if self.outflow is None:
            return h
        Ihat = self.column_integrals(rho)[2]
        free = np.ones(len(h), dtype=bool)
        free[self.h_in] = False

        def total(d):
            return float(np.sum(self.h_residual(h + d * free, ctx, Ihat)[free]))

        return h + conservation_shift(total, self.ref.area, ctx, iterations) * free
