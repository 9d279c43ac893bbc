"""The methods' own checks of their statistics, turned into findings (fmuq.findings) for the user.

Each helper looks at one result (a chaos fit, bootstrap replicates, the runs that survived, the linear
method's second differences) and says what is wrong, where, how badly and what to change.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from fmuq.chaos.sparse_fit import SparseFit
from fmuq.chaos.statistics import sobol_error_bound
from fmuq.chaos.sparse_pertime import GROUP_BREADTH
from fmuq.findings import Finding, worst
from fmuq.methods.sample_summary import order_statistic_ranks

ADVICE = {
    "loo": "raise the order (with more points); if the output is not smooth in the inputs (events, "
           "switches), use montecarlo",
    "loo_sparse": "use more points (the sparse fit chooses its terms and degree itself; sequential = true "
                  "places the new ones); if the output is not smooth in the inputs (events, switches), use "
                  "montecarlo",
    "duplicate_nodes": "use distinct nodes (a rule without repeats: hammersley, sobol, halton)",
    "design": "use more points (oversampling) or a better spread rule",
    "survivors": "fix the failing runs (see the failures) or add points",
    "bootstrap": "use more points per term (oversampling >= 2) for confidence intervals",
    "nominal": "see the failures: the run at the germ mean did not succeed",
    "linearity": "use collocation (or second_order = true for the mean)",
    "sobol_bound": "use more points (or a higher order) to narrow it; read the indices as known only to "
                   "this much (the Sobol table's ± LOO bound, a worst case)",
    "quantile_interval": "read those quantiles as unbounded on that side",
}

SOBOL_BOUND_WARNING = 0.1
"""The worst-case error of a Sobol index (chaos.sobol_error_bound, from the LOO error) above which the
collocation says it cannot vouch for the indices: about LOO 1.5e-3 for an index near 0.5."""

COLLOCATION_CHECKS = ("loo", "design", "duplicate_nodes", "survivors", "bootstrap")


def fit_findings(fit, outputs: Sequence[str], times: np.ndarray, loo_limit: float) -> list[Finding]:
    """The fit's own warnings plus, per output, the worst LOO error above loo_limit.

    fit.loo_error is (output, time); fit.warnings/fit.kinds come from fmuq.chaos.fit.
    """
    sparse = isinstance(fit, SparseFit)
    kinds = getattr(fit, "kinds", None) or ["design"] * len(fit.warnings)   # sparse fits: no kinds
    found = [Finding(kind, text, ADVICE.get(kind, "")) for kind, text in zip(kinds, fit.warnings)]
    loo = np.asarray(fit.loo_error, float).reshape(len(outputs), len(times))
    advice = ADVICE["loo_sparse" if sparse else "loo"]
    for k, name in enumerate(outputs):
        f = worst(name, times, loo[k], loo_limit, "loo", "LOO error (relative, leave-one-out)", advice)
        if f is not None:
            found.append(f)
    if sparse:
        found += optimistic_loo_findings(fit, outputs, times, loo, loo_limit)
    return found


OPTIMISM = 4.0
"""How far the corrected LOO of a support from a wide full-path search may lie below the true error: on a
20-input series (60 sobol runs, 6 designs, 4000 independent points) up to 3.7x where the LOO was <= 0.01."""


def optimistic_loo_findings(fit: SparseFit, outputs: Sequence[str], times: np.ndarray, loo: np.ndarray,
                            loo_limit: float) -> list[Finding]:
    """Per output, the times whose LOO error is below the limit but within OPTIMISM of it and comes from a
    support that lars or omp chose among more than GROUP_BREADTH candidate terms per run: such a search also
    picks terms that fit these runs by chance, so the error there may exceed the limit. (Supports chosen on
    a group of times come from narrower searches only; fmuq.chaos.sparse_pertime.GROUP_BREADTH.)"""
    found = []
    wide = GROUP_BREADTH * fit.n_used
    for k, (name, pick) in enumerate(zip(outputs, fit.per_time)):
        broad = np.array([c.searched > wide for c in pick.candidates])
        at = broad[pick.chosen] & (loo[k] <= loo_limit) & (loo[k] > loo_limit / OPTIMISM)
        if at.any():
            j = int(np.flatnonzero(at)[0])
            found.append(Finding(
                "loo_selection", f"at {int(at.sum())} of {len(times)} time(s) the LOO error is within {OPTIMISM:g}x "
                f"of the limit and comes from a support lars/omp chose among > {GROUP_BREADTH:g} candidate terms "
                "per run; such a LOO was measured up to 3.7x below the error at independent runs",
                "check the surrogate against independent runs (a montecarlo study of the same model) or use more "
                "points", output=name, time=float(times[j]), extra={"times_exceeding": int(at.sum())}))
    return found


def bootstrap_finding(n_boot: int, n_valid: int) -> Finding | None:
    """A finding when the resampled designs could not be fitted often enough for intervals."""
    if n_boot == 0 or n_valid >= max(10, 0.9 * n_boot):
        return None
    what = "no confidence intervals" if n_valid < 10 else "intervals from the fittable replicates only"
    return Finding("bootstrap", f"only {n_valid} of {n_boot} bootstrap replicates could be fitted ({what})",
                   ADVICE["bootstrap"], value=float(n_valid), limit=float(n_boot))


def survivor_finding(n_used: int, n_total: int, failed: Sequence[int], lead: str = "statistics over",
                     unit: str = "runs", needed: float | None = None) -> Finding | None:
    """Failed runs left out of the statistics (biased if failures depend on the inputs)."""
    if n_used >= n_total:
        return None
    shown = ", ".join(str(i) for i in list(failed)[:10]) + (" ..." if len(failed) > 10 else "")
    text = f"{lead} {n_used} of {n_total} {unit}; failed runs [{shown}]"
    if needed is not None and n_used < needed:
        text += f" (below the {needed:g} the design asked for)"
    return Finding("survivors", text + " (biased if the failures depend on the inputs)", ADVICE["survivors"],
                   value=float(n_used), limit=float(n_total))


def linearity_findings(outputs: Sequence[str], times: np.ndarray, shift: np.ndarray, std: np.ndarray,
                       limit: float = 0.1) -> list[Finding]:
    """Per output, where the quadratic mean correction 1/2 sum f'' sigma^2 exceeds `limit` x the std: the
    output is curved over the inputs' spread and the linear transformation misplaces its mean."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(std > 0, np.abs(shift) / std, 0.0)
    found = []
    for k, name in enumerate(outputs):
        f = worst(name, times, ratio[k], limit, "linearity",
                  "second-order mean shift / std (curvature the linear transformation ignores)", ADVICE["linearity"])
        if f is not None:
            found.append(f)
    return found


