"""The study digest: sha256 of what determines the runs' numbers, so resume refuses a changed study."""

from __future__ import annotations

import hashlib
import json

from fmuq.fmu import FmuInfo, sha256_file
from fmuq.study.reader import flatten, is_entry
from fmuq.study.schema import ModelSpec


def study_digest(data: dict, model: ModelSpec, info: FmuInfo | None, files: dict[str, str], method: str) -> str:
    """sha256 of what changes the runs: the parsed content minus [execution], [results], [report], description
    and the method's analysis options (only its DESIGN_OPTIONS count), + the FMU and data files' sha256.

    So fixing `samples` or `pdf_times` re-analyses the stored runs instead of refusing them ([report] asks
    questions of the statistics; it changes no run either).
    """
    from fmuq.methods import DESIGN_OPTIONS
    content = {k: v for k, v in data.items() if k not in ("execution", "results", "report", "description")}
    content["model"] = {k: v for k, v in content["model"].items() if k != "fmu"}
    design = DESIGN_OPTIONS[method]
    content["method"] = {k: v for k, v in content["method"].items() if k == "name" or k in design}
    for key, leaf in (("parameters", lambda v: False), ("uncertain", is_entry), ("inputs", is_entry)):
        if isinstance(content.get(key), dict):  # `a.b = 1` and `"a.b" = 1` are the same study
            content[key] = flatten(content[key], leaf)
    if info is not None:
        content["fmu_sha256"] = info.sha256
    elif model.fmu.is_file():
        content["fmu_sha256"] = sha256_file(model.fmu)
    content["files"] = files
    blob = json.dumps(content, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()
