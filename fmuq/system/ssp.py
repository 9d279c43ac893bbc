"""Read an SSP 1.0 System Structure Package (.ssp zip or a bare .ssd next to its FMUs) into components and
connections, so a system described in SSP runs through the same validation and master as the TOML form.

Supported: one ssd:System whose ssd:Elements are ssd:Component FMUs (source = a path inside the package,
or next to a bare .ssd), ssd:Connections between component connectors, ssd:ParameterBindings with inline
ssd:ParameterValues or a .ssv source (on a component or on the system, with an optional prefix), and
ssd:DefaultExperiment start/stop. Everything else that changes the numbers (nested systems, signal
dictionaries, parameter mappings, connection transformations, system-level connectors, non-FMU components)
is refused with one line naming the element. FMUs inside a .ssp are extracted once into a cache folder named
by their sha256 (fmu_cache()), so workers see plain .fmu files and a repeated load extracts nothing.
"""

from __future__ import annotations

import hashlib
import os
import posixpath
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlparse

from .spec import Component, Connection, SystemDefinitionError

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
SSM = "http://ssp-standard.org/SSP1/SystemStructureParameterMapping"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
PREFIX = {SSD: "ssd", SSV: "ssv", SSM: "ssm", SSC: "ssc"}
FMU_TYPE = "application/x-fmu-sharedlibrary"
PARAMETER_SET = "application/x-ssp-parameter-set"
SUPPORTED = ("supported: one ssd:System of ssd:Component FMUs, ssd:Connections between their connectors, "
             "ssd:ParameterBindings (inline ssv:ParameterValues or a .ssv source), ssd:DefaultExperiment")
#: children of ssd:System / ssd:Component that only draw or annotate (no effect on the numbers)
IGNORED = {"ElementGeometry", "SystemGeometry", "GraphicalElements", "Annotations", "Enumerations", "Units",
           "MetaData", "Signature"}


def fmu_cache() -> Path:
    """Where FMUs unpacked from .ssp packages live: $FMUQ_CACHE/ssp, else $XDG_CACHE_HOME/fmuq/ssp."""
    root = os.environ.get("FMUQ_CACHE")
    if root:
        return Path(root) / "ssp"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "fmuq" / "ssp"


@dataclass
class SspSystem:
    """What the SSD says, in fmuq's terms ("component.variable" names)."""

    label: str                                  # e.g. "chain.ssp:SystemStructure.ssd", prefix of messages
    name: str
    components: list[Component]
    connections: list[Connection]
    start: float | None = None                  # ssd:DefaultExperiment
    stop: float | None = None
    units: dict[str, str] = field(default_factory=dict)       # "comp.var" -> unit of its ssv:Real value
    connectors: dict[str, str] = field(default_factory=dict)  # "comp.var" -> connector kind
    files: dict[str, str] = field(default_factory=dict)       # the package / .ssd and .ssv files -> sha256


def _tag(element: ET.Element) -> str:
    uri, _, local = element.tag[1:].partition("}") if element.tag.startswith("{") else ("", "", element.tag)
    return f"{PREFIX.get(uri, uri or '?')}:{local}" if uri else local


def _local(element: ET.Element) -> str:
    return element.tag.rpartition("}")[2]


def _show(element: ET.Element) -> str:
    """<ssd:Component name="r1"> style, for messages."""
    keys = [k for k in ("name", "startElement", "startConnector", "endElement", "endConnector", "source")
            if element.get(k) is not None]
    attrs = "".join(f' {k}="{element.get(k)}"' for k in keys)
    return f"<{_tag(element)}{attrs}>"


