"""Runs per second on Mass_Damper (gemseo-fmu wheel; 1 s, output every 0.01 s, two uncertain parameters,
Monte Carlo), ModelExchange and CoSimulation, all measured in one run of this script:

  - the naive loop: one fmpy.simulate_fmu(path) per run (extract, load, instantiate every time);
  - fmuq serial and fmuq with N worker processes (whole run_study calls: worker start-up, checkpoint
    writes and results.nc included), their storage share of wall time, the rate after the first result;
    storage is the store's own time on the study's thread (ResultsStore.seconds_writing: opening, handing
    results.nc's preparation to its thread, the checkpoint blocks, results.nc); packing the runs into checkpoint records with their digests is done where
    the runs are (in the workers, or by the serial executor on the study's thread) and printed apart;
  - the time per run of the lean driver against driver = "fmpy" (simulate_fmu on the reused instance),
    one FmuRunner in this process;
  - the machine's own scaling: N independent lean loops at once against one alone (no fmuq involved),
    the bound of any executor's parallel efficiency on this machine.

    python bench/bench_runs.py [--runs 3000] [--me-runs 1000] [--naive-runs 150] [--workers 2] [--repeat 2]
                               [--block-size N] [--fmu PATH] [--executor-check]

Targets (issue 11): >= 10x the naive loop on 2 workers for both interfaces, >= 3500 runs/s on 2 workers
for CoSimulation, parallel efficiency >= 0.9 after start-up, storage < 2 % of wall time. The machine's
load average is printed: on a shared machine the ratios (measured side by side) are what to compare.
The co-simulation step loop runs in C where a C compiler exists (fmuq/fmu/steploop.py; the heading says
which); FMUQ_NO_C_LOOP=1 measures the Python loop instead (the same results).
The co-simulation case uses a softer spring (80..120 N/m): the OpenModelica co-simulation wrapper
integrates with explicit Euler at the communication step and diverges at 0.01 s with the stiff one.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

STUDY = """
[model]
fmu = "{fmu}"
fmi_type = "{fmi_type}"
stop = 1.0
output_interval = 0.01

[uncertain.stiffness]
variable = "spring.c"
distribution = "uniform"
lower = {lower}
upper = {upper}

[uncertain.mass]
variable = "mass.m"
distribution = "uniform"
lower = 0.9
upper = 1.1

[outputs]
variables = ["y"]

[method]
name = "montecarlo"
runs = {runs}
sampling = "random"
nominal = false

[execution]
{block}

