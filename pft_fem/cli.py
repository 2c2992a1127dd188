"""Command-line interface: ``pft run CASE.toml`` and friends.

Only this module prints or exits.  Exit codes: 0 done; 2 bad input (case-file
errors, parameters out of range, bad data files, depths below ``h_stop``: one
clear message); 1 a solver that stopped (a Newton failure, NaN, a collapsing
mesh: its diagnosis); anything else is a bug and shows its traceback.
"""

from __future__ import annotations

import argparse
import errno
import os
import shlex
import sys
from pathlib import Path

from . import __version__

__all__ = ["main"]


_UNITS = {"avalanche": "time units", "sweep": "points"}  # progress units by case kind


class ProgressBar:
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

    def finish(self, status: str = ""):
        """End the bar at 100 %, or say why the run stopped before its end."""
        if self.bar is None:
            return
        if self.bar.total and self.bar.n < self.bar.total * (1 - 1e-9):
            self.bar.set_postfix_str(f"stopped: {short_status(status) or 'early'}",
                                     refresh=False)
        else:
            self.bar.n = self.bar.total
        self.bar.refresh()

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _path_limits(path: Path):
    """``(NAME_MAX, PATH_MAX)`` of the file system that would hold ``path`` (read at its
    nearest existing folder; 255 and 4096 where the system does not say)."""
    where = Path(os.path.abspath(path))
    for folder in (where, *where.parents):
        try:
            if folder.is_dir():
                return (os.pathconf(folder, "PC_NAME_MAX"), os.pathconf(folder, "PC_PATH_MAX"))
        except (OSError, ValueError):
            continue
    return 255, 4096


def check_path_length(path, what: str) -> Path:
    """``path`` (of the option ``what``, e.g. ``--out``), or a :class:`CaseError` when a
    name in it or the whole path is longer than the file system allows (the operating
    system would refuse it with ENAMETOOLONG at the first look)."""
    from .app.schema import CaseError

    path = Path(path)
    name_max, path_max = _path_limits(path)
    for part in path.parts:
        size = len(os.fsencode(part))
        if size > name_max:
            shown = part if len(part) <= 40 else part[:37] + "..."
            raise CaseError(f"{what}: the name {shown!r} in the path is {size} bytes long, more "
                            f"than the file system's limit of {name_max} bytes for a name: "
                            "choose a shorter name")
    size = len(os.fsencode(os.path.abspath(path)))
    if size >= path_max:
        raise CaseError(f"{what}: the path is {size} bytes long (as an absolute path), more "
                        f"than the system's limit of {path_max - 1} bytes: choose a shorter "
                        "path")
    return path


def check_workers(value) -> int:
    """``--workers``, checked as the ``[sweep] workers`` key is (its range), or a
    :class:`CaseError`."""
    from .app.registry import SCHEMAS
    from .app.schema import CaseError
    from .params import check

    spec = SCHEMAS["sweep"]["sweep"]["workers"]
    return check("--workers", value, spec, CaseError)


def _all_failed(res) -> str:
    """Why a run that ended must still exit with code 1 (a sweep whose every point
    failed), or ``""``."""
    s = res.summary if isinstance(res.summary, dict) else {}
    if res.kind == "sweep" and s.get("points") and s.get("failed") == s.get("points"):
        return (f"every point failed ({s['failed']} of {s['points']}; their errors are "
                f"in {res.output_dir / 'sweep.csv'}, [sweep] retry_failed = true runs them "
                "again)")
    return ""


