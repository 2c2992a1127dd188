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

the transposed kind :math:`\int(\mathbf g\cdot\nabla\phi_i)\,\phi_j`, and the
vectors :math:`\int c\,\phi_i + \mathbf g\cdot\nabla\phi_i`.  The tests
check every kind against scikit-fem's ``BilinearForm``/``LinearForm``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["Assembler", "GroupedTrial", "set_dirichlet_rows"]


def set_dirichlet_rows(matrix, positions):
    """Make the rows whose CSR positions are ``positions = (entries, diagonals)``
    (from :meth:`Assembler.row_positions`) rows of the identity, in place."""
    entries, diagonals = positions
    matrix.data[entries] = 0.0
    matrix.data[diagonals] = 1.0
    return matrix


class Assembler:
    """Pattern-reusing assembler built from a scikit-fem ``CellBasis``."""

    def __init__(self, basis, dof_map=None):
        """``dof_map`` renumbers the basis dofs (e.g. periodic identification:
        several dofs mapped to one); the assembled system lives on the new numbers."""
        self.basis = basis
        dofs = np.asarray(basis.element_dofs)  # (nloc, ne)
        if dof_map is not None:
            dof_map = np.asarray(dof_map)
            dofs = dof_map[dofs]
            self.N = int(dof_map.max()) + 1
        else:
            self.N = int(basis.N)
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
        self._V = None
        self._G = None
        self._Ge = None
        self._T = None
        self._tables = {}
        # Factorized element matrices.  Lagrange basis values at the quadrature
        # points do not depend on the element (phi(x_q) = phi_ref(xi_q)); on affine
        # cells with P1 the gradients are constant within each element.  Where these
        # hold, a term reduces to small dense products instead of a contraction of
        # an (ne, nloc^2, nq) table (checked against the tables in the tests).
        scale = max(float(np.max(np.abs(self.phi))), 1e-300)
        self._phi0 = (self.phi[0].copy() if np.allclose(self.phi, self.phi[:1], rtol=0,
                                                        atol=1e-13 * scale) else None)
        gscale = max(float(np.max(np.abs(self.dphi))), 1e-300)
        self._dphi0 = (np.ascontiguousarray(self.dphi[..., 0])
                       if np.allclose(self.dphi, self.dphi[..., :1], rtol=0, atol=1e-12 * gscale)
                       else None)  # (dim, ne, nloc)
        if self._phi0 is not None:
            P = self._phi0  # (nloc, nq)
            self._PP = np.ascontiguousarray(
                (P[:, None, :] * P[None, :, :]).reshape(self.nloc * self.nloc, self.nq).T)
            self._PT = np.ascontiguousarray(P.T)  # (nq, nloc)
        # the same with the element index last (nloc, nloc, ne): the products then run
        # along the elements, not along 2-3 local dofs (4-10x faster for P1 triangles)
        self._dphi0_T = (None if self._dphi0 is None
                         else np.ascontiguousarray(self._dphi0.transpose(0, 2, 1)))
        # On axis-aligned boxes (rectangles, the tensor hexahedra of the 3-D layer) each
        # gradient component is the reference element's times a factor per element
        # (1 / the box's side): dphi[d][e] = scale[d, e] * G0[d].  Then a term with
        # gradients is also a dense product with reference tables (below).
        self._gscale = self._G0 = None
        if self._phi0 is not None and self._dphi0 is None:
            G0 = self.dphi[:, 0]  # (dim, nloc, nq)
            norm = np.einsum("diq,diq->d", G0, G0)
            if np.all(norm > 0):
                scale = np.einsum("deiq,diq->de", self.dphi, G0) / norm[:, None]
                if np.allclose(self.dphi, scale[:, :, None, None] * G0[:, None], rtol=0,
                               atol=1e-12 * gscale):
                    self._gscale, self._G0 = scale, G0
        self._ref_tables = {}
        self.factorized = True  # set False to force the table path (tests)

    # -- the sparsity pattern ------------------------------------------------
    @property
    def pattern(self):
        """``(indptr, indices)`` of the CSR pattern every assembled matrix shares."""
        return self._indptr, self._indices

    def row_positions(self, rows):
        """Positions in the CSR data array of every entry of ``rows`` and of their
        diagonal entries: ``(entries, diagonals)``.  With them a Dirichlet row is
        set in place (:func:`set_dirichlet_rows`)."""
        pos, diag = [], []
        for r in np.atleast_1d(rows):
            a, b = self._indptr[r], self._indptr[r + 1]
            pos.append(np.arange(a, b))
            diag.append(a + int(np.nonzero(self._indices[a:b] == r)[0][0]))
        if not pos:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        return np.concatenate(pos), np.array(diag)

    # -- interpolation at quadrature points --------------------------------
    def _operator(self, table):
        rows = (np.arange(self.ne)[:, None, None] * self.nq
                + np.arange(self.nq)[None, None, :])
        rows = np.broadcast_to(rows, (self.ne, self.nloc, self.nq)).ravel()
        cols = np.broadcast_to(self.dofs[:, :, None], (self.ne, self.nloc, self.nq)).ravel()
        return sp.csr_matrix((table.ravel(), (rows, cols)), shape=(self.ne * self.nq, self.N))

    def value_operator(self):
        """Sparse matrix mapping dofs to values at the quadrature points
        (row ``e * nq + q``)."""
        if self._V is None:
            self._V = self._operator(self.phi)
        return self._V

    def gradient_operators(self):
        """Sparse matrices mapping dofs to each gradient component at the
        quadrature points."""
        if self._G is None:
            self._G = [self._operator(self.dphi[d]) for d in range(self.dim)]
        return self._G

    def _element_gradients(self, x, dims=None):
        """``(ne,)`` gradient components ``dims`` (default all) of P1 on affine cells,
        where they are constant per element: one row per element instead of one per
        quadrature point (each row the same entries in the same order as the quadrature
        points' rows, so the same numbers); None where the gradients vary within an
        element or on small meshes."""
        if (self._dphi0 is None or not self.factorized
                or self.ne * self.nq * self.nloc < 4096):
            return None
        if self._Ge is None:
            rows = np.repeat(np.arange(self.ne), self.nloc)
            self._Ge = [sp.csr_matrix((self._dphi0[d].ravel(), (rows, self.dofs.ravel())),
                                      shape=(self.ne, self.N)) for d in range(self.dim)]
        return [self._Ge[d] @ x for d in (range(self.dim) if dims is None else dims)]

    def values(self, x):
        """Values of the finite-element function with dofs ``x`` at the
        quadrature points, shape ``(ne, nq)``."""
        if self.ne * self.nq * self.nloc < 4096:
            return np.einsum("ei,eiq->eq", x[self.dofs], self.phi)
        return (self.value_operator() @ x).reshape(self.ne, self.nq)

    def gradients(self, x):
        """Gradients at the quadrature points, shape ``(dim, ne, nq)`` (P1 on affine
        cells: a read-only view of the per-element gradients)."""
        if self.ne * self.nq * self.nloc < 4096:
            return np.einsum("ei,deiq->deq", x[self.dofs], self.dphi)
        ge = self._element_gradients(x)
        if ge is not None:  # constant per element: a read-only broadcast view
            return np.broadcast_to(np.stack(ge)[:, :, None], (self.dim, self.ne, self.nq))
        return np.stack([(G @ x).reshape(self.ne, self.nq) for G in self.gradient_operators()])

    def gradient(self, x, d):
        """Component ``d`` of the gradient at the quadrature points, ``(ne, nq)``."""
        if self.ne * self.nq * self.nloc < 4096:
            return np.einsum("ei,eiq->eq", x[self.dofs], self.dphi[d])
        ge = self._element_gradients(x, (d,))
        if ge is not None:  # constant per element: a read-only broadcast view
            return np.broadcast_to(ge[0][:, None], (self.ne, self.nq))
        return (self.gradient_operators()[d] @ x).reshape(self.ne, self.nq)

    # -- assembly ------------------------------------------------------------
    def vector(self, value=None, grad=None):
        r"""Assemble :math:`\int c\,\phi_i + \mathbf g\cdot\nabla\phi_i`.

        ``value``: ``(ne, nq)`` coefficient ``c``; ``grad``: ``(dim, ne, nq)``.
        """
        if self.ne * self.nq * self.nloc >= 4096:  # transposed sparse operators
            out = np.zeros(self.N)
            if value is not None:
                c = np.broadcast_to(value, self.dx.shape) * self.dx
                out += self._transposed()[0] @ c.ravel()
            if grad is not None:
                g = np.asarray(grad) * self.dx[None]
                for d, GT in enumerate(self._transposed()[1:]):
                    out += GT @ g[d].ravel()
            return out
        loc = np.zeros((self.ne, self.nloc))
        if value is not None:
            c = np.broadcast_to(value, self.dx.shape) * self.dx
            loc += np.einsum("eq,eiq->ei", c, self.phi)
        if grad is not None:
            g = np.asarray(grad) * self.dx[None]
            loc += np.einsum("deq,deiq->ei", g, self.dphi)
        return np.bincount(self._vec_index, loc.ravel(), minlength=self.N)

    def _transposed(self):
        if self._T is None:
            self._T = [self.value_operator().T.tocsr()] + [
                G.T.tocsr() for G in self.gradient_operators()]
        return self._T

    # memory cap of the cached products basis_i * basis_j * dx per element (bytes)
    TABLE_BYTES = 256 * 2**20

    def _table(self, a, b):
        """Cached ``A_a[e,i,q] B_b[e,j,q] dx[e,q]`` as ``(ne, nloc*nloc, nq)``, a, b in
        {-1 (value), 0..dim-1 (derivative)}; ``None`` above the memory cap."""
        key = (a, b)
        if key not in self._tables:
            used = sum(t.nbytes for t in self._tables.values() if t is not None)
            need = self.ne * self.nloc * self.nloc * self.nq * 8
            if used + need > self.TABLE_BYTES:
                self._tables[key] = None
            else:
                A = self.phi if a < 0 else self.dphi[a]
                B = self.phi if b < 0 else self.dphi[b]
                t = A[:, :, None, :] * B[:, None, :, :] * self.dx[:, None, None, :]
                self._tables[key] = t.reshape(self.ne, self.nloc * self.nloc, self.nq)
        return self._tables[key]

    def _factorized_term(self, a, b, c):
        """The term from the factorized basis as ``(ne, nloc, nloc)``, or None where it
        does not factorize (a view of :meth:`_factorized_term_T`)."""
        t = self._factorized_term_T(a, b, (c * self.dx).T) if self.factorized else None
        return None if t is None else t.transpose(2, 0, 1)

    def _factorized_term_T(self, a, b, cwT):
        """:meth:`_factorized_term` with the element index last, ``(nloc, nloc, ne)``
        (``cwT``: coefficient times weights, ``(nq, ne)``); None where it does not
        factorize."""
        va, vb = a < 0, b < 0
        if (va or vb) and self._phi0 is None:
            return None
        if (not va or not vb) and self._dphi0 is None:
            return self._separable_term_T(a, b, cwT)
        n = self.nloc
        if va and vb:
            return (self._PP.T @ cwT).reshape(n, n, self.ne)
        if va:  # value test, gradient trial
            return (self._PT.T @ cwT)[:, None, :] * self._dphi0_T[b][None, :, :]
        if vb:  # gradient test, value trial
            return self._dphi0_T[a][:, None, :] * (self._PT.T @ cwT)[None, :, :]
        w = cwT.sum(axis=0)
        return (self._dphi0_T[a] * w)[:, None, :] * self._dphi0_T[b][None, :, :]

    def _ref_table(self, a, b):
        """The reference element's ``A_a[i, q] B_b[j, q]`` as ``(nloc * nloc, nq)`` (``a``,
        ``b`` as in :meth:`_table`; gradients of the separable case, ``_G0``)."""
        key = (a, b)
        if key not in self._ref_tables:
            A = self._phi0 if a < 0 else self._G0[a]
            B = self._phi0 if b < 0 else self._G0[b]
            self._ref_tables[key] = np.ascontiguousarray(
                (A[:, None, :] * B[None, :, :]).reshape(self.nloc * self.nloc, self.nq))
        return self._ref_tables[key]

    def _scale(self, a, b):
        """The elements' factor of the reference table ``(a, b)`` (separable case)."""
        return (self._gscale[a] if a >= 0 else 1.0) * (self._gscale[b] if b >= 0 else 1.0)

    def _separable_term_T(self, a, b, cwT):
        """:meth:`_factorized_term_T` where the gradients are the reference element's
        scaled per element (``_gscale``): one product with the reference table
        ``A_a[i, q] B_b[j, q]`` and the elements' scale factors; None elsewhere."""
        if self._gscale is None:
            return None
        n = self.nloc
        return (self._ref_table(a, b) @ cwT).reshape(n, n, self.ne) * self._scale(a, b)

    def _separable_locals(self, terms):
        """All terms at once in the separable case: one product of the reference tables
        side by side with the coefficients (times weights and scale factors) stacked,
        ``(nloc, nloc, ne)``."""
        dxT = self.dx.T
        tables = [self._ref_table(a, b) for a, b, _ in terms]
        coefs = np.empty((len(terms) * self.nq, self.ne))
        for k, (a, b, coef) in enumerate(terms):
            c = coefs[k * self.nq:(k + 1) * self.nq]
            np.multiply(np.broadcast_to(coef, self.dx.shape).T, dxT, out=c)
            if a >= 0 or b >= 0:
                c *= self._scale(a, b)
        n = self.nloc
        return (np.concatenate(tables, axis=1) @ coefs).reshape(n, n, self.ne)

    def _terms(self, mass, advection, diffusion, test_gradient):
        """The ``(a, b, coef)`` terms of :meth:`local_matrices` (identically zero
        components skipped)."""
        out = []
        if test_gradient is not None:
            out += [(d, -1, test_gradient[d]) for d in range(self.dim)
                    if np.any(test_gradient[d])]
        if mass is not None:
            out.append((-1, -1, mass))
        if advection is not None:
            out += [(-1, d, advection[d]) for d in range(self.dim) if np.any(advection[d])]
        if diffusion is not None:
            D = np.asarray(diffusion)
            if D.ndim <= 2:  # scalar or (ne, nq): isotropic
                out += [(d, d, D) for d in range(self.dim)]
            else:  # (dim, dim, ne, nq); identically zero entries are skipped
                out += [(a, b_, D[a, b_]) for a in range(self.dim) for b_ in range(self.dim)
                        if np.any(D[a, b_])]
        return out

    def _local_T(self, terms):
        """Element matrices ``(nloc, nloc, ne)`` if every term factorizes, else None."""
        if not self.factorized or self._phi0 is None:
            return None
        if self._dphi0 is None and any(a >= 0 or b >= 0 for a, b, _ in terms):
            return None if self._gscale is None else self._separable_locals(terms)
        loc = np.zeros((self.nloc, self.nloc, self.ne))
        dxT = self.dx.T
        for a, b, coef in terms:
            c = np.broadcast_to(coef, self.dx.shape).T
            loc += self._factorized_term_T(a, b, c * dxT)
        return loc

    def _term(self, a, b, coef):
        """Element matrices of one term with coefficient ``coef`` (ne, nq)."""
        c = np.broadcast_to(coef, self.dx.shape)
        fast = self._factorized_term(a, b, c)
        if fast is not None:
            return fast
        t = self._table(a, b)
        if t is not None:
            return np.einsum("ekq,eq->ek", t, c).reshape(self.ne, self.nloc, self.nloc)
        A = self.phi if a < 0 else self.dphi[a]
        Bt = self.phi_t if b < 0 else self.dphi_t[b]
        return (A * (c * self.dx)[:, None, :]) @ Bt

    def local_matrices(self, mass=None, advection=None, diffusion=None, test_gradient=None):
        r"""Element matrices ``(ne, nloc, nloc)`` (test index first).

        ``test_gradient``: ``(dim, ne, nq)`` coefficient ``g`` of
        :math:`\int (\mathbf g\cdot\nabla\phi_i)\,\phi_j` (test gradient, trial value).
        """
        loc, transposed = self._locals(self._terms(mass, advection, diffusion, test_gradient))
        return np.ascontiguousarray(loc.transpose(2, 0, 1)) if transposed else loc

    def _locals(self, terms):
        """``(element matrices, transposed)``: ``(nloc, nloc, ne)`` from the factorized
        basis when every term factorizes (``transposed``), else ``(ne, nloc, nloc)``."""
        locT = self._local_T(terms)
        if locT is not None:
            return locT, True
        loc = np.zeros((self.ne, self.nloc, self.nloc))
        for a, b, coef in terms:
            loc += self._term(a, b, coef)
        return loc, False

    def matrix(self, mass=None, advection=None, diffusion=None,
               test_gradient=None) -> sp.csr_matrix:
        r"""Assemble :math:`M + C + K` (see the module docstring) as CSR.

        ``mass``: ``(ne, nq)`` or scalar; ``advection``: ``(dim, ne, nq)``;
        ``diffusion``: scalar, ``(ne, nq)`` (isotropic) or ``(dim, dim, ne, nq)``;
        ``test_gradient``: ``(dim, ne, nq)``, the term
        :math:`\int (\mathbf g\cdot\nabla\phi_i)\phi_j`.
        """
        return sp.csr_matrix((self.matrix_data(mass, advection, diffusion, test_gradient),
                              self._indices.copy(), self._indptr.copy()),
                             shape=(self.N, self.N))

    def matrix_data(self, mass=None, advection=None, diffusion=None,
                    test_gradient=None) -> np.ndarray:
        """The CSR data array of :meth:`matrix` (in the shared :attr:`pattern`): matrices
        of one assembler combine entry by entry, and a column scaling is
        ``data * d[pattern[1]]``."""
        loc, transposed = self._locals(self._terms(mass, advection, diffusion,
                                                    test_gradient))
        return self._scatter(transposed) @ loc.ravel()

    def _scatter(self, transposed: bool) -> sp.csr_matrix:
        """The sum of the element matrices' entries into the pattern's data as a sparse
        matrix (pattern entries x element entries, ones), built on first use: its
        product runs at 1.8x the speed of ``np.bincount`` over the same positions
        (measured 40 against 70 ms for the 9.2 million entries of 144 000 Q1 hexahedra)
        and adds in the same order, so the result is the same to the last bit."""
        key = "_scatter_T" if transposed else "_scatter_E"
        S = getattr(self, key, None)
        if S is None:
            pos = self._pos
            if transposed:  # element entries (nloc, nloc, ne) instead of (ne, nloc, nloc)
                pos = pos.reshape(self.ne, self.nloc, self.nloc).transpose(1, 2, 0).ravel()
            itype = np.int32 if pos.size < 2**31 else np.int64
            order = np.argsort(pos, kind="stable").astype(itype)
            indptr = np.concatenate([[0], np.cumsum(np.bincount(pos, minlength=self.nnz))])
            S = sp.csr_matrix((np.ones(pos.size), order, indptr.astype(itype)),
                              shape=(self.nnz, pos.size))
            setattr(self, key, S)
        return S

    def from_local(self, loc) -> sp.csr_matrix:
        """Scatter element matrices ``(ne, nloc, nloc)`` into the CSR pattern."""
        data = self._scatter(False) @ np.asarray(loc).ravel()
        return sp.csr_matrix((data, self._indices.copy(), self._indptr.copy()),
                             shape=(self.N, self.N))