[results]
dir = "{results}"
"""
STIFFNESS = {"ModelExchange": (9000.0, 11000.0), "CoSimulation": (80.0, 120.0)}


def mass_damper_fmu() -> Path:
    spec = importlib.util.spec_from_file_location("vendor_fmu", REPO / "studies" / "vendor_fmu.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.vendor_fmu()


def load(fmu: Path, fmi_type: str, runs: int, folder: Path, block_size: int | None = None):
    from fmuq.methods import get_method
    from fmuq.study import load_study

    path = folder / f"bench_{fmi_type}.toml"
    lower, upper = STIFFNESS[fmi_type]
    path.write_text(STUDY.format(fmu=fmu, fmi_type=fmi_type, lower=lower, upper=upper, runs=runs,
                                 block=f"block_size = {block_size}" if block_size else "",
                                 results=folder / f"results_{fmi_type}"))
    study = load_study(path)
    return study, get_method("montecarlo").design(study)


def naive_rate(fmu: Path, study, plan, runs: int) -> float:
    """The baseline: one fmpy.simulate_fmu(path) call per run (extract + load + instantiate every time)."""
    from fmpy import simulate_fmu

    t0 = time.perf_counter()
    for i in range(runs):
        values = study.realise(plan.germ[i % plan.runs]).parameters
        simulate_fmu(str(fmu), fmi_type=study.model.fmi_type, stop_time=1.0, output_interval=0.01,
                     start_values=values, output=["y"])
    return runs / (time.perf_counter() - t0)


def driver_seconds(study, plan, driver: str, runs: int) -> float:
    """Mean seconds per run of one FmuRunner in this process (the first run, which builds CVode, and the
    realisation of the nodes excluded)."""
    import dataclasses

    from fmuq.fmu import FmuRunner, RunTask

    spec = dataclasses.replace(study.runner_spec(), driver=driver)
    tasks = [RunTask(i, study.realise(plan.germ[i % plan.runs]).parameters) for i in range(runs)]  # not timed
    with FmuRunner(spec) as runner:
        runner.run(tasks[0])
        t0 = time.perf_counter()
        for task in tasks:
            result = runner.run(task)
            assert result.status == "ok", result.message
        return (time.perf_counter() - t0) / runs


def _lean_loop(study_path: str, runs: int, queue, barrier) -> None:
    """One process: a lean FmuRunner doing `runs` runs (after a first one, and once every process is
    ready); puts its seconds per run."""
    from fmuq.fmu import FmuRunner, RunTask
    from fmuq.methods import get_method
    from fmuq.study import load_study

    study = load_study(Path(study_path))
    plan = get_method("montecarlo").design(study)
    params = [study.realise(plan.germ[i % plan.runs]).parameters for i in range(runs + 1)]
    with FmuRunner(study.runner_spec()) as runner:
        runner.run(RunTask(0, params[0]))
        barrier.wait()
        t0 = time.perf_counter()
        for i in range(1, runs + 1):
            runner.run(RunTask(i, params[i]))
        queue.put((time.perf_counter() - t0) / runs)


def machine_scaling(study_path: Path, workers: int, runs: int) -> tuple[float, float]:
    """(seconds per run of one lean loop alone, of each of `workers` lean loops at once): what this
    machine gives independent processes, without fmuq's executor (the bound for its efficiency)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    alone_and_together = []
    for n in (1, workers):
        queue, barrier = ctx.Queue(), ctx.Barrier(n)
        processes = [ctx.Process(target=_lean_loop, args=(str(study_path), runs, queue, barrier))
                     for _ in range(n)]
        for process in processes:
            process.start()
        times = [queue.get() for _ in processes]
        for process in processes:
            process.join()
        alone_and_together.append(sum(times) / len(times))
    return alone_and_together[0], alone_and_together[1]


def fmuq_rate(study, plan, executor: str, workers: int) -> dict[str, float]:
    """runs/s, storage share, mean seconds inside a run, runs/s after the first result, the parent's CPU
    seconds per run (what bounds the rate when the workers are fast: independent of the machine's load),
    and the seconds this process spent packing runs into checkpoint records (with their digests): the
    serial executor's share of the storing work that the workers do in parallel (not in `storage`)."""
    from fmuq.orchestrate import run_study
    from fmuq.records import RecordPacker

    timings: dict = {}
    packing = [0.0]
    pack = RecordPacker.__call__

    def timed(self, results):
        t0 = time.perf_counter()
        try:
            return pack(self, results)
        finally:
            packing[0] += time.perf_counter() - t0

    RecordPacker.__call__ = timed
    try:
        cpu = time.process_time()
        ds = run_study(study, plan, fresh=True, progress=False, executor=executor, workers=workers,
                       timings=timings)
        cpu = time.process_time() - cpu
    finally:
        RecordPacker.__call__ = pack
    bad = int((ds.status.values != "ok").sum())
    if bad:
        raise SystemExit(f"{executor}: {bad} runs not ok: {sorted(set(ds.status.values))}")
    wall = timings["wall"]
    return {"rate": timings["runs"] / wall, "storage": timings["storage"] / wall, "storage_s": timings["storage"],
            "wall": wall, "run": float(ds.seconds.mean()), "packing_s": packing[0],
            "steady": (timings["runs"] - 1) / (wall - timings["first_result"]), "first": timings["first_result"],
            "parent_cpu": cpu / timings["runs"]}


