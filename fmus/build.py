"""Build the FMUs of fmus/ with pythonfmu:  python -m fmus.build [--out DIR]  (default fmus/build/).

Each entry names a pythonfmu script (distinct file names: pythonfmu caches scripts by name) and the
model files it needs; those (and the reference system's models, see _stage) are staged as a package `fmus` and passed as a
project file, so the FMU imports `fmus.<module>` from its resources exactly as the repository does. An entry may
also write resource files of its own (the wheel loader's precomputed responses, fmus/loader/tables.py).
After the build, modelDescription.xml is completed with what pythonfmu does not write: the
ModelStructure/InitialUnknowns of the calculated outputs (fmpy.validation.validate_fmu requires them),
units, and for stateless models the outputs' dependencies on the inputs (direct feedthrough). The Python files
among the resources also get their bytecode for the building interpreter (__pycache__, unchecked-hash pycs: the
FMU's files never change), so a process that loads the FMU does not compile them (another Python version
compiles them as before).
To add a model, append an FmuEntry to ENTRIES.
"""

from __future__ import annotations

import argparse
import importlib
import py_compile
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class FmuEntry:
    script: str                 #: pythonfmu script, relative to fmus/
    files: tuple[str, ...]      #: files/folders relative to fmus/ packaged into the FMU's `fmus` package
    units: str | None = None    #: module with a UNITS dict (variable name -> unit), or None
    feedthrough: bool = False   #: stateless model whose outputs depend directly on the inputs
    #: "module:function" writing extra resource files into the folder it is given (precomputed tables)
    resources: str | None = None
    # otherwise the outputs are declared with dependencies="" (they change only in doStep / at
    # initialisation, which is what the ModelSlave getters do): a master may then close a loop through them


SYSTEM_FILES = ("multibody", "pendulum.py", "actuator.py", "slave.py")  #: in every FMU, see _stage

ENTRIES: list[FmuEntry] = [
    FmuEntry("fmu_sources/Pendulum.py", ("multibody", "pendulum.py", "slave.py"), units="fmus.pendulum"),
    FmuEntry("fmu_sources/ReducedMoments.py", ("reduced.py",), units="fmus.reduced", feedthrough=True),
    FmuEntry("fmu_sources/WheelLoader.py", ("multibody", "loader", "slave.py"), units="fmus.loader.model",
             resources="fmus.loader.tables:write"),
    FmuEntry("fmu_sources/Actuator.py", ("actuator.py", "slave.py"), units="fmus.actuator"),
]


def _stage(entry: FmuEntry, root: Path) -> Path:
    pkg = root / "fmus"
    pkg.mkdir()
    (pkg / "__init__.py").write_text('"""fmus model code packaged into an FMU by fmus.build."""\n')
    # The package `fmus` is imported once per process, from the first of these FMUs loaded, so every FMU
    # also carries the models of the reference system (Pendulum + Actuator run in one process by fmuq's
    # master). (A namespace package would follow sys.path instead, but then pythonfmu corrupts the heap
    # at interpreter exit, as it does when every FMU carries every model: measured, 7 of 12 runs abort.)
    for rel in sorted(set(SYSTEM_FILES) | set(entry.files)):
        src = HERE / rel
        if src.is_dir():
            shutil.copytree(src, pkg / rel, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(src, pkg / rel)
    return pkg


def complete_model_description(xml: bytes, units: dict[str, str] | None, feedthrough: bool) -> bytes:
    """Add InitialUnknowns, units and (optionally) output dependencies to a pythonfmu modelDescription."""
    root = ET.fromstring(xml)
    variables = root.find("ModelVariables").findall("ScalarVariable")
    index = {v.get("name"): i + 1 for i, v in enumerate(variables)}
    outputs = [v for v in variables if v.get("causality") == "output"]
    inputs = [index[v.get("name")] for v in variables if v.get("causality") == "input"]

    if units:
        used = []
        for v in variables:
            unit = units.get(v.get("name"))
            real = v.find("Real")
            if unit and real is not None:
                real.set("unit", unit)
                if unit not in used:
                    used.append(unit)
        if used:
            defs = ET.Element("UnitDefinitions")
            for unit in used:
                ET.SubElement(defs, "Unit", name=unit)
            pos = list(root).index(root.find("CoSimulation")) + 1
            root.insert(pos, defs)

    structure = root.find("ModelStructure")
    outs = structure.find("Outputs")
    if outs is not None:
        for unknown in outs.findall("Unknown"):
            if feedthrough:
                unknown.set("dependencies", " ".join(map(str, inputs)))
            elif unknown.get("dependencies") is None:
                unknown.set("dependencies", "")
    initial = [index[v.get("name")] for v in outputs if v.get("initial", "calculated") in ("approx", "calculated")]
    if initial and structure.find("InitialUnknowns") is None:
        node = ET.SubElement(structure, "InitialUnknowns")
        for i in initial:
            ET.SubElement(node, "Unknown", index=str(i))
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def bytecode(name: str, source: bytes) -> tuple[str, bytes]:
    """(member name, contents) of the unchecked-hash pyc of the archive member `name` (a .py file)."""
    folder, _, file = name.rpartition("/")
    pyc = f"{folder}/__pycache__/{file[:-3]}.{sys.implementation.cache_tag}.pyc"
    with tempfile.TemporaryDirectory(prefix="fmus_pyc_") as tmp:
        src, out = Path(tmp) / file, Path(tmp) / "out.pyc"
        src.write_bytes(source)
        py_compile.compile(str(src), cfile=str(out), dfile=name, doraise=True,
                           invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH)
        return pyc, out.read_bytes()


def _finish_archive(fmu: Path, entry: FmuEntry) -> None:
    """Complete the modelDescription and add the resources' bytecode."""
    units = importlib.import_module(entry.units).UNITS if entry.units else None
    with zipfile.ZipFile(fmu) as zin:
        members = [(info, zin.read(info.filename)) for info in zin.infolist()]
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
        for info, data in members:
            if info.filename == "modelDescription.xml":
                data = complete_model_description(data, units, entry.feedthrough)
            zout.writestr(info, data)
        for info, data in members:
            if info.filename.startswith("resources/") and info.filename.endswith(".py"):
                zout.writestr(*bytecode(info.filename, data))
    tmp.replace(fmu)


def build_entry(entry: FmuEntry, out: Path) -> Path:
    from pythonfmu.builder import FmuBuilder

    with tempfile.TemporaryDirectory(prefix="fmus_stage_") as tmp:
        pkg = _stage(entry, Path(tmp))
        extra = []
        if entry.resources:
            module, function = entry.resources.split(":")
            (Path(tmp) / "resources").mkdir()
            getattr(importlib.import_module(module), function)(Path(tmp) / "resources")
            extra = sorted((Path(tmp) / "resources").iterdir())
        fmu = Path(FmuBuilder.build_FMU(HERE / entry.script, dest=out, project_files=[pkg, *extra]))
    _finish_archive(fmu, entry)
    return fmu


def build_all(out: Path, entries: list[FmuEntry] | None = None) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    return [build_entry(e, out) for e in (entries or ENTRIES)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fmus.build", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE / "build", help="output folder (default fmus/build/)")
    args = parser.parse_args(argv)
    for fmu in build_all(args.out.resolve()):
        print(fmu)
    return 0


if __name__ == "__main__":
    sys.exit(main())
