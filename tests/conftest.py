import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
# one BLAS thread per process (also for the CLI runs the tests start): on the 2-core CI
# machine two threads per solve only compete with each other and with those runs
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False,
                     help="also run tests marked slow")


# the fast tier (``pytest -m fast``, under a minute): the laws, the registry's machinery,
# the layers, the API, the CLI's errors, the docs' numbers and the stability diagram
FAST_MODULES = {"test_laws", "test_findings", "test_architecture", "test_api",
                "test_cli_usability", "test_docs", "test_stability"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module.__name__.rsplit(".", 1)[-1] in FAST_MODULES:
            item.add_marker(pytest.mark.fast)
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