class _Package:
    """The files an SSD refers to: members of a .ssp zip, or files next to a bare .ssd."""

    def __init__(self, path: Path):
        self.path = path
        self.zip: zipfile.ZipFile | None = None
        if path.suffix.lower() == ".ssd":
            self.label = path.name
            return
        try:
            self.zip = zipfile.ZipFile(path)
        except (zipfile.BadZipFile, OSError) as exc:
            raise SystemDefinitionError(f"{path}: not an SSP package (a zip archive with SystemStructure.ssd): "
                                        f"{' '.join(str(exc).split())}") from None
        self.label = f"{path.name}:SystemStructure.ssd"

    def close(self) -> None:
        if self.zip is not None:
            self.zip.close()

    def ssd(self) -> bytes:
        if self.zip is None:
            return self.path.read_bytes()
        try:
            return self.zip.read("SystemStructure.ssd")
        except KeyError:
            raise SystemDefinitionError(f"{self.path}: no SystemStructure.ssd at the package root (an SSP 1.0 "
                                        "package holds it there)") from None

    def member(self, where: str, uri: str) -> str:
        """A relative source URI -> the member name (zip) or the file path (bare .ssd)."""
        parsed = urlparse(uri)
        if parsed.scheme or parsed.netloc or uri.startswith("/") or parsed.fragment:
            raise SystemDefinitionError(f"{self.label} {where}: source {uri!r} is not supported; supported: a "
                                        "relative path inside the package (e.g. resources/model.fmu)")
        name = posixpath.normpath(unquote(parsed.path))
        if self.zip is None:
            return os.path.normpath(self.path.parent / name)
        if name.startswith("../") or name == "..":
            raise SystemDefinitionError(f"{self.label} {where}: source {uri!r} points outside the package")
        if name not in self.zip.namelist():
            raise SystemDefinitionError(f"{self.label} {where}: source {uri!r} is not in {self.path.name}")
        return name

    def read(self, where: str, uri: str) -> bytes:
        name = self.member(where, uri)
        if self.zip is not None:
            return self.zip.read(name)
        try:
            return Path(name).read_bytes()
        except OSError as exc:
            raise SystemDefinitionError(f"{self.label} {where}: cannot read source {uri!r}: "
                                        f"{exc.strerror or exc}") from None

    def fmu(self, where: str, uri: str) -> Path:
        """The component's .fmu as a file: next to the .ssd, or extracted into fmu_cache() by sha256."""
        name = self.member(where, uri)
        if self.zip is None:
            return Path(name)  # check_system reports a missing file like any other component's
        cache = fmu_cache()
        cache.mkdir(parents=True, exist_ok=True)
        digest = hashlib.sha256()
        with tempfile.NamedTemporaryFile(dir=cache, prefix=".part-", delete=False) as part:
            with self.zip.open(name) as stream:  # zipfile checks the member's CRC at the end
                for chunk in iter(lambda: stream.read(1 << 20), b""):
                    digest.update(chunk)
                    part.write(chunk)
        target = cache / digest.hexdigest() / posixpath.basename(name)
        if target.is_file():
            os.unlink(part.name)
        else:
            target.parent.mkdir(exist_ok=True)
            os.replace(part.name, target)  # atomic: a concurrent reader sees the whole file or none
        return target


def _parse(label: str, data: bytes, what: str) -> ET.Element:
    try:
        return ET.fromstring(data)
    except ET.ParseError as exc:
        raise SystemDefinitionError(f"{label}: {what} is not well-formed XML: {exc}") from None


def _refuse(label: str, element: ET.Element, what: str) -> SystemDefinitionError:
    return SystemDefinitionError(f"{label} {_show(element)}: {what} not supported; {SUPPORTED}")


def _number(label: str, element: ET.Element, key: str) -> float | None:
    text = element.get(key)
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        raise SystemDefinitionError(f"{label} {_show(element)}: {key}={text!r} is not a number") from None


def _value(label: str, parameter: ET.Element) -> tuple[object, str | None]:
    """The one typed value of an ssv:Parameter (and the unit of a Real)."""
    typed = [child for child in parameter if _local(child) != "Annotations"]
    if len(typed) != 1 or typed[0].tag.partition("}")[0][1:] != SSV:
        raise SystemDefinitionError(f"{label} {_show(parameter)}: needs exactly one ssv:Real, ssv:Integer, "
                                    "ssv:Boolean or ssv:String child")
    child = typed[0]
    kind, text = _local(child), child.get("value")
    if kind in ("Enumeration", "Binary"):
        raise SystemDefinitionError(f"{label} {_show(parameter)}: ssv:{kind} values are not supported; "
                                    "supported: ssv:Real, ssv:Integer, ssv:Boolean, ssv:String")
    if text is None:
        raise SystemDefinitionError(f"{label} {_show(parameter)}: ssv:{kind} has no value attribute")
    try:
        if kind == "Real":
            return float(text), child.get("unit")
        if kind == "Integer":
            return int(text), None
    except ValueError:
        raise SystemDefinitionError(f"{label} {_show(parameter)}: ssv:{kind} value {text!r} is not a "
                                    f"{'number' if kind == 'Real' else 'integer'}") from None
    if kind == "Boolean":
        if text.strip() not in ("true", "false", "1", "0"):
            raise SystemDefinitionError(f"{label} {_show(parameter)}: ssv:Boolean value {text!r} is not "
                                        "true, false, 1 or 0")
        return text.strip() in ("true", "1"), None
    if kind == "String":
        return text, None
    raise SystemDefinitionError(f"{label} {_show(parameter)}: ssv:{kind} is not an SSP 1.0 value type")


