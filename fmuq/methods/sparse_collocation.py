"""The sparse branch of collocation (`solver = "lars" | "omp" | "admissible" | "auto"`, `sparse = true` = auto).

The design is `points` nodes of the chosen rule (no dense basis is built: 20 inputs at degree 5 would be
53130 terms). The fit is fmuq.chaos.sparse_fit over a hyperbolic (default, q) or total-degree candidate basis
whose degree grows from 1 up to `order` (default 10) while the time-aggregated corrected LOO improves; each
output gets its own support and degree. The statistics keep the one layout: `multi_index` is the union of
the outputs' supports and an output's coefficients are 0 on the terms it did not select; `loo_error` is the
corrected LOO (Blatman & Sudret 2011) of the OLS refit on the support. "auto" runs the LARS, OMP and
admissible (downward-closed OMP) paths per output and keeps the smallest corrected LOO; attrs sparse_solvers
says which path each output's support came from.
"""

from __future__ import annotations

import numpy as np

from fmuq.methods.common import MethodError, Options, method_options
from fmuq.plan import Plan, plan_with_nominal

SOLVER_OPTIONS: dict[str, object] = {
    "solver": "ols",        # ols (dense least squares) | lars | omp | admissible | auto (sparse)
    "sparse": False,        # true = solver "auto" unless solver names a sparse one
}
SOLVERS = ("ols", "lars", "omp", "admissible", "auto")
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
                            max_order=order)
    except ValueError as exc:
        raise MethodError(f"collocation: {exc}") from None
    basis = chaos.Basis(families, result.indices)
    attrs = {
        "solver": solver_of(opts), "basis": kind, "loo": "corrected (Blatman & Sudret 2011)",
        "rule": method_options(study).get("rule", DEFAULT_RULE),
        "sparse_orders": ", ".join(f"{o}={c.order}" for o, c in zip(outputs, result.choices)),
        "sparse_terms": ", ".join(f"{o}={len(c.indices)}" for o, c in zip(outputs, result.choices)),
        "sparse_solvers": ", ".join(f"{o}={c.solver}" for o, c in zip(outputs, result.choices)),
        "multi_index_note": "union of the outputs' sparse supports; an output's coefficients are 0 on the "
                            "terms it did not select",
    }
    return basis, max(c.order for c in result.choices), result, attrs
