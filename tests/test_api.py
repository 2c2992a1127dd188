"""The public names of the issue are importable from the package itself."""

import pytest

import pft_fem

PUBLIC = ["Material", "Scales", "delta_stop", "delta_start", "h_start", "h_stop",
          "h_stop_quadrature", "h_stop_continuation", "steady_profile", "SteadyProfile",
          "flow_rule", "FlowRule", "ConvergenceError", "NoFlowError", "calibrate",
          "CalibrationResult", "load_dataset", "DataError", "slope_from_angle",
          "angle_from_slope", "laws"]


def test_public_names_are_exported():
    for name in PUBLIC:
        assert hasattr(pft_fem, name), name
        assert name in pft_fem.__all__, name


def test_top_level_h_stop_is_the_quadrature_and_the_continuation():
    m = pft_fem.Material()
    a = pft_fem.h_stop(0.7, m)
    b = pft_fem.h_stop(0.7, m, method="continuation")
    assert abs(a / b - 1) < 1e-6
    assert a == pft_fem.h_stop_quadrature(0.7, m)


def test_blas_threads_limited_and_restored(monkeypatch):
    from threadpoolctl import threadpool_info

    from pft_fem.threads import limit_blas_threads

    def blas():
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    before = blas()
    lim = limit_blas_threads()
    assert all(n == 1 for n in blas())
    lim.restore_original_limits()
    assert blas() == before
    monkeypatch.setenv("PFT_BLAS_THREADS", "0")
    assert limit_blas_threads() is None and blas() == before
    monkeypatch.setenv("PFT_BLAS_THREADS", "two")
    with pytest.raises(ValueError, match="PFT_BLAS_THREADS"):
        limit_blas_threads()


def test_allocator_setting(monkeypatch):
    import platform

    from pft_fem.threads import keep_freed_memory

    glibc = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"
    assert keep_freed_memory() is glibc
    monkeypatch.setenv("PFT_MALLOC_TUNE", "0")
    assert keep_freed_memory() is False
    monkeypatch.setenv("PFT_MALLOC_TUNE", "yes")
    with pytest.raises(ValueError, match="PFT_MALLOC_TUNE = 'yes'"):
        keep_freed_memory()


def test_bad_blas_threads_variable_is_a_clear_cli_error(monkeypatch, capsys):
    from pft_fem.cli import main

    monkeypatch.setenv("PFT_BLAS_THREADS", "two")
    assert main(["keys"]) == 2
    assert "PFT_BLAS_THREADS" in capsys.readouterr().err
