"""UQ methods: one module per method, each with design(study) -> Plan and analyze(results, study) -> stats.

Adding a method = adding one module (design, analyze, OPTIONS, DESIGN_OPTIONS, check_options(options, span,
dims)) and one line in _MODULES. All methods write the same statistics layout
(docs/ARCHITECTURE.md, "Statistics dataset"), so one report compares them side by side.
"""

from __future__ import annotations

from types import ModuleType

import xarray as xr

from fmuq.methods.common import ANALYSIS_OPTIONS, MethodError
from fmuq.methods import collocation, linear, montecarlo, morris

_MODULES: dict[str, ModuleType] = {
    "collocation": collocation,
    "montecarlo": montecarlo,
    "linear": linear,
    "morris": morris,
}

# option -> default, per method (None: no default, derived from other options); used by the study validator
METHOD_OPTIONS: dict[str, dict[str, object]] = {name: dict(mod.OPTIONS) for name, mod in _MODULES.items()}
# option names that decide which runs are made, per method (the study digest covers only these)
DESIGN_OPTIONS: dict[str, frozenset[str]] = {name: mod.DESIGN_OPTIONS for name, mod in _MODULES.items()}


def get_method(name: str) -> ModuleType:
    """The method module (design, analyze, OPTIONS) for a name; MethodError listing the valid names."""
    try:
        return _MODULES[name]
    except KeyError:
        raise MethodError(f"unknown method {name!r}; valid: {', '.join(sorted(_MODULES))}") from None


def analyze_results(results: xr.Dataset, study, pdf_times: list[float] | None = None) -> xr.Dataset:
    """Statistics of a results dataset with the study's method (pdf_times overrides the study's option),
    with the preflight's numerical error and findings when the study's results folder holds one."""
    from fmuq.methods.common import one_blas_thread
    from fmuq.preflight import assess
    if pdf_times:
        study = _with_pdf_times(study, pdf_times)
    from fmuq.refine import analyze_adaptive, is_adaptive
    with one_blas_thread():
        if is_adaptive(study):      # the final step of the refinement, with its history
            return assess(analyze_adaptive(results, study), study)
        return assess(get_method(study.method.name).analyze(results, study), study)  # + the numerical error


def _with_pdf_times(study, pdf_times: list[float]):
    """A shallow copy of the study whose method options request histograms at pdf_times."""
    import copy
    new = copy.copy(study)
    method = copy.copy(study.method)
    method.options = {**dict(study.method.options or {}), "pdf_times": [float(t) for t in pdf_times]}
    new.method = method
    return new


__all__ = ["ANALYSIS_OPTIONS", "DESIGN_OPTIONS", "METHOD_OPTIONS", "MethodError", "analyze_results", "get_method"]
