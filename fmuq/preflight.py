"""Before the design runs: is the model's own numerical error small, and may one instance be reused?

Two checks on the nominal node (the germ mean), three runs in all (the refined one in a second worker process
while the reuse pair runs, unless the study runs serially):

- reuse: the node on a fresh instance, then again on the same instance after reset(). Any difference means
  the FMU's reset does not restore its start state, so the study falls back to a fresh instance per run
  (RunnerSpec.reuse = "reinstantiate") and says so.
- numerics: the node again with the communication step halved (co-simulation), the tolerance tightened 100x
  (model exchange, CVode) or the Euler step halved; |difference| per output and time estimates the
  numerical error of the runs (fully for a high-order scheme, half of it for a first-order one). The std
  is only known after the runs, so assess() compares them when the statistics exist: a numerical error
  above 10 % of the std anywhere is a finding naming the output, the time and the setting to change.

The record lives in <results_dir>/preflight.nc, so a resumed study does not redo it (same study digest and
settings); a fresh study (fresh=True) does.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fmuq import findings
from fmuq.findings import Finding

if TYPE_CHECKING:  # pragma: no cover - imported lazily at run time (the study package imports fmpy)
    import xarray as xr

    from fmuq.execution.base import RunnerFactory
    from fmuq.fmu import RunnerSpec, RunResult, RunTask
    from fmuq.study import Study
    from fmuq.study.schema import ExecutionSpec

FILE = "preflight.nc"
RATIO = 0.1          # numerical error allowed, as a share of the statistical std
ROUND_OFF = 1e-9     # differences below this share of an output's scale are round-off, never findings
FMPY_TOLERANCE = 1e-5  # FMPy's CVode tolerance when neither the study nor the FMU gives one


@dataclass
class Preflight:
    """What the preflight found; difference is NaN where the numerics were not checked."""

    digest: str
    outputs: list[str]
    times: np.ndarray
    reuse_requested: str          # the study's [execution] reuse
    reuse: str                    # what the design runs use
    check_numerics: bool
    setting: str = ""             # "communication_step" | "tolerance" | "step_size"
    base: float = float("nan")    # its value in the study
    refined: float = float("nan")  # its value in the check
    nominal: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))      # (output, time), the base run
    difference: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))   # (output, time)
    found: list[Finding] = field(default_factory=list)
    checked: list[str] = field(default_factory=list)


# ------------------------------------------------------------------------------------------- running

def _nominal_task(study: Study, index: int) -> RunTask:
    from fmuq.fmu import RunTask

    inputs = study.realise(np.array([g.mean for g in study.germs], float))
    return RunTask(index=index, parameters=dict(inputs.parameters), inputs=dict(inputs.inputs))


def _run(execution: ExecutionSpec, spec: RunnerSpec, tasks: list[RunTask],
         runner_factory: RunnerFactory) -> list[RunResult]:
    """The tasks in order on ONE runner (so the second of two runs follows a reset), isolated in a worker
    process unless the study runs serially."""
    from fmuq.execution.base import get_executor

    backend = "serial" if execution.executor == "serial" else "processes"
    one = dataclasses.replace(execution, executor=backend, workers=1, retries=0, scheduler=None,
                              recycle_after=max(len(tasks), 2))
    results: dict[int, RunResult] = {}
    with get_executor(one, runner_factory) as executor:
        executor.map_runs(spec, tasks, lambda r: results.__setitem__(r.index, r))
    return [results[t.index] for t in tasks]


def refined_setting(study: Study, spec: RunnerSpec) -> tuple[str, float, float, RunnerSpec]:
    """(setting, value in the study, value in the check, refined RunnerSpec)."""
    model = study.model
    if spec.fmi_type == "CoSimulation":
        step = spec.step
        return "communication_step", step, step / 2, dataclasses.replace(spec, communication_step=step / 2)
    if getattr(model, "solver", "CVode") == "Euler":
        step = spec.step_size or _fmpy_euler_step(spec)
        return "step_size", step, step / 2, dataclasses.replace(spec, step_size=step / 2)
    default = (getattr(study, "fmu", None).default_experiment.get("tolerance")
               if getattr(study, "fmu", None) is not None else None)
    tol = spec.tolerance or default or FMPY_TOLERANCE
    return "tolerance", tol, tol / 100, dataclasses.replace(spec, tolerance=tol / 100)


def _fmpy_euler_step(spec: RunnerSpec) -> float:
    """FMPy's Euler step when none is given: the output interval halved until <= (stop - start) / 1000."""
    step = spec.output_interval
    while step > (spec.stop - spec.start) / 1000:
        step /= 2
    return step


