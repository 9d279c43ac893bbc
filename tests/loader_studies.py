"""Shorter copies of the wheel-loader study files for the tests: the study text rewritten for a given FMU,
time window, outputs, [method] table and results folder (shared by
test_wheel_loader_study.py and test_wheel_loader_many.py)."""
from __future__ import annotations

import re
from pathlib import Path

from study_text import STUDIES, rewrite_study, run  # noqa: F401  (run: the tests import it from here)


def study_variant(template: str, tmp: Path, fmu: Path, method: dict[str, object], outputs: list[str],
                  settings: dict[str, object], tag: str) -> Path:
    """studies/<template> with `key = value` lines replaced by settings (start, stop, modes ...)."""
    text = (STUDIES / template).read_text()
    for key, value in settings.items():
        text = re.sub(rf"^{key} = .*$", f"{key} = {value}", text, flags=re.M)
    text = text.replace('table = "data/rack_stop.csv"', f'table = "{(STUDIES / "data" / "rack_stop.csv").as_posix()}"')
    text = re.sub(r"^variables = \[[^\]]*\]", "variables = " + str(list(outputs)).replace("'", '"'), text, flags=re.M)
    text = rewrite_study(text, fmu, method, tmp / str(method["name"]))
    path = tmp / f"{tag}_{method['name']}.toml"
    path.write_text(text)
    return path

