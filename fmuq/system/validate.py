"""Check a system against its components' modelDescriptions before anything runs.

Every problem is one SystemDefinitionError line naming the component, the variable or the connection and
what would be valid. The result, SystemInfo, also fixes the order in which the master exchanges values
at a communication point (sources before the inputs they feed through direct-feedthrough outputs).
"""

from __future__ import annotations

import difflib
import hashlib
from dataclasses import dataclass, field, replace
from pathlib import Path

from fmuq.fmu import FmuError, FmuInfo, Variable, open_fmu
from fmuq.fmu.model import INTEGER_TYPES, REAL_TYPES, RECORDABLE_TYPES, read_description

from .spec import MASTERS, Component, Connection, SystemDefinitionError, SystemSpec, split_name


@dataclass(frozen=True)
class SystemInfo:
    """The system's facts, shaped like FmuInfo where the store and the study need them (guid, sha256,
    variables keyed "component.variable")."""

    path: Path
    guid: str
    sha256: str
    variables: dict[str, Variable] = field(repr=False)
    components: dict[str, FmuInfo] = field(repr=False)
    feedthrough: dict[str, set[str]] = field(repr=False)  # "comp.output" -> {"comp.input", ...}
    exchange_order: list[Connection] = field(repr=False)  # connections in dependency order
    fmi_version: str = "2.0"
    model_name: str = "system"
    interfaces: tuple[str, ...] = ("CoSimulation",)
    default_experiment: dict = field(default_factory=lambda: {"start": None, "stop": None, "tolerance": None,
                                                              "step_size": None})

    def variable(self, name: str) -> Variable | None:
        return self.variables.get(name)

    @property
    def connected_inputs(self) -> dict[str, str]:
        """target input -> source output."""
        return {c.target: c.source for c in self.exchange_order}


def _fail(where: str, message: str) -> SystemDefinitionError:
    return SystemDefinitionError(f"{where}: {message}")


def _hint(name: str, choices) -> str:
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.5)
    return f"; did you mean {close[0]!r}?" if close else ""


def _feedthrough(path: Path, info: FmuInfo) -> dict[str, set[str]]:
    """Output -> the inputs it depends on directly (FMI 2.0 and 3.0: no `dependencies` attribute means all
    inputs)."""
    md = read_description(path)
    inputs = {v.name for v in info.variables.values() if v.causality == "input"}
    out: dict[str, set[str]] = {}
    for unknown in md.outputs:
        deps = unknown.dependencies
        out[unknown.variable.name] = set(inputs) if deps is None else {d.name for d in deps} & inputs
    return out


def _kind(fmi_type: str) -> str:
    """What a connection compares across FMI versions: FMI 2.0 Real = FMI 3.0 Float64 (or Float32), FMI 2.0
    Integer = any FMI 3.0 integer type (the value passes through a Python int)."""
    if fmi_type in REAL_TYPES:
        return "real"
    if fmi_type in INTEGER_TYPES - {"Enumeration"}:
        return "integer"
    return fmi_type


def _wrong_value(var: Variable, value) -> str | None:
    """Why the value does not fit the variable's type (the master would otherwise truncate or coerce it)."""
    if var.type == "Boolean":
        return None if isinstance(value, bool) else f"is Boolean; got {value!r} (use true or false)"
    if var.type == "String":
        return None if isinstance(value, str) else f"is a String; got {value!r}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"is {var.type}; got {value!r} (use a number)"
    if var.type in INTEGER_TYPES and not isinstance(value, int):
        return f"is {var.type}; got {value!r} (use an integer)"
    if var.min is not None and value < var.min or var.max is not None and value > var.max:
        return f"has the range [{var.min}, {var.max}]; got {value!r}"
    return None


