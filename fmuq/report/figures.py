"""Figures an engineer puts in a report, drawn from the statistics dataset alone.

Object-oriented matplotlib (Figure + its Agg canvas, no pyplot): no global state, no GUI backend, nothing
kept alive after saving. Every function returns the Figure so that tests can inspect the axes. Histograms
are drawn as one step patch (ax.stairs), not one rectangle per bin: the same picture, a fraction of the
drawing time. Titles are placed at y = 1 (set_title(y=1.0)): matplotlib's automatic placement measures
every tick label of the axes to dodge top ticks these axes do not have (a fifth of a panel's drawing).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from typing import TYPE_CHECKING

import numpy as np
import xarray as xr

from fmuq.report.labels import METHOD_LABELS, axis_label, density_label, method_label, title_name, units

if TYPE_CHECKING:  # pragma: no cover - matplotlib is imported where a figure is made (new_figure)
    from matplotlib.figure import Figure

__all__ = ["METHOD_LABELS", "distributions", "evolution", "histogram_pdf", "loo_error", "save", "scatters", "sobol",
           "temporal", "temporal_distribution", "units"]


def new_figure(width: float = 7.0, height: float = 4.5, nrows: int = 1, ncols: int = 1, sharex: bool = False,
            suptitle: int = 0, right: float = 0.3):
    """A Figure with a grid of axes and fixed margins (in inches): constrained layout would cost as much
    as drawing the figure, for the same picture. matplotlib is imported here, not with this module: a
    process that only plans the figures (fmuq run's parent: its figure workers come from a fork server that
    has matplotlib preloaded, fmuq.execution.prestart) never imports it."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    top = 0.45 + 0.25 * suptitle
    fig.subplots_adjust(left=0.95 / width, right=1 - right / width, bottom=0.6 / height, top=1 - top / height,
                        wspace=0.75 * ncols / max(width - 1.3, 1.0), hspace=0.6 * nrows / max(height - 1.4, 1.0))
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False).ravel().tolist()
    return fig, axes


def legend(ax, **kwargs) -> None:
    """A legend at the best place, unless the axes hold long series: matplotlib's 'best' scans every data
    point (a third of the drawing time of a 5001-time figure); then the upper right corner."""
    points = sum(len(line.get_xdata()) for line in ax.get_lines())
    ax.legend(loc="best" if points < 3000 else "upper right", framealpha=0.85, **kwargs)


def nearest_pdf_time(stats: xr.Dataset, time: float) -> int:
    """Index along pdf_time of the stored histogram time nearest to `time`."""
    return int(np.abs(stats["pdf_time"].values - time).argmin())


def scatters(samples: np.ndarray) -> bool:
    """Whether samples spread beyond rounding (relative 1e-9): a histogram of a constant is one bar."""
    s = np.asarray(samples, float)
    s = s[np.isfinite(s)]
    if s.size < 2:
        return False
    lo, hi = float(s.min()), float(s.max())
    return hi - lo > 1e-9 * max(abs(lo), abs(hi))


SAME_PDF = 0.01
"""Consecutive histogram times whose sorted samples differ nowhere by more than this share of their std
share one PDF panel (a sixth of a bin of the 100-bin histogram over +-3 std: the panels would be the same
picture; e.g. both edges of the rack-stop study's impacts' flat tops, 0.02 s apart, agree within 0.2 %)."""


def pdf_panels(stats: xr.Dataset, output: str, idx: Sequence[int]) -> list[list[int]]:
    """The stored time indices `idx` (in order) grouped into PDF panels: a time joins the panel of the
    previous one when its samples agree with the panel's first time's within SAME_PDF of the std."""
    panels: list[list[int]] = []
    first = np.empty(0)
    for j in idx:
        s = np.sort(_samples(stats, output, j))
        if panels and s.size == first.size and s.size > 1:
            std = max(float(first.std()), float(s.std()))
            if np.max(np.abs(s - first)) <= SAME_PDF * std:
                panels[-1].append(j)
                continue
        panels.append([j])
        first = s
    return panels