def _cmd_run(args) -> int:
    from .app.provenance import check_recordable
    from .app.registry import SCHEMAS
    from .app.runner import load_case, run_case

    case = load_case(args.case, overrides=args.set or [])
    if args.out:
        check_path_length(args.out, "--out")
    if case.kind in SCHEMAS:
        check_recordable(case, SCHEMAS[case.kind])  # before the run claims its folder
    if getattr(args, "workers", None) is not None:
        check_workers(args.workers)
    bar = ProgressBar(not args.quiet, unit=_UNITS.get(case.kind, "items"))
    options = {"resume": bool(getattr(args, "resume", False)),
               "overwrite": bool(getattr(args, "overwrite", False)),
               "scheduler": getattr(args, "scheduler", None),
               "workers": getattr(args, "workers", None)}
    try:
        res = run_case(case, Path(args.out) if args.out else None, progress=bar,
                       command=args.command_line, **options)
        bar.finish(res.summary.get("status", "") if isinstance(res.summary, dict) else "")
    finally:
        bar.close()
    for line in res.lines:
        print(line)
    print(f"outputs in {res.output_dir}:")
    for f in res.files:
        print(f"  {f}")
    failed = _all_failed(res)
    if failed:
        print(f"pft: sweep failed: {failed}", file=sys.stderr)
        return 1
    return 0


def short_status(status) -> str:
    """The first clause of a run's status (``"stationary on its own deposit"``)."""
    text = str(status or "")
    for sep in (" (", ": ", "; "):
        text = text.split(sep, 1)[0]
    return text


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

    if args.check or args.record:
        return _cmd_check(args)
    bar = ProgressBar(not args.quiet)
    try:
        out = check_path_length(reproduce_folder(args.out, args.quick), "--out")
        results, summary = reproduce(out, quick=args.quick, only=args.only, progress=bar,
                                     log=lambda m: print(m, flush=True),
                                     overwrite=args.overwrite, manifest=args.manifest,
                                     command=args.command_line)
    finally:
        bar.close()
    for f, res, _ in results:
        print(f"{f['id']}: outputs in {res.output_dir}")
    print(f"summary: {summary}")
    return 0


def _cmd_check(args) -> int:
    from .app.reproduce import reproduce_check

    bar = ProgressBar(not args.quiet)
    try:
        checks, table = reproduce_check(
            check_path_length(reproduce_folder(args.out, args.quick), "--out"),
            quick=args.quick, only=args.only,
            manifest=args.manifest, registry_path=args.registry, run=not args.no_run,
            record=args.record, progress=bar, log=lambda m: print(m, flush=True),
            command=args.command_line)
    finally:
        bar.close()
    width = max(len(c.finding.id) for c in checks)
    for c in checks:
        status = "recorded" if args.record and c.measured is not None else \
            ("ok" if c.ok else "FAILED")
        print(f"{c.finding.id:<{width}}  {status:<8} {c.row()[3]:>14}  {c.message}")
    print(f"table: {table}")
    failed = [c for c in checks if not c.ok]
    if args.record:
        unread = [c for c in checks if c.measured is None]
        if unread:
            print(f"pft: could not read {len(unread)} finding(s): "
                  + "; ".join(f"{c.finding.id}: {c.message}" for c in unread), file=sys.stderr)
            return 1
        return 0
    if failed:
        print(f"pft: check failed: {len(failed)} of {len(checks)} finding(s) left their "
              "tolerance or could not be read: " + "; ".join(
                  f"{c.finding.id} ({c.message})" for c in failed), file=sys.stderr)
        return 1
    print(f"all {len(checks)} finding(s) within their tolerance")
    return 0


def _cmd_findings(args) -> int:
    from .app import findings as registry

    entries = registry.load_findings(args.registry)
    if args.render:
        for path in args.render:
            if registry.render_file(path, entries):
                print(f"{path}: generated blocks written again")
            else:
                print(f"{path}: up to date")
        return 0
    if args.topic:
        entries = [f for f in entries if f.topic == args.topic]
    if args.markdown:
        print(registry.findings_table(entries))
        return 0
    for f in entries:
        if f.table == "finding":
            print(f"{f.id} [{f.topic}] {f.verdict}\n  paper ({f.where}): {f.paper}\n"
                  f"  model: {f.shown('answer')}\n  why: {f.why}\n  command: "
                  f"{f.run_command}")
        else:
            print(f"{f.id} [{f.topic}] {f.title}: {f.shown()}\n  command: {f.run_command}")
    return 0


