"""Solitary avalanches computed directly as travelling waves: the Newton solve,
continuation of their families and their spectral stability."""