def panel_times(stats: xr.Dataset, panel: Sequence[int]) -> str:
    return ", ".join(f"{float(stats['pdf_time'].values[j]):g}" for j in panel)


def histogram_bins(samples: np.ndarray, bins: int) -> np.ndarray:
    """Edges of `bins` equal bins over the samples, or of one narrow bin when they are (numerically)
    constant: an output that does not scatter at that time must still plot, where numpy cannot split a
    range of a few ulps into 100 bins."""
    if samples.size == 0:
        return np.linspace(0.0, 1.0, bins + 1)
    lo, hi = float(samples.min()), float(samples.max())
    if not scatters(samples):
        half = max(1e-6 * max(abs(lo), abs(hi)), 1e-9)  # never so narrow that the density overflows
        return np.array([lo - half, hi + half])
    return np.linspace(lo, hi, bins + 1)


def _samples(stats: xr.Dataset, output: str, j: int) -> np.ndarray:
    s = stats["samples"].sel(output=output).values[j]
    return s[np.isfinite(s)]


def _draw_pdf(ax, stats: xr.Dataset, output: str, j: int, bins: int = 100) -> None:
    s = _samples(stats, output, j)
    edges = histogram_bins(s, bins)
    counts, _ = np.histogram(s, edges)
    density = counts / max(1, s.size) / np.diff(edges)
    ax.stairs(density, edges, fill=True, color="0.82", label="histogram (normalised)")
    from matplotlib.ticker import MaxNLocator
    ax.xaxis.set_major_locator(MaxNLocator(4))     # six-digit forces: more labels would run into each other
    pdf = stats["pdf"].sel(output=output).values[j]
    grid = stats["pdf_grid"].sel(output=output).values[j]
    if np.isfinite(pdf).any():
        ax.plot(grid, pdf, color="tab:red", lw=1.8, label="kernel density")
    ax.set_xlabel(axis_label(stats, output))


def histogram_pdf(stats: xr.Dataset, output: str, time: float, bins: int = 100) -> Figure:
    """Histogram (occurrences) and PDF of an output at one stored time, side by side (Figs. 4-10, 5-3..5-14)."""
    j = nearest_pdf_time(stats, time)
    t = float(stats["pdf_time"].values[j])
    s = _samples(stats, output, j)
    fig, (left, right) = new_figure(10.0, 4.3, ncols=2, suptitle=1)
    edges = histogram_bins(s, bins)
    counts, _ = np.histogram(s, edges)
    left.stairs(counts, edges, fill=True, color="tab:blue")
    left.set_xlabel(axis_label(stats, output))
    left.set_ylabel("occurrences")
    left.set_title(f"Histogram at t = {t:g} s ({len(s)} samples)", y=1.0)
    _draw_pdf(right, stats, output, j, bins)
    right.set_ylabel(density_label(stats, output))
    right.set_title(f"PDF at t = {t:g} s ({method_label(stats)})", y=1.0)
    right.legend(loc="best", fontsize="small")
    fig.suptitle(title_name(stats, output))
    return fig


