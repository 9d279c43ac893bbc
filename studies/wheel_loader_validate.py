"""Collocation vs Monte Carlo (and the linear transformation) on the wheel-loader rack-stop study, one command.

    python studies/wheel_loader_validate.py [--out studies/results/wheel_loader_validation] [--workers 2]
        (needs fmus/build/WheelLoader.fmu: python -m fmus.build)

Reads the statistics of studies/wheel_loader_rackstop.toml (collocation, 5 terms / 15 Hammersley nodes),
studies/wheel_loader_montecarlo.toml (2000 seeded runs) and studies/wheel_loader_linear.toml (the
linear/quadratic transformation, the reference's Fig. 5-20); a study whose statistics are missing or belong
to another version of the study (digest) is run first with the `fmuq` CLI. At the reference's eight times
(26.78/26.8, 50.16/50.18, 70.26/70.28, 92.06/92.08 s) it checks that the collocation and linear mean and std
of FBx lie inside the Monte Carlo 95 % confidence intervals, and prints the sensitivity std(FBx) /
std(rack_stop_applied) of each method. Writes validation.md, validation.csv and validation.png into --out.
Exit code 0 when every check passes, 1 otherwise.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import xarray as xr

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fmuq.study import load_study  # noqa: E402

STUDIES = {"collocation": REPO / "studies" / "wheel_loader_rackstop.toml",
           "montecarlo": REPO / "studies" / "wheel_loader_montecarlo.toml",
           "linear": REPO / "studies" / "wheel_loader_linear.toml"}
TIMES = (26.78, 26.8, 50.16, 50.18, 70.26, 70.28, 92.06, 92.08)
OUTPUT = "FBx"
FMUQ = Path(sys.executable).with_name("fmuq")


def _digest_of(path: Path) -> str | None:
    if not path.is_file():
        return None
    with xr.open_dataset(path) as ds:
        return str(ds.attrs.get("study_digest"))


def statistics(study_path: Path, workers: int) -> xr.Dataset:
    """The study's statistics.nc, running `fmuq run` first when it is missing or stale.

    `fmuq run` may exit non-zero in its report step (a known report issue with outputs without spread);
    results.nc and statistics.nc are written before that, so only a stale or missing file is an error."""
    study = load_study(study_path)
    stats_path = study.results_dir / "statistics.nc"
    if _digest_of(stats_path) != study.digest:
        cmd = [str(FMUQ), "run", str(study_path), "--workers", str(workers), "--quiet"]
        old = _digest_of(study.results_dir / "results.nc")
        if old is not None and old != study.digest:
            cmd.append("--fresh")
        print("running:", " ".join(cmd), flush=True)
        rc = subprocess.run(cmd).returncode
        if _digest_of(stats_path) != study.digest:
            raise SystemExit(f"{study_path.name}: fmuq run exited {rc} without up-to-date statistics")
        if rc:
            print(f"  (fmuq run exited {rc}, after writing statistics.nc: the report step)", flush=True)
    return xr.open_dataset(stats_path)


def at(stats: xr.Dataset, name: str, output: str, times) -> np.ndarray:
    """stats[name] of one output at the grid points nearest to times (checked to lie within 1e-9 s)."""
    grid = stats["time"].values
    idx = np.array([int(np.argmin(np.abs(grid - t))) for t in times])
    if np.abs(grid[idx] - np.asarray(times)).max() > 1e-9:
        raise SystemExit(f"times {times} not on the output grid")
    return stats[name].sel(output=output).values[idx]


def table(stats: dict[str, xr.Dataset]) -> tuple[list[str], list[list], bool]:
    """One row per time: MC mean/std with CI, collocation and linear mean/std and whether inside."""
    mc, cols = stats["montecarlo"], {}
    for key in ("mean", "std", "mean_ci_low", "mean_ci_high", "std_ci_low", "std_ci_high"):
        cols["mc_" + key] = at(mc, key, OUTPUT, TIMES)
    cols["mc_rack_std"] = at(mc, "std", "rack_stop_applied", TIMES)
    header = ["time_s", "mc_rack_stop_std_kN", "mc_mean_kN", "mc_mean_ci_kN", "mc_std_kN", "mc_std_ci_kN"]
    for m in ("collocation", "linear"):
        header += [f"{m}_mean_kN", f"{m}_std_kN", f"{m}_mean_inside", f"{m}_std_inside", f"{m}_sensitivity"]
    header += ["mc_sensitivity"]
    rows, ok = [], True
    method_cols = {m: (at(stats[m], "mean", OUTPUT, TIMES), at(stats[m], "std", OUTPUT, TIMES),
                       at(stats[m], "std", "rack_stop_applied", TIMES)) for m in ("collocation", "linear")}
    for i, t in enumerate(TIMES):
        c = {k: v[i] for k, v in cols.items()}
        row = [t, c["mc_rack_std"] / 1e3, c["mc_mean"] / 1e3,
               f"[{c['mc_mean_ci_low'] / 1e3:.3f}, {c['mc_mean_ci_high'] / 1e3:.3f}]", c["mc_std"] / 1e3,
               f"[{c['mc_std_ci_low'] / 1e3:.3f}, {c['mc_std_ci_high'] / 1e3:.3f}]"]
        for m, (mean, std, rack) in method_cols.items():
            mean_in = bool(c["mc_mean_ci_low"] <= mean[i] <= c["mc_mean_ci_high"])
            std_in = bool(c["mc_std_ci_low"] <= std[i] <= c["mc_std_ci_high"])
            ok &= mean_in and std_in
            row += [mean[i] / 1e3, std[i] / 1e3, mean_in, std_in, std[i] / rack[i]]
        row += [c["mc_std"] / c["mc_rack_std"]]
        rows.append(row)
    return header, rows, ok


def fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return f"{v:.4f}" if abs(v) < 10 else f"{v:.3f}"
    return str(v)


def figure(stats: dict[str, xr.Dataset], path: Path) -> None:
    """Mean and std of FBx around the four impacts, the three methods overlaid (cf. the reference's Fig. 5-20)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 5.5))
    axes = fig.subplots(2, 4, sharey="row")
    styles = {"montecarlo": ("k", "-", "Monte Carlo 2000"), "collocation": ("C0", "--", "collocation 5/15"),
              "linear": ("C3", ":", "linear transformation")}
    for j, t0 in enumerate(TIMES[::2]):
        for m, (colour, ls, label) in styles.items():
            s = stats[m].sel(output=OUTPUT, time=slice(t0 - 0.15, t0 + 0.15))
            axes[0, j].plot(s["time"], s["mean"] / 1e3, color=colour, ls=ls, label=label)
            axes[1, j].plot(s["time"], s["std"] / 1e3, color=colour, ls=ls, label=label)
        mc = stats["montecarlo"].sel(output=OUTPUT, time=slice(t0 - 0.15, t0 + 0.15))
        axes[1, j].fill_between(mc["time"], mc["std_ci_low"] / 1e3, mc["std_ci_high"] / 1e3, color="0.8")
        axes[1, j].set_xlabel("time [s]")
        axes[0, j].set_title(f"impact at {t0:g} s")
    axes[0, 0].set_ylabel("mean FBx [kN]")
    axes[1, 0].set_ylabel("std FBx [kN] (MC 95 % CI shaded)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=REPO / "studies" / "results" / "wheel_loader_validation")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    stats = {m: statistics(path, args.workers) for m, path in STUDIES.items()}
    header, rows, ok = table(stats)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "validation.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows([[fmt(v) if isinstance(v, (bool, np.bool_)) else v for v in r] for r in rows])
    n_mc = int(stats["montecarlo"].attrs.get("n_ok", 0))
    lines = [f"# {OUTPUT} at the reference's eight times: collocation and linear vs Monte Carlo ({n_mc} runs, "
             "95 % CI)", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    lines += ["", f"sensitivity = std(FBx) / std(rack_stop_applied) [N/N]; all inside: {'yes' if ok else 'NO'}"]
    (args.out / "validation.md").write_text("\n".join(lines) + "\n")
    figure(stats, args.out / "validation.png")
    print("\n".join(lines))
    print(f"\nwritten: {args.out}/validation.md, validation.csv, validation.png")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
