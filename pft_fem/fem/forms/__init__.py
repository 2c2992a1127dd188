"""Weak forms as pure pointwise coefficient functions (residual beside Jacobian).

:mod:`.steady` holds the 1-D steady order-parameter equation, :mod:`.avalanche`
the 2-D (x, s) order-parameter equation on the moving domain and the
thickness equation.  Forms never assemble; they return the coefficient arrays,
at quadrature points, that :class:`~pft_fem.fem.assembly.Assembler` (or the
1-D Fourier assembly of the dispersion analysis) integrates.
"""
