"""Checks of study values against the FMU's modelDescription: names, causality, types, ranges, supports.

Without an FMU (load_study(check_fmu=False)) every check passes and returns None for the variable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.special import ndtr

from fmuq.distributions import Distribution
from fmuq.fmu import FmuInfo
from fmuq.fmu.model import RECORDABLE_TYPES, Variable
from fmuq.study.reader import Reader, fmt, suggest

TAIL_MASS = 1e-9  # an unbounded distribution may put at most this probability outside the variable's min/max
# what the FMI types can hold: FMI 2.0 Integer and Enumeration are 32-bit, FMI 3.0 names its widths
INTEGER_RANGES = {
    "Integer": (-2**31, 2**31 - 1), "Int8": (-2**7, 2**7 - 1), "UInt8": (0, 2**8 - 1),
    "Int16": (-2**15, 2**15 - 1), "UInt16": (0, 2**16 - 1), "Int32": (-2**31, 2**31 - 1), "UInt32": (0, 2**32 - 1),
    "Int64": (-2**63, 2**63 - 1), "UInt64": (0, 2**64 - 1),
}


@dataclass
class FmuChecks:
    """The modelDescription side of the validation (info is None when the FMU is not checked)."""

    reader: Reader
    info: FmuInfo | None = None

    def variable(self, where: str, name: Any) -> Variable | None:
        if not isinstance(name, str) or not name:
            raise self.reader.fail(where, f"variable must be a non-empty string, got {name!r}")
        if self.info is None:
            return None
        var = self.info.variable(name)
        if var is None:
            close = suggest(name, self.info.variables, n=3)
            hint = ("closest: " + ", ".join(repr(n) for n in close)) if close else \
                "`fmuq inspect` lists the FMU's variables"
            raise self.reader.fail(where, f"variable {name!r} is not in {self.info.path.name}; {hint}")
        return var

    def settable(self, where: str, name: str) -> Variable | None:
        var = self.variable(where, name)
        if var is not None:
            reason = var.why_not_settable()
            if reason:
                raise self.reader.fail(where, f"variable {name!r} cannot be set: it {reason} "
                                              f"(causality={var.causality}, variability={var.variability})")
        return var

    def input_variable(self, where: str, name: str) -> Variable | None:
        var = self.variable(where, name)
        if var is not None:
            if var.causality != "input":
                raise self.reader.fail(where, f"variable {name!r} has causality {var.causality!r}; a time table "
                                              f"needs an input; inputs: {', '.join(self.names('input')) or 'none'}")
            if not var.is_real or var.shape:
                raise self.reader.fail(where, f"input {name!r} has type {var.type}; time tables need a scalar Real")
        return var

    def names(self, causality: str) -> list[str]:
        return [v.name for v in self.info.variables.values() if v.causality == causality] if self.info else []

    def fixed_value(self, where: str, var: Variable | None, value: Any):
        """A [parameters] value of the variable's FMI type, within its min/max."""
        fail = self.reader.fail
        if isinstance(value, (dict, list)):
            raise fail(where, f"must be a number, boolean or string, got {value!r}")
        if var is None:
            return value
        kind = var.type
        if kind == "Boolean":
            if not isinstance(value, bool):
                raise fail(where, f"{var.name!r} is Boolean: use true or false, got {value!r}")
            return value
        if kind == "String":
            if not isinstance(value, str):
                raise fail(where, f"{var.name!r} is String: use a quoted string, got {value!r}")
            if "\0" in value:
                raise fail(where, f"{var.name!r} is String: a NUL character would cut it short in C; remove it")
            return value
        if kind in RECORDABLE_TYPES - {"Boolean"} and not var.is_real:
            if isinstance(value, bool) or not isinstance(value, int):
                raise fail(where, f"{var.name!r} is {kind}: use an integer, got {value!r}")
            self.integer_fits(where, var, value)
        elif var.is_real:
            value = self.reader.number(where, value)
        else:
            raise fail(where, f"{var.name!r} has type {kind}, which fmuq cannot set")
        if var.min is not None and value < var.min or var.max is not None and value > var.max:
            raise fail(where, f"{value!r} is outside {var.name!r}'s range [{fmt(var.min)}, {fmt(var.max, 'inf')}]")
        return value

    def integer_fits(self, where: str, var: Variable, value: int) -> None:
        """The value fits the FMI integer type (int32 for FMI 2.0) and names an item of an Enumeration."""
        fmi3 = self.info is not None and str(self.info.fmi_version).startswith("3")
        kind = "Int64" if var.type == "Enumeration" and fmi3 else ("Integer" if var.type == "Enumeration"
                                                                    else var.type)
        lo, hi = INTEGER_RANGES.get(kind, INTEGER_RANGES["Int64"])
        if not lo <= value <= hi:
            raise self.reader.fail(where, f"{value} does not fit {var.name!r} ({var.type}, FMI "
                                          f"{'3.0' if fmi3 else '2.0'}): valid: an integer in [{lo}, {hi}]")
        if var.type == "Enumeration" and var.items is not None and value not in var.items:
            raise self.reader.fail(where, f"{value} is not an item of {var.name!r}'s enumeration; valid: "
                                          f"{', '.join(str(i) for i in var.items)}")

    def support_within(self, where: str, var: Variable, dist: Distribution) -> None:
        """The distribution's support lies within the variable's min/max (unbounded tails: TAIL_MASS)."""
        lo, hi = dist.support
        for bound, side in ((var.min, "below"), (var.max, "above")):
            if bound is None:
                continue
            edge = lo if side == "below" else hi
            outside = edge < bound if side == "below" else edge > bound
            if not outside:
                continue
            mass = float(dist.cdf(bound)) if side == "below" else 1.0 - float(dist.cdf(bound))
            if math.isfinite(edge) or mass > TAIL_MASS:
                raise self.reader.fail(where, f"{dist.name} support [{fmt(lo)}, {fmt(hi, 'inf')}] puts probability "
                                              f"{mass:.3g} {side} {var.name!r}'s "
                                              f"{'min' if side == 'below' else 'max'} = {fmt(bound)}; valid: a "
                                              f"distribution within [{fmt(var.min)}, {fmt(var.max, 'inf')}]")

    def within_range(self, where: str, var: Variable | None, mean: np.ndarray, std: np.ndarray | None) -> None:
        """Every time point of an input table respects the input's min/max (normal tails: TAIL_MASS)."""
        if var is None:
            return
        s = np.zeros_like(mean) if std is None else std
        for bound, sign, label in ((var.min, -1.0, "min"), (var.max, 1.0, "max")):
            if bound is None:
                continue
            z = sign * (mean - bound) / np.where(s > 0, s, np.inf)
            over = (sign * (mean - bound) > 0) | ((s > 0) & (ndtr(z) > TAIL_MASS))
            if np.any(over):
                i = int(np.argmax(over))
                raise self.reader.fail(where, f"at row {i + 1} the input exceeds {var.name!r}'s {label} = {fmt(bound)}")
