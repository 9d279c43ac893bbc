"""`fmuq report` and `fmuq compare`: redraw the report of a results folder, or put several side by side.

Split from fmuq/cli.py (which owns the verbs that run studies and the exit codes) so each stays small; the
error conventions are the same: a UsageError is one line and exit code 2.
"""

from __future__ import annotations

from pathlib import Path

from fmuq.cli import EXIT_OK, UsageError, _one_line, _print_warnings, _readable, _status


def _load_folder(folder: Path, need_results: bool = True) -> dict:
    """results.nc and statistics.nc of a results folder (UsageError naming what is missing)."""
    import xarray as xr
    if not folder.is_dir():
        raise UsageError(f"{folder}: results folder not found (it is [results] dir of the study, by default "
                         "results/<study name>/ next to the study file)")
    data = {}
    for name in ("results", "statistics"):
        file = folder / f"{name}.nc"
        if not file.is_file():
            if name == "results" and not need_results:
                continue
            hint = "run `fmuq run STUDY` first" if name == "results" else \
                "run `fmuq run STUDY` again to analyse the stored runs"
            raise UsageError(f"{file}: not found; {hint}")
        try:
            data[name] = xr.load_dataset(file)
        except Exception as exc:
            raise UsageError(f"{file}: cannot read the netCDF file: {_one_line(exc)}") from None
    return data


def _check_times(stats, times: list[float] | None, where: Path) -> None:
    """--times outside the simulated span are refused (drawing t = 10 for t = 99 would mislead)."""
    import numpy as np
    if not times:
        return
    grid = np.asarray(stats["time"].values, float)
    outside = [t for t in times if t < grid[0] - 1e-9 or t > grid[-1] + 1e-9]
    if outside:
        raise UsageError(f"--times {' '.join(f'{t:g}' for t in outside)}: outside the simulated span "
                         f"[{grid[0]:g}, {grid[-1]:g}] s of {where}")


def cmd_report(args) -> int:
    from fmuq import signals
    from fmuq.report import write_report
    from fmuq.report.summary import resolve_times
    from fmuq.store import write_dataset
    signals.install()
    folder = Path(args.results_dir)
    data = _load_folder(folder)
    out = Path(args.output) if args.output else folder
    results, stats = data["results"], data["statistics"]
    _check_times(stats, args.times, folder)
    status = _status(args.quiet)
    study = _unchanged_study(results)
    if args.times and _unstored(stats, args.times) and study is not None:
        print(f"analysis       again from {study.path}, with histograms at "
              f"{', '.join(f'{t:g}' for t in args.times)} s")
        from fmuq.methods import analyze_results
        stats = analyze_results(results, study, pdf_times=args.times)
        if out.resolve() == folder.resolve():     # summary.md and statistics.nc must tell the same story
            write_dataset(stats, folder / "statistics.nc")
            _readable(folder / "statistics.nc")
            print(f"statistics     {folder / 'statistics.nc'}")
    for note in resolve_times(stats, args.times)[1]:
        status(f"note           {note}")
    workers = study.execution.workers if study is not None else 1
    summary = write_report(results, stats, out, args.times, study=study, workers=workers, status=status)
    print(f"report         {summary.with_name('report.html')}, {summary}")
    _print_warnings(stats)
    signals.check()  # a signal meanwhile: the report is complete, but the user asked to stop
    return EXIT_OK


def cmd_compare(args) -> int:
    from fmuq.report.compare import write_comparison
    folders = [Path(f) for f in args.results_dirs]
    if len(folders) < 2:
        raise UsageError("compare needs at least two results folders")
    if args.labels and len(args.labels) != len(folders):
        raise UsageError(f"--labels: {len(args.labels)} labels for {len(folders)} folders")
    loaded = [_load_folder(f, need_results=False) for f in folders]
    for f, d in zip(folders, loaded):
        _check_times(d["statistics"], args.times, f)
    summary = write_comparison([d["statistics"] for d in loaded], [d.get("results") for d in loaded],
                               folders, Path(args.output), args.times, args.labels, status=_status(args.quiet))
    print(f"comparison     {summary.with_name('report.html')}, {summary}")
    return EXIT_OK


def _unstored(stats, times: list[float]) -> list[float]:
    """Requested histogram times for which the statistics hold no samples."""
    import numpy as np
    stored = np.asarray(stats["pdf_time"].values, dtype=float) if "pdf_time" in stats else np.array([])
    return [t for t in times if not np.any(np.isclose(stored, t, rtol=0.0, atol=1e-9 * max(1.0, abs(t))))]


def _unchanged_study(results):
    """The study that made the results, when its file is still there and unchanged (same digest); else
    None (the report then draws the stored times only, and no PCE design loads)."""
    from fmuq.study import load_study
    path = Path(str(results.attrs.get("study_path", "")))
    if not path.is_file():
        return None
    try:
        study = load_study(path)
    except ValueError:
        return None
    return study if study.digest == results.attrs.get("study_digest") else None
