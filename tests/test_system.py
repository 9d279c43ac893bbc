"""Systems of FMUs: the vendor-only system (OpenModelica ramp + add) against its closed form, against
FMPy's own C master (the container FMU) where that applies, the runner contract, and every malformed
system refused with one line."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import vendor_fmu
from fmuq.fmu import RunTask
from fmuq.system import (Component, Connection, SystemDefinitionError, SystemRunner, SystemSpec,
                         check_system)


@pytest.fixture(scope="module")
def vendor(vendor_dir) -> dict[str, Path]:
    return {name: vendor_fmu(name, vendor_dir) for name in ("ramp", "add")}


def ramp(t, height=1.0, duration=1.0, offset=0.0, start=0.0):
    """Modelica.Blocks.Sources.Ramp."""
    return offset + height * np.clip((t - start) / duration, 0.0, 1.0)


def chain(vendor, master="gauss-seidel", step=0.05, **kw) -> SystemSpec:
    return SystemSpec(
        components=[Component("r1", vendor["ramp"], {"ramp.height": 2.0, "ramp.duration": 0.5}),
                    Component("r2", vendor["ramp"], {"ramp.startTime": 0.3}),
                    Component("add", vendor["add"], {"add.k2": 3.0})],
        connections=[Connection("r1.out", "add.u1"), Connection("r2.out", "add.u2")],
        start=0.0, stop=1.0, output_interval=0.1, communication_step=step,
        outputs=["add.y", "r1.out", "r2.out"], master=master, **kw)


@pytest.mark.parametrize("master", ["jacobi", "gauss-seidel"])
def test_vendor_system_equals_closed_form(vendor, master):
    grid = np.linspace(0.0, 1.0, 11)
    with SystemRunner(chain(vendor, master)) as runner:
        for index, height in enumerate((0.5, 1.5)):  # the second run reuses the instances (reset)
            result = runner.run(RunTask(index, {"r2.ramp.height": height, "add.add.k1": 1.0 + index}))
            assert result.status == "ok", result.message
            exact = (1.0 + index) * ramp(grid, 2.0, 0.5) + 3.0 * ramp(grid, height, start=0.3)
            np.testing.assert_allclose(result.outputs["add.y"], exact, rtol=0, atol=1e-12)
            np.testing.assert_allclose(result.outputs["r2.out"], ramp(grid, height, start=0.3), atol=1e-12)


def test_vendor_system_input_table_reaches_an_unconnected_input(vendor):
    spec = chain(vendor, connections=None) if False else chain(vendor)
    spec.connections = [Connection("r1.out", "add.u1")]  # add.u2 now from a table
    t = np.array([0.0, 1.0])
    with SystemRunner(spec) as runner:
        result = runner.run(RunTask(0, {}, {"add.u2": (t, 10.0 * t)}))
    grid = np.linspace(0.0, 1.0, 11)
    # an input table is held over each communication step from its value at the step's start (like FMPy)
    held = 10.0 * np.maximum(grid - 0.05, 0.0)
    np.testing.assert_allclose(result.outputs["add.y"], ramp(grid, 2.0, 0.5) + 3.0 * held, atol=1e-12)


def _container(vendor, folder: Path, step: float) -> Path:
    """The same chain as FMPy's container FMU (its C master: Jacobi, zero-order hold)."""
    from fmpy import read_model_description
    from fmpy.container_fmu import cli
    from fmpy.container_fmu.config import Component as CComponent, Configuration, Connection as CConnection
    from fmpy.model_description import CoSimulation, DefaultExperiment, ModelDescription, ModelVariable

    mds = {n: read_model_description(str(vendor[n])) for n in ("ramp", "add")}
    comps = [CComponent("r1", vendor["ramp"], mds["ramp"]), CComponent("add", vendor["add"], mds["add"])]
    rv = {v.name: v for v in mds["ramp"].modelVariables}
    av = {v.name: v for v in mds["add"].modelVariables}
    md = ModelDescription(fmiVersion="2.0", modelName="Chain", instantiationToken="{6b1f0a1e-9c1d-4f3c-a0b2-0c3d5e7f9a11}")
    md.coSimulation = CoSimulation(modelIdentifier="container_fmu", fixedInternalStepSize=step)
    md.defaultExperiment = DefaultExperiment(startTime="0", stopTime="1")
    time_var = ModelVariable(name="time", type="Real", causality="independent", variability="continuous")
    y = ModelVariable(name="y", type="Real", causality="output", variability="continuous", initial="calculated")
    u2 = ModelVariable(name="u2", type="Real", causality="input", variability="continuous", start="0.25")
    md.modelVariables = [time_var, y, u2]  # FMPy 0.3.32's container expects value reference 0 = time
    for i, v in enumerate(md.modelVariables):
        v.valueReference = i
    config = Configuration(parallelDoStep=False, modelDescription=md, components=comps,
                           connections=[CConnection(comps[0], [rv["out"]], comps[1], [av["u1"]])],
                           variableMappings={y: [(comps[1], av["y"])], u2: [(comps[1], av["u2"])]})
    original = cli.write_configuration

    def write(configuration, filename):  # FMPy 0.3.32 writes connection types as "Real" (its parser wants Float64)
        original(configuration, filename)
        data = json.loads(Path(filename).read_text())
        for c in data["connections"]:
            c["variableType"] = {"Real": "Float64", "Integer": "Int32"}.get(c["variableType"], c["variableType"])
        Path(filename).write_text(json.dumps(data))

    cli.write_configuration = write
    try:
        (folder / "unzip").mkdir()
        cli.create_container_fmu(config, folder / "unzip", folder / "Chain.fmu")
    finally:
        cli.write_configuration = original
    return folder / "Chain.fmu"