def check_components(components: list[Component], where: str = "[model.components]") -> dict[str, FmuInfo]:
    """Names unique and dot-free, every FMU usable here with a co-simulation interface (FMI 2.0 or 3.0)."""
    if not components:
        raise _fail(where, "a system needs at least one component")
    infos: dict[str, FmuInfo] = {}
    for k, comp in enumerate(components):
        at = f"{where}[{k}] ({comp.name!r})"
        if not comp.name or "." in comp.name or not comp.name.isidentifier():
            raise _fail(at, "name must be an identifier without dots (variables are addressed as "
                            "'component.variable')")
        if comp.name in infos:
            raise _fail(at, f"component name {comp.name!r} is used twice")
        try:
            info = open_fmu(comp.fmu)
        except FmuError as exc:
            raise _fail(at, str(exc)) from None
        if "CoSimulation" not in info.interfaces:
            raise _fail(at, f"{Path(comp.fmu).name} has no CoSimulation interface (has: "
                            f"{', '.join(info.interfaces)}); the master steps co-simulation FMUs")
        for name in comp.parameters:
            var = info.variable(name)
            if var is None:
                raise _fail(f"{at} parameters", f"variable {name!r} is not in {Path(comp.fmu).name}"
                                                f"{_hint(name, info.variables)}")
            reason = var.why_not_settable() or _wrong_value(var, comp.parameters[name])
            if reason:
                raise _fail(f"{at} parameters", f"variable {name!r} cannot be set: it {reason}")
        infos[comp.name] = info
    return infos


def resolve(name: str, infos: dict[str, FmuInfo], where: str) -> Variable:
    """'component.variable' -> the component's Variable, or a one-line error with a suggestion."""
    if not isinstance(name, str) or "." not in name:
        raise _fail(where, f"{name!r} must be 'component.variable' (components: {', '.join(infos)})")
    comp, var_name = split_name(name)
    if comp not in infos:
        raise _fail(where, f"unknown component {comp!r} in {name!r}{_hint(comp, infos)} "
                           f"(components: {', '.join(infos)})")
    var = infos[comp].variable(var_name)
    if var is None:
        hint = _hint(var_name, infos[comp].variables) or "; `fmuq inspect` lists its variables"
        raise _fail(where, f"component {comp!r} has no variable {var_name!r}{hint}")
    return var


def check_connection(k: int, conn: Connection, infos: dict[str, FmuInfo], where: str) -> None:
    at = f"{where}[{k}] ({conn.source} -> {conn.target})"
    src = resolve(conn.source, infos, f"{at} from")
    dst = resolve(conn.target, infos, f"{at} to")
    if src.causality != "output":
        raise _fail(at, f"{conn.source!r} has causality {src.causality!r}; a connection starts at an output")
    if dst.causality != "input":
        raise _fail(at, f"{conn.target!r} has causality {dst.causality!r}; a connection ends at an input")
    if conn.source_component == conn.target_component:
        raise _fail(at, "connects a component to itself; feed the value through another component")
    if _kind(src.type) != _kind(dst.type):
        raise _fail(at, f"type mismatch: {conn.source!r} is {src.type}, {conn.target!r} is {dst.type} "
                        "(a connection joins two reals, two integers, two enumerations or two booleans)")
    if src.unit and dst.unit and src.unit != dst.unit:
        raise _fail(at, f"unit mismatch: {conn.source!r} is in {src.unit!r}, {conn.target!r} in {dst.unit!r} "
                        "(fmuq converts no units)")
    if src.shape or dst.shape:
        raise _fail(at, "array variables cannot be connected")


def exchange_order(connections: list[Connection], feedthrough: dict[str, set[str]], where: str) -> list[Connection]:
    """Connections sorted so that a direct-feedthrough output is read only after its inputs were set.

    Graph on variables: source output -> target input (the connection), input -> output inside a component
    when the output depends on it directly. A cycle there is an algebraic loop: refused (a component
    without direct feedthrough on the cycle breaks it and makes it fine).
    """
    edges: dict[str, list[str]] = {}
    for c in connections:
        edges.setdefault(c.source, []).append(c.target)
    for output, inputs in feedthrough.items():
        for i in inputs:
            edges.setdefault(i, []).append(output)
    state: dict[str, int] = {}
    order: list[str] = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in edges.get(node, []):
            if state.get(nxt) == 1:
                loop = path[path.index(nxt):] + [nxt] if nxt in path else [node, nxt]
                raise _fail(where, "algebraic loop: a cycle of direct feedthrough " + " -> ".join(loop) +
                                   "; break it with a component whose outputs do not depend directly on its "
                                   "inputs")
            if nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2
        order.append(node)

    for node in list(edges):
        if node not in state:
            visit(node, [node])
    rank = {name: i for i, name in enumerate(reversed(order))}
    return sorted(connections, key=lambda c: rank.get(c.target, 0))


