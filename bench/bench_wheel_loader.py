"""Parallel efficiency of the wheel-loader rack-stop study: the 15 collocation runs on 2 workers vs serial.

    python bench/bench_wheel_loader.py [--study studies/wheel_loader_rackstop.toml] [--workers 2] [--nominal]
        (needs fmus/build/WheelLoader.fmu: python -m fmus.build)

The study's 15 collocation nodes (5 terms, 15 Hammersley points; the nominal run left out unless --nominal:
then 16 runs, as `fmuq run` does them) are run twice
through fmuq.orchestrate.run_study, fresh, into bench/.cache/wheel_loader/: with the serial executor (in this
process) and with the process executor on --workers workers. Efficiency = serial wall / (workers x parallel
wall); target >= 0.9. A 100 s run costs ~0.3-0.7 s; the FMU ships the model's per-time responses
(fmus/loader/tables.py), so a process's first run costs little more than a warm one (before that it was ~9 s:
the responses were computed once per process). The efficiency is printed both including start-up
(total wall) and excluding it (wall after the first result, from run_study's timings: runs 2..15 in serial,
the rest after the first result in parallel; the parallel first result already contains both workers'
warm-up, which run side by side). The machine's load average is printed too: on a shared machine the
parallel side competes for the cores the serial side had to itself. "busy" = sum of the runs' own seconds /
(workers x wall): how well the executor keeps its workers fed, whatever the machine's load; a mean run
slower in parallel than in serial is contention for the cores, not the orchestrator.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fmuq.methods import get_method  # noqa: E402
from fmuq.orchestrate import run_study  # noqa: E402
from fmuq.study import MethodSpec, load_study  # noqa: E402

CACHE = REPO / "bench" / ".cache" / "wheel_loader"


def timed_run(study, plan, executor: str, workers: int) -> dict[str, float]:
    """run_study's timings (wall, first_result, storage, runs) plus the mean per-run seconds."""
    timings: dict[str, float] = {}
    s = copy.copy(study)
    s.results_dir = CACHE / executor
    results = run_study(s, plan, fresh=True, progress=False, workers=workers, executor=executor, timings=timings)
    status = results["status"].values.astype(str)
    if not (status == "ok").all():
        raise SystemExit(f"{executor}: runs not ok: {sorted(set(status))}")
    timings["run_seconds"] = float(np.mean(results["seconds"].values))
    timings["median_run"] = float(np.median(results["seconds"].values))   # a warm run (not the first)
    timings["busy"] = float(np.sum(results["seconds"].values)) / (workers * timings["wall"])
    return timings


STARTUP = """
import json, sys, time
t = [time.time()]
import numpy, fmpy.simulation
t.append(time.time())
import fmuq.execution.processes, fmuq.fmu
from fmuq.fmu import FmuRunner, RunTask
t.append(time.time())
import pickle
spec, task = pickle.loads(bytes.fromhex(sys.argv[1]))
runner = FmuRunner(spec)
t.append(time.time())
runner.run(task)
t.append(time.time())
runner.run(task)
t.append(time.time())
print(json.dumps(t))
"""


def startup_breakdown(study, plan) -> dict[str, float]:
    """Where a fresh worker's start-up goes, in a new process as a spawned worker has it: the
    interpreter, numpy + fmpy, fmuq's worker modules, the FMU's instantiation (library load, the
    pythonfmu model's imports and its cycle build), the first run beyond a warm one (the model's
    per-time responses, computed once per process), and the warm run itself."""
    import pickle
    import subprocess
    import time

    from fmuq.fmu import RunTask

    inputs = study.realise(plan.germ[0])
    payload = pickle.dumps((study.runner_spec(), RunTask(0, inputs.parameters, inputs.inputs))).hex()
    launched = time.time()
    out = subprocess.run([sys.executable, "-c", STARTUP, payload], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    t = json.loads(out.stdout.strip().splitlines()[-1])
    warm = t[5] - t[4]
    return {"interpreter": t[0] - launched, "numpy + fmpy": t[1] - t[0], "fmuq worker modules": t[2] - t[1],
            "FMU instantiation": t[3] - t[2], "first run beyond a warm one": (t[4] - t[3]) - warm,
            "warm run": warm}


def bound(serial: dict[str, float], runs: int, workers: int) -> float:
    """Best efficiency including start-up when every process pays the serial start-up S = first result - r
    and the runs r split perfectly: serial S + n r vs parallel S + n r / workers."""
    r = serial["median_run"]
    s = serial["first_result"] - r
    return (s + runs * r) / (workers * s + runs * r)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", type=Path, default=REPO / "studies" / "wheel_loader_rackstop.toml")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--nominal", action="store_true", help="run the nominal node too (16 runs, as fmuq run does)")
    args = p.parse_args(argv)
    study = load_study(args.study)
    study.method = MethodSpec(study.method.name, {**study.method.options, "nominal": args.nominal})
    plan = get_method(study.method.name).design(study)
    print(f"{args.study.name}: {plan.runs} runs of {study.model.stop - study.model.start:g} s at "
          f"{study.model.output_interval:g} s; load average before {os.getloadavg()[0]:.1f}", flush=True)
    parts = startup_breakdown(study, plan)
    print("  a worker's start-up, in a fresh process: " + ", ".join(f"{k} {v:.2f} s" for k, v in parts.items()),
          flush=True)
    serial = timed_run(study, plan, "serial", 1)
    print(f"  serial     : wall {serial['wall']:.1f} s, first result {serial['first_result']:.1f} s, "
          f"mean run {serial['run_seconds']:.2f} s, storage {serial['storage']:.2f} s, busy {serial['busy']:.2f}",
          flush=True)
    par = timed_run(study, plan, "processes", args.workers)
    print(f"  {args.workers} workers  : wall {par['wall']:.1f} s, first result {par['first_result']:.1f} s, "
          f"mean run {par['run_seconds']:.2f} s, storage {par['storage']:.2f} s, busy {par['busy']:.2f}", flush=True)
    eff = serial["wall"] / (args.workers * par["wall"])
    eff_warm = (serial["wall"] - serial["first_result"]) / (args.workers * (par["wall"] - par["first_result"]))
    print(f"  efficiency including start-up: {eff:.3f}; excluding start-up (after the first result): "
          f"{eff_warm:.3f}; target >= 0.9; load average after {os.getloadavg()[0]:.1f}")
    print(f"  warm run (median): serial {serial['median_run']:.3f} s, parallel {par['median_run']:.3f} s; "
          f"contention factor serial/parallel {serial['median_run'] / par['median_run']:.3f}; bound including "
          f"start-up with perfect workers: (S + n r) / (workers S + n r) = "
          f"{bound(serial, plan.runs, args.workers):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
