"""The application layer: case files, case kinds, sweeps, ``pft reproduce``.

``import pft_fem`` does not load it; the command line (:mod:`pft_fem.cli`) does.
"""
