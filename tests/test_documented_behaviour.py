"""Behaviours the README and docs promise, each pinned against an exact hand-computed value.

Resume never re-runs a run recorded as failed (counted FMU calls) unless asked with retry_failed; a later
record of the same run wins; the Monte Carlo std uses ddof = 1; timeout/crashed runs that hold finite values
stay out of the statistics; the KDE bandwidth takes IQR / 1.34 when it is below the std (Silverman).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from conftest import build_pythonfmu
from fmuq.distributions import Germ
from fmuq.fmu import FmuRunner, RunResult
from fmuq.plan import Plan
from fmuq.store import ResultsStore, read_checkpoint
from fmuq.status import RETRYABLE

FMUS = Path(__file__).parent / "fmus"

# ---------------------------------------------------------------- resume and retry, counted at the runner

CALLS: list[int] = []                  # run indices the runner was asked for, in order
INJECTED: dict[int, str] = {}          # run index -> status the runner reports instead of running the FMU


class CountingRunner:
    """The real FmuRunner, counting its calls; the runs named in INJECTED come back with that status (and,
    for nonfinite, NaN outputs) as a crashing or hanging FMU would leave them."""

    def __init__(self, spec):
        self.inner = FmuRunner(spec)
        self.spec = spec

    def run(self, task):
        CALLS.append(task.index)
        status = INJECTED.get(task.index)
        if status is None:
            return self.inner.run(task)
        outputs = None
        if status == "nonfinite":
            outputs = {name: np.full(5, np.nan) for name in self.spec.outputs}
        return RunResult(task.index, status, f"injected {status}", outputs, 0.0)

    def close(self):
        self.inner.close()


def counting_runner(spec):
    return CountingRunner(spec)


STUDY = """
[model]
fmu = "{fmu}"
stop = 1.0
output_interval = 0.25

[uncertain.p]
distribution = "uniform"
lower = 1.0
upper = 2.0

[outputs]
variables = ["y"]

[method]
name = "montecarlo"
runs = 10
seed = 7

[execution]
executor = "serial"

