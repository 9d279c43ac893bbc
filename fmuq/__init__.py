"""fmuq: non-intrusive uncertainty quantification through FMI models (FMUs).

The curated public API. The verbs import their modules on first use, so `import fmuq` stays cheap
(no fmpy, matplotlib or dask until they are needed).

    study = fmuq.load_study("studies/pendulum_uniform.toml")
    results = fmuq.run(study)                 # every run, also in <results_dir>/results.nc (resumable)
    stats = fmuq.analyze(results, study)      # also written to <results_dir>/statistics.nc
    fmuq.report(results, stats, "out/")       # figures, tables, summary.md
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from fmuq.version import __version__

if TYPE_CHECKING:  # pragma: no cover
    import xarray as xr

    from fmuq.fmu import FmuInfo
    from fmuq.plan import Plan
    from fmuq.study import Study


def load_study(path: str | Path) -> "Study":
    """Read a TOML study file and validate it against the FMU's modelDescription (StudyError on bad input)."""
    from fmuq.study import load_study as _load
    return _load(path)


def inspect_fmu(path: str | Path) -> "FmuInfo":
    """FMI version, interfaces, platforms, default experiment and variables of an FMU."""
    from fmuq.fmu import inspect_fmu as _inspect
    return _inspect(path)


def design(study: "Study") -> "Plan":
    """The nodes (germ values) the study's method asks for, without running anything (an adaptive study:
    its first refinement step)."""
    from fmuq.methods import get_method
    from fmuq.refine import first_plan, is_adaptive
    return first_plan(study) if is_adaptive(study) else get_method(study.method.name).design(study)


def run(study: "Study | str | Path", fresh: bool = False, progress: bool = True,
        workers: int | None = None, executor: str | None = None) -> "xr.Dataset":
    """Run the FMU at every node of the study's plan; resumes what <results_dir>/results.nc already holds."""
    from fmuq.orchestrate import run_study
    from fmuq.refine import is_adaptive, run_adaptive
    if not hasattr(study, "method"):
        study = load_study(study)
    if is_adaptive(study):      # [method] target: nested steps until the target or max_runs (fmuq.refine)
        return run_adaptive(study, fresh=fresh, progress=progress, workers=workers, executor=executor,
                            preflight=True)
    return run_study(study, design(study), fresh=fresh, progress=progress, workers=workers, executor=executor,
                     preflight=True)


def analyze(results: "xr.Dataset", study: "Study", write: bool = True) -> "xr.Dataset":
    """The statistics dataset of the study's method; written next to the results unless write=False."""
    from fmuq.methods import analyze_results
    from fmuq.store import write_dataset
    stats = analyze_results(results, study)
    if write:
        write_dataset(stats, Path(study.results_dir) / "statistics.nc")
    return stats


def report(results: "xr.Dataset", stats: "xr.Dataset", outdir: str | Path,
           times: list[float] | None = None) -> Path:
    """Figures, tables and a Markdown summary from the stored datasets alone; returns the summary's path."""
    from fmuq.report import write_report
    return write_report(results, stats, Path(outdir), times)


__all__ = ["__version__", "analyze", "design", "inspect_fmu", "load_study", "report", "run"]
