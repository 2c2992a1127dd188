"""Helpers of the tests that drive the CLI: a run of ``pft`` in-process with its exit
code and output, the one-clear-line rule of an input error, the input files of a test,
and a few-second ``solitary_small`` run."""

from pft_fem.cli import main

# a solitary_small run of a few seconds (--set overrides)
QUICK = ["--set", "avalanche.L=30", "--set", "avalanche.Nx=60", "--set", "avalanche.Nz=6",
         "--set", "bump.center=8", "--set", "bump.width=4", "--set", "time.t_end=2",
         "--set", "output.interval=0.5", "--set", "output.plots=false",
         "--set", "checkpoint.every=1", "--set", "output.vtu_every=1"]


def cli(args, capsys):
    """``(exit code, stdout, stderr)`` of ``pft ARGS``."""
    rc = main(args)
    out, err = capsys.readouterr()
    return rc, out, err


def make_files(tmp, files):
    """Write ``{name: content}`` under ``tmp`` (``None``: a folder; bytes or text)."""
    for name, content in files.items():
        p = tmp / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if content is None:
            p.mkdir(exist_ok=True)
        elif isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content)


def one_clear_line(err, fragments):
    """``err`` is one message, without a traceback, holding every fragment."""
    assert "Traceback" not in err
    assert err.count("\n") == 1, err  # one message
    for f in fragments:
        assert f in err, err
