"""Figures an engineer puts in a report, drawn from the statistics dataset alone.

Object-oriented matplotlib (Figure + its Agg canvas, no pyplot): no global state, no GUI backend, nothing
kept alive after saving. Every function returns the Figure so that tests can inspect the axes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

METHOD_LABELS = {"collocation": "PCE collocation", "montecarlo": "Monte Carlo", "linear": "linear/quadratic"}


def _figure(width: float = 7.0, height: float = 4.5, ncols: int = 1) -> tuple[Figure, list]:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, ncols, k + 1) for k in range(ncols)]
    return fig, axes


def units(stats: xr.Dataset, output: str) -> str:
    """Units of an output as recorded by the analysis ('' when unknown)."""
    for line in str(stats.attrs.get("output_units", "")).splitlines():
        name, _, unit = line.partition("=")
        if name == output:
            return unit
    return ""


def _label(stats: xr.Dataset, output: str) -> str:
    unit = units(stats, output)
    return f"{output} [{unit}]" if unit else output


def _method(stats: xr.Dataset) -> str:
    name = str(stats.attrs.get("method", ""))
    return METHOD_LABELS.get(name, name)


def nearest_pdf_time(stats: xr.Dataset, time: float) -> int:
    """Index along pdf_time of the stored histogram time nearest to `time`."""
    return int(np.abs(stats["pdf_time"].values - time).argmin())


def histogram_bins(samples: np.ndarray, bins: int) -> np.ndarray | int:
    """`bins` equal bins over the samples, or one narrow bin when they are (numerically) constant: an
    output that does not scatter at that time (a quiet moment, a pose held fixed) must still plot,
    where numpy cannot split a range of a few ulps into 100 bins."""
    if samples.size == 0:
        return bins
    lo, hi = float(samples.min()), float(samples.max())
    scale = max(abs(lo), abs(hi))
    if hi - lo <= 1e-9 * scale:
        half = max(1e-6 * scale, 1e-9)  # never so narrow that the density overflows (all-zero samples)
        return np.array([lo - half, hi + half])
    return bins


def histogram_pdf(stats: xr.Dataset, output: str, time: float, bins: int = 100) -> Figure:
    """Histogram (occurrences) and PDF of an output at one stored time, side by side (Figs. 4-10, 5-3..5-14)."""
    j = nearest_pdf_time(stats, time)
    t = float(stats["pdf_time"].values[j])
    s = stats["samples"].sel(output=output).values[j]
    s = s[np.isfinite(s)]
    fig, (left, right) = _figure(10.0, 4.0, ncols=2)
    bins = histogram_bins(s, bins)
    left.hist(s, bins=bins, color="tab:blue", edgecolor="none")
    left.set_xlabel(_label(stats, output))
    left.set_ylabel("occurrences")
    left.set_title(f"Histogram of {output} at t = {t:g} s ({len(s)} samples)")
    right.hist(s, bins=bins, density=True, color="0.85", edgecolor="none", label="histogram (normalised)")
    pdf = stats["pdf"].sel(output=output).values[j]
    grid = stats["pdf_grid"].sel(output=output).values[j]
    if np.isfinite(pdf).any():
        right.plot(grid, pdf, color="tab:red", lw=2, label="kernel density")
    right.set_xlabel(_label(stats, output))
    right.set_ylabel("PDF")
    right.set_title(f"PDF of {output} at t = {t:g} s ({_method(stats)})")
    right.legend(loc="best", fontsize="small")
    return fig


def temporal_distribution(stats: xr.Dataset, output: str) -> Figure:
    """PDF over time as a heat map (time x value, colour = density), the nominal run as a line (Figs. 4-17..4-28)."""
    times = stats["time"].values
    grid = stats["density_grid"].sel(output=output).values
    dens = stats["density"].sel(output=output).values          # (time, value)
    positive = dens[dens > 0]
    # a time where every run gives the same value puts all its mass in one bin: clip so it does not
    # wash out the colour scale of the others
    vmax = float(np.quantile(positive, 0.995)) if positive.size else 1.0
    fig, (ax,) = _figure(8.0, 4.5)
    mesh = ax.pcolormesh(times, grid, dens.T, shading="nearest", cmap="turbo", vmin=0.0, vmax=vmax)
    fig.colorbar(mesh, ax=ax, label="probability density")
    nominal = stats["nominal"].sel(output=output).values
    if np.isfinite(nominal).any():
        ax.plot(times, nominal, color="magenta", lw=1.5, label="nominal run (germ at its mean)")
        ax.legend(loc="upper right", fontsize="small")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(_label(stats, output))
    ax.set_title(f"Temporal distribution of {output} ({_method(stats)})")
    return fig


def evolution(stats: xr.Dataset, output: str, times: list[float] | None = None) -> Figure:
    """Mean with +-1 and +-2 std bands over time, error bars (+-1 std) at chosen times (Figs. 4-6, 5-19)."""
    t = stats["time"].values
    m = stats["mean"].sel(output=output).values
    s = stats["std"].sel(output=output).values
    fig, (ax,) = _figure()
    ax.fill_between(t, m - 2 * s, m + 2 * s, color="tab:blue", alpha=0.15, lw=0, label="mean +- 2 std")
    ax.fill_between(t, m - s, m + s, color="tab:blue", alpha=0.35, lw=0, label="mean +- 1 std")
    ax.plot(t, m, color="tab:blue", lw=2, label="mean")
    nominal = stats["nominal"].sel(output=output).values
    if np.isfinite(nominal).any():
        ax.plot(t, nominal, color="magenta", lw=1, ls="--", label="nominal run")
    if times:
        idx = np.unique([int(np.abs(t - x).argmin()) for x in times])
        ax.errorbar(t[idx], m[idx], yerr=s[idx], fmt="o", color="k", capsize=4, label="+-1 std at chosen times")
        for i in idx:
            ax.axvline(t[i], color="tab:red", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(_label(stats, output))
    ax.set_title(f"Evolution of {output} ({_method(stats)})")
    ax.legend(loc="best", fontsize="small")
    return fig


def sobol(stats: xr.Dataset, output: str) -> Figure | None:
    """First-order (solid) and total (dashed) Sobol indices over time; None with fewer than 2 quantities."""
    if stats.sizes.get("variable", 0) < 2:
        return None
    first = stats["sobol_first"].sel(output=output)
    total = stats["sobol_total"].sel(output=output)
    if not np.isfinite(first.values).any():
        return None
    t = stats["time"].values
    fig, (ax,) = _figure()
    for k, name in enumerate(stats["variable"].values):
        line, = ax.plot(t, first.values[k], lw=2, label=f"S1 {name}")
        ax.plot(t, total.values[k], lw=1.2, ls="--", color=line.get_color(), label=f"ST {name}")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("Sobol index")
    ax.set_title(f"Sobol indices of {output} ({_method(stats)})")
    ax.legend(loc="best", fontsize="small", ncol=2)
    return fig


def loo_error(stats: xr.Dataset) -> Figure | None:
    """Relative leave-one-out error of the PCE fit over time, every output; None when not defined."""
    loo = stats["loo_error"]
    if not np.isfinite(loo.values).any():
        return None
    t = stats["time"].values
    fig, (ax,) = _figure()
    for name in stats["output"].values:
        v = loo.sel(output=name).values
        ax.semilogy(t, np.where(v > 0, v, np.nan), lw=1.5, label=str(name))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("relative LOO error")
    ax.set_title(f"Leave-one-out error of the fit ({_method(stats)})")
    ax.legend(loc="best", fontsize="small")
    return fig


def save(fig: Figure, path: Path, dpi: int = 110) -> Path:
    """Write a figure as PNG and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