class _Reader:
    """One SSD, read into an SspSystem (see the module docstring for what is supported)."""

    def __init__(self, path: Path):
        self.path = path
        self.package = _Package(path)
        self.label = self.package.label
        self.files: dict[str, str] = {}  # .ssv files next to a bare .ssd -> sha256

    def fail(self, element: ET.Element, what: str) -> SystemDefinitionError:
        return SystemDefinitionError(f"{self.label} {_show(element)}: {what}")

    def read(self) -> SspSystem:
        root = _parse(self.label, self.package.ssd(), "the SSD")
        if root.tag != f"{{{SSD}}}SystemStructureDescription":
            raise SystemDefinitionError(f"{self.label}: the root element is <{_tag(root)}>; an SSP 1.0 SSD has "
                                        f"<ssd:SystemStructureDescription> in namespace {SSD}")
        version = root.get("version", "")
        if not version.startswith("1."):
            raise SystemDefinitionError(f"{self.label} {_show(root)}: version={version!r}; fmuq reads SSP 1.0 "
                                        "(version=\"1.0\")")
        for child in root:
            if _local(child) not in ("System", "DefaultExperiment", *IGNORED):
                raise _refuse(self.label, child, "this element is")
        system = root.find(f"{{{SSD}}}System")
        if system is None:
            raise SystemDefinitionError(f"{self.label} {_show(root)}: has no <ssd:System>")
        out = SspSystem(label=self.label, name=system.get("name") or root.get("name") or "system",
                        components=[], connections=[])
        experiment = root.find(f"{{{SSD}}}DefaultExperiment")
        if experiment is not None:
            out.start = _number(self.label, experiment, "startTime")
            out.stop = _number(self.label, experiment, "stopTime")
        self.system(system, out)
        out.files[str(self.path)] = hashlib.sha256(self.path.read_bytes()).hexdigest()
        return out

    def system(self, system: ET.Element, out: SspSystem) -> None:
        system_bindings: dict[str, tuple[object, str | None]] = {}
        for child in system:
            kind = _local(child)
            if kind == "Connectors" and len(child):
                raise _refuse(self.label, child[0], "a connector of the system itself (the outside of the "
                                                    "top-level system) is")
            if kind == "SignalDictionaries":
                raise _refuse(self.label, child, "signal dictionaries are")
            if kind == "ParameterBindings":
                system_bindings = self.bindings(child)
            if kind not in ("Connectors", "Elements", "Connections", "ParameterBindings", "SignalDictionaries",
                            *IGNORED):
                raise _refuse(self.label, child, "this element is")
        elements = system.find(f"{{{SSD}}}Elements")
        for element in (elements if elements is not None else []):
            out.components.append(self.component(element, out))
        names = {c.name for c in out.components}
        for name, (value, unit) in system_bindings.items():
            comp, _, var = name.partition(".")
            if comp not in names or not var:
                raise SystemDefinitionError(f"{self.label} <ssd:System name=\"{out.name}\"> ssd:ParameterBindings: "
                                            f"parameter {name!r} must be 'element.variable' with one of the "
                                            f"elements {', '.join(sorted(names))}")
            # SSP 1.0: a binding on the system takes precedence over one on the component
            next(c.parameters for c in out.components if c.name == comp)[var] = value
            out.units.pop(name, None)
            if unit:
                out.units[name] = unit
        connections = system.find(f"{{{SSD}}}Connections")
        for conn in (connections if connections is not None else []):
            if _local(conn) != "Connection":
                raise _refuse(self.label, conn, "this element is")
            out.connections.append(self.connection(conn))

    def component(self, element: ET.Element, out: SspSystem) -> Component:
        kind = _local(element)
        if kind == "System":
            raise _refuse(self.label, element, "a nested system is")
        if kind == "SignalDictionaryReference":
            raise _refuse(self.label, element, "a signal dictionary reference is")
        if kind != "Component":
            raise _refuse(self.label, element, "this element is")
        name, source = element.get("name"), element.get("source")
        if not name or source is None:
            raise self.fail(element, "an ssd:Component needs the attributes name and source")
        ctype = element.get("type", FMU_TYPE)
        if ctype != FMU_TYPE:
            raise _refuse(self.label, element, f"component type {ctype!r} is")
        if element.get("implementation", "any") not in ("any", "CoSimulation"):
            raise _refuse(self.label, element, f"implementation={element.get('implementation')!r} is")
        parameters: dict = {}
        for child in element:
            if _local(child) == "Connectors":
                for connector in child:
                    out.connectors[f"{name}.{connector.get('name')}"] = connector.get("kind", "")
            elif _local(child) == "ParameterBindings":
                for var, (value, unit) in self.bindings(child).items():
                    parameters[var] = value
                    out.units.pop(f"{name}.{var}", None)
                    if unit:
                        out.units[f"{name}.{var}"] = unit
            elif _local(child) not in IGNORED:
                raise _refuse(self.label, child, "this element is")
        fmu = self.package.fmu(_show(element), source)
        return Component(name=name, fmu=fmu, parameters=parameters)

    def bindings(self, bindings: ET.Element) -> dict[str, tuple[object, str | None]]:
        """name -> (value, unit) of every ssd:ParameterBinding, in order (a later binding overrides)."""
        values: dict[str, tuple[object, str | None]] = {}
        for binding in bindings:
            if _local(binding) != "ParameterBinding":
                raise _refuse(self.label, binding, "this element is")
            if binding.get("type", PARAMETER_SET) != PARAMETER_SET:
                raise _refuse(self.label, binding, f"parameter binding type {binding.get('type')!r} is")
            if binding.get("sourceBase", "SSD") != "SSD":
                raise _refuse(self.label, binding, "sourceBase=\"component\" is")
            prefix = binding.get("prefix", "")
            sets = []
            if binding.get("source") is not None:
                data = self.package.read(_show(binding), binding.get("source"))
                self.record(binding.get("source"), data)
                root = _parse(f"{self.label} {_show(binding)}", data, "the .ssv file")
                if root.tag != f"{{{SSV}}}ParameterSet":
                    raise self.fail(binding, f"the source's root element is <{_tag(root)}>, not <ssv:ParameterSet>")
                sets.append(root)
            for child in binding:
                if _local(child) == "ParameterMapping":
                    raise _refuse(self.label, child, "parameter mappings are")
                if _local(child) == "ParameterValues":
                    sets.extend(s for s in child if _local(s) == "ParameterSet")
                elif _local(child) != "Annotations":
                    raise _refuse(self.label, child, "this element is")
            for parameter_set in sets:
                for parameters in parameter_set.iter(f"{{{SSV}}}Parameters"):
                    for parameter in parameters.iter(f"{{{SSV}}}Parameter"):
                        if not parameter.get("name"):
                            raise self.fail(parameter, "an ssv:Parameter needs a name")
                        values[prefix + parameter.get("name")] = _value(self.label, parameter)
        return values

    def record(self, uri: str, data: bytes) -> None:
        """A .ssv file next to a bare .ssd changes the runs: the study digest covers it."""
        if self.package.zip is None:
            self.files[uri] = hashlib.sha256(data).hexdigest()

    def connection(self, conn: ET.Element) -> Connection:
        ends = [conn.get(k) for k in ("startElement", "startConnector", "endElement", "endConnector")]
        if ends[1] is None or ends[3] is None:
            raise self.fail(conn, "an ssd:Connection needs startConnector and endConnector")
        if ends[0] is None or ends[2] is None:
            raise _refuse(self.label, conn, "a connection to a connector of the system itself (no "
                                            "startElement/endElement) is")
        for child in conn:
            if _local(child) not in IGNORED and _local(child) != "ConnectionGeometry":
                raise _refuse(self.label, conn, f"<{_tag(child)}> on a connection (fmuq converts no values) is")
        return Connection(f"{ends[0]}.{ends[1]}", f"{ends[2]}.{ends[3]}")


