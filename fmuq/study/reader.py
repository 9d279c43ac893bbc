"""Typed checks of TOML values and the study file's key vocabulary: one-line StudyErrors naming file and key.

Nothing here knows the FMU (fmu_checks.py does) or builds the schema (loader.py does); a Reader turns a
raw TOML value into a checked Python value or refuses it.
"""

from __future__ import annotations

import difflib
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from fmuq.study.schema import StudyError

EXECUTORS = ("serial", "processes", "dask")
FMI_TYPES = ("CoSimulation", "ModelExchange")
SOLVERS = ("CVode", "Euler")
DRIVERS = ("lean", "fmpy")
KL_KERNELS = ("exponential", "squared_exponential")

TOP_KEYS = {"description", "model", "parameters", "uncertain", "inputs", "outputs", "method", "execution", "results",
            "report", "correlation"}
MODEL_KEYS = {"fmu", "fmi_type", "start", "stop", "output_interval", "communication_step", "solver", "tolerance",
              "step_size"}
SCALAR_KEYS = {"variable", "distribution"}
TABLE_KEYS = {"variable", "table", "time", "mean", "std", "kl"}
KL_KEYS = {"kernel", "correlation_time", "modes"}
INPUT_KEYS = {"table", "time", "values"}
OUTPUT_KEYS = {"variables"}
EXECUTION_KEYS = {"executor", "workers", "timeout", "retries", "recycle_after", "scheduler", "block_size", "reuse",
                  "check_numerics", "driver"}
REUSE_MODES = ("reset", "reinstantiate")
RESULTS_KEYS = {"dir"}
REPORT_KEYS = {"limits", "exceedance", "confidence"}
RESERVED_NAMES = {"run", "time", "status", "message", "seconds"}  # fixed names of the results dataset


@dataclass
class Reader:
    """Checks values of one study file; every message starts with the file's path."""

    path: Path
    files: dict[str, str] = field(default_factory=dict)  # referenced data files -> sha256, for the digest

    @property
    def base(self) -> Path:
        """The folder relative paths in the study are resolved against."""
        return self.path.resolve().parent

    def fail(self, where: str, message: str) -> StudyError:
        return StudyError(f"{self.path}: {where}: {message}" if where else f"{self.path}: {message}")

    def keys(self, where: str, table: dict, allowed: set[str]) -> None:
        for key in table:
            if key not in allowed:
                close = suggest(key, sorted(allowed), n=1)
                hint = f"did you mean {close[0]!r}?" if close else f"valid keys: {', '.join(sorted(allowed))}"
                raise self.fail(where, f"unknown key {key!r}; {hint}")

    def table(self, where: str, value: Any) -> dict:
        if not isinstance(value, dict):
            raise self.fail(where, f"must be a table, got {type(value).__name__} {value!r}")
        return value

    def number(self, where: str, value: Any, positive: bool = False, minimum: float | None = None) -> float:
        """A finite int or float; a quoted number ("0.05") or a boolean is refused, not converted."""
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(where, f"must be a finite number, got {value!r}")
        if positive and not value > 0:
            raise self.fail(where, f"must be > 0, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.fail(where, f"must be >= {minimum:g}, got {value!r}")
        return float(value)

    def integer(self, where: str, value: Any, minimum: int, maximum: int | None = None) -> int:
        """A TOML integer (7.5, 7.0 and "7" are refused) in [minimum, maximum]."""
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum or (
                maximum is not None and value > maximum):
            valid = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"
            raise self.fail(where, f"must be an integer {valid}, got {value!r}")
        return value

    def boolean(self, where: str, value: Any) -> bool:
        if not isinstance(value, bool):
            raise self.fail(where, f"must be true or false, got {value!r}")
        return value

    def string(self, where: str, value: Any, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(value, str) or not value:
            raise self.fail(where, f"must be a non-empty string, got {value!r}")
        if "\0" in value:
            raise self.fail(where, f"must not contain a NUL character, got {value!r}")
        if choices is not None and value not in choices:
            close = suggest(value, choices, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise self.fail(where, f"{value!r} is not valid; {hint}valid: {', '.join(choices)}")
        return value

    def resolve(self, value: str) -> Path:
        """A path of the study, relative to the study file's folder."""
        p = Path(value).expanduser()
        return Path(os.path.normpath(p if p.is_absolute() else self.base / p))


def suggest(name: str, candidates, n: int = 3) -> list[str]:
    """The closest candidates to a misspelt name; a difference of case only ('K1' for 'k1') comes first."""
    candidates = list(candidates)
    same = [c for c in candidates if c.casefold() == name.casefold() and c != name]
    folded: dict[str, list[str]] = {}
    for c in candidates:
        folded.setdefault(c.casefold(), []).append(c)
    close = [c for f in difflib.get_close_matches(name.casefold(), list(folded), n=n, cutoff=0.5) for c in folded[f]]
    return (same + [c for c in close if c not in same and c != name])[:n]


def flatten(table: dict, leaf: Callable[[dict], bool], duplicate: Callable[[str], Exception] | None = None) -> dict:
    """Undo TOML's dotted keys: `spring.c = 1` parses as {'spring': {'c': 1}}; fmuq means 'spring.c'.

    A quoted key and a dotted key naming the same thing (`"spring.c" = 1` and `spring.c = 2`) would make
    one of them win silently: duplicate(name) builds the error raised instead.
    """
    out: dict = {}
    for key, value in table.items():
        pairs = flatten(value, leaf, duplicate).items() if isinstance(value, dict) and not leaf(value) else None
        for name, inner in ([(f"{key}.{sub}", v) for sub, v in pairs] if pairs is not None else [(key, value)]):
            if name in out and duplicate is not None:
                raise duplicate(name)
            out[name] = inner
    return out


def is_entry(value: dict) -> bool:
    """An [uncertain.x] / [inputs.x] entry is empty or holds a non-table value (a namespace holds only tables)."""
    return not value or any(not isinstance(v, dict) for v in value.values())


def fmt(x: float | None, missing: str = "-inf") -> str:
    """A bound for a message: None is the open side."""
    return missing if x is None else f"{x:g}"