def check_system(spec: SystemSpec, path: Path | None = None, settable: set[str] | frozenset = frozenset(),
                 where: str = "[model]", check_values: bool = True) -> SystemInfo:
    """Validate components, connections, master settings and outputs; return the SystemInfo.

    `settable`: "component.variable" names that get a value per run (uncertain quantities, input tables),
    which counts as a value for an unconnected input and must not also be fed by a connection.
    check_values=False leaves those two checks to a later check_values() (a study knows `settable` only
    after reading [uncertain] and [inputs]).
    """
    if spec.master not in MASTERS:
        raise _fail(f"{where} master", f"{spec.master!r} is not valid{_hint(spec.master, MASTERS)}; "
                                       f"valid: {', '.join(MASTERS)}")
    h = spec.communication_step
    if not h > 0:
        raise _fail(f"{where} communication_step", f"must be > 0, got {h!r}")
    ratio = spec.output_interval / h
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise _fail(f"{where} communication_step", f"{h:g} must divide output_interval = "
                                                   f"{spec.output_interval:g} (outputs are communication points)")
    ssd = spec.described_in  # a system read from SSP: errors name its ssd elements
    infos = check_components(spec.components, f"{ssd} ssd:Component" if ssd else f"{where.rstrip(']')}.components]")
    cwhere = f"{ssd} ssd:Connection" if ssd else f"{where.rstrip(']')}.connections]"
    feeds: dict[str, str] = {}
    for k, conn in enumerate(spec.connections):
        check_connection(k, conn, infos, cwhere)
        if conn.target in feeds:
            raise _fail(f"{cwhere}[{k}]", f"input {conn.target!r} is already fed by {feeds[conn.target]!r}; "
                                          "an input takes one connection")
        feeds[conn.target] = conn.source
    feedthrough: dict[str, set[str]] = {}
    for comp in spec.components:
        for output, inputs in _feedthrough(comp.fmu, infos[comp.name]).items():
            feedthrough[f"{comp.name}.{output}"] = {f"{comp.name}.{i}" for i in inputs}
    order = exchange_order(spec.connections, feedthrough, cwhere)
    variables = {f"{comp}.{v.name}": replace(v, name=f"{comp}.{v.name}")
                 for comp, info in infos.items() for v in info.variables.values()}
    for name in spec.outputs:
        var = resolve(name, infos, "[outputs] variables")
        if var.type not in RECORDABLE_TYPES or var.shape:
            raise _fail(f"[outputs] variables {name!r}", f"has type {var.type}; outputs must be scalar Real, "
                                                         "Integer, Enumeration or Boolean")
    digest = hashlib.sha256()
    for comp in spec.components:
        digest.update(f"{comp.name}:{infos[comp.name].sha256};".encode())
    for conn in spec.connections:
        digest.update(f"{conn.source}>{conn.target};".encode())
    guid = hashlib.sha256("".join(f"{c}:{i.guid};" for c, i in infos.items()).encode()).hexdigest()
    info = SystemInfo(path=Path(path) if path is not None else Path("the system"),
                      guid=guid, sha256=digest.hexdigest(), variables=variables, components=infos,
                      feedthrough=feedthrough, exchange_order=order)
    if check_values:
        check_inputs(spec, info, settable, where)
    return info


def check_inputs(spec: SystemSpec, info: SystemInfo, settable: set[str] | frozenset = frozenset(),
                 where: str = "[model]") -> None:
    """A connected input is not also set; an unconnected input has a start value or is set."""
    feeds = {c.target: c.source for c in spec.connections}
    fixed = {f"{c.name}.{n}" for c in spec.components for n in c.parameters} | set(spec.parameters)
    for name in sorted((fixed | set(settable)) & set(feeds)):
        raise _fail(where, f"{name!r} is fed by the connection from {feeds[name]!r}; it cannot also be set")
    for name, var in info.variables.items():
        if var.causality == "input" and var.start is None and name not in feeds and \
                name not in fixed and name not in settable:
            raise _fail(where, f"input {name!r} is neither connected nor given a value (no start value); "
                               "connect it or set it in the component's parameters")
