"""Adaptive refinement: grow a nested design until the statistics meet `[method] target`, or `max_runs`.

Every step's plan begins with the previous one (row 0 is the nominal run, then the first n points of ONE
seeded sobol / halton / random sequence), so the store keeps every run and only the new rows are evaluated.

- collocation: order p0, p0 + 1, ... with ceil(oversampling * terms(p)) nodes; stop at the first order whose
  leave-one-out error is <= target for every output at every time where the output scatters.
- montecarlo: a first block of `runs` samples, then the total the CLT predicts for the target (+10 %, at
  least one more block, at most 4x); stop when the 95 % interval half-width of every std, relative to that
  std, is <= target.

The history is not stored anywhere but the statistics: analysis replays the same decisions on prefixes of
the final results (the steps are deterministic), so `fmuq run` and fmuq.run + fmuq.analyze agree.
"""

from __future__ import annotations

import copy
import math
import warnings as _warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import xarray as xr

from fmuq import findings
from fmuq.findings import Finding
from fmuq.methods.common import MethodError, method_options
from fmuq.plan import Plan

if TYPE_CHECKING:  # pragma: no cover - the study package is imported by the caller
    from fmuq.study import Study

NESTED = ("sobol", "halton", "random")
DEFAULT_MAX_RUNS = {"collocation": 500, "montecarlo": 100_000}
STEP_SAMPLES = 256      # surrogate/histogram samples of the intermediate steps (only moments and LOO matter;
                        # collocation steps skip the bootstrap too)
MAX_ORDER = 40
SCATTER = 1e-9          # an output scatters where its std exceeds this share of its scale


@dataclass
class Step:
    """One refinement step: its plan size, order (collocation) and the criterion per output."""

    runs: int
    order: int
    criterion: np.ndarray            # (output,) worst LOO / relative half-width over time
    mean: np.ndarray                 # (output, time)
    std: np.ndarray                  # (output, time)


@dataclass
class Refinement:
    method: str
    target: float
    max_runs: int
    rule: str
    steps: list[Step] = field(default_factory=list)
    met: bool = False
    on_step: Callable[["Refinement"], None] | None = field(default=None, repr=False)


def is_adaptive(study: Study) -> bool:
    """[method] target (refine the order / the sample) or a sequential sparse design (fmuq.refine_sequential)."""
    from fmuq.refine_sequential import is_sequential
    return method_options(study).get("target") is not None or is_sequential(study)


def settings(study: Study) -> tuple[str, float, int, str]:
    """(method, target, max_runs, nested rule), refusing options that cannot refine."""
    name = study.method.name
    opts = method_options(study)
    if name not in DEFAULT_MAX_RUNS:
        raise MethodError(f"{name}: target is for collocation and montecarlo only")
    target = opts["target"]
    if isinstance(target, bool) or not isinstance(target, (int, float)) or not 0 < target < 1:
        raise MethodError(f"{name}: target must be a number in (0, 1) (a relative error), got {target!r}")
    max_runs = opts.get("max_runs") or DEFAULT_MAX_RUNS[name]
    if isinstance(max_runs, bool) or not isinstance(max_runs, int) or max_runs < 3:
        raise MethodError(f"{name}: max_runs must be an integer >= 3, got {max_runs!r}")
    key = "rule" if name == "collocation" else "sampling"
    rule = opts.get(key, "sobol")
    if rule not in NESTED:
        raise MethodError(f"{name}: target needs a nested {key} ({', '.join(NESTED)}: a larger design "
                          f"begins with the smaller one); {rule!r} does not nest", key=key)
    if name == "collocation":
        if opts.get("solver", "ols") != "ols" or opts.get("sparse"):
            raise MethodError("collocation: target raises the order of the dense fit (solver = \"ols\"); the "
                              "sparse solvers adapt their degree on a fixed design of `points` runs", key="solver")
        for key in ("terms", "points"):
            if opts.get(key) is not None:
                raise MethodError(f"collocation: with target, give the starting order, not {key} (the nodes "
                                  "follow from order and oversampling)", key=key)
    return name, float(target), int(max_runs), rule


