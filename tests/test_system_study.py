"""A study that names a system of FMUs: [[model.components]] + [[model.connections]] through load_study,
the orchestrator (processes executor, resume) and the CLI; every malformed system file is one line, exit 2."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import vendor_fmu
from fmuq.cli import main
from fmuq.methods import get_method
from fmuq.orchestrate import run_study
from fmuq.study import load_study


@pytest.fixture(scope="module")
def vendor(vendor_dir) -> dict[str, Path]:
    return {name: vendor_fmu(name, vendor_dir) for name in ("ramp", "add")}


def study_text(vendor, model_extra: str = "", components: str | None = None, connections: str | None = None,
               rest: str | None = None) -> str:
    components = components if components is not None else f'''
[[model.components]]
name = "r1"
fmu = "{vendor['ramp']}"
parameters = {{ "ramp.duration" = 0.5 }}

[[model.components]]
name = "add"
fmu = "{vendor['add']}"
'''
    connections = connections if connections is not None else '''
[[model.connections]]
from = "r1.out"
to = "add.u1"
'''
    rest = rest if rest is not None else '''
[parameters]
"add.add.k2" = 3.0

[uncertain.height]
variable = "r1.ramp.height"
distribution = "uniform"
lower = 1.0
upper = 3.0

[inputs."add.u2"]
time = [0.0, 1.0]
values = [0.0, 1.0]

[outputs]
variables = ["add.y", "r1.out"]
'''
    return f'''
[model]
stop = 1.0
output_interval = 0.1
communication_step = 0.05
master = "jacobi"
{model_extra}
{components}
{connections}
{rest}
[method]
name = "collocation"
order = 1
points = 4
nominal = false

[execution]
workers = 2
'''


def test_system_study_runs_and_resumes(vendor, tmp_path):
    path = tmp_path / "vendor_system.toml"
    path.write_text(study_text(vendor))
    study = load_study(path)
    plan = get_method("collocation").design(study)
    results = run_study(study, plan, progress=False, executor="processes", workers=2)
    assert list(results.status.values) == ["ok"] * 4
    grid = np.linspace(0.0, 1.0, 11)
    held = np.maximum(grid - 0.05, 0.0)  # the table u2(t) = t, held from the start of each step
    for run in range(4):
        height = float(results["height"].values[run])
        exact = height * np.clip(grid / 0.5, 0, 1) + 3.0 * held
        np.testing.assert_allclose(results["add.y"].values[run], exact, atol=1e-12)
    stats = get_method("collocation").analyze(results, study)
    assert float(stats["mean"].sel(output="add.y")[-1]) == pytest.approx(2.0 + 3 * 0.95, abs=1e-12)
    assert float(stats["std"].sel(output="add.y")[-1]) == pytest.approx(2.0 / np.sqrt(12.0), abs=1e-12)
    timings: dict = {}
    run_study(load_study(path), plan, progress=False, executor="serial", timings=timings)
    assert timings["runs"] == 0  # resumed: nothing recomputed


def _comp(name, fmu, params=""):
    return f'\n[[model.components]]\nname = "{name}"\nfmu = "{fmu}"\n{params}\n'


def _conn(a, b):
    return f'\n[[model.connections]]\nfrom = "{a}"\nto = "{b}"\n'


MALFORMED = {
    "unknown component": ({"connections": _conn("ramb.out", "add.u1")}, "unknown component 'ramb'"),
    "from an input": ({"connections": _conn("add.u2", "r1.out")}, "a connection starts at an output"),
    "algebraic loop": ({"components": "ADD2", "connections": _conn("add.y", "add2.u1") + _conn("add2.y", "add.u1")},
                       "algebraic loop"),
    "bad master": ({"model_extra": 'extrapolation = "cubic"'}, "valid: constant, linear"),
    "missing step": ({"model_extra": "DROPSTEP"}, "missing key 'communication_step'"),
    "component without fmu": ({"components": '\n[[model.components]]\nname = "r1"\n'}, "missing key 'fmu'"),
    "component key typo": ({"components": "TYPO"}, "unknown key 'paramters'; did you mean 'parameters'?"),
    "connected input uncertain": ({"rest": "UNCERTAIN_CONNECTED"}, "'add.u1' is fed by the connection"),
    "unknown output": ({"rest": "BAD_OUTPUT"}, "variable 'add.yy' is not in the system; closest: 'add.y'"),
    "step not dividing": ({"model_extra": "STEP03"}, "must divide output_interval"),
    "duplicate component": ({"components": "DUP"}, "is used twice"),
    "unknown component parameter": ({"components": "BADPARAM"}, "did you mean 'ramp.height'"),
    "missing fmu file": ({"components": "NOFILE"}, "FMU file not found"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_system_study_is_one_line_exit_2(vendor, tmp_path, capsys, case):
    pieces, expected = MALFORMED[case]
    pieces = dict(pieces)
    base = _comp("r1", vendor["ramp"]) + _comp("add", vendor["add"])
    special = {
        "ADD2": base + _comp("add2", vendor["add"]),
        "TYPO": base.replace('name = "r1"', 'name = "r1"\nparamters = { "ramp.height" = 2.0 }'),
        "DUP": base + _comp("add", vendor["add"]),
        "BADPARAM": _comp("r1", vendor["ramp"], 'parameters = { "ramp.heigth" = 2.0 }') + _comp("add", vendor["add"]),
        "NOFILE": base + _comp("r2", tmp_path / "missing.fmu"),
        "UNCERTAIN_CONNECTED": '[uncertain.u]\nvariable = "add.u1"\ndistribution = "uniform"\nlower = 0.0\n'
                               'upper = 1.0\n\n[outputs]\nvariables = ["add.y"]\n',
        "BAD_OUTPUT": '[uncertain.height]\nvariable = "r1.ramp.height"\ndistribution = "uniform"\nlower = 1.0\nupper = 3.0\n\n[outputs]\nvariables = ["add.yy"]\n',
        "STEP03": "",
        "DROPSTEP": "",
    }
    for key, value in list(pieces.items()):
        pieces[key] = special.get(value, value)
    text = study_text(vendor, **pieces)
    if case == "missing step":
        text = text.replace("communication_step = 0.05\n", "")
    if case == "step not dividing":
        text = text.replace("communication_step = 0.05", "communication_step = 0.03")
    path = tmp_path / "bad.toml"
    path.write_text(text)
    code = main(["validate", str(path)])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and str(path) in err and expected in err, err


def test_input_without_start_value_set_by_a_table_runs(vendor, tmp_path):
    """An input with no start value is fine when [inputs] gives it a table; without one it is refused."""
    from test_system import _no_start

    nostart = _no_start(vendor, tmp_path)
    components = _comp("r1", vendor["ramp"], 'parameters = { "ramp.duration" = 0.5 }') + _comp("add", nostart)
    unc = '[uncertain.height]\nvariable = "r1.ramp.height"\ndistribution = "uniform"\nlower = 1.0\nupper = 3.0\n\n'
    rest = unc + '[inputs."add.u2"]\ntime = [0.0, 1.0]\nvalues = [0.0, 1.0]\n\n[outputs]\nvariables = ["add.y"]\n'
    path = tmp_path / "nostart.toml"
    path.write_text(study_text(vendor, components=components, rest=rest))
    study = load_study(path)
    from fmuq.fmu import RunTask
    from fmuq.system import SystemRunner

    inputs = study.realise(np.zeros(1))  # the germ mean: height 2
    with SystemRunner(study.runner_spec()) as runner:
        result = runner.run(RunTask(0, dict(inputs.parameters), dict(inputs.inputs)))
    assert result.status == "ok", result.message
    grid = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(result.outputs["add.y"], 2 * np.clip(grid / 0.5, 0, 1) + np.maximum(grid - 0.05, 0),
                               atol=1e-12)
    path.write_text(study_text(vendor, components=components, rest=unc + '[outputs]\nvariables = ["add.y"]\n'))
    with pytest.raises(ValueError, match="input 'add.u2' is neither connected nor given a value"):
        load_study(path)
