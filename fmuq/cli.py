"""`fmuq inspect | validate | run | report | compare`: thin verbs over the Python API.

User errors (a bad study, a bad FMU, bad options) are one line on stderr and exit code 2; a traceback
only with --debug. Results already on disk are never touched by an error: `fmuq run` again resumes.
Exit codes: 0 done, 1 internal error, 2 bad input or a folder that cannot be written (read-only, file-size
limit), 75 (EX_TEMPFAIL) a full disk or no memory (try again later), 130 / 143 stopped by SIGINT / SIGTERM
(128 + the signal number) at the next safe point of the phase it arrived in.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Sequence

from fmuq.cli_start import import_beside, start_run_workers, start_workers_early

EXIT_OK, EXIT_INTERNAL, EXIT_USER, EXIT_TEMPFAIL, EXIT_INTERRUPTED = 0, 1, 2, 75, 130


class UsageError(ValueError):
    """A bad command line or a missing results folder (one line)."""


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (and exit 2) instead of usage text + message."""

    def error(self, message: str):
        self.exit(EXIT_USER, f"fmuq: error: {message} (see `{self.prog} --help`)\n")


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _is_user_error(exc: BaseException) -> bool:
    """fmuq's own errors derive from ValueError and carry a one-line message meant for the user."""
    if isinstance(exc, UsageError):
        return True
    return isinstance(exc, ValueError) and type(exc).__module__.split(".")[0] == "fmuq"


# ---------------------------------------------------------------- validate

def _design(study):
    """The method module and its plan (an adaptive study: its first refinement step); a refused design names
    the study file and the option."""
    from fmuq.methods import MethodError, get_method
    from fmuq.refine import first_plan, is_adaptive
    from fmuq.study import StudyError
    method = get_method(study.method.name)
    try:
        return method, first_plan(study) if is_adaptive(study) else method.design(study)
    except MethodError as exc:
        where = f"[method] {exc.key}" if exc.key else "[method]"
        raise StudyError(f"{study.path}: {where}: {exc.detail}") from None


def cmd_validate(args) -> int:
    from fmuq.study import load_study
    from fmuq.study.resources import check_resources
    study = load_study(args.study)
    _, plan = _design(study)
    check_resources(study, plan.runs)
    from fmuq.cli_describe import print_plan
    print_plan(study, plan)
    print("ok")
    return EXIT_OK


# ---------------------------------------------------------------- run

def _apply_overrides(study, args):
    """Command-line execution settings win over the study's [execution] table."""
    execution = study.execution
    executor = args.executor or ("dask" if args.scheduler else execution.executor)
    if args.scheduler and executor != "dask":
        raise UsageError(f"--scheduler needs --executor dask (got --executor {executor})")
    changes = {"executor": executor}
    if args.workers is not None:
        if args.workers < 1:
            raise UsageError(f"--workers must be >= 1, got {args.workers}")
        changes["workers"] = args.workers
    if args.scheduler:
        changes["scheduler"] = args.scheduler
    elif executor != "dask":
        changes["scheduler"] = None
    return dataclasses.replace(study, execution=dataclasses.replace(execution, **changes))


def _summary(results) -> str:
    import numpy as np
    status = np.asarray(results["status"].values).astype(str)
    counts = {s: int((status == s).sum()) for s in sorted(set(status))}
    return ", ".join(f"{n} {s}" for s, n in counts.items())


def _enter(phase: str) -> str:
    """Begin a phase of `fmuq run`. FMUQ_TEST_PAUSE=<phase>:<seconds> holds it that long first, so that
    a test can send a signal inside a given phase (the analysis of a small study takes milliseconds)."""
    name, _, seconds = os.environ.get("FMUQ_TEST_PAUSE", "").partition(":")
    if name == phase:
        print(f"fmuq: pausing {seconds} s in the {phase} (FMUQ_TEST_PAUSE)", file=sys.stderr, flush=True)
        time.sleep(float(seconds or 1))
    return phase


def _say(line: str) -> None:
    print(line, flush=True)  # one phase's end: a pipe reader (a GUI, a test) sees it at once


def cmd_run(args) -> int:
    from fmuq.study import load_study
    if args.retry_failed and args.fresh:
        raise UsageError("--retry-failed resumes the stored runs, --fresh discards them: give one of them")
    study = _apply_overrides(load_study(args.study), args)
    started = start_run_workers(study)
    try:
        return _run(args, study, started)
    finally:
        if started is not None:
            started.close()  # (run_study has ended them already, unless something failed before it)


