"""Morris screening as a method: r (d + 1) runs, and a verdict on which uncertain quantities are inert.

Run it before a chaos study with tens of inputs; the verdict (summary.md, the CLI's last lines, the
statistics attrs screening_inert / screening_influential) names the quantities whose mu* stays below
`threshold` of the largest at every output and time: fix those at their nominal values (move them to
[parameters]) and give the rest to the chaos. Nothing is dropped silently: the study itself is unchanged.

Statistics layout: morris_mu, morris_mu_star, morris_sigma (output, variable, time) per uncertain quantity
(a KL input's modes: the largest of them); mean/std/quantiles are those of the design's runs, which are grid
points, not a random sample (attrs samples_from says so); Sobol indices NaN.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from fmuq.methods.common import (
    ANALYSIS_OPTIONS, ANALYSIS_SPECS, MethodError, Options, OptionSpec, check_options as check_specs,
    method_options, ok_mask, output_array, outputs_of, statistic_runs, study_span, variable_groups,
)
from fmuq.methods.montecarlo import sample_moments
from fmuq.methods.sample_summary import from_runs
from fmuq.methods.statistics_dataset import Extras, build_statistics
from fmuq.plan import Plan, plan_with_nominal

NAME = "morris"
OPTIONS: dict[str, object] = {
    "trajectories": 10,     # r: runs = r (d + 1)
    "levels": 4,            # p, even: the grid (j + 1/2) / p in probability, steps of p/2 levels
    "threshold": 0.05,      # inert: mu* below this fraction of the largest mu* everywhere
    "seed": 0,
    "nominal": True,
    **ANALYSIS_OPTIONS,
}
# the options that decide which runs are made (the study digest covers these, not the analysis options)
DESIGN_OPTIONS = frozenset({"trajectories", "levels", "seed", "nominal"})
SPECS: dict[str, OptionSpec] = {
    "trajectories": OptionSpec("int", 2, 100_000),
    "levels": OptionSpec("int", 2, 1000),
    "threshold": OptionSpec("float", 0.0, 1.0, open_low=True, open_high=True),
    "seed": OptionSpec("int", 0, 2**63 - 1),
    "nominal": OptionSpec("bool"),
    **ANALYSIS_SPECS,
}


def check_options(options: dict, span: tuple[float, float] | None = None, dims: int | None = None) -> None:
    """Types and ranges of the options as written; levels must be even (a move jumps levels / 2)."""
    check_specs(NAME, SPECS, options, span)
    if int(options.get("levels", 4)) % 2:
        raise MethodError(f"must be an even number >= 2, got {options['levels']}", key="levels")


def _options(study) -> Options:
    given = method_options(study)
    check_options(given, study_span(study))
    return Options.merge(NAME, OPTIONS, given)


def _design(study, opts: Options):
    from fmuq.screening import morris_design
    try:
        return morris_design(study.germs, int(opts["trajectories"]), int(opts["levels"]), int(opts["seed"]))
    except ValueError as exc:
        raise MethodError(f"morris: {exc}") from None


def design(study) -> Plan:
    """The trajectories' runs in order (+ the nominal run last)."""
    opts = _options(study)
    md = _design(study, opts)
    xi = md.xi
    info = {"trajectories": md.trajectories, "levels": md.levels, "seed": int(opts["seed"])}
    return plan_with_nominal(NAME, study, xi, info, bool(opts["nominal"]))


def analyze(results: xr.Dataset, study) -> xr.Dataset:
    """Elementary effects over the trajectories whose runs all succeeded; the verdict as a finding."""
    from fmuq.screening import morris_indices, screening_verdict
    opts = _options(study)
    md = _design(study, opts)
    outputs = outputs_of(results, study)
    germ_names = list(study.germ_names)
    values = output_array(results, outputs)                  # (run, output, time)
    ok = ok_mask(results, values)
    nominal_run, design_runs = statistic_runs(results)
    r, d = md.moved.shape
    n = r * (d + 1)
    whole = ok[:n].reshape(r, d + 1).all(axis=1)
    warnings: list[str] = []
    if whole.sum() < 2:
        raise MethodError(f"morris: only {int(whole.sum())} of {r} trajectories ran completely; need at least 2")
    if not whole.all():
        warnings.append(f"elementary effects from {int(whole.sum())} of {r} trajectories (failed runs)")
    keep = np.repeat(whole, d + 1)
    sub = type(md)(md.unit[keep], md.xi[keep], md.moved[whole], md.delta[whole], md.levels)
    ind = morris_indices(sub, values[:n][keep])              # (d, output, time)
    variables, groups = variable_groups(study, germ_names)
    verdict = screening_verdict(ind.mu_star, variables, groups, float(opts["threshold"]))

    def grouped(a: np.ndarray) -> np.ndarray:                # (output, variable, time), a group's largest |.|
        g = [a[k][np.argmax(np.abs(a[k]).reshape(len(k), -1).max(axis=1))] for k in groups]
        return np.moveaxis(np.array(g), 0, 1)

    used = ok & design_runs
    good = values[used]
    moments = sample_moments(good, 0.95)
    nominal = values[nominal_run] if nominal_run is not None and ok[nominal_run] else np.full(moments.mean.shape, np.nan)
    moments.mean_ci = moments.std_ci = None
    extras = Extras(attrs={"trajectories": int(whole.sum()), "levels": md.levels, "seed": int(opts["seed"]),
                           "threshold": float(opts["threshold"]), "screening_inert": ", ".join(verdict.inert),
                           "screening_influential": ", ".join(verdict.influential),
                           "screening": verdict.line(), "samples_from": "runs (Morris grid, not a random sample)"})
    stats = build_statistics(NAME, results, outputs, germ_names, variables, moments, from_runs(good),
                             nominal, opts, int(used.sum()), warnings, extras, getattr(study, "digest", ""))
    for name, a in (("morris_mu", ind.mu), ("morris_mu_star", ind.mu_star), ("morris_sigma", ind.sigma)):
        stats[name] = (("output", "variable", "time"), grouped(np.asarray(a)))
    from fmuq.findings import Finding, load, store
    kept = [] if load(stats.attrs) else [Finding("fit", w) for w in warnings]
    store(stats.attrs, kept + [Finding("screening", verdict.line(),
                                       "fix the inert quantities at their nominal values before a chaos study"
                                       if verdict.inert else "")], ["screening"])
    return stats
