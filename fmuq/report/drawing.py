"""Which figures a report draws, and drawing them, in parallel when there are many.

Only figures that carry information: one temporal figure per output that scatters somewhere (evolution
above the heat map; no heat map where it scatters at under HEAT_MAP_SHARE of the times), one PDF figure per
output with a panel per histogram time where the output scatters (consecutive times with the same samples
share a panel), Sobol indices with >= 2 uncertain quantities, the LOO error of a fit, the design loads asked
for. What is left out is said in the report's notes. Many figures are drawn by a process pool. Under
`fmuq run` with process workers its workers come from the run workers' fork server, which preloaded
matplotlib and this module while the CLI imported its own modules (fmuq.execution.prestart): the CLI never
imports matplotlib, and each job is sent what it reads (job_data). Otherwise: forked workers (the datasets
are inherited, nothing is pickled) when the process has no other threads, spawned ones (fork after threads
can deadlock).
"""

from __future__ import annotations

import multiprocessing
import re
import signal
import threading
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import xarray as xr

from fmuq.report import design_loads, figures

# figures/ files the report owns (older layouts too): anything else in figures/ is left alone
OWNED = re.compile(r"^(evolution|temporal|histogram|distributions|sobol|loo_error|design_loads)(_.*)?\.png$")
PARALLEL_FROM = 6           # fewer figures draw faster than a pool starts
HEAT_MAP_SHARE = 0.01
"""An output that scatters at fewer than this share of its times gets its temporal figure without the density
heat map: on the map's 600-odd pixel columns its spread would cover fewer than 6 (the rack-stop study's
impact-only forces: 24 of 5001 times, 3 columns, a faint streak beside the nominal line), so the map would
show the nominal line and nothing else. The evolution above it shows the same times' spread as bands and
error bars, and the PDF figure their distributions."""
HEAT_MAP_COLUMNS = 600       # about the pixel columns of the heat map (6.1 in at 100 dpi, less the colour bar)


@dataclass(frozen=True)
class FigureJob:
    kind: str                   # temporal | distributions | sobol | loo | design_loads
    output: str | None
    path: Path
    caption: str
    times: tuple[float, ...] = ()
    heat: bool = True            # temporal: with the density heat map (HEAT_MAP_SHARE)


def plan_figures(stats: xr.Dataset, times: Sequence[float], figdir: Path,
                 loads: xr.Dataset | None = None) -> tuple[list[FigureJob], list[str]]:
    """The figures worth drawing, and notes on what was left out and why."""
    jobs: list[FigureJob] = []
    notes: list[str] = []
    times = tuple(float(t) for t in times)
    stored = stats["pdf_time"].values
    share = _scattering_share(stats)
    merged: dict[str, list[str]] = {}       # panels shared by consecutive times -> the outputs
    brief: dict[float, list[str]] = {}       # share of the times an output scatters at, under HEAT_MAP_SHARE
    for output in [str(o) for o in stats["output"].values]:
        if not share[output]:
            notes.append(f"{output} does not scatter at any time (std within round-off of its mean): no figures; "
                         "its values are in the moments tables")
            continue
        heat = share[output] >= HEAT_MAP_SHARE
        jobs.append(FigureJob("temporal", output, figdir / f"temporal_{output}.png",
                              f"{output}: mean +- std over time" + (" and the temporal distribution" if heat else ""),
                              times, heat))
        if not heat:
            brief.setdefault(share[output], []).append(output)
        idx = sorted({figures.nearest_pdf_time(stats, t) for t in times}) if times else range(len(stored))
        flat = [float(stored[j]) for j in idx
                if not figures.scatters(stats["samples"].sel(output=output).values[j])]
        if len(flat) < len(idx):
            jobs.append(FigureJob("distributions", output, figdir / f"distributions_{output}.png",
                                  f"{output}: PDFs at the histogram times", times))
            shared = [p for p in figures.pdf_panels(stats, output, [j for j in idx if float(stored[j]) not in flat])
                      if len(p) > 1]
            if shared:
                merged.setdefault("; ".join(figures.panel_times(stats, p) for p in shared), []).append(output)
        if flat:
            notes.append(f"{output} does not scatter at t = {', '.join(f'{t:g}' for t in flat)} s: no PDF drawn there")
        if figures.has_sobol(stats, output):
            jobs.append(FigureJob("sobol", output, figdir / f"sobol_{output}.png", f"{output}: Sobol indices"))
        if loads is not None and (output in loads["limit_output"].values
                                  or (output in loads["output"].values and loads.sizes.get("exceedance", 0))):
            jobs.append(FigureJob("design_loads", output, figdir / f"design_loads_{output}.png",
                                  f"{output}: probability of exceeding the limit and exceeded values"))
    n = stats.sizes["time"]
    notes += [f"{', '.join(outputs)}: scatter{'s' if len(outputs) == 1 else ''} at {round(part * n)} of {n} times "
              f"only: no density heat map in the temporal figure (it would show the spread on about "
              f"{part * HEAT_MAP_COLUMNS:.0f} of its {HEAT_MAP_COLUMNS} pixel columns; the bands, error bars and PDFs "
              "show it)" for part, outputs in brief.items()]
    notes += [f"{', '.join(outputs)}: one PDF panel each for t = {panels} s (the samples there agree within "
              f"{100 * figures.SAME_PDF:g} % of the std)" for panels, outputs in merged.items()]
    if "loo_error" in stats and np.isfinite(stats["loo_error"].values).any():
        jobs.append(FigureJob("loo", None, figdir / "loo_error.png", "Leave-one-out error of the fit"))
    return jobs, notes