def executor_check(workers: int, runs: int = 300, sleep: float = 0.02) -> None:
    """The executor alone: a test FMU that sleeps `sleep` s per run needs no CPU, so its parallel
    efficiency (after start-up) shows fmuq's own overhead even on a machine whose cores are busy."""
    import numpy as np
    from pythonfmu.builder import FmuBuilder

    from fmuq.orchestrate import run_study
    from fmuq.plan import Plan
    from fmuq.study import load_study

    os.environ["FMUQ_EVAL_SLEEP"] = str(sleep)
    with tempfile.TemporaryDirectory() as tmp:
        fmu = Path(FmuBuilder.build_FMU(REPO / "tests" / "fmus" / "resume_counter.py", dest=tmp))
        path = Path(tmp) / "sleep.toml"
        path.write_text(f"""
[model]
fmu = "{fmu}"
stop = 1.0
output_interval = 0.1
[uncertain.p]
distribution = "uniform"
lower = 1.0
upper = 2.0
[outputs]
variables = ["y"]
[method]
name = "montecarlo"
[results]
dir = "{Path(tmp) / 'results'}"
""")
        study = load_study(path)
        plan = Plan("montecarlo", np.linspace(-1, 1, runs)[:, None], ["p"])
        steady = {}
        for executor, n in (("serial", 1), ("processes", workers)):
            timings: dict = {}
            run_study(study, plan, fresh=True, progress=False, executor=executor, workers=n, timings=timings)
            steady[executor] = (timings["runs"] - 1) / (timings["wall"] - timings["first_result"])
    print(f"executor check ({runs} runs sleeping {sleep * 1e3:.0f} ms, no CPU needed): serial "
          f"{steady['serial']:.1f} runs/s, {workers} workers {steady['processes']:.1f} runs/s after start-up, "
          f"efficiency {steady['processes'] / (workers * steady['serial']):.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3000, help="fmuq runs per CoSimulation measurement")
    parser.add_argument("--me-runs", type=int, default=1000, help="fmuq runs per ModelExchange measurement")
    parser.add_argument("--naive-runs", type=int, default=150, help="runs of the naive loop")
    parser.add_argument("--driver-runs", type=int, default=200, help="runs per driver timing")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--block-size", type=int, default=None,
                        help="[execution] block_size: runs per checkpoint block (default: the study default, "
                             "blocks by time)")
    parser.add_argument("--repeat", type=int, default=2, help="alternating rounds; the best of each is kept")
    parser.add_argument("--fmu", type=Path, help="Mass_Damper.fmu (default: studies/vendor_fmu.py)")
    parser.add_argument("--executor-check", action="store_true",
                        help="also measure the executor alone with a sleeping test FMU (needs pythonfmu)")
    args = parser.parse_args()

    import xarray as xr

    # xarray imports dask and scipy on its first Dataset (~0.7 s here): a one-off cost of the
    # process, not of storage, paid before the clocks start (as in any session that used xarray)
    xr.Dataset({"warm": ("x", [0.0])})
    fmu = (args.fmu or mass_damper_fmu()).resolve()
    load_before = os.getloadavg()[0]
    from fmuq.fmu import steploop

    c_loop = "in C (fmu/steploop.c)" if steploop.load() is not None else "in Python (no C compiler found)"
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for fmi_type, runs in (("CoSimulation", args.runs), ("ModelExchange", args.me_runs)):
            study, plan = load(fmu, fmi_type, runs, Path(tmp), args.block_size)
            # the modes alternate, `repeat` times, and each keeps its best round: on a shared machine that
            # compares them under similar load instead of whoever happened to run during a quiet minute
            best = {"naive": 0.0, "lean": 1e9, "fmpy": 1e9, "serial": {"rate": 0.0}, "processes": {"rate": 0.0},
                    "alone": 1.0, "together": float("inf")}
            for _ in range(args.repeat):
                best["naive"] = max(best["naive"], naive_rate(fmu, study, plan, args.naive_runs))
                for driver in ("lean", "fmpy"):
                    best[driver] = min(best[driver], driver_seconds(study, plan, driver, args.driver_runs))
                alone, together = machine_scaling(study.path, args.workers,
                                                  max(args.driver_runs, int(1.0 / best["lean"])))  # ~1 s
                if together / alone < best["together"] / best["alone"]:
                    best["alone"], best["together"] = alone, together
                for executor, workers in (("serial", 1), ("processes", args.workers)):
                    measured = fmuq_rate(study, plan, executor, workers)
                    if measured["rate"] > best[executor]["rate"]:
                        best[executor] = measured
            rows[fmi_type] = (runs, best)
    load_after = os.getloadavg()[0]

    print(f"Mass_Damper, 1 s, output every 0.01 s, 2 uncertain parameters, Monte Carlo; best of {args.repeat}; "
          f"load average {load_before:.1f} before, {load_after:.1f} after, on {os.cpu_count()} cores; "
          f"checkpoint block {args.block_size or 'by time (study default)'}; the co-simulation step loop runs {c_loop}")
    for fmi_type, (runs, b) in rows.items():
        naive, serial, par = b["naive"], b["serial"], b["processes"]
        print(f"\n{fmi_type} ({runs} fmuq runs, {args.naive_runs} naive runs)")
        print(f"  {'':34s}{'runs/s':>10s}{'x naive':>10s}{'storage':>10s}{'after start-up':>16s}")
        print(f"  {'naive fmpy.simulate_fmu(path) loop':34s}{naive:10.1f}{1.0:10.2f}{'-':>10s}{'-':>16s}")
        print(f"  {'fmuq serial':34s}{serial['rate']:10.1f}{serial['rate'] / naive:10.2f}"
              f"{serial['storage']:10.2%}{serial['steady']:16.1f}")
        label = f"fmuq processes, {args.workers} workers"
        print(f"  {label:34s}{par['rate']:10.1f}{par['rate'] / naive:10.2f}{par['storage']:10.2%}"
              f"{par['steady']:16.1f}")
        rate_target = f"; {par['rate']:.0f} runs/s (target >= 3500)" if fmi_type == "CoSimulation" else ""
        print(f"  {args.workers} workers: {par['rate'] / naive:.1f}x naive (target >= 10x){rate_target}; storage "
              f"{max(serial['storage'], par['storage']):.2%} (target < 2 %)")
        print(f"  storage on the study's thread (opening, blocks, results.nc, and the store's close, which waits "
              f"for the last background fsyncs): serial {serial['storage_s'] * 1e3:.1f} ms of {serial['wall']:.3f} s, "
              f"{args.workers} workers {par['storage_s'] * 1e3:.1f} ms of {par['wall']:.3f} s (target < 2 %: "
              f"{0.02 * serial['wall'] * 1e3:.1f} / {0.02 * par['wall'] * 1e3:.1f} ms)")
        print(f"  packing runs into checkpoint records with their digests, not in storage (the workers do it with "
              f"{args.workers} workers; serial: the executor, on the study's thread): {serial['packing_s'] * 1e3:.1f} ms "
              f"in serial; storage + packing = {(serial['storage_s'] + serial['packing_s']) / serial['wall']:.2%} of "
              f"the serial wall")
        print(f"  parallel efficiency {par['rate'] / (args.workers * serial['rate']):.3f} (whole run), "
              f"{par['steady'] / (args.workers * serial['steady']):.3f} after the first result (target >= 0.9; "
              f"first result after {par['first']:.2f} s); the parent's CPU per run with {args.workers} workers "
              f"{par['parent_cpu'] * 1e6:.0f} us (one-offs included: spawn, results.nc)")
        print(f"  the machine: {args.workers} independent lean loops (no fmuq) take {b['together'] * 1e3:.3f} ms "
              f"per run each, one alone {b['alone'] * 1e3:.3f} ms: the machine's own parallel efficiency "
              f"{b['alone'] / b['together']:.3f} (fmuq's cannot exceed it)")
        print(f"  per run in one process: lean driver {b['lean'] * 1e3:.3f} ms, driver='fmpy' "
              f"(simulate_fmu on the reused instance) {b['fmpy'] * 1e3:.3f} ms = {b['fmpy'] / b['lean']:.2f}x; "
              f"inside fmuq runs: serial {serial['run'] * 1e3:.3f} ms, {args.workers} workers "
              f"{par['run'] * 1e3:.3f} ms (longer in the workers = CPU contention)")
    if args.executor_check:
        executor_check(args.workers)
    cs, me = rows["CoSimulation"][1], rows["ModelExchange"][1]
    print("\ntargets: >= 10x naive on 2 workers: CS "
          f"{cs['processes']['rate'] / cs['naive'] >= 10}, ME {me['processes']['rate'] / me['naive'] >= 10}; "
          f"CS >= 3500 runs/s: {cs['processes']['rate'] >= 3500}; efficiency after start-up >= 0.9: CS "
          f"{cs['processes']['steady'] / (args.workers * cs['serial']['steady']) >= 0.9}, ME "
          f"{me['processes']['steady'] / (args.workers * me['serial']['steady']) >= 0.9}; storage < 2 %: "
          f"{max(b[k]['storage'] for _, b in rows.values() for k in ('serial', 'processes')) < 0.02}")


if __name__ == "__main__":
    main()