# ----------------------------------------------------------------------------------------- the steps
# Shared with fmuq.refine_sequential (the third loop): step_study, step_nodes, scattering, worst, record_step.

def step_study(study: Study, **options: Any) -> Study:
    """A shallow copy of the study whose method options are replaced (same digest: the same runs)."""
    new = copy.copy(study)
    method = copy.copy(study.method)
    method.options = {**method_options(study), **options}
    new.method = method
    method.options = {k: v for k, v in method.options.items() if v is not None}  # None: leave the option out
    return new


def step_nodes(rule: str, n: int, study: Study, seed: int) -> np.ndarray:
    """The first n nodes (germ space) of the nested rule; the same call gives the same nodes on replay."""
    from fmuq import chaos
    with _warnings.catch_warnings():       # scipy: Sobol' balance properties need powers of 2
        _warnings.simplefilter("ignore", UserWarning)
        return np.asarray(chaos.design_nodes(rule, n, study.germs, seed=seed), float)


def _plan(study: Study, name: str, rule: str, n: int, info: dict) -> Plan:
    """Row 0: the nominal run; then the first n nodes of the nested sequence."""
    seed = int(method_options(study).get("seed", 0))
    centre = np.array([[g.mean for g in study.germs]], float)
    germ = np.vstack([centre, step_nodes(rule, n, study, seed)])
    return Plan(method=name, germ=germ, germ_names=list(study.germ_names),
                info={**info, "seed": seed, "nominal_run": 0, "adaptive": 1,
                      "target": float(method_options(study)["target"])})


def scattering(stats: xr.Dataset) -> np.ndarray:
    """(output, time) mask: where the output scatters (LOO and relative widths mean nothing elsewhere)."""
    std = np.asarray(stats["std"].transpose("output", "time").values, float)
    mean = np.asarray(stats["mean"].transpose("output", "time").values, float)
    scale = np.maximum(np.nanmax(np.abs(mean), axis=1), np.nanmax(std, axis=1))[:, None]
    return std > SCATTER * np.maximum(scale, np.finfo(float).tiny)


