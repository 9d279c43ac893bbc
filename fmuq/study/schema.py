"""The study schema as dataclasses: what a validated study file means (built by loader.load_study).

The loader fills these; nothing here reads TOML or checks input. How one node becomes FMU values is in
realise.py, which the Study delegates to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fmuq.distributions import Distribution, Germ
from fmuq.execution.base import available_cores
from fmuq.fmu import FmuInfo, RunnerSpec, output_grid
from fmuq.study.realise import RunInputs, physical_values, realise_node, runner_spec


class StudyError(ValueError):
    """A study that cannot run as written; the message is one line naming the file and the key."""


@dataclass
class ModelSpec:
    fmu: Path
    start: float
    stop: float
    output_interval: float
    fmi_type: str
    solver: str = "CVode"
    tolerance: float | None = None
    step_size: float | None = None
    communication_step: float | None = None  # CoSimulation doStep size; None: the output interval
    system: Any = None  # a fmuq.system.SystemSpec when [model] names components instead of one FMU


@dataclass
class KLSpec:
    """Karhunen-Loeve options of a stochastic input table (Z(t) replaces the single xi)."""

    kernel: str
    correlation_time: float
    modes: int


@dataclass
class InputTable:
    """A time table; `std` is None for deterministic [inputs] tables (then `mean` holds the values)."""

    time: np.ndarray
    mean: np.ndarray
    std: np.ndarray | None = None


@dataclass
class Uncertain:
    """One uncertain quantity: a parameter/start value with a distribution, or a stochastic input table."""

    name: str
    variable: str
    kind: str  # "parameter" | "input"
    distribution: Distribution | None = None
    params: dict = field(default_factory=dict)
    table: InputTable | None = None
    kl: KLSpec | None = None
    kl_eigenvalues: np.ndarray | None = field(default=None, repr=False)
    kl_modes: np.ndarray | None = field(default=None, repr=False)
    kl_std: np.ndarray | None = field(default=None, repr=False)

    @property
    def germ_names(self) -> list[str]:
        if self.kl is None:
            return [self.name]
        return [f"{self.name}_{k + 1}" for k in range(self.kl.modes)]


@dataclass
class MethodSpec:
    name: str
    options: dict = field(default_factory=dict)


@dataclass
class ReportSpec:
    """[report]: the design-load questions (fmuq.report.design_loads); not part of the digest."""

    limits: dict[str, float] = field(default_factory=dict)   # output -> limit: P(output > limit) over time
    exceedance: list[float] = field(default_factory=list)   # probabilities: the values exceeded with them
    confidence: float = 0.95                                 # of the Monte Carlo intervals


@dataclass
class ExecutionSpec:
    executor: str = "processes"
    workers: int = 1
    timeout: float | None = None
    retries: int = 0
    recycle_after: int | None = None  # None: 500 runs, lengthened for short runs (execution.base.recycle_limit)
    scheduler: str | None = None
    block_size: int | None = None  # runs per checkpoint block; None: what arrives in store.FLUSH_SECONDS
    reuse: str = "reset"          # "reset" (checked by the preflight) | "reinstantiate"
    check_numerics: bool = True   # the preflight's numerical-error check (2 extra nominal runs)
    driver: str = "lean"          # "lean" (fmuq's loops on FMPy's FMI classes) | "fmpy" (simulate_fmu per run)


@dataclass
class Study:
    path: Path
    text: str
    digest: str
    model: ModelSpec
    parameters: dict[str, float | int | bool | str]
    uncertain: list[Uncertain]
    outputs: list[str]
    method: MethodSpec
    execution: ExecutionSpec
    results_dir: Path
    inputs: dict[str, InputTable] = field(default_factory=dict)  # deterministic input tables
    fmu: FmuInfo | None = field(default=None, repr=False)
    report: ReportSpec = field(default_factory=ReportSpec)
    correlation: Any = None     # fmuq.correlation.Nataf of the [correlation] table, or None
    runs_digest: str = ""       # what makes one run from its germ row (study/digest.py; the design left out)

    @property
    def germ_names(self) -> list[str]:
        return [name for u in self.uncertain for name in u.germ_names]

    @property
    def germs(self) -> list[Germ]:
        out = []
        correlated = set(self.correlation.names) if self.correlation is not None else set()
        for u in self.uncertain:
            if u.name in correlated:
                out.append(Germ("hermite"))   # the independent normal u of the Nataf transform
            elif u.distribution is not None:
                out.append(u.distribution.germ)
            else:
                out.extend(Germ("hermite") for _ in u.germ_names)
        return out

    @property
    def distributions(self) -> list[Distribution | None]:
        return [u.distribution for u in self.uncertain for _ in u.germ_names]

    @property
    def n_times(self) -> int:
        """Points of the output grid (as fmuq.fmu.output_grid counts them), without building it."""
        m = self.model
        return int(math.floor((m.stop - m.start) / m.output_interval + 1e-9)) + 1

    @property
    def times(self) -> np.ndarray:
        """The output time grid shared by every run."""
        return output_grid(self.model.start, self.model.stop, self.model.output_interval)

    def realise(self, xi) -> RunInputs:
        """The FMU values of one node xi (d,): physical parameters and realised input tables."""
        return realise_node(self, xi)

    def physical_values(self, xi) -> dict[str, np.ndarray]:
        """Per germ name the physical value of every run (runs,); NaN for input tables and KL modes."""
        return physical_values(self, xi)

    def runner_spec(self) -> RunnerSpec:
        """What every worker needs to build its FmuRunner (fixed parameters travel here, once)."""
        return runner_spec(self)


__all__ = ["ExecutionSpec", "InputTable", "KLSpec", "MethodSpec", "ModelSpec", "ReportSpec", "RunInputs", "Study",
           "StudyError", "Uncertain", "available_cores"]
