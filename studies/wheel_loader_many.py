"""Issue 13's 24-input wheel-loader study end to end: Morris screening, sparse chaos, Monte Carlo, one command.

    python studies/wheel_loader_many.py [--study studies/wheel_loader_many.toml] [--runs 1000] [--workers 2]
        (needs fmus/build/WheelLoader.fmu: python -m fmus.build)

The study file (24 uncertain quantities, 33 germs: pin tolerances, masses, a correlated payload mass and centre
of gravity, a 10-mode KL rack-stop force) is run three times through fmuq's Python API, each with its own
[method] and results folder (studies/results/wheel_loader_many_<method>/): `morris` (10 trajectories) for the
screening verdict, the study's own sparse chaos (OMP), and a seeded Monte Carlo (--runs). At the impact times
26.78 and 26.80 s it checks that the sparse chaos mean and std of every output lie inside the Monte Carlo 95 %
intervals, and writes comparison.md there. With k such checks (24 here) an exact surrogate falls outside about
k/20 pointwise 95 % intervals by chance, so the pass criterion is the simultaneous 95 % level (Bonferroni: each
interval at 1 - 0.05/k, from the same runs); the pointwise count is reported too. Exit code 0 when every
check passes, 1 otherwise.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fmuq.methods import get_method  # noqa: E402
from fmuq.orchestrate import run_study  # noqa: E402
from fmuq.study import MethodSpec, load_study  # noqa: E402

TIMES = (26.78, 26.8)
RESULTS = REPO / "studies" / "results"


def with_method(study, name: str, options: dict, results_dir: Path | None = None):
    s = copy.copy(study)
    s.method = MethodSpec(name, options)
    s.results_dir = results_dir or study.results_dir
    return s


def run(study, name: str, options: dict, results_dir: Path, workers: int, analyses: tuple[dict, ...] = ({},)):
    """The study with another [method], fresh, into results_dir: (statistics per analysis-option set, seconds,
    runs); each extra dict of analysis options re-analyses the same runs."""
    s = with_method(study, name, options, results_dir)
    method = get_method(name)
    started = time.perf_counter()
    plan = method.design(s)
    results = run_study(s, plan, fresh=True, progress=False, workers=workers)
    stats = [method.analyze(results, with_method(s, name, {**options, **extra})) for extra in analyses]
    return (stats[0] if len(stats) == 1 else stats), time.perf_counter() - started, plan.runs


def at(stats, name: str, output: str, times=TIMES) -> np.ndarray:
    grid = stats["time"].values
    idx = [int(np.argmin(np.abs(grid - t))) for t in times]
    assert np.abs(grid[idx] - np.asarray(times)).max() < 1e-9, "impact times off the output grid"
    return stats[name].sel(output=output).values[idx]


def inside(pce, mc, outputs, times=TIMES) -> tuple[list[list], bool]:
    """Per output and time: MC mean [CI], PCE mean, MC std [CI], PCE std, and whether both are inside."""
    rows, ok = [], True
    for out in outputs:
        m, lo, hi = (at(mc, k, out, times) for k in ("mean", "mean_ci_low", "mean_ci_high"))
        s, slo, shi = (at(mc, k, out, times) for k in ("std", "std_ci_low", "std_ci_high"))
        pm, ps = at(pce, "mean", out, times), at(pce, "std", out, times)
        for i, t in enumerate(times):
            good = bool(lo[i] <= pm[i] <= hi[i] and slo[i] <= ps[i] <= shi[i])
            ok &= good
            rows.append([out, t, m[i], lo[i], hi[i], pm[i], s[i], slo[i], shi[i], ps[i], good])
    return rows, ok


def count_inside(pce, mc, outputs, times=TIMES) -> int:
    """How many of the 2 x outputs x times values (mean and std separately) lie inside their intervals."""
    n = 0
    for out in outputs:
        for name in ("mean", "std"):
            value, low, high = (at(x, k, out, times) for x, k in ((pce, name), (mc, f"{name}_ci_low"),
                                                                    (mc, f"{name}_ci_high")))
            n += int(((low <= value) & (value <= high)).sum())
    return n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--study", type=Path, default=REPO / "studies" / "wheel_loader_many.toml")
    p.add_argument("--runs", type=int, default=1000, help="Monte Carlo runs")
    p.add_argument("--trajectories", type=int, default=10, help="Morris trajectories")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    study = load_study(args.study)
    outputs = list(study.outputs)
    base = RESULTS / args.study.stem
    lines = [f"# {args.study.name}: screening, sparse chaos and Monte Carlo", ""]

    morris, sec, n = run(study, "morris", {"trajectories": args.trajectories, "seed": 1}, base.with_name(
        base.name + "_morris"), args.workers)
    lines += [f"Morris ({n} runs, {sec:.0f} s): influential {morris.attrs['screening_influential']}; "
              f"inert {morris.attrs['screening_inert'] or 'none'}", ""]
    print(lines[-2], flush=True)
    star = morris["morris_mu_star"].max(dim="time")
    rel = star / star.max(dim="variable")
    lines += ["| quantity | " + " | ".join(outputs) + " |", "|---|" + "---|" * len(outputs)]
    for var in sorted(rel["variable"].values, key=lambda v: -float(rel.sel(variable=v).max())):
        lines.append(f"| {var} | " + " | ".join(f"{float(rel.sel(variable=var, output=o)):.3f}" for o in outputs)
                     + " |")
    lines.append("")

    pce, sec, n = run(study, study.method.name, dict(study.method.options), base, args.workers)
    terms = pce.attrs.get("sparse_terms")
    lines += [f"Sparse chaos ({pce.attrs.get('solver')}, {n} runs, {sec:.0f} s): degrees "
              f"{pce.attrs.get('sparse_orders')}, terms {terms}; largest corrected LOO at the impact times "
              f"{max(float(at(pce, 'loo_error', o).max()) for o in outputs):.2e}", ""]
    print(lines[-2], flush=True)
    checks = 2 * len(outputs) * len(TIMES)
    level = 1.0 - 0.05 / checks
    (mc, mc_sim), sec, n = run(study, "montecarlo", {"runs": args.runs, "seed": 7},
                               base.with_name(base.name + "_montecarlo"), args.workers,
                               analyses=({"confidence": 0.95}, {"confidence": level}))
    lines += [f"Monte Carlo ({n} runs, {sec:.0f} s)", ""]
    print(lines[-2], flush=True)

    rows, _ = inside(pce, mc, outputs)
    sim_rows, ok = inside(pce, mc_sim, outputs)
    lines += ["| output | t [s] | MC mean | MC 95 % CI | PCE mean | MC std | MC 95 % CI | PCE std | inside 95 % | "
              f"inside {100 * level:.2f} % |", "|---|---|---|---|---|---|---|---|---|---|"]
    for (o, t, m, lo, hi, pm, s, slo, shi, ps, good), sim in zip(rows, sim_rows):
        lines.append(f"| {o} | {t:g} | {m:.5g} | [{lo:.5g}, {hi:.5g}] | {pm:.5g} | {s:.4g} | [{slo:.4g}, {shi:.4g}] "
                     f"| {ps:.4g} | {'yes' if good else 'NO'} | {'yes' if sim[-1] else 'NO'} |")
    lines += ["", f"Pointwise 95 % intervals: {count_inside(pce, mc, outputs)} of {checks} values inside; "
              f"simultaneous 95 % (each at {100 * level:.2f} %): {'all inside' if ok else 'NOT all inside'}"]
    base.mkdir(parents=True, exist_ok=True)
    (base / "comparison.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[-len(rows) - 4:]))
    print(base / "comparison.md")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
