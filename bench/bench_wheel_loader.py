"""Parallel efficiency of the wheel-loader rack-stop study: the 15 collocation runs on 2 workers vs serial.

    python bench/bench_wheel_loader.py [--study studies/wheel_loader_rackstop.toml] [--workers 2] [--nominal]
                                       [--repeats 5] [--server cli|cold|warm]
                                       [--variants early run_study [CHECKOUT_DIR ...]]
        (needs fmus/build/WheelLoader.fmu: python -m fmus.build)

The study's 15 collocation nodes (5 terms, 15 Hammersley points; the nominal run left out unless --nominal:
then 16 runs, as `fmuq run` does them) are run through fmuq.orchestrate.run_study, fresh, into
bench/.cache/wheel_loader/, with the serial executor and with the process executor on --workers workers.
Each side runs in a fresh Python process of its own (the order alternates between repeats; its bytecode
cached as an installed fmuq's is: machine.side_environment), prepared alike
before its clock starts: fmuq imported, the study loaded, the plan designed, and the process's one-offs
that belong to neither side paid (xarray's first Dataset imports dask.array, ~0.5-0.9 s; netCDF4's first
file). The serial side loads nothing of the FMU before its clock starts: its FMU load and first run are
inside its wall. When the parallel side's workers start (--variants: each repeat measures every variant named
against the same serial side, the order rotating; default both below):
  early       once the study is loaded, as `fmuq run` does (fmuq.orchestrate.start_workers): each worker's
       fork and FMU load (the first worker's with the FMU's extraction, fmuq.fmu.archive.extract_shared)
       overlap the preparation below, on the second core. Its
       cost is charged as below (a longer preparation), and printed: the workers' CPU before the clock;
  run_study   all of it inside run_study, so inside the parallel wall (as before start_workers existed);
  a checkout's directory: that code, its workers started in run_study (an A/B against older code).
Where the workers' fork server starts (--server):
  cli  (default) when the process starts, before its imports, as `fmuq run` does (fmuq.cli); its imports
       overlap the preparation above, which both sides do alike. The preparation's wall is measured on
       both sides ("prep"); if the parallel side's is longer (the server took CPU from it), the excess is
       added to the parallel walls below, so the overlap is not free;
  cold the fork server is started by run_study itself (the Python API without the CLI): its imports are
       inside the parallel wall;
  warm as cli, and one probe process forked before the clock (the server has its imports for sure).

Efficiencies printed, target >= 0.9 (all three count the workers' start-up; the walls run from run_study's
start):
  full     = serial wall / (workers x parallel wall), each from run_study's start to its return (results.nc
             written): the textbook T1 / (p Tp) of the same job;
  to last  = the same, each wall to its last result (results.nc, written after it by both, left out);
  strict   = the serial side's run work (the sum of its runs' own seconds, no start-up, no storage) /
             (workers x parallel wall to the last result): the issue's own arithmetic (its 0.71 cap).
  bound    = strict's best with perfect workers: n r / (workers ceil(n / workers) r) (15 runs on 2: 0.9375).
Each repeat's preparation is printed with its CPU seconds (the parent's, and in cli/warm mode the fork server's
until the clock starts): a parallel prep longer in wall but not in the parent's CPU waited for a core. From 3
repeats on, the efficiencies of the medians are printed too (each side's median wall, last result and
preparation; the charge from the median preparations): one repeat's charge swings with the other tenants of the
machine, the medians do not. The fork server started here preloads the run workers' modules only, not the
report's (`fmuq run` also has it preload matplotlib for its figure workers, fmuq.execution.prestart): the
report is not part of what is compared.
Who had the CPUs (bench/machine.py): for each side, before the clock and during it, the CPU seconds of this
process tree (the process, the fork server, the workers), of the machine's other processes ("others") and of
the hypervisor ("steal", /proc/stat's 8th field), as shares of the capacity (CPUs x wall). A repeat is clean when
others + steal stay under 5 % in all four windows; the medians over the clean repeats are printed separately
(labelled, and only beside the medians over all repeats: no repeat is dropped silently). Each efficiency's
median over the repeats is printed with its distribution-free 95 % interval (from 6 repeats on): on a machine
whose speed drifts between the sides' processes, a target is met only where the whole interval clears it.
"busy" = the runs' own seconds / (workers x wall to the last result); "contention" = the median run serial /
parallel (below 1: a run takes longer while the other worker and the parent share the cores; on a shared
machine also the other tenants' load, printed as the load average before and after each side). Each
parallel side also prints where its start-up went: run_study's start to the first worker's fork (the
store), each worker's fork to ready (FMU load, the first worker's with the extraction), and its first run
against the median.
"""

from __future__ import annotations

import time

PROCESS_START = time.perf_counter()

