"""The design a method hands to the orchestrator: which germ values to run, and why."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Plan:
    """One row of `germ` per run; `info` goes into the results' attributes (rule, order, condition ...)."""

    method: str
    germ: np.ndarray
    germ_names: list[str]
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.germ = np.atleast_2d(np.asarray(self.germ, dtype=float))
        if self.germ.shape[1] != len(self.germ_names):
            raise ValueError(
                f"plan has {self.germ.shape[1]} germ columns but {len(self.germ_names)} germ names")

    @property
    def runs(self) -> int:
        return self.germ.shape[0]


def plan_with_nominal(method: str, study, xi: np.ndarray, info: dict, nominal: bool) -> Plan:
    """The design `xi` plus, when asked, the nominal run (germ at its mean) as the LAST row.

    Every sampling method appends it the same way, so the statistics can leave it out by index
    (info["nominal_run"], -1 without one).
    """
    xi = np.atleast_2d(np.asarray(xi, dtype=float))
    info = {**info, "nominal_run": int(len(xi)) if nominal else -1}
    if nominal:
        xi = np.vstack([xi, [[g.mean for g in study.germs]]])
    return Plan(method=method, germ=xi, germ_names=list(study.germ_names), info=info)
