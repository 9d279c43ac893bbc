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
