"""Demo: `python -m fmuq.chaos` fits the Ishigami function and prints PCE statistics against the analytic values."""

from __future__ import annotations

import argparse
import time

import numpy as np

from fmuq.chaos import Basis, design_nodes, fit, mean, sobol_indices, variance
from fmuq.distributions import make_distribution


def ishigami(x: np.ndarray, a: float, b: float) -> np.ndarray:
    return np.sin(x[:, 0]) + a * np.sin(x[:, 1]) ** 2 + b * x[:, 2] ** 4 * np.sin(x[:, 0])


def analytic(a: float, b: float) -> dict[str, float]:
    """Closed-form Ishigami moments and Sobol indices for inputs U(-pi, pi)."""
    var = a**2 / 8 + b * np.pi**4 / 5 + b**2 * np.pi**8 / 18 + 0.5
    v1 = 0.5 * (1 + b * np.pi**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = b**2 * np.pi**8 * (1 / 18 - 1 / 50)
    return {"mean": a / 2, "variance": var, "S1": v1 / var, "S2": v2 / var, "S3": 0.0,
            "ST1": (v1 + v13) / var, "ST2": v2 / var, "ST3": v13 / var}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m fmuq.chaos", description=__doc__)
    p.add_argument("--order", type=int, default=10, help="total order of the basis (default 10)")
    p.add_argument("--oversampling", type=float, default=2.0, help="runs per term (default 2)")
    p.add_argument("--rule", default="sobol", help="design rule (default sobol)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("-a", type=float, default=7.0)
    p.add_argument("-b", type=float, default=0.1)
    args = p.parse_args(argv)

    t0 = time.perf_counter()
    dist = make_distribution("uniform", lower=-np.pi, upper=np.pi)
    germs = [dist.germ] * 3
    basis = Basis.for_germs(germs, args.order)
    n = int(np.ceil(args.oversampling * basis.n_terms))
    xi = design_nodes(args.rule, n, germs, seed=args.seed)
    result = fit(basis.evaluate(xi), ishigami(dist.to_physical(xi), args.a, args.b))
    s1, st = sobol_indices(result.coefficients, basis.indices)
    seconds = time.perf_counter() - t0

    pce = {"mean": float(mean(result.coefficients)), "variance": float(variance(result.coefficients)),
           "S1": s1[0], "S2": s1[1], "S3": s1[2], "ST1": st[0], "ST2": st[1], "ST3": st[2]}
    truth = analytic(args.a, args.b)
    print(f"Ishigami (a={args.a:g}, b={args.b:g}), inputs U(-pi, pi): total order {args.order}, "
          f"{basis.n_terms} terms, {n} {args.rule} runs, condition {result.condition:.1f}, "
          f"LOO error {float(result.loo_error):.2e}, {seconds:.2f} s")
    print(f"{'quantity':<10}{'PCE':>12}{'analytic':>12}{'error':>12}")
    for key, ref in truth.items():
        val = float(pce[key])
        err = f"{val / ref - 1:+.2%}" if key in ("mean", "variance") else f"{val - ref:+.4f}"
        print(f"{key:<10}{val:>12.4f}{ref:>12.4f}{err:>12}")
    for w in result.warnings:
        print("warning:", w)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
