"""The reference's Tables 4-1 and 4-2 (F_r2y at t = 0.1 s and 0.6 s), reproduced through fmuq, in one command.

    python studies/table_4_1.py [--out studies/results/table_4_1] [--workers 2]
        (needs fmus/build/Pendulum.fmu and ReducedMoments.fmu: python -m fmus.build)

What is computed (every number through fmuq studies written into --out, nothing typed in):

1. The deterministic full DAE (Pendulum.fmu, driven mode 0): F_r3x, F_r3y, F_r2x, F_r2y, phi1, phi1_ddot.
2. "+-5 %" read two ways (the reference does not say which): `3sigma` (main): F_r3x, F_r3y ~ Normal with
   std = 5 %/3 of |deterministic value| (+-5 % holds 99.7 % of the loads); `1sigma`: std = 5 % of it.
   The means are the deterministic values; one standard-normal germ per force.
3. The reduced model (ReducedMoments.fmu, Eq. 3.21 as a black box, inputs F_r3x, F_r3y uncertain; F_r2x,
   phi1, phi1_ddot deterministic input tables from step 1), propagated by
   - the linear/quadratic transformation (fmuq `linear`: FOSM, 5 runs; the reference's "Caterpillar method",
     Eqs. 4.1-4.2);
   - Monte Carlo, 1000 runs (the reference's ensemble size);
   - collocation (order 2 in 2 germs, 18 Hammersley nodes) as a cross-check.
4. The reference's Mixed method: v1: mean = F_r2y of the full DAE ("calculated"), std from its Eq. 4.3,
   sigma^2 = m_y (F_measured - F_calculated)^2 with m_y = 1/3 and F_measured = Eq. 3.21 at the deterministic
   inputs; v2: mean = Eq. 3.21 at the deterministic inputs, std = 0 (the reference's Table 4-2 lists 0).
5. Collocation through the full DAE: Pendulum.fmu in force-driven mode 1, the actuator force uncertain
   f_act(t) = f_nom(t) + (spread) * |F_tsda(t)| * xi (the scatter of the measured cylinder force, same
   reading of +-5 %), 5 terms on 15 Hammersley nodes. f_nom(t) = -tau_driver(t) / (dl/dphi1) replaces the
   driver torque of step 1 by the actuator (virtual work; l = |A - G| - const along the rod/cylinder line,
   A = (L1/3) (cos phi1, sin phi1), G = (d, 0)), so the nominal force-driven motion follows the driven one.
   The uncertainty then changes the motion: the dynamic propagation the reduced model cannot do.

Co-simulation holds inputs at the start of each communication step, so an algebraic FMU's output at t_k
reflects its inputs at t_{k-1}. The reduced model's input tables are therefore shifted one output interval
earlier (a point (t_k - h, u(t_k)) per time), which makes every output time k >= 1 exact (t = 0 is not used).

Writes <out>/table_4_1.md and .csv (the reference's layout plus ours), and every study's report.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fmuq.fmu import inspect_fmu  # noqa: E402
from fmuq.methods import get_method  # noqa: E402
from fmuq.orchestrate import run_study  # noqa: E402
from fmuq.report import compare_methods, write_report  # noqa: E402
from fmuq.report.tables import Table  # noqa: E402
from fmuq.study import load_study  # noqa: E402

H = 0.02
STOP = 1.0
TIMES = (0.1, 0.6)
READINGS = {"3sigma": 0.05 / 3, "1sigma": 0.05}
M_Y = 1.0 / 3.0
# The reference's published values (Tables 4-1 and 4-2), printed next to ours for comparison only.
REFERENCE = {
    (0.1, "table 4-1"): {"Mixed v1": (8.0936, 0.0338), "linear/quadratic": (7.7816, 0.0829),
                         "Monte Carlo": (7.7658, 0.0860)},
    (0.6, "table 4-1"): {"Mixed v1": (8.3910, 0.6737), "linear/quadratic": (7.9904, 0.9107),
                         "Monte Carlo": (7.9796, 0.9176)},
    (0.1, "table 4-2"): {"Mixed v2": (8.0936, 0.0), "linear/quadratic": (7.6895, 0.0108),
                         "Monte Carlo": (7.6736, 0.0119)},
    (0.6, "table 4-2"): {"Mixed v2": (8.3910, 0.0), "linear/quadratic": (8.0503, 0.0178),
                         "Monte Carlo": (8.0394, 0.0188)},
}


def write_study(path: Path, fmu: Path, body: str) -> Path:
    """A study file whose FMU path is relative to it; results next to it in <stem>/."""
    path.write_text(f'[model]\nfmu = "{Path(fmu).resolve().as_posix()}"\nstop = {STOP}\noutput_interval = {H}\n\n'
                    f'{body}\n[results]\ndir = "{path.stem}"\n')
    return path


def run(path: Path, workers: int):
    """load -> design -> run -> analyze -> report, as `fmuq run` does."""
    study = load_study(path)
    method = get_method(study.method.name)
    results = run_study(study, method.design(study), progress=False, workers=workers)
    stats = method.analyze(results, study)
    stats.to_netcdf(study.results_dir / "statistics.nc")
    write_report(results, stats, study.results_dir, list(TIMES))
    return study, results, stats


def write_csv(path: Path, columns: dict[str, np.ndarray]) -> Path:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(columns))
        w.writerows(zip(*[np.asarray(v, float) for v in columns.values()]))
    return path


def shifted(t: np.ndarray, *values: np.ndarray) -> list[np.ndarray]:
    """(t_k - h, u(t_k)) for every k, plus (t_end, u(t_end)) so the table still covers [0, stop]."""
    return [np.append(t - H, t[-1])] + [np.append(v, v[-1]) for v in values]


def deterministic(out: Path, pendulum: Path, workers: int) -> dict[str, np.ndarray]:
    """Step 1: the driven full DAE at the nominal amplitude (no uncertain quantity: one linear run)."""
    outputs = ["Fr2x", "Fr2y", "Fr3x", "Fr3y", "phi1", "phi1_ddot", "driver_torque", "tsda_force"]
    path = write_study(out / "dae_driven.toml", pendulum,
                       f'[outputs]\nvariables = {outputs!r}\n\n[method]\nname = "linear"\n'.replace("'", '"'))
    _, results, _ = run(path, workers)
    d = {k: np.asarray(results[k].values[0], float) for k in outputs}
    d["time"] = np.asarray(results["time"].values, float)
    return d


def reduced_studies(out: Path, reduced: Path, det: dict, spread: float, tag: str, workers: int) -> dict:
    """Step 3: the reduced model by linear, Monte Carlo (1000) and collocation, inputs from step 1."""
    t = det["time"]
    for name in ("Fr2x", "phi1", "phi1_ddot"):
        ts, v = shifted(t, det[name])
        write_csv(out / f"{name}.csv", {"time": ts, "values": v})
    for name in ("Fr3x", "Fr3y"):
        ts, m, s = shifted(t, det[name], spread * np.abs(det[name]))
        write_csv(out / f"{name}_{tag}.csv", {"time": ts, "mean": m, "std": s})
    common = "".join(f'[inputs.{n}]\ntable = "{n}.csv"\n\n' for n in ("Fr2x", "phi1", "phi1_ddot"))
    common += "".join(f'[uncertain.{n}]\ntable = "{n}_{tag}.csv"\n\n' for n in ("Fr3x", "Fr3y"))
    common += '[outputs]\nvariables = ["Fr2y"]\n\n'
    methods = {
        "linear": 'name = "linear"',
        "montecarlo": 'name = "montecarlo"\nruns = 1000\nseed = 4',
        "collocation": 'name = "collocation"\norder = 2\npoints = 18',
    }
    stats = {}
    for name, body in methods.items():
        path = write_study(out / f"reduced_{name}_{tag}.toml", reduced,
                           f'{common}[method]\n{body}\npdf_times = [0.1, 0.6]\n')
        stats[name] = run(path, workers)[2]
    return stats


def actuator_nominal(pendulum: Path, det: dict) -> np.ndarray:
    """f_nom(t) = -tau_driver / (dl/dphi1): the actuator force that does the driver's work (virtual work)."""
    start = {v.name: v.start for v in inspect_fmu(pendulum).variables.values()}
    a, d = float(start["L1"]) / 3.0, float(start["d"])
    phi = det["phi1"]
    ag = np.sqrt(a * a - 2 * a * d * np.cos(phi) + d * d)
    dl_dphi = a * d * np.sin(phi) / ag
    return -det["driver_torque"] / dl_dphi


