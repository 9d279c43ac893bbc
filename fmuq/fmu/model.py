"""What the modelDescription.xml says: FMU facts and variables, read once through FMPy."""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import fmpy
from fmpy.model_description import read_model_description

from .archive import check_archive, sha256_file
from .errors import FmuError

REAL_TYPES = frozenset({"Real", "Float64", "Float32"})
INTEGER_TYPES = frozenset({"Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
                           "Int64", "UInt64"})
RECORDABLE_TYPES = REAL_TYPES | INTEGER_TYPES | {"Boolean"}
_LIBRARY_SUFFIX = {"linux": ".so", "darwin": ".dylib", "windows": ".dll"}


@dataclass(frozen=True)
class Variable:
    """One scalar variable of the model, with the attributes fmuq validates against."""

    name: str
    type: str
    causality: str
    variability: str
    initial: str | None
    start: str | None
    unit: str | None
    description: str | None
    min: float | None
    max: float | None
    value_reference: int
    shape: tuple[int, ...] | None = None
    items: tuple[int, ...] | None = None   # Enumeration: the values of its type's items

    @property
    def is_real(self) -> bool:
        return self.type in REAL_TYPES

    def why_not_settable(self) -> str | None:
        """None if fmuq may set this variable before a run, else the reason (for one-line messages)."""
        if self.shape:
            return "is an array variable (not supported)"
        if self.variability == "constant":
            return "is a constant"
        if self.causality in ("parameter", "input"):
            return None
        if self.causality == "local" and self.initial in ("exact", "approx"):
            return None  # a start value (e.g. of a state)
        if self.causality == "local":
            return "is a local variable without a settable start value"
        return f"has causality {self.causality!r} (only parameters, inputs and start values can be set)"


@dataclass(frozen=True)
class FmuInfo:
    """The FMU facts that the study validation, the CLI and the results attributes need (picklable)."""

    path: Path
    fmi_version: str
    model_name: str
    guid: str
    sha256: str
    interfaces: list[str]
    platforms: list[str]
    default_experiment: dict[str, float | None]
    variables: dict[str, Variable] = field(repr=False)
    description: str = ""
    generation_tool: str = ""

    def variable(self, name: str) -> Variable | None:
        return self.variables.get(name)


def _float_or_none(text) -> float | None:
    try:
        return None if text is None else float(text)
    except (TypeError, ValueError):
        return None


def _variable(v) -> Variable:
    declared = v.declaredType
    unit = v.unit or (declared.unit if declared is not None else None)
    low = v.min if v.min is not None else (declared.min if declared is not None else None)
    high = v.max if v.max is not None else (declared.max if declared is not None else None)
    return Variable(
        name=v.name, type=v.type, causality=v.causality or "local", variability=v.variability or "continuous",
        initial=v.initial, start=None if v.start is None else str(v.start), unit=unit,
        description=v.description, min=_float_or_none(low), max=_float_or_none(high),
        value_reference=v.valueReference, shape=tuple(v.shape) if v.shape else None,
        items=_items(declared) if v.type == "Enumeration" else None,
    )


def _items(declared) -> tuple[int, ...] | None:
    """The integer values of an enumeration type's items (None when the type is not declared)."""
    if declared is None or not getattr(declared, "items", None):
        return None
    try:
        return tuple(int(item.value) for item in declared.items)
    except (TypeError, ValueError):
        return None


def _declared_version(path: Path) -> str | None:
    """fmiVersion of the modelDescription's root element, read before FMPy parses the rest."""
    import xml.etree.ElementTree as ET
    try:
        with zipfile.ZipFile(path) as archive, archive.open("modelDescription.xml") as xml:
            for _, element in ET.iterparse(xml, events=("start",)):
                return element.get("fmiVersion")
    except Exception:  # FMPy's parse below reports what is wrong with the file
        return None
    return None


def binary_platforms(names: list[str]) -> list[str]:
    """Platform folders under binaries/ that hold a shared library, plus 'c-code' for source FMUs."""
    found = []
    for name in names:
        parts = name.split("/")
        if len(parts) == 3 and parts[0] == "binaries" and parts[2].endswith((".so", ".dll", ".dylib")):
            if parts[1] not in found:
                found.append(parts[1])
    if any(n.startswith("sources/") and n.endswith(".c") for n in names):
        found.append("c-code")
    return found


def _read(path: Path):
    names = check_archive(path)
    version = _declared_version(path)
    if version is not None and version.startswith("1"):
        raise FmuError(f"{path}: FMI {version} is not supported (fmuq runs FMI 2.0 and 3.0 FMUs; export the "
                       "model as FMI 2.0 or 3.0)")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # lxml / fmpy raise many types for broken XML
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise FmuError(f"{path}: invalid modelDescription.xml: {text}") from None
    return names, md


def _info(path: Path, names: list[str], md) -> FmuInfo:
    interfaces = [kind for kind, attr in (("CoSimulation", md.coSimulation), ("ModelExchange", md.modelExchange))
                  if attr is not None]
    exp = md.defaultExperiment
    default = {key: _float_or_none(getattr(exp, attr, None)) if exp is not None else None
               for key, attr in (("start", "startTime"), ("stop", "stopTime"), ("tolerance", "tolerance"),
                                 ("step_size", "stepSize"))}
    return FmuInfo(
        path=path, fmi_version=md.fmiVersion, model_name=md.modelName, guid=md.guid or "",
        sha256=sha256_file(path), interfaces=interfaces, platforms=binary_platforms(names),
        default_experiment=default, variables={v.name: _variable(v) for v in md.modelVariables},
        description=md.description or "", generation_tool=md.generationTool or "",
    )


def inspect_fmu(path: Path | str) -> FmuInfo:
    """Read an FMU's facts without requiring a binary for this machine (for `fmuq inspect`)."""
    path = Path(path)
    names, md = _read(path)
    return _info(path, names, md)


def host_binary_folders(fmi_version: str) -> list[str]:
    """The binaries/ folder names FMPy loads from on this machine for the given FMI version."""
    return [fmpy.platform_tuple] if fmi_version.startswith("3") else [fmpy.platform]


def open_fmu(path: Path | str) -> FmuInfo:
    """inspect_fmu plus the checks needed to run here: a usable interface and a binary for this platform."""
    path = Path(path)
    names, md = _read(path)
    info = _info(path, names, md)
    if not info.interfaces:
        raise FmuError(f"{path}: the FMU declares neither CoSimulation nor ModelExchange")
    if md.fmiVersion.startswith("1"):
        raise FmuError(f"{path}: FMI {md.fmiVersion} is not supported (use an FMI 2.0 or 3.0 FMU)")
    suffix = _LIBRARY_SUFFIX.get(fmpy.system, ".so")
    folders = host_binary_folders(md.fmiVersion)
    identifiers = {kind.modelIdentifier for kind in (md.coSimulation, md.modelExchange) if kind is not None}
    wanted = {f"binaries/{folder}/{ident}{suffix}" for folder in folders for ident in identifiers}
    if not wanted & set(names):
        have = ", ".join(info.platforms) or "none"
        raise FmuError(f"{path}: no binary for this platform ({folders[0]}); the FMU has: {have}")
    return info


def read_description(path: Path | str):
    """The raw FMPy ModelDescription (for the runner, which drives FMPy directly)."""
    try:
        return read_model_description(str(path), validate=False)
    except (zipfile.BadZipFile, OSError) as exc:
        raise FmuError(f"{path}: cannot read the FMU: {exc}") from None
