"""The statistics dataset every method writes and the report reads (docs/ARCHITECTURE.md, "Statistics dataset").

Each method reduces its runs to a function ``draw(output_index, time_slice) -> (time, n)`` of samples (raw runs,
surrogate evaluations or the normal law of the linear method) plus its own mean/std; everything
distribution-shaped (quantiles, PDFs at chosen times, the temporal density heat map) is computed here from
those samples, so the three methods cannot drift apart in how they summarise.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import xarray as xr

from fmuq import findings
from fmuq.findings import Finding
from fmuq.methods.checks import quantile_interval_finding
from fmuq.methods.common import Options
from fmuq.methods.sample_summary import THREADS, Draw, summarise_samples

KDE_PARALLEL_FROM = 10**7  # kernel evaluations (PDFs x samples x grid points) from which the PDFs use THREADS threads


def pdf_time_indices(times: np.ndarray, requested: Sequence[float] | None,
                     scatters: np.ndarray | None = None) -> np.ndarray:
    """Indices of the output times nearest to the requested ones.

    Default: 5 evenly spaced among the times where the sample scatters (scatters (time,) bool; e.g. not
    t = 0 when every run starts from the same state), all times if nothing scatters.
    """
    if requested is None or len(requested) == 0:
        candidates = np.arange(len(times))
        if scatters is not None and np.any(scatters):
            candidates = np.flatnonzero(scatters)
        pick = np.linspace(0, len(candidates) - 1, min(5, len(candidates))).round().astype(int)
        return np.unique(candidates[pick])
    return np.unique([int(np.abs(times - t).argmin()) for t in requested])


def scattering_times(moments: "Moments") -> np.ndarray:
    """(output, time) True where the sample scatters (fmuq.chaos.statistics.scatters)."""
    from fmuq.chaos.statistics import scatters
    return scatters(moments.mean, moments.std)


@dataclass
class Moments:
    """Mean and std per (output, time), with optional 95 % confidence bounds."""
    mean: np.ndarray
    std: np.ndarray
    mean_ci: tuple[np.ndarray, np.ndarray] | None = None
    std_ci: tuple[np.ndarray, np.ndarray] | None = None


@dataclass
class Extras:
    """Method-specific variables of the layout (all optional)."""
    coefficients: np.ndarray | None = None     # (output, term, time)
    multi_index: np.ndarray | None = None      # (term, germ)
    sobol_first: np.ndarray | None = None      # (output, variable, time)
    sobol_total: np.ndarray | None = None
    loo_error: np.ndarray | None = None        # (output, time)
    sobol_first_ci: tuple[np.ndarray, np.ndarray] | None = None   # (low, high), each (output, variable, time)
    sobol_total_ci: tuple[np.ndarray, np.ndarray] | None = None
    attrs: dict = field(default_factory=dict)


def _kde(samples: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Kernel-density PDF of 1-D samples on grid (chaos.kde_pdf), NaN when the samples have no spread."""
    if samples.size < 2 or not np.ptp(samples) > 1e-12 * max(1.0, np.abs(samples).max()):
        return np.full(grid.shape, np.nan)
    from fmuq.chaos import kde_pdf
    return np.asarray(kde_pdf(samples, grid), float).reshape(grid.shape)


@dataclass
class SampleStatistics:
    """Everything distribution-shaped of the statistics dataset, from a method's samples (sample_statistics)."""
    pdf_idx: np.ndarray        # (pdf_time,) indices into the output times
    quantiles: np.ndarray      # (output, quantile, time)
    density: np.ndarray        # (output, time, value)
    density_grid: np.ndarray   # (output, value)
    samples: np.ndarray        # (output, pdf_time, sample)
    pdf: np.ndarray            # (output, pdf_time, value)
    pdf_grid: np.ndarray       # (output, pdf_time, value)
    quantiles_ci: tuple[np.ndarray, np.ndarray]   # (low, high), each (output, quantile, time): order statistics


def sample_statistics(draw: Draw, moments: Moments, times: np.ndarray, options: Options) -> SampleStatistics:
    """Quantiles, the temporal density, and the samples and KDE PDFs at the pdf times, from `draw`; only
    moments.mean and moments.std are read (where the samples scatter), so a method may compute its
    confidence intervals meanwhile on another thread (numpy releases the GIL in both)."""
    n_out, n_time = moments.mean.shape
    quantiles = np.asarray(options["quantiles"], float)
    n_grid = int(options["grid_points"])
    pdf_idx = pdf_time_indices(times, options["pdf_times"], scattering_times(moments).any(axis=0))
    summary = summarise_samples(draw, n_out, n_time, quantiles, n_grid, keep=pdf_idx)
    samples = summary.kept                                                     # (output, pdf_time, sample)
    pdf = np.empty((n_out, len(pdf_idx), n_grid))
    pdf_grid = np.empty_like(pdf)

    def one(kj: tuple[int, int]) -> None:
        k, j = kj
        s = samples[k, j]
        a, b = s.min(), s.max()
        pad = 0.1 * (b - a) if b > a else max(abs(a), 1.0) * 1e-6
        pdf_grid[k, j] = np.linspace(a - pad, b + pad, n_grid)
        pdf[k, j] = _kde(s, pdf_grid[k, j])

    cells = [(k, j) for k in range(n_out) for j in range(len(pdf_idx))]
    if len(cells) * samples.shape[-1] * n_grid >= KDE_PARALLEL_FROM:   # each PDF is its own numpy work
        with ThreadPoolExecutor(THREADS) as pool:
            list(pool.map(one, cells))
    else:
        for kj in cells:
            one(kj)
    return SampleStatistics(pdf_idx, summary.quantiles, summary.density, summary.grid, samples, pdf, pdf_grid,
                            (summary.quantiles_low, summary.quantiles_high))


