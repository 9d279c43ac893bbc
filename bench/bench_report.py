"""How long the report takes, against a baseline measured in the same run.

    python bench/bench_report.py [--workers 2] [--wheel-loader]

1. A 600-run, 101-time, one-output Monte Carlo study (an in-process results dataset: y = a(t) + b(t) x
   + noise): the analysis (fmuq.methods, for reference) and the report (write_report: figures, tables,
   report.html), against the baseline "one figure per kind and per histogram time, drawn one after
   another" (the report's layout before issue 12: evolution, heat map, a histogram/PDF figure per time).
2. The rack-stop study's shape (10 outputs, 5001 times, collocation) in-process: report on 1 process and on
   the pool, against the baseline.
3. With --wheel-loader: `fmuq run studies/wheel_loader_rackstop.toml --fresh` end to end (needs
   `python -m fmus.build`) in a fresh process, --repeat times: the wall time of the whole command, and per
   phase (imports, preflight, runs, analysis, statistics.nc, figures, the rest of the report) the wall and
   CPU time of the parent process (timers wrapped around fmuq's phase functions), with the load average.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import machine  # bench/machine.py: the side processes' environment

import numpy as np
import xarray as xr

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fmuq.distributions import make_distribution  # noqa: E402
from fmuq.methods import get_method  # noqa: E402
from fmuq.report import evolution, histogram_pdf, temporal_distribution, write_report  # noqa: E402
from fmuq.report.figures import save  # noqa: E402
from fmuq.report.labels import annotate  # noqa: E402


@dataclass
class _Method:
    name: str
    options: dict = field(default_factory=dict)


@dataclass
class _Uncertain:
    name: str
    germ_names: list


@dataclass
class BenchStudy:
    """What the methods read of a Study."""
    outputs: list
    method: _Method
    dist: object = field(default_factory=lambda: make_distribution("normal", mean=1.0, std=0.1))
    digest: str = "bench"

    germ_names = property(lambda self: ["x"])
    germs = property(lambda self: [self.dist.germ])
    distributions = property(lambda self: [self.dist])
    uncertain = property(lambda self: [_Uncertain("x", ["x"])])


def mc_results(runs: int = 600, n_time: int = 101) -> tuple[BenchStudy, xr.Dataset]:
    study = BenchStudy(["y"], _Method("montecarlo", {"runs": runs, "seed": 1}))
    plan = get_method("montecarlo").design(study)
    t = np.linspace(0.0, 10.0, n_time)
    x = study.dist.to_physical(plan.germ[:, 0])
    rng = np.random.default_rng(0)
    y = (1 + t) + (2 + np.sin(t)) * x[:, None] + 0.05 * rng.standard_normal((len(x), n_time))
    ds = xr.Dataset({"y": (("run", "time"), y, {"units": "N", "long_name": "a pin force"})},
                    coords={"run": np.arange(len(x)), "time": t, "xi_x": ("run", plan.germ[:, 0]), "x": ("run", x)})
    ds["status"] = ("run", np.array(["ok"] * len(x)))
    ds.attrs.update({k: v for k, v in plan.info.items()}, study_path="bench.toml", study_text="")
    return study, ds


def wide_results(n_out: int = 10, n_time: int = 5001) -> tuple[BenchStudy, xr.Dataset]:
    """The wheel-loader study's shape without its FMU: collocation (5 terms, 15 nodes), 10 outputs, 5001
    times, impacts where the input scatters, 8 histogram times."""
    t = np.linspace(0.0, 100.0, n_time)
    pdf_times = [26.78, 26.8, 50.16, 50.18, 70.26, 70.28, 92.06, 92.08]
    study = BenchStudy([f"F{k}" for k in range(n_out)],
                       _Method("collocation", {"terms": 5, "points": 15, "pdf_times": pdf_times}))
    plan = get_method("collocation").design(study)
    x = study.dist.to_physical(plan.germ[:, 0])
    impact = sum(np.exp(-((t - c) / 0.05) ** 2) for c in (26.78, 50.16, 70.26, 92.06))
    data = {}
    for k in range(n_out):
        y = (1e5 * (k + 1)) * (1 + 0.1 * np.sin(t / 7)) + 2e5 * impact * (x[:, None] ** 2)
        data[f"F{k}"] = (("run", "time"), y, {"units": "N", "long_name": f"pin force {k}"})
    ds = xr.Dataset(data, coords={"run": np.arange(len(x)), "time": t, "xi_x": ("run", plan.germ[:, 0]),
                                  "x": ("run", x)})
    ds["status"] = ("run", np.array(["ok"] * len(x)))
    ds.attrs.update({k: v for k, v in plan.info.items()}, study_path="wide.toml", study_text="")
    return study, ds


def cpu_and_wall(fn) -> tuple[float, float]:
    """(CPU seconds of this process, wall seconds): on a busy machine the CPU time is the work itself."""
    cpu, wall = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - cpu, time.perf_counter() - wall


def bench_wide(workers: int) -> None:
    study, results = wide_results()
    method = get_method("collocation")
    cpu_a, wall_a = cpu_and_wall(lambda: method.analyze(results, study))
    stats = method.analyze(results, study)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cpu_1, wall_1 = cpu_and_wall(lambda: write_report(results, stats, tmp / "serial", workers=1))
        _, wall_2 = cpu_and_wall(lambda: write_report(results, stats, tmp / "pool", workers=workers))
        n_fig = len(list((tmp / "pool" / "figures").glob("*.png")))
        cpu_b, wall_b = cpu_and_wall(lambda: baseline_report(results, stats, tmp / "baseline"))
        n_base = len(list((tmp / "baseline").glob("*.png")))
    print("10 outputs x 5001 times (collocation, 8 histogram times; the rack-stop study's shape)")
    print(f"  analysis                                     cpu {cpu_a:7.2f} s  wall {wall_a:7.2f} s")
    print(f"  baseline report ({n_base} figures, serial)       cpu {cpu_b:7.2f} s  wall {wall_b:7.2f} s")
    print(f"  write_report ({n_fig} figures), 1 process        cpu {cpu_1:7.2f} s  wall {wall_1:7.2f} s")
    print(f"  write_report ({n_fig} figures), {workers} workers                        wall {wall_2:7.2f} s"
          f"   ({wall_1 / wall_2:.2f}x the serial one, {wall_b / wall_2:.2f}x the baseline)")


def baseline_report(results: xr.Dataset, stats: xr.Dataset, outdir: Path) -> None:
    """The earlier layout: evolution, heat map and one histogram/PDF figure per stored time, serially."""
    stats = annotate(stats, results)
    times = [float(t) for t in stats["pdf_time"].values]
    for output in [str(o) for o in stats["output"].values]:
        save(evolution(stats, output, times), outdir / f"evolution_{output}.png")
        save(temporal_distribution(stats, output), outdir / f"temporal_{output}.png")
        for t in times:
            save(histogram_pdf(stats, output, t), outdir / f"histogram_{output}_t{t:g}.png")


def best_of(fn, repeat: int = 3) -> float:
    out = []
    for _ in range(repeat):
        began = time.perf_counter()
        fn()
        out.append(time.perf_counter() - began)
    return min(out)


def bench_small(workers: int) -> None:
    study, results = mc_results()
    method = get_method("montecarlo")
    stats = method.analyze(results, study)
    analysis = best_of(lambda: method.analyze(results, study))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        baseline = best_of(lambda: baseline_report(results, stats, tmp / "baseline"))
        report = best_of(lambda: write_report(results, stats, tmp / "report", workers=workers))
        cpu = min(cpu_and_wall(lambda: write_report(results, stats, tmp / "report", workers=1))[0] for _ in range(3))
        n_fig = len(list((tmp / "report" / "figures").glob("*.png")))
        n_base = len(list((tmp / "baseline").glob("*.png")))
    print(f"600 runs x 101 times x 1 output (Monte Carlo, {stats.sizes['pdf_time']} histogram times)")
    print(f"  analysis (methods.montecarlo.analyze)      {analysis:7.3f} s")
    print(f"  baseline report ({n_base} figures, serial)      {baseline:7.3f} s")
    print(f"  write_report ({n_fig} figures, report.html)   {report:7.3f} s   ({baseline / report:.2f}x faster)")
    print(f"  write_report CPU time, 1 process            {cpu:7.3f} s")
    print(f"  statistics + report                         {analysis + report:7.3f} s wall, "
          f"{analysis + cpu:.3f} s CPU   (target <= 1 s)")


def bench_wheel_loader(workers: int, repeat: int) -> None:
    fmu = REPO / "fmus" / "build" / "WheelLoader.fmu"
    if not fmu.is_file():
        print("wheel loader: fmus/build/WheelLoader.fmu missing (python -m fmus.build); skipped")
        return
    with tempfile.TemporaryDirectory() as tmp:
        text = (REPO / "studies" / "wheel_loader_rackstop.toml").read_text()
        text = text.replace('"../fmus/build/', f'"{(REPO / "fmus" / "build").as_posix()}/')
        text = text.replace('"data/', f'"{(REPO / "studies" / "data").as_posix()}/')
        text += f"\n[results]\ndir = \"{(Path(tmp) / 'out').as_posix()}\"\n"
        study = Path(tmp) / "wheel_loader_rackstop.toml"
        study.write_text(text)
        env = machine.side_environment(REPO)
        for k in range(repeat):
            load = os.getloadavg()[0]
            began = time.perf_counter()
            proc = subprocess.run([sys.executable, str(REPO / "bench" / "run_phases.py"), str(study), str(workers),
                                   repr(time.time())], cwd=REPO, capture_output=True, text=True, env=env)
            total = time.perf_counter() - began
            print(f"wheel loader rack stop, {workers} workers, run {k + 1}: end to end {total:.2f} s "
                  f"(target <= 10 s), exit {proc.returncode}, load average {load:.1f} before, "
                  f"{os.getloadavg()[0]:.1f} after")
            print(proc.stdout.rstrip() or proc.stderr[-2000:])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--wheel-loader", action="store_true")
    p.add_argument("--repeat", type=int, default=2, help="wheel-loader repeats")
    args = p.parse_args()
    bench_small(args.workers)
    bench_wide(args.workers)
    if args.wheel_loader:
        bench_wheel_loader(args.workers, args.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