def _scattering_share(stats: xr.Dataset) -> dict[str, float]:
    """Per output: the share of its times where its std exceeds round-off (fmuq.chaos.statistics.scatters)."""
    from fmuq.chaos.statistics import scatters
    where = scatters(stats["mean"].transpose("output", "time").values, stats["std"].transpose("output", "time").values)
    return {str(o): float(where[k].mean()) if where.shape[1] else 0.0 for k, o in enumerate(stats["output"].values)}


_DATA: dict[str, xr.Dataset | None] = {}


def _init(data: dict | None) -> None:
    if data is not None:
        _DATA.update(data)
    if multiprocessing.parent_process() is not None:     # a figure worker: Ctrl-C is the parent's business
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _pool_context():
    """(multiprocessing context, whether its workers inherit this process's memory): the fork server of
    fmuq.execution.prestart when it serves the report, else fork when safe (no other thread), else spawn."""
    from fmuq.execution import prestart
    if prestart.serves_report():
        return prestart.context(), False
    if "fork" in multiprocessing.get_all_start_methods() and threading.active_count() == 1:
        return multiprocessing.get_context("fork"), True
    return multiprocessing.get_context("spawn"), False


FIGURE_VARIABLES = {"temporal": ("mean", "std", "nominal", "density", "density_grid"),
                    "distributions": ("samples", "pdf", "pdf_grid"), "sobol": ("sobol_first", "sobol_total"),
                    "loo": ("loo_error",), "design_loads": ()}
"""What each kind of figure reads of the statistics (with their coordinates and attrs): all a worker that
does not share this process's memory is sent for a job (a temporal figure's 4 MB of the rack-stop study's
53, instead of everything to every worker)."""


def job_data(stats: xr.Dataset, loads: xr.Dataset | None, job: FigureJob) -> dict:
    """The datasets one figure job reads: its output's FIGURE_VARIABLES (loo: every output's), and the design
    loads for a design-loads figure."""
    names = [v for v in FIGURE_VARIABLES[job.kind] if v in stats]
    part = stats[names]
    if job.output is not None:
        part = part.sel(output=[job.output])
    return {"stats": part, "loads": loads if job.kind == "design_loads" else None}


def _draw_sent(job: FigureJob, data: dict) -> Path | None:
    """_draw in a worker that was sent its job's data (job_data)."""
    _DATA.update(data)
    try:
        return _draw(job)
    finally:
        _DATA.clear()