[results]
dir = "{results}"
"""


@pytest.fixture(scope="module")
def counter_fmu(tmp_path_factory) -> Path:
    return build_pythonfmu(FMUS / "resume_counter.py", tmp_path_factory.mktemp("counter"))


def _study(folder: Path, fmu: Path, name: str):
    from fmuq.methods import get_method
    from fmuq.study import load_study
    path = folder / f"{name}.toml"
    path.write_text(STUDY.format(fmu=fmu, results=folder / name))
    study = load_study(path)
    return study, get_method("montecarlo").design(study)


def test_resume_skips_failed_runs_and_retry_failed_reruns_only_them(tmp_path, counter_fmu):
    from fmuq.orchestrate import run_study
    study, plan = _study(tmp_path, counter_fmu, "failing")
    assert plan.runs == 11  # 10 samples + the nominal run
    INJECTED.clear()
    INJECTED.update({2: "failed", 5: "timeout", 7: "crashed", 9: "nonfinite"})
    CALLS.clear()
    first = run_study(study, plan, progress=False, runner_factory=counting_runner)
    assert sorted(CALLS) == list(range(11))
    assert [first.status.values[i] for i in (2, 5, 7, 9)] == ["failed", "timeout", "crashed", "nonfinite"]

    CALLS.clear()
    INJECTED.clear()  # the FMU would succeed now: resume must still not ask for any recorded run
    resumed = run_study(study, plan, progress=False, runner_factory=counting_runner)
    assert CALLS == []
    np.testing.assert_array_equal(resumed.status.values, first.status.values)

    CALLS.clear()
    retried = run_study(study, plan, progress=False, runner_factory=counting_runner, retry_failed=True)
    assert CALLS == [2, 5, 7]  # RETRYABLE only: a nonfinite answer is deterministic, not retried
    assert {str(s) for s in RETRYABLE} == {"failed", "timeout", "crashed"}
    assert list(retried.status.values).count("ok") == 10 and retried.status.values[9] == "nonfinite"

    whole_study, whole_plan = _study(tmp_path, counter_fmu, "whole")
    CALLS.clear()
    whole = run_study(whole_study, whole_plan, progress=False, runner_factory=counting_runner)
    assert len(CALLS) == 11
    ok = retried.status.values == "ok"
    np.testing.assert_array_equal(retried["y"].values[ok], whole["y"].values[ok])  # bit-identical
    # the FMU's output: y(0) = p, then y(t) = p^2 + t after each step; p from the germ (uniform on [1, 2])
    p = 1.5 + 0.5 * plan.germ[:, 0]
    expected = p[:, None] ** 2 + study.times
    expected[:, 0] = p
    np.testing.assert_allclose(retried["y"].values[ok], expected[ok], rtol=1e-12)


# ---------------------------------------------------------------- the store: the later record wins

TIMES = np.linspace(0.0, 1.0, 5)


@dataclass
class StoreStudy:
    """What the store needs of a study."""

    digest: str = "d"
    text: str = ""
    path: Path = Path("s.toml")
    outputs: list = field(default_factory=lambda: ["y"])

    def physical_values(self, xi):
        return {"k": np.asarray(xi)[:, 0]}


def _result(i: int, status: str, value: float | None) -> RunResult:
    outputs = None if value is None else {"y": value + TIMES}
    return RunResult(i, status, status, outputs, 0.5)


def test_a_later_record_of_the_same_run_wins(tmp_path):
    plan = Plan("montecarlo", np.array([[0.0], [1.0], [2.0]]), ["k"], {})
    with ResultsStore(tmp_path, StoreStudy(), plan, TIMES, block_size=1) as store:
        store.append(_result(0, "timeout", None))
        store.append(_result(1, "ok", 10.0))
        store.append(_result(2, "ok", 20.0))
        assert store.pending() == [] and store.pending(RETRYABLE) == [0]
        store.append(_result(0, "ok", 7.0))       # retried: recorded again
        store.append(_result(2, "failed", None))  # a later failure replaces an earlier success too
    ds = read_checkpoint(tmp_path)
    assert list(ds.status.values) == ["ok", "ok", "failed"]
    np.testing.assert_array_equal(ds["y"].values[0], 7.0 + TIMES)
    np.testing.assert_array_equal(ds["y"].values[1], 10.0 + TIMES)
    assert np.isnan(ds["y"].values[2]).all()
    with ResultsStore(tmp_path, StoreStudy(), plan, TIMES) as store:
        assert store.pending() == [] and store.pending(RETRYABLE) == [2]


# ---------------------------------------------------------------- Monte Carlo statistics on hand datasets

@dataclass
class MethodStudy:
    """What the methods read of a study: outputs, germs, the method options."""

    outputs: list
    germ_names: list
    germs: list
    method: object
    uncertain: list = field(default_factory=list)
    digest: str = ""


@dataclass
class Spec:
    name: str
    options: dict


def _hand_results(values: list[list[float]], status: list[str], nominal_run: int) -> xr.Dataset:
    y = np.asarray(values, float)
    runs = y.shape[0]
    return xr.Dataset(
        {"y": (("run", "time"), y), "status": ("run", np.array(status)),
         "message": ("run", np.array([""] * runs)), "seconds": ("run", np.zeros(runs))},
        coords={"run": np.arange(runs), "time": [0.0, 1.0], "xi_a": ("run", np.linspace(-0.5, 0.5, runs))},
        attrs={"nominal_run": nominal_run, "study_digest": "hand"})


def _montecarlo(results: xr.Dataset, **options) -> xr.Dataset:
    from fmuq.methods import montecarlo
    study = MethodStudy(["y"], ["a"], [Germ("legendre")], Spec("montecarlo", {"pdf_times": [1.0], **options}))
    return montecarlo.analyze(results, study)


def test_montecarlo_std_uses_ddof_1_on_four_samples():
    # samples 1, 2, 3, 4 (t = 0) and 2, 4, 6, 8 (t = 1); run 4 is the nominal run, never in a statistic
    results = _hand_results([[1, 2], [2, 4], [3, 6], [4, 8], [100, 100]], ["ok"] * 5, nominal_run=4)
    stats = _montecarlo(results, confidence=0.95)
    s0 = math.sqrt(((1 - 2.5) ** 2 + (2 - 2.5) ** 2 + (3 - 2.5) ** 2 + (4 - 2.5) ** 2) / 3)  # sqrt(5/3)
    assert s0 == pytest.approx(1.2909944487358056, rel=1e-15)
    np.testing.assert_allclose(stats["mean"].values[0], [2.5, 5.0], rtol=1e-15)
    np.testing.assert_allclose(stats["std"].values[0], [s0, 2 * s0], rtol=1e-14)  # ddof 0 would be 1.1180
    # Student t with n - 1 = 3 degrees of freedom (issue 9: t, not z); the sample is symmetric, so Hall's
    # skewness correction (fmuq/intervals.py) vanishes and the interval is exactly the t interval
    t3 = 3.1824463052837078  # the 97.5 % quantile of t(3)
    np.testing.assert_allclose(stats["mean_ci_high"].values[0] - stats["mean"].values[0],
                               [t3 * s0 / 2, t3 * 2 * s0 / 2], rtol=1e-12)
    np.testing.assert_array_equal(stats["nominal"].values[0], [100.0, 100.0])
    assert stats.attrs["n_ok"] == 4


def test_timeout_and_crashed_runs_with_finite_values_stay_out_of_the_statistics():
    values = [[1, 2], [2, 4], [1000, -1000], [3, 6], [-1000, 1000], [4, 8], [7, 7]]
    status = ["ok", "ok", "timeout", "ok", "crashed", "ok", "ok"]
    stats = _montecarlo(_hand_results(values, status, nominal_run=6))
    s0 = math.sqrt(5 / 3)
    np.testing.assert_allclose(stats["mean"].values[0], [2.5, 5.0], rtol=1e-15)
    np.testing.assert_allclose(stats["std"].values[0], [s0, 2 * s0], rtol=1e-14)
    assert stats.attrs["n_ok"] == 4 and sorted(stats["samples"].values[0, 0]) == [2.0, 4.0, 6.0, 8.0]
    assert "statistics over 4 of 6 runs" in stats.attrs["warnings"]


# ---------------------------------------------------------------- the KDE bandwidth's IQR branch

def test_kde_bandwidth_takes_the_iqr_branch_for_heavy_tails():
    from fmuq.chaos import kde_pdf
    samples = np.array([-100.0, -1.0, -0.5, 0.0, 0.5, 1.0, 100.0])
    n = len(samples)
    std = math.sqrt(sum(x * x for x in samples) / (n - 1))      # mean 0: sqrt(20002.5 / 6) = 57.74
    # linear-interpolation quartiles of 7 sorted values: positions 1.5 and 4.5
    q25, q75 = (-1.0 + -0.5) / 2, (0.5 + 1.0) / 2
    iqr = (q75 - q25) / 1.34                                     # 1.1194 < std: this branch
    assert iqr < std
    h = 0.9 * min(std, iqr) * n ** (-1 / 5)                     # Silverman's rule of thumb
    for x in (0.0, 0.3, 2.0):
        expected = sum(math.exp(-0.5 * ((x - s) / h) ** 2) for s in samples) / (n * h * math.sqrt(2 * math.pi))
        got = float(kde_pdf(samples, np.array([x]))[0])
        assert got == pytest.approx(expected, rel=1e-12)
    with_std = 0.9 * std * n ** (-1 / 5)
    at_zero = sum(math.exp(-0.5 * (s / with_std) ** 2) for s in samples) / (n * with_std * math.sqrt(2 * math.pi))
    assert float(kde_pdf(samples, np.array([0.0]))[0]) > 10 * at_zero  # the std branch would flatten it
