"""`fmuq run --fresh --quiet STUDY` in this process with wall/CPU timers around fmuq's phase functions
(bench_report.py --wheel-loader runs it in a fresh process and prints what it prints).

    python bench/run_phases.py STUDY WORKERS STARTED_EPOCH
"""

from __future__ import annotations

import importlib
import resource
import sys
import time

PHASES = (("fmuq.preflight", "ensure_preflight", "preflight (in runs)"), ("fmuq.orchestrate", "run_study", "runs"),
          ("fmuq.methods", "analyze_results", "analysis"),
          ("fmuq.report.summary", "PendingReport.__init__", "report: plan, pool start"),
          ("fmuq.store", "write_dataset", "statistics.nc"),
          ("fmuq.report.drawing", "Drawing.done", "figures (waiting)"),
          ("fmuq.report.summary", "PendingReport.finish", "report: tables, documents"),
          ("fmuq.report", "write_report", "report"))
"""(module, function or Class.method, label): the timers; one that this fmuq lacks is skipped (an older fmuq drew
the report in write_report, and before that the figures in draw_figures). Since the report's figures are drawn
while statistics.nc is written, the phases overlap: 'whole process' is the end-to-end figure."""


def _children_cpu() -> float:
    """CPU seconds of the ended child processes this process waited for (the figure pool's workers; the
    run workers are the fork server's children and are not counted)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main(study: str, workers: int, started: float) -> int:
    import fmuq.cli as cli
    argv = ["run", "--fresh", "--quiet", "--workers", str(workers), study]
    cli.start_workers_early(cli.build_parser().parse_args(argv))  # what cli.main does first
    for module, _, _ in PHASES:      # what `fmuq run` imports before its first phase, and the phases' own
        importlib.import_module(module)
    imports = time.time() - started, time.process_time()
    marks: list = []
    for module, name, label in PHASES:
        owner = importlib.import_module(module)
        if "." in name:
            if not hasattr(owner, name.split(".")[0]):
                if name != "Drawing.done":
                    continue
                name = "draw_figures"                      # an older fmuq: the figures drawn in draw_figures
            else:
                owner, name = getattr(owner, name.split(".")[0]), name.split(".")[1]
        if not hasattr(owner, name) or (label == "report" and hasattr(owner, "PendingReport")):
            continue                                       # `fmuq run` draws through PendingReport now
        wrapped = getattr(owner, name)

        def timed(*a, _f=wrapped, _label=label, **k):
            wall, cpu, children = time.perf_counter(), time.process_time(), _children_cpu()
            try:
                return _f(*a, **k)
            finally:
                marks.append((_label, time.perf_counter() - wall, time.process_time() - cpu,
                              _children_cpu() - children))
        setattr(owner, name, timed)
    code = cli.main(argv)
    print(f"  {'start + imports':22s} {imports[0]:6.2f} s wall {imports[1]:6.2f} s cpu")
    for label, wall, cpu, children in marks:
        print(f"  {label:22s} {wall:6.2f} s wall {cpu:6.2f} s cpu" + (f" + {children:.2f} s cpu in child processes "
                                                                     "ended meanwhile" if children > 0.005 else ""))
    print(f"  {'whole process':22s} {time.time() - started:6.2f} s wall {time.process_time():6.2f} s cpu "
          "(parent only; workers and figure processes not counted)")
    return code


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1], int(sys.argv[2]), float(sys.argv[3])))
