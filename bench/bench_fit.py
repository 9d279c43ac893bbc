"""Timing of the vectorised chaos fit over (runs=15, time=1000, outputs=4) against a per-time-step loop.

Both variants compute coefficients and the relative LOO error; the loop calls lstsq and builds the hat matrix
once per (time, output) column, as a straightforward per-time-step implementation would.
Run: python bench/bench_fit.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fmuq import chaos  # noqa: E402
from fmuq.distributions import Germ  # noqa: E402


def loop_fit(A: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    runs, n_time, n_out = values.shape
    coeffs = np.empty((A.shape[1], n_time, n_out))
    loo = np.empty((n_time, n_out))
    for t in range(n_time):
        for o in range(n_out):
            y = values[:, t, o]
            c = np.linalg.lstsq(A, y, rcond=None)[0]
            h = np.diag(A @ np.linalg.pinv(A))
            r = (y - A @ c) / (1 - h)
            coeffs[:, t, o] = c
            var = np.var(y)
            loo[t, o] = np.mean(r**2) / var if var > 1e-28 * max(1.0, np.max(y**2)) else 0.0
    return coeffs, loo


def loop_lstsq(A: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The leanest per-time-step baseline: coefficients only, no LOO."""
    coeffs = np.empty((A.shape[1],) + values.shape[1:])
    for t in range(values.shape[1]):
        coeffs[:, t, :] = np.linalg.lstsq(A, values[:, t, :], rcond=None)[0]
    return coeffs


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    germs = [Germ("hermite")]
    basis = chaos.Basis.for_germs(germs, 4)  # the reference work: 5 terms, 15 Hammersley nodes
    xi = chaos.design_nodes("hammersley", 15, germs)
    A = basis.evaluate(xi)
    t = np.linspace(0, 10, 1000)
    x = xi[:, 0][:, None]
    values = np.stack([np.sin(t + x), np.exp(0.1 * x * t), x**2 * np.cos(t), 3 + x * t], axis=-1)

    vec = chaos.fit(A, values)
    ref_c, ref_loo = loop_fit(A, values)
    assert np.allclose(vec.coefficients, ref_c, atol=1e-10)
    assert np.allclose(vec.loo_error, ref_loo, rtol=1e-6, atol=1e-20)

    t_vec = best_of(lambda: chaos.fit(A, values), 20)
    t_loop = best_of(lambda: loop_fit(A, values), 3)
    t_lean = best_of(lambda: loop_lstsq(A, values), 5)
    print(f"values {values.shape} -> coefficients {vec.coefficients.shape}, loo {vec.loo_error.shape}")
    print(f"vectorised fit (one SVD):     {t_vec * 1e3:8.2f} ms")
    print(f"per-column loop (lstsq+pinv): {t_loop * 1e3:8.2f} ms")
    print(f"per-time-step lstsq, no LOO:  {t_lean * 1e3:8.2f} ms")
    print(f"ratio loop / vectorised: {t_loop / t_vec:.0f}x (with LOO), {t_lean / t_vec:.1f}x (lstsq only)")


if __name__ == "__main__":
    main()