import argparse
import copy
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if not os.environ.get("PYTHONPATH"):   # (a side process gets its checkout's: --variants DIR)
    sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

import machine  # noqa: E402 - bench/machine.py: who had the CPUs during each side

CACHE = REPO / "bench" / ".cache" / "wheel_loader"


def _study(args):
    from fmuq.study import MethodSpec, load_study

    study = load_study(args.study)
    study.method = MethodSpec(study.method.name, {**study.method.options, "nominal": args.nominal})
    return study


def _design(study):
    from fmuq.methods import get_method

    return get_method(study.method.name).design(study)


def _load(args):
    study = _study(args)
    return study, _design(study)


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
    at_start = machine.sample()
    early = args.side == "processes" and args.start == "early"
    if args.side == "processes" and args.server in ("cli", "warm"):
        from fmuq.execution import prestart

        prestart.start()   # as fmuq.cli.main does, before anything heavy is imported
    import fmuq.orchestrate as orchestrate
    from fmuq.execution.processes import ProcessExecutor

    marks: dict[str, float] = {}
    store_class = orchestrate.ResultsStore

    class MarkedStore(store_class):
        def finalise(self, *args, **kwargs):   # called once, after the last result was stored
            marks["last"] = time.perf_counter()
            return super().finalise(*args, **kwargs)

    orchestrate.ResultsStore = MarkedStore
    ready: list[tuple[float, float]] = []   # per worker: (its fork to its FMU loaded, its "ready" read at)
    spawns: list[float] = []
    spawn, hello = ProcessExecutor._spawn, ProcessExecutor._hello

    def timed_spawn(self, spec):
        spawns.append(time.perf_counter())
        return spawn(self, spec)

    def timed_hello(self, worker):
        ok = hello(self, worker)
        ready.append((self._startup, time.perf_counter()))
        return ok

    ProcessExecutor._spawn, ProcessExecutor._hello = timed_spawn, timed_hello
    study = _study(args)
    s = copy.copy(study)
    s.results_dir = CACHE / args.side
    workers = args.workers if args.side == "processes" else 1
    started = orchestrate.start_workers(s, workers=workers, executor=args.side) if early else None
    plan = _design(study)
    _process_one_offs()
    if args.server == "warm" and args.side == "processes":
        from fmuq.execution.prestart import context

        probe = context().Process(target=int)   # forked once the server has its imports: it is ready
        probe.start()
        probe.join()
    timings: dict[str, float] = {}
    load = os.getloadavg()[0]
    prep_cpu, server_cpu = time.process_time(), _server_cpu()
    before = machine.sample(_server_pid())
    began = time.perf_counter()
    more = {"started": started} if started is not None else {}   # (a checkout from before start_workers)
    results = orchestrate.run_study(s, plan, fresh=True, progress=False, workers=workers, executor=args.side,
                                    timings=timings, **more)
    during = machine.window(before, machine.sample(_server_pid()))
    status = results["status"].values.astype(str)
    if not (status == "ok").all():
        raise SystemExit(f"{args.side}: runs not ok: {sorted(set(status))}")
    return {**timings, "last_result": marks["last"] - began, "seconds": results["seconds"].values.tolist(),
            "load_before": load, "load_after": os.getloadavg()[0], "prep": began - PROCESS_START,
            "prep_cpu": prep_cpu, "server_prep_cpu": server_cpu,
            "forks": [t - began for t in spawns], "ready": [(up, t - began) for up, t in ready],
            "machine": during, "machine_prep": machine.window(at_start, before)}


def _server_pid() -> int | None:
    from fmuq.execution import prestart

    return prestart.server_pid()


def _server_cpu() -> float:
    """CPU seconds the fork server has used so far (its imports), 0 without one."""
    pid = _server_pid()
    if pid is None:
        return 0.0
    with open(f"/proc/{pid}/stat") as handle:
        fields = handle.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime + stime


def measure(args, name: str) -> dict:
    """One side in a fresh process: "serial", or a parallel variant (_variant)."""
    start, code = _variant(name) if name != "serial" else ("run_study", REPO)
    cmd = [sys.executable, __file__, "--side", "serial" if name == "serial" else "processes", "--study",
           str(args.study), "--workers", str(args.workers), "--start", start]
    cmd += (["--nominal"] if args.nominal else []) + ["--server", args.server]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=code,   # (the fork server imports from the cwd)
                         env=machine.side_environment(code))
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
runner.close()   # (an FMU instance left to the interpreter's exit may abort it: pythonfmu frees it twice)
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
                         env=machine.side_environment(REPO))
    t = json.loads(out.stdout.strip().splitlines()[-1])
    warm = t[5] - t[4]
    return {"interpreter": t[0] - launched, "numpy + fmpy": t[1] - t[0], "fmuq worker modules": t[2] - t[1],
            "FMU instantiation": t[3] - t[2], "first run beyond a warm one": (t[4] - t[3]) - warm,
            "warm run": warm}