def _cmd_keys(args) -> int:
    from .app.registry import SCHEMAS
    from .app.schema import CaseError, suggest
    from .app.tomlout import key_line

    kinds = sorted(SCHEMAS)
    if args.kind is not None and args.kind not in SCHEMAS:
        raise CaseError(f"no kind {args.kind!r}{suggest(args.kind, kinds)}; valid kinds: "
                        f"{', '.join(kinds)}")
    for kind in [args.kind] if args.kind else kinds:
        sections = SCHEMAS[kind]
        if args.section is not None and args.section not in sections:
            raise CaseError(f"kind {kind!r} has no section [{args.section}]"
                            f"{suggest(args.section, sections)}; its sections: "
                            f"{', '.join(sections)}")
        print(f'kind = "{kind}"')
        for sec, keys in sections.items():
            if args.section is not None and sec != args.section:
                continue
            print(f"[{sec}]")
            for k, spec in keys.items():
                value = None if spec.required or spec.default is None else spec.default
                line = key_line(k, spec, value)
                if spec.required:
                    line = line.replace("# " + k + ": not set;", "# " + k + ": required;", 1)
                print("  " + line)
        print()
    print("# Defaults are in TOML syntax: override one with --set 'section.key=VALUE'.")
    return 0


def _cmd_new(args) -> int:
    from .app.registry import KINDS, SCHEMAS
    from .app.schema import CaseError, suggest
    from .app.templates import template_text, write_template

    if args.kind not in KINDS:
        raise CaseError(f"no kind {args.kind!r}{suggest(args.kind, KINDS)}; valid kinds: "
                        f"{', '.join(sorted(KINDS))}")
    from .app.tomlout import escape_undecodable

    text = template_text(args.kind, KINDS[args.kind], SCHEMAS[args.kind],
                         escape_undecodable(Path(args.file).name) if args.file else "case.toml")
    if not args.file:
        sys.stdout.write(text)
        return 0
    path = write_template(check_path_length(args.file, "pft new"), text)
    print(f"wrote {path}: a template case of kind {args.kind!r}; edit it, then "
          f"pft run {path}")
    return 0


def _figures_help() -> str:
    """The figure ids of the manifest, for ``pft reproduce --help``."""
    from .app.manifest import default_manifest, read_manifest
    from .app.schema import CaseError

    try:
        figs = read_manifest()
    except (CaseError, OSError, ValueError) as e:
        return f"figure ids: unknown here ({e})"
    rows = [f"  {f['id']:<12} {f.get('title', '')}" for f in figs]
    return "figure ids (for --only), from " + str(default_manifest()) + ":\n" + "\n".join(rows)


def _run_parsers(sub):
    r = sub.add_parser("run", help="run a case file",
                       description="Run a case file. The output folder gets the results, "
                                   "case.toml (the resolved case) and provenance.toml.")
    r.add_argument("case", help="case file (TOML)")
    r.add_argument("--out", help="output folder (default: the case's output_dir, else "
                                 "out/<case file stem>)")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help=_set_help())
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
    cal.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                     help=_set_help())
    cal.add_argument("--overwrite", action="store_true",
                     help="replace the run in the output folder (its files are removed first)")
    cal.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    cal.set_defaults(func=_cmd_calibrate)


