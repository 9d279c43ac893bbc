"""The sparse branch of collocation (`solver = "lars" | "omp" | "admissible" | "auto" | "sbl"`, `sparse = true` = auto).

The design is `points` nodes of the chosen rule (no dense basis is built: 20 inputs at degree 5 would be
53130 terms). The fit is fmuq.chaos.sparse_fit over a hyperbolic (default, q) or total-degree candidate basis
whose degree grows from 1 up to `order` (default 10) while the time-aggregated corrected LOO improves; each
output gets its own candidate supports and, at every time, the one with the smallest corrected LOO
(fmuq.chaos.sparse_pertime). The statistics keep the one layout: `multi_index` is the union of the supports
in use and an output's coefficients at a time are 0 on the terms its support there lacks; `loo_error` is the
corrected LOO (Blatman & Sudret 2011) of the OLS refit on the support used at that time. "auto" runs the
LARS, OMP and admissible (downward-closed OMP) paths; attrs sparse_solvers says which path the output's
time-aggregated support came from, sparse_supports lists the candidates, and the variables sparse_support /
sparse_support_terms (output, time) say which one each time uses and its size.
"""

from __future__ import annotations

import numpy as np

from fmuq.methods.common import MethodError, Options, method_options
from fmuq.plan import Plan, plan_with_nominal

SOLVER_OPTIONS: dict[str, object] = {
    "solver": "ols",        # ols (dense least squares) | lars | omp | admissible | auto | sbl (sparse)
    "sparse": False,        # true = solver "auto" unless solver names a sparse one
    "per_time": True,       # sparse: each time picks among a few candidate supports (false: one per output)
}
SOLVERS = ("ols", "lars", "omp", "admissible", "auto", "sbl")
DEFAULT_MAX_ORDER = 10
DEFAULT_RULE = "sobol"
"""The sparse design's rule when `rule` is not given: scrambled, seeded Sobol. Not collocation's Hammersley: on
the 8-D borehole (auto) its unscrambled radical inverses give -1.4 % (50 runs), -6.4 % (60) and -7.1 % (64)
variance error; scrambled Sobol is within 1 % on 14 of 20 seeds at 50 runs (lhs 11, halton 13, random 6)."""


def solver_of(opts: Options) -> str:
    """The solver name from the solver / sparse options (sparse = true alone means "auto")."""
    solver = opts["solver"]
    if solver not in SOLVERS:
        raise MethodError(f"collocation: solver {solver!r} unknown; valid: {list(SOLVERS)}")
    if not isinstance(opts["sparse"], bool):
        raise MethodError(f"collocation: sparse must be true or false, got {opts['sparse']!r}")
    if opts["sparse"] and solver == "ols":
        return "auto"
    return solver


def _settings(study, opts: Options) -> tuple[str, float, int]:
    """(candidate basis kind, q, maximal degree) of a sparse study; refuses what a sparse fit cannot use."""
    given = method_options(study)
    if opts["terms"] is not None:
        raise MethodError("collocation: terms fixes a dense basis; a sparse solver takes order (maximal degree)")
    kind = given.get("basis", "hyperbolic")
    if kind not in ("total", "hyperbolic"):
        raise MethodError(f"collocation: a sparse solver takes basis 'total' or 'hyperbolic', got {kind!r}")
    q = float(opts["q"])
    if not 0 < q <= 1:
        raise MethodError(f"collocation: q must be in (0, 1], got {q:g}")
    order = int(opts["order"]) if opts["order"] is not None else DEFAULT_MAX_ORDER
    if order < 1:
        raise MethodError(f"collocation: order must be >= 1 for a sparse solver, got {order}")
    return kind, (1.0 if kind == "total" else q), order


