"""What every UQ method shares besides the statistics layout: option handling and results-dataset accessors.

Every option has an OptionSpec (type and valid range), so a study is checked whole before its first run
(check_options); the statistics dataset itself (the contract with the report) is built in
statistics_dataset.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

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


# the analysis options: changing one re-analyses the stored runs (they are not part of the study digest)
ANALYSIS_KEYS = frozenset(ANALYSIS_OPTIONS)
MAX_RUNS = 10_000_000      # more runs than this is a typo, not a study
MAX_SAMPLES = 1_000_000    # surrogate samples per time; they are kept at every pdf time


def one_blas_thread():
    """A context in which BLAS/LAPACK run on one thread. The analysis' matrix products are small or thin
    (4000 samples x 5 terms, a 5 x 5 triangular solve); OpenBLAS's threads spin-wait for each of them, and
    on a machine whose cores are busy (the runs' workers, other processes) that cost 20x the product's own
    CPU time (the rack-stop study's surrogate samples: 3.8 s of CPU with 2 threads, 0.18 s with one)."""
    from threadpoolctl import threadpool_limits
    return threadpool_limits(limits=1, user_api="blas")


class MethodError(ValueError):
    """A one-line problem with a method's options, its design or its results; `key` names the option."""

    def __init__(self, message: str, key: str | None = None):
        super().__init__(f"{key}: {message}" if key else message)
        self.key, self.detail = key, message


@dataclass(frozen=True)
class OptionSpec:
    """What one option accepts: kind int | float | bool | choice | times | probabilities, and its range."""

    kind: str
    low: float | None = None
    high: float | None = None
    open_low: bool = False          # low itself excluded
    open_high: bool = False         # high itself excluded
    choices: tuple[str, ...] = field(default=())

    def describe(self) -> str:
        if self.kind == "bool":
            return "true or false"
        if self.kind == "choice":
            return "one of " + ", ".join(self.choices)
        if self.kind == "probabilities":
            return "a non-empty array of distinct numbers in [0, 1]"
        if self.kind == "times":
            return "an array of times [s] within the simulated interval"
        left, right = "(" if self.open_low else "[", ")" if self.open_high else "]"
        if self.kind == "int":
            return f"an integer in {left}{int(self.low)}, {int(self.high)}{right}"
        return f"a finite number in {left}{self.low:g}, {self.high:g}{right}"


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_value(key: str, value: Any, spec: OptionSpec, span: tuple[float, float] | None = None) -> None:
    """Refuse a value of the wrong type or outside its range (no coercion: 7.5 is not an integer, "no" is
    not false); MethodError names the key and what would be valid."""
    def bad(extra: str = "") -> MethodError:
        return MethodError(f"must be {spec.describe()}{extra}, got {value!r}", key=key)

    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise bad()
    elif spec.kind == "choice":
        if not isinstance(value, str) or value not in spec.choices:
            raise bad()
    elif spec.kind in ("int", "float"):
        if spec.kind == "int" and (not isinstance(value, int) or isinstance(value, bool)):
            raise bad()
        if not _is_number(value) or not math.isfinite(value):
            raise bad()
        too_low = value <= spec.low if spec.open_low else value < spec.low
        too_high = value >= spec.high if spec.open_high else value > spec.high
        if too_low or too_high:
            raise bad()
    elif spec.kind == "probabilities":
        if (not isinstance(value, list) or not value or len(value) > 1000
                or not all(_is_number(q) and 0.0 <= q <= 1.0 for q in value) or len(set(value)) != len(value)):
            raise bad()
    elif spec.kind == "times":
        if not isinstance(value, list) or len(value) > 1000 or not all(
                _is_number(t) and math.isfinite(t) for t in value):
            raise bad()
        if span is not None:
            lo, hi = span
            tol = 1e-9 * max(1.0, abs(lo), abs(hi))
            outside = [t for t in value if not lo - tol <= t <= hi + tol]
            if outside:
                raise MethodError(f"{outside[0]:g} s is outside the simulated interval [{lo:g}, {hi:g}] s; "
                                  f"valid: {spec.describe()}", key=key)
    else:  # pragma: no cover - a spec table typo
        raise ValueError(f"unknown option kind {spec.kind!r}")


ANALYSIS_SPECS: dict[str, OptionSpec] = {
    "samples": OptionSpec("int", 2, MAX_SAMPLES),
    "pdf_times": OptionSpec("times"),
    "quantiles": OptionSpec("probabilities"),
    "grid_points": OptionSpec("int", 2, 10_000),
}


def check_options(method: str, specs: dict[str, OptionSpec], options: dict,
                  span: tuple[float, float] | None = None) -> None:
    """Every given option known and valid (span: the simulated interval, for pdf_times)."""
    for key, value in options.items():
        if key not in specs:
            raise MethodError(f"unknown option for method {method!r}; valid: {', '.join(sorted(specs))}", key=key)
        check_value(key, value, specs[key], span)


def study_span(study) -> tuple[float, float] | None:
    """The simulated interval of a study (None for stand-ins without a model)."""
    model = getattr(study, "model", None)
    if model is None:
        return None
    return float(model.start), float(model.stop)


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
