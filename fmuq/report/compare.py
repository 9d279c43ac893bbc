"""`fmuq compare`: several methods (or studies) of one model side by side — one table of mean and std at
chosen times with the Monte Carlo intervals, and overlay figures (mean +- std over time, PDFs at chosen
times), as comparison.md, report.html, comparison.csv and figures/."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import xarray as xr

from fmuq.report import figures
from fmuq.report.document import Bullets, Document, FigureRef, render_markdown
from fmuq.report.drawing import remove_stale
from fmuq.report.html import write_html
from fmuq.report.labels import annotate, axis_label, density_label, title_name, units
from fmuq.report.summary import warnings_of
from fmuq.report.tables import common_outputs, compare_methods, method_labels


class ReportError(ValueError):
    """Folders that cannot be compared (one line)."""


def overlay_evolution(stats_list: Sequence[xr.Dataset], labels: Sequence[str], output: str):
    """Mean +- std over time of one output for every dataset; Monte Carlo's mean interval dotted."""
    fig, (ax,) = figures.new_figure(8.0, 4.5)
    for s, label in zip(stats_list, labels):
        t = s["time"].values
        m, sd = s["mean"].sel(output=output).values, s["std"].sel(output=output).values
        line, = ax.plot(t, m, lw=1.8, label=f"{label} mean")
        ax.fill_between(t, m - sd, m + sd, color=line.get_color(), alpha=0.15, lw=0, label=f"{label} +- 1 std")
        lo, hi = s["mean_ci_low"].sel(output=output).values, s["mean_ci_high"].sel(output=output).values
        if np.isfinite(lo).any():
            ax.plot(t, lo, color=line.get_color(), ls=":", lw=1, label=f"{label} mean 95 % CI")
            ax.plot(t, hi, color=line.get_color(), ls=":", lw=1)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(axis_label(stats_list[0], output))
    ax.set_title(f"{title_name(stats_list[0], output)}: mean +- std", y=1.0)
    figures.legend(ax, fontsize="small", ncol=2)
    return fig


def overlay_pdfs(stats_list: Sequence[xr.Dataset], labels: Sequence[str], output: str, times: Sequence[float]):
    """The kernel-density PDFs of every dataset at each chosen time (nearest stored), one panel per time."""
    ncols = min(4, len(times))
    nrows = -(-len(times) // ncols)
    fig, axes = figures.new_figure(max(7.0, 3.4 * ncols + 0.8), 2.9 * nrows + 0.8, nrows=nrows, ncols=ncols,
                                suptitle=1)
    for k, ax in enumerate(axes):
        if k >= len(times):
            ax.set_visible(False)
            continue
        for s, label in zip(stats_list, labels):
            j = figures.nearest_pdf_time(s, times[k])
            pdf, grid = s["pdf"].sel(output=output).values[j], s["pdf_grid"].sel(output=output).values[j]
            if np.isfinite(pdf).any():
                ax.plot(grid, pdf, lw=1.6, label=f"{label} (t = {float(s['pdf_time'].values[j]):g} s)")
        ax.set_title(f"t = {times[k]:g} s", fontsize="medium", y=1.0)
        ax.set_xlabel(axis_label(stats_list[0], output))
        if k % ncols == 0:
            ax.set_ylabel(density_label(stats_list[0], output))
        ax.legend(loc="best", fontsize="x-small")
    fig.suptitle(f"PDFs of {title_name(stats_list[0], output)}", fontsize="medium")
    return fig


def _study_rows(stats_list, results_list, folders, labels) -> list[str]:
    rows = []
    for s, r, f, label in zip(stats_list, results_list, folders, labels):
        attrs = r.attrs if r is not None else {}
        rows.append(f"{label}: {f} — {s.attrs.get('method', '?')}, {s.attrs.get('n_ok', '?')} of "
                    f"{s.attrs.get('n_runs', '?')} runs used; study {attrs.get('study_path', '?')}, "
                    f"FMU sha256 {str(attrs.get('fmu_sha256', '?'))[:16]}")
    return rows


def _consistency(stats_list, results_list, labels, outputs) -> list[str]:
    notes = []
    shas = {str(r.attrs.get("fmu_sha256")) for r in results_list if r is not None}
    if len(shas) > 1:
        notes.append("the folders come from different FMUs (sha256 differ): a comparison of models, not methods")
    for s, label in zip(stats_list, labels):
        missing = [str(o) for o in s["output"].values if str(o) not in outputs]
        if missing:
            notes.append(f"{label}: outputs {missing} are not in every folder and are left out")
        for w in warnings_of(s):
            notes.append(f"{label}: {w}")
    for o in outputs:
        if len({units(s, o) for s in stats_list}) > 1:
            notes.append(f"{o}: the folders give different units {sorted({units(s, o) for s in stats_list})}")
    return notes


def write_comparison(stats_list: Sequence[xr.Dataset], results_list: Sequence[xr.Dataset | None],
                     folders: Sequence[Path], outdir: Path, times: Sequence[float] | None = None,
                     labels: Sequence[str] | None = None, status: Callable[[str], None] | None = None) -> Path:
    """The comparison of several results folders; returns the path of comparison.md (report.html beside it)."""
    status = status or (lambda _: None)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    stats_list = [annotate(s, r) for s, r in zip(stats_list, results_list)]
    labels = method_labels(stats_list, labels)
    outputs = common_outputs(stats_list)
    if not outputs:
        raise ReportError(f"{', '.join(map(str, folders))}: the folders have no output in common")
    times = [float(t) for t in (times or stats_list[0]["pdf_time"].values)]
    table = compare_methods(stats_list, times, outputs, labels, ci=True)
    table.columns[0] = "output [unit]"
    for row in table.rows:
        row[0] = axis_label(stats_list[0], row[0])
    table.caption = "Mean and std at the chosen times (nearest stored time of each folder)"
    csv_path = compare_methods(stats_list, times, outputs, labels, ci=False).write_csv(outdir / "comparison.csv")

    figdir = outdir / "figures"
    status(f"drawing        {2 * len(outputs)} comparison figures")
    refs = []
    for output in outputs:
        refs.append(FigureRef(figures.save(overlay_evolution(stats_list, labels, output),
                                           figdir / f"evolution_{output}.png"), f"{output}: mean +- std, every folder"))
        refs.append(FigureRef(figures.save(overlay_pdfs(stats_list, labels, output, times),
                                           figdir / f"distributions_{output}.png"),
                              f"{output}: PDFs at the chosen times"))
    remove_stale(figdir, [r.path for r in refs])

    doc = Document(f"fmuq comparison: {', '.join(labels)}")
    doc.section("Warnings", css_class="warnings").add(Bullets(_consistency(stats_list, results_list, labels, outputs)))
    doc.section("Compared").add(Bullets(_study_rows(stats_list, results_list, folders, labels)))
    doc.section("Mean and std").add(table, f"CSV (full precision, without intervals): {csv_path.name}")
    figs = doc.section("Figures")
    for ref in refs:
        figs.add(ref)
    write_html(doc, outdir / "report.html")
    path = outdir / "comparison.md"
    path.write_text(render_markdown(doc, outdir))
    return path
