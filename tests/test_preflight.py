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


# ------------------------------------------------------------------------------------------ preflight

MSS = '''
[model]
fmu = "{fmu}"
fmi_type = "{fmi_type}"
stop = 10.0
output_interval = 0.05
{extra}
[uncertain.k1]
variable = "k1"
distribution = "uniform"
lower = 0.8
upper = 1.2

[outputs]
variables = ["x1", "x2"]

[method]
name = "collocation"
order = 2
pdf_times = [10.0]

[execution]
executor = "serial"
'''


@pytest.fixture(scope="module")
def mass_spring(vendor_dir) -> Path:
    """The OpenModelica MassSpringSystem (CS: one explicit step per communication step; ME)."""
    from conftest import vendor_fmu
    return vendor_fmu("MassSpringSystem", vendor_dir)


def _cli_run(study: Path, capsys) -> tuple[int, str]:
    from fmuq.cli import main
    code = main(["run", str(study), "--quiet"])
    out, err = capsys.readouterr()
    return code, out + err


def test_mass_spring_cs_warns_of_numerical_error_me_does_not(mass_spring, tmp_path, capsys):
    import xarray as xr
    from fmuq import findings
    paths = {}
    for fmi_type, extra in (("CoSimulation", ""), ("ModelExchange", "tolerance = 1e-10")):
        paths[fmi_type] = tmp_path / f"mss_{fmi_type}.toml"
        paths[fmi_type].write_text(MSS.format(fmu=mass_spring, fmi_type=fmi_type, extra=extra))
    code, cs_text = _cli_run(paths["CoSimulation"], capsys)
    assert code == 0
    cs = xr.load_dataset(tmp_path / "results" / "mss_CoSimulation" / "statistics.nc")
    found = [f for f in findings.load(cs.attrs) if f.check == "numerical_error"]
    assert {f.output for f in found} == {"x1", "x2"}
    assert "[numerical_error] x1 at t = " in cs_text and "set [model] communication_step below 0.05" in cs_text
    summary = (tmp_path / "results" / "mss_CoSimulation" / "summary.md").read_text()
    assert "numerical error" in summary and "communication_step" in summary

    import fmuq   # the same path without the report: fmuq.run runs the preflight, fmuq.analyze assesses it
    study = fmuq.load_study(paths["ModelExchange"])
    me = fmuq.analyze(fmuq.run(study, progress=False), study, write=False)
    assert not [f for f in findings.load(me.attrs) if f.check in ("numerical_error", "reuse")]
    assert {"numerical_error", "reuse"} <= set(findings.checks(me.attrs))
    assert me.attrs["numerical_check"] == "tolerance 1e-10 vs 1e-12"

    # the estimate is a real error: the CS nominal run is off the tight ME one by 1x-3x the estimate
    # (one explicit step per communication step: halving it halves the error, so the difference is half)
    x1 = found[[f.output for f in found].index("x1")]
    t = cs["time"].values
    j = int(np.argmin(np.abs(t - x1.time)))
    truth = abs(float(cs["nominal"].sel(output="x1")[j] - me["nominal"].sel(output="x1")[j]))
    estimate = float(cs["numerical_error"].sel(output="x1")[j])
    assert estimate == pytest.approx(x1.value)
    assert estimate <= truth <= 3 * estimate
    assert float(me["numerical_error"].max()) < 1e-3 * float(me["std"].max())

    # the message's time windows are exactly the times where the stored error exceeds 10 % of the std
    err, std = cs["numerical_error"].sel(output="x1").values, cs["std"].sel(output="x1").values
    over = set(np.round(t[err > 0.1 * std], 9))
    windows = x1.message.split(" times, in ")[1].split(" s")[0].split(", ")
    listed = set()
    for w in windows:
        a, _, b = w.partition("-")
        listed |= set(np.round(t[(t >= float(a) - 1e-9) & (t <= float(b or a) + 1e-9)], 9))
    assert listed == over if len(windows) < 4 or "more windows" not in x1.message else listed <= over
    print(f"\nMassSpringSystem x1: CS error estimate {estimate:.3g} at t = {t[j]:g} s, CS - ME {truth:.3g}, "
          f"std {float(cs['std'].sel(output='x1')[j]):.3g}; ME estimate max {float(me['numerical_error'].max()):.2g}")


STICKY = '''
[model]
fmu = "{fmu}"
stop = 1.0
output_interval = 0.1

[uncertain.slope]
variable = "p"
distribution = "uniform"
lower = -1.0
upper = 2.0

[outputs]
variables = ["x"]

[method]
name = "montecarlo"
runs = 12

[execution]
executor = "processes"
workers = 2
{extra}
'''


