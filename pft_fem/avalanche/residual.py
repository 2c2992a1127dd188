r"""The time stepper's residual and Jacobian of both equations, their work shared by
two threads.

:meth:`TwoThreadResidual.evaluate` returns what the serial sequence
``column_integrals``, :meth:`~pft_fem.avalanche.problem.AvalancheProblem.fields`,
:meth:`~pft_fem.avalanche.problem.AvalancheProblem.rho_residual` and
:meth:`~pft_fem.avalanche.problem.AvalancheProblem.h_residual` returns, to the last
bit: every array is computed by the same operations in the same order, only some
of them on a worker thread (numpy and scipy's sparse products release the GIL, so
the two threads run on two cores).  The worker computes the thickness fields at
the quadrature points and the values and gradients of rho, then the diffusion
flux and its two vectors, the surface term and the thickness residual; this
thread meanwhile the column integrals, the velocity, the reaction and the value
vector.  :meth:`TwoThreadResidual.jacobian` is
:meth:`~pft_fem.avalanche.problem.AvalancheProblem.coupled_jacobian` with the
thickness block of the rho equation (``_rho_h_block``, 60 % of the work) on the
worker.  It applies to the model velocity and thickness (nothing prescribed) and
the lagged velocity Jacobian.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.sparse as sp

from ..fem.forms import avalanche as forms
from ..fem.forms.avalanche import Fields
from ..laws import f_coefficients, reaction
from .problem import AvalancheProblem

__all__ = ["TwoThreadResidual"]

#: the methods whose work this module shares out: a problem whose class changes one of
#: them (a subclass, a test's patch) is evaluated by its own methods, serially
SERIAL_METHODS = ("column_integrals", "fields", "rho_residual", "h_residual",
                  "coupled_jacobian", "rho_jacobian", "_rho_h_block", "_surface_blocks",
                  "_h_rho_block", "h_jacobian", "velocity_dofs", "recovered_slope")
_SERIAL = {name: getattr(AvalancheProblem, name) for name in SERIAL_METHODS}


class ColumnFields:
    """Values at the quadrature points of functions constant along the levels (``h``,
    its local slope, its time derivative) from one element of each kind: elements whose
    vertices lie in the same columns, in the same local and dof order, have equal rows
    of the value operator, so the values are computed on those representatives and
    copied to the others (the same numbers; checked at construction, else None).
    ``f_coefficients`` of the local slope likewise."""

    def __init__(self, problem):
        asm, ref = problem.asm, problem.ref
        cols = ref.col[asm.dofs]
        rank = np.argsort(asm.dofs, axis=1, kind="stable")
        key = np.concatenate([cols, rank], axis=1)
        _, first, self.inverse = np.unique(key, axis=0, return_index=True,
                                           return_inverse=True)
        self.inverse = self.inverse.ravel()
        rows = (first[:, None] * asm.nq + np.arange(asm.nq)[None, :]).ravel()
        self.V = asm.value_operator()[rows]
        self.nrep, self.nq, self.col_of_dof = len(first), asm.nq, ref.col
        probe = np.cos(np.arange(ref.ncol) * 0.37) + 1.5
        self.ok = np.array_equal(self.values(probe), asm.values(probe[ref.col]))

    def reduced(self, col_values):
        """The values of the representatives, ``(nrep, nq)``."""
        return (self.V @ np.asarray(col_values)[self.col_of_dof]).reshape(self.nrep, self.nq)

    def spread(self, reduced):
        """Representatives' values to every element, ``(ne, nq)``."""
        return np.take(reduced, self.inverse, axis=0)

    def values(self, col_values):
        return self.spread(self.reduced(col_values))