def efficiencies(serial: dict, par: dict, workers: int) -> dict[str, float]:
    """par's walls carry the charge for a slower preparation (the overlap's cost, see the docstring)."""
    runs = len(serial["seconds"])
    return {"full": serial["wall"] / (workers * par["wall"]),
            "to last": serial["last_result"] / (workers * par["last_result"]),
            "strict": sum(serial["seconds"]) / (workers * par["last_result"]),
            "bound": runs / (workers * math.ceil(runs / workers)),
            "busy": sum(par["seconds"]) / (workers * par["last_result"]),
            "contention": float(np.median(serial["seconds"]) / np.median(par["seconds"]))}


def charged(serial: dict, par: dict) -> dict:
    """The parallel side with the excess of its preparation's wall over the serial side's added to its walls."""
    excess = max(0.0, par["prep"] - serial["prep"])
    return {**par, "wall": par["wall"] + excess, "last_result": par["last_result"] + excess, "charge": excess}


def arithmetic(serial: dict, par: dict, workers: int) -> str:
    """What strict >= 0.9 asks of the parallel side, from this repeat's measured seconds."""
    work = sum(serial["seconds"])
    by = work / (0.9 * workers)
    busiest = math.ceil(len(serial["seconds"]) / workers) * float(np.median(par["seconds"]))
    return (f"strict 0.9 needs the last result by {by:.2f} s; the busier worker's {math.ceil(len(serial['seconds']) / workers)} "
            f"runs at the parallel median take {busiest:.2f} s, leaving {by - busiest:.3f} s for everything else "
            f"(measured: {par['last_result'] - busiest:.3f} s: the parent before the first fork, the worker's "
            "fork and FMU load, its first run's extra, the contention beyond the median)")


def _line(name: str, t: dict) -> str:
    s = np.asarray(t["seconds"])
    server = f" + fork server {t['server_prep_cpu']:.2f} s" if t.get("server_prep_cpu") else ""
    text = (f"  {name:10s}: prep {t['prep']:.2f} s ({t['prep_cpu']:.2f} s cpu{server}), wall {t['wall']:.2f} s, "
            f"last result {t['last_result']:.2f} s, "
            f"first result {t['first_result']:.2f} s, runs {s.sum():.2f} s (median {np.median(s):.3f}, first "
            f"{s[0]:.3f}), storage {t['storage']:.2f} s; load {t['load_before']:.1f} -> {t['load_after']:.1f}")
    text += "\n              " + machine.describe(t.get("machine"))
    if t.get("ready"):
        text += ("\n              start-up (s from run_study's start): forks at " + ", ".join(f"{f:.3f}" for f in t["forks"])
                 + "; fork to FMU loaded " + ", ".join(f"{up:.3f}" for up, _ in t["ready"])
                 + "; 'ready' read at " + ", ".join(f"{at:.3f}" for _, at in t["ready"]))
    prep = t.get("machine_prep")
    if prep is not None:
        text += (f"\n              before the clock ({t['prep']:.2f} s): " + machine.describe(prep))
    return text


VARIANTS = ("early", "run_study")


