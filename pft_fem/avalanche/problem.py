r"""The coupled (rho, h) avalanche problem on the moving domain (Sec. V).

Unknowns :math:`\rho(x, z, t)` on :math:`0 < z < h(x, t)`, periodic in ``x``,
and :math:`h(x, t)`.  In units of the grain (lengths ``d``, times
:math:`\sqrt{d/g}`), with :math:`T = \tau\sqrt{g/d}` and
:math:`\lambda = l/d` (:class:`~pft_fem.params.Scales`):

.. math::
    T(\partial_t\rho + \mathbf v\cdot\nabla\rho) = \lambda^2\nabla^2\rho
        - (\rho-1) f(\rho, \delta), \qquad \delta = \delta_0 - \partial_x h
    \tag{29}

    \partial_t h = -\partial_x J, \qquad
    J = C\,\frac{\delta}{\delta_0}\int_0^h q(\rho)(h-z)^{3/2}dz,\quad
    C = \frac{\sin\varphi_0}{\mu_0\sqrt{\cos\varphi_0}}      \tag{30, 31}

(:math:`\delta_0 = \tan\varphi_0` is the chute ``slope`` here), with
:math:`\rho = 1` on the bed, zero normal flux :math:`\partial_n\rho = 0` on the
free surface (the natural condition of the weak form; the paper writes
:math:`\partial_z\rho = 0`, which differs by :math:`O(\partial_x h)`).

**Velocity.**  :math:`v_x` is Eq. (27) column by column with the local ``h``
and local slope, :math:`v_x = C(\delta/\delta_0)\int_0^z q\sqrt{h-z'}dz'`, and
:math:`v_z` follows from incompressibility with :math:`v_z(x, 0) = 0`, through
the stream function :math:`\psi = \int_0^z v_x dz'`,
:math:`v_z = -\partial_x\psi|_z`.  Then the kinematic condition at the
surface is Eq. (30).  The "material derivative" of the paper is taken as
:math:`\partial_t + \mathbf v\cdot\nabla` with this velocity.

**Moving mesh (ALE).**  The mesh follows the surface, :math:`z = s\,h(x,t)`,
and the equations are written on the fixed reference domain
:math:`(x, s)\in[0, L]\times[0, 1]`.  With
:math:`\partial_z = h^{-1}\partial_s`,
:math:`\partial_x|_z = \partial_x|_s - (s h_x/h)\partial_s` and the mesh
velocity :math:`w = (0, s\,\partial_t h)`, the material derivative is
:math:`\partial_t\rho|_s + v_x\rho_x + W\rho_s` with the contravariant
velocity

.. math:: W = \frac{v_z - s h_x v_x - s\,\partial_t h}{h}
            = -\frac{\partial_x\psi|_s + s\,\partial_t h}{h},

which vanishes on the bed and (by Eq. 30) on the surface.  The weak form,
multiplied by the Jacobian ``h`` of the map, is

.. math::
    \int \big[T(\dot\rho + v_x\rho_x + W\rho_s) + (\rho-1)f\big]\phi\,h
    + \lambda^2\,\hat\nabla\phi^{\mathsf T} A\,\hat\nabla\rho = 0, \quad
    A = \begin{pmatrix} h & -s h_x\\ -s h_x & (1 + s^2h_x^2)/h\end{pmatrix},

and for ``h`` on the periodic 1-D mesh,
:math:`\int \dot h\,\phi - J\,\phi_x\,dx = 0`, which conserves
:math:`\int h\,dx` exactly.

The pointwise terms of both weak forms and of their Jacobians are the pure
functions of :mod:`pft_fem.fem.forms.avalanche`; this module supplies the
geometry, the column velocity and the assembly.

**Coupled Jacobian.**  :meth:`AvalancheProblem.coupled_jacobian` is the
Jacobian of both residuals with respect to (rho, h) except for the
dependence of the velocity on rho (a column integral, which would fill the
matrix column-wise): that part is lagged, so Newton converges linearly but
fast.  Everything through which ``h`` acts (the geometry, the mesh velocity,
the local slope in ``f``, the ``h``-factors of the velocity) and the
dependence of the flux on rho are exact.

**Discrete velocity.**  :math:`v_x` and :math:`\psi` are computed at the dof
grid (columns x levels) by the exact column integrals of
:mod:`~pft_fem.avalanche.columns`, with the local slope at the columns taken
from the lumped :math:`L^2` projection of :math:`\partial_x h` onto the
continuous space (``delta_tilde``, a local weighted average of the element
slopes; the same smooth slope enters ``f``), and interpolated as
finite-element fields; ``W`` uses the gradient of the :math:`\psi` field.
The flux of the thickness equation uses the exact :math:`\partial_x h` of the
finite-element ``h`` at its quadrature points and
:math:`\hat I = \int_0^1 q(1-s)^{3/2}ds` interpolated from the columns.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..fem import GroupedTrial, set_dirichlet_rows
from ..fem.forms import avalanche as forms
from ..fem.forms.avalanche import Fields
from ..laws import stress_partition, stress_partition_derivative
from ..params import Material, ParameterError, Scales, check_slope
from .columns import ColumnWeights
from .mesh import ReferenceMesh

__all__ = ["AvalancheState", "AvalancheProblem", "StepContext", "Prescribed", "Fields",
           "conservation_shift"]


@dataclass
class AvalancheState:
    """Time ``t``, order parameter ``rho`` (reduced dofs) and thickness ``h`` (columns)."""

    t: float
    rho: np.ndarray
    h: np.ndarray

    def copy(self):
        return AvalancheState(self.t, self.rho.copy(), self.h.copy())


@dataclass
class StepContext:
    r"""One implicit step: :math:`\dot y = (a_0 y + b)/\Delta t`."""

    t: float  # new time
    dt: float
    a0: float
    b_rho: np.ndarray
    b_h: np.ndarray
    cache: dict = field(default_factory=dict, repr=False)  # fixed within the step
    frame: float = 0.0  # speed of the frame down the slope during the step

    @classmethod
    def steady(cls, n_rho, n_h, frame=0.0, t=0.0):
        """A context with no time derivative (travelling waves, linearizations)."""
        return cls(t, 1.0, 0.0, np.zeros(n_rho), np.zeros(n_h), frame=frame)

    @property
    def rate(self) -> float:
        return self.a0 / self.dt

    def at_quadrature(self, name, asm, dofs):
        """``asm.values(dofs)`` of a history term, computed once per step."""
        if name not in self.cache:
            self.cache[name] = asm.values(dofs)
        return self.cache[name]


@dataclass
class Prescribed:
    """Prescribed thickness and/or velocity (manufactured solutions).

    ``thickness(x, t) -> (h, h_x, h_t)`` replaces the thickness equation;
    ``velocity(x, z, t) -> (v_x, v_z)`` replaces the model velocity;
    ``source(x, z, t)`` is added to the right-hand side of Eq. (29).
    """

    thickness: object = None
    velocity: object = None
    source: object = None


def conservation_shift(total, area: float, ctx: StepContext, iterations: int = 2) -> float:
    """The uniform shift ``d`` of the free columns' ``h`` with ``total(d) = 0`` (the
    thickness equation summed over them), by a secant iteration from the time term's
    estimate (the bed's ``area`` times ``a0 / dt``)."""
    d0, s0 = 0.0, total(0.0)
    d1 = -s0 * ctx.dt / (max(ctx.a0, 1e-300) * area)  # the time term alone
    for _ in range(iterations):
        if d1 == d0:
            break
        s1 = total(d1)
        if s1 == s0 or not np.isfinite(s1):
            break
        d0, s0, d1 = d1, s1, d1 - s1 * (d1 - d0) / (s1 - s0)
    return d1


SURFACE_CONDITIONS = ("dz", "dn")
#: the condition on rho at the free surface unless one is chosen: the paper's (Sec. V)
SURFACE_CONDITION = "dz"


class AvalancheBase:
    """What the 2-D and 3-D avalanche problems share: the surface condition and the bed
    entering an open domain, checked, and the parameters derived from the slope, the
    material and the scales."""

    def _set_boundaries(self, surface_condition: str, periodic: bool, inflow_thickness):
        if surface_condition not in SURFACE_CONDITIONS:
            raise ParameterError(f"surface_condition = {surface_condition!r} is not valid; "
                                 f"valid values: {', '.join(map(repr, SURFACE_CONDITIONS))}")
        if not periodic and inflow_thickness is None:
            raise ParameterError("an open domain needs the inflow_thickness of the bed")
        self.surface_condition = surface_condition
        self.inflow_thickness = None if inflow_thickness is None else float(inflow_thickness)

    def _set_prescribed(self, prescribed):
        self.prescribed = prescribed or Prescribed()
        if self.prescribed.thickness is not None and self.prescribed.velocity is None:
            raise ParameterError("a prescribed thickness needs a prescribed velocity too: "
                                 "the model velocity is computed from the thickness of "
                                 "the columns, which a prescribed thickness replaces")

    def _set_parameters(self, slope, material: Material, scales: Scales):
        """The slope, material and scales and what is derived from them (nothing
        else of the problem depends on them: the operators are the mesh's)."""
        self.slope = check_slope(slope)
        self.material = material
        self.scales = scales
        self.T = self.scales.tau
        self.lam2 = self.scales.l_over_d ** 2
        phi = math.atan(self.slope)
        self.cos_phi = math.cos(phi)
        self.C = math.sin(phi) / (self.material.mu0 * math.sqrt(self.cos_phi))


class AvalancheProblem(AvalancheBase):
    """Spatial discretization of Eqs. (29)-(31) on a :class:`ReferenceMesh`.

    ``surface_condition``: ``"dz"`` (:math:`\\partial_z\rho = 0`, the paper's,
    Sec. V; :func:`~pft_fem.fem.forms.avalanche.surface_residual`; the default,
    :data:`SURFACE_CONDITION`) or ``"dn"`` (:math:`\\partial_n\rho = 0`, the natural
    condition of the weak form).
    On an open mesh (``ref.periodic`` false) ``inflow_thickness`` is the
    thickness of the jammed bed entering at ``x = L`` (``rho = 1`` there); at
    ``x = 0`` the deposit leaves with the flux of the interior (no condition on
    ``rho`` or ``h``: the natural conditions of both weak forms)."""

    def __init__(self, ref: ReferenceMesh, slope: float, material: Material | None = None,
                 scales: Scales | None = None, prescribed: Prescribed | None = None,
                 velocity_jacobian: bool = False, surface_condition: str = SURFACE_CONDITION,
                 inflow_thickness: float | None = None):
        self._set_boundaries(surface_condition, ref.periodic, inflow_thickness)
        self.ref = ref
        self._set_parameters(slope, material or Material(), scales or Scales())
        self._set_prescribed(prescribed)
        self.weights = ColumnWeights(ref.s_lev, ref.degree)
        self.velocity_jacobian = velocity_jacobian
        self._velocity_blocks()
        asm = ref.asm
        self.asm = asm
        self.rho_dirichlet = (ref.bed if ref.periodic else
                              np.union1d(ref.bed, ref.inflow))  # rows set to rho = 1
        self._bed_rows = asm.row_positions(self.rho_dirichlet)
        # thickness mesh
        th = ref.thickness
        self.th = th
        self.hasm = th.asm
        self.Mh = self.hasm.matrix(mass=1.0).tocsc()
        lumped = np.asarray(self.Mh.sum(axis=1)).ravel()
        B = self.hasm.matrix(advection=np.ones((1,) + self.hasm.dx.shape))  # int phi_i dphi_j
        self.slope_op = (sp.diags(1.0 / lumped) @ B).tocsr()  # h -> nodal dh/dx (lumped L2)
        N, nc = ref.N, ref.ncol
        self.S = sp.csr_matrix((np.ones(N), (np.arange(N), ref.col)), shape=(N, nc))
        self._column_trial = GroupedTrial(asm, ref.col, nc)
        mask = np.ones(N)
        mask[self.rho_dirichlet] = 0.0
        self._interior_mask = mask
        self._interior_rows = sp.diags(mask)
        self.col_of_dof = ref.col
        self.s_q = ref.s_q
        self.x_hq = np.asarray(self.hasm.basis.global_coordinates())[0]
        # the surface trace: rho dofs on s = 1 are the dofs of the 1-D space of h
        self.P_top = sp.csr_matrix((np.ones(nc), (ref.surface, np.arange(nc))), shape=(N, nc))
        self._element_size = None
        self._open_boundary_operators()

    def with_parameters(self, slope: float | None = None, material: Material | None = None,
                        scales: Scales | None = None) -> AvalancheProblem:
        """The same problem (mesh, operators, boundary conditions, bed) with another
        slope, material or scales: a shallow copy that shares the mesh operators, so
        a continuation step in a parameter does not rebuild them (0.27 s each on the
        paper's wave mesh)."""
        new = copy.copy(self)
        new._set_parameters(self.slope if slope is None else slope,
                            self.material if material is None else material,
                            self.scales if scales is None else scales)
        return new

    def _open_boundary_operators(self):
        """The outflow column's slope stencil (x = 0) and the inflow row (x = L)."""
        self.h_in_col = None
        if self.ref.periodic:
            return
        th = self.th
        b = th.basis
        e0 = int(np.argmin(b.mesh.p[0, b.mesh.t[0]]))  # the element at x = 0
        p = b.mesh.p[0, b.mesh.t[:, e0]]
        length = float(abs(p[1] - p[0]))
        sign = 1.0 if p[0] < p[1] else -1.0
        X0 = np.array([[0.0 if sign > 0 else 1.0]])
        w = np.zeros(self.ref.ncol)
        for i, dof in enumerate(np.asarray(b.element_dofs)[:, e0]):
            w[th.dof_map[dof]] += float(b.elem.lbasis(X0, i)[1][0, 0]) * sign / length
        self.outflow_slope = w  # h_x(0) = w @ h
        self.h_in_col = self.ref.ncol - 1

    def _velocity_blocks(self):
        """Sparsity of the per-column velocity blocks (dof = c * nlev + k)."""
        ref = self.ref
        Qm, Pm = self.weights.Q, self.weights.Psi
        kk, kp = np.nonzero((Qm != 0) | (Pm != 0))
        nl = ref.nlev
        cc = np.repeat(np.arange(ref.ncol), len(kk))
        self._vb_rows = cc * nl + np.tile(kk, ref.ncol)
        self._vb_cols = cc * nl + np.tile(kp, ref.ncol)
        self._vb_Q = np.tile(Qm[kk, kp], ref.ncol)
        self._vb_P = np.tile(Pm[kk, kp], ref.ncol)
        self._vb_c = cc

    # -- thickness-related fields --------------------------------------------
    def to_dofs(self, col_values):
        """Broadcast column values to every dof of the column."""
        return np.asarray(col_values)[self.col_of_dof]

    def recovered_slope(self, h):
        r"""Local slope at the columns, :math:`\tilde\delta = \delta_0 - \Pi\,\partial_x h`
        with :math:`\Pi` the lumped :math:`L^2` projection onto the periodic space."""
        return self.slope - self.slope_op @ h

    def column_integrals(self, rho):
        """``(Q, Psi, I)`` of every column: arrays ``(ncol, nlev)`` twice and ``(ncol,)``."""
        q = stress_partition(rho[self.ref.grid], self.material)
        return self.weights.apply(q)

    def velocity_dofs(self, Q, Psi, h, delta_col):
        """Nodal ``v_x`` and stream function ``psi`` on the dof grid (reduced dofs)."""
        fac = self.C * delta_col / self.slope
        vx = (fac * h**1.5)[:, None] * Q
        psi = (fac * h**2.5)[:, None] * Psi
        return vx.ravel(), psi.ravel()  # grid is column-major: dof = c * nlev + k

    def flux_at_quadrature(self, h, Ihat_col):
        """``J``, ``dJ/dh``, ``dJ/dh_x``, ``dJ/dI`` at the quadrature points of the
        thickness mesh."""
        return forms.flux(self.hasm.values(h), self.hasm.gradient(h, 0),
                          self.hasm.values(Ihat_col), self.C, self.slope)

    # -- the thickness equation ------------------------------------------------
    def outflow_flux(self, h, Ihat_col, frame):
        r"""Flux :math:`F = J - c\,h` through ``x = 0`` (open domain; negative when the
        deposit leaves) and its derivatives ``(F, dF/dh, dF/dI)`` with respect to the
        columns' ``h`` and to ``I`` of column 0."""
        hx0 = float(self.outflow_slope @ h)
        J, dJh, dJhx, dJI = (float(a) for a in forms.flux(h[0], hx0, Ihat_col[0], self.C,
                                                           self.slope))
        dF = dJhx * self.outflow_slope
        dF[0] += dJh - frame
        return J - frame * h[0], dF, dJI

    def h_residual(self, h, ctx: StepContext, Ihat_col, raw=False):
        """Residual of the thickness equation; ``raw``: without the inflow row's
        Dirichlet replacement (its value is then the inflow rate)."""
        J = self.flux_at_quadrature(h, Ihat_col)[0]
        hbq = ctx.at_quadrature("b_h_1d", self.hasm, ctx.b_h)
        hdot = (ctx.a0 * self.hasm.values(h) + hbq) / ctx.dt
        val, grd = forms.h_residual(hdot, J, self.hasm.values(h) if ctx.frame else None,
                                    ctx.frame)
        if ctx.frame:
            grd = grd + self._supg(h, hdot, ctx, Ihat_col)[0]
        R = self.hasm.vector(value=val, grad=grd[None])
        if not self.ref.periodic:
            R[0] -= self.outflow_flux(h, Ihat_col, ctx.frame)[0]
            if not raw:
                R[self.h_in_col] = h[self.h_in_col] - self.inflow_thickness
        return R

    def _supg(self, h, hdot, ctx: StepContext, Ihat_col):
        """The streamline-upwind term of the thickness equation in a moving frame
        (:func:`~pft_fem.fem.forms.avalanche.h_supg`)."""
        hasm = self.hasm
        return forms.h_supg(hasm.values(h), hdot, hasm.gradient(h, 0), hasm.values(Ihat_col),
                            hasm.gradient(Ihat_col, 0), self.C, self.slope, ctx.frame,
                            self.element_size(), ctx.rate)

    def element_size(self):
        """The thickness mesh's element lengths at its quadrature points."""
        if self._element_size is None:
            m = self.th.basis.mesh
            size = np.abs(m.p[0, m.t[1]] - m.p[0, m.t[0]])
            self._element_size = np.broadcast_to(size[:, None], self.hasm.dx.shape).copy()
        return self._element_size

    def upwind_weight(self, h, Ihat_col, frame: float):
        r"""The weight :math:`\tau a` of the thickness equation's upwind term at its
        quadrature points (:func:`~pft_fem.fem.forms.avalanche.upwind_weight`)."""
        hasm = self.hasm
        return forms.upwind_weight(hasm.values(h), hasm.gradient(h, 0), hasm.values(Ihat_col),
                                   self.C, self.slope, frame, self.element_size())

    def h_jacobian(self, h, ctx: StepContext, Ihat_col):
        _, dJh, dJhx, _ = self.flux_at_quadrature(h, Ihat_col)
        Jhh = self.hasm.matrix(**forms.h_jacobian(ctx.rate, dJh, dJhx, ctx.frame))
        if ctx.frame:
            jac = self._supg_jacobian(h, ctx, Ihat_col)
            Jhh = Jhh + self.hasm.matrix(test_gradient=jac["h"][None], diffusion=jac["hx"])
        Jhh = Jhh.tolil()
        if not self.ref.periodic:
            _, dF, _ = self.outflow_flux(h, Ihat_col, ctx.frame)
            nz = np.nonzero(dF)[0]
            Jhh[0, nz] = Jhh[0, nz].toarray() - dF[nz]
            Jhh[self.h_in_col, :] = 0.0
            Jhh[self.h_in_col, self.h_in_col] = 1.0
        return Jhh.tocsc()

    def restore_conservation(self, rho, h, ctx: StepContext, iterations: int = 2):
        r"""``h`` shifted uniformly in its free columns so that the thickness equation
        summed over them vanishes to round-off (after a Newton solve it is only as
        small as the tolerance): then :meth:`boundary_rates` balance the change of
        :math:`\int h\,dx` exactly.  A secant iteration on the shift."""
        Ihat = self.column_integrals(rho)[2]
        free = np.ones(len(h), dtype=bool)
        free[self.h_in_col] = False

        def total(d):
            hh = h + d * free
            return float(np.sum(self.h_residual(hh, ctx, Ihat)[free]))

        return h + conservation_shift(total, self.ref.L, ctx, iterations) * free

    def _supg_jacobian(self, h, ctx: StepContext, Ihat_col):
        hbq = ctx.at_quadrature("b_h_1d", self.hasm, ctx.b_h)
        hdot = (ctx.a0 * self.hasm.values(h) + hbq) / ctx.dt
        return self._supg(h, hdot, ctx, Ihat_col)[1]

    def boundary_rates(self, rho, h, ctx: StepContext):
        """``(inflow, outflow)``: the rates at which thickness enters at ``x = L`` and
        leaves at ``x = 0`` (zero on a periodic domain).  With them
        :math:`\frac{d}{dt}\\int h\\,dx = \\mathrm{inflow} - \\mathrm{outflow}` holds for
        the discrete equations exactly (the inflow is the residual of the unconstrained
        thickness equation in the inflow row)."""
        if self.ref.periodic:
            return 0.0, 0.0
        Ihat = self.column_integrals(rho)[2]
        R = self.h_residual(h, ctx, Ihat, raw=True)
        inflow = float(R[self.h_in_col])
        return inflow, -self.outflow_flux(h, Ihat, ctx.frame)[0]

    # -- fields at the 2-D quadrature points ----------------------------------
    def fields(self, rho_cols, h, ctx: StepContext, Q=None, Psi=None) -> Fields:
        """Coefficients of the rho equation for the current (rho, h) iterate.

        ``Q``, ``Psi`` are the column integrals of the current rho (for the
        model velocity); ``h`` the thickness at the columns."""
        asm = self.asm
        pre = self.prescribed
        sq = self.s_q
        if pre.thickness is not None:
            hq, hxq, htq = (np.broadcast_to(a, sq.shape)
                            for a in pre.thickness(self.ref.x_q, ctx.t))
            delta_q = self.slope - hxq
        else:
            h_dof = self.to_dofs(h)
            hq = asm.values(h_dof)
            hxq = asm.gradient(h_dof, 0)
            hbq = ctx.at_quadrature("b_h", asm, self.to_dofs(ctx.b_h))
            htq = (ctx.a0 * hq + hbq) / ctx.dt
            delta_col = self.recovered_slope(h)
            delta_q = asm.values(self.to_dofs(delta_col))
        if pre.velocity is not None:
            vxq, vzq = pre.velocity(self.ref.x_q, sq * hq, ctx.t)
            W = (vzq - sq * hxq * (vxq - ctx.frame) - sq * htq) / hq
            extra = {}
        else:
            vx_dofs, psi_dofs = self.velocity_dofs(Q, Psi, h, delta_col)
            vxq = asm.values(vx_dofs)
            W = forms.contravariant_velocity(asm.gradient(psi_dofs, 0), sq, htq, hxq, hq,
                                             ctx.frame)
            extra = {"vx_dofs": vx_dofs, "psi_dofs": psi_dofs, "delta_col": delta_col}
        extra["h_col"] = h
        src = None
        if pre.source is not None:
            src = pre.source(self.ref.x_q, sq * hq, ctx.t)
        rest = ctx.at_quadrature("b_rho", asm, ctx.b_rho) / ctx.dt
        return Fields(hq, hxq, htq, delta_q, vxq, W, sq, ctx.rate, rest, ctx.frame, src, extra)

    # -- the rho equation ---------------------------------------------------------
    def rho_residual(self, rho, F: Fields, ctx: StepContext):
        asm = self.asm
        r = asm.values(rho)
        rx, rs = asm.gradients(rho)
        val, grd = forms.rho_residual(r, rx, rs, F, self.material, self.T, self.lam2)
        R = asm.vector(value=val, grad=np.stack(grd))
        if self.surface_condition == "dz":
            top = rho[self.ref.surface]
            hcol = F.extra.get("h_col")
            hx = (self.hasm.gradient(hcol, 0) if hcol is not None
                  else np.broadcast_to(self.prescribed.thickness(self.x_hq, ctx.t)[1],
                                       self.hasm.dx.shape))
            R[self.ref.surface] += self.hasm.vector(value=forms.surface_residual(
                hx, self.hasm.gradient(top, 0), self.lam2))
        d = self.rho_dirichlet
        R[d] = rho[d] - 1.0
        return R

    def _surface_blocks(self, rho, h):
        """``(d/d rho, d/d h)`` of the surface term of the ``dz`` condition."""
        top = rho[self.ref.surface]
        a_rho, a_h = forms.surface_jacobian(self.hasm.gradient(h, 0),
                                            self.hasm.gradient(top, 0), self.lam2)
        A = self.hasm.matrix(advection=a_rho[None])
        B = self.hasm.matrix(advection=a_h[None])
        P = self.P_top
        return self._interior_rows @ (P @ A @ P.T), self._interior_rows @ (P @ B)

    def rho_jacobian(self, rho, F: Fields, ctx: StepContext) -> sp.csr_matrix:
        terms = forms.rho_jacobian_rho(self.asm.values(rho), F, self.material, self.T, self.lam2)
        J = set_dirichlet_rows(self.asm.matrix(**terms), self._bed_rows)
        if self.surface_condition == "dz":
            hcol = F.extra.get("h_col")
            if hcol is None:  # prescribed thickness: its slope at the 1-D points
                hx = np.broadcast_to(self.prescribed.thickness(self.x_hq, ctx.t)[1],
                                     self.hasm.dx.shape)
                A = self.hasm.matrix(advection=(self.lam2 * hx)[None])
                J = J + self._interior_rows @ (self.P_top @ A @ self.P_top.T)
            else:
                J = J + self._surface_blocks(rho, hcol)[0]
        return J.tocsr()

    def _velocity_rho_blocks(self, rho, h, dcol):
        """``d(v_x)/d(rho)`` and ``d(psi)/d(rho)``: per-column blocks of the column
        integrals (sparse ``N x N``)."""
        qd = stress_partition_derivative(rho, self.material)
        fac = self.C * dcol / self.slope
        fv = (fac * h**1.5)[self._vb_c] * self._vb_Q * qd[self._vb_cols]
        fp = (fac * h**2.5)[self._vb_c] * self._vb_P * qd[self._vb_cols]
        N = self.ref.N
        Bv = sp.csr_matrix((fv, (self._vb_rows, self._vb_cols)), shape=(N, N))
        Bp = sp.csr_matrix((fp, (self._vb_rows, self._vb_cols)), shape=(N, N))
        return Bv, Bp

    def _rho_h_block(self, rho, h, F: Fields, Jrr):
        """``dR_rho/dh`` (and ``Jrr`` with the velocity's rho-dependence if exact): the
        element matrices, their trial functions scaled by the velocity's nodal factors,
        summed over each column in the scatter (:class:`~pft_fem.fem.assembly.
        GroupedTrial`) into two matrices, of the trial ``h`` and of its nodal slope."""
        asm, m, T, g = self.asm, self.material, self.T, self._column_trial
        r = asm.values(rho)
        rx, rs = asm.gradients(rho)
        B = [g.locals(**forms.rho_jacobian_h(r, rx, rs, F, m, T, self.lam2)),
             -g.locals(mass=forms.rho_jacobian_delta(r, F, m))]
        if "vx_dofs" in F.extra:
            vx_d, psi_d = F.extra["vx_dofs"], F.extra["psi_dofs"]
            dcol = F.extra["delta_col"]
            inv_h, inv_d = 1.0 / self.to_dofs(h), 1.0 / self.to_dofs(dcol)
            kv, kp = forms.rho_jacobian_velocity(rx, rs, F, T)
            L_v, L_p = g.locals(mass=kv), g.locals(advection=kp)
            B[0] += L_v * g.weights(1.5 * vx_d * inv_h) + L_p * g.weights(2.5 * psi_d * inv_h)
            B[1] -= L_v * g.weights(vx_d * inv_d) + L_p * g.weights(psi_d * inv_d)
            if self.velocity_jacobian:  # K_v @ Bv + K_p @ Bp in the interior rows, as
                # one product (measured 0.03 s against 0.05 s for two and their sum)
                Bv, Bp = self._velocity_rho_blocks(rho, h, dcol)
                K = sp.hstack([g.assembled(L_v), g.assembled(L_p)], format="csr")
                K.data *= np.repeat(self._interior_mask, np.diff(K.indptr))
                Jrr = Jrr + K @ sp.vstack([Bv, Bp], format="csr")
        Jrh = g.matrix(B[0]) + g.matrix(B[1]) @ self.slope_op
        return self._interior_rows @ Jrh, Jrr  # the bed rows (rho = 1) do not depend on h

    def _h_rho_block(self, rho, h, ctx: StepContext, Ihat):
        """``dR_h/drho``: through I-hat of the columns."""
        hq1 = np.maximum(self.hasm.values(h), 0.0)
        delta1 = self.slope - self.hasm.gradient(h, 0)
        dJdI = self.C / self.slope * delta1 * hq1**2.5
        G = self.hasm.matrix(test_gradient=dJdI[None])  # int dJ/dI phi_c dphi_i
        if ctx.frame:  # the upwind term, through I and its slope
            jac = self._supg_jacobian(h, ctx, Ihat)
            G = G - self.hasm.matrix(test_gradient=jac["I"][None], diffusion=jac["Ix"])
        G = G.tolil()
        if not self.ref.periodic:
            G[0, 0] = G[0, 0] + self.outflow_flux(h, Ihat, ctx.frame)[2]
            G[self.h_in_col, :] = 0.0
        qp = stress_partition_derivative(rho, self.material) * self.weights.I[self.ref.lev]
        Sw = sp.csr_matrix((qp, (self.ref.col, np.arange(self.ref.N))),
                           shape=(self.ref.ncol, self.ref.N))
        return -(G.tocsr() @ Sw)

    def coupled_jacobian(self, rho, h, F: Fields, ctx: StepContext, Ihat) -> sp.csc_matrix:
        """Jacobian of ``[R_rho; R_h]`` with respect to ``[rho; h]`` (velocity's
        dependence on rho lagged unless ``velocity_jacobian``; see the module
        docstring)."""
        Jrr = self.rho_jacobian(rho, F, ctx)
        Jrh, Jrr = self._rho_h_block(rho, h, F, Jrr)
        if self.surface_condition == "dz":
            Jrh = Jrh + self._surface_blocks(rho, h)[1]
        Jhr = self._h_rho_block(rho, h, ctx, Ihat)
        Jhh = self.h_jacobian(h, ctx, Ihat)
        return sp.bmat([[Jrr, Jrh], [Jhr, Jhh]], format="csc")

    def frame_derivative(self, rho, h, F: Fields, ctx: StepContext, Ihat) -> np.ndarray:
        r"""``d[R_rho; R_h]/dc`` at fixed ``(rho, h)`` (``c = ctx.frame`` the frame speed,
        nonzero; ``F`` the fields of ``rho, h`` at it): the advection :math:`v_x - c`
        and the frame term of ``W`` in the rho equation, the flux :math:`J - c\,h` and
        its streamline-upwind term in the thickness equation, the outflow flux; zero in
        the bed and inflow rows.  Exact (the frame speed enters the residual linearly
        except through the upwind term, whose derivative is exact too)."""
        if not ctx.frame:
            raise ValueError("frame_derivative needs a moving frame (the upwind term of "
                             "the thickness equation is absent at c = 0)")
        rx, rs = self.asm.gradients(rho)
        Rr = self.asm.vector(value=forms.rho_frame_derivative(rx, rs, F, self.T))
        Rr[self.rho_dirichlet] = 0.0
        grd = self.hasm.values(h) + self._supg_jacobian(h, ctx, Ihat)["c"]
        Rh = self.hasm.vector(grad=grd[None])
        if not self.ref.periodic:
            Rh[0] += h[0]  # R[0] -= J - c h(0)
            Rh[self.h_in_col] = 0.0
        return np.concatenate([Rr, Rh])

    # -- outputs ---------------------------------------------------------------------
    def mass(self, h) -> float:
        r""":math:`\int_0^L h\,dx`."""
        return float(np.sum(self.hasm.values(h) * self.hasm.dx))

    def column_velocity(self, rho, h):
        """Nodal ``v_x`` (ncol, nlev), flux ``J`` and slope at the columns."""
        Q, Psi, Ihat = self.column_integrals(rho)
        delta = self.recovered_slope(h)
        fac = self.C * delta / self.slope
        vx = (fac * h**1.5)[:, None] * Q
        J = fac * h**2.5 * Ihat
        return vx, J, delta, Psi