def test_jacobi_equals_fmpys_container_master(vendor, tmp_path):
    from fmpy import simulate_fmu

    fmu = _container(vendor, tmp_path, 0.05)
    theirs = simulate_fmu(str(fmu), stop_time=1.0, output_interval=0.1, output=["y"])
    spec = SystemSpec(components=[Component("r1", vendor["ramp"]), Component("add", vendor["add"])],
                      connections=[Connection("r1.out", "add.u1")], start=0.0, stop=1.0, output_interval=0.1,
                      communication_step=0.05, outputs=["add.y"], master="jacobi",
                      parameters={"add.u2": 0.25})
    with SystemRunner(spec) as runner:
        ours = runner.run(RunTask(0, {})).outputs["add.y"]
    np.testing.assert_allclose(theirs["y"], np.linspace(0, 1, 11) + 0.25, atol=1e-12)  # the closed form
    np.testing.assert_array_equal(ours, theirs["y"])


def test_component_error_is_a_failed_run_and_taints(reference_fmus, vendor):
    spec = SystemSpec(components=[Component("actuator", reference_fmus / "Actuator.fmu"),
                                  Component("add", vendor["add"])],
                      connections=[Connection("actuator.f_act", "add.u1")], start=0.0, stop=0.2,
                      output_interval=0.1, communication_step=0.01, outputs=["add.y"])
    with SystemRunner(spec) as runner:
        bad = runner.run(RunTask(0, {"actuator.A": -1.0}))  # the actuator refuses a negative area
        good = runner.run(RunTask(1, {}))
    assert bad.status == "failed" and "component 'actuator'" in bad.message and bad.outputs is None
    assert runner.tainted
    assert good.status == "ok", good.message
    assert good.outputs["add.y"][0] == pytest.approx(-1e-3 * 57851.6)  # f_act = -A p0


def test_unknown_task_variable_fails_the_run_only(vendor):
    with SystemRunner(chain(vendor)) as runner:
        result = runner.run(RunTask(3, {"r3.ramp.height": 1.0}))
    assert result.status == "failed" and "r3.ramp.height" in result.message


