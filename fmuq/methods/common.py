"""What every UQ method shares besides the statistics layout: option handling and results-dataset accessors.

The statistics dataset itself (the contract with the report) is built in statistics_dataset.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import xarray as xr

QUANTILES = (0.025, 0.05, 0.25, 0.5, 0.75, 0.95, 0.975)

# options every method accepts (the analysis part); merged into METHOD_OPTIONS per method
ANALYSIS_OPTIONS: dict[str, object] = {
    "samples": 4000,          # samples per requested time for histograms/PDFs (the reference: 4000)
    "pdf_times": [],          # times [s] for histograms/PDFs; [] -> 5 evenly spaced output times
    "quantiles": list(QUANTILES),
    "grid_points": 100,       # value grid of the PDFs and bins of the temporal density (the reference: 100 bins)
}


class MethodError(ValueError):
    """A one-line problem with a method's options, its design or its results."""


@dataclass
class Options:
    """Method options merged over their defaults; unknown keys are refused with the valid ones listed."""
    values: dict

    @classmethod
    def merge(cls, method: str, defaults: dict, given: dict | None) -> "Options":
        given = dict(given or {})
        unknown = sorted(set(given) - set(defaults))
        if unknown:
            raise MethodError(f"method {method!r}: unknown option(s) {unknown}; valid: {sorted(defaults)}")
        merged = {k: (list(v) if isinstance(v, (list, tuple)) else v) for k, v in defaults.items()}
        merged.update(given)
        return cls(merged)

    def __getitem__(self, key: str):
        return self.values[key]


def method_options(study) -> dict:
    """The options dict of a study's method (tolerates a study whose method spec is a plain dict)."""
    method = getattr(study, "method", None)
    if method is None:
        return {}
    return dict(getattr(method, "options", None) or {})


def germ_array(results: xr.Dataset, germ_names: Sequence[str]) -> np.ndarray:
    """The germ values (run, d) stored as coordinates xi_<name>."""
    if not germ_names:
        return np.zeros((results.sizes["run"], 0))
    return np.column_stack([np.asarray(results[f"xi_{name}"].values, float) for name in germ_names])


def output_array(results: xr.Dataset, outputs: Sequence[str]) -> np.ndarray:
    """The outputs as one array (run, output, time)."""
    return np.stack([np.asarray(results[name].transpose("run", "time").values, float) for name in outputs], axis=1)


def outputs_of(results: xr.Dataset, study) -> list[str]:
    """Outputs named by the study, else every (run, time) variable of the results."""
    names = list(getattr(study, "outputs", None) or [])
    if names:
        return names
    return [k for k, v in results.data_vars.items() if v.dims == ("run", "time")]


def ok_mask(results: xr.Dataset, values: np.ndarray) -> np.ndarray:
    """Runs that finished with status ok and finite values everywhere."""
    if "status" in results:
        status = np.asarray(results["status"].values).astype(str)
        ok = status == "ok"
    else:
        ok = np.ones(values.shape[0], bool)
    return ok & np.isfinite(values).reshape(values.shape[0], -1).all(axis=1)


def plan_attr(results: xr.Dataset, key: str, default=None):
    """A plan attribute, whether the store kept its name or prefixed it with 'plan_'."""
    for name in (key, f"plan_{key}"):
        if name in results.attrs:
            return results.attrs[name]
    return default


def nominal_index(results: xr.Dataset) -> int | None:
    """Index (position along run) of the run at the germ mean that the plan added, if any."""
    value = plan_attr(results, "nominal_run", -1)
    try:
        index = int(value)
    except (TypeError, ValueError):
        return None
    if index < 0 or index >= results.sizes["run"]:
        return None
    return index


def statistic_runs(results: xr.Dataset) -> tuple[int | None, np.ndarray]:
    """(nominal run index or None, mask of the runs that enter the statistics: all but the nominal run)."""
    nominal_run = nominal_index(results)
    runs = np.ones(results.sizes["run"], bool)
    if nominal_run is not None:
        runs[nominal_run] = False
    return nominal_run, runs


def stratified_normal(n: int) -> np.ndarray:
    """n standard-normal points at the quantiles (i + 0.5)/n (as the reference's Appendix B draws its ensemble)."""
    from scipy.stats import norm
    return norm.ppf((np.arange(n) + 0.5) / n)


def variable_groups(study, germ_names: list[str]) -> tuple[list[str], list[list[int]]]:
    """Germ dimensions grouped by uncertain quantity (a KL input's modes '<name>_1'... form one group)."""
    uncertain = [getattr(u, "name", None) for u in (getattr(study, "uncertain", None) or [])]
    uncertain = [u for u in uncertain if u]
    groups: list[list[int]] = []
    names: list[str] = []
    taken: set[int] = set()
    own = {getattr(u, "name", None): list(getattr(u, "germ_names", []) or [])
           for u in (getattr(study, "uncertain", None) or [])}
    for name in uncertain:
        members = [k for k, g in enumerate(germ_names)
                   if g in own.get(name, []) or g == name
                   or (g.startswith(name + "_") and g[len(name) + 1:].isdigit())]
        members = [k for k in members if k not in taken]
        if members:
            names.append(name)
            groups.append(members)
            taken.update(members)
    for k, g in enumerate(germ_names):      # anything not claimed stands alone
        if k not in taken:
            names.append(g)
            groups.append([k])
    return names, groups