def test_reset_that_keeps_state_falls_back_to_fresh_instances(sticky_fmu, tmp_path):
    """Checked reset: the preflight sees reset() change the nominal run, every run then gets a fresh
    instance (so each equals its own direct FMPy run), the finding reaches the statistics, and a resume
    does not redo the preflight."""
    from fmuq import findings
    from fmuq.methods import analyze_results, get_method
    from fmuq.orchestrate import run_study
    from fmuq.preflight import FILE, read_preflight
    from fmuq.study import load_study
    path = tmp_path / "sticky.toml"
    path.write_text(STICKY.format(fmu=sticky_fmu, extra=""))
    study = load_study(path)
    plan = get_method("montecarlo").design(study)
    results = run_study(study, plan, progress=False, preflight=True)
    record = read_preflight(study.results_dir / FILE)
    assert record.reuse_requested == "reset" and record.reuse == "reinstantiate"
    grid = study.times
    for i, p in enumerate(results["slope"].values):
        fresh = fmpy.simulate_fmu(str(sticky_fmu), start_values={"p": float(p)}, output=["x"], stop_time=1.0,
                                  output_interval=0.1)["x"]
        assert np.array_equal(results["x"].values[i], fresh)
        np.testing.assert_allclose(fresh, 0.5 + p * grid, atol=1e-12)
    stats = analyze_results(results, study)
    reuse = [f for f in findings.load(stats.attrs) if f.check == "reuse"]
    assert len(reuse) == 1 and reuse[0].output == "x" and reuse[0].value > 0.1
    assert "reinstantiate" in reuse[0].line() and stats.attrs["instance_reuse"] == "reinstantiate"

    stamp = (study.results_dir / FILE).stat().st_mtime_ns
    again = run_study(study, plan, progress=False, preflight=True)      # resume: nothing to do, no preflight
    assert (study.results_dir / FILE).stat().st_mtime_ns == stamp
    assert np.array_equal(again["x"].values, results["x"].values)


def test_trusted_settings_skip_the_checks(dahlquist_fmu, tmp_path):
    """reuse = "reinstantiate" and check_numerics = false: no preflight run at all; an exactly integrated
    model passes the numerics check with a round-off estimate."""
    from fmuq import findings
    from fmuq.methods import analyze_results, get_method
    from fmuq.orchestrate import run_study
    from fmuq.preflight import FILE, read_preflight
    from fmuq.study import load_study
    text = STICKY.format(fmu=dahlquist_fmu, extra="").replace('variable = "p"', 'variable = "k"') \
        .replace("lower = -1.0", "lower = 0.5").replace('executor = "processes"', 'executor = "serial"') \
        .replace("runs = 12", "runs = 12\nquantiles = [0.5]")   # 12 runs bound the median, no 2.5 % quantile
    path = tmp_path / "exact.toml"
    path.write_text(text)
    study = load_study(path)
    stats = analyze_results(run_study(study, get_method("montecarlo").design(study), progress=False,
                                      preflight=True), study)
    record = read_preflight(study.results_dir / FILE)
    assert study.model.communication_step == pytest.approx(0.025)  # default stepSize 0.03 -> 0.1 / 4
    assert record.reuse == "reset" and record.setting == "communication_step"
    assert (record.base, record.refined) == pytest.approx((0.025, 0.0125))
    assert float(np.max(record.difference)) < 1e-14
    assert not findings.load(stats.attrs) and findings.verdict(stats.attrs).startswith("None.")

    path.write_text(text + 'reuse = "reinstantiate"\ncheck_numerics = false\n')
    study = load_study(path)
    run_study(study, get_method("montecarlo").design(study), progress=False, preflight=True, fresh=True)
    record = read_preflight(study.results_dir / FILE)
    assert record.checked == [] and record.nominal.size == 0


def test_study_keys_are_checked(dahlquist_fmu, mass_spring, tmp_path):
    import re
    from fmuq.study import StudyError, load_study
    path = tmp_path / "s.toml"
    text = STICKY.format(fmu=dahlquist_fmu, extra="").replace('variable = "p"', 'variable = "k"')
    for extra, message in (("communication_step = 0.03", "0.03 must divide output_interval 0.1 (e.g. 0.025)"),
                           ("communication_step = 0.2", "0.2 must divide output_interval 0.1")):
        path.write_text(text.replace("output_interval = 0.1", f"output_interval = 0.1\n{extra}"))
        with pytest.raises(StudyError, match=re.escape(f"[model] communication_step: {message}")):
            load_study(path)
    path.write_text(text + 'reuse = "sometimes"\n')
    with pytest.raises(StudyError, match=re.escape("[execution] reuse: 'sometimes' is not valid")):
        load_study(path)
    path.write_text(text + 'check_numerics = "yes"\n')
    with pytest.raises(StudyError, match=re.escape("[execution] check_numerics: must be true or false")):
        load_study(path)
    path.write_text(MSS.format(fmu=mass_spring, fmi_type="ModelExchange", extra="communication_step = 0.01"))
    with pytest.raises(StudyError, match=re.escape('communication_step: applies to fmi_type = "CoSimulation"')):
        load_study(path)
    path.write_text(text.replace("output_interval = 0.1", "output_interval = 0.1\ncommunication_step = 0.02"))
    assert load_study(path).runner_spec().communication_step == 0.02
