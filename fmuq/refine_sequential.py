"""The sequential sparse design (`[method] sequential = true` with a sparse solver), as a refinement loop.

Step 0 runs `initial_points` nodes of the rule (default 60 % of `points`); every later step fits the sparse
chaos to the runs so far, and adds `batch_points` runs from a fixed seeded pool, placed A-optimally for the
support found and its admissible neighbours (fmuq.chaos.sequential), until `points` runs. Like fmuq.refine's
loops, each step's plan begins with the previous one (row 0 the nominal run), so the store keeps every run,
and the analysis replays the same deterministic choices on prefixes of the final results.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from fmuq.methods.common import MethodError, method_options
from fmuq.plan import Plan

if TYPE_CHECKING:  # pragma: no cover
    import xarray as xr

    from fmuq.refine import Provide, Refinement
    from fmuq.study import Study


FIXED = {"sequential": None, "initial_points": None, "batch_points": None}
"""A step is analysed as the fixed sparse design of the runs it has (None: the option left out)."""


def is_sequential(study: Study) -> bool:
    return study.method.name == "collocation" and bool(method_options(study).get("sequential", False))


def settings(study: Study) -> tuple[int, int, int, str]:
    """(points, initial points, batch, first rule) of a sequential sparse study."""
    from fmuq.chaos.sequential import initial_points
    from fmuq.methods import collocation, sparse_collocation
    opts = collocation._options(study)           # refuses bad combinations like a fixed design would
    if sparse_collocation.solver_of(opts) == "ols":
        raise MethodError("collocation: sequential = true needs a sparse solver (sparse = true or solver = "
                          "\"lars\" | \"omp\" | \"admissible\" | \"auto\")", key="sequential")
    points = int(opts["points"])
    first = int(opts["initial_points"]) if opts["initial_points"] is not None else initial_points(points)
    rule = method_options(study).get("rule", sparse_collocation.DEFAULT_RULE)
    return points, first, int(opts["batch_points"]), rule


def sequential(study: Study, refinement: Refinement, provide: Provide) -> tuple[Study, xr.Dataset]:
    """The steps (module docstring); returns (the final step's study, its results)."""
    from fmuq.chaos.sequential import candidate_pool, next_points
    from fmuq.methods import collocation, sparse_collocation
    from fmuq.refine import STEP_SAMPLES, record_step, scattering, step_nodes, step_study, worst
    points, first, batch, rule = refinement.max_runs, *settings(study)[1:]
    opts = collocation._options(study)
    kind, q, order = sparse_collocation._settings(study, opts)
    seed = int(opts["seed"])
    families = [g.polynomials() for g in study.germs]
    centre = np.array([[g.mean for g in study.germs]], float)
    xi = step_nodes(rule, first, study, seed)
    pool, taken = candidate_pool(study.germs, seed), []
    info = {"rule": rule, "basis": kind, "order": int(order), "seed": seed, "solver": sparse_collocation.solver_of(opts),
            "sequential": 1, "initial_points": first, "batch_points": batch, "nominal_run": 0, "adaptive": 1}
    while True:
        plan = Plan(method="collocation", germ=np.vstack([centre, xi]), germ_names=list(study.germ_names),
                    info={**info, "points": len(xi)})
        at_step = step_study(study, points=len(xi), samples=STEP_SAMPLES, **FIXED)
        results = provide(at_step, plan)
        stats = collocation.analyze(results, at_step)
        loo = np.asarray(stats["loo_error"].transpose("output", "time").values, float)
        record_step(refinement, plan, -1, worst(loo, scattering(stats)), stats)
        if len(xi) >= points:
            break
        support = sparse_collocation.placement_support(stats)
        new = next_points(families, xi, support, pool, taken, min(batch, points - len(xi)), order, q)
        if not new:
            raise MethodError(f"collocation: the sequential design's pool of {len(pool)} points is used up",
                              key="points")
        taken += new
        xi = np.vstack([xi, pool[new]])
    refinement.met = True
    return step_study(study, points=points, **FIXED), results


def steps_of(points: int, first: int, batch: int) -> int:
    """How many steps a sequential design of these sizes makes (for messages and tests)."""
    return 1 + math.ceil((points - first) / batch)
