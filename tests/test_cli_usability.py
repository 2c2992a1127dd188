"""The command line as people expect it: --version, keys KIND in TOML syntax with a
description of every key, new KIND [FILE], reproduce --help with the figure ids, the
progress bar at its end."""

import pytest

from pft_fem import __version__
from pft_fem.app.registry import KINDS, SCHEMAS
from pft_fem.app.runner import load_case
from pft_fem.app.schema import TOP
from pft_fem.cli import ProgressBar, main

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"pft_fem {__version__}"


def test_every_key_has_a_description():
    missing = [k for k, s in TOP.items() if not s.doc]
    missing += [(kind, sec, k) for kind, secs in SCHEMAS.items() for sec, keys in secs.items()
                for k, spec in keys.items() if not spec.doc]
    assert not missing


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_keys_of_a_kind_are_toml_that_set_takes(kind, capsys, tmp_path):
    assert main(["keys", kind]) == 0
    text = capsys.readouterr().out
    data = tomllib.loads(text)  # the listing itself is TOML
    assert data["kind"] == kind
    for sec, keys in SCHEMAS[kind].items():
        for k, spec in keys.items():
            if k in data.get(sec, {}):
                assert data[sec][k] == spec.default or list(data[sec][k]) == list(spec.default)
            else:  # a key without a value is listed as a comment
                assert f"# {k}: " in text, (sec, k)
            if spec.type == "choice":
                line = next(x for x in text.splitlines() if x.strip().startswith(
                    (f"{k} =", f"# {k}:")) and "one of" in x)
                assert all(repr(c).strip("'") in line for c in spec.choices), line
    # a printed default is what --set accepts, e.g. the booleans
    if kind == "avalanche":
        assert "stop_when_stationary = true" in text
        case = tmp_path / "c.toml"
        case.write_text('kind = "avalanche"\n[avalanche]\nslope = 0.633\n')
        load_case(case, ["wave.stop_when_stationary=true", 'time.scheme="bdf2"'])


def test_keys_section_and_unknown_kind(capsys):
    assert main(["keys", "avalanche", "wave"]) == 0
    out = capsys.readouterr().out
    assert "[wave]" in out and "[time]" not in out
    assert main(["keys", "avalanch"]) == 2
    assert "did you mean 'avalanche'" in capsys.readouterr().err


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_new_writes_a_commented_template_that_loads(kind, tmp_path, capsys):
    path = tmp_path / f"{kind}.toml"
    assert main(["new", kind, str(path)]) == 0
    text = path.read_text()
    assert text.startswith("# A template case") and f'kind = "{kind}"' in text
    data = tomllib.loads(text)
    assert data["kind"] == kind
    if kind in ("sweep", "calibrate"):  # they name a file the user gives
        assert main(["run", str(path), "-q"]) == 2
        assert "not found" in capsys.readouterr().err
    else:
        load_case(path)  # valid as written
    assert main(["new", kind, str(path)]) == 2  # never overwrites
    assert "exists" in capsys.readouterr().err


def test_new_to_stdout(capsys):
    assert main(["new", "steady"]) == 0
    assert tomllib.loads(capsys.readouterr().out)["steady"]["slope"] == 0.633


def test_reproduce_help_lists_the_figure_ids(capsys):
    with pytest.raises(SystemExit):
        main(["reproduce", "--help"])
    out = capsys.readouterr().out
    for fid in ("fig6", "fig7", "fig8", "fig9", "fig10b_mu2", "fig10b_mu05", "fig11"):
        assert f"  {fid} " in out


class _FakeTqdm:
    def __init__(self):
        self.n, self.total, self.postfix = 0, 0, ""

    def set_postfix_str(self, s, refresh=True):
        self.postfix = s

    def refresh(self):
        pass

    def close(self):
        pass


def test_progress_bar_ends_at_100_or_says_why():
    bar = ProgressBar(True)
    bar.bar = _FakeTqdm()
    bar.bar.total, bar.bar.n = 1000.0, 999.9999999999
    bar.finish("end time reached")
    assert bar.bar.n == 1000.0  # a float short of the end is the end
    bar.bar.n = 770.0
    bar.finish("stationary")
    assert bar.bar.n == 770.0 and bar.bar.postfix == "stopped: stationary"


def test_progress_bar_of_a_stationary_run(tmp_path, capsys):
    from pft_fem.cli import short_status

    assert short_status("stationary on its own deposit (deposit - bed = +0.3): a wave of "
                         "the periodic domain") == "stationary on its own deposit"
    assert short_status("arrested: no moving layer left") == "arrested"
