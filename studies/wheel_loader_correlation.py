"""How the B-pin scatter depends on the rack-stop force's correlation time: the KL study at several times.

    python studies/wheel_loader_correlation.py [--out studies/results/wheel_loader_correlation] [--workers 2]
        [--times 5 0.5 0.05]      (needs fmus/build/WheelLoader.fmu: python -m fmus.build)

Variants of studies/wheel_loader_kl.toml (rack-stop force as a random process + payload mass ~ N(9500, 475)
kg, collocation order 2 on 2x oversampled Hammersley nodes), written as study files into --out (generated,
not part of the repository) and run with the `fmuq` CLI unless their statistics are already there:
  - "one variable": no KL sub-table, u(t) = mean(t) + std(t) xi (fully correlated: one germ for the cycle);
  - "ell = T s": exponential kernel with correlation time T and the study's number of modes.
Reported per variant, at the four impacts t_i (26.78, 50.16, 70.26, 92.06 s):
  - the pointwise std of FBx and of the applied rack-stop force, and their ratio from the rack-stop share of
    the variance, sqrt(S_T,rack_stop var FBx) / std(rack_stop_applied): the model is algebraic in its inputs,
    so this must be the same sensitivity dFBx/dF in every variant (the pointwise std itself changes only by
    the variance a truncated KL expansion loses, shown as std(rack_stop_applied) / table std);
  - the std of the impulse increments over each impact, [t_i - 0.1, t_i + 0.2] s, of rack_stop_impulse and
    FBx_impulse (from the chaos coefficients: the increment's expansion is the difference of the two
    times' expansions), with the exact value of the untruncated kernel for the rack-stop impulse;
  - the first-order Sobol indices of rack_stop and payload_mass for FBx at t_i.
Writes correlation.md, correlation.csv, sobol.csv and correlation.png into --out.
"""

from __future__ import annotations

import argparse
import csv
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import xarray as xr

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fmuq.kl import kernel_function  # noqa: E402
from fmuq.study import load_study  # noqa: E402

BASE = REPO / "studies" / "wheel_loader_kl.toml"
IMPACTS = (26.78, 50.16, 70.26, 92.06)
WINDOW = (-0.1, 0.2)
OUTPUTS = ["FBx", "rack_stop_applied", "FBx_impulse", "rack_stop_impulse"]
FMUQ = Path(sys.executable).with_name("fmuq")


def variant_text(ell: float | None, out: Path) -> str:
    """The KL study with absolute paths, correlation time ell (None: one germ), fewer outputs, own results dir."""
    text = BASE.read_text()
    text = text.replace('fmu = "../fmus/build/', f'fmu = "{(REPO / "fmus" / "build").as_posix()}/')
    text = text.replace('table = "data/', f'table = "{(REPO / "studies" / "data").as_posix()}/')
    if ell is None:
        text = re.sub(r"^\[uncertain\.rack_stop\.kl\]\n(?:[^\[\n].*\n)*\n?", "", text, flags=re.M)
    else:
        text = re.sub(r"^correlation_time = .*$", f"correlation_time = {ell!r}", text, flags=re.M)
    text = re.sub(r"^variables = \[[^\]]*\]", "variables = " + str(OUTPUTS).replace("'", '"'), text, flags=re.M)
    return text + f'\n[results]\ndir = "{out.as_posix()}"\n'


def _digest_of(path: Path) -> str | None:
    if not path.is_file():
        return None
    with xr.open_dataset(path) as ds:
        return str(ds.attrs.get("study_digest"))


def run_variant(label: str, ell: float | None, out: Path, workers: int):
    """Write the variant's study file, run it with the fmuq CLI if needed; (study, statistics)."""
    path = out / f"{label}.toml"
    path.write_text(variant_text(ell, out / label))
    study = load_study(path)
    stats_path = study.results_dir / "statistics.nc"
    if _digest_of(stats_path) != study.digest:
        cmd = [str(FMUQ), "run", str(path), "--workers", str(workers), "--quiet"]
        if _digest_of(study.results_dir / "results.nc") not in (None, study.digest):
            cmd.append("--fresh")
        print("running:", " ".join(cmd), flush=True)
        rc = subprocess.run(cmd).returncode
        if _digest_of(stats_path) != study.digest:
            raise SystemExit(f"{path.name}: fmuq run exited {rc} without up-to-date statistics")
    return study, xr.open_dataset(stats_path)


def index(stats: xr.Dataset, t: float) -> int:
    i = int(np.argmin(np.abs(stats["time"].values - t)))
    if abs(stats["time"].values[i] - t) > 1e-9:
        raise SystemExit(f"time {t} not on the output grid")
    return i


def increment_std(stats: xr.Dataset, output: str, t0: float, t1: float) -> float:
    """std of output(t1) - output(t0) from the chaos coefficients (orthonormal basis: sqrt of sum c_k^2, k>0)."""
    c = stats["coefficients"].sel(output=output).values          # (term, time)
    d = c[1:, index(stats, t1)] - c[1:, index(stats, t0)]
    return float(np.sqrt(np.sum(d ** 2)))


