"""The study digests: sha256 of what determines the runs' numbers, so resume refuses a changed study.

Two of them. `study_digest` covers the design too (which runs are made: [method] runs, seed, ...), so a
stored checkpoint belongs to exactly this study. `runs_digest` leaves the whole [method] table out: it
covers what makes ONE run's outputs from its germ row (FMU, simulation, parameters, uncertain
quantities, inputs, outputs, correlation, data files). When only the design changed, the store accepts
the stored runs if every stored germ row is also a row of the new plan (runs = 40 -> 80 with the same
seed: the 40 stored runs are kept, 40 are computed); any other design is refused as before.
"""

from __future__ import annotations

import hashlib
import json

from fmuq.fmu import FmuInfo, sha256_file
from fmuq.study.reader import flatten, is_entry
from fmuq.study.schema import ModelSpec


def _content(data: dict, model: ModelSpec, info: FmuInfo | None, files: dict[str, str]) -> dict:
    """The parsed study without what changes no run: [execution], [results], [report], description,
    the FMU's path (its sha256 counts instead) and formatting (`a.b = 1` and `"a.b" = 1` are one study)."""
    content = {k: v for k, v in data.items() if k not in ("execution", "results", "report", "description")}
    content["model"] = {k: v for k, v in content["model"].items() if k != "fmu"}
    for key, leaf in (("parameters", lambda v: False), ("uncertain", is_entry), ("inputs", is_entry)):
        if isinstance(content.get(key), dict):
            content[key] = flatten(content[key], leaf)
    if info is not None:
        content["fmu_sha256"] = info.sha256
    elif model.fmu.is_file():
        content["fmu_sha256"] = sha256_file(model.fmu)
    content["files"] = files
    return content


def _sha256(content: dict) -> str:
    blob = json.dumps(content, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def study_digest(data: dict, model: ModelSpec, info: FmuInfo | None, files: dict[str, str], method: str) -> str:
    """sha256 of what changes the runs, the design included: the content above with the method's name
    and its DESIGN_OPTIONS (not its analysis options: fixing `samples` or `pdf_times` re-analyses the
    stored runs instead of refusing them)."""
    from fmuq.methods import DESIGN_OPTIONS
    content = _content(data, model, info, files)
    design = DESIGN_OPTIONS[method]
    content["method"] = {k: v for k, v in data["method"].items() if k == "name" or k in design}
    return _sha256(content)


def runs_digest(data: dict, model: ModelSpec, info: FmuInfo | None, files: dict[str, str]) -> str:
    """sha256 of what makes one run's outputs from its germ row: the content above without [method]."""
    content = _content(data, model, info, files)
    content.pop("method", None)
    return _sha256({"runs": content})
