"""Polynomial-chaos collocation (the reference work's method): least-squares PCE on design nodes.

design: nodes from fmuq.chaos.design_nodes (default: the reference's Hammersley rule, 3x oversampled), plus
one extra run at the germ mean (the nominal run of the heat maps; it is not used in the fit, so the design
stays exactly the one asked for). analyze: one vectorised fit for every output and time step; mean/std from
the coefficients, Sobol indices grouped by uncertain quantity, the closed-form LOO error, and `samples`
surrogate evaluations per time for quantiles, histograms and densities.
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from fmuq.methods.common import (
    ANALYSIS_OPTIONS, MethodError, Options, germ_array, method_options, ok_mask, output_array, outputs_of,
    statistic_runs, variable_groups,
)
from fmuq.methods import sparse_collocation
from fmuq.methods.statistics_dataset import Extras, Moments, build_statistics
from fmuq.plan import Plan

NAME = "collocation"
OPTIONS: dict[str, object] = {
    "terms": None,          # number of PCE terms (total-order basis); the reference: 5
    "order": None,          # total/tensor/hyperbolic degree; default 3 when neither terms nor order is given
    "points": None,         # number of nodes; default ceil(oversampling * terms)
    "oversampling": 3.0,    # the reference: 15 nodes for 5 terms
    "rule": "hammersley",   # hammersley | gauss | sobol | halton | lhs | random
    "basis": "total",       # total | tensor | hyperbolic
    "q": 0.75,              # q-norm of the hyperbolic basis
    "seed": 0,              # for the random rules and the surrogate samples
    "nominal": True,        # add one run at the germ mean (drawn on the heat maps)
    **sparse_collocation.SOLVER_OPTIONS,   # solver = ols | lars | omp, sparse = false
    **ANALYSIS_OPTIONS,
}
RULES = ("hammersley", "gauss", "sobol", "halton", "lhs", "random")
BASES = ("total", "tensor", "hyperbolic")


def _options(study) -> Options:
    opts = Options.merge(NAME, OPTIONS, method_options(study))
    if opts["rule"] not in RULES:
        raise MethodError(f"collocation: rule {opts['rule']!r} unknown; valid: {list(RULES)}")
    if opts["basis"] not in BASES:
        raise MethodError(f"collocation: basis {opts['basis']!r} unknown; valid: {list(BASES)}")
    return opts


def basis_for(study, opts: Options | None = None):
    """The PCE basis (families of the study's germs, multi-indices from terms/order and basis type)."""
    from fmuq import chaos
    opts = opts or _options(study)
    d = len(study.germs)
    if opts["terms"] is not None and opts["order"] is not None:
        raise MethodError("collocation: give terms or order, not both")
    if opts["terms"] is not None:
        if opts["basis"] != "total":
            raise MethodError("collocation: terms only fixes a total-order basis; give order for tensor/hyperbolic")
        try:
            order = chaos.order_for_terms(d, int(opts["terms"]))
        except ValueError as exc:
            raise MethodError(f"collocation: {exc}") from None
    else:
        order = int(opts["order"]) if opts["order"] is not None else 3
    if opts["basis"] == "total":
        indices = chaos.total_order_indices(d, order)
    elif opts["basis"] == "tensor":
        indices = chaos.tensor_indices(d, order)
    else:
        indices = chaos.hyperbolic_indices(d, order, float(opts["q"]))
    families = [g.polynomials() for g in study.germs]
    return chaos.Basis(families, np.asarray(indices)), order


def design(study) -> Plan:
    """Collocation nodes (runs, d) for the study's germs; the last run is the nominal one when enabled."""
    from fmuq import chaos
    opts = _options(study)
    if sparse_collocation.solver_of(opts) != "ols":
        return sparse_collocation.design(study, opts, NAME)
    basis, order = basis_for(study, opts)
    n = int(opts["points"]) if opts["points"] is not None else math.ceil(float(opts["oversampling"]) * basis.n_terms)
    if opts["rule"] != "gauss" and n < basis.n_terms:
        raise MethodError(f"collocation: {n} points cannot fit {basis.n_terms} terms")
    xi = np.asarray(chaos.design_nodes(opts["rule"], n, study.germs, seed=opts["seed"], order=order), float)
    A = basis.evaluate(xi)
    try:
        chaos.check_design(A)
    except ValueError as exc:
        raise MethodError(f"collocation: design refused: {exc}") from None
    info = {
        "rule": opts["rule"], "basis": opts["basis"], "order": int(order), "terms": int(basis.n_terms),
        "points": int(len(xi)), "condition": float(np.linalg.cond(A)), "seed": int(opts["seed"]),
        "nominal_run": -1,
    }
    if opts["nominal"]:
        info["nominal_run"] = int(len(xi))
        xi = np.vstack([xi, [[g.mean for g in study.germs]]])
    return Plan(method=NAME, germ=xi, germ_names=list(study.germ_names), info=info)


def analyze(results: xr.Dataset, study) -> xr.Dataset:
    """Fit the PCE at every output and time step on the surviving nodes and summarise it."""
    from fmuq import chaos
    opts = _options(study)
    solver = sparse_collocation.solver_of(opts)
    basis, order = basis_for(study, opts) if solver == "ols" else (None, None)
    outputs = outputs_of(results, study)
    germ_names = list(study.germ_names)
    xi = germ_array(results, germ_names)
    values = output_array(results, outputs)                 # (run, output, time)
    ok = ok_mask(results, values)
    nominal_run, design_runs = statistic_runs(results)
    mask = ok & design_runs
    n_design, n_used = int(design_runs.sum()), int(mask.sum())
    warnings: list[str] = []
    if solver == "ols" and n_used < basis.n_terms:
        raise MethodError(f"collocation: only {n_used} of {n_design} runs succeeded; "
                          f"{basis.n_terms} terms need at least {basis.n_terms}")
    if n_used < n_design:
        failed = [int(i) for i in np.flatnonzero(design_runs & ~ok)]
        warnings.append(f"refit on {n_used} of {n_design} nodes; failed runs {failed}")
    clean = np.where(mask[:, None, None], values, 0.0)      # failed runs may hold NaN; the mask drops them
    sparse_attrs: dict = {}
    if solver == "ols":
        fit = chaos.fit(basis.evaluate(xi), clean, mask=mask)
    else:
        basis, order, fit, sparse_attrs = sparse_collocation.fit(study, opts, xi, clean, mask, outputs)
    warnings.extend(fit.warnings)
    note = getattr(getattr(study, "correlation", None), "sobol_note", None)   # dependent inputs ([correlation])
    if note:
        sparse_attrs["sobol_note"] = note
    coeffs = np.asarray(fit.coefficients, float)            # (term, output, time)
    mean = coeffs[0]
    std = np.sqrt((coeffs[1:] ** 2).sum(axis=0))

    variables, groups = variable_groups(study, germ_names)
    first, total = chaos.sobol_indices(coeffs, basis.indices, groups)
    first = np.moveaxis(np.asarray(first, float), 0, 1)    # (output, variable, time)
    total = np.moveaxis(np.asarray(total, float), 0, 1)

    rng = np.random.default_rng(opts["seed"])
    germ_samples = np.column_stack([g.sample(int(opts["samples"]), rng) for g in study.germs])
    A_samples = basis.evaluate(germ_samples)                # (n, term)

    def draw(sl: slice) -> np.ndarray:
        return np.tensordot(A_samples, coeffs[:, :, sl], axes=(1, 0))

    if nominal_run is not None and ok[nominal_run]:
        nominal = values[nominal_run]
    else:
        at_mean = basis.evaluate(np.array([[g.mean for g in study.germs]]))
        nominal = np.tensordot(at_mean, coeffs, axes=(1, 0))[0]
        if nominal_run is not None:
            warnings.append("nominal run failed; nominal line drawn from the surrogate at the germ mean")
    extras = Extras(
        coefficients=np.moveaxis(coeffs, 0, 1), multi_index=np.asarray(basis.indices),
        sobol_first=first, sobol_total=total, loo_error=np.asarray(fit.loo_error, float),
        attrs={"rule": opts["rule"], "basis": opts["basis"], "order": int(order), "terms": int(basis.n_terms),
               "n_used": int(fit.n_used), "condition": float(fit.condition), "samples_from": "surrogate",
               **sparse_attrs},
    )
    stats = build_statistics(NAME, results, outputs, germ_names, variables, Moments(mean, std),
                            draw, nominal, opts, n_used, warnings, extras, getattr(study, "digest", ""))
    if note:                            # in summary.md and the CLI's last lines, with the other findings
        from fmuq.findings import Finding, load, store
        kept = [] if load(stats.attrs) else [Finding("fit", w) for w in warnings]   # the text warnings stay
        store(stats.attrs, kept + [Finding("dependent_inputs", note)])
    return stats