def _outputs(result: RunResult, names: list[str]) -> np.ndarray:
    return np.stack([np.asarray(result.outputs[n], float) for n in names])


def run_preflight(study: Study, runner_factory: RunnerFactory | None = None,
                  execution: ExecutionSpec | None = None,
                  runner_spec: Callable[[], RunnerSpec] | None = None) -> Preflight:
    """The three nominal runs and their verdicts (see the module docstring); `execution` overrides the
    study's [execution] table (the backend: serial stays serial, anything else is one worker process);
    `runner_spec` gives the study's RunnerSpec when the runs are due (run_study's: with the FMU extracted
    once for all local workers), default study.runner_spec."""
    from fmuq.execution.base import default_runner

    factory = runner_factory or default_runner
    execution = execution or study.execution
    requested = getattr(study.execution, "reuse", "reset")
    numerics = bool(getattr(study.execution, "check_numerics", True))
    if requested != "reset" and not numerics:
        return Preflight(_identity(study), list(study.outputs), np.asarray(study.times, float), requested,
                         requested, numerics)  # both checks off: not even the nominal run
    spec = (runner_spec or study.runner_spec)()
    pre = Preflight(_identity(study), list(study.outputs), np.asarray(study.times, float), requested, requested,
                    numerics)
    tasks = [_nominal_task(study, 0)] + ([_nominal_task(study, 1)] if requested == "reset" else [])
    with ThreadPoolExecutor(1) as beside:
        # the refined run in a second worker process meanwhile (one core would idle); serially after the
        # reuse verdict, in this process. Its one run on a fresh instance is the same run in either reuse mode
        fine_run = (beside.submit(_run, execution, refined_setting(study, spec)[3], [_nominal_task(study, 2)], factory)
                    if numerics and execution.executor != "serial" else None)
        runs = _run(execution, spec, tasks, factory)
        base = runs[0]
        fine_result = fine_run.result()[0] if fine_run is not None else None
    if base.status != "ok" or base.outputs is None:
        pre.found.append(Finding("preflight", f"the nominal run failed ({base.status}: {base.message}); "
                                 "numerical error and instance reuse were not checked",
                                 "make the nominal run succeed, or set [execution] check_numerics = false"))
        return pre
    pre.nominal = _outputs(base, pre.outputs)
    if requested == "reset":
        pre.checked.append("reuse")
        _check_reuse(pre, runs[1])
    if numerics:
        pre.checked.append("numerical_error")
        pre.setting, pre.base, pre.refined, fine_spec = refined_setting(study, dataclasses.replace(spec, reuse=pre.reuse))
        fine = fine_result or _run(execution, fine_spec, [_nominal_task(study, 2)], factory)[0]
        if fine.status != "ok" or fine.outputs is None:
            pre.found.append(Finding("numerical_error", f"the nominal run with {pre.setting} = {pre.refined:.3g} "
                                     f"failed ({fine.status}: {fine.message}); numerical error not estimated",
                                     f"check the FMU at smaller {pre.setting}"))
        else:
            pre.difference = np.abs(_outputs(fine, pre.outputs) - pre.nominal)
    return pre


def _check_reuse(pre: Preflight, again: RunResult) -> None:
    """A reset instance must reproduce the fresh one bit for bit; else every run gets a fresh instance."""
    if again.status == "ok" and again.outputs is not None:
        second = _outputs(again, pre.outputs)
        if np.array_equal(second, pre.nominal, equal_nan=True):
            return
        gap = np.abs(second - pre.nominal)
        k, j = np.unravel_index(int(np.nanargmax(gap)), gap.shape)
        what = (f"the nominal run after reset() differs from the run on a fresh instance by up to "
                f"{gap[k, j]:.3g}")
        where = dict(output=pre.outputs[k], time=float(pre.times[j]), value=float(gap[k, j]), limit=0.0)
    else:
        what, where = f"the nominal run after reset() failed ({again.status}: {again.message})", {}
    pre.reuse = "reinstantiate"
    pre.found.append(Finding("reuse", f"{what}: the FMU's reset does not restore its start state; every "
                             "run used a fresh instance", "set [execution] reuse = \"reinstantiate\" to skip "
                             "this check", **where))


