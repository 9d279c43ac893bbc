"""Scale: a CoSimulation Monte Carlo of 10^3, 10^4 and 10^5 runs (Mass_Damper, 1 s, output every 0.01 s,
two uncertain parameters) on N worker processes: runs/s and the parent's peak memory at each size.

    python bench/bench_scale.py [--sizes 1000 10000 100000] [--workers 2] [--block-size N] [--fmu PATH]

Each size runs in a fresh process (so its peak resident memory is its own; workers are separate
processes and not counted). Targets (issue 11): parent peak below 500 MB, a rate that does not fall as
the run count grows. The machine's load average is printed (a shared machine slows every size alike).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import machine  # bench/machine.py: the side processes' environment

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def one(size: int, workers: int, fmu: Path, block_size: int | None) -> dict:
    """One study of `size` runs in this process; returns the rates and the peak memory."""
    sys.path.insert(0, str(REPO / "bench"))
    from bench_runs import load

    import xarray as xr

    from fmuq.orchestrate import run_study

    # xarray imports dask and scipy on its first Dataset: a one-off of the process (any session that
    # used xarray has paid it), measured and reported apart, not counted as storage (as in bench_runs)
    warm = time.perf_counter()
    xr.Dataset({"warm": ("x", [0.0])})
    warm = time.perf_counter() - warm
    with tempfile.TemporaryDirectory() as tmp:
        study, plan = load(fmu, "CoSimulation", size, Path(tmp), block_size)
        timings: dict = {}
        began = time.perf_counter()
        ds = run_study(study, plan, fresh=True, progress=False, executor="processes", workers=workers,
                       timings=timings)
        wall = time.perf_counter() - began
        ok = int((ds.status.values == "ok").sum())
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux
    return {"runs": size, "ok": ok, "wall": wall, "rate": size / wall,
            "steady": (size - 1) / (timings["wall"] - timings["first_result"]),
            "storage": timings["storage"] / timings["wall"], "peak_mb": peak, "xarray_warm": warm}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--fmu", type=Path)
    parser.add_argument("--block-size", type=int, default=0,
                        help="[execution] block_size (checkpoint block; default: the study default, by time)")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.fmu is None:
        sys.path.insert(0, str(REPO / "bench"))
        from bench_runs import mass_damper_fmu

        args.fmu = mass_damper_fmu().resolve()
    if args.one:
        print(json.dumps(one(args.one, args.workers, args.fmu, args.block_size or None)))
        return
    print(f"Mass_Damper CoSimulation Monte Carlo on {args.workers} workers; {os.cpu_count()} cores; "
          f"checkpoint block {args.block_size or 'by time (study default)'}")
    print(f"{'runs':>8s}{'ok':>8s}{'wall s':>9s}{'runs/s':>9s}{'after 1st':>11s}{'storage':>9s}"
          f"{'parent peak MB':>16s}{'load before/after':>19s}{'xarray warm-up s':>18s}")
    env = machine.side_environment(REPO)
    for size in args.sizes:
        before = os.getloadavg()[0]
        out = subprocess.run([sys.executable, __file__, "--one", str(size), "--workers", str(args.workers),
                              "--fmu", str(args.fmu), "--block-size", str(args.block_size)], env=env, capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"{r['runs']:8d}{r['ok']:8d}{r['wall']:9.1f}{r['rate']:9.0f}{r['steady']:11.0f}"
              f"{r['storage']:9.2%}{r['peak_mb']:16.0f}{before:10.1f}/{os.getloadavg()[0]:<8.1f}"
              f"{r['xarray_warm']:10.2f}", flush=True)


if __name__ == "__main__":
    main()
