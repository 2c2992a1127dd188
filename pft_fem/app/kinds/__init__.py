"""Case kinds, one module each (see :mod:`pft_fem.app.registry`)."""