def force_driven_table(path: Path, pendulum: Path, det: dict, spread: float) -> Path:
    """The stochastic actuator-force table (time, mean, std) of the force-driven studies."""
    return write_csv(path, {"time": det["time"], "mean": actuator_nominal(pendulum, det),
                            "std": spread * np.abs(det["tsda_force"])})


def dae_collocation(out: Path, pendulum: Path, det: dict, spread: float, tag: str, workers: int):
    """Step 5: collocation (5 terms, 15 Hammersley nodes) through the force-driven full DAE."""
    force_driven_table(out / f"f_act_{tag}.csv", pendulum, det, spread)
    body = (f'[parameters]\nmode = 1\n\n[uncertain.f_act]\ntable = "f_act_{tag}.csv"\n\n'
            '[outputs]\nvariables = ["Fr2y", "Fr3x", "Fr3y", "phi1"]\n\n'
            '[method]\nname = "collocation"\nterms = 5\npoints = 15\nrule = "hammersley"\npdf_times = [0.1, 0.6]\n')
    return run(write_study(out / f"dae_collocation_{tag}.toml", pendulum, body), workers)[2]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Reproduce the reference's Tables 4-1 and 4-2 through fmuq")
    p.add_argument("--out", type=Path, default=REPO / "studies" / "results" / "table_4_1")
    p.add_argument("--fmus", type=Path, default=REPO / "fmus" / "build")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    pendulum, reduced = args.fmus / "Pendulum.fmu", args.fmus / "ReducedMoments.fmu"
    for f in (pendulum, reduced):
        if not f.is_file():
            raise SystemExit(f"{f} not found: run `python -m fmus.build` first")
    det = deterministic(out, pendulum, args.workers)
    idx = [int(np.abs(det["time"] - t).argmin()) for t in TIMES]
    md = ["# Tables 4-1 / 4-2 through fmuq: F_r2y [N] at t = 0.1 s and 0.6 s", ""]
    rows_csv: list[list] = []
    for tag, spread in READINGS.items():
        stats = reduced_studies(out, reduced, det, spread, tag, args.workers)
        dae = dae_collocation(out, pendulum, det, spread, tag, args.workers)
        f_red = stats["linear"]["nominal"].sel(output="Fr2y").values       # Eq. 3.21 at the deterministic inputs
        f_dae = det["Fr2y"]
        mixed1 = (f_dae, np.sqrt(M_Y * (f_red - f_dae) ** 2))
        mixed2 = (f_red, np.zeros_like(f_red))
        cols = ["time [s]", "Mixed v1 mean", "Mixed v1 std", "Mixed v2 mean", "Mixed v2 std"]
        table = Table(cols + [c for lab in ("linear/quadratic", "Monte Carlo 1000", "collocation reduced",
                                            "collocation full DAE") for c in (f"{lab} mean", f"{lab} std")]
                      + ["MC mean 95% CI", "MC std 95% CI"])
        for t, i in zip(TIMES, idx):
            row: list = [t, float(mixed1[0][i]), float(mixed1[1][i]), float(mixed2[0][i]), float(mixed2[1][i])]
            for s in (stats["linear"], stats["montecarlo"], stats["collocation"], dae):
                row += [float(s["mean"].sel(output="Fr2y").values[i]), float(s["std"].sel(output="Fr2y").values[i])]
            mc = stats["montecarlo"].sel(output="Fr2y")
            row += [f"[{float(mc['mean_ci_low'][i]):.4f}, {float(mc['mean_ci_high'][i]):.4f}]",
                    f"[{float(mc['std_ci_low'][i]):.4f}, {float(mc['std_ci_high'][i]):.4f}]"]
            table.rows.append(row)
            rows_csv.append([tag] + row)
        sd = "5 %/3" if tag == "3sigma" else "5 %"
        md += [f"## Reading `{tag}`: F_r3x, F_r3y ~ Normal(deterministic, std = {sd} of |deterministic|)", "",
               table.markdown(), ""]
        side = compare_methods([stats["linear"], stats["montecarlo"], dae], list(TIMES), outputs=["Fr2y"], labels=["linear", "Monte Carlo", "full DAE"], ci=True)
        md += [f"Fr2y with the Monte Carlo confidence intervals ({tag}):", "", side.markdown(), ""]
        fr3 = [(n, t, float(dae["std"].sel(output=n).values[i]) / abs(float(dae["mean"].sel(output=n).values[i])))
               for n in ("Fr3x", "Fr3y") for t, i in zip(TIMES, idx)]
        md += [f"Full DAE (force-driven): relative std of the resulting F_r3: "
               + ", ".join(f"{n} at t = {t:g} s {r:.2%}" for n, t, r in fr3)
               + f"; the reduced model's inputs have {spread:.2%}.", ""]
        if tag == "3sigma":
            force_driven_table(REPO / "studies" / "pendulum_force_driven_f_act.csv", pendulum, det, spread)
    md += ["## The reference's published values", "",
           "| table | time [s] | method | mean | std |", "|---|---|---|---|---|"]
    md += [f"| {tab} | {t} | {m} | {v[0]:.4f} | {v[1]:.4f} |" for (t, tab), d in REFERENCE.items()
           for m, v in d.items()]
    md += ["", f"Deterministic full DAE (driven): F_r2y = {det['Fr2y'][idx[0]]:.4f} N at 0.1 s, "
               f"{det['Fr2y'][idx[1]]:.4f} N at 0.6 s."]
    (out / "table_4_1.md").write_text("\n".join(md) + "\n")
    with (out / "table_4_1.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["reading"] + table.columns)
        w.writerows(rows_csv)
    print("\n".join(md))
    print(f"\nwritten: {out / 'table_4_1.md'}, {out / 'table_4_1.csv'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
