"""Command-line interface: ``pft run CASE.toml`` and friends.

Only this module prints or exits.  Exit codes: 0 done; 2 bad input (case-file
errors, parameters out of range, bad data files, depths below ``h_stop``: one
clear message); 1 a solver that stopped (a Newton failure, NaN, a collapsing
mesh: its diagnosis); anything else is a bug and shows its traceback.
"""

from __future__ import annotations

import argparse
import errno
import sys
from pathlib import Path

from . import __version__

__all__ = ["main"]


_UNITS = {"avalanche": "time units", "sweep": "points"}  # progress units by case kind


class _Bar:
    """tqdm progress bar driven by ``progress(done, total, note)`` callbacks."""

    def __init__(self, enabled: bool, unit: str = "items"):
        self.enabled = enabled
        self.bar = None
        self.unit = unit

    def restart(self, kind):
        """Close the current bar; the next one counts in the units of ``kind``."""
        self.close()
        self.bar = None
        self.unit = _UNITS.get(kind, "items")

    def __call__(self, done, total, note="", **extra):
        if not self.enabled:
            return
        if self.bar is None:
            from tqdm import tqdm

            fmt = ("{l_bar}{bar}| {n:.5g}/{total:.5g} " + self.unit
                   + " [{elapsed}<{remaining}{postfix}]")
            self.bar = tqdm(total=total, file=sys.stderr, dynamic_ncols=True, leave=True,
                            bar_format=fmt)
        self.bar.total = total
        self.bar.n = done
        if note:
            self.bar.set_postfix_str(str(note), refresh=False)
        self.bar.refresh()

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _cmd_run(args) -> int:
    from .app.runner import load_case, run_case

    case = load_case(args.case, overrides=args.set or [])
    bar = _Bar(not args.quiet, unit=_UNITS.get(case.kind, "items"))
    options = {"resume": bool(getattr(args, "resume", False)),
               "overwrite": bool(getattr(args, "overwrite", False)),
               "scheduler": getattr(args, "scheduler", None),
               "workers": getattr(args, "workers", None)}
    try:
        res = run_case(case, Path(args.out) if args.out else None, progress=bar, **options)
    finally:
        bar.close()
    for line in res.lines:
        print(line)
    print(f"outputs in {res.output_dir}:")
    for f in res.files:
        print(f"  {f}")
    return 0


def _cmd_calibrate(args) -> int:
    from .app.runner import load_case
    from .app.schema import CaseError

    case = load_case(args.case, overrides=args.set or [])
    if case.kind != "calibrate":
        raise CaseError(f"{args.case}: pft calibrate needs a case of kind 'calibrate', this one "
                        f"is {case.kind!r} (use pft run)")
    args.resume = False
    return _cmd_run(args)


def reproduce_folder(out, quick: bool) -> str:
    """The output folder of ``pft reproduce``: ``--out``, or one for the full and one
    for the quick settings (a quick run never lands among the full one's outputs)."""
    return out or ("out/reproduction-quick" if quick else "out/reproduction")


def _cmd_reproduce(args) -> int:
    from .app.reproduce import reproduce

    bar = _Bar(not args.quiet)
    try:
        out = reproduce_folder(args.out, args.quick)
        results, summary = reproduce(out, quick=args.quick, only=args.only, progress=bar,
                                     log=lambda m: print(m, flush=True),
                                     overwrite=args.overwrite)
    finally:
        bar.close()
    for f, res, _ in results:
        print(f"{f['id']}: outputs in {res.output_dir}")
    print(f"summary: {summary}")
    return 0


def _cmd_cases(args) -> int:
    from .app.registry import SCHEMAS

    for kind, sections in sorted(SCHEMAS.items()):
        print(f"kind = {kind!r}")
        for sec, keys in sections.items():
            print(f"  [{sec}]")
            for k, spec in keys.items():
                d = "" if spec.required else f" = {spec.default!r}"
                print(f"    {k} ({spec.type}){d}  {spec.doc}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pft", description="pft_fem: partial fluidization theory "
                                "of dense granular flows, by finite elements")
    p.add_argument("--version", action="version", version=f"pft_fem {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a case file")
    r.add_argument("case", help="case file (TOML)")
    r.add_argument("--out", help="output folder (default: the case's 'output' or out/<stem>)")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a case parameter (value in TOML syntax); repeatable")
    r.add_argument("--resume", action="store_true",
                   help="continue the run in the output folder (from its last checkpoint; "
                        "kinds without checkpoints run again); the case must be the same")
    r.add_argument("--overwrite", action="store_true",
                   help="replace the run in the output folder (its files are removed first)")
    r.add_argument("--scheduler", metavar="ADDRESS",
                   help="sweeps: run the points on this Dask distributed scheduler")
    r.add_argument("--workers", type=int, help="sweeps: local worker processes (default: cores)")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_run)
    cal = sub.add_parser("calibrate", help="fit material parameters (a case of kind 'calibrate')")
    cal.add_argument("case", help="calibration case file (TOML)")
    cal.add_argument("--out", help="output folder")
    cal.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE")
    cal.add_argument("--overwrite", action="store_true",
                     help="replace the run in the output folder (its files are removed first)")
    cal.add_argument("-q", "--quiet", action="store_true")
    cal.set_defaults(func=_cmd_calibrate)
    rp = sub.add_parser("reproduce", help="regenerate the paper's figures (cases/paper)")
    rp.add_argument("--out", help="output folder (default out/reproduction, with --quick "
                                  "out/reproduction-quick)")
    rp.add_argument("--quick", action="store_true",
                    help="short smoke-test settings instead of the full cases")
    rp.add_argument("--only", nargs="+", metavar="ID", help="only these figure ids")
    rp.add_argument("--overwrite", action="store_true",
                    help="run every figure again from the start (default: continue)")
    rp.add_argument("-q", "--quiet", action="store_true")
    rp.set_defaults(func=_cmd_reproduce)
    c = sub.add_parser("keys", help="list the case-file kinds, sections and keys")
    c.set_defaults(func=_cmd_cases)
    return p


_ENVIRONMENT = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM}


def _one_line(e, limit=2000) -> str:
    """The message of ``e`` on one line, at most ``limit`` characters."""
    text = " ".join(str(e).split("\n"))
    return text if len(text) <= limit else text[: limit - 3] + "..."


def main(argv=None) -> int:
    import os

    from .app.schema import CaseError
    from .avalanche.stepper import SolverStop
    from .calibration import DataError
    from .io import OutputError, describe_os_error
    from .nonlinear import ConvergenceError
    from .params import ParameterError
    from .steady.stability import NoFlowError
    from .threads import keep_freed_memory, limit_blas_threads

    parser = build_parser()
    args = parser.parse_args(argv)

    def run():
        limit_blas_threads()
        keep_freed_memory()
        return args.func(args)

    if os.environ.get("PFT_DEBUG"):
        return run()
    try:
        return run()
    except (CaseError, NoFlowError, ParameterError, DataError, OutputError) as e:  # the input
        print(f"pft: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:
        if e.errno not in _ENVIRONMENT:
            raise
        print(f"pft: error: {describe_os_error(e, e.filename or '?')}", file=sys.stderr)
        return 2
    except (ConvergenceError, SolverStop) as e:
        res = getattr(e, "result", None)
        if res is not None:
            for line in res.lines:
                print(line)
        print(f"pft: solver failed: {_one_line(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("pft: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into a closed reader (e.g. head)
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
