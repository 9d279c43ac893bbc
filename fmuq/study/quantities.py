"""The [uncertain.*] and [inputs.*] tables: distributions, stochastic and deterministic input tables, KL.

Also the cross-table checks that one FMU variable is set once and that results names do not collide.
"""

from __future__ import annotations

import numpy as np

from fmuq.distributions import DISTRIBUTION_PARAMETERS, OPTIONAL_PARAMETERS, make_distribution
from fmuq.fmu import output_grid
from fmuq.study.fmu_checks import FmuChecks
from fmuq.study.reader import (INPUT_KEYS, KL_KERNELS, KL_KEYS, RESERVED_NAMES, SCALAR_KEYS, TABLE_KEYS, Reader,
                               flatten, is_entry)
from fmuq.study.schema import InputTable, KLSpec, ModelSpec, Uncertain
from fmuq.study.tables import time_table


def read_inputs(r: Reader, fmu: FmuChecks, t: dict, model: ModelSpec) -> dict[str, InputTable]:
    """Deterministic [inputs.<variable>] time tables."""
    out = {}
    for name, entry in flatten(t, is_entry, _twice(r, "inputs")).items():
        where = f"[inputs.{name}]"
        entry = r.table(where, entry)
        r.keys(where, entry, INPUT_KEYS)
        var = fmu.input_variable(where, name)
        cols = time_table(r, where, entry, ("time", "values"), model)
        fmu.within_range(where, var, cols["values"], None)
        out[name] = InputTable(cols["time"], cols["values"])
    return out


def read_uncertain(r: Reader, fmu: FmuChecks, t: dict, model: ModelSpec) -> list[Uncertain]:
    """The [uncertain.<name>] quantities in file order."""
    out = []
    for name, entry in flatten(t, is_entry, _twice(r, "uncertain")).items():
        where = f"[uncertain.{name}]"
        entry = r.table(where, entry)
        if "table" in entry or "time" in entry:
            out.append(stochastic_input(r, fmu, where, name, entry, model))
        else:
            out.append(scalar(r, fmu, where, name, entry))
    return out


def _twice(r: Reader, table: str):
    """The error for [table.a.b] given both as a quoted and as a dotted name."""
    return lambda name: r.fail(f"[{table}.{name}]", "is given twice (once as a quoted and once as a dotted "
                                                    "name); keep one")


def scalar(r: Reader, fmu: FmuChecks, where: str, name: str, t: dict) -> Uncertain:
    """An uncertain parameter or start value with a distribution."""
    if "distribution" not in t:
        raise r.fail(where, "missing key 'distribution' (or 'table'/'time' for a stochastic input); "
                            f"valid distributions: {', '.join(DISTRIBUTION_PARAMETERS)}")
    dist_name = r.string(f"{where} distribution", t["distribution"], tuple(DISTRIBUTION_PARAMETERS))
    params = {k: v for k, v in t.items() if k not in SCALAR_KEYS}
    if dist_name != "scipy":
        optional = OPTIONAL_PARAMETERS.get(dist_name, ())
        r.keys(where, params, set(DISTRIBUTION_PARAMETERS[dist_name]) | set(optional))
    for key, value in params.items():  # no coercion: "10500" is a string, not the number 10500
        if dist_name == "scipy" and key in ("dist", "germ"):
            r.string(f"{where} {key}", value)
        else:
            r.number(f"{where} {key}", value)
    variable = t.get("variable", name)
    var = fmu.settable(where, variable)
    try:
        dist = make_distribution(dist_name, **params)
    except ValueError as exc:
        raise r.fail(where, str(exc)) from None
    if var is not None:
        if not var.is_real:
            raise r.fail(where, f"variable {variable!r} has type {var.type}; continuous distributions "
                                "need a Real (Float64/Float32) variable")
        fmu.support_within(where, var, dist)
    return Uncertain(name=name, variable=variable, kind="parameter", distribution=dist, params=params)


def stochastic_input(r: Reader, fmu: FmuChecks, where: str, name: str, t: dict, model: ModelSpec) -> Uncertain:
    """An input table u(t) = mean(t) + std(t) xi, or with [.kl] a Karhunen-Loeve random process."""
    if "distribution" in t:
        raise r.fail(where, "an input table takes no 'distribution': u(t) = mean(t) + std(t) * xi with "
                            "xi standard normal (remove 'distribution', or drop 'table'/'time')")
    r.keys(where, t, TABLE_KEYS)
    variable = t.get("variable", name)
    var = fmu.input_variable(where, variable)
    cols = time_table(r, where, t, ("time", "mean", "std"), model)
    if np.any(cols["std"] < 0):
        raise r.fail(f"{where} std", "must be >= 0 at every time")
    fmu.within_range(where, var, cols["mean"], cols["std"])
    u = Uncertain(name=name, variable=variable, kind="input",
                  table=InputTable(cols["time"], cols["mean"], cols["std"]))
    if "kl" in t:
        karhunen_loeve(r, f"{where}.kl", r.table(f"{where}.kl", t["kl"]), u, model)
    return u


def karhunen_loeve(r: Reader, where: str, t: dict, u: Uncertain, model: ModelSpec) -> None:
    """The KL options of u and its modes on the output grid."""
    r.keys(where, t, KL_KEYS)
    for key in ("correlation_time", "modes"):
        if key not in t:
            raise r.fail(where, f"missing key {key!r}")
    u.kl = KLSpec(kernel=r.string(f"{where} kernel", t.get("kernel", "exponential"), KL_KERNELS),
                  correlation_time=r.number(f"{where} correlation_time", t["correlation_time"], positive=True),
                  modes=r.integer(f"{where} modes", t["modes"], 1))
    from fmuq.kl import kl_modes
    grid = output_grid(model.start, model.stop, model.output_interval)
    # Expand std(t) Z(t), not Z: the modes then sit where the input scatters (short impacts waste no
    # modes on quiet time); the process is the same, only which modes are kept changes.
    u.kl_std = np.interp(grid, u.table.time, u.table.std)
    try:
        u.kl_eigenvalues, u.kl_modes = kl_modes(grid, u.kl.kernel, u.kl.correlation_time, u.kl.modes,
                                                std=u.kl_std)
    except ValueError as exc:
        raise r.fail(where, " ".join(str(exc).split())) from None


def no_duplicates(r: Reader, parameters: dict, inputs: dict, uncertain: list[Uncertain]) -> None:
    """One FMU variable is set in one place only."""
    seen = {name: "[parameters]" for name in parameters}
    seen.update({name: f"[inputs.{name}]" for name in inputs})
    for u in uncertain:
        where = f"[uncertain.{u.name}]"
        if u.variable in seen:
            raise r.fail(where, f"variable {u.variable!r} is already set in {seen[u.variable]}")
        seen[u.variable] = where


def distinct_names(r: Reader, uncertain: list[Uncertain], outputs: list[str]) -> None:
    """Germ labels and outputs share one results dataset: names must not collide there."""
    taken = {name: "a reserved name of the results" for name in RESERVED_NAMES}
    taken.update({name: f"the output {name!r}" for name in outputs})
    for u in uncertain:
        for germ in u.germ_names:
            for name in (germ, f"xi_{germ}"):
                if name in taken:
                    raise r.fail(f"[uncertain.{u.name}]", f"the results name {name!r} collides with "
                                                          f"{taken[name]}; rename the quantity")
                taken[name] = f"[uncertain.{u.name}]"