class GroupedTrial:
    r"""Matrices :math:`\sum_k A_k\,\mathrm{diag}(w_k)\,S` of an :class:`Assembler`'s
    forms, assembled from the element matrices: the trial functions scaled per dof
    (:math:`w_k`) and summed over groups of dofs (:math:`S_{jg} = 1` where ``group[j] =
    g``), e.g. the dofs of one column of a layer: the derivative of a residual with
    respect to a field given per column (the thickness) through nodal factors (the
    velocity's :math:`h^{3/2}`).

    The sum over each group happens in the scatter (the pattern is ``N x count``), so
    neither the ``N x N`` matrices nor their products with :math:`S` are formed:
    :meth:`locals` gives a form's element matrices, ``(nloc, nloc, ne)`` (test, trial,
    element), :meth:`weights` a nodal field as factors of the trial index, and
    :meth:`matrix` scatters their combination.  Tested against the products of the
    assembled matrices."""

    def __init__(self, asm: Assembler, group, count: int):
        group = np.asarray(group)
        if group.shape != (asm.N,) or group.min() < 0 or group.max() >= count:
            raise ValueError(f"group must send each of the {asm.N} dofs to one of {count}")
        self.asm, self.count = asm, int(count)
        self._trial = np.ascontiguousarray(asm.dofs.T)  # (nloc, ne): the trial dof
        rows = np.broadcast_to(asm.dofs.T[:, None, :], (asm.nloc, asm.nloc, asm.ne)).ravel()
        cols = np.broadcast_to(group[asm.dofs.T][None, :, :],
                               (asm.nloc, asm.nloc, asm.ne)).ravel()
        keys = rows.astype(np.int64) * self.count + cols
        ukeys, pos = np.unique(keys, return_inverse=True)
        pos = pos.ravel()
        self.nnz = ukeys.size
        self._indices = (ukeys % self.count).astype(np.int32)
        self._indptr = np.concatenate(
            [[0], np.cumsum(np.bincount(ukeys // self.count, minlength=asm.N))]).astype(np.int32)
        itype = np.int32 if pos.size < 2**31 else np.int64
        indptr = np.concatenate([[0], np.cumsum(np.bincount(pos, minlength=self.nnz))])
        self._scatter = sp.csr_matrix((np.ones(pos.size), np.argsort(pos, kind="stable")
                                       .astype(itype), indptr.astype(itype)),
                                      shape=(self.nnz, pos.size))

    def locals(self, mass=None, advection=None, diffusion=None,
               test_gradient=None) -> np.ndarray:
        """The element matrices of a form (the arguments of :meth:`Assembler.matrix`),
        ``(nloc, nloc, ne)``."""
        asm = self.asm
        loc, transposed = asm._locals(asm._terms(mass, advection, diffusion, test_gradient))
        return loc if transposed else np.ascontiguousarray(loc.transpose(1, 2, 0))

    def weights(self, w) -> np.ndarray:
        """A nodal field ``w`` (one value per dof) as factors of the element matrices'
        trial index, ``(1, nloc, ne)``."""
        return np.asarray(w)[self._trial][None]

    def assembled(self, loc) -> sp.csr_matrix:
        """The assembler's ``N x N`` matrix of element matrices ``loc`` (from
        :meth:`locals`, unscaled): the form without the sum over the groups."""
        asm = self.asm
        return sp.csr_matrix((asm._scatter(True) @ np.asarray(loc).ravel(),
                              asm._indices.copy(), asm._indptr.copy()), shape=(asm.N, asm.N))

    def matrix(self, loc) -> sp.csr_matrix:
        """The ``N x count`` matrix of element matrices ``loc`` (``(nloc, nloc, ne)``,
        their trial functions already scaled), summed over each group."""
        data = self._scatter @ np.asarray(loc).ravel()
        return sp.csr_matrix((data, self._indices.copy(), self._indptr.copy()),
                             shape=(self.asm.N, self.count))
