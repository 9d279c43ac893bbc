"""The convergence figure of an adaptive study (fmuq.refine): the stopping criterion and the std per step.

Left: the criterion (max LOO error, or the relative 95 % half-width of the std) per output against the runs,
with the target; right: each output's largest std over time against the runs, relative to the final step,
so the reader sees whether the moments themselves had settled when the refinement stopped.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import xarray as xr

if TYPE_CHECKING:  # pragma: no cover - matplotlib is imported when there is a figure to draw
    from matplotlib.figure import Figure


def convergence(stats: xr.Dataset) -> Figure | None:
    """The figure, or None when the statistics hold no refinement history."""
    if "refinement_step" not in stats.dims:
        return None
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    left, right = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    runs = np.asarray(stats["refinement_runs"].values, float)
    orders = np.asarray(stats["refinement_order"].values)
    target = float(stats.attrs.get("refinement_target", np.nan))
    std = stats["refinement_std"].transpose("refinement_step", "output", "time").values
    for k, name in enumerate(str(o) for o in stats["output"].values):
        crit = stats["refinement_criterion"].sel(output=name).values
        left.semilogy(runs, np.where(crit > 0, crit, np.nan), "o-", lw=1.5, label=name)
        peak = np.nanmax(std[:, k, :], axis=1)
        final = peak[-1] if peak[-1] > 0 else 1.0
        right.plot(runs, peak / final, "o-", lw=1.5, label=name)
    if runs[-1] > 20 * runs[0]:      # many decades of runs (Monte Carlo): a log axis, else plain numbers
        left.set_xscale("log")
        right.set_xscale("log")
    if np.isfinite(target):
        left.axhline(target, color="k", ls="--", lw=1, label=f"target {target:g}")
    if (orders >= 0).all():
        for n, p in zip(runs, orders):
            left.annotate(f"p={p}", (n, left.get_ylim()[1]), xytext=(0, -12), textcoords="offset points",
                          ha="center", fontsize="x-small")
    left.set_xlabel("runs")
    left.set_ylabel(str(stats.attrs.get("refinement_criterion", "criterion")))
    met = "met" if int(stats.attrs.get("refinement_met", 0)) else "NOT met (budget)"
    left.set_title(f"Adaptive refinement: target {met}" if np.isfinite(target) else
                   "Sequential design: the criterion per step", y=1.0)
    left.legend(loc="best", fontsize="small")
    right.set_xlabel("runs")
    right.set_ylabel("max std over time / final step's")
    right.set_title("Convergence of the std", y=1.0)
    right.legend(loc="best", fontsize="small")
    return fig


def write_convergence(stats: xr.Dataset, figdir: Path) -> Path | None:
    """figdir/convergence.png for an adaptive study (None otherwise)."""
    fig = convergence(stats)
    if fig is None:
        return None
    path = Path(figdir) / "convergence.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path