def _other_parsers(sub):
    rp = sub.add_parser("reproduce", help="regenerate the paper's figures (cases/paper)",
                        epilog=_figures_help(),
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    rp.add_argument("--out", help="output folder (default out/reproduction, with --quick "
                                  "out/reproduction-quick)")
    rp.add_argument("--quick", action="store_true",
                    help="short smoke-test settings instead of the full cases")
    rp.add_argument("--only", nargs="+", metavar="ID", help="only these figure ids (below)")
    rp.add_argument("--overwrite", action="store_true",
                    help="run every figure again from the start (default: continue)")
    rp.add_argument("--manifest", help="figure manifest (default: cases/paper/manifest.toml)")
    rp.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    rp.add_argument("--check", action="store_true",
                    help="recompute every finding of the registry (cases/paper/findings.toml)"
                         " and fail, naming it, when one left its tolerance (with --quick: "
                         "the findings with a quick variant, on the short settings); --only "
                         "takes finding or figure ids")
    rp.add_argument("--no-run", action="store_true",
                    help="with --check: read the outputs already in the output folder")
    rp.add_argument("--record", action="store_true",
                    help="like --check, but write the measured values into the registry")
    rp.add_argument("--registry", help="findings registry (default: cases/paper/findings.toml)")
    rp.set_defaults(func=_cmd_reproduce)
    fd = sub.add_parser("findings", help="list what the model answers to the paper "
                                         "(cases/paper/findings.toml)",
                        description="The findings registry: the paper's statement, the "
                                    "model's answer, the verdict and the command of each.")
    fd.add_argument("--topic", choices=("steady", "dispersion", "solitary", "travelling",
                                        "joint_fit"), help="only this topic")
    fd.add_argument("--markdown", action="store_true", help="as a Markdown table")
    fd.add_argument("--render", nargs="+", metavar="FILE",
                    help="write the generated blocks (<!-- pft:... -->) of these files again")
    fd.add_argument("--registry", help="findings registry (default: cases/paper/findings.toml)")
    fd.set_defaults(func=_cmd_findings)
    k = sub.add_parser("keys", help="list the kinds, sections and keys of case files",
                       description="Every key with its default in TOML syntax, its type, "
                                   "range or options, and what it does.")
    k.add_argument("kind", nargs="?", help="only this kind")
    k.add_argument("section", nargs="?", help="only this section")
    k.set_defaults(func=_cmd_keys)
    n = sub.add_parser("new", help="write a commented template case of a kind",
                       description="Write a template case file of KIND: every key with its "
                                   "default and a comment, and example values where a key "
                                   "has none. Without FILE it goes to standard output.")
    n.add_argument("kind", help="case kind (pft keys lists them)")
    n.add_argument("file", nargs="?", help="file to write (never overwritten)")
    n.set_defaults(func=_cmd_new)


def _set_help() -> str:
    from .app.schema import SET_HELP

    return SET_HELP


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="pft", description="pft_fem: partial fluidization theory "
                                "of dense granular flows, by finite elements")
    p.add_argument("--version", action="version", version=f"pft_fem {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    _run_parsers(sub)
    _other_parsers(sub)
    return p


#: the arguments that name files: bytes that are not UTF-8 are allowed there (a file's
#: name may hold them; records of it write them escaped), not in the other arguments
_PATH_ARGUMENTS = {"case": "CASE", "out": "--out", "manifest": "--manifest",
                   "registry": "--registry", "render": "--render", "file": "FILE"}


def check_text_arguments(args):
    """A :class:`CaseError` naming the first argument that is not a file name and holds
    bytes that are not UTF-8 (a ``--set`` value, say: the case file written into the
    output folder is UTF-8 TOML and could not hold it)."""
    from .app.schema import CaseError
    from .app.tomlout import escape_undecodable, undecodable

    options = {"set": "--set", "only": "--only", "scheduler": "--scheduler"}
    for name, value in vars(args).items():
        if name in _PATH_ARGUMENTS or name in ("command_line", "func"):
            continue
        for text in value if isinstance(value, list) else [value]:
            byte = undecodable(text) if isinstance(text, str) else None
            if byte is not None:
                raise CaseError(f"argument {options.get(name, name.upper())} "
                                f"'{escape_undecodable(text)}': the byte {byte} is not UTF-8 "
                                "text; give UTF-8 characters (a case file and its record are "
                                "UTF-8)")


def _tolerant_stdout():
    """Standard output that prints any file name: a name with bytes that are not UTF-8
    (or characters the terminal's encoding lacks) is written with escapes, never an
    encoding error after a finished run."""
    if getattr(sys.stdout, "errors", None) == "strict":
        try:
            sys.stdout.reconfigure(errors="backslashreplace")
        except (AttributeError, ValueError, OSError):  # not a text file (a test's capture)
            pass


_ENVIRONMENT = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM,
                errno.ENAMETOOLONG}
#: the values of PFT_DEBUG that show every traceback (anything else, "0" too: off)
_DEBUG_ON = ("1", "true", "yes")


