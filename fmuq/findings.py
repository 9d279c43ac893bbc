"""Findings: what fmuq checked about its own numbers, and the warnings it has for the user.

Every check (a method's fit quality, the design, the survivors after failures, the model's numerical error,
instance reuse ...) reports through this one channel, so a warning reaches summary.md and the CLI's final
lines whichever stage raised it. A Finding names the output, the time and the value it is about and says
what to change. The statistics dataset stores them as JSON in two attributes:

    attrs["findings"]  JSON list of Finding dicts (possibly empty)
    attrs["checks"]    JSON list of the check names that ran ("Warnings: None." needs at least one)
    attrs["warnings"]  the findings as text, one line each (older readers; kept in step by store())

Checks that run before the statistics exist (e.g. before the design runs) put their findings and check names
into the results dataset's attrs the same way (store(results, ...)); the methods carry them over into the
statistics (collect()).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Iterable, MutableMapping, Sequence

FINDINGS_ATTR = "findings"
CHECKS_ATTR = "checks"
WARNINGS_ATTR = "warnings"


@dataclass(frozen=True)
class Finding:
    """One warning: which check found what, where (output, time), how big (value against limit), what to do.

    check: short machine name of the check ("loo", "design", "duplicate_nodes", "survivors", "mc_interval",
    "numerical_error", "reuse", ...); message: what was found (one line, without the advice); advice: what
    to change in the study (one clause). output/time/value/limit are None when they do not apply.
    """

    check: str
    message: str
    advice: str = ""
    output: str | None = None
    time: float | None = None
    value: float | None = None
    limit: float | None = None
    extra: dict = field(default_factory=dict)

    def line(self) -> str:
        """The finding as one line: '[check] output at t = T s: message; advice'."""
        where = ""
        if self.output is not None:
            where = self.output
        if self.time is not None:
            where += (" at " if where else "at ") + f"t = {self.time:.6g} s"
        text = f"[{self.check}] " + (f"{where}: " if where else "") + self.message
        if self.advice:
            text += f"; {self.advice}"
        return " ".join(text.split())

    def to_dict(self) -> dict:
        out = {k: v for k, v in asdict(self).items() if v is not None and v != {}}
        for key in ("time", "value", "limit"):
            if key in out and not math.isfinite(out[key]):
                out[key] = str(out[key])           # JSON has no inf/nan
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "Finding":
        values = dict(data)
        for key in ("time", "value", "limit"):
            if isinstance(values.get(key), str):
                values[key] = float(values[key])
        known = {k: values[k] for k in ("check", "message", "advice", "output", "time", "value", "limit", "extra")
                 if k in values}
        return cls(**known)


def load(attrs: MutableMapping) -> list[Finding]:
    """The findings stored in a dataset's attrs (an xr.Dataset's .attrs or any mapping); [] if none."""
    text = attrs.get(FINDINGS_ATTR)
    if not text:
        return []
    return [Finding.from_dict(d) for d in json.loads(str(text))]


def checks(attrs: MutableMapping) -> list[str]:
    """The names of the checks that ran ([] for statistics written before findings existed)."""
    text = attrs.get(CHECKS_ATTR)
    return list(json.loads(str(text))) if text else []


def store(attrs: MutableMapping, findings: Iterable[Finding], checked: Iterable[str] = ()) -> None:
    """Add findings and check names to attrs (appending to what is there; duplicates are kept once)."""
    have = load(attrs)
    for f in findings:
        if f not in have:
            have.append(f)
    done = checks(attrs)
    for name in list(checked) + [f.check for f in have]:
        if name not in done:
            done.append(name)
    attrs[FINDINGS_ATTR] = json.dumps([f.to_dict() for f in have])
    attrs[CHECKS_ATTR] = json.dumps(done)
    attrs[WARNINGS_ATTR] = "\n".join(f.line() for f in have)


def collect(target: MutableMapping, *sources: MutableMapping) -> None:
    """Carry the findings and checks of other datasets' attrs (e.g. the results) into target."""
    for src in sources:
        store(target, load(src), checks(src))


def lines(attrs: MutableMapping) -> list[str]:
    """Warnings as display lines: the findings, then any line of the 'warnings' text that is not one of them
    (statistics of an older fmuq, or a tool that appended text); [] when nothing was found."""
    shown = [f.line() for f in load(attrs)]
    legacy = str(attrs.get(WARNINGS_ATTR, "") or "").strip()
    return shown + [w for w in legacy.splitlines() if w.strip() and w not in shown]


def verdict(attrs: MutableMapping) -> str | None:
    """'None.' when checks ran and found nothing, a 'not checked' note when none ran, None when there are
    warnings (then show lines())."""
    if lines(attrs):
        return None
    done = checks(attrs)
    if done:
        return f"None. (checked: {', '.join(done)})"
    return "Not checked (these statistics were written without fmuq's checks)."


def worst(output: str, times: Sequence[float], values: Sequence[float], limit: float, check: str,
          what: str, advice: str, larger_is_worse: bool = True) -> Finding | None:
    """One finding for the worst time of an output where values exceed limit (None if nowhere).

    A per-time quantity (e.g. the LOO error at 101 times) becomes one line per output: the worst value, its
    time, and at how many of the times it exceeds the limit.
    """
    import numpy as np
    v = np.asarray(values, float)
    bad = (v > limit) if larger_is_worse else (v < limit)
    bad &= ~np.isnan(v)
    if not bad.any():
        return None
    masked = np.where(bad, v, -np.inf if larger_is_worse else np.inf)
    k = int(np.argmax(masked) if larger_is_worse else np.argmin(masked))
    count = int(bad.sum())
    cmp = ">" if larger_is_worse else "<"
    msg = f"{what} {v[k]:.3g} {cmp} {limit:.3g} (at {count} of {len(v)} time(s))"
    return Finding(check, msg, advice, output=output, time=float(times[k]), value=float(v[k]),
                   limit=float(limit), extra={"times_exceeding": count})