def _no_start(vendor, folder: Path) -> Path:
    """add.fmu with the start value of u2 removed (an input that needs a value from the system)."""
    out = folder / "add_nostart.fmu"
    with zipfile.ZipFile(vendor["add"]) as zin, zipfile.ZipFile(out, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == "modelDescription.xml":
                text = data.decode()
                head, tail = text.split('name="u2"', 1)
                tail = tail.replace('<Real start="0.0"/>', "<Real/>", 1)
                data = (head + 'name="u2"' + tail).encode()
            zout.writestr(info, data)
    return out


MALFORMED = {
    "from an input": ([("add.u1", "add2.u1")], {}, "causality 'input'; a connection starts at an output"),
    "to an output": ([("ramp.out", "add.y")], {}, "causality 'output'; a connection ends at an input"),
    "to a parameter": ([("ramp.out", "add.add.k1")], {}, "causality 'parameter'"),
    "unknown component": ([("ramb.out", "add.u1")], {}, "unknown component 'ramb' in 'ramb.out'; did you mean 'ramp'"),
    "unknown variable": ([("ramp.outt", "add.u1")], {}, "no variable 'outt'; did you mean 'out'"),
    "not dotted": ([("out", "add.u1")], {}, "must be 'component.variable'"),
    "fed twice": ([("ramp.out", "add.u1"), ("add2.y", "add.u1")], {}, "already fed by 'ramp.out'"),
    "self loop": ([("add.y", "add.u1")], {}, "connects a component to itself"),
    "algebraic loop": ([("add.y", "add2.u1"), ("add2.y", "add.u1")], {}, "algebraic loop"),
    "connected and set": ([("ramp.out", "add.u1")], {"add.u1": 1.0}, "'add.u1' is fed by the connection"),
    "bad master": ([], {"master": "jacobbi"}, "did you mean 'jacobi'"),
    "step not dividing": ([], {"communication_step": 0.03}, "must divide output_interval"),
    "no start value": ([], {"nostart": True}, "input 'nostart.u2' is neither connected nor given a value"),
    "duplicate name": ([], {"duplicate": True}, "is used twice"),
    "dotted name": ([], {"dotted": True}, "name must be an identifier without dots"),
    "unknown parameter": ([], {"badparam": True}, "did you mean 'ramp.height'"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_system_is_one_line(vendor, tmp_path, case):
    connections, extra, expected = MALFORMED[case]
    components = [Component("ramp", vendor["ramp"]), Component("add", vendor["add"]),
                  Component("add2", vendor["add"])]
    if extra.get("nostart"):
        components.append(Component("nostart", _no_start(vendor, tmp_path)))
    if extra.get("duplicate"):
        components.append(Component("add", vendor["add"]))
    if extra.get("dotted"):
        components.append(Component("a.b", vendor["add"]))
    if extra.get("badparam"):
        components[0] = Component("ramp", vendor["ramp"], {"ramp.heigth": 2.0})
    spec = SystemSpec(components=components, connections=[Connection(a, b) for a, b in connections],
                      start=0.0, stop=1.0, output_interval=0.1,
                      communication_step=extra.get("communication_step", 0.05), outputs=["add.y"],
                      master=extra.get("master", "jacobi"),
                      parameters={k: v for k, v in extra.items() if "." in k})
    with pytest.raises(SystemDefinitionError) as err:
        check_system(spec)
    message = str(err.value)
    assert "\n" not in message and expected in message, message


def test_unit_and_type_mismatches_are_refused(reference_fmus, vendor):
    base = dict(start=0.0, stop=1.0, output_interval=0.1, communication_step=0.01, outputs=["pendulum.phi1"])
    comps = [Component("actuator", reference_fmus / "Actuator.fmu"),
             Component("pendulum", reference_fmus / "Pendulum.fmu", {"mode": 1}),
             Component("add", vendor["add"])]
    unit = SystemSpec(components=comps, connections=[Connection("pendulum.x1", "actuator.phi1")], **base)
    with pytest.raises(SystemDefinitionError, match="unit mismatch: 'pendulum.x1' is in 'm', 'actuator.phi1' in 'rad'"):
        check_system(unit)
    kind = SystemSpec(components=comps, connections=[Connection("actuator.saturated", "add.u1")], **base)
    with pytest.raises(SystemDefinitionError, match="type mismatch: 'actuator.saturated' is Boolean, 'add.u1' is Real"):
        check_system(kind)


def test_reinstantiate_gives_the_same_runs(vendor):
    """reuse = "reinstantiate" (what fmuq.preflight picks when reset() does not restore an FMU)."""
    spec = chain(vendor)
    spec.reuse = "reinstantiate"
    with SystemRunner(chain(vendor)) as reset, SystemRunner(spec) as fresh:
        for index in range(2):
            task = RunTask(index, {"r2.ramp.height": 0.5 + index})
            a, b = reset.run(task), fresh.run(task)
            assert b.status == "ok", b.message
            np.testing.assert_array_equal(a.outputs["add.y"], b.outputs["add.y"])