def _run(args, study, started) -> int:
    from fmuq import signals
    from fmuq.diskio import resource_error
    from fmuq.methods import analyze_results
    from fmuq.orchestrate import run_study
    from fmuq.refine import is_adaptive, run_adaptive
    from fmuq.report import PendingReport
    from fmuq.store import write_dataset
    method, plan = _design(study)
    import_beside("dask.array")
    folder = study.results_dir
    results_file = folder / "results.nc"
    kept = {  # phase -> what is on disk when a signal stops it
        "runs": f"completed runs are kept in {folder / 'checkpoint.nc'}; run the same command again to resume",
        "analysis": f"every run is in {results_file}; run the same command again to analyse it (no run is "
                    "computed again)",
        "report": f"{results_file} and {folder / 'statistics.nc'} are complete; `fmuq report {folder}` draws "
                  "the report",
    }
    phase = "runs"
    signals.install()  # Ctrl-C / SIGTERM: a request to stop at the next safe point, not an exception
    try:
        try:
            if is_adaptive(study):  # nested steps until [method] target or max_runs (fmuq.refine)
                results = run_adaptive(study, fresh=args.fresh, progress=not args.quiet, preflight=True,
                                       retry_failed=args.retry_failed)
            else:
                results = run_study(study, plan, fresh=args.fresh, progress=not args.quiet, preflight=True,
                                    retry_failed=args.retry_failed, started=started)
        except (OSError, RuntimeError, MemoryError) as exc:  # e.g. preflight.nc on a full disk
            raise resource_error(exc, folder, "the results", kept["runs"]) or exc from None
        _say(f"runs           {results.sizes['run']}: {_summary(results)}")
        _say(f"results        {results_file}")
        phase = _enter("analysis")
        signals.check()
        status = _status(args.quiet)
        status(f"analysing      {len(study.outputs)} outputs x {len(study.times)} times "
               f"({_ANALYSIS.get(plan.method, plan.method)})")
        try:
            stats = analyze_results(results, study)
        except Exception as exc:
            if args.debug or not _is_user_error(exc):
                raise
            raise UsageError(f"analysis failed ({_one_line(exc)}); the runs are kept in {results_file}") from None
        signals.check()
        stats_file = folder / "statistics.nc"
        try:  # the figures are drawn from here on, while statistics.nc is written (fmuq.report.PendingReport)
            report = PendingReport(results, stats, folder, None, study=study, workers=study.execution.workers,
                                   status=status)
        except (OSError, MemoryError) as exc:
            raise resource_error(exc, folder, "the report", kept["analysis"]) or exc from None
        try:
            write_dataset(stats, stats_file)
            _readable(stats_file)
            _say(f"statistics     {stats_file}")
            phase = _enter("report")
            signals.check()
            try:
                summary = report.finish()
            except (OSError, MemoryError) as exc:
                raise resource_error(exc, folder, "the report", kept["report"]) or exc from None
        finally:
            report.close()
        _say(f"report         {summary.with_name('report.html')}, {summary}")
        _print_warnings(stats)
        signals.check()  # a signal during the report: the report is complete, but the user asked to stop
    except signals.StopRequested as stop:
        if args.debug:
            raise
        print(f"fmuq: stopped by {stop} during the {phase}; {kept[phase]}", file=sys.stderr)
        return stop.exit_code
    return EXIT_OK


def _print_warnings(stats) -> None:
    """The findings as the run's final lines, one per line (also with --quiet: they are not progress)."""
    from fmuq import findings
    found = findings.lines(stats.attrs)
    if not found:
        print(f"warnings       {findings.verdict(stats.attrs)}")
        return
    print(f"warnings       {len(found)} (also at the top of summary.md):")
    for line in found:
        print(f"  {line}")


# ---------------------------------------------------------------- shared with fmuq.cli_report

_ANALYSIS = {"collocation": "PCE fit", "montecarlo": "sample statistics", "linear": "central differences"}


