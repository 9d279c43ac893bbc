"""The reference studies end to end through the real pipeline (load_study -> design -> run_study -> analyze).

Smaller copies of the validations in studies/: the collocation mean and std at every output time must lie
inside the Monte Carlo 95 % confidence intervals.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from study_text import STUDIES, rewrite_study, run

from fmuq.report import compare_methods, write_report


def copy_study(name: str, tmp: Path, fmu: Path, method: dict[str, object]) -> Path:
    """studies/<name> with its FMU path, [method] table and results dir replaced."""
    text = rewrite_study((STUDIES / name).read_text(), fmu, method, tmp / Path(name).stem / str(method["name"]))
    text = re.sub(r"^\[execution\]\n(?:[^\[\n].*\n)*", "[execution]\nworkers = 2\n\n", text, flags=re.M)
    path = tmp / f"{Path(name).stem}_{method['name']}.toml"
    path.write_text(text)
    return path


def inside_ci(pce, mc, z: float = 1.96) -> tuple[np.ndarray, np.ndarray]:
    """Boolean (output, time) arrays: PCE mean/std within z standard errors of the MC estimates
    (z = 1.96: inside the stored 95 % confidence intervals)."""
    se_m = (mc["mean_ci_high"] - mc["mean_ci_low"]) / (2 * 1.959964)
    se_s = (mc["std_ci_high"] - mc["std_ci_low"]) / (2 * 1.959964)
    mean_ok = np.abs(pce["mean"] - mc["mean"]) <= z * se_m
    std_ok = np.abs(pce["std"] - mc["std"]) <= z * se_s
    return mean_ok.values, std_ok.values


@pytest.fixture(scope="module")
def pendulum_fmu(reference_fmus) -> Path:
    return reference_fmus / "Pendulum.fmu"


def test_pendulum_collocation_inside_montecarlo_ci(pendulum_fmu, tmp_path):
    """Uniform amplitude: 5 terms on 15 Hammersley nodes vs 200 Monte Carlo runs, every output and time."""
    pce_path = copy_study("pendulum_uniform.toml", tmp_path, pendulum_fmu,
                          {"name": "collocation", "terms": 5, "points": 15, "pdf_times": [0.1, 0.6]})
    mc_path = copy_study("pendulum_uniform.toml", tmp_path, pendulum_fmu,
                         {"name": "montecarlo", "runs": 200, "seed": 7, "pdf_times": [0.1, 0.6]})
    _, pres, pce = run(pce_path)
    _, mres, mc = run(mc_path)
    assert pce.attrs["n_ok"] == 15 and mc.attrs["n_ok"] == 200
    mean_ok, std_ok = inside_ci(pce, mc)
    assert mean_ok.all(), np.argwhere(~mean_ok)
    # where the std is ~0 (t = 0: the amplitude has not acted yet) the std CI degenerates; skip those
    live = (mc["std"] > 1e-6 * mc["std"].max("time")).values
    assert std_ok[live].all(), np.argwhere(~std_ok & live)
    assert float(pce["loo_error"].where(mc["std"] > 1e-6 * mc["std"].max("time")).max()) < 1e-3
    summary = write_report(pres, pce, tmp_path / "report", [0.1, 0.6])
    assert (tmp_path / "report" / "figures" / "temporal_Fr2y.png").stat().st_size > 10_000
    assert "Fr2y" in summary.read_text()
    table = compare_methods([pce, mc], [0.1, 0.6], outputs=["Fr2y"])
    assert len(table.rows) == 2


def test_mass_damper_three_variables_inside_montecarlo_ci(mass_damper_fmu, tmp_path):
    """stiffness, mass, damping +-5 %: order-4 PCE (70 nodes) vs 1200 Monte Carlo runs; Sobol indices sum <= 1."""
    pce_path = copy_study("mass_damper.toml", tmp_path, mass_damper_fmu,
                          {"name": "collocation", "order": 4, "oversampling": 2.0, "samples": 1000})
    mc_path = copy_study("mass_damper.toml", tmp_path, mass_damper_fmu,
                         {"name": "montecarlo", "runs": 1200, "seed": 11, "samples": 1000})
    _, _, pce = run(pce_path)
    _, _, mc = run(mc_path)
    assert pce.attrs["n_ok"] == 70
    live = (mc["std"] > 1e-3 * mc["std"].max("time")).values
    # 101 correlated times: ask for every one within 3.5 standard errors rather than 95 % of them in the CI
    mean_ok, std_ok = inside_ci(pce, mc, z=3.5)
    assert mean_ok[live].all() and std_ok[live].all()
    first = pce["sobol_first"].sel(output="y").values[:, live[0]]
    total = pce["sobol_total"].sel(output="y").values[:, live[0]]
    assert np.all(first.sum(axis=0) <= 1 + 1e-9) and np.all(total >= first - 1e-12)
    # stiffness and mass set the frequency; damping matters least
    assert total[2].mean() < total[0].mean() and total[2].mean() < total[1].mean()