def interval_findings(outputs: Sequence[str], times: np.ndarray, std: np.ndarray,
                      std_ci: tuple[np.ndarray, np.ndarray], target: float) -> list[Finding]:
    """Per output, where the std's interval half-width relative to the std is wider than `target`."""
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(std > 0, (std_ci[1] - std_ci[0]) / (2 * std), 0.0)
    found = []
    for k, name in enumerate(outputs):
        f = worst(name, times, rel[k], target, "mc_interval", "std interval half-width / std",
                  "add runs (or raise max_runs)")
        if f is not None:
            found.append(f)
    return found


def sobol_findings(outputs: Sequence[str], times: np.ndarray, first: np.ndarray, total: np.ndarray,
                   loo: np.ndarray, limit: float = SOBOL_BOUND_WARNING) -> list[Finding]:
    """Per output (first and total indices (output, variable, time), loo (output, time)), where the indices'
    worst-case error from the LOO error exceeds `limit`: the LOO error may be below its own warning while
    the indices printed to six digits are known only to +-0.2."""
    found = []
    for k, name in enumerate(outputs):
        bound = sobol_error_bound(first[k], total[k], loo[k])
        f = worst(name, times, np.nan_to_num(bound, nan=0.0), limit, "sobol_bound",
                  "worst-case error of the Sobol indices from the LOO error", ADVICE["sobol_bound"])
        if f is not None:
            found.append(f)
    return found


def quantile_interval_finding(levels: Sequence[float], n: int, method: str) -> Finding | None:
    """Which quantile levels n samples cannot bound on one side (sample_summary.order_statistic_ranks gives
    no order statistic there: the moments table's CI cell is empty), and how many samples would. Why
    a warning: the quantile itself is printed, and from 100 runs a 2.5 % quantile lies between the third and
    fourth smallest runs, with nothing in them to bound it from below; 146 samples are the fewest that bound it at 95 %."""
    levels = np.asarray(levels, float)
    low, high = order_statistic_ranks(n, levels)
    sides = [(p, "lower", _fewest(p, 0)) for p, r in zip(levels, low) if r < 0]
    sides += [(p, "upper", _fewest(p, 1)) for p, r in zip(levels, high) if r < 0]
    if not sides:
        return None
    what = ", ".join(f"the {100 * p:g} % quantile from {'below' if side == 'lower' else 'above'}"
                     + (f" (>= {m} samples would)" if m else " (no sample count can)") for p, side, m in sides)
    more = "add runs ([method] runs), or " if method == "montecarlo" else "raise [method] samples, or "
    return Finding("quantile_interval", f"with {n} samples no 95 % interval bounds {what}",
                   (more if any(m for _, _, m in sides) else "") + ADVICE["quantile_interval"], value=float(n),
                   limit=float(max((m for _, _, m in sides if m), default=0)))


def _fewest(level: float, side: int, most: int = 1 << 40) -> int | None:
    """The fewest samples whose order statistics bound the level's quantile on `side` (0 lower, 1 upper):
    bisection over n (bounded sides stay bounded as n grows); None if no n does (level 0 or 1)."""
    if order_statistic_ranks(most, [level])[side][0] < 0:
        return None
    lo, hi = 1, most
    while lo < hi:
        mid = (lo + hi) // 2
        if order_statistic_ranks(mid, [level])[side][0] >= 0:
            hi = mid
        else:
            lo = mid + 1
    return lo
