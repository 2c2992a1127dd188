"""The one owner of wave and state files: a written wave reads back the same, a file
of another kind or a newer version is refused, and bad contents are refused by name."""

import numpy as np
import pytest

from pft_fem.travelling.wavefile import (
    FORMATS,
    VERSION,
    WaveFileError,
    load_wave,
    save_state,
    save_wave,
)

pytestmark = pytest.mark.fast


def _wave(ncol=5, nlev=3):
    x = np.linspace(0.0, 40.0, ncol)
    s = np.linspace(0.0, 1.0, nlev)
    rng = np.random.default_rng(1)
    return {"rho": rng.uniform(0.3, 1.0, ncol * nlev), "h": 6.0 + rng.uniform(0, 2, ncol),
            "speed": 1.85, "h_bed": 5.93, "x_col": x, "s_lev": s}


def test_a_wave_reads_back_what_was_written(tmp_path):
    w = _wave()
    path = save_wave(tmp_path / "wave.npz", w, parameter=0.633, dp_ds=-1.0)
    got = load_wave(path, need=("speed", "h_bed", "grid"), kind="wave")
    assert (got.kind, got.version) == ("wave", VERSION)
    for k in ("rho", "h", "x_col", "s_lev"):
        np.testing.assert_array_equal(getattr(got, k), w[k])
    assert (got.speed, got.h_bed) == (w["speed"], w["h_bed"])
    assert float(got.extra["parameter"]) == 0.633 and float(got.extra["dp_ds"]) == -1.0
    assert not list(tmp_path.glob(".pft-tmp.*"))  # written whole


def test_a_state_reads_back_and_is_not_a_wave(tmp_path):
    w = _wave()
    path = save_state(tmp_path / "final_state.npz", 12.5, w["rho"], w["h"])
    got = load_wave(path, need=("t",))
    assert got.kind == "state" and got.t == 12.5 and got.speed is None
    with pytest.raises(WaveFileError, match="is a state file .* a wave file"):
        load_wave(path, kind="wave")
    with pytest.raises(WaveFileError, match="holds no speed"):
        load_wave(path, need=("speed",))


def test_a_file_written_before_the_format_marker_is_read_as_version_0(tmp_path):
    w = _wave()
    np.savez(tmp_path / "old.npz", **w)
    got = load_wave(tmp_path / "old.npz", need=("speed", "h_bed", "grid"))
    assert (got.kind, got.version) == ("wave", 0)
    np.testing.assert_array_equal(got.rho, w["rho"])


def _bad(tmp_path, **change):
    arrays = {"format": np.array(FORMATS["wave"]), "version": np.array(VERSION), **_wave()}
    arrays.update(change)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    np.savez(tmp_path / "bad.npz", **arrays)
    return tmp_path / "bad.npz"


@pytest.mark.parametrize("change, message", [
    ({"format": np.array("pft_fem.checkpoint")}, "is a 'pft_fem.checkpoint' file"),
    ({"version": np.array(VERSION + 1)}, f"version {VERSION + 1}; this pft_fem reads"),
    ({"version": None}, "names its format .* but no version"),
    ({"rho": None}, "holds no rho"),
    ({"h": np.full(5, np.nan)}, "h holds NaN"),
    ({"h": -np.ones(5)}, "h must be positive"),
    ({"h_bed": np.array(-1.0)}, "h_bed = -1 is negative"),
    ({"speed": np.array(np.inf)}, "speed is inf"),
    ({"speed": np.ones(3)}, "speed must be one number"),
    ({"s_lev": np.array([0.0, 0.5, 1.5])}, "s_lev must increase from 0 to 1"),
    ({"s_lev": np.array([0.0, 0.7, 0.5, 1.0])}, "s_lev must increase"),
    ({"x_col": np.array([0.0, 10, 5, 30, 40])}, "x_col must increase"),
    ({"x_col": np.array([0.0]), "h": np.array([6.0]), "rho": np.ones(3)},
     "1 column positions for 1 columns"),
    ({"rho": np.ones(7)}, "7 values of rho for 5 columns"),
    ({"rho": np.array([["a", "b"]])}, "rho is not an array of numbers"),
    ({"rho": np.full(15, -3.0)}, r"rho runs from -3 to -3, outside \(-0.5, 1.5\)"),
    ({"rho": np.r_[np.full(14, 0.5), 1.5]}, "rho runs from 0.5 to 1.5, outside"),
    ({"rho": np.full(15, 0.5 + 5j)}, "rho holds complex numbers"),
])
def test_bad_contents_are_refused_by_name(tmp_path, change, message):
    with pytest.raises(WaveFileError, match=message) as e:
        load_wave(_bad(tmp_path, **change))
    assert "bad.npz" in str(e.value)


@pytest.mark.parametrize("content, message", [
    (b"", "is not an .npz file"), (b"x,h\n1,2\n", "is not an .npz file"),
    (b"\x93NUMPY\x01\x00", "is not an .npz file"), (b"PK\x03\x04truncated", "unreadable")])
def test_a_file_that_is_no_npz_is_refused(tmp_path, content, message):
    (tmp_path / "w.npz").write_bytes(content)
    with pytest.raises(WaveFileError, match=message):
        load_wave(tmp_path / "w.npz")


def test_a_missing_file_or_a_folder_is_refused(tmp_path):
    for p in (tmp_path / "none.npz", tmp_path):
        with pytest.raises(WaveFileError, match="does not exist or is not a file"):
            load_wave(p)


def test_a_state_of_one_column_is_refused(tmp_path):
    np.savez(tmp_path / "s.npz", t=1.0, rho=np.ones(3), h=np.ones(1))
    with pytest.raises(WaveFileError, match="at least 2"):
        load_wave(tmp_path / "s.npz")


def test_a_travelling_wave_run_writes_a_file_load_wave_reads():
    """The shipped start wave (written by the travelling_wave kind) loads with every
    entry a wave start needs."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "cases/waves/travelling_wave_32deg_M130.npz"
    w = load_wave(path, need=("speed", "h_bed", "grid"), kind="wave")
    assert w.rho.size == w.x_col.size * w.s_lev.size and 0.5 < w.speed < 3