def ensure_preflight(study: Study, fresh: bool = False, runner_factory: RunnerFactory | None = None,
                     progress: bool = True, execution: ExecutionSpec | None = None,
                     runner_spec: Callable[[], RunnerSpec] | None = None) -> Preflight:
    """The stored preflight of this study version and settings, else run it (run_preflight) and store it."""
    path = Path(study.results_dir) / FILE
    if not fresh:
        stored = read_preflight(path)
        if stored is not None and _same(stored, study):
            return stored
    pre = run_preflight(study, runner_factory, execution, runner_spec)
    write_preflight(pre, path)
    if progress:
        print(f"preflight      {describe(pre)}", file=sys.stderr)
    return pre


def _identity(study: Study) -> str | None:
    """What the preflight's runs depend on: the study's runs digest (the nominal run does not change with
    the design: runs = 40 -> 80 keeps the preflight), else its digest."""
    return getattr(study, "runs_digest", "") or getattr(study, "digest", None)


def _same(pre: Preflight, study: Study) -> bool:
    return (pre.digest == _identity(study) and pre.outputs == list(study.outputs)
            and pre.reuse_requested == getattr(study.execution, "reuse", "reset")
            and pre.check_numerics == bool(getattr(study.execution, "check_numerics", True))
            and len(pre.times) == len(study.times) and np.allclose(pre.times, study.times))


def describe(pre: Preflight) -> str:
    """One line: what was checked and the headline numbers."""
    parts = []
    if "reuse" in pre.checked:
        parts.append("reset reproduces a fresh instance" if pre.reuse == "reset"
                     else "reset does NOT reproduce a fresh instance: a fresh instance per run")
    if pre.difference.size:
        k, j = np.unravel_index(int(np.nanargmax(pre.difference)), pre.difference.shape)
        parts.append(f"{pre.setting} {pre.base:.3g} vs {pre.refined:.3g}: largest difference "
                     f"{pre.difference[k, j]:.3g} ({pre.outputs[k]} at t = {pre.times[j]:.6g} s)")
    return "; ".join(parts) or "nothing checked"


# ------------------------------------------------------------------------------------------- storing

def write_preflight(pre: Preflight, path: Path) -> None:
    """preflight.nc (netCDF4, written to a temp name and renamed)."""
    import netCDF4

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(FILE + ".tmp")
    with netCDF4.Dataset(tmp, "w", format="NETCDF4") as nc:
        nc.createDimension("output", len(pre.outputs))
        nc.createDimension("time", len(pre.times))
        nc.createVariable("time", "f8", ("time",))[:] = pre.times
        for name, values in (("nominal", pre.nominal), ("difference", pre.difference)):
            data = values if values.size else np.full((len(pre.outputs), len(pre.times)), np.nan)
            nc.createVariable(name, "f8", ("output", "time"))[:] = data
        nc.setncatts({
            "study_digest": pre.digest, "outputs": json.dumps(pre.outputs), "reuse_requested": pre.reuse_requested,
            "reuse": pre.reuse, "check_numerics": int(pre.check_numerics), "setting": pre.setting,
            "base": pre.base, "refined": pre.refined, "checks": json.dumps(pre.checked),
            "findings": json.dumps([f.to_dict() for f in pre.found]),
        })
    os.replace(tmp, path)


def read_preflight(path: Path) -> Preflight | None:
    """The stored record, or None (no file, or unreadable: it is then simply done again)."""
    import netCDF4

    if not Path(path).is_file():
        return None
    try:
        with netCDF4.Dataset(path, "r") as nc:
            nc.set_auto_mask(False)
            a = {k: nc.getncattr(k) for k in nc.ncattrs()}
            nominal, difference = np.asarray(nc["nominal"][:]), np.asarray(nc["difference"][:])
            pre = Preflight(str(a["study_digest"]), json.loads(a["outputs"]), np.asarray(nc["time"][:]),
                            str(a["reuse_requested"]), str(a["reuse"]), bool(int(a["check_numerics"])),
                            str(a["setting"]), float(a["base"]), float(a["refined"]),
                            nominal if np.isfinite(nominal).any() else np.zeros((0, 0)),
                            difference if np.isfinite(difference).any() else np.zeros((0, 0)),
                            [Finding.from_dict(d) for d in json.loads(a["findings"])], json.loads(a["checks"]))
    except (OSError, KeyError, ValueError):
        return None
    return pre


# ------------------------------------------------------------------------------------------- assessing

