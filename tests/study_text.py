"""Study files of studies/ for the tests: the text rewritten (its FMU path, its [method] table and its results
folder replaced), then run and analysed (shared by the pendulum, Mass_Damper and wheel-loader study tests)."""
from __future__ import annotations

import re
from pathlib import Path

from fmuq.methods import get_method
from fmuq.orchestrate import run_study
from fmuq.study import load_study

STUDIES = Path(__file__).resolve().parents[1] / "studies"


def rewrite_study(text: str, fmu: Path, method: dict[str, object], results_dir: Path) -> str:
    """The study text with `fmu = ...`, the [method] table and [results] dir set for the test."""
    text = re.sub(r'^fmu = ".*"$', f'fmu = "{fmu.as_posix()}"', text, flags=re.M)
    body = "\n".join(f"{k} = {v!r}".replace("'", '"') for k, v in method.items())
    text = re.sub(r"^\[method\]\n(?:[^\[\n].*\n)*", f"[method]\n{body}\n\n", text, flags=re.M)
    return text + f'\n[results]\ndir = "{results_dir.as_posix()}"\n'


def run(path: Path):
    """(study, results, statistics) of a study file, 2 worker processes, no progress bar."""
    study = load_study(path)
    method = get_method(study.method.name)
    results = run_study(study, method.design(study), progress=False, workers=2)
    return study, results, method.analyze(results, study)
