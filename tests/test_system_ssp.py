"""A system read from an SSP 1.0 package (`[model] ssp`): the OpenModelica ramp/add chain zipped with an SSD
written here gives the same runs as the equivalent [[model.components]] study and its closed form; FMPy's own
SSP reader (which validates against the SSP 1.0 XML schema) reads the same file; every unsupported or
malformed SSD is one line, exit 2."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import vendor_fmu
from fmuq.cli import main
from fmuq.methods import get_method
from fmuq.orchestrate import run_study
from fmuq.study import load_study
from fmuq.system.ssp import read_ssp

NS = ('xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
      'xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
      'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"')

R2_SSV = f'''<?xml version="1.0" encoding="UTF-8"?>
<ssv:ParameterSet {NS} version="1.0" name="r2">
  <ssv:Parameters>
    <ssv:Parameter name="ramp.startTime"><ssv:Real value="0.3" unit="s"/></ssv:Parameter>
  </ssv:Parameters>
</ssv:ParameterSet>
'''


def parameter_set(name: str, values: dict) -> str:
    rows = "".join(f'<ssv:Parameter name="{k}"><ssv:Real value="{v!r}"/></ssv:Parameter>' for k, v in values.items())
    return (f'<ssd:ParameterValues><ssv:ParameterSet version="1.0" name="{name}"><ssv:Parameters>{rows}'
            '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues>')


def ssd_text(elements: str | None = None, connections: str | None = None, system_extra: str = "",
             root_extra: str = "", version: str = "1.0") -> str:
    """The chain r1, r2 (ramps) -> add: r1 bound inline, r2 through a .ssv file, add.k2 on the system with a
    prefix (SSP: a system-level binding names 'element.variable')."""
    elements = elements if elements is not None else f'''
      <ssd:Component name="r1" type="application/x-fmu-sharedlibrary" source="resources/ramp.fmu">
        <ssd:Connectors><ssd:Connector name="out" kind="output"><ssc:Real/></ssd:Connector></ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding>{parameter_set("r1", {"ramp.height": 2.0, "ramp.duration": 0.5})}
        </ssd:ParameterBinding></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="r2" source="resources/ramp.fmu">
        <ssd:Connectors><ssd:Connector name="out" kind="output"><ssc:Real/></ssd:Connector></ssd:Connectors>
        <ssd:ParameterBindings><ssd:ParameterBinding source="resources/r2.ssv"/></ssd:ParameterBindings>
      </ssd:Component>
      <ssd:Component name="add" source="resources/add.fmu">
        <ssd:Connectors>
          <ssd:Connector name="u1" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="u2" kind="input"><ssc:Real/></ssd:Connector>
          <ssd:Connector name="y" kind="output"><ssc:Real/></ssd:Connector>
        </ssd:Connectors>
      </ssd:Component>'''
    connections = connections if connections is not None else '''
      <ssd:Connection startElement="r1" startConnector="out" endElement="add" endConnector="u1"/>
      <ssd:Connection startElement="r2" startConnector="out" endElement="add" endConnector="u2"/>'''
    return f'''<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription {NS} version="{version}" name="chain">
  <ssd:System name="chain">
    <ssd:ParameterBindings><ssd:ParameterBinding prefix="add.">{parameter_set("sys", {"add.k2": 3.0})}
    </ssd:ParameterBinding></ssd:ParameterBindings>
    <ssd:Elements>{elements}
    </ssd:Elements>
    <ssd:Connections>{connections}
    </ssd:Connections>{system_extra}
  </ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="1"/>{root_extra}
</ssd:SystemStructureDescription>
'''


def write_ssp(path: Path, vendor: dict, ssd: str, ssv: str = R2_SSV) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as package:
        package.writestr("SystemStructure.ssd", ssd)
        package.writestr("resources/r2.ssv", ssv)
        for name in ("ramp", "add"):
            package.write(vendor[name], f"resources/{name}.fmu")
    return path


@pytest.fixture(scope="module")
def vendor(vendor_dir) -> dict[str, Path]:
    return {name: vendor_fmu(name, vendor_dir) for name in ("ramp", "add")}


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("FMUQ_CACHE", str(tmp_path / "cache"))  # FMUs unpacked from a .ssp land here
    return tmp_path / "cache"


REST = '''
communication_step = 0.05
master = "{master}"
output_interval = 0.1

[uncertain.height]
variable = "r2.ramp.height"
distribution = "uniform"
lower = 0.5
upper = 1.5

[outputs]
variables = ["add.y", "r2.out"]

[method]
name = "collocation"
order = 2
points = 5
nominal = false
'''


def toml_equivalent(vendor, master: str) -> str:
    comp = '\n[[model.components]]\nname = "{}"\nfmu = "{}"\nparameters = {}\n'
    conn = '\n[[model.connections]]\nfrom = "{}"\nto = "{}"\n'
    rest = REST.format(master=master)
    model, tail = rest.split("\n[uncertain", 1)
    return ("[model]\nstop = 1.0" + model +
            comp.format("r1", vendor["ramp"], '{ "ramp.height" = 2.0, "ramp.duration" = 0.5 }') +
            comp.format("r2", vendor["ramp"], '{ "ramp.startTime" = 0.3 }') +
            comp.format("add", vendor["add"], '{ "add.k2" = 3.0 }') +
            conn.format("r1.out", "add.u1") + conn.format("r2.out", "add.u2") + "\n[uncertain" + tail)


def ramp(t, height=1.0, duration=1.0, start=0.0):
    return height * np.clip((t - start) / duration, 0.0, 1.0)


def run(path: Path, executor: str = "serial"):
    study = load_study(path)
    plan = get_method("collocation").design(study)
    results = run_study(study, plan, progress=False, executor=executor, workers=2)
    assert list(results.status.values) == ["ok"] * 5
    return study, results


@pytest.mark.parametrize("master", ["jacobi", "gauss-seidel"])
def test_ssp_equals_toml_system_and_closed_form(vendor, tmp_path, master):
    write_ssp(tmp_path / "chain.ssp", vendor, ssd_text())
    (tmp_path / "ssp.toml").write_text('[model]\nssp = "chain.ssp"' + REST.format(master=master))
    (tmp_path / "toml.toml").write_text(toml_equivalent(vendor, master))
    # worker processes load the FMUs unpacked from the package (gauss-seidel) as the serial executor does
    ssp_study, from_ssp = run(tmp_path / "ssp.toml", "processes" if master == "gauss-seidel" else "serial")
    toml_study, from_toml = run(tmp_path / "toml.toml")
    a, b = ssp_study.model.system, toml_study.model.system
    assert [(c.name, c.parameters) for c in a.components] == [(c.name, c.parameters) for c in b.components]
    assert (a.start, a.stop) == (0.0, 1.0)  # stop from the SSD's DefaultExperiment
    for name in ("add.y", "r2.out", "height"):
        np.testing.assert_array_equal(from_ssp[name].values, from_toml[name].values)
    grid = np.linspace(0.0, 1.0, 11)
    for run_index in range(5):
        height = float(from_ssp["height"].values[run_index])
        exact = ramp(grid, 2.0, 0.5) + 3.0 * ramp(grid, height, start=0.3)
        np.testing.assert_allclose(from_ssp["add.y"].values[run_index], exact, rtol=0, atol=1e-12)


def test_bare_ssd_next_to_its_fmus(vendor, tmp_path, cache):
    (tmp_path / "resources").mkdir()
    for name in ("ramp", "add"):
        (tmp_path / "resources" / f"{name}.fmu").write_bytes(vendor[name].read_bytes())
    (tmp_path / "resources" / "r2.ssv").write_text(R2_SSV)
    (tmp_path / "chain.ssd").write_text(ssd_text())
    (tmp_path / "s.toml").write_text('[model]\nssp = "chain.ssd"' + REST.format(master="jacobi"))
    study, results = run(tmp_path / "s.toml")
    assert study.model.system.fmu_paths == [tmp_path / "resources" / "ramp.fmu", tmp_path / "resources" / "add.fmu"]
    assert not cache.exists()  # nothing unpacked: the FMUs are used where they are
    grid = np.linspace(0.0, 1.0, 11)
    height = results["height"].values[:, None]
    np.testing.assert_allclose(results["add.y"].values, ramp(grid, 2.0, 0.5) + 3.0 * ramp(grid, height, start=0.3),
                               atol=1e-12)
    digest = study.digest
    (tmp_path / "resources" / "r2.ssv").write_text(R2_SSV.replace('"0.3"', '"0.4"'))
    assert load_study(tmp_path / "s.toml").digest != digest  # the .ssv file changes the runs: resume refuses


def test_fmus_unpacked_once_by_content(vendor, tmp_path, cache):
    path = write_ssp(tmp_path / "chain.ssp", vendor, ssd_text())
    first = read_ssp(path)
    paths = [c.fmu for c in first.components]
    assert paths[0] == paths[1] and paths[0].read_bytes() == vendor["ramp"].read_bytes()
    assert paths[0].parent.parent == cache / "ssp"
    stamp = paths[0].stat().st_mtime_ns
    again = read_ssp(write_ssp(tmp_path / "copy.ssp", vendor, ssd_text()))
    assert [c.fmu for c in again.components] == paths and paths[0].stat().st_mtime_ns == stamp
    assert sorted(p.name for p in (cache / "ssp").iterdir() if p.name.startswith(".")) == []


def test_fmpy_reads_the_same_package(vendor, tmp_path):
    """Peer check: FMPy's SSP reader validates the SSD against the SSP 1.0 schema and finds what we found."""
    from fmpy.ssp.ssd import read_ssd

    path = write_ssp(tmp_path / "chain.ssp", vendor, ssd_text())
    peer = read_ssd(str(path), validate=True)
    ours = read_ssp(path)
    assert [(e.name, Path(e.source).name) for e in peer.system.elements] == \
        [(c.name, c.fmu.name) for c in ours.components]
    peer_connections = [(f"{c.startElement}.{c.startConnector}", f"{c.endElement}.{c.endConnector}")
                        for c in peer.system.connections]
    assert peer_connections == [(c.source, c.target) for c in ours.connections]
    bound = {e.name: {p.name: float(p.value) for b in e.parameterBindings for s in b.parameterValues
                      for p in s.parameters} for e in peer.system.elements}
    system = {b.prefix + p.name: float(p.value) for b in peer.system.parameterBindings for s in b.parameterValues
              for p in s.parameters}
    for name, value in system.items():
        comp, _, var = name.partition(".")
        bound[comp][var] = value
    assert bound == {c.name: c.parameters for c in ours.components}


