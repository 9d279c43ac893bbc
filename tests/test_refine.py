"""Adaptive refinement (issue 9): nested designs grown until [method] target, every stored run reused.

Truth: Dahlquist's dx/dt = -k x, x(0) = 1 with k ~ U(0.5, 1.5) integrated exactly per communication step
(the stand-in for a model-exchange run at tolerance 1e-10; error = round-off), so
E[x(t)] = (exp(-0.5 t) - exp(-1.5 t)) / t and E[x(t)^2] = (exp(-t) - exp(-3 t)) / (2 t).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from conftest import build_pythonfmu
from fmuq import chaos, findings

FMUS = Path(__file__).parent / "fmus"

STUDY = '''
[model]
fmu = "{fmu}"
stop = 1.0
output_interval = 0.1
communication_step = 0.1

[uncertain.rate]
variable = "k"
distribution = "uniform"
lower = 0.5
upper = 1.5

[outputs]
variables = ["x"]

[method]
name = "{method}"
{options}

[execution]
executor = "serial"
check_numerics = false
'''


@pytest.fixture(scope="module")
def dahlquist_fmu(tmp_path_factory) -> Path:
    return build_pythonfmu(FMUS / "dahlquist.py", tmp_path_factory.mktemp("dahlquist"))


def _closed_form(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = (np.exp(-0.5 * t) - np.exp(-1.5 * t)) / t
    second = (np.exp(-t) - np.exp(-3 * t)) / (2 * t)
    return mean, np.sqrt(second - mean ** 2)


def _study(folder: Path, fmu: Path, method: str, options: str) -> Path:
    path = folder / f"{method}.toml"
    path.write_text(STUDY.format(fmu=fmu, method=method, options=options))
    return path


def test_adaptive_collocation_stops_at_the_first_order_meeting_the_target(dahlquist_fmu, tmp_path, monkeypatch):
    from fmuq.cli import main
    log = tmp_path / "evaluations.log"
    monkeypatch.setenv("FMUQ_EVAL_LOG", str(log))
    path = _study(tmp_path, dahlquist_fmu, "collocation", 'target = 1e-8\nmax_runs = 60')
    assert main(["run", str(path), "--quiet"]) == 0
    folder = tmp_path / "results" / "collocation"
    stats = xr.load_dataset(folder / "statistics.nc")
    results = xr.load_dataset(folder / "results.nc")

    # by hand: the LOO of each order, fitted on the first ceil(3 terms) sobol nodes (row 0 is the nominal run)
    xi = results["xi_rate"].values
    x = results["x"].values
    legendre = chaos.Legendre()
    loo_by_order = {}
    for order in range(1, 8):
        n = 3 * (order + 1)
        if n + 1 > len(xi):
            break
        basis = chaos.Basis([legendre], chaos.total_order_indices(1, order))
        fit = chaos.fit(basis.evaluate(xi[1:n + 1, None]), x[1:n + 1, 1:])   # t > 0: x(0) = 1 does not scatter
        loo_by_order[order] = float(np.max(fit.loo_error))
    first = min(p for p, loo in loo_by_order.items() if loo <= 1e-8)
    assert all(loo_by_order[p] > 1e-8 for p in range(1, first))
    orders = stats["refinement_order"].values.tolist()
    assert orders == list(range(1, first + 1)) and stats.attrs["order"] == first
    np.testing.assert_allclose(stats["refinement_criterion"].sel(output="x").values,
                               [loo_by_order[p] for p in orders], rtol=1e-6)
    assert stats.attrs["refinement_met"] == 1 and stats.attrs["refinement_rule"] == "sobol"

    # the statistics against the closed form
    t = stats["time"].values[1:]
    mean, std = _closed_form(t)
    assert np.max(np.abs(stats["mean"].sel(output="x").values[1:] - mean)) < 1e-6
    assert np.max(np.abs(stats["std"].sel(output="x").values[1:] - std)) < 1e-6

    # earlier steps' runs reused: each node simulated once (+ the preflight's reuse check: 2 nominal runs)
    runs = int(stats["refinement_runs"].values[-1])
    assert runs == 1 + 3 * (first + 1) == results.sizes["run"]
    evaluated = [float(v) for v in log.read_text().split()]
    assert len(evaluated) == runs + 2
    assert len(set(evaluated)) == runs   # the nominal k = 1 three times, every other node once
    assert (folder / "figures" / "convergence.png").is_file()
    print(f"\nadaptive collocation: orders {orders}, runs {stats['refinement_runs'].values.tolist()}, "
          f"max LOO {[f'{v:.2e}' for v in loo_by_order.values()]}; FMU evaluations {len(evaluated)}; "
          f"mean error {np.max(np.abs(stats['mean'].sel(output='x').values[1:] - mean)):.2e}, std error "
          f"{np.max(np.abs(stats['std'].sel(output='x').values[1:] - std)):.2e}")


def test_adaptive_monte_carlo_samples_until_the_std_interval_is_narrow(dahlquist_fmu, tmp_path):
    import fmuq
    path = _study(tmp_path, dahlquist_fmu, "montecarlo", 'target = 0.05\nruns = 64\nsampling = "sobol"')
    study = fmuq.load_study(path)
    results = fmuq.run(study, progress=False)
    stats = fmuq.analyze(results, study)
    steps = stats["refinement_runs"].values
    assert stats.attrs["refinement_met"] == 1 and steps[0] == 65 and np.all(np.diff(steps) > 0)
    assert results.sizes["run"] == steps[-1]
    half = 0.5 * (stats["std_ci_high"] - stats["std_ci_low"]) / stats["std"]
    assert float(half.isel(time=slice(1, None)).max()) <= 0.05
    assert float(stats["refinement_criterion"].values[-2].max()) > 0.05     # the step before was not enough
    _, std = _closed_form(stats["time"].values[1:])
    assert np.max(np.abs(stats["std"].sel(output="x").values[1:] / std - 1)) < 0.05


def test_budget_ends_before_the_target_with_a_warning(dahlquist_fmu, tmp_path, capsys):
    from fmuq.cli import main
    path = _study(tmp_path, dahlquist_fmu, "collocation", "target = 1e-12\nmax_runs = 13")
    assert main(["run", str(path), "--quiet"]) == 0
    out = capsys.readouterr().out
    stats = xr.load_dataset(tmp_path / "results" / "collocation" / "statistics.nc")
    assert stats["refinement_order"].values.tolist() == [1, 2, 3] and stats.attrs["refinement_met"] == 0
    [budget] = [f for f in findings.load(stats.attrs) if f.check == "refinement"]
    assert "target 1e-12 not met within max_runs 13" in budget.message and "[refinement] x" in out


@pytest.mark.parametrize("options, message", [
    ('target = 1e-6\nrule = "hammersley"', "target needs a nested rule (sobol, halton, random: a larger design begins with the smaller one); 'hammersley' does not nest"),
    ("target = 1e-6\nterms = 4", "give the starting order, not terms"),
    ("target = 2.0", "[method] target: must be a finite number in (0, 1), got 2.0"),
    ("target = 1e-6\nmax_runs = 5\norder = 2", "max_runs 5 cannot hold the first step (order 2)"),
])
def test_bad_adaptive_settings_are_refused_at_validate(dahlquist_fmu, tmp_path, capsys, options, message):
    from fmuq.cli import main
    path = _study(tmp_path, dahlquist_fmu, "collocation", options)
    assert main(["validate", str(path)]) == 2
    assert message in capsys.readouterr().err
