r"""Repeated assembly with a fixed sparsity pattern.

The Newton and time loops assemble the same weak forms hundreds of times on a
mesh that never changes (the 2-D solver works on the fixed reference domain,
see :mod:`pft_fem.avalanche`).  scikit-fem's ``asm`` rebuilds the sparse
structure at every call; :class:`Assembler` takes the basis values,
gradients and quadrature weights from a scikit-fem ``CellBasis`` once, keeps
the CSR pattern and the element-to-CSR scatter map, and assembles the three
kinds of terms the PFT forms need from coefficient arrays given at the
quadrature points (shape ``(nelems, nqp)``):

.. math::
    M_{ij} = \int c\,\phi_j\phi_i, \qquad
    C_{ij} = \int \phi_i\,(\mathbf b\cdot\nabla\phi_j), \qquad
    K_{ij} = \int \nabla\phi_i^{\mathsf T} D\,\nabla\phi_j,

and the vectors :math:`\int c\,\phi_i + \mathbf g\cdot\nabla\phi_i`.  The
tests check every kind against scikit-fem's ``BilinearForm``/``LinearForm``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["Assembler"]


class Assembler:
    """Pattern-reusing assembler built from a scikit-fem ``CellBasis``."""

    def __init__(self, basis):
        self.basis = basis
        self.N = int(basis.N)
        dofs = np.asarray(basis.element_dofs)  # (nloc, ne)
        self.nloc, self.ne = dofs.shape
        self.dofs = dofs.T.copy()  # (ne, nloc)
        self.dim = basis.mesh.dim()
        self.dx = np.asarray(basis.dx)  # (ne, nq) quadrature weights incl. |det J|
        self.nq = self.dx.shape[1]
        self.phi = np.stack([np.asarray(basis.basis[i][0]) for i in range(self.nloc)], axis=1)
        grads = np.stack([basis.basis[i][0].grad for i in range(self.nloc)], axis=2)
        self.dphi = np.ascontiguousarray(grads)  # (dim, ne, nloc, nq)
        self.phi_t = np.ascontiguousarray(self.phi.transpose(0, 2, 1))  # (ne, nq, nloc)
        self.dphi_t = np.ascontiguousarray(self.dphi.transpose(0, 1, 3, 2))
        # CSR pattern and the scatter map (ne, nloc, nloc) -> position in data
        rows = np.broadcast_to(self.dofs[:, :, None], (self.ne, self.nloc, self.nloc)).ravel()
        cols = np.broadcast_to(self.dofs[:, None, :], (self.ne, self.nloc, self.nloc)).ravel()
        keys = rows.astype(np.int64) * self.N + cols
        ukeys, self._pos = np.unique(keys, return_inverse=True)
        self._pos = self._pos.ravel()
        self.nnz = ukeys.size
        self._indices = (ukeys % self.N).astype(np.int32)
        urows = ukeys // self.N
        self._indptr = np.concatenate(
            [[0], np.cumsum(np.bincount(urows, minlength=self.N))]).astype(np.int32)
        self._vec_index = self.dofs.ravel()

    # -- interpolation at quadrature points --------------------------------
    def values(self, x):
        """Values of the finite-element function with dofs ``x`` at the
        quadrature points, shape ``(ne, nq)``."""
        return np.einsum("ei,eiq->eq", x[self.dofs], self.phi)

    def gradients(self, x):
        """Gradients at the quadrature points, shape ``(dim, ne, nq)``."""
        return np.einsum("ei,deiq->deq", x[self.dofs], self.dphi)

    def value_operator(self):
        """Sparse matrix mapping dofs to values at the quadrature points
        (row ``e * nq + q``)."""
        rows = (np.arange(self.ne)[:, None, None] * self.nq
                + np.arange(self.nq)[None, None, :])
        rows = np.broadcast_to(rows, (self.ne, self.nloc, self.nq)).ravel()
        cols = np.broadcast_to(self.dofs[:, :, None], (self.ne, self.nloc, self.nq)).ravel()
        return sp.csr_matrix((self.phi.ravel(), (rows, cols)), shape=(self.ne * self.nq, self.N))

    # -- assembly ------------------------------------------------------------
    def vector(self, value=None, grad=None):
        r"""Assemble :math:`\int c\,\phi_i + \mathbf g\cdot\nabla\phi_i`.

        ``value``: ``(ne, nq)`` coefficient ``c``; ``grad``: ``(dim, ne, nq)``.
        """
        loc = np.zeros((self.ne, self.nloc))
        if value is not None:
            c = np.broadcast_to(value, self.dx.shape) * self.dx
            loc += np.einsum("eq,eiq->ei", c, self.phi)
        if grad is not None:
            g = np.asarray(grad) * self.dx[None]
            loc += np.einsum("deq,deiq->ei", g, self.dphi)
        return np.bincount(self._vec_index, loc.ravel(), minlength=self.N)

    def local_matrices(self, mass=None, advection=None, diffusion=None):
        """Element matrices ``(ne, nloc, nloc)`` (test index first)."""
        loc = np.zeros((self.ne, self.nloc, self.nloc))
        if mass is not None:
            c = np.broadcast_to(mass, self.dx.shape) * self.dx
            loc += (self.phi * c[:, None, :]) @ self.phi_t
        if advection is not None:
            b = np.asarray(advection) * self.dx[None]
            bg = np.einsum("deq,deqj->eqj", b, self.dphi_t)
            loc += self.phi @ bg
        if diffusion is not None:
            D = np.asarray(diffusion)
            if D.ndim <= 2:  # scalar or (ne, nq): isotropic
                c = np.broadcast_to(D, self.dx.shape) * self.dx
                for d in range(self.dim):
                    loc += (self.dphi[d] * c[:, None, :]) @ self.dphi_t[d]
            else:  # (dim, dim, ne, nq)
                for a in range(self.dim):
                    for b_ in range(self.dim):
                        c = D[a, b_] * self.dx
                        loc += (self.dphi[a] * c[:, None, :]) @ self.dphi_t[b_]
        return loc

    def matrix(self, mass=None, advection=None, diffusion=None) -> sp.csr_matrix:
        r"""Assemble :math:`M + C + K` (see the module docstring) as CSR.

        ``mass``: ``(ne, nq)`` or scalar; ``advection``: ``(dim, ne, nq)``;
        ``diffusion``: scalar, ``(ne, nq)`` (isotropic) or ``(dim, dim, ne, nq)``.
        """
        loc = self.local_matrices(mass, advection, diffusion)
        return self.from_local(loc)

    def from_local(self, loc) -> sp.csr_matrix:
        """Scatter element matrices ``(ne, nloc, nloc)`` into the CSR pattern."""
        data = np.bincount(self._pos, loc.ravel(), minlength=self.nnz)
        return sp.csr_matrix((data, self._indices.copy(), self._indptr.copy()),
                             shape=(self.N, self.N))
