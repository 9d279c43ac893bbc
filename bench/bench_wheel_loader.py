"""Parallel efficiency of the wheel-loader rack-stop study: the 15 collocation runs on 2 workers vs serial.

    python bench/bench_wheel_loader.py [--study studies/wheel_loader_rackstop.toml] [--workers 2] [--nominal]
                                       [--repeats 2] [--warm-server]
        (needs fmus/build/WheelLoader.fmu: python -m fmus.build)

The study's 15 collocation nodes (5 terms, 15 Hammersley points; the nominal run left out unless --nominal:
then 16 runs, as `fmuq run` does them) are run through fmuq.orchestrate.run_study, fresh, into
bench/.cache/wheel_loader/, with the serial executor and with the process executor on --workers workers.
Each side runs in a fresh Python process of its own (the order alternates between repeats), prepared alike
before its clock starts: the study loaded, the plan designed, and the process's one-offs that belong to
neither side paid (xarray's first Dataset imports dask.array, ~0.5-0.9 s; netCDF4's first file). Nothing
of the FMU is loaded before the clock starts, and the fork server is started by run_study itself: the
workers' whole start-up (the fork server's imports, the FMU's load, the first run) is inside the parallel
wall, as the serial side's in-process FMU load and first run are inside its wall.

Efficiencies printed, target >= 0.9 (all three count the start-up; the wall runs from run_study's start):
  full     = serial wall / (workers x parallel wall), each from run_study's start to its return (results.nc
             written): the textbook T1 / (p Tp) of the same job;
  to last  = the same, each wall to its last result (results.nc, written after it by both, left out);
  strict   = the serial side's run work (the sum of its runs' own seconds, no start-up, no storage) /
             (workers x parallel wall to the last result): the issue's own arithmetic (its 0.71 cap).
  bound    = strict's best with perfect workers: n r / (workers ceil(n / workers) r) (15 runs on 2: 0.9375).
--warm-server evaluates starting the workers' imports earlier than run_study does (as a CLI could when it loads
the study): the fork server is started, and has imported its PRELOAD, before the parallel side's clock starts.
"busy" = the runs' own seconds / (workers x wall to the last result); "contention" = the median run serial /
parallel (below 1: a run takes longer while the other worker and the parent share the cores; on a shared
machine also the other tenants' load, printed as the load average before and after each side).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

CACHE = REPO / "bench" / ".cache" / "wheel_loader"


def _load(args):
    from fmuq.methods import get_method
    from fmuq.study import MethodSpec, load_study

    study = load_study(args.study)
    study.method = MethodSpec(study.method.name, {**study.method.options, "nominal": args.nominal})
    return study, get_method(study.method.name).design(study)


def _process_one_offs() -> None:
    """What the first results dataset of any process costs, serial or parallel (paid before the clock)."""
    import tempfile

    import netCDF4
    import xarray as xr

    with tempfile.TemporaryDirectory() as tmp:
        ds = xr.Dataset({"x": (("run",), np.zeros(3))})
        ds.to_netcdf(Path(tmp) / "x.nc", engine="netcdf4")
        netCDF4.Dataset(Path(tmp) / "x.nc").close()


def side(args) -> dict:
    """One measured study in this (fresh) process: run_study's timings, the last result, the runs' seconds."""
    import fmuq.orchestrate as orchestrate

    study, plan = _load(args)
    _process_one_offs()
    marks: dict[str, float] = {}
    store_class = orchestrate.ResultsStore

    class MarkedStore(store_class):
        def finalise(self):   # called once, after the last result was stored
            marks["last"] = time.perf_counter()
            return super().finalise()

    orchestrate.ResultsStore = MarkedStore
    if args.warm_server and args.side == "processes":
        from fmuq.execution.worker_process import _context, warm_up

        warm_up()
        probe = _context().Process(target=int)   # forked once the server has its imports: it is ready
        probe.start()
        probe.join()
    s = copy.copy(study)
    s.results_dir = CACHE / args.side
    workers = args.workers if args.side == "processes" else 1
    timings: dict[str, float] = {}
    load = os.getloadavg()[0]
    began = time.perf_counter()
    results = orchestrate.run_study(s, plan, fresh=True, progress=False, workers=workers, executor=args.side,
                                    timings=timings)
    status = results["status"].values.astype(str)
    if not (status == "ok").all():
        raise SystemExit(f"{args.side}: runs not ok: {sorted(set(status))}")
    return {**timings, "last_result": marks["last"] - began, "seconds": results["seconds"].values.tolist(),
            "load_before": load, "load_after": os.getloadavg()[0]}


def measure(args, name: str) -> dict:
    cmd = [sys.executable, __file__, "--side", name, "--study", str(args.study), "--workers", str(args.workers)]
    cmd += (["--nominal"] if args.nominal else []) + (["--warm-server"] if args.warm_server else [])
    out = subprocess.run(cmd, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    if out.returncode:
        raise SystemExit(f"{name}: {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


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
    """Where a spawned worker's start-up goes, in a new process (a forked worker has the imports from the fork
    server): the interpreter, numpy + fmpy, fmuq's worker modules, the FMU's instantiation (archive checks,
    library load, the pythonfmu model's imports and its table), the first run beyond a warm one, a warm run."""
    import pickle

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


def efficiencies(serial: dict, par: dict, workers: int) -> dict[str, float]:
    runs = len(serial["seconds"])
    return {"full": serial["wall"] / (workers * par["wall"]),
            "to last": serial["last_result"] / (workers * par["last_result"]),
            "strict": sum(serial["seconds"]) / (workers * par["last_result"]),
            "bound": runs / (workers * math.ceil(runs / workers)),
            "busy": sum(par["seconds"]) / (workers * par["last_result"]),
            "contention": float(np.median(serial["seconds"]) / np.median(par["seconds"]))}


def _line(name: str, t: dict) -> str:
    s = np.asarray(t["seconds"])
    return (f"  {name:10s}: wall {t['wall']:.2f} s, last result {t['last_result']:.2f} s, first result "
            f"{t['first_result']:.2f} s, runs {s.sum():.2f} s (median {np.median(s):.3f}, first {s[0]:.3f}), "
            f"storage {t['storage']:.2f} s; load {t['load_before']:.1f} -> {t['load_after']:.1f}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", type=Path, default=REPO / "studies" / "wheel_loader_rackstop.toml")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--nominal", action="store_true", help="run the nominal node too (16 runs, as fmuq run does)")
    p.add_argument("--repeats", type=int, default=2, help="serial/parallel pairs, the order alternating")
    p.add_argument("--warm-server", action="store_true", help="the fork server ready before the clock starts")
    p.add_argument("--side", choices=("serial", "processes"), help=argparse.SUPPRESS)  # one measured side
    args = p.parse_args(argv)
    if args.side:
        print(json.dumps(side(args)))
        return 0
    study, plan = _load(args)
    print(f"{args.study.name}: {plan.runs} runs of {study.model.stop - study.model.start:g} s at "
          f"{study.model.output_interval:g} s; load average before {os.getloadavg()[0]:.1f}", flush=True)
    parts = startup_breakdown(study, plan)
    print("  a spawned worker's start-up, in a fresh process: "
          + ", ".join(f"{k} {v:.3f} s" for k, v in parts.items()), flush=True)
    found: dict[str, list[float]] = {}
    for r in range(args.repeats):
        order = ("serial", "processes") if r % 2 == 0 else ("processes", "serial")
        got = {name: measure(args, name) for name in order}
        print(f" repeat {r + 1}:\n{_line('serial', got['serial'])}\n"
              f"{_line(f'{args.workers} workers', got['processes'])}", flush=True)
        eff = efficiencies(got["serial"], got["processes"], args.workers)
        print("  efficiency including start-up: " + ", ".join(f"{k} {v:.3f}" for k, v in eff.items()), flush=True)
        for k, v in eff.items():
            found.setdefault(k, []).append(v)
    print("ranges over the repeats: " + ", ".join(f"{k} {min(v):.3f}-{max(v):.3f}" for k, v in found.items())
          + f"; target >= 0.9; load average after {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
