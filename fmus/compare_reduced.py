"""Reduced equation-of-moments models against the full DAE over 1 s:  python -m fmus.compare_reduced

Prints F_r2y of the full model and of both reduced models at 0.1 s and 0.6 s and the gap statistics, and
saves fmus/figures/reduced_vs_full.png.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .pendulum import Pendulum, PendulumParameters
from .reduced import fr2y_cross_product, fr2y_decomposition

HERE = Path(__file__).resolve().parent


def reduced_series(res: dict[str, np.ndarray], p: PendulumParameters) -> tuple[np.ndarray, np.ndarray]:
    n = len(res["time"])
    dec = np.array([fr2y_decomposition(res["Fr3x"][i], res["Fr3y"][i], res["Fr2x"][i], res["phi1"][i],
                                       res["phi1_ddot"][i], p.m1, p.L1, p.g) for i in range(n)])
    cro = np.array([fr2y_cross_product(res["Fr3x"][i], res["Fr3y"][i], res["phi1"][i], res["phi1_ddot"][i],
                                       p.m1, p.L1, p.g, p.d) for i in range(n)])
    return dec, cro


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fmus.compare_reduced")
    ap.add_argument("--figure", type=Path, default=HERE / "figures" / "reduced_vs_full.png")
    args = ap.parse_args(argv)
    p = PendulumParameters()
    res = Pendulum(p).simulate(1.0, 1e-3)
    dec, cro = reduced_series(res, p)
    t, full = res["time"], res["Fr2y"]
    explained = res["driver_torque"] / (p.L1 * np.cos(res["phi1"]))
    print("t [s]   Fr2y full   decomposition   cross product   driver torque [N m]")
    for tt in (0.1, 0.6, 1.0):
        i = int(round(tt / 1e-3))
        print(f"{tt:4.1f}   {full[i]:9.4f}   {dec[i]:13.4f}   {cro[i]:13.4f}   {res['driver_torque'][i]:10.3f}")
    for name, red in (("decomposition", dec), ("cross product", cro)):
        gap = red - full
        print(f"{name}: reduced - full over [0, 1] s: min {gap.min():+.3f} N, max {gap.max():+.3f} N, "
              f"mean {gap.mean():+.3f} N, max relative {np.max(np.abs(gap / full)):.1%}")
    print(f"full - decomposition - driver_torque/(L1 cos phi1): max {np.max(np.abs(full - dec - explained)):.2e} N")
    force = Pendulum(p, mode=1).simulate(1.0, 1e-3)
    dec1, _ = reduced_series(force, p)
    print(f"force-driven mode (no driver): |decomposition - full| max {np.max(np.abs(dec1 - force['Fr2y'])):.2e} N")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    ax[0].plot(t, full, "k", lw=2, label="full DAE (multipliers)")
    ax[0].plot(t, dec, "C0--", label="reduced: decomposition (Eq. 3.21)")
    ax[0].plot(t, cro, "C3:", lw=2, label="reduced: cross product (Eqs. 3.22-3.28)")
    ax[0].set(xlabel="t [s]", ylabel="F_r2y [N] (force on the bucket at B)", title="Driven mode: B-pin vertical force")
    ax[0].legend(fontsize=8)
    ax[0].grid(alpha=0.3)
    ax[1].plot(t, dec - full, "C0", lw=2, label="decomposition - full")
    ax[1].plot(t, -explained, "k:", lw=2, label="-driver torque / (L1 cos phi1)")
    ax[1].plot(force["time"], dec1 - force["Fr2y"], "C2", label="force-driven mode: decomposition - full")
    ax[1].set(xlabel="t [s]", ylabel="gap [N]", title="The gap is the driver torque the moment equation omits")
    ax[1].legend(fontsize=8)
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    args.figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure, dpi=120)
    print(f"figure: {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
