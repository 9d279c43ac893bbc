"""Editing a design option that extends the plan (Monte Carlo runs = 40 -> 80, same seed) keeps the stored
runs and computes only the new ones; a design that does not contain the stored one is refused in one line."""

from __future__ import annotations

from pathlib import Path

import netCDF4
import numpy as np
import pytest

from fmuq.methods import analyze_results, get_method
from fmuq.orchestrate import run_study
from fmuq.store import StoreError
from fmuq.study import load_study
from test_malformed_inputs import assert_one_line_error, run_cli


def write_study(path: Path, fmu: Path, runs: int, seed: int = 7, sampling: str = "random",
                upper: float = 11000.0, folder: str = "extend") -> Path:
    path.write_text(f"""
[model]
fmu = "{fmu}"
fmi_type = "ModelExchange"
stop = 0.5
output_interval = 0.01

[uncertain.stiffness]
variable = "spring.c"
distribution = "uniform"
lower = 9000.0
upper = {upper}

[uncertain.mass]
variable = "mass.m"
distribution = "normal"
mean = 1.0
std = 0.05

[outputs]
variables = ["y", "mass.v"]

[method]
name = "montecarlo"
runs = {runs}
seed = {seed}
sampling = "{sampling}"

[execution]
workers = 2

[results]
dir = "{path.parent / folder}"
""")
    return path


def run(path: Path):
    """What `fmuq run` does up to the statistics: design, runs (with the preflight), analysis."""
    study = load_study(path)
    plan = get_method(study.method.name).design(study)
    timings: dict = {}
    results = run_study(study, plan, progress=False, preflight=True, timings=timings)
    return study, results, analyze_results(results, study), timings["runs"]


def records(folder: Path) -> int:
    with netCDF4.Dataset(folder / "checkpoint.nc") as nc:
        return len(nc.dimensions["record"])


def test_runs_40_to_80_with_the_same_seed_computes_only_the_40_new_runs(mass_damper_fmu, tmp_path):
    path = write_study(tmp_path / "mc.toml", mass_damper_fmu, runs=40)
    study40, first, _, evaluated = run(path)
    assert evaluated == 41 and first.sizes["run"] == 41  # 40 samples + the nominal run (last)
    preflight = (tmp_path / "extend" / "preflight.nc").stat().st_mtime_ns

    write_study(path, mass_damper_fmu, runs=80)
    study80, extended, stats, evaluated = run(path)
    assert study80.digest != study40.digest and study80.runs_digest == study40.runs_digest
    assert evaluated == 40  # runs 40..79; the 40 stored samples and the nominal run are kept
    assert records(tmp_path / "extend") == 81  # each run recorded once: none computed twice
    assert (tmp_path / "extend" / "preflight.nc").stat().st_mtime_ns == preflight  # not repeated
    assert list(extended.status.values) == ["ok"] * 81
    for name in ("y", "mass.v", "seconds", "stiffness", "mass"):
        # bit for bit, the run times included: these records were carried over, not recomputed
        assert np.array_equal(extended[name].values[:40], first[name].values[:40]), name
        assert np.array_equal(extended[name].values[80], first[name].values[40]), name  # the nominal run
    assert int(extended.attrs["nominal_run"]) == 80

    # the same statistics as a fresh 80-run study in a folder of its own
    fresh_path = write_study(tmp_path / "fresh.toml", mass_damper_fmu, runs=80, folder="fresh")
    _, fresh, fresh_stats, evaluated = run(fresh_path)
    assert evaluated == 81
    for name in ("y", "mass.v"):
        assert np.array_equal(extended[name].values, fresh[name].values), name
    for name in ("mean", "std", "quantiles", "mean_ci_low", "std_ci_high"):
        assert np.array_equal(stats[name].values, fresh_stats[name].values), name
    assert np.all(stats["std"].sel(output="y").values[1:] > 0)


def test_a_design_that_does_not_contain_the_stored_runs_is_refused_in_one_line(mass_damper_fmu, tmp_path,
                                                                               capsys):
    path = write_study(tmp_path / "mc.toml", mass_damper_fmu, runs=12)
    run(path)
    before = (tmp_path / "extend" / "checkpoint.nc").read_bytes()
    write_study(path, mass_damper_fmu, runs=24, seed=8)  # another seed: other samples
    code, _, err = run_cli(["run", path, "--quiet"], capsys)
    assert_one_line_error(code, err, ["different design", "seed", "--fresh"])
    write_study(path, mass_damper_fmu, runs=24, upper=12000.0)  # another distribution: other runs
    code, _, err = run_cli(["run", path, "--quiet"], capsys)
    assert_one_line_error(code, err, ["different version of the study", "--fresh"])
    assert (tmp_path / "extend" / "checkpoint.nc").read_bytes() == before

    # Latin hypercube samples of 24 are not those of 12 plus 12 more
    lhs = write_study(tmp_path / "lhs.toml", mass_damper_fmu, runs=6, sampling="lhs", folder="lhs")
    run(lhs)
    write_study(lhs, mass_damper_fmu, runs=12, sampling="lhs", folder="lhs")
    with pytest.raises(StoreError, match="different design"):
        run(lhs)


def test_more_collocation_points_on_a_nested_rule_reuse_the_stored_runs(mass_damper_fmu, tmp_path):
    """Collocation on scrambled Sobol' points: points = 10 -> 20 computes 10 runs; on Hammersley points
    (the default rule, k/(n+1): not nested) the same edit is refused."""
    def collocation(points: int, rule: str) -> Path:
        path = write_study(tmp_path / f"{rule}.toml", mass_damper_fmu, runs=2, folder=rule)
        text = path.read_text().replace('name = "montecarlo"\nruns = 2\nseed = 7\nsampling = "random"',
                                        f'name = "collocation"\norder = 2\npoints = {points}\nrule = "{rule}"')
        path.write_text(text)
        return path

    _, first, _, evaluated = run(collocation(10, "sobol"))
    assert evaluated == 11
    _, more, _, evaluated = run(collocation(20, "sobol"))
    assert evaluated == 10 and list(more.status.values) == ["ok"] * 21
    assert np.array_equal(more["y"].values[:10], first["y"].values[:10])
    assert np.array_equal(more["y"].values[20], first["y"].values[10])  # the nominal run, last
    run(collocation(10, "hammersley"))
    with pytest.raises(StoreError, match="different design"):
        run(collocation(20, "hammersley"))