def debug_enabled(environ=None) -> bool:
    """Whether ``PFT_DEBUG`` asks for tracebacks: ``1``, ``true`` or ``yes`` (any case)."""
    value = (os.environ if environ is None else environ).get("PFT_DEBUG", "")
    return value.strip().lower() in _DEBUG_ON


def _describe(e: OSError) -> str:
    """One line for an operating-system error of the environment."""
    from .io import describe_os_error

    name = str(e.filename or "?")
    if e.errno == errno.ENAMETOOLONG:
        shown = name if len(name) <= 80 else name[:77] + "..."
        return (f"a file name or path is too long for the file system ({len(name)} "
                f"characters: {shown}): choose a shorter one")
    return describe_os_error(e, name)


def _one_line(e, limit=2000) -> str:
    """The message of ``e`` on one line, at most ``limit`` characters (bytes of names
    that are not UTF-8 written ``\\xNN``)."""
    from .app.tomlout import escape_undecodable

    text = escape_undecodable(" ".join(str(e).split("\n")))
    return text if len(text) <= limit else text[: limit - 3] + "..."


#: the exit code when the reader of the output went away (a shell's 128 + SIGPIPE)
BROKEN_PIPE = 141


def _reader_gone() -> bool:
    """Whether the reader of standard output or error has closed its end of the pipe
    (the write end then polls as an error); ``True`` where that cannot be asked."""
    import select

    if not hasattr(select, "poll"):
        return True
    for stream in (sys.stdout, sys.stderr):
        try:
            poller = select.poll()
            poller.register(stream.fileno(), select.POLLOUT)
            if any(event & select.POLLERR for _, event in poller.poll(0)):
                return True
        except (OSError, ValueError, AttributeError):  # no file descriptor
            continue
    return False


def _flush():
    """Flush standard output (there is none when the command ran with it closed)."""
    if sys.stdout is not None:
        sys.stdout.flush()


def _silence_output():
    """Standard output and error to ``/dev/null``: what is left in their buffers (the
    reader of the pipe has gone) is then dropped at exit without another error."""
    null = os.open(os.devnull, os.O_WRONLY)
    for stream in (sys.stdout, sys.stderr):
        try:
            os.dup2(null, stream.fileno())
        except (OSError, ValueError, AttributeError):  # no file descriptor (a test's capture)
            pass
    os.close(null)


def main(argv=None) -> int:
    """``pft ARGS``: the exit code (see the module docstring).  Output piped into a
    reader that closed early (``pft keys | head -1``) ends quietly with
    :data:`BROKEN_PIPE`, also when the pipe breaks only as the output is flushed."""
    try:
        try:
            code = _main(argv)
        except SystemExit:  # argparse: --help, --version, a usage error
            _flush()
            raise
        _flush()  # here, not at exit, where a broken pipe could not be caught
        return code
    except BrokenPipeError:  # output piped into a closed reader (e.g. head)
        if not _reader_gone():  # another pipe (a worker's?): not the output's reader
            raise
        _silence_output()
        return BROKEN_PIPE


def _main(argv=None) -> int:
    from .app.schema import CaseError
    from .avalanche.stepper import SolverStop
    from .calibration import DataError
    from .io import OutputError
    from .nonlinear import ConvergenceError
    from .params import ParameterError
    from .steady.thresholds import NoFlowError
    from .threads import keep_freed_memory, limit_blas_threads

    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    args.command_line = shlex.join(["pft", *argv])
    _tolerant_stdout()

    def run():
        check_text_arguments(args)
        limit_blas_threads()
        keep_freed_memory()
        return args.func(args)

    if debug_enabled():
        return run()
    try:
        return run()
    except BrokenPipeError:  # an OSError, but not the input's: main() ends quietly
        raise
    except (CaseError, NoFlowError, ParameterError, DataError, OutputError) as e:  # the input
        print(f"pft: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:
        if e.errno not in _ENVIRONMENT:
            raise
        print(f"pft: error: {_describe(e)}", file=sys.stderr)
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


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
