"""Figures of the results (matplotlib for curves, pyvista off screen for fields).

Only the application layer imports this package: ``import pft_fem`` loads no
plotting library.
"""