def _element(text: str) -> dict:
    return {"elements": text}


FMU = 'source="resources/ramp.fmu"'
MALFORMED = {
    "nested system": (_element('<ssd:System name="sub"><ssd:Elements/></ssd:System>'),
                      '<ssd:System name="sub">: a nested system is not supported'),
    "signal dictionary": ({"system_extra": '<ssd:SignalDictionaries><ssd:SignalDictionary name="d"/>'
                                           '</ssd:SignalDictionaries>'}, "signal dictionaries are not supported"),
    "signal dictionary reference": (_element('<ssd:SignalDictionaryReference name="s" dictionary="d"/>'),
                                    "a signal dictionary reference is not supported"),
    "parameter mapping": (_element(f'<ssd:Component name="r1" {FMU}><ssd:ParameterBindings><ssd:ParameterBinding>'
                                   '<ssd:ParameterMapping source="m.ssm"/></ssd:ParameterBinding>'
                                   '</ssd:ParameterBindings></ssd:Component>'), "parameter mappings are not supported"),
    "non-FMU component": (_element('<ssd:Component name="inner" type="application/x-ssp-package" '
                                   'source="resources/inner.ssp"/>'), "component type 'application/x-ssp-package'"),
    "model exchange only": (_element(f'<ssd:Component name="r1" {FMU} implementation="ModelExchange"/>'),
                            "implementation='ModelExchange' is not supported"),
    "linear transformation": ({"connections": '<ssd:Connection startElement="r1" startConnector="out" '
                                              'endElement="add" endConnector="u1"><ssc:LinearTransformation '
                                              'factor="2"/></ssd:Connection>'}, "<ssc:LinearTransformation> on a connection"),
    "system connector": ({"connections": '<ssd:Connection startConnector="x" endElement="add" endConnector="u1"/>'},
                         "a connection to a connector of the system itself"),
    "SSP 2.0": ({"version": "2.0"}, "fmuq reads SSP 1.0"),
    "source not in package": (_element('<ssd:Component name="r1" source="resources/missing.fmu"/>'),
                              "source 'resources/missing.fmu' is not in chain.ssp"),
    "enumeration value": (_element(f'<ssd:Component name="r1" {FMU}><ssd:ParameterBindings><ssd:ParameterBinding>'
                                   '<ssd:ParameterValues><ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>'
                                   '<ssv:Parameter name="ramp.height"><ssv:Enumeration value="a"/></ssv:Parameter>'
                                   '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues>'
                                   '</ssd:ParameterBinding></ssd:ParameterBindings></ssd:Component>'),
                          "ssv:Enumeration values are not supported"),
    "not well-formed": ({"root_extra": "<ssd:Oops>"}, "the SSD is not well-formed XML"),
    "unknown connector": ({"connections": '<ssd:Connection startElement="r1" startConnector="outt" '
                                          'endElement="add" endConnector="u1"/>'},
                          "ssd:Connection[0] (r1.outt -> add.u1) from: component 'r1' has no variable 'outt'"),
    "connector kind": ({"elements": ssd_text().split("<ssd:Elements>")[1].split("</ssd:Elements>")[0]
                        .replace('name="y" kind="output"', 'name="y" kind="input"')},
                       "connector 'add.y' has kind 'input' but the FMU variable has causality 'output'"),
    "unit mismatch": ({"ssv": R2_SSV.replace('unit="s"', 'unit="ms"')},
                      "parameter 'r2.ramp.startTime' is given in 'ms' but the FMU variable is in 's'"),
    "unknown parameter": ({"ssv": R2_SSV.replace("ramp.startTime", "ramp.startTim")},
                          "variable 'ramp.startTim' is not in ramp.fmu; did you mean 'ramp.startTime'?"),
    "value of the wrong type": ({"ssv": R2_SSV.replace('<ssv:Real value="0.3" unit="s"/>', '<ssv:String value="0.3"/>')},
                                "variable 'ramp.startTime' cannot be set: it is Real; got '0.3' (use a number)"),
    "no ssd in package": ({"no_ssd": True}, "no SystemStructure.ssd at the package root"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_ssd_is_one_line_exit_2(vendor, tmp_path, capsys, case):
    pieces, expected = MALFORMED[case]
    pieces = dict(pieces)
    ssv, no_ssd = pieces.pop("ssv", None), pieces.pop("no_ssd", False)
    path = write_ssp(tmp_path / "chain.ssp", vendor, ssd_text(**pieces), ssv or R2_SSV)
    if no_ssd:
        with zipfile.ZipFile(tmp_path / "chain.ssp", "w") as package:
            package.write(vendor["ramp"], "resources/ramp.fmu")
    study = tmp_path / "bad.toml"
    study.write_text('[model]\nssp = "chain.ssp"' + REST.format(master="jacobi"))
    code = main(["validate", str(study)])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and str(study) in err and expected in err, err
    assert "Traceback" not in err and path.exists()


def test_ssp_and_components_together_refused(vendor, tmp_path):
    write_ssp(tmp_path / "chain.ssp", vendor, ssd_text())
    text = toml_equivalent(vendor, "jacobi").replace("[model]\n", '[model]\nssp = "chain.ssp"\n', 1)
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(ValueError, match=r"\[model\] ssp: a system is either"):
        load_study(tmp_path / "s.toml")


def test_reference_system_ssd_equals_its_toml_study(reference_fmus, tmp_path):
    """studies/system_pendulum_actuator_ssp.toml (+ .ssd) and system_pendulum_actuator.toml name one system,
    checked against the real Pendulum and Actuator FMUs (laid out as ../fmus/build, as the studies expect)."""
    studies = Path(__file__).resolve().parents[1] / "studies"
    (tmp_path / "studies").mkdir()
    (tmp_path / "fmus").mkdir()
    (tmp_path / "fmus" / "build").symlink_to(reference_fmus, target_is_directory=True)
    for name in ("system_pendulum_actuator.toml", "system_pendulum_actuator_ssp.toml", "system_pendulum_actuator.ssd"):
        (tmp_path / "studies" / name).write_text((studies / name).read_text())
    ssp = load_study(tmp_path / "studies" / "system_pendulum_actuator_ssp.toml")
    toml = load_study(tmp_path / "studies" / "system_pendulum_actuator.toml")
    a, b = ssp.runner_spec(), toml.runner_spec()
    assert a.described_in == "system_pendulum_actuator.ssd" and b.described_in == ""
    a.described_in = ""
    assert a == b
    assert [u.variable for u in ssp.uncertain] == [u.variable for u in toml.uncertain]