class TwoThreadResidual:
    """``evaluate(rho, h, ctx) -> (R, F, Ihat)`` with a worker thread (see the module
    docstring); :meth:`close` ends the worker."""

    def __init__(self, problem):
        self.p = problem
        self._pool = None
        a = problem.asm  # the operators, built once here (not by two threads at once)
        a.value_operator(), a.gradient_operators(), a._transposed()
        cf = ColumnFields(problem)
        self.columns = cf if cf.ok else None

    @staticmethod
    def applies(problem) -> bool:
        """Nothing prescribed, the methods of :data:`SERIAL_METHODS` unchanged, two cores
        at least, the large-mesh assembly path."""
        pre = problem.prescribed
        a = problem.asm
        return (all(getattr(type(problem), k) is f for k, f in _SERIAL.items())
                and pre.thickness is None and pre.velocity is None and pre.source is None
                and not problem.velocity_jacobian and (os.cpu_count() or 1) > 1
                and a.ne * a.nq * a.nloc >= 4096)

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _submit(self, fn, *args):
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="pft-residual")
        return self._pool.submit(fn, *args)

    # -- the worker's parts ---------------------------------------------------------
    def _geometry(self, rho, h, delta_col, hb, ctx):
        """Thickness fields at the quadrature points, the coefficients ``(p, c)`` of the
        transition function where :class:`ColumnFields` applies, and rho's gradients (as
        :meth:`AvalancheProblem.fields` and :meth:`~AvalancheProblem.rho_residual`)."""
        p, asm, cf = self.p, self.p.asm, self.columns
        h_dof = p.to_dofs(h)
        hxq = asm.gradient(h_dof, 0)
        rx, rs = asm.gradients(rho)
        if cf is None:
            hq = asm.values(h_dof)
            htq = (ctx.a0 * hq + hb) / ctx.dt
            return hq, hxq, htq, asm.values(p.to_dofs(delta_col)), None, rx, rs
        hq_r = cf.reduced(h)
        delta_r = cf.reduced(delta_col)
        coef = tuple(cf.spread(a) for a in f_coefficients(delta_r, p.material))
        return (cf.spread(hq_r), hxq, cf.spread((ctx.a0 * hq_r + hb) / ctx.dt),
                cf.spread(delta_r), coef, rx, rs)

    def _flux_and_boundaries(self, rho, h, hq, hxq, rx, rs, ctx, Ihat):
        """The diffusion flux's two vectors (as :meth:`Assembler.vector`), the surface
        term of the ``dz`` condition and the thickness residual."""
        p, asm = self.p, self.p.asm
        A11, A12, A22 = forms.metric(hq, hxq, p.s_q)
        g0 = p.lam2 * (A11 * rx + A12 * rs)
        g1 = p.lam2 * (A12 * rx + A22 * rs)
        GT = asm._transposed()
        u0 = GT[1] @ (g0 * asm.dx).ravel()
        u1 = GT[2] @ (g1 * asm.dx).ravel()
        surf = None
        if p.surface_condition == "dz":
            top = rho[p.ref.surface]
            surf = p.hasm.vector(value=forms.surface_residual(
                p.hasm.gradient(h, 0), p.hasm.gradient(top, 0), p.lam2))
        return u0, u1, surf, p.h_residual(h, ctx, Ihat)

    # -- the whole --------------------------------------------------------------------
    def evaluate(self, rho, h, ctx):
        p, asm = self.p, self.p.asm
        if self.columns is None:
            hb = ctx.at_quadrature("b_h", asm, p.to_dofs(ctx.b_h))
        else:  # the representatives' values of the history term, once per step
            hb = ctx.cache.get("b_h_columns")
            if hb is None:
                hb = ctx.cache["b_h_columns"] = self.columns.reduced(ctx.b_h)
        rest = ctx.at_quadrature("b_rho", asm, ctx.b_rho) / ctx.dt
        delta_col = p.recovered_slope(h)
        geo = self._submit(self._geometry, rho, h, delta_col, hb, ctx)
        Q, Psi, Ihat = p.column_integrals(rho)
        vx_dofs, psi_dofs = p.velocity_dofs(Q, Psi, h, delta_col)
        vxq = asm.values(vx_dofs)
        psi_x = asm.gradient(psi_dofs, 0)
        r = asm.values(rho)
        hq, hxq, htq, delta_q, coef, rx, rs = geo.result()
        rest_job = self._submit(self._flux_and_boundaries, rho, h, hq, hxq, rx, rs, ctx, Ihat)
        W = forms.contravariant_velocity(psi_x, p.s_q, htq, hxq, hq, ctx.frame)
        extra = {"vx_dofs": vx_dofs, "psi_dofs": psi_dofs, "delta_col": delta_col, "h_col": h}
        F = Fields(hq, hxq, htq, delta_q, vxq, W, p.s_q, ctx.rate, rest, ctx.frame, None,
                   extra)
        rdot = F.rate * r + F.rho_rest  # forms.rho_residual's value, term by term
        if coef is None:
            react = reaction(r, F.delta, p.material)
        else:  # laws.reaction with f_coefficients of the columns: (r - 1) f
            react = (r - 1.0) * (r * r - coef[0] * r + coef[1])
        val = F.h * (p.T * (rdot + (F.vx - F.frame) * rx + F.W * rs) + react)
        R = np.zeros(asm.N)
        R += asm._transposed()[0] @ (np.broadcast_to(val, asm.dx.shape) * asm.dx).ravel()
        u0, u1, surf, Rh = rest_job.result()
        R += u0
        R += u1
        if surf is not None:
            R[p.ref.surface] += surf
        d = p.rho_dirichlet
        R[d] = rho[d] - 1.0
        return np.concatenate([R, Rh]), F, Ihat

    def jacobian(self, rho, h, F: Fields, ctx, Ihat):
        """:meth:`AvalancheProblem.coupled_jacobian`, the same matrix."""
        p = self.p
        if p.velocity_jacobian:  # set after the stepper was made: its Jrr is coupled
            return p.coupled_jacobian(rho, h, F, ctx, Ihat)
        rh = self._submit(p._rho_h_block, rho, h, F, None)
        Jrr = p.rho_jacobian(rho, F, ctx)
        surf = p._surface_blocks(rho, h)[1] if p.surface_condition == "dz" else None
        Jhr = p._h_rho_block(rho, h, ctx, Ihat)
        Jhh = p.h_jacobian(h, ctx, Ihat)
        Jrh = rh.result()[0]
        if surf is not None:
            Jrh = Jrh + surf
        return sp.bmat([[Jrr, Jrh], [Jhr, Jhh]], format="csc")