def design(study, opts: Options, name: str) -> Plan:
    """`points` nodes of the rule (default DEFAULT_RULE) (+ the nominal run); a sparse design needs its size given."""
    from fmuq import chaos
    kind, q, order = _settings(study, opts)
    if opts["points"] is None:
        raise MethodError("collocation: a sparse solver needs points (the design size); e.g. points = 60")
    n = int(opts["points"])
    rule = method_options(study).get("rule", DEFAULT_RULE)
    if rule == "gauss":
        raise MethodError("collocation: rule 'gauss' is a tensor grid; a sparse solver takes hammersley, "
                          "sobol, halton, lhs or random")
    if n < 4:
        raise MethodError(f"collocation: a sparse solver needs points >= 4, got {n}")
    xi = np.asarray(chaos.design_nodes(rule, n, study.germs, seed=opts["seed"], order=1), float)
    info = {"rule": rule, "basis": kind, "order": int(order), "points": n, "seed": int(opts["seed"]),
            "solver": solver_of(opts)}
    return plan_with_nominal(name, study, xi, info, bool(opts["nominal"]))


def fit(study, opts: Options, xi: np.ndarray, values: np.ndarray, mask: np.ndarray, outputs: list[str]):
    """(basis on the union of the supports, maximal degree, SparseFit, attrs) for values (run, output, time)."""
    from fmuq import chaos
    from fmuq.chaos.sparse_fit import sparse_fit
    kind, q, order = _settings(study, opts)
    families = [g.polynomials() for g in study.germs]
    try:
        result = sparse_fit(families, xi, values, mask, solver=solver_of(opts), basis=kind, q=q,
                            max_order=order, per_time=bool(opts["per_time"]))
    except ValueError as exc:
        raise MethodError(f"collocation: {exc}") from None
    basis = chaos.Basis(families, result.indices)
    attrs = {
        "solver": solver_of(opts), "basis": kind, "loo": "corrected (Blatman & Sudret 2011)",
        "rule": method_options(study).get("rule", DEFAULT_RULE),
        "sparse_orders": ", ".join(f"{o}={c.order}" for o, c in zip(outputs, result.choices)),
        "sparse_terms": ", ".join(f"{o}={_span(p.terms)}" for o, p in zip(outputs, result.per_time)),
        "sparse_solvers": ", ".join(f"{o}={c.solver}" for o, c in zip(outputs, result.choices)),
        "sparse_supports": "\n".join(f"{o}: " + "; ".join(f"{k} {c.label} ({len(c.indices)} terms, "
                                                          f"{int(np.sum(p.chosen == k))} times)"
                                                          for k, c in enumerate(p.candidates))
                                      for o, p in zip(outputs, result.per_time)),
        "multi_index_note": "union of the supports the outputs use; an output's coefficients at a time are 0 on "
                            "the terms its support there does not have (sparse_support says which one)",
    }
    return basis, max(c.order for c in result.choices), result, attrs


def _span(values: np.ndarray) -> str:
    """'8' when all equal, else 'min-max'."""
    lo, hi = int(np.min(values)), int(np.max(values))
    return f"{lo}" if lo == hi else f"{lo}-{hi}"


def with_choices(stats, result):
    """stats plus the per-time choice of the fit: sparse_support (output, time), the candidate each time uses
    (numbered as in attrs sparse_supports), and sparse_support_terms (output, time), its number of terms."""
    chosen = np.array([p.chosen for p in result.per_time], np.int32).reshape(stats.sizes["output"], -1)
    terms = np.array([p.terms for p in result.per_time], np.int32).reshape(chosen.shape)
    stats["sparse_support"] = (("output", "time"), chosen, {
        "long_name": "candidate support used at each time (numbered as in the attribute sparse_supports)"})
    stats["sparse_support_terms"] = (("output", "time"), terms, {
        "long_name": "number of chaos terms (incl. the constant) of the support used at each time"})
    if result.placement is not None:
        stats["sparse_placement"] = (("placement_term", "germ"), np.asarray(result.placement, np.int32), {
            "long_name": "multi-indices a sequential design places its next runs for (solver sbl: the admissible "
                         "paths' supports, before the evidence step)"})
    return stats


def placement_support(stats) -> np.ndarray:
    """The multi-indices the next runs of a sequential design serve: sparse_placement if the fit has one (solver
    sbl: the paths' supports; placed for the evidence's longer, uncapped supports, 174 of 180 borehole designs
    were within 1 % at 50 runs instead of 179), else multi_index."""
    name = "sparse_placement" if "sparse_placement" in stats else "multi_index"
    return np.asarray(stats[name].values, int)