def distributions(stats: xr.Dataset, output: str, times: Sequence[float] | None = None,
                  bins: int = 100) -> Figure | None:
    """One figure per output: the PDF (normalised histogram + kernel density) at each stored time nearest
    to `times` where the output scatters, one panel for consecutive times whose samples agree (pdf_panels;
    its title names them all); None when it scatters at none of them."""
    times = list(stats["pdf_time"].values) if times is None or len(times) == 0 else list(times)
    idx = sorted({nearest_pdf_time(stats, t) for t in times})
    idx = [j for j in idx if scatters(_samples(stats, output, j))]
    if not idx:
        return None
    panels = pdf_panels(stats, output, idx)
    ncols = min(4, len(panels))
    nrows = -(-len(panels) // ncols)
    fig, axes = new_figure(max(7.0, 3.4 * ncols + 0.8), 2.9 * nrows + 0.8, nrows=nrows, ncols=ncols, suptitle=2)
    for k, ax in enumerate(axes):
        if k >= len(panels):
            ax.set_visible(False)
            continue
        _draw_pdf(ax, stats, output, panels[k][0], bins)
        ax.set_title(f"t = {panel_times(stats, panels[k])} s", fontsize="medium", y=1.0)
        if k % ncols == 0:
            ax.set_ylabel(density_label(stats, output))
        if k == 0:
            ax.legend(loc="best", fontsize="x-small")
    n = int(stats.sizes.get("sample", 0))
    fig.suptitle(f"PDFs of {title_name(stats, output)}\n{method_label(stats)}, {n} samples per time",
                 fontsize="medium")
    return fig


def _draw_evolution(ax, stats: xr.Dataset, output: str, times: Sequence[float] | None) -> None:
    t = stats["time"].values
    m = stats["mean"].sel(output=output).values
    s = stats["std"].sel(output=output).values
    ax.fill_between(t, m - 2 * s, m + 2 * s, color="tab:blue", alpha=0.15, lw=0, label="mean +- 2 std")
    ax.fill_between(t, m - s, m + s, color="tab:blue", alpha=0.35, lw=0, label="mean +- 1 std")
    ax.plot(t, m, color="tab:blue", lw=2, label="mean")
    nominal = stats["nominal"].sel(output=output).values
    if np.isfinite(nominal).any():
        ax.plot(t, nominal, color="magenta", lw=1, ls="--", label="nominal run")
    if times:
        idx = np.unique([int(np.abs(t - x).argmin()) for x in times])
        ax.errorbar(t[idx], m[idx], yerr=s[idx], fmt="o", color="k", capsize=4, label="+-1 std at chosen times")
        for k, i in enumerate(idx):
            ax.axvline(t[i], color="tab:red", lw=0.8, label="histogram/PDF times" if k == 0 else None)
    ax.set_ylabel(axis_label(stats, output))
    legend(ax, fontsize="small")


def _draw_heat(fig: Figure, ax, stats: xr.Dataset, output: str, share: list | None = None) -> None:
    times = stats["time"].values
    grid = stats["density_grid"].sel(output=output).values
    dens = stats["density"].sel(output=output).values          # (time, value)
    positive = dens[dens > 0]
    # a time where every run gives the same value puts all its mass in one bin: clip so it does not
    # wash out the colour scale of the others
    vmax = float(np.quantile(positive, 0.995)) if positive.size else 1.0
    step, dv = np.diff(times), np.diff(grid)
    if len(times) > 1 and len(grid) > 1 and np.allclose(step, step[0]) and np.allclose(dv, dv[0]):
        # an image: the same cells as pcolormesh, but drawn at once (5001 times x 100 bins in milliseconds)
        extent = (times[0] - step[0] / 2, times[-1] + step[0] / 2, grid[0] - dv[0] / 2, grid[-1] + dv[0] / 2)
        mesh = ax.imshow(dens.T, origin="lower", aspect="auto", extent=extent, interpolation="antialiased",
                         cmap="turbo", vmin=0.0, vmax=vmax)
    else:
        mesh = ax.pcolormesh(times, grid, dens.T, shading="nearest", cmap="turbo", vmin=0.0, vmax=vmax,
                             rasterized=True)
    unit = units(stats, output)
    fig.colorbar(mesh, ax=share or ax, fraction=0.04, pad=0.015,
                 label=f"probability density [1/{unit}]" if unit else "probability density")
    nominal = stats["nominal"].sel(output=output).values
    if np.isfinite(nominal).any():
        ax.plot(times, nominal, color="magenta", lw=1.5, label="nominal run (germ at its mean)")
        ax.legend(loc="upper right", fontsize="small")
    ax.set_ylabel(axis_label(stats, output))


def temporal_distribution(stats: xr.Dataset, output: str) -> Figure:
    """PDF over time as a heat map (time x value, colour = density), the nominal run as a line (Figs. 4-17..4-28)."""
    fig, (ax,) = new_figure(8.0, 4.5, right=0.95)
    _draw_heat(fig, ax, stats, output)
    ax.set_xlabel("time [s]")
    ax.set_title(f"Temporal distribution of {title_name(stats, output)} ({method_label(stats)})", y=1.0)
    return fig


def evolution(stats: xr.Dataset, output: str, times: list[float] | None = None) -> Figure:
    """Mean with +-1 and +-2 std bands over time, error bars (+-1 std) at chosen times (Figs. 4-6, 5-19)."""
    fig, (ax,) = new_figure()
    _draw_evolution(ax, stats, output, times)
    ax.set_xlabel("time [s]")
    ax.set_title(f"Evolution of {title_name(stats, output)} ({method_label(stats)})", y=1.0)
    return fig


def temporal(stats: xr.Dataset, output: str, times: Sequence[float] | None = None,
             heat: bool | None = None) -> Figure:
    """The report's one temporal figure per output: the evolution (mean, std bands, the histogram times)
    above the temporal distribution heat map; the heat map is left out where the output never scatters, or
    where `heat` is False (the report's plan: fmuq.report.drawing.HEAT_MAP_SHARE)."""
    spread = bool(np.nanmax(stats["std"].sel(output=output).values, initial=0.0) > 0) if heat is None else heat
    fig, axes = new_figure(8.0, 7.0 if spread else 4.0, nrows=2 if spread else 1, sharex=True,
                          right=0.95 if spread else 0.3)
    _draw_evolution(axes[0], stats, output, list(times or []))
    axes[0].set_title(f"{title_name(stats, output)} ({method_label(stats)})", y=1.0)
    if spread:
        _draw_heat(fig, axes[1], stats, output, share=axes)
    axes[-1].set_xlabel("time [s]")
    return fig


def has_sobol(stats: xr.Dataset, output: str) -> bool:
    """Sobol indices worth a figure: >= 2 uncertain quantities and finite indices somewhere."""
    return stats.sizes.get("variable", 0) >= 2 and bool(np.isfinite(stats["sobol_first"].sel(output=output).values).any())


def sobol(stats: xr.Dataset, output: str) -> Figure | None:
    """First-order (solid) and total (dashed) Sobol indices over time; None with fewer than 2 quantities."""
    if not has_sobol(stats, output):
        return None
    first = stats["sobol_first"].sel(output=output)
    total = stats["sobol_total"].sel(output=output)
    t = stats["time"].values
    fig, (ax,) = new_figure()
    for k, name in enumerate(stats["variable"].values):
        line, = ax.plot(t, first.values[k], lw=2, label=f"S1 {name}")
        ax.plot(t, total.values[k], lw=1.2, ls="--", color=line.get_color(), label=f"ST {name}")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("Sobol index")
    ax.set_title(f"Sobol indices of {title_name(stats, output)} ({method_label(stats)})", y=1.0)
    legend(ax, fontsize="small", ncol=2)
    return fig


def loo_error(stats: xr.Dataset) -> Figure | None:
    """Relative leave-one-out error of the PCE fit over time, every output; None when not defined."""
    loo = stats["loo_error"]
    if not np.isfinite(loo.values).any():
        return None
    t = stats["time"].values
    fig, (ax,) = new_figure()
    for name in stats["output"].values:
        v = loo.sel(output=name).values
        ax.semilogy(t, np.where(v > 0, v, np.nan), lw=1.5, label=str(name))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("relative LOO error")
    ax.set_title(f"Leave-one-out error of the fit ({method_label(stats)})", y=1.0)
    legend(ax, fontsize="small")
    return fig


def save(fig: Figure, path: Path, dpi: int = 100) -> Path:
    """Write a figure as PNG and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, pil_kwargs={"compress_level": 2})     # zlib level 6 costs 3x the time
    return path
