"""Is a collocation study inside the 95 % confidence intervals of its Monte Carlo validation, at every time?

    python studies/validate.py studies/results/pendulum_uniform studies/results/pendulum_montecarlo
    python studies/validate.py studies/results/mass_damper studies/results/mass_damper_montecarlo

Reads the two statistics.nc files and prints, per output, the share of output times where the PCE mean and
std lie inside the Monte Carlo intervals and the largest |PCE - MC| in Monte Carlo standard errors. Times
where the Monte Carlo std is below 1e-6 of its peak (t = 0 before the uncertainty acts) are skipped for the
std, whose interval degenerates there.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import xarray as xr

Z95 = 1.959964


def compare(pce: xr.Dataset, mc: xr.Dataset) -> list[tuple]:
    rows = []
    for out in [str(o) for o in pce["output"].values]:
        p, m = pce.sel(output=out), mc.sel(output=out)
        se_m = (m["mean_ci_high"] - m["mean_ci_low"]).values / (2 * Z95)
        se_s = (m["std_ci_high"] - m["std_ci_low"]).values / (2 * Z95)
        live = m["std"].values > 1e-6 * m["std"].values.max()
        zm = np.abs(p["mean"].values - m["mean"].values)[live] / se_m[live]
        zs = np.abs(p["std"].values - m["std"].values)[live] / se_s[live]
        rows.append((out, int(live.sum()), float((zm <= Z95).mean()), float(zm.max()), float((zs <= Z95).mean()),
                     float(zs.max())))
    return rows


def main(argv: list[str]) -> int:
    pce = xr.load_dataset(Path(argv[0]) / "statistics.nc")
    mc = xr.load_dataset(Path(argv[1]) / "statistics.nc")
    print(f"{pce.attrs['method']} ({pce.attrs['n_ok']} runs) vs {mc.attrs['method']} ({mc.attrs['n_ok']} runs)")
    print("| output | times | mean inside 95 % CI | max z mean | std inside 95 % CI | max z std |")
    print("|---|---|---|---|---|---|")
    ok = True
    for out, n, fm, zm, fs, zs in compare(pce, mc):
        print(f"| {out} | {n} | {fm:.0%} | {zm:.2f} | {fs:.0%} | {zs:.2f} |")
        ok &= fm == 1.0 and fs == 1.0
    print("every time inside" if ok else "NOT every time inside")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
