"""Monte Carlo: plain or quasi-random nodes pushed through the germs' inverse CDFs; sample statistics.

The confidence intervals (fmuq.intervals) are Hall's skewness-corrected t intervals, for the mean on the
values and for the std on the jackknife pseudo-values of s^2 (kurtosis and skewness of s^2 included); they
assume independent draws, so for quasi-random rules (sobol, halton, lhs) they are conservative.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from fmuq.methods.common import (
    ANALYSIS_OPTIONS, ANALYSIS_SPECS, MAX_RUNS, MethodError, Options, OptionSpec, check_options as check_specs,
    method_options, ok_mask, output_array, outputs_of, statistic_runs, study_span, variable_groups,
)
from fmuq.methods import checks
from fmuq.methods.sample_summary import from_runs
from fmuq.methods.statistics_dataset import Extras, Moments, build_statistics
from fmuq.plan import Plan, plan_with_nominal

NAME = "montecarlo"
OPTIONS: dict[str, object] = {
    "runs": 1000,
    "sampling": "random",   # random | sobol | halton | lhs
    "seed": 0,
    "confidence": 0.95,
    "nominal": True,        # add one run at the germ mean (not part of the statistics)
    "target": None,         # adaptive (fmuq.refine): sample until every std's 95 % half-width / std <= target
    "max_runs": None,       # adaptive: run budget (default 100000)
    **ANALYSIS_OPTIONS,
}
SAMPLINGS = ("random", "sobol", "halton", "lhs")
# the options that decide which runs are made (the study digest covers these, not the analysis options)
DESIGN_OPTIONS = frozenset({"runs", "sampling", "seed", "nominal", "target", "max_runs"})
SPECS: dict[str, OptionSpec] = {
    "runs": OptionSpec("int", 2, MAX_RUNS),
    "sampling": OptionSpec("choice", choices=SAMPLINGS),
    "seed": OptionSpec("int", 0, 2**63 - 1),
    "confidence": OptionSpec("float", 0.0, 1.0, open_low=True, open_high=True),
    "nominal": OptionSpec("bool"),
    "target": OptionSpec("float", 0.0, 1.0, open_low=True, open_high=True),   # fmuq.refine
    "max_runs": OptionSpec("int", 3, MAX_RUNS),
    **ANALYSIS_SPECS,
}


def check_options(options: dict, span: tuple[float, float] | None = None, dims: int | None = None) -> None:
    """Types and ranges of the options as written (dims: unused, the design has no size limit of its own)."""
    check_specs(NAME, SPECS, options, span)


def _options(study) -> Options:
    given = method_options(study)
    check_options(given, study_span(study))
    return Options.merge(NAME, OPTIONS, given)


def design(study) -> Plan:
    """runs seeded nodes (runs, d), plus the nominal run last when enabled."""
    import warnings as _w
    from fmuq import chaos
    opts = _options(study)
    with _w.catch_warnings():          # scipy warns when a Sobol' sample size is not a power of 2
        _w.simplefilter("ignore", UserWarning)
        xi = np.asarray(chaos.design_nodes(opts["sampling"], int(opts["runs"]), study.germs,
                                           seed=int(opts["seed"])), float)
    info = {"sampling": opts["sampling"], "seed": int(opts["seed"]), "runs": int(opts["runs"])}
    return plan_with_nominal(NAME, study, xi, info, bool(opts["nominal"]))


def sample_moments(values: np.ndarray, confidence: float = 0.95) -> Moments:
    """Mean, std (ddof=1) and their confidence intervals over axis 0 of values (n, ...) (fmuq.intervals:
    Hall's skewness-corrected t intervals; the std's on the jackknife pseudo-values of s^2; NaN for n < 3)."""
    from fmuq.intervals import mean_interval, std_interval
    n = values.shape[0]
    mean = values.mean(axis=0)
    std = values.std(axis=0, ddof=1)
    nan = np.full(mean.shape, np.nan)
    std_ci = std_interval(values, confidence) if n >= 3 else (nan, nan)
    return Moments(mean, std, mean_interval(values, confidence), std_ci)


def analyze(results: xr.Dataset, study) -> xr.Dataset:
    """Sample statistics over the successful runs (the nominal run excluded)."""
    opts = _options(study)
    outputs = outputs_of(results, study)
    germ_names = list(study.germ_names)
    values = output_array(results, outputs)
    ok = ok_mask(results, values)
    nominal_run, sample_runs = statistic_runs(results)
    use = ok & sample_runs
    n_total, n_used = int(sample_runs.sum()), int(use.sum())
    if n_used < 2:
        raise MethodError(f"montecarlo: only {n_used} of {n_total} runs succeeded; need at least 2")
    warnings: list = []
    failed = [int(i) for i in np.flatnonzero(sample_runs & ~ok)]
    lost = checks.survivor_finding(n_used, n_total, failed)
    if lost is not None:
        warnings.append(lost)
    good = values[use]
    moments = sample_moments(good, float(opts["confidence"]))
    target = opts.values.get("target")
    done = ["survivors"]
    if target is not None:
        done.append("mc_interval")
        warnings.extend(checks.interval_findings(outputs, np.asarray(results["time"].values, float),
                                                 moments.std, moments.std_ci, float(target)))
    if nominal_run is not None and ok[nominal_run]:
        nominal = values[nominal_run]
    else:
        nominal = np.full(moments.mean.shape, np.nan)
    variables, _ = variable_groups(study, germ_names)

    return build_statistics(NAME, results, outputs, germ_names, variables, moments, from_runs(good), nominal, opts,
                            n_used, warnings, Extras(attrs={"sampling": opts["sampling"], "seed": int(opts["seed"]),
                                                            "confidence": float(opts["confidence"]),
                                                            "samples_from": "runs"}),
                            getattr(study, "digest", ""), done)