def _draw(job: FigureJob) -> Path | None:
    stats, loads = _DATA["stats"], _DATA.get("loads")
    if job.kind == "temporal":
        fig = figures.temporal(stats, job.output, job.times, job.heat)
    elif job.kind == "distributions":
        fig = figures.distributions(stats, job.output, job.times)
    elif job.kind == "sobol":
        fig = figures.sobol(stats, job.output)
    elif job.kind == "loo":
        fig = figures.loo_error(stats)
    elif job.kind == "design_loads":
        fig = design_loads.figure(loads, job.output)
    else:
        raise ValueError(f"unknown figure kind {job.kind!r}")
    return None if fig is None else figures.save(fig, job.path)


def pool_size(jobs: int, workers: int) -> int:
    """Processes that draw `jobs` figures given `workers` (0: this process draws them). With the fork server
    serving the report, always a pool (its workers have matplotlib, this process would import it first);
    else from PARALLEL_FROM figures and 2 workers on."""
    from fmuq.execution import prestart
    if jobs and prestart.serves_report():
        return min(max(1, workers), jobs)
    return min(workers, jobs) if workers > 1 and jobs >= PARALLEL_FROM else 0


class Drawing:
    """Figures being drawn: a pool of `workers` processes starts on them at once when there are enough
    (the caller builds the rest of the report meanwhile), else they are drawn in done()."""

    def __init__(self, stats: xr.Dataset, jobs: Sequence[FigureJob], loads: xr.Dataset | None = None,
                 workers: int = 1) -> None:
        self.jobs = list(jobs)
        if self.jobs:
            self.jobs[0].path.parent.mkdir(parents=True, exist_ok=True)
        self._data = {"stats": stats, "loads": loads}
        self._pool: ProcessPoolExecutor | None = None
        self._futures: dict = {}
        self.processes = pool_size(len(self.jobs), workers)
        if not self.processes:
            return
        context, inherit = _pool_context()
        if inherit:
            _DATA.update(self._data)               # inherited by the forked workers
        try:
            self._pool = ProcessPoolExecutor(self.processes, mp_context=context, initializer=_init, initargs=(None,))
            # biggest first, so that no worker is left with a long figure at the end
            order = sorted(range(len(self.jobs)), key=lambda k: self.jobs[k].kind != "temporal")
            self._futures = {k: self._pool.submit(_draw, self.jobs[k]) if inherit else
                             self._pool.submit(_draw_sent, self.jobs[k], job_data(stats, loads, self.jobs[k]))
                             for k in order}
        except BaseException:
            self.close()
            raise
        finally:
            _DATA.clear()

    def done(self) -> list[FigureJob]:
        """Wait for (or draw) every figure; the jobs that gave one, in order."""
        try:
            if self._pool is None:
                _DATA.update(self._data)
                paths = dict(enumerate(_draw(j) for j in self.jobs))
            else:
                paths = {k: f.result() for k, f in self._futures.items()}
        finally:
            self.close()
        return [j for k, j in enumerate(self.jobs) if paths[k] is not None]

    def close(self) -> None:
        _DATA.clear()
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def draw_figures(stats: xr.Dataset, jobs: Sequence[FigureJob], loads: xr.Dataset | None = None,
                 workers: int = 1) -> list[FigureJob]:
    """Draw every job (in a pool of `workers` processes when there are enough); the jobs drawn, in order."""
    return Drawing(stats, jobs, loads, workers).done()


def remove_stale(figdir: Path, keep: Sequence[Path]) -> list[Path]:
    """Delete the report's own figures that this report did not draw (an earlier run's times, outputs or
    layout), so summary.md, report.html and figures/ agree. Files the report does not own stay."""
    figdir = Path(figdir)
    if not figdir.is_dir():
        return []
    keep_names = {Path(p).name for p in keep}
    removed = []
    for p in figdir.iterdir():
        if p.is_file() and OWNED.match(p.name) and p.name not in keep_names:
            p.unlink()
            removed.append(p)
    return removed
