"""Runs per second on Mass_Damper ME (1 s, output every 0.01 s): naive FMPy loop vs fmuq serial vs fmuq
with N worker processes, in one run, plus the share of wall time spent in the results store.

    python bench/bench_runs.py [--runs 2000] [--naive-runs 150] [--workers 2] [--repeat 2] [--fmu PATH]
                               [--executor-check]

Targets (issue 4): fmuq with 2 workers >= 5x the naive loop, parallel efficiency >= 0.9, storage < 2 %.
The fmuq timings are whole `run_study` calls: worker start-up, checkpoint writes and results.nc included.
"""

from __future__ import annotations

import argparse
import os
import importlib.util
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

STUDY = """
[model]
fmu = "{fmu}"
fmi_type = "ModelExchange"
stop = 1.0
output_interval = 0.01

[uncertain.stiffness]
variable = "spring.c"
distribution = "uniform"
lower = 9000.0
upper = 11000.0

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

[results]
dir = "{results}"
"""


def mass_damper_fmu() -> Path:
    spec = importlib.util.spec_from_file_location("vendor_fmu", REPO / "studies" / "vendor_fmu.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.vendor_fmu()


def naive_rate(fmu: Path, study, plan, runs: int) -> float:
    """The baseline: one fmpy.simulate_fmu(path) call per run (extract + load + instantiate every time)."""
    from fmpy import simulate_fmu

    t0 = time.perf_counter()
    for i in range(runs):
        values = study.realise(plan.germ[i % plan.runs]).parameters
        simulate_fmu(str(fmu), fmi_type="ModelExchange", stop_time=1.0, output_interval=0.01,
                     start_values=values, output=["y"])
    return runs / (time.perf_counter() - t0)


def fmuq_rate(study, plan, executor: str, workers: int) -> tuple[float, ...]:
    """runs/s, storage share of wall time, mean seconds inside a run, share of worker time in runs,
    runs/s after the first result (without the one-off start-up of the workers)."""
    from fmuq.orchestrate import run_study

    timings: dict = {}
    ds = run_study(study, plan, fresh=True, progress=False, executor=executor, workers=workers,
                   timings=timings)
    busy = float(ds.seconds.sum()) / (workers * timings["wall"])
    steady = (timings["runs"] - 1) / (timings["wall"] - timings["first_result"])
    return (timings["runs"] / timings["wall"], timings["storage"] / timings["wall"],
            float(ds.seconds.mean()), busy, steady)


def executor_check(workers: int, runs: int = 300, sleep: float = 0.02) -> None:
    """The executor alone: a test FMU that sleeps `sleep` s per run needs no CPU, so its parallel
    efficiency (after start-up) shows fmuq's own overhead even on a machine whose cores are busy."""
    import os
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
    parser.add_argument("--runs", type=int, default=2000, help="runs per fmuq measurement")
    parser.add_argument("--naive-runs", type=int, default=150, help="runs of the naive loop")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=2, help="alternating rounds; the best of each is kept")
    parser.add_argument("--fmu", type=Path, help="Mass_Damper.fmu (default: studies/vendor_fmu.py)")
    parser.add_argument("--executor-check", action="store_true",
                        help="also measure the executor alone with a sleeping test FMU (needs pythonfmu)")
    args = parser.parse_args()

    import xarray as xr

    from fmuq.methods import get_method
    from fmuq.study import load_study

    # xarray imports dask and scipy on its first Dataset (~0.7 s here): a one-off cost of the
    # process, not of storage, paid before the clocks start (as in any session that used xarray)
    xr.Dataset({"warm": ("x", [0.0])})

    fmu = (args.fmu or mass_damper_fmu()).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.toml"
        path.write_text(STUDY.format(fmu=fmu, runs=args.runs, results=Path(tmp) / "results"))
        study = load_study(path)
        plan = get_method("montecarlo").design(study)

        # the modes alternate, `repeat` times, and each keeps its best round: on a shared machine that
        # compares them under similar load instead of whoever happened to run during a quiet minute
        naive = 0.0
        best = {"serial": (0.0,), "processes": (0.0,)}
        for _ in range(args.repeat):
            naive = max(naive, naive_rate(fmu, study, plan, args.naive_runs))
            for executor, workers in (("serial", 1), ("processes", args.workers)):
                measured = fmuq_rate(study, plan, executor, workers)
                if measured[0] > best[executor][0]:
                    best[executor] = measured
    (serial, serial_storage, serial_run, serial_busy, serial_steady) = best["serial"]
    (parallel, parallel_storage, parallel_run, parallel_busy, parallel_steady) = best["processes"]

    efficiency = parallel / (args.workers * serial)
    print(f"Mass_Damper ME, 1 s, output every 0.01 s; {args.runs} fmuq runs, {args.naive_runs} naive runs, "
          f"best of {args.repeat}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"{'':28s}{'runs/s':>10s}{'x naive':>10s}{'storage':>10s}")
    print(f"{'naive fmpy.simulate_fmu loop':28s}{naive:10.1f}{1.0:10.2f}{'-':>10s}")
    print(f"{'fmuq serial':28s}{serial:10.1f}{serial / naive:10.2f}{serial_storage:10.2%}")
    label = f"fmuq processes, {args.workers} workers"
    print(f"{label:28s}{parallel:10.1f}{parallel / naive:10.2f}{parallel_storage:10.2%}")
    print(f"parallel efficiency {efficiency:.3f}  (rate with {args.workers} workers / ({args.workers} x serial))")
    print(f"after the first result (worker start-up excluded): serial {serial_steady:.1f} runs/s, "
          f"{args.workers} workers {parallel_steady:.1f} runs/s = {parallel_steady / naive:.2f}x naive, "
          f"efficiency {parallel_steady / (args.workers * serial_steady):.3f}")
    print(f"mean time inside one run: serial {serial_run * 1e3:.2f} ms, {args.workers} workers "
          f"{parallel_run * 1e3:.2f} ms (a longer run in the workers means CPU contention, not fmuq overhead)")
    print(f"share of worker wall time spent inside runs: serial {serial_busy:.3f}, "
          f"{args.workers} workers {parallel_busy:.3f} (the rest: start-up, pipes, storage, finalise)")
    if args.executor_check:
        executor_check(args.workers)
    print(f"targets: >= 5x naive with 2 workers: {parallel / naive >= 5}, efficiency >= 0.9: "
          f"{efficiency >= 0.9}, storage < 2 %: {max(serial_storage, parallel_storage) < 0.02}")


if __name__ == "__main__":
    main()