def exact_impulse_std(study, ell: float | None, t0: float, t1: float) -> float:
    """std of the rack-stop impulse increment over [t0, t1] for the untruncated kernel (ell None: one germ).

    The FMU integrates rack_stop_applied by the trapezoid rule, and rack_stop_applied(t_k) = u(t_{k-1})."""
    t = study.times
    table = study.uncertain[0].table
    sigma = np.interp(t, table.time, table.std)
    h = t[1] - t[0]
    a, b = int(round((t0 - t[0]) / h)), int(round((t1 - t[0]) / h))
    w = np.zeros(len(t))
    for k in range(a + 1, b + 1):            # trapezoid of applied over [t_{k-1}, t_k]
        w[k - 2] += h / 2                    # applied_{k-1} = u_{k-2}
        w[k - 1] += h / 2                    # applied_k = u_{k-1}
    sel = np.flatnonzero(w)
    ws = w[sel] * sigma[sel]
    if ell is None:
        return float(abs(ws.sum()))
    k = kernel_function("exponential")(t[sel, None] - t[None, sel], ell)
    return float(np.sqrt(ws @ k @ ws))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=REPO / "studies" / "results" / "wheel_loader_correlation")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--times", type=float, nargs="+", default=[5.0, 0.5, 0.05], help="correlation times [s]")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    variants: list[tuple[str, float | None]] = [("one_variable", None)]
    variants += [(f"ell_{ell:g}s", ell) for ell in args.times]

    header = ["variant", "correlation_time_s", "germs", "runs", "impact_s", "FBx_std_kN", "rack_std_kN",
              "rack_kept", "dFBx_dF", "rack_impulse_std_Ns", "rack_impulse_exact_Ns", "FBx_impulse_std_Ns",
              "FBx_impulse_total_std_Ns", "max_loo_FBx"]
    rows, sobol_rows, plot = [], [], {}
    for label, ell in variants:
        study, s = run_variant(label, ell, args.out, args.workers)
        table = study.uncertain[0].table
        loo = float(s["loo_error"].sel(output="FBx").max())
        for ti in IMPACTS:
            i = index(s, ti)
            var_fbx = float(s["std"].sel(output="FBx").values[i]) ** 2
            rack = float(s["std"].sel(output="rack_stop_applied").values[i])
            s_rack = float(s["sobol_total"].sel(output="FBx", variable="rack_stop").values[i])
            t0, t1 = ti + WINDOW[0], ti + WINDOW[1]
            row = [label, "inf" if ell is None else ell, len(study.germ_names), int(s.attrs["n_runs"]), ti,
                   np.sqrt(var_fbx) / 1e3, rack / 1e3,
                   rack / float(np.interp(ti - study.model.output_interval, table.time, table.std)),
                   np.sqrt(s_rack * var_fbx) / rack,
                   increment_std(s, "rack_stop_impulse", t0, t1), exact_impulse_std(study, ell, t0, t1),
                   increment_std(s, "FBx_impulse", t0, t1),
                   float(s["std"].sel(output="FBx_impulse").values[-1]), loo]
            rows.append(row)
            plot.setdefault(label, []).append(row)
            sobol_rows.append([label, ti] + [float(s[k].sel(output="FBx", variable=v).values[i])
                                             for k in ("sobol_first", "sobol_total")
                                             for v in ("rack_stop", "payload_mass")])

    def fmt(v) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    with open(args.out / "correlation.csv", "w", newline="") as f:
        csv.writer(f).writerows([header] + rows)
    sobol_header = ["variant", "impact_s", "S1_rack_stop", "S1_payload_mass", "ST_rack_stop", "ST_payload_mass"]
    with open(args.out / "sobol.csv", "w", newline="") as f:
        csv.writer(f).writerows([sobol_header] + sobol_rows)
    md = ["# B-pin scatter vs the rack-stop force's correlation time (impulses over [t_i - 0.1, t_i + 0.2] s)", "",
          "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    md += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    md += ["", "## Sobol indices of FBx at the impacts", "", "| " + " | ".join(sobol_header) + " |",
           "|" + "---|" * len(sobol_header)]
    md += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in sobol_rows]
    (args.out / "correlation.md").write_text("\n".join(md) + "\n")
    figure(plot, variants, args.out / "correlation.png")
    print("\n".join(md))
    print(f"\nwritten: {args.out}/correlation.md, correlation.csv, sobol.csv, correlation.png")
    return 0


def figure(plot: dict[str, list[list]], variants, path: Path) -> None:
    """Pointwise FBx std and impulse std per impact vs correlation time; the one-variable case at the right."""
    from matplotlib.figure import Figure

    ells = [ell for _, ell in variants if ell is not None]
    far = 10 * max(ells)                                   # where the one-variable case is drawn
    xs = [far if ell is None else ell for _, ell in variants]
    fig = Figure(figsize=(13, 4))
    axes = fig.subplots(1, 3)
    for j, ti in enumerate(IMPACTS):
        series = [plot[label][j] for label, _ in variants]
        axes[0].plot(xs, [r[5] for r in series], "o-", label=f"{ti:g} s")
        axes[1].plot(xs, [r[9] for r in series], "o-", label=f"{ti:g} s (KL)")
        axes[1].plot(xs, [r[10] for r in series], "x:", color=axes[1].lines[-1].get_color())
        axes[2].plot(xs, [r[11] for r in series], "o-", label=f"{ti:g} s")
    titles = ("pointwise std FBx at t_i [kN]", "std rack-stop impulse per impact [N s] (x: exact kernel)",
              "std FBx impulse per impact [N s]")
    for ax, title in zip(axes, titles):
        ax.set_xscale("log")
        ax.set_xlabel(f"correlation time [s] (one variable drawn at {far:g})")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
