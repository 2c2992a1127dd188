"""The benchmarks that ``python benchmarks/run.py`` runs: one module each, with ``NAME``,
``DESCRIPTION``, ``FIGURES`` and ``run(quick)`` (see ``benchmarks/benchlib.py``)."""
