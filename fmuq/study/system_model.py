"""[model] as a system of FMUs: [[model.components]] + [[model.connections]], or `ssp = "x.ssp"` (an SSP 1.0
package or a bare .ssd, read by fmuq.system.ssp), with communication_step and master.

The system's own checks (causality, types, units, loops, unconnected inputs) are fmuq.system's; this
module reads the TOML (or the SSD) into one SystemSpec, so both forms share validation and master, and
turns a SystemDefinitionError into a StudyError naming the file. Variables of a system are
"component.variable" in [parameters], [uncertain], [inputs], [outputs].
"""

from __future__ import annotations

from pathlib import Path

from fmuq.study.reader import Reader, flatten
from fmuq.study.schema import ModelSpec, StudyError
from fmuq.system import (EXTRAPOLATIONS, MASTERS, Component, Connection, SystemDefinitionError, SystemInfo,
                         SystemSpec, check_system)
from fmuq.system.ssp import SspSystem, check_against, read_ssp
from fmuq.system.validate import check_inputs

MASTER_KEYS = {"communication_step", "master", "extrapolation", "start", "stop", "output_interval"}
SYSTEM_MODEL_KEYS = {"components", "connections"} | MASTER_KEYS
SSP_MODEL_KEYS = {"ssp"} | MASTER_KEYS
COMPONENT_KEYS = {"name", "fmu", "parameters"}
CONNECTION_KEYS = {"from", "to"}


def is_system(t: dict) -> bool:
    return "components" in t or "ssp" in t


def _tables(r: Reader, value, array: str, allowed, required: tuple[str, ...], hint: str, empty_ok: bool):
    """(where, table) for each table of [[model.<array>]], its keys checked (allowed, required)."""
    if not isinstance(value, list) or not (value or empty_ok) or not all(isinstance(c, dict) for c in value):
        raise r.fail(f"[model] {array}", f"must be an array of tables [[model.{array}]] with {', '.join(required)}")
    for k, t in enumerate(value):
        where = f"[[model.{array}]] #{k + 1}"
        r.keys(where, t, allowed)
        for key in required:
            if key not in t:
                raise r.fail(where, f"missing key {key!r}{hint}")
        yield where, t


def _components(r: Reader, value) -> list[Component]:
    out = []
    for where, t in _tables(r, value, "components", COMPONENT_KEYS, ("name", "fmu"), "", empty_ok=False):
        name = r.string(f"{where} name", t["name"])
        params = flatten(r.table(f"{where} parameters", t.get("parameters", {})), lambda v: False)
        for pname, pvalue in params.items():
            if isinstance(pvalue, (dict, list)):
                raise r.fail(f"{where} parameters {pname!r}", f"must be a number, boolean or string, got {pvalue!r}")
        out.append(Component(name=name, fmu=r.resolve(r.string(f"{where} fmu", t["fmu"])), parameters=params))
    return out


def _connections(r: Reader, value) -> list[Connection]:
    out = []
    for where, t in _tables(r, value, "connections", CONNECTION_KEYS, ("from", "to"), ' ("component.variable")',
                            empty_ok=True):
        out.append(Connection(r.string(f"{where} from", t["from"]), r.string(f"{where} to", t["to"])))
    return out


def _from_ssp(r: Reader, t: dict) -> SspSystem:
    if "components" in t or "connections" in t:
        raise r.fail("[model] ssp", "a system is either `ssp = \"...\"` or [[model.components]] + "
                                    "[[model.connections]], not both")
    r.keys("[model] (an SSP system)", t, SSP_MODEL_KEYS)
    try:
        ssp = read_ssp(r.resolve(r.string("[model] ssp", t["ssp"])))
    except SystemDefinitionError as exc:
        raise r.fail("[model] ssp", str(exc)) from None
    r.files.update({f"ssp:{name}": digest for name, digest in ssp.files.items()})
    return ssp


def read_system_model(r: Reader, t: dict, check_fmu: bool) -> tuple[ModelSpec, SystemSpec, SystemInfo | None]:
    """The ModelSpec (fmu = a label path naming the components), the SystemSpec without outputs, the info."""
    ssp = _from_ssp(r, t) if "ssp" in t else None
    if ssp is None:
        r.keys("[model] (a system)", t, SYSTEM_MODEL_KEYS)
        components = _components(r, t["components"])
        connections = _connections(r, t.get("connections", []))
        default_start, default_stop = 0.0, None
    else:
        components, connections = ssp.components, ssp.connections
        default_start = ssp.start if ssp.start is not None else 0.0
        default_stop = ssp.stop
    start = r.number("[model] start", t.get("start", default_start))
    if "stop" not in t and default_stop is None:
        raise r.fail("[model]", "missing key 'stop' (" + ("the SSD has no ssd:DefaultExperiment stopTime)"
                                                          if ssp else "a system has no default experiment)"))
    stop = r.number("[model] stop", t.get("stop", default_stop))
    if not stop > start:
        raise r.fail("[model] stop", f"must be > start ({start:g}), got {stop:g}")
    interval = r.number("[model] output_interval", t.get("output_interval", (stop - start) / 500), positive=True)
    if interval > stop - start:
        raise r.fail("[model] output_interval", f"{interval:g} is longer than stop - start = {stop - start:g}")
    if "communication_step" not in t:
        raise r.fail("[model]", "missing key 'communication_step' (the master's fixed step, s)")
    step = r.number("[model] communication_step", t["communication_step"], positive=True)
    master = r.string("[model] master", t.get("master", "gauss-seidel"), MASTERS)
    extrapolation = r.string("[model] extrapolation", t.get("extrapolation", "constant"), EXTRAPOLATIONS)
    spec = SystemSpec(components=components, connections=connections, start=start, stop=stop,
                      output_interval=interval, communication_step=step, outputs=[], master=master,
                      extrapolation=extrapolation, described_in=ssp.label if ssp else "")
    info = None
    if check_fmu:
        try:
            info = check_system(spec, path=Path("the system"), check_values=False)
            if ssp is not None:
                check_against(ssp, info.variables)
        except SystemDefinitionError as exc:
            raise (r.fail("[model] ssp", str(exc)) if ssp else StudyError(f"{r.path}: {exc}")) from None
    label = Path("system(" + ", ".join(f"{c.name}={c.fmu.name}" for c in components) + ")")
    model = ModelSpec(fmu=label, start=start, stop=stop, output_interval=interval, fmi_type="CoSimulation",
                      communication_step=step, system=spec)
    return model, spec, info


def check_system_values(r: Reader, spec: SystemSpec, info: SystemInfo | None, settable: set[str],
                        fixed: dict) -> None:
    """With the whole study read: no connected input is also set, every input has a value."""
    if info is None:
        return
    try:
        check_inputs(spec, info, settable | set(fixed))
    except SystemDefinitionError as exc:
        raise StudyError(f"{r.path}: {exc}") from None