def worst(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per output the largest value where mask holds (NaN counts as not met: inf)."""
    v = np.where(np.isnan(values), np.inf, values)
    return np.array([float(np.max(v[k][mask[k]])) if mask[k].any() else 0.0 for k in range(len(v))])


def record_step(refinement: Refinement, plan: Plan, order: int, criterion: np.ndarray, stats: xr.Dataset) -> None:
    """Append the step (runs, order, criterion, mean and std) to the history and tell on_step."""
    refinement.steps.append(Step(plan.runs, order, criterion,
                                 np.asarray(stats["mean"].transpose("output", "time").values, float),
                                 np.asarray(stats["std"].transpose("output", "time").values, float)))
    if refinement.on_step is not None:
        refinement.on_step(refinement)


Provide = Callable[["Study", Plan], xr.Dataset]      # (step study, plan) -> results of that plan


def refine(study: Study, provide: Provide, on_step: Callable[[Refinement], None] | None = None,
           ) -> tuple[Refinement, Study, xr.Dataset]:
    """Run the refinement loop; returns (history, the final step's study, the final results).
    on_step(refinement) is called after every step (progress lines)."""
    from fmuq import refine_sequential
    if refine_sequential.is_sequential(study):
        points, _, _, rule = refine_sequential.settings(study)
        refinement = Refinement("collocation", math.nan, points, rule, on_step=on_step)
        return (refinement, *refine_sequential.sequential(study, refinement, provide))
    name, target, max_runs, rule = settings(study)
    refinement = Refinement(name, target, max_runs, rule, on_step=on_step)
    loop = _collocation if name == "collocation" else _montecarlo
    return (refinement, *loop(study, refinement, provide))


def _collocation(study: Study, refinement: Refinement, provide: Provide) -> tuple[Study, xr.Dataset]:
    from fmuq.methods import collocation
    opts = method_options(study)
    order = int(opts.get("order") or 1)
    oversampling = float(opts.get("oversampling", collocation.OPTIONS["oversampling"]))
    last = None
    while order <= MAX_ORDER:
        probe = step_study(study, order=order, rule=refinement.rule)
        basis, _ = collocation.basis_for(probe)
        n = math.ceil(oversampling * basis.n_terms)
        if n + 1 > refinement.max_runs:
            break
        at_step = step_study(probe, points=n, samples=STEP_SAMPLES, oversampling=None, bootstrap=0)
        info = {"rule": refinement.rule, "basis": opts.get("basis", "total"), "order": order,
                "terms": int(basis.n_terms), "points": n}
        plan = _plan(study, "collocation", refinement.rule, n, info)
        results = provide(at_step, plan)
        stats = collocation.analyze(results, at_step)
        loo = np.asarray(stats["loo_error"].transpose("output", "time").values, float)
        record_step(refinement, plan, order, worst(loo, scattering(stats)), stats)
        last = (step_study(probe, points=n, oversampling=None), results)
        if refinement.steps[-1].criterion.max() <= refinement.target:
            refinement.met = True
            break
        order += 1
    if last is None:
        raise MethodError(f"collocation: max_runs {refinement.max_runs} cannot hold the first step (order "
                          f"{int(opts.get('order') or 1)}); raise max_runs", key="max_runs")
    return last


def _montecarlo(study: Study, refinement: Refinement, provide: Provide) -> tuple[Study, xr.Dataset]:
    from fmuq.methods import montecarlo
    block = int(method_options(study).get("runs", montecarlo.OPTIONS["runs"]))
    n = min(block, refinement.max_runs - 1)
    while True:
        at_step = step_study(study, runs=n, sampling=refinement.rule, samples=STEP_SAMPLES)
        plan = _plan(study, "montecarlo", refinement.rule, n, {"sampling": refinement.rule, "runs": n})
        results = provide(at_step, plan)
        stats = montecarlo.analyze(results, at_step)
        std = np.asarray(stats["std"].transpose("output", "time").values, float)
        half = 0.5 * np.asarray((stats["std_ci_high"] - stats["std_ci_low"]).transpose("output", "time").values)
        with np.errstate(divide="ignore", invalid="ignore"):
            relative = half / std
        record_step(refinement, plan, -1, worst(relative, scattering(stats)), stats)
        largest = float(refinement.steps[-1].criterion.max())
        if largest <= refinement.target:
            refinement.met = True
            break
        if n + 1 >= refinement.max_runs:
            break
        wanted = math.ceil(1.1 * n * (largest / refinement.target) ** 2) if math.isfinite(largest) else 4 * n
        n = min(max(wanted, n + block), 4 * n, refinement.max_runs - 1)
    return step_study(study, runs=n, sampling=refinement.rule), results


# ----------------------------------------------------------------------------------------- entry points

def run_adaptive(study: Study, fresh: bool = False, retry_failed: bool = False, **run_options: Any) -> xr.Dataset:
    """Run the refinement through the orchestrator (preflight once, stored runs reused); the final results.
    run_options go to fmuq.orchestrate.run_study (progress, workers, executor, runner_factory, preflight)."""
    import sys

    from fmuq.orchestrate import run_study
    first = [fresh]

    def provide(at_step: Study, plan: Plan) -> xr.Dataset:
        results = run_study(at_step, plan, fresh=first[0], retry_failed=retry_failed and first[0],
                            **run_options)   # fresh / retry_failed: the first step only
        first[0] = False
        return results

    def on_step(refinement: Refinement) -> None:
        step = refinement.steps[-1]
        order = f"order {step.order}, " if step.order >= 0 else ""
        goal = f" (target {refinement.target:g})" if math.isfinite(refinement.target) else ""
        print(f"refinement     step {len(refinement.steps)}: {order}{step.runs} runs, criterion "
              f"{step.criterion.max():.3g}{goal}", file=sys.stderr)

    return refine(study, provide, on_step if run_options.get("progress", True) else None)[2]


def replay(results: xr.Dataset, study: Study) -> tuple[Refinement, Study]:
    """The refinement decisions again on prefixes of the final results (nothing runs)."""

    def provide(at_step: Study, plan: Plan) -> xr.Dataset:
        if plan.runs > results.sizes["run"]:
            raise MethodError(f"{study.method.name}: the results hold {results.sizes['run']} runs, the "
                              f"refinement asks for {plan.runs}; run the study again to complete it")
        stored = np.column_stack([results[f"xi_{g}"].values for g in plan.germ_names]) \
            if plan.germ_names else np.zeros((results.sizes["run"], 0))
        if not np.array_equal(stored[: plan.runs], plan.germ):
            raise MethodError(f"{study.method.name}: these results are not the runs of this refinement")
        prefix = results.isel(run=slice(0, plan.runs))
        prefix.attrs.update(nominal_run=0)
        return prefix

    refinement, final_study, _ = refine(study, provide)
    return refinement, final_study


def analyze_adaptive(results: xr.Dataset, study: Study) -> xr.Dataset:
    """The final step's full statistics plus the history (dim refinement_step) and its findings."""
    from fmuq.methods import get_method
    refinement, final_study = replay(results, study)
    stats = get_method(study.method.name).analyze(results, final_study)
    return with_history(stats, refinement)


def with_history(stats: xr.Dataset, refinement: Refinement) -> xr.Dataset:
    """Add refinement_runs/order/criterion/mean/std and the budget finding to the statistics."""
    steps = refinement.steps
    dims = ("refinement_step",)
    stats = stats.assign(
        refinement_runs=(dims, np.array([s.runs for s in steps], np.int64)),
        refinement_order=(dims, np.array([s.order for s in steps], np.int64)),
        refinement_criterion=(dims + ("output",), np.stack([s.criterion for s in steps])),
        refinement_mean=(dims + ("output", "time"), np.stack([s.mean for s in steps])),
        refinement_std=(dims + ("output", "time"), np.stack([s.std for s in steps])),
    ).assign_coords(refinement_step=np.arange(len(steps)))
    what = "max LOO error" if refinement.method == "collocation" else "max relative 95 % half-width of the std"
    stats["refinement_criterion"].attrs["long_name"] = f"{what} over time, per output"
    stats.attrs.update(refinement_target=refinement.target, refinement_max_runs=refinement.max_runs,
                       refinement_met=int(refinement.met), refinement_rule=refinement.rule,
                       refinement_criterion=what)
    found = []
    if not refinement.met and math.isfinite(refinement.target):
        last = steps[-1]
        k = int(np.argmax(last.criterion))
        outputs = [str(o) for o in stats["output"].values]
        found.append(Finding("refinement", f"target {refinement.target:g} not met within max_runs "
                             f"{refinement.max_runs}: {what} {last.criterion[k]:.3g} after {last.runs} runs",
                             "raise [method] max_runs or relax target", output=outputs[k],
                             value=float(last.criterion[k]), limit=refinement.target))
    findings.store(stats.attrs, found, ["refinement"])
    return stats


def first_plan(study: Study) -> Plan:
    """The first step's plan (what `fmuq validate` shows); refuses bad adaptive settings like a run would."""
    captured: list[Plan] = []

    class _First(Exception):
        pass

    def provide(at_step: Study, plan: Plan) -> xr.Dataset:
        captured.append(plan)
        raise _First

    try:
        refine(study, provide)
    except _First:
        pass
    return captured[0]
