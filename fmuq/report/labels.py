"""Names, units and descriptions of outputs and methods as the report prints them.

Units come from the statistics' output_units attr ("name=unit" lines, written by the analysis); the
modelDescription's descriptions from output_descriptions (same format), which the report adds from the
results' long_name attrs (annotate) when the analysis did not record them.
"""

from __future__ import annotations

import xarray as xr

METHOD_LABELS = {"collocation": "PCE collocation", "montecarlo": "Monte Carlo", "linear": "linear/quadratic"}


def _lookup(stats: xr.Dataset, attr: str, output: str) -> str:
    for line in str(stats.attrs.get(attr, "")).splitlines():
        name, _, value = line.partition("=")
        if name == output:
            return value
    return ""


def units(stats: xr.Dataset, output: str) -> str:
    """Units of an output as recorded by the analysis ('' when unknown)."""
    return _lookup(stats, "output_units", output)


def description(stats: xr.Dataset, output: str) -> str:
    """The modelDescription's description of an output ('' when unknown)."""
    return _lookup(stats, "output_descriptions", output)


def axis_label(stats: xr.Dataset, output: str) -> str:
    unit = units(stats, output)
    return f"{output} [{unit}]" if unit else output


def density_label(stats: xr.Dataset, output: str) -> str:
    """A PDF's axis: its unit is the inverse of the output's."""
    unit = units(stats, output)
    return f"PDF [1/{unit}]" if unit else "PDF"


def title_name(stats: xr.Dataset, output: str) -> str:
    """'Fr2y (B pin: force on the bucket, y)' when the FMU describes it, else 'Fr2y'."""
    text = description(stats, output)
    return f"{output} ({text})" if text else output


def method_label(stats: xr.Dataset) -> str:
    name = str(stats.attrs.get("method", ""))
    return METHOD_LABELS.get(name, name)


def annotate(stats: xr.Dataset, results: xr.Dataset | None) -> xr.Dataset:
    """stats with output_descriptions (and output_units if missing) from the results' variable attrs; a
    shallow copy, the caller's dataset is unchanged."""
    if results is None:
        return stats
    outputs = [str(o) for o in stats["output"].values]
    out = stats.copy(deep=False)
    out.attrs = dict(stats.attrs)
    for attr, key in (("output_descriptions", "long_name"), ("output_units", "units")):
        if str(out.attrs.get(attr, "")).strip():
            continue
        values = {o: " ".join(str(results[o].attrs.get(key, "")).split()) for o in outputs if o in results}
        if any(values.values()):
            out.attrs[attr] = "\n".join(f"{k}={v}" for k, v in values.items())
    return out