def assess(stats: xr.Dataset, study: Study) -> xr.Dataset:
    """The statistics with numerical_error (output, time) and the preflight's findings: the numerical error
    against RATIO * std wherever it is above round-off. Unchanged when no preflight of this study exists."""
    import xarray as xr

    folder = getattr(study, "results_dir", None)   # a study stub without a results folder has no preflight
    pre = read_preflight(Path(folder) / FILE) if folder is not None else None
    if pre is None or pre.digest != _identity(study):
        return stats
    stats = stats.copy()
    outputs = [str(o) for o in stats["output"].values]
    times = np.asarray(stats["time"].values, float)
    error = np.full((len(outputs), len(times)), np.nan)
    if pre.difference.size:
        for k, name in enumerate(outputs):
            if name in pre.outputs:
                error[k] = np.interp(times, pre.times, pre.difference[pre.outputs.index(name)])
    stats["numerical_error"] = xr.Variable(("output", "time"), error, {
        "long_name": f"|nominal run at {pre.setting} {pre.refined:.3g} - at {pre.base:.3g}|" if pre.setting
        else "not estimated", "units": ""})
    found = list(pre.found)
    if pre.difference.size:
        std = np.asarray(stats["std"].transpose("output", "time").values, float)
        for k, name in enumerate(outputs):
            finding = _numerics_finding(pre, name, times, error[k], std[k])
            if finding is not None:
                found.append(finding)
    findings.store(stats.attrs, found, pre.checked)
    stats.attrs["numerical_check"] = (f"{pre.setting} {pre.base:.6g} vs {pre.refined:.6g}" if pre.setting
                                      else "not checked")
    stats.attrs["instance_reuse"] = pre.reuse
    return stats


def _numerics_finding(pre: Preflight, output: str, times: np.ndarray, error: np.ndarray,
                      std: np.ndarray) -> Finding | None:
    """One finding per output where the numerical error exceeds RATIO * std (and round-off), at the time of
    the largest such error; the advice scales the setting by the worst error/std where the std is not
    small (first order for steps, linear in the tolerance: both conservative for better schemes)."""
    nominal = pre.nominal[pre.outputs.index(output)] if output in pre.outputs else error
    scale = max(float(np.nanmax(np.abs(nominal))), float(np.nanmax(std)), np.finfo(float).tiny)
    bad = (error > RATIO * std) & (error > ROUND_OFF * scale)
    if not bad.any():
        return None
    j = int(np.argmax(np.where(bad, error, -np.inf)))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = error / std
    meaningful = bad & (std >= 0.1 * np.nanmax(std))  # where the spread matters, not where it starts
    worst = float(np.max(ratio[meaningful])) if meaningful.any() else float("inf")
    share = f"{100 * ratio[j]:.0f} %" if np.isfinite(ratio[j]) else "infinitely many times"
    cap = 0.01 if pre.setting == "tolerance" else 0.5
    factor = min(cap, RATIO / (2 * worst)) if np.isfinite(worst) else cap
    message = (f"numerical error {error[j]:.3g} is {share} of the std {std[j]:.3g} (limit {100 * RATIO:.0f} %, "
               f"exceeded at {int(bad.sum())} of {len(times)} times{_windows(times, bad)}; estimated from the "
               f"nominal run at {pre.setting} {pre.base:.3g} vs {pre.refined:.3g})")
    advice = f"set [model] {pre.setting} below {pre.base:.3g}, e.g. {pre.base * factor:.2g}"
    if factor < 0.01 and bad.sum() < 0.1 * len(times):
        advice += (f" ({1 / factor:.0f}x smaller, a first-order estimate), or treat the values at those times "
                   "as unresolved (the error is confined to them)")
    return Finding("numerical_error", message, advice, output=output, time=float(times[j]), value=float(error[j]),
                   limit=float(RATIO * std[j]), extra={"setting": pre.setting, "base": pre.base,
                                                        "worst_ratio": worst, "times_exceeding": int(bad.sum())})


def _windows(times: np.ndarray, bad: np.ndarray, most: int = 4) -> str:
    """Where the error exceeds the limit, as time windows (', in 26.76-26.8, 50.14-50.18 s'): an error
    confined to a few short windows (an input's fast edges) reads differently from one everywhere."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], bad.astype(np.int8), [0]))))
    spans = list(zip(edges[::2], edges[1::2] - 1))
    text = ", ".join(f"{times[a]:.6g}" if a == b else f"{times[a]:.6g}-{times[b]:.6g}" for a, b in spans[:most])
    more = f" and {len(spans) - most} more windows" if len(spans) > most else ""
    return f", in {text} s{more}"
