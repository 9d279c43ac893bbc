"""What a system of FMUs is: components, connections, the master's settings (picklable, FMU-agnostic).

A SystemSpec is the runner spec of a system: the executors send it once to every worker, exactly as they
send a RunnerSpec for one FMU, so isolation, retries, resume and dask need no change. Variables of the
system are addressed as "component.variable" everywhere (tasks, outputs, connections).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

MASTERS = ("jacobi", "gauss-seidel")
EXTRAPOLATIONS = ("constant", "linear")


class SystemDefinitionError(ValueError):
    """A system that cannot run as written; the message is one line naming the key or variable."""


@dataclass(frozen=True)
class Component:
    """One FMU of the system, with the fixed values of its own variables (names without the prefix)."""

    name: str
    fmu: Path
    parameters: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Connection:
    """An output of one component feeding an input of another: "source" -> "target" ("comp.var")."""

    source: str
    target: str

    @property
    def source_component(self) -> str:
        return self.source.split(".", 1)[0]

    @property
    def source_variable(self) -> str:
        return self.source.split(".", 1)[1]

    @property
    def target_component(self) -> str:
        return self.target.split(".", 1)[0]

    @property
    def target_variable(self) -> str:
        return self.target.split(".", 1)[1]


@dataclass
class SystemSpec:
    """Everything a worker needs to build its SystemRunner (the counterpart of fmuq.fmu.RunnerSpec)."""

    components: list[Component]
    connections: list[Connection]
    start: float
    stop: float
    output_interval: float
    communication_step: float
    outputs: list[str]                      # "component.variable"
    master: str = "gauss-seidel"            # "jacobi" | "gauss-seidel"
    extrapolation: str = "constant"         # "constant" (zero-order hold) | "linear"
    parameters: dict = field(default_factory=dict)  # fixed "component.variable" values for every run
    timeout: float | None = None            # soft, checked between communication steps
    reuse: str = "reset"                    # "reset" between runs | "reinstantiate" every component per run
    fmi_type: str = "CoSimulation"          # what a system is to fmuq.preflight (it halves communication_step)
    described_in: str = ""                  # "x.ssp:SystemStructure.ssd" when read from SSP (names it in errors)

    @property
    def step(self) -> float:
        """The co-simulation step, as RunnerSpec.step."""
        return self.communication_step

    @property
    def fmu_paths(self) -> list[Path]:
        """Every component's .fmu file, once each (what a remote worker needs besides this spec)."""
        return list(dict.fromkeys(c.fmu for c in self.components))

    def component(self, name: str) -> Component:
        return next(c for c in self.components if c.name == name)


def split_name(name: str) -> tuple[str, str]:
    """'comp.var.with.dots' -> ('comp', 'var.with.dots'); component names never contain a dot."""
    component, _, variable = name.partition(".")
    return component, variable