def _variant(name: str) -> tuple[str, Path]:
    """(start, checkout) of a parallel variant: a VARIANTS name, or a checkout's directory (its workers
    started in run_study: code from before start_workers)."""
    if name in VARIANTS:
        return name, REPO
    return "run_study", Path(name).resolve()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", type=Path, default=REPO / "studies" / "wheel_loader_rackstop.toml")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--nominal", action="store_true", help="run the nominal node too (16 runs, as fmuq run does)")
    p.add_argument("--repeats", type=int, default=5, help="serial/parallel pairs, the order alternating (from 3 on, "
                   "also the efficiencies of the medians)")
    p.add_argument("--server", choices=("cli", "cold", "warm"), default="cli",
                   help="when the fork server starts: at the process's start as fmuq run does (cli), in run_study "
                        "(cold), or cli and known ready before the clock (warm)")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), metavar="V",
                   help="parallel sides measured in each repeat against the same serial side: early (workers "
                        "started once the study is loaded), run_study "
                        "(started inside run_study), or a checkout's directory (A/B: its code, run_study)")
    p.add_argument("--start", choices=("early", "run_study"), default="early", help=argparse.SUPPRESS)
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
    names = ["serial"] + list(args.variants)
    found: dict[str, dict[str, list[float]]] = {v: {} for v in args.variants}
    sides: dict[str, list[dict]] = {n: [] for n in names}
    for r in range(args.repeats):
        order = names[r % len(names):] + names[:r % len(names)]
        got = {name: measure(args, name) for name in order}
        for name in order:
            sides[name].append(got[name])
        print(f" repeat {r + 1} (order {', '.join(order)}):\n{_line('serial', got['serial'])}", flush=True)
        for v in args.variants:
            par = charged(got["serial"], got[v])
            print(_line(f"{args.workers} workers, {v}", par), flush=True)
            eff = efficiencies(got["serial"], par, args.workers)
            noisy = [n for n in ("serial", v) if not _clean(got[n])]
            print(f"  {v}: window {'clean' if not noisy else 'NOISY (' + ', '.join(noisy) + ')'}; efficiency including "
                  f"start-up ({par['charge']:.3f} s of slower preparation charged): "
                  + ", ".join(f"{k} {x:.3f}" for k, x in eff.items()), flush=True)
            print("  " + arithmetic(got["serial"], par, args.workers), flush=True)
            for k, x in eff.items():
                found[v].setdefault(k, []).append(x)
    print(f"load average after {os.getloadavg()[0]:.1f}; target >= 0.9 (full, to last, strict)")
    for v in args.variants:
        print(f"{v}: ranges over the repeats: " + ", ".join(f"{k} {min(x):.3f}-{max(x):.3f}" for k, x in found[v].items()))
        print(f"{v}: " + median_intervals(found[v]))
        clean = [r for r in range(args.repeats) if _clean(sides["serial"][r]) and _clean(sides[v][r])]
        if args.repeats >= 3:
            _medians(f"{v}: medians over the {args.repeats} repeats", sides["serial"], sides[v], args.workers)
        print(f"{v}: clean repeats (others + steal < {100 * machine.CLEAN:.0f} % of the capacity, before and after "
              f"the clock, serial and this side): {len(clean)} of {args.repeats}"
              + (f" (repeats {', '.join(str(r + 1) for r in clean)})" if clean else ""))
        if clean and len(clean) < args.repeats:
            _medians(f"{v}: medians over the {len(clean)} clean repeats only (the others not counted)",
                     [sides["serial"][r] for r in clean], [sides[v][r] for r in clean], args.workers)
    return 0


def _clean(side: dict) -> bool:
    """Did others + steal stay below machine.CLEAN of the capacity both before and after the clock?"""
    return all((side.get(k) or {}).get("clean", False) for k in ("machine", "machine_prep"))


def _medians(label: str, serial_runs: list[dict], par_runs: list[dict], workers: int) -> None:
    serial, raw = median_side(serial_runs), median_side(par_runs)
    par = charged(serial, raw)
    eff = efficiencies(serial, par, workers)
    print(f"{label} (each time's median; prep serial {serial['prep']:.2f} s, {serial['prep_cpu']:.2f} s cpu; "
          f"parallel {raw['prep']:.2f} s, {raw['prep_cpu']:.2f} s cpu + fork server {raw['server_prep_cpu']:.2f} s "
          f"cpu; {par['charge']:.3f} s charged): " + ", ".join(f"{k} {v:.3f}" for k, v in eff.items())
          + "; target >= 0.9 (full, to last, strict)", flush=True)


def median_intervals(found: dict[str, list[float]]) -> str:
    """Each efficiency's median over the repeats with its distribution-free 95 % interval (order statistics:
    fmuq.methods.sample_summary.order_statistic_ranks), so that a target is read as met, missed or undecided."""
    from fmuq.methods.sample_summary import order_statistic_ranks

    n = len(next(iter(found.values())))
    (low,), (high,) = order_statistic_ranks(n, [0.5])
    if low < 0 or high < 0:
        return f"per-repeat medians: {n} repeats cannot bound a median's 95 % interval (>= 6 can)"
    cells = [f"{k} {np.median(x):.3f} [{np.sort(x)[low]:.3f}, {np.sort(x)[high]:.3f}]" for k, x in found.items()
             if k != "bound"]
    return f"per-repeat medians with their 95 % interval (order statistics {low + 1} and {high + 1} of {n}): " + \
        ", ".join(cells)


def median_side(runs: list[dict]) -> dict:
    """One side's median repeat: the median of each time, and the runs' seconds of the repeat whose runs' sum
    is the median (a repeat's runs belong together: their sum and their median run)."""
    keys = ("wall", "last_result", "first_result", "storage", "prep", "prep_cpu", "server_prep_cpu")
    out = {k: float(np.median([r.get(k, 0.0) for r in runs])) for k in keys}
    middle = sorted(runs, key=lambda r: sum(r["seconds"]))[len(runs) // 2]
    return {**out, "seconds": middle["seconds"]}


if __name__ == "__main__":
    raise SystemExit(main())
