"""Sparse chaos over time series: one time-aggregated support vs the support chosen per time (per_time).

    python bench/bench_sparse_pertime.py [--section synthetic|phased|mass_damper|cost|all] [--seeds 6]
        [--mc-runs 2000]

Every figure is a per-time validation error, mean squared error of the surrogate at independent points /
the variance there, so each time counts alike whatever its variance:

- synthetic: two 20-input time series whose active inputs change over time (early: inputs 1-3 (mild) or
  1-3 and 8 (hard), small variance; late: inputs 4-7, large variance), scrambled Sobol designs of 60 and 100
  runs, 4000 uniform validation points; per design the median and worst error over the 41 times.
- phased: a known expansion of 24 orthonormal Legendre terms on 10 inputs, 6-7 of them active at a time
  (tests/test_sparse_pertime.py), 40 runs: the times whose variance is exact to 1e-8.
- mass_damper: studies/mass_damper_correlated.toml with sparse = true, points = 40, against `--mc-runs`
  Monte Carlo runs of the FMU (needs fmus/build/Mass_Damper.fmu: python studies/vendor_fmu.py); dense
  degree 2 and 3 on the same 40 runs beside.
- cost: 25 inputs, 100 runs, 5 outputs x 200 times, seconds of sparse_fit with and without per_time
  (ratio within one run; quote the load).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from fmuq import chaos  # noqa: E402
from fmuq.chaos.sparse import correction_factor  # noqa: E402
from fmuq.chaos.sparse_fit import sparse_fit  # noqa: E402
from fmuq.distributions import make_germ  # noqa: E402

TIMES = np.linspace(0, 1, 41)
TARGETS = {("hard", 60, True): " [target, 6 seeds: about 10 of 66 unwarned; before the cap on group searches 68 of 72]",
           ("hard", 60, False): " [previous session, 6 seeds: 9 of 80]",
           ("mild", 60, True): " [6 seeds: median of medians 5.4e-9, worst 4.2e-7; before the cap 1.7e-9 / 1.9e-9]"}
"""What the last measurement gave (notes: honest13), printed beside each figure for a re-run to compare."""


def series(x: np.ndarray, variant: str) -> np.ndarray:
    t = TIMES
    if variant == "mild":
        early = 0.05 * (1.2 - t) * (np.exp(0.5 * x[:, :1]) + x[:, 1:2] * x[:, 2:3])
        late = t**2 * (np.sin(1.5 * x[:, 3:4]) + 1 / (2 + x[:, 4:5]) + 0.4 * x[:, 5:6] * x[:, 6:7])
    else:
        early = 0.05 * (1.2 - t) * (np.exp(0.8 * x[:, :1] * x[:, 1:2]) + x[:, 2:3] ** 2 * x[:, 7:8])
        late = t**2 * (1 / (1.6 + 0.5 * x[:, 3:4] + 0.3 * x[:, 4:5] * x[:, 5:6]) + np.sin(2 * x[:, 6:7]))
    return early + late


def validation(families, indices, coefficients, X, Y) -> np.ndarray:
    pred = chaos.Basis(families, indices).evaluate(X) @ coefficients
    var = Y.var(axis=0)
    return np.mean((pred - Y) ** 2, axis=0) / np.where(var > 0, var, 1.0)


def both(families, xi, y) -> dict[bool, tuple]:
    out = {}
    for per_time in (False, True):
        t0 = time.perf_counter()
        sf = sparse_fit(families, xi, y, solver="auto", max_order=10, per_time=per_time)
        out[per_time] = (sf, time.perf_counter() - t0)
    return out


def synthetic(seeds: int) -> None:
    d = 20
    germs = [make_germ("legendre") for _ in range(d)]
    families = [g.polynomials() for g in germs]
    Xv = np.random.default_rng(99).uniform(-1, 1, (4000, d))
    for variant in ("mild", "hard"):
        Yv = series(Xv, variant)
        for n in (60, 100):
            rows = {False: [], True: []}
            loos = {False: [], True: []}
            for seed in range(seeds):
                xi = np.asarray(chaos.design_nodes("sobol", n, germs, seed=seed), float)
                for per_time, (sf, _) in both(families, xi, series(xi, variant)).items():
                    rows[per_time].append(validation(families, sf.indices, sf.coefficients, Xv, Yv))
                    loos[per_time].append(sf.loo_error)
            for per_time, vals in rows.items():
                v, loo = np.array(vals), np.array(loos[per_time])
                med = np.median(v, axis=1)
                print(f"synthetic {variant:4s} n={n:3d} {'per-time  ' if per_time else 'aggregated'}: per design "
                      f"median {' '.join(f'{m:.1e}' for m in med)} | median of medians {np.median(med):.2e}, "
                      f"worst time {v.max():.1e} | LOO < validation / 2 at {np.mean(loo < v / 2):.0%} of times, "
                      f"validation > 0.01 unwarned (LOO <= 0.01) at {np.sum((v > 0.01) & (loo <= 0.01))} of "
                      f"{np.sum(v > 0.01)}{TARGETS.get((variant, n, per_time), '')}", flush=True)


def phased(seeds: int) -> None:
    import test_sparse_pertime as ph
    germs = [make_germ("legendre") for _ in range(10)]
    families = [g.polynomials() for g in germs]
    var = ph._exact_variance()
    for seed in range(seeds):
        xi = np.asarray(chaos.design_nodes("sobol", 40, germs, seed=seed), float)
        res = both(families, xi, ph._phased(xi))
        err = {k: np.abs(np.sum(sf.coefficients[1:] ** 2, axis=0) / var - 1) for k, (sf, _) in res.items()}
        print(f"phased seed {seed}: times with exact variance (1e-8): aggregated {np.sum(err[False] < 1e-8)}/32 "
              f"(worst {err[False].max():.1e}), per-time {np.sum(err[True] < 1e-8)}/32 (worst {err[True].max():.1e}) "
              f"[target: per-time 32/32]", flush=True)


def mass_damper(mc_runs: int) -> None:
    import fmuq
    from fmuq.study import load_study
    fmu = REPO / "fmus" / "build" / "Mass_Damper.fmu"
    if not fmu.exists():
        print(f"mass_damper: {fmu} missing (python studies/vendor_fmu.py)")
        return
    text = (REPO / "studies" / "mass_damper_correlated.toml").read_text()
    text = text.replace("../fmus/build/Mass_Damper.fmu", fmu.as_posix())
    head = text[:text.index("[method]")]
    tmp = Path(tempfile.mkdtemp())

    def run(name: str, method: str):
        path = tmp / f"{name}.toml"
        path.write_text(head + f"[method]\n{method}\n\n[execution]\nworkers = 2\n")
        study = load_study(path)
        study.results_dir = tmp / name
        return study, fmuq.run(study, progress=False)

    study, design = run("sparse", 'name = "collocation"\nsparse = true\npoints = 40')
    _, mc = run("mc", f'name = "montecarlo"\nruns = {mc_runs}\nseed = 7')
    names = list(study.germ_names)
    families = [g.polynomials() for g in study.germs]
    X = np.column_stack([design[f"xi_{n}"].values for n in names])[:40]
    Y = design["y"].values[:40]
    Xm = np.column_stack([mc[f"xi_{n}"].values for n in names])
    Ym = mc["y"].values

    def line(label, loo, val):
        loo, val = loo[1:], val[1:]                              # t = 0: no variance
        print(f"mass_damper {label:26s} LOO > 0.01 at {np.sum(loo > 0.01):3d}/100 (median {np.median(loo):.1e}) | "
              f"validation > 0.01 at {np.sum(val > 0.01):3d} (median {np.median(val):.1e}, worst {val.max():.1e}) "
              f"| LOO < validation / 2 at {np.sum(loo < val / 2)}", flush=True)

    for per_time, (sf, sec) in both(families, X, Y).items():
        line(f"sparse {'per-time' if per_time else 'aggregated'} ({sec:.1f} s)", sf.loo_error,
             validation(families, sf.indices, sf.coefficients, Xm, Ym))
        if per_time:
            print("    [target, 2000 MC runs: validation > 0.01 at 13, LOO < validation / 2 at <= 1]")
    for p in (2, 3):
        basis = chaos.Basis(families, chaos.total_order_indices(3, p))
        A = basis.evaluate(X)
        f = chaos.fit(A, Y)
        s = np.linalg.svd(A, compute_uv=False)
        val = validation(families, basis.indices, f.coefficients, Xm, Ym)
        line(f"dense {p} (plain LOO)", f.loo_error, val)
        line(f"dense {p} (corrected LOO)", f.loo_error * correction_factor(40, A.shape[1], np.sum(1 / s**2)), val)


def cost() -> None:
    rng = np.random.default_rng(0)
    d, n = 25, 100
    germs = [make_germ("legendre") for _ in range(d)]
    families = [g.polynomials() for g in germs]
    x = rng.uniform(-1, 1, (n, d))
    t = np.linspace(0, 1, 200)
    outs = [np.sin(2 * x[:, k:k + 1] + t) * (1 + t) + x[:, k + 5:k + 6] * x[:, k + 10:k + 11] * t**2
            for k in range(5)]
    values = np.stack(outs, axis=1)
    res = both(families, x, values)
    print(f"cost: 25 inputs, 100 runs, 5 outputs x 200 times: aggregated {res[False][1]:.1f} s, per-time "
          f"{res[True][1]:.1f} s (ratio {res[True][1] / res[False][1]:.1f}; load {os.getloadavg()[0]:.1f}) [before the "
          f"group-search cap: ratio 8.1 at load 7.6; with it 2.3 at load 7.2; lower is better]")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--section", choices=["synthetic", "phased", "mass_damper", "cost", "all"], default="all")
    p.add_argument("--seeds", type=int, default=6)
    p.add_argument("--mc-runs", type=int, default=2000)
    a = p.parse_args()
    if a.section in ("phased", "all"):
        phased(a.seeds)
    if a.section in ("mass_damper", "all"):
        mass_damper(a.mc_runs)
    if a.section in ("synthetic", "all"):
        synthetic(a.seeds)
    if a.section in ("cost", "all"):
        cost()


if __name__ == "__main__":
    main()