def read_ssp(path: Path | str) -> SspSystem:
    """Read an .ssp package or a bare .ssd; SystemDefinitionError (one line) on anything unsupported."""
    path = Path(path)
    if not path.is_file():
        raise SystemDefinitionError(f"{path}: SSP file not found (a .ssp package or a .ssd file)")
    reader = _Reader(path)
    try:
        out = reader.read()
    finally:
        reader.package.close()
    out.files.update(reader.files)
    return out


def check_against(ssp: SspSystem, variables: dict) -> None:
    """What needs the FMUs: declared connectors exist with the declared kind, bound units match."""
    for name, kind in ssp.connectors.items():
        var = variables.get(name)
        if var is None:
            raise SystemDefinitionError(f"{ssp.label}: connector {name!r} is not a variable of component "
                                        f"{name.partition('.')[0]!r}'s FMU")
        if kind in ("input", "output") and var.causality != kind:
            raise SystemDefinitionError(f"{ssp.label}: connector {name!r} has kind {kind!r} but the FMU "
                                        f"variable has causality {var.causality!r}")
    for name, unit in ssp.units.items():
        var = variables.get(name)
        if var is not None and var.unit and var.unit != unit:
            raise SystemDefinitionError(f"{ssp.label}: parameter {name!r} is given in {unit!r} but the FMU "
                                        f"variable is in {var.unit!r} (fmuq converts no units)")


__all__ = ["SspSystem", "check_against", "fmu_cache", "read_ssp"]