def build_statistics(
    method: str,
    results: xr.Dataset,
    outputs: list[str],
    germ_names: list[str],
    variables: list[str],
    moments: Moments,
    draw: Draw,
    nominal: np.ndarray,
    options: Options,
    n_ok: int,
    warnings: Sequence[Finding | str],
    extras: Extras | None = None,
    study_digest: str = "",
    checks: Sequence[str] = (),
    sampled: SampleStatistics | None = None,
) -> xr.Dataset:
    """Assemble the statistics dataset of ARCHITECTURE.md from a method's moments and sample generator.

    warnings: the method's findings (plain strings become Finding("method", text)); checks: the names of
    the checks the method ran (fmuq.findings). Findings already in the results' attrs are carried over.
    sampled: sample_statistics(draw, moments, ...) when the method computed it already (draw is then unused).
    """
    extras = extras or Extras()
    times = np.asarray(results["time"].values, float)
    n_out, n_time = len(outputs), len(times)
    quantiles = np.asarray(options["quantiles"], float)
    sampled = sampled or sample_statistics(draw, moments, times, options)
    pdf_idx, qs, density, density_grid = sampled.pdf_idx, sampled.quantiles, sampled.density, sampled.density_grid
    samples, pdf, pdf_grid = sampled.samples, sampled.pdf, sampled.pdf_grid

    nan = np.full((n_out, n_time), np.nan)
    mean_lo, mean_hi = moments.mean_ci if moments.mean_ci is not None else (nan, nan)
    std_lo, std_hi = moments.std_ci if moments.std_ci is not None else (nan, nan)
    data = {
        "mean": (("output", "time"), moments.mean),
        "std": (("output", "time"), moments.std),
        "quantiles": (("output", "quantile", "time"), qs),
        "quantiles_ci_low": (("output", "quantile", "time"), sampled.quantiles_ci[0]),
        "quantiles_ci_high": (("output", "quantile", "time"), sampled.quantiles_ci[1]),
        "mean_ci_low": (("output", "time"), mean_lo),
        "mean_ci_high": (("output", "time"), mean_hi),
        "std_ci_low": (("output", "time"), std_lo),
        "std_ci_high": (("output", "time"), std_hi),
        "samples": (("output", "pdf_time", "sample"), samples),
        "pdf": (("output", "pdf_time", "value"), pdf),
        "pdf_grid": (("output", "pdf_time", "value"), pdf_grid),
        "density": (("output", "time", "value"), density),
        "density_grid": (("output", "value"), density_grid),
        "nominal": (("output", "time"), nominal),
    }
    n_var = len(variables)
    first = extras.sobol_first if extras.sobol_first is not None else np.full((n_out, n_var, n_time), np.nan)
    total = extras.sobol_total if extras.sobol_total is not None else np.full((n_out, n_var, n_time), np.nan)
    data["sobol_first"] = (("output", "variable", "time"), first)
    data["sobol_total"] = (("output", "variable", "time"), total)
    data["loo_error"] = (("output", "time"), extras.loo_error if extras.loo_error is not None else nan)
    for name, ci in (("sobol_first", extras.sobol_first_ci), ("sobol_total", extras.sobol_total_ci)):
        low, high = ci if ci is not None else (np.full((n_out, n_var, n_time), np.nan),) * 2
        data[f"{name}_ci_low"] = (("output", "variable", "time"), low)
        data[f"{name}_ci_high"] = (("output", "variable", "time"), high)
    coords = {
        "output": outputs,
        "time": times,
        "quantile": quantiles,
        "pdf_time": times[pdf_idx],
        "variable": variables,
        "germ": list(germ_names),
    }
    if extras.coefficients is not None:
        data["coefficients"] = (("output", "term", "time"), extras.coefficients)
        data["multi_index"] = (("term", "germ"), np.asarray(extras.multi_index, np.int32))
        coords["term"] = np.arange(extras.coefficients.shape[1])
    stats = xr.Dataset(data, coords=coords)
    stats["time"].attrs.update(units="s", long_name="time")
    stats["pdf_time"].attrs.update(units="s", long_name="time of the histogram/PDF")
    units = {name: results[name].attrs.get("units", "") for name in outputs}
    stats.attrs.update(
        method=method,
        n_runs=int(results.sizes["run"]),
        n_ok=int(n_ok),
        study_digest=str(study_digest or results.attrs.get("study_digest", "")),
        output_units="\n".join(f"{k}={v}" for k, v in units.items()),
        **{k: v for k, v in extras.attrs.items() if isinstance(v, (str, int, float))},
    )
    found = [w if isinstance(w, Finding) else Finding("method", str(w)) for w in warnings]
    unbounded = quantile_interval_finding(quantiles, samples.shape[-1], method)
    findings.store(stats.attrs, found + ([unbounded] if unbounded else []), [*checks, "quantile_interval"])
    findings.collect(stats.attrs, results.attrs)
    return stats
