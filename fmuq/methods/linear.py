"""The linear/quadratic transformation engineers use today: first-order second-moment (FOSM).

mean = f(mu), variance = sum_i (df/dxi_i)^2 var(xi_i) (the reference's Eqs. 4.1-4.2: the mean transforms
linearly, the variance quadratically). Derivatives by central differences in germ space: 2d+1 runs, the
centre (run 0, the nominal run) and mu_i +- h sigma_i per germ, with the step h in units of that germ's std
(default h = 1: a secant over +-1 sigma, which for a smooth but curved f tracks the spread better than a
tangent). Option `second_order = true` adds the quadratic mean correction 1/2 sum_i f''_i sigma_i^2 (the
variance stays first order). The method's distribution is the normal law N(mean, std^2) it implies; its
samples, quantiles and densities are drawn from that law (stratified inverse-CDF points, as the reference's
Appendix B). The 'Sobol' indices are the linear variance shares (df/dxi_i)^2 var_i / var, first = total.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from fmuq.methods.common import (
    ANALYSIS_OPTIONS, ANALYSIS_SPECS, MethodError, Options, OptionSpec, check_options as check_specs, germ_array,
    method_options, ok_mask, output_array, outputs_of, stratified_normal, study_span, variable_groups,
)
from fmuq.chaos.statistics import roundoff_variance
from fmuq.methods import checks
from fmuq.methods.statistics_dataset import Extras, Moments, build_statistics
from fmuq.plan import Plan

NAME = "linear"
OPTIONS: dict[str, object] = {
    "step": 1.0,            # h, in units of each germ's std
    "second_order": False,  # add the quadratic mean correction
    **ANALYSIS_OPTIONS,
}


# the options that decide which runs are made (second_order only changes the analysis of the same runs)
DESIGN_OPTIONS = frozenset({"step"})
SPECS: dict[str, OptionSpec] = {
    "step": OptionSpec("float", 0.0, 10.0, open_low=True),   # in units of each germ's std
    "second_order": OptionSpec("bool"),
    **ANALYSIS_SPECS,
}


def check_options(options: dict, span: tuple[float, float] | None = None, dims: int | None = None) -> None:
    """Types and ranges of the options as written (the support check needs the germs: design())."""
    check_specs(NAME, SPECS, options, span)


def _options(study) -> Options:
    given = method_options(study)
    check_options(given, study_span(study))
    return Options.merge(NAME, OPTIONS, given)


def design(study) -> Plan:
    """Centre, then +h sigma and -h sigma along each germ dimension: 2d+1 runs."""
    opts = _options(study)
    h = float(opts["step"])
    centre = np.array([g.mean for g in study.germs], float)
    rows = [centre]
    for k, g in enumerate(study.germs):
        lo, hi = float(g.ppf(0.0)), float(g.ppf(1.0))
        for sign in (+1.0, -1.0):
            node = centre.copy()
            node[k] += sign * h * g.std
            if not lo <= node[k] <= hi:
                raise MethodError(f"{h:g} sigma leaves the support of germ {study.germ_names[k]!r} "
                                  f"[{lo:g}, {hi:g}]; use a smaller step", key="step")
            rows.append(node)
    info = {"step": h, "nominal_run": 0}
    return Plan(method=NAME, germ=np.array(rows), germ_names=list(study.germ_names), info=info)


def analyze(results: xr.Dataset, study) -> xr.Dataset:
    """Mean, std and linear variance shares from the 2d+1 runs; any failed run is an error."""
    opts = _options(study)
    h = float(opts["step"])
    outputs = outputs_of(results, study)
    germ_names = list(study.germ_names)
    d = len(germ_names)
    values = output_array(results, outputs)
    if values.shape[0] != 2 * d + 1:
        raise MethodError(f"linear: expected {2 * d + 1} runs for {d} germs, found {values.shape[0]}")
    ok = ok_mask(results, values)
    if not ok.all():
        raise MethodError(f"linear: runs {np.flatnonzero(~ok).tolist()} failed; the central differences need all")
    xi = germ_array(results, germ_names)
    centre = np.array([g.mean for g in study.germs])
    if not np.allclose(xi[0], centre):
        raise MethodError("linear: run 0 is not at the germ mean; results do not come from this design")
    f0 = values[0]
    plus, minus = values[1::2], values[2::2]                      # (d, output, time)
    shares = ((plus - minus) / (2 * h)) ** 2                      # (df/dxi sigma)^2 per germ
    variance = shares.sum(axis=0)
    mean = f0.copy()
    shift = 0.5 * ((plus - 2 * f0 + minus) / h ** 2).sum(axis=0)   # 1/2 sum_i f''_i sigma_i^2
    if opts["second_order"]:
        mean = mean + shift
    std = np.sqrt(variance)
    times = np.asarray(results["time"].values, float)
    warnings = checks.linearity_findings(outputs, times, shift, std)

    variables, groups = variable_groups(study, germ_names)
    flat = roundoff_variance(variance, f0, np.max(np.abs(values), axis=(0, 2))[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        parts = [shares[g].sum(axis=0) for g in groups]
        share = np.stack(parts, axis=1) if parts else np.zeros((len(outputs), 0, values.shape[2]))
        share = np.where(flat[:, None, :], np.nan, share / variance[:, None, :])
    z = stratified_normal(int(opts["samples"]))

    def draw(k: int, sl: slice) -> np.ndarray:
        return mean[k, sl, None] + std[k, sl, None] * z[None, :]

    extras = Extras(sobol_first=share, sobol_total=share,
                    attrs={"step": h, "second_order": int(bool(opts["second_order"])),
                           "samples_from": "normal law N(mean, std)"})
    return build_statistics(NAME, results, outputs, germ_names, variables, Moments(mean, std), draw, f0,
                            opts, int(ok.sum()), warnings, extras, getattr(study, "digest", ""), ["linearity"])