def _readable(path: Path) -> None:
    """Give a file written through a private temp file (mkstemp: 0600) the mode of the others (0666 - umask).
    The store's write_dataset is where this belongs; until it does it, the CLI does."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)


def _status(quiet: bool):
    """One line per phase after the runs, on stderr (stdout stays the list of what was written)."""
    def say(line: str) -> None:
        if not quiet:
            print(line, file=sys.stderr, flush=True)
    return say


# ---------------------------------------------------------------- entry point

def build_parser() -> argparse.ArgumentParser:
    from fmuq.cli_describe import cmd_inspect
    from fmuq.cli_report import cmd_compare, cmd_report
    from fmuq.version import __version__
    common = argparse.ArgumentParser(add_help=False)  # --debug also after the verb; SUPPRESS keeps a top-level one
    common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
    parser = _Parser(prog="fmuq", description="Uncertainty quantification through FMUs.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    parser.add_argument("--version", action="version", version=f"fmuq {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("inspect", parents=[common], help="FMI version, interfaces, platforms, variables")
    p.add_argument("fmu", type=Path)
    p.add_argument("--causality", nargs="+", metavar="C",
                   help="only variables of these causalities (parameter, input, output, local ...)")
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("validate", parents=[common], help="check a study against its FMU, print the plan")
    p.add_argument("study", type=Path)
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("run", parents=[common], help="run (or resume) a study, analyse it, write the report")
    p.add_argument("study", type=Path)
    p.add_argument("--workers", type=int, help="worker processes (default: [execution] workers)")
    p.add_argument("--executor", choices=("serial", "processes", "dask"))
    p.add_argument("--scheduler", metavar="ADDR", help="dask.distributed scheduler address (implies dask)")
    p.add_argument("--fresh", action="store_true", help="discard stored runs instead of resuming")
    p.add_argument("--retry-failed", action="store_true",
                   help="run again the stored runs that failed, timed out or crashed (not nonfinite ones)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("report", parents=[common], help="redraw the report from results.nc + statistics.nc")
    p.add_argument("results_dir", type=Path)
    p.add_argument("-o", "--output", type=Path, help="output folder (default: RESULTS_DIR)")
    p.add_argument("--times", nargs="+", type=float, metavar="T", help="times of the PDF/histogram panels")
    p.add_argument("--quiet", action="store_true", help="no status lines")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("compare", parents=[common], help="several results folders of one model side by side")
    p.add_argument("results_dirs", type=Path, nargs="+", metavar="RESULTS_DIR")
    p.add_argument("-o", "--output", type=Path, default=Path("comparison"),
                   help="output folder (default: ./comparison)")
    p.add_argument("--times", nargs="+", type=float, metavar="T", help="times of the table rows and PDF panels")
    p.add_argument("--labels", nargs="+", metavar="L", help="one label per folder (default: the method names)")
    p.add_argument("--quiet", action="store_true", help="no status lines")
    p.set_defaults(func=cmd_compare)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    early = start_workers_early(args)
    code = EXIT_INTERNAL
    try:
        code = _dispatch(args)
        return code
    finally:
        if early and code != EXIT_OK:  # an error or a stop: no fork server left behind, even mid-import
            from fmuq.execution import prestart
            prestart.stop()


def _dispatch(args) -> int:
    try:
        return args.func(args)
    except BrokenPipeError:  # e.g. `fmuq inspect X | head`
        sys.stdout = open(os.devnull, "w")
        return EXIT_OK
    except KeyboardInterrupt as exc:
        if args.debug:
            raise
        print(f"fmuq: stopped by {exc or 'SIGINT'}", file=sys.stderr)
        return getattr(exc, "exit_code", EXIT_INTERRUPTED)
    except (OSError, MemoryError) as exc:
        if args.debug:
            raise
        code = _resource_exit(exc)
        return _internal(exc) if code is None else code
    except Exception as exc:
        if args.debug:
            raise
        if _is_user_error(exc):
            print(f"fmuq: error: {_one_line(exc)}", file=sys.stderr)
            return getattr(exc, "exit_code", EXIT_USER)  # StoreResourceError: 75 for a full disk
        return _internal(exc)


def _internal(exc: BaseException) -> int:
    print(f"fmuq: internal error: {type(exc).__name__}: {_one_line(exc)} (rerun with --debug for the "
          "traceback)", file=sys.stderr)
    return EXIT_INTERNAL


def _resource_exit(exc: BaseException) -> int | None:
    """A full disk, a file-size limit, a read-only folder or no memory outside the store: one line and
    its exit code (75 when trying again later may work); None for any other OSError."""
    from fmuq.diskio import resource_error
    name = getattr(exc, "filename", None)
    where = Path(name).parent if name else Path.cwd()
    problem = resource_error(exc, where, Path(name).name if name else "a file", "what was written before is intact")
    if problem is None:
        return None
    print(f"fmuq: error: {_one_line(problem)}", file=sys.stderr)
    return problem.exit_code


if __name__ == "__main__":
    sys.exit(main())
