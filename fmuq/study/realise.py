"""The realisation of a study's node into FMU values: parameters, input tables, the runner spec.

Functions of a loaded Study (schema.py delegates its realise/physical_values/runner_spec here), so what
one germ vector means for the FMU is written in one place.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fmuq.fmu import RunnerSpec
from fmuq.study.correlated import correlated_values

if TYPE_CHECKING:  # pragma: no cover
    from fmuq.study.schema import Study, Uncertain


@dataclass
class RunInputs:
    """What one node means for the FMU: per-run parameter values and input tables (t, u)."""

    parameters: dict[str, float]
    inputs: dict[str, tuple[np.ndarray, np.ndarray]]


def realise_node(study: Study, xi) -> RunInputs:
    """The FMU values of one node xi (d,): physical parameters and realised input tables."""
    xi = np.asarray(xi, dtype=float).reshape(-1)
    if xi.size != len(study.germ_names):
        raise ValueError(f"germ vector has {xi.size} values, the study has {len(study.germ_names)} germs")
    parameters: dict[str, float] = {}
    inputs = {name: (t.time, t.mean) for name, t in study.inputs.items()}
    correlated = correlated_values(study, xi) if study.correlation is not None else {}
    k = 0
    for u in study.uncertain:
        width = len(u.germ_names)
        part = xi[k:k + width]
        k += width
        if u.name in correlated:
            parameters[u.variable] = float(correlated[u.name][0])
        elif u.kind == "parameter":
            parameters[u.variable] = float(u.distribution.to_physical(part[0]))
        elif u.kl is None:
            inputs[u.variable] = (u.table.time, u.table.mean + u.table.std * part[0])
        else:
            inputs[u.variable] = kl_input(study, u, part)
    return RunInputs(parameters, inputs)


def kl_input(study: Study, u: Uncertain, part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u(t) = mean(t) + std(t) Z(t, xi) on the output grid for a Karhunen-Loeve input."""
    from fmuq.kl import realise
    grid = study.times
    z = realise(u.kl_eigenvalues, u.kl_modes, part)
    mean = np.interp(grid, u.table.time, u.table.mean)
    std = np.interp(grid, u.table.time, u.table.std)
    return grid, mean + std * z


def physical_values(study: Study, xi) -> dict[str, np.ndarray]:
    """Per germ name the physical value of every run (runs,); NaN for input tables and KL modes."""
    xi = np.atleast_2d(np.asarray(xi, dtype=float))
    out: dict[str, np.ndarray] = {}
    correlated = correlated_values(study, xi) if study.correlation is not None else {}
    for k, (name, dist) in enumerate(zip(study.germ_names, study.distributions)):
        if name in correlated:
            out[name] = np.asarray(correlated[name], dtype=float)
        elif dist is None:
            out[name] = np.full(xi.shape[0], np.nan)
        else:
            out[name] = np.asarray(dist.to_physical(xi[:, k]), dtype=float).reshape(-1)
    return out


def runner_spec(study: Study) -> RunnerSpec:
    """What every worker needs to build its FmuRunner (fixed parameters travel here, once)."""
    m = study.model
    if m.system is not None:  # a system of FMUs: its SystemSpec is the runner spec (fmuq.system)
        return dataclasses.replace(m.system, outputs=list(study.outputs), parameters=dict(study.parameters),
                                   timeout=study.execution.timeout, reuse=study.execution.reuse)
    return RunnerSpec(fmu_path=m.fmu, fmi_type=m.fmi_type, start=m.start, stop=m.stop,
                      output_interval=m.output_interval, outputs=list(study.outputs),
                      parameters=dict(study.parameters), solver=m.solver, tolerance=m.tolerance,
                      step_size=m.step_size, timeout=study.execution.timeout,
                      communication_step=m.communication_step, reuse=study.execution.reuse,
                      driver=study.execution.driver)
