"""Shorter copies of the wheel-loader study files for the tests: the study text rewritten for a given FMU,
time window, outputs, [method] table and results folder, then run and analysed (shared by
test_wheel_loader_study.py and test_wheel_loader_many.py)."""
from __future__ import annotations

import re
from pathlib import Path

from fmuq.methods import get_method
from fmuq.orchestrate import run_study
from fmuq.study import load_study

STUDIES = Path(__file__).resolve().parents[1] / "studies"


def study_variant(template: str, tmp: Path, fmu: Path, method: dict[str, object], outputs: list[str],
                  settings: dict[str, object], tag: str) -> Path:
    """studies/<template> with `key = value` lines replaced by settings (start, stop, modes ...)."""
    text = (STUDIES / template).read_text()
    text = re.sub(r'^fmu = ".*"$', f'fmu = "{fmu.as_posix()}"', text, flags=re.M)
    for key, value in settings.items():
        text = re.sub(rf"^{key} = .*$", f"{key} = {value}", text, flags=re.M)
    text = text.replace('table = "data/rack_stop.csv"', f'table = "{(STUDIES / "data" / "rack_stop.csv").as_posix()}"')
    text = re.sub(r"^variables = \[[^\]]*\]", "variables = " + str(list(outputs)).replace("'", '"'), text, flags=re.M)
    body = "\n".join(f"{k} = {v!r}".replace("'", '"') for k, v in method.items())
    text = re.sub(r"^\[method\]\n(?:[^\[\n].*\n)*", f"[method]\n{body}\n\n", text, flags=re.M)
    text += f'\n[results]\ndir = "{(tmp / str(method["name"])).as_posix()}"\n'
    path = tmp / f"{tag}_{method['name']}.toml"
    path.write_text(text)
    return path


def run(path: Path):
    """(study, results, statistics) of a study file, 2 worker processes, no progress bar."""
    study = load_study(path)
    method = get_method(study.method.name)
    results = run_study(study, method.design(study), progress=False, workers=2)
    return study, results, method.analyze(results, study)
