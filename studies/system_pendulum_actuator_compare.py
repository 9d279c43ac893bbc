"""The coupled pendulum + actuator system: collocation against its 2000-run Monte Carlo twin, the B-pin force
std against the kinematically driven mechanism, and Sobol indices over time.

    fmuq run studies/system_pendulum_actuator.toml
    fmuq run studies/system_pendulum_actuator_montecarlo.toml
    python studies/system_pendulum_actuator_compare.py [--times 0.1 0.3 0.6 0.8 1.0]

Kinematically driven (Pendulum mode 0, phi1 prescribed): the B-pin force is Fr2y = m2 (g + y_B''(t)), so
the payload is its only uncertain input and std(Fr2y) = std(m2) |g + y_B''| exactly (no run needed beyond
the nominal one); through the coupled system the gain and the piston area move the arm as well.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import xarray as xr

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from fmus.pendulum import Pendulum  # noqa: E402

OUT = "pendulum.Fr2y"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--times", type=float, nargs="+", default=[0.1, 0.3, 0.6, 0.8, 1.0])
    args = ap.parse_args(argv)
    pce = xr.open_dataset(HERE / "results/system_pendulum_actuator/statistics.nc")
    mc = xr.open_dataset(HERE / "results/system_pendulum_actuator_montecarlo/statistics.nc")
    print(f"collocation ({pce.attrs.get('n_ok')} runs) vs Monte Carlo ({mc.attrs.get('n_ok')} runs), {OUT} [N]")
    print("| t [s] | PCE mean | MC mean 95 % CI | inside | PCE std | MC std 95 % CI | inside |")
    print("|---|---|---|---|---|---|---|")
    inside = []
    for t in args.times:
        p, m = pce.sel(output=OUT).sel(time=t, method="nearest"), mc.sel(output=OUT).sel(time=t, method="nearest")
        ok_mean = float(m.mean_ci_low) <= float(p["mean"]) <= float(m.mean_ci_high)
        ok_std = float(m.std_ci_low) <= float(p["std"]) <= float(m.std_ci_high)
        inside += [ok_mean, ok_std]
        print(f"| {t:g} | {float(p['mean']):.5f} | [{float(m.mean_ci_low):.5f}, {float(m.mean_ci_high):.5f}] | "
              f"{'yes' if ok_mean else 'NO'} | {float(p['std']):.5f} | [{float(m.std_ci_low):.5f}, "
              f"{float(m.std_ci_high):.5f}] | {'yes' if ok_std else 'NO'} |")
    driven = Pendulum().simulate(1.0, 0.02)  # mode 0, m2 = 1 kg: Fr2y = m2 (g + y_B'')
    std_m2 = 0.2 / np.sqrt(12.0)  # U(0.9, 1.1)
    print("\nB-pin force std: coupled system vs kinematically driven (payload U(0.9, 1.1) kg only)")
    print("| t [s] | coupled std | driven std | ratio |")
    print("|---|---|---|---|")
    for t in args.times:
        k = int(round(t / 0.02))
        s_drv = std_m2 * abs(driven["Fr2y"][k])
        s_sys = float(pce["std"].sel(output=OUT).sel(time=t, method="nearest"))
        print(f"| {t:g} | {s_sys:.4f} | {s_drv:.4f} | {s_sys / s_drv:.2f} |")
    print("\nSobol indices of the B-pin force (collocation), first order / total")
    names = [str(v) for v in pce["variable"].values]
    print("| t [s] | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for t in args.times:
        sel = pce.sel(output=OUT).sel(time=t, method="nearest")
        cells = [f"{float(sel.sobol_first.sel(variable=n)):.3f} / {float(sel.sobol_total.sel(variable=n)):.3f}"
                 for n in names]
        print(f"| {t:g} | " + " | ".join(cells) + " |")
    print(f"\ncollocation inside the Monte Carlo 95 % intervals: {sum(inside)} of {len(inside)}")
    return 0 if all(inside) else 1


if __name__ == "__main__":
    sys.exit(main())
