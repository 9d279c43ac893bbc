"""The Markdown summary: the study, the plan, the failures, and every figure and table of the report."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Sequence

import numpy as np
import xarray as xr

from fmuq import findings
from fmuq.report import figures, tables

PLAN_KEYS = ("rule", "basis", "order", "terms", "points", "condition", "seed", "sampling", "runs", "step",
             "second_order", "nominal_run")


def _plan_lines(results: xr.Dataset, stats: xr.Dataset) -> list[str]:
    lines = [f"- method: **{stats.attrs.get('method', results.attrs.get('method', '?'))}**",
             f"- runs: {stats.attrs.get('n_runs', results.sizes.get('run', 0))}, "
             f"used in the statistics: {stats.attrs.get('n_ok', '?')}"]
    germs = [c[3:] for c in results.coords if str(c).startswith("xi_")]
    if germs:
        lines.append(f"- germ dimensions: {', '.join(germs)}")
    for key in PLAN_KEYS:
        for name in (key, f"plan_{key}"):
            if name in results.attrs:
                lines.append(f"- {key}: {results.attrs[name]}")
                break
        else:
            if key in stats.attrs:
                lines.append(f"- {key}: {stats.attrs[key]}")
    for key in ("fmu_guid", "fmu_sha256", "fmuq_version", "created", "study_digest"):
        if key in results.attrs:
            lines.append(f"- {key}: `{results.attrs[key]}`")
    return lines


def _failure_lines(results: xr.Dataset, limit: int = 20) -> list[str]:
    if "status" not in results:
        return ["No run status recorded."]
    status = np.asarray(results["status"].values).astype(str)
    counts = Counter(status)
    lines = ["Run status: " + ", ".join(f"{k}: {v}" for k, v in sorted(counts.items()))]
    bad = np.flatnonzero(status != "ok")
    if bad.size:
        messages = np.asarray(results["message"].values).astype(str) if "message" in results else None
        lines += ["", "| run | status | message |", "|---|---|---|"]
        for i in bad[:limit]:
            msg = messages[i].replace("|", "/").replace("\n", " ")[:160] if messages is not None else ""
            lines.append(f"| {int(results['run'].values[i])} | {status[i]} | {msg} |")
        if bad.size > limit:
            lines.append(f"| ... | {bad.size - limit} more | |")
    return lines


def warning_lines(stats: xr.Dataset, notes: Sequence[str] = ()) -> list[str]:
    """The '## Warnings' section (first in summary.md): one bullet per finding and report note; 'None.'
    only when fmuq's checks ran and found nothing (fmuq.findings)."""
    lines = [f"- {w}" for w in findings.lines(stats.attrs)] + [f"- {n}" for n in notes]
    if not lines:
        lines = [str(findings.verdict(stats.attrs))]
    return ["## Warnings", *lines]


def write_summary(results: xr.Dataset, stats: xr.Dataset, outdir: Path, times: Sequence[float],
                  figure_paths: dict[str, list[Path]], table_paths: list[tuple[str, Path, tables.Table]],
                  notes: Sequence[str] = ()) -> Path:
    """Write summary.md linking every figure and embedding every table."""
    outdir = Path(outdir)
    title = Path(str(results.attrs.get("study_path", "study"))).stem or "study"
    parts = [f"# fmuq report: {title}", "", *warning_lines(stats, notes), "",
             "## Plan", *_plan_lines(results, stats), "",
             "## Failures", *_failure_lines(results), ""]
    parts += ["## Tables"]
    for caption, path, table in table_paths:
        parts += ["", f"### {caption}", "", table.markdown(), f"CSV: [{path.name}]({path.name})"]
    parts += ["", "## Figures"]
    for output, paths in figure_paths.items():
        parts += ["", f"### {output}"]
        for p in paths:
            parts += ["", f"![{p.stem}]({p.relative_to(outdir).as_posix()})"]
    study_text = str(results.attrs.get("study_text", "")).strip()
    if study_text:
        parts += ["", "## Study file", "", "```toml", study_text, "```"]
    path = outdir / "summary.md"
    path.write_text("\n".join(parts) + "\n")
    return path


def write_report(results: xr.Dataset, stats: xr.Dataset, outdir: Path | str,
                 times: Sequence[float] | None = None) -> Path:
    """Every figure and table for one study into outdir; returns the path of summary.md.

    times: where to draw histograms/PDFs and error bars, and the rows of the table; default the times
    the analysis stored samples for (stats.pdf_time). Histograms use the nearest stored time.
    """
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    if times is None or len(times) == 0:
        times = [float(t) for t in stats["pdf_time"].values]
    times = [float(t) for t in times]
    stored = stats["pdf_time"].values
    missing = [t for t in times if np.abs(stored - t).min() > 1e-9]
    notes = []
    if missing:
        notes.append(f"Histograms/PDFs exist only at the analysed times {[float(x) for x in stored]} s; "
                     f"for {missing} s the nearest is drawn (analyse again with pdf_times to add them).")
    fig_paths: dict[str, list[Path]] = {}
    figdir = outdir / "figures"
    for output in [str(o) for o in stats["output"].values]:
        paths = [figures.save(figures.evolution(stats, output, times), figdir / f"evolution_{output}.png"),
                 figures.save(figures.temporal_distribution(stats, output), figdir / f"temporal_{output}.png")]
        done: set[int] = set()
        for t in times:
            j = figures.nearest_pdf_time(stats, t)
            if j in done:
                continue
            done.add(j)
            stored = float(stats["pdf_time"].values[j])
            paths.append(figures.save(figures.histogram_pdf(stats, output, stored),
                                      figdir / f"histogram_{output}_t{stored:.4g}.png"))
        fig = figures.sobol(stats, output)
        if fig is not None:
            paths.append(figures.save(fig, figdir / f"sobol_{output}.png"))
        fig_paths[output] = paths
    fig = figures.loo_error(stats)
    if fig is not None:
        fig_paths["fit quality"] = [figures.save(fig, figdir / "loo_error.png")]
    table = tables.moments_table(stats, times)
    csv_path = table.write_csv(outdir / "moments.csv")
    return write_summary(results, stats, outdir, times, fig_paths,
                         [(f"Mean and std at chosen times ({stats.attrs.get('method', '')})", csv_path, table)],
                         notes)
