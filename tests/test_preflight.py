"""The model's own numerical error and earned trust in instance reuse (issue 9).

Runner level: the communication step is separate from the output grid (CS), and reuse = "reinstantiate"
gives every run a fresh instance. Truths: Euler's closed form x0 (1 - k dt)^n, and direct FMPy runs on a
new instance each.
"""

from __future__ import annotations

from pathlib import Path

import fmpy
import numpy as np
import pytest

from conftest import build_pythonfmu
from fmuq.fmu import FmuError, FmuRunner, RunnerSpec, RunTask, output_grid

FMUS = Path(__file__).parent / "fmus"


@pytest.fixture(scope="module")
def dahlquist_fmu(tmp_path_factory) -> Path:
    return build_pythonfmu(FMUS / "dahlquist.py", tmp_path_factory.mktemp("dahlquist"))


@pytest.fixture(scope="module")
def sticky_fmu(tmp_path_factory) -> Path:
    return build_pythonfmu(FMUS / "sticky_reset.py", tmp_path_factory.mktemp("sticky"))


def _spec(fmu: Path, **kw) -> RunnerSpec:
    base = dict(fmu_path=fmu, fmi_type="CoSimulation", start=0.0, stop=1.0, output_interval=0.1, outputs=["x"])
    return RunnerSpec(**{**base, **kw})


@pytest.mark.parametrize("step", [None, 0.05, 0.02, 0.1 / 7])
def test_communication_step_is_the_doStep_size(dahlquist_fmu, step):
    """Explicit Euler per communication step: x(t) = (1 - k h)^(t / h) on the output grid."""
    k = 2.5
    with FmuRunner(_spec(dahlquist_fmu, communication_step=step, parameters={"scheme": 1})) as runner:
        result = runner.run(RunTask(0, {"k": k}))
    assert result.status == "ok", result.message
    grid = output_grid(0.0, 1.0, 0.1)
    h = 0.1 if step is None else step
    assert len(result.outputs["x"]) == len(grid)
    np.testing.assert_allclose(result.outputs["x"], (1.0 - k * h) ** np.round(grid / h), rtol=1e-12)


def test_communication_step_ignored_by_model_exchange_spec(dahlquist_fmu):
    spec = _spec(dahlquist_fmu, fmi_type="ModelExchange", communication_step=0.01)
    assert spec.step == 0.1
    assert _spec(dahlquist_fmu, communication_step=0.01).step == 0.01


def test_bad_reuse_mode_is_refused(dahlquist_fmu):
    with pytest.raises(FmuError, match="reuse 'sometimes' unknown; valid: reset, reinstantiate"):
        _spec(dahlquist_fmu, reuse="sometimes")
    with pytest.raises(FmuError, match="communication_step must be > 0"):
        _spec(dahlquist_fmu, communication_step=0.0)


def test_reinstantiate_equals_a_fresh_instance_per_run(sticky_fmu):
    """The sticky FMU keeps its state across reset(): reused runs drift, reinstantiated ones do not."""
    slopes = [1.0, -2.0, 0.5, 3.0]
    fresh = [fmpy.simulate_fmu(str(sticky_fmu), start_values={"p": p}, output=["x"], stop_time=1.0,
                               output_interval=0.1)["x"] for p in slopes]
    grid = output_grid(0.0, 1.0, 0.1)
    for p, x in zip(slopes, fresh):  # the independent truth: x = 0.5 + p t
        np.testing.assert_allclose(x, 0.5 + p * grid, atol=1e-12)
    runs = {}
    for reuse in ("reset", "reinstantiate"):
        with FmuRunner(_spec(sticky_fmu, reuse=reuse)) as runner:
            runs[reuse] = [runner.run(RunTask(i, {"p": p})).outputs["x"] for i, p in enumerate(slopes)]
    for ours, truth in zip(runs["reinstantiate"], fresh):
        assert np.array_equal(ours, truth)
    assert np.array_equal(runs["reset"][0], fresh[0])
    assert all(np.max(np.abs(a - b)) > 0.1 for a, b in zip(runs["reset"][1:], fresh[1:]))
