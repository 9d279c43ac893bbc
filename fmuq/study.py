"""TOML study file -> typed Study, checked against the FMU's modelDescription before anything runs.

Every problem is raised as one StudyError whose one-line message names the file, the table/key or the
variable, and what would be valid. The schema is documented in docs/study-file.md.
"""

from __future__ import annotations

import csv
import difflib
import hashlib
import importlib.util
import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import ndtr

from fmuq.distributions import DISTRIBUTION_PARAMETERS, Distribution, Germ, make_distribution
from fmuq.fmu import FmuError, FmuInfo, RunnerSpec, open_fmu, output_grid, sha256_file
from fmuq.fmu.model import RECORDABLE_TYPES, Variable

EXECUTORS = ("serial", "processes", "dask")
FMI_TYPES = ("CoSimulation", "ModelExchange")
SOLVERS = ("CVode", "Euler")
KL_KERNELS = ("exponential", "squared_exponential")
TAIL_MASS = 1e-9  # an unbounded distribution may put at most this probability outside the variable's min/max

TOP_KEYS = {"description", "model", "parameters", "uncertain", "inputs", "outputs", "method", "execution", "results"}
MODEL_KEYS = {"fmu", "fmi_type", "start", "stop", "output_interval", "solver", "tolerance", "step_size"}
SCALAR_KEYS = {"variable", "distribution"}
TABLE_KEYS = {"variable", "table", "time", "mean", "std", "kl"}
KL_KEYS = {"kernel", "correlation_time", "modes"}
INPUT_KEYS = {"table", "time", "values"}
OUTPUT_KEYS = {"variables"}
EXECUTION_KEYS = {"executor", "workers", "timeout", "retries", "recycle_after", "scheduler", "block_size"}
RESULTS_KEYS = {"dir"}
RESERVED_NAMES = {"run", "time", "status", "message", "seconds"}  # fixed names of the results dataset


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
class ExecutionSpec:
    executor: str = "processes"
    workers: int = 1
    timeout: float | None = None
    retries: int = 0
    recycle_after: int = 500
    scheduler: str | None = None
    block_size: int = 16


@dataclass
class RunInputs:
    """What one node means for the FMU: per-run parameter values and input tables (t, u)."""

    parameters: dict[str, float]
    inputs: dict[str, tuple[np.ndarray, np.ndarray]]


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

    @property
    def germ_names(self) -> list[str]:
        return [name for u in self.uncertain for name in u.germ_names]

    @property
    def germs(self) -> list[Germ]:
        out = []
        for u in self.uncertain:
            if u.distribution is not None:
                out.append(u.distribution.germ)
            else:
                out.extend(Germ("hermite") for _ in u.germ_names)
        return out

    @property
    def distributions(self) -> list[Distribution | None]:
        return [u.distribution for u in self.uncertain for _ in u.germ_names]

    @property
    def times(self) -> np.ndarray:
        """The output time grid shared by every run."""
        return output_grid(self.model.start, self.model.stop, self.model.output_interval)

    def realise(self, xi) -> RunInputs:
        """The FMU values of one node xi (d,): physical parameters and realised input tables."""
        xi = np.asarray(xi, dtype=float).reshape(-1)
        if xi.size != len(self.germ_names):
            raise ValueError(f"germ vector has {xi.size} values, the study has {len(self.germ_names)} germs")
        parameters: dict[str, float] = {}
        inputs = {name: (t.time, t.mean) for name, t in self.inputs.items()}
        k = 0
        for u in self.uncertain:
            width = len(u.germ_names)
            part = xi[k:k + width]
            k += width
            if u.kind == "parameter":
                parameters[u.variable] = float(u.distribution.to_physical(part[0]))
            elif u.kl is None:
                inputs[u.variable] = (u.table.time, u.table.mean + u.table.std * part[0])
            else:
                inputs[u.variable] = self._kl_input(u, part)
        return RunInputs(parameters, inputs)

    def _kl_input(self, u: Uncertain, part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        from fmuq.kl import realise
        grid = self.times
        z = realise(u.kl_eigenvalues, u.kl_modes, part)
        mean = np.interp(grid, u.table.time, u.table.mean)
        std = np.interp(grid, u.table.time, u.table.std)
        return grid, mean + std * z

    def physical_values(self, xi) -> dict[str, np.ndarray]:
        """Per germ name the physical value of every run (runs,); NaN for input tables and KL modes."""
        xi = np.atleast_2d(np.asarray(xi, dtype=float))
        out: dict[str, np.ndarray] = {}
        for k, (name, dist) in enumerate(zip(self.germ_names, self.distributions)):
            if dist is None:
                out[name] = np.full(xi.shape[0], np.nan)
            else:
                out[name] = np.asarray(dist.to_physical(xi[:, k]), dtype=float).reshape(-1)
        return out

    def runner_spec(self) -> RunnerSpec:
        """What every worker needs to build its FmuRunner (fixed parameters travel here, once)."""
        m = self.model
        return RunnerSpec(fmu_path=m.fmu, fmi_type=m.fmi_type, start=m.start, stop=m.stop,
                          output_interval=m.output_interval, outputs=list(self.outputs),
                          parameters=dict(self.parameters), solver=m.solver, tolerance=m.tolerance,
                          step_size=m.step_size, timeout=self.execution.timeout)


# ---------------------------------------------------------------- small checking helpers

class _Checker:
    """Builds one-line messages that always start with the study file's path."""

    def __init__(self, path: Path):
        self.path = path

    def fail(self, where: str, message: str) -> StudyError:
        return StudyError(f"{self.path}: {where}: {message}" if where else f"{self.path}: {message}")

    def keys(self, where: str, table: dict, allowed: set[str]) -> None:
        for key in table:
            if key not in allowed:
                close = difflib.get_close_matches(key, sorted(allowed), n=1, cutoff=0.5)
                hint = f"did you mean {close[0]!r}?" if close else f"valid keys: {', '.join(sorted(allowed))}"
                raise self.fail(where, f"unknown key {key!r}; {hint}")

    def table(self, where: str, value: Any) -> dict:
        if not isinstance(value, dict):
            raise self.fail(where, f"must be a table, got {type(value).__name__} {value!r}")
        return value

    def number(self, where: str, value: Any, positive: bool = False, minimum: float | None = None) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(where, f"must be a finite number, got {value!r}")
        if positive and not value > 0:
            raise self.fail(where, f"must be > 0, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.fail(where, f"must be >= {minimum:g}, got {value!r}")
        return float(value)

    def integer(self, where: str, value: Any, minimum: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise self.fail(where, f"must be an integer >= {minimum}, got {value!r}")
        return value

    def string(self, where: str, value: Any, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(value, str) or not value:
            raise self.fail(where, f"must be a non-empty string, got {value!r}")
        if choices is not None and value not in choices:
            close = difflib.get_close_matches(value, choices, n=1, cutoff=0.5)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise self.fail(where, f"{value!r} is not valid; {hint}valid: {', '.join(choices)}")
        return value


def _flatten(table: dict, leaf) -> dict:
    """Undo TOML's dotted keys: `spring.c = 1` parses as {'spring': {'c': 1}}; fmuq means 'spring.c'."""
    out = {}
    for key, value in table.items():
        if isinstance(value, dict) and not leaf(value):
            for sub, inner in _flatten(value, leaf).items():
                out[f"{key}.{sub}"] = inner
        else:
            out[key] = value
    return out


def _is_entry(value: dict) -> bool:
    """An [uncertain.x] / [inputs.x] entry is empty or holds a non-table value (a namespace holds only tables)."""
    return not value or any(not isinstance(v, dict) for v in value.values())


# ---------------------------------------------------------------- the loader

def load_study(path: Path | str, check_fmu: bool = True) -> Study:
    """Parse, validate and resolve a study file; raises StudyError (one line) on any problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StudyError(f"{path}: study file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError(f"{path}: cannot read the study file: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: invalid TOML: {' '.join(str(exc).split())}") from None
    return _Loader(path, text, data, check_fmu).load()


class _Loader:
    def __init__(self, path: Path, text: str, data: dict, check_fmu: bool):
        self.path, self.text, self.data, self.check_fmu = path, text, data, check_fmu
        self.c = _Checker(path)
        self.base = path.resolve().parent
        self.info: FmuInfo | None = None
        self.files: dict[str, str] = {}  # referenced data files -> sha256, for the digest

    # -- helpers that need the FMU

    def variable(self, where: str, name: Any) -> Variable | None:
        if not isinstance(name, str) or not name:
            raise self.c.fail(where, f"variable must be a non-empty string, got {name!r}")
        if self.info is None:
            return None
        var = self.info.variable(name)
        if var is None:
            close = difflib.get_close_matches(name, list(self.info.variables), n=3, cutoff=0.5)
            hint = ("closest: " + ", ".join(repr(n) for n in close)) if close else \
                "`fmuq inspect` lists the FMU's variables"
            raise self.c.fail(where, f"variable {name!r} is not in {self.info.path.name}; {hint}")
        return var

    def settable(self, where: str, name: str) -> Variable | None:
        var = self.variable(where, name)
        if var is not None:
            reason = var.why_not_settable()
            if reason:
                raise self.c.fail(where, f"variable {name!r} cannot be set: it {reason} "
                                         f"(causality={var.causality}, variability={var.variability})")
        return var

    def resolve(self, value: str) -> Path:
        p = Path(value).expanduser()
        return Path(os.path.normpath(p if p.is_absolute() else self.base / p))

    # -- tables

    def load(self) -> Study:
        d, c = self.data, self.c
        c.keys("", d, TOP_KEYS)
        for key in ("model", "outputs", "method"):
            if key not in d:
                raise c.fail("", f"missing table [{key}]")
        model = self.model(c.table("[model]", d["model"]))
        parameters = self.parameters(c.table("[parameters]", d.get("parameters", {})))
        inputs = self.inputs(c.table("[inputs]", d.get("inputs", {})), model)
        uncertain = self.uncertain(c.table("[uncertain]", d.get("uncertain", {})), model)
        self.no_duplicates(parameters, inputs, uncertain)
        outputs = self.outputs(c.table("[outputs]", d["outputs"]))
        self.distinct_names(uncertain, outputs)
        method = self.method(c.table("[method]", d["method"]))
        execution = self.execution(c.table("[execution]", d.get("execution", {})))
        results_dir = self.results(c.table("[results]", d.get("results", {})))
        return Study(path=self.path, text=self.text, digest=self.digest(model), model=model,
                     parameters=parameters, uncertain=uncertain, outputs=outputs, method=method,
                     execution=execution, results_dir=results_dir, inputs=inputs, fmu=self.info)

    def model(self, t: dict) -> ModelSpec:
        c = self.c
        c.keys("[model]", t, MODEL_KEYS)
        if "fmu" not in t:
            raise c.fail("[model]", "missing key 'fmu' (path of the .fmu file, relative to the study file)")
        fmu = self.resolve(c.string("[model] fmu", t["fmu"]))
        default: dict = {}
        interfaces = list(FMI_TYPES)
        if self.check_fmu:
            try:
                self.info = open_fmu(fmu)
            except FmuError as exc:
                raise c.fail("[model] fmu", str(exc)) from None
            default, interfaces = self.info.default_experiment, self.info.interfaces
        start = c.number("[model] start", t.get("start", default.get("start") or 0.0))
        if "stop" in t or default.get("stop") is not None:
            stop = c.number("[model] stop", t.get("stop", default.get("stop")))
        else:
            raise c.fail("[model]", "missing key 'stop' (the FMU has no default stop time)")
        if not stop > start:
            raise c.fail("[model] stop", f"must be > start ({start:g}), got {stop:g}")
        fallback = default.get("step_size") or (stop - start) / 500
        interval = c.number("[model] output_interval", t.get("output_interval", fallback), positive=True)
        if interval > stop - start:
            raise c.fail("[model] output_interval", f"{interval:g} is longer than stop - start = {stop - start:g}")
        fmi_type = c.string("[model] fmi_type", t.get("fmi_type", interfaces[0]), FMI_TYPES)
        if fmi_type not in interfaces:
            raise c.fail("[model] fmi_type", f"the FMU has no {fmi_type} interface; valid: {', '.join(interfaces)}")
        for key in ("solver", "step_size"):
            if key in t and fmi_type != "ModelExchange":
                raise c.fail(f"[model] {key}", "applies to fmi_type = \"ModelExchange\" only")
        solver = c.string("[model] solver", t.get("solver", "CVode"), SOLVERS)
        tolerance = c.number("[model] tolerance", t["tolerance"], positive=True) if "tolerance" in t else None
        step = c.number("[model] step_size", t["step_size"], positive=True) if "step_size" in t else None
        if solver == "Euler" and step is not None and not math.isclose(round(interval / step) * step, interval):
            raise c.fail("[model] step_size", f"output_interval {interval:g} must be a multiple of step_size {step:g}")
        return ModelSpec(fmu=fmu, start=start, stop=stop, output_interval=interval, fmi_type=fmi_type,
                         solver=solver, tolerance=tolerance, step_size=step)

    def parameters(self, t: dict) -> dict:
        out = {}
        for name, value in _flatten(t, lambda v: False).items():
            where = f"[parameters] {name!r}"
            var = self.settable(where, name)
            out[name] = self.fixed_value(where, var, value)
        return out

    def fixed_value(self, where: str, var: Variable | None, value: Any):
        c = self.c
        if isinstance(value, (dict, list)):
            raise c.fail(where, f"must be a number, boolean or string, got {value!r}")
        if var is None:
            return value
        kind = var.type
        if kind == "Boolean":
            if not isinstance(value, bool):
                raise c.fail(where, f"{var.name!r} is Boolean: use true or false, got {value!r}")
            return value
        if kind == "String":
            if not isinstance(value, str):
                raise c.fail(where, f"{var.name!r} is String: use a quoted string, got {value!r}")
            return value
        if kind in RECORDABLE_TYPES - {"Boolean"} and not var.is_real:
            if isinstance(value, bool) or not isinstance(value, int):
                raise c.fail(where, f"{var.name!r} is {kind}: use an integer, got {value!r}")
        elif var.is_real:
            value = c.number(where, value)
        else:
            raise c.fail(where, f"{var.name!r} has type {kind}, which fmuq cannot set")
        if var.min is not None and value < var.min or var.max is not None and value > var.max:
            raise c.fail(where, f"{value!r} is outside {var.name!r}'s range [{_fmt(var.min)}, {_fmt(var.max, 'inf')}]")
        return value

    # -- time tables

    def read_csv(self, where: str, value: Any, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
        """A CSV file relative to the study: optional header naming the columns, else columns in order."""
        c = self.c
        file = self.resolve(c.string(where, value))
        try:
            raw = file.read_bytes()
        except OSError:
            raise c.fail(where, f"table file {str(file)!r} not found") from None
        self.files[str(value)] = hashlib.sha256(raw).hexdigest()
        rows = [r for r in csv.reader(raw.decode("utf-8", "replace").splitlines())
                if r and not r[0].lstrip().startswith("#")]
        if not rows:
            raise c.fail(where, f"table file {file.name!r} is empty")
        names = list(columns)
        try:
            [float(x) for x in rows[0]]
        except ValueError:
            header = [h.strip() for h in rows[0]]
            missing = [n for n in columns if n not in header]
            if missing:
                raise c.fail(where, f"{file.name}: header {header} lacks column(s) {', '.join(missing)}; "
                                    f"expected {', '.join(columns)}") from None
            names, rows = header, rows[1:]
        data: dict[str, list[float]] = {n: [] for n in names}
        for lineno, row in enumerate(rows, start=1):
            if len(row) != len(names):
                raise c.fail(where, f"{file.name}: data row {lineno} has {len(row)} columns, expected {len(names)}")
            for n, x in zip(names, row):
                try:
                    data[n].append(float(x))
                except ValueError:
                    raise c.fail(where, f"{file.name}: data row {lineno}: {x.strip()!r} is not a number") from None
        return {n: np.asarray(data[n], dtype=float) for n in columns}

    def arrays(self, where: str, t: dict, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
        c = self.c
        out = {}
        for col in columns:
            if col not in t:
                raise c.fail(where, f"missing key {col!r} (inline tables need {', '.join(columns)})")
            values = t[col]
            if not isinstance(values, list) or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) for x in values):
                raise c.fail(f"{where} {col}", f"must be an array of numbers, got {values!r}")
            out[col] = np.asarray(values, dtype=float)
        return out

    def time_table(self, where: str, t: dict, columns: tuple[str, ...], model: ModelSpec) -> dict[str, np.ndarray]:
        c = self.c
        if "table" in t:
            extra = [k for k in columns if k in t]
            if extra:
                raise c.fail(where, f"give either 'table' (a CSV file) or inline arrays, not both ({extra[0]!r})")
            cols = self.read_csv(f"{where} table", t["table"], columns)
        else:
            cols = self.arrays(where, t, columns)
        time = cols["time"]
        for col, values in cols.items():
            if len(values) != len(time):
                raise c.fail(where, f"{col!r} has {len(values)} values but 'time' has {len(time)}")
            if not np.all(np.isfinite(values)):
                raise c.fail(where, f"{col!r} contains non-finite values")
        if len(time) < 2:
            raise c.fail(where, "an input table needs at least 2 time points")
        steps = np.diff(time)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0))
            raise c.fail(where, f"time must be strictly increasing; time[{i + 1}] = {time[i + 1]:g} "
                                f"follows {time[i]:g}")
        tol = 1e-9 * max(1.0, abs(model.start), abs(model.stop))
        if time[0] > model.start + tol or time[-1] < model.stop - tol:
            raise c.fail(where, f"the table covers [{time[0]:g}, {time[-1]:g}] but the simulation runs over "
                                f"[{model.start:g}, {model.stop:g}]")
        return cols

    def input_variable(self, where: str, name: str) -> Variable | None:
        var = self.variable(where, name)
        if var is not None:
            if var.causality != "input":
                raise self.c.fail(where, f"variable {name!r} has causality {var.causality!r}; a time table "
                                         f"needs an input; inputs: {', '.join(self.names('input')) or 'none'}")
            if not var.is_real or var.shape:
                raise self.c.fail(where, f"input {name!r} has type {var.type}; time tables need a scalar Real")
        return var

    def names(self, causality: str) -> list[str]:
        return [v.name for v in self.info.variables.values() if v.causality == causality] if self.info else []

    def inputs(self, t: dict, model: ModelSpec) -> dict[str, InputTable]:
        out = {}
        for name, entry in _flatten(t, _is_entry).items():
            where = f"[inputs.{name}]"
            entry = self.c.table(where, entry)
            self.c.keys(where, entry, INPUT_KEYS)
            var = self.input_variable(where, name)
            cols = self.time_table(where, entry, ("time", "values"), model)
            self.within_range(where, var, cols["values"], None)
            out[name] = InputTable(cols["time"], cols["values"])
        return out

    # -- uncertain quantities

    def uncertain(self, t: dict, model: ModelSpec) -> list[Uncertain]:
        out = []
        for name, entry in _flatten(t, _is_entry).items():
            where = f"[uncertain.{name}]"
            entry = self.c.table(where, entry)
            if "table" in entry or "time" in entry:
                out.append(self.stochastic_input(where, name, entry, model))
            else:
                out.append(self.scalar(where, name, entry))
        return out

    def scalar(self, where: str, name: str, t: dict) -> Uncertain:
        c = self.c
        if "distribution" not in t:
            raise c.fail(where, "missing key 'distribution' (or 'table'/'time' for a stochastic input); "
                                f"valid distributions: {', '.join(DISTRIBUTION_PARAMETERS)}")
        dist_name = c.string(f"{where} distribution", t["distribution"], tuple(DISTRIBUTION_PARAMETERS))
        params = {k: v for k, v in t.items() if k not in SCALAR_KEYS}
        if dist_name != "scipy":
            from fmuq import distributions as dmod
            optional = getattr(dmod, "OPTIONAL_PARAMETERS", {}).get(dist_name, ())
            c.keys(where, params, set(DISTRIBUTION_PARAMETERS[dist_name]) | set(optional))
        variable = t.get("variable", name)
        var = self.settable(where, variable)
        try:
            dist = make_distribution(dist_name, **params)
        except ValueError as exc:
            raise c.fail(where, str(exc)) from None
        if var is not None:
            if not var.is_real:
                raise c.fail(where, f"variable {variable!r} has type {var.type}; continuous distributions "
                                    "need a Real (Float64/Float32) variable")
            self.support_within(where, var, dist)
        return Uncertain(name=name, variable=variable, kind="parameter", distribution=dist, params=params)

    def support_within(self, where: str, var: Variable, dist: Distribution) -> None:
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
                raise self.c.fail(where, f"{dist.name} support [{_fmt(lo)}, {_fmt(hi, 'inf')}] puts probability "
                                         f"{mass:.3g} {side} {var.name!r}'s {'min' if side == 'below' else 'max'}"
                                         f" = {_fmt(bound)}; valid: a distribution within "
                                         f"[{_fmt(var.min)}, {_fmt(var.max, 'inf')}]")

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
                raise self.c.fail(where, f"at row {i + 1} the input exceeds {var.name!r}'s {label} = {_fmt(bound)}")

    def stochastic_input(self, where: str, name: str, t: dict, model: ModelSpec) -> Uncertain:
        c = self.c
        if "distribution" in t:
            raise c.fail(where, "an input table takes no 'distribution': u(t) = mean(t) + std(t) * xi with "
                                "xi standard normal (remove 'distribution', or drop 'table'/'time')")
        c.keys(where, t, TABLE_KEYS)
        variable = t.get("variable", name)
        var = self.input_variable(where, variable)
        cols = self.time_table(where, t, ("time", "mean", "std"), model)
        if np.any(cols["std"] < 0):
            raise c.fail(f"{where} std", "must be >= 0 at every time")
        self.within_range(where, var, cols["mean"], cols["std"])
        u = Uncertain(name=name, variable=variable, kind="input",
                      table=InputTable(cols["time"], cols["mean"], cols["std"]))
        if "kl" in t:
            self.karhunen_loeve(f"{where}.kl", c.table(f"{where}.kl", t["kl"]), u, model)
        return u

    def karhunen_loeve(self, where: str, t: dict, u: Uncertain, model: ModelSpec) -> None:
        c = self.c
        c.keys(where, t, KL_KEYS)
        for key in ("correlation_time", "modes"):
            if key not in t:
                raise c.fail(where, f"missing key {key!r}")
        u.kl = KLSpec(kernel=c.string(f"{where} kernel", t.get("kernel", "exponential"), KL_KERNELS),
                      correlation_time=c.number(f"{where} correlation_time", t["correlation_time"], positive=True),
                      modes=c.integer(f"{where} modes", t["modes"], 1))
        from fmuq.kl import kl_modes
        grid = output_grid(model.start, model.stop, model.output_interval)
        # Expand std(t) Z(t), not Z: the modes then sit where the input scatters (short impacts waste no
        # modes on quiet time); the process is the same, only which modes are kept changes.
        u.kl_std = np.interp(grid, u.table.time, u.table.std)
        try:
            u.kl_eigenvalues, u.kl_modes = kl_modes(grid, u.kl.kernel, u.kl.correlation_time, u.kl.modes,
                                                    std=u.kl_std)
        except ValueError as exc:
            raise c.fail(where, " ".join(str(exc).split())) from None

    def no_duplicates(self, parameters: dict, inputs: dict, uncertain: list[Uncertain]) -> None:
        seen = {name: "[parameters]" for name in parameters}
        seen.update({name: f"[inputs.{name}]" for name in inputs})
        for u in uncertain:
            where = f"[uncertain.{u.name}]"
            if u.variable in seen:
                raise self.c.fail(where, f"variable {u.variable!r} is already set in {seen[u.variable]}")
            seen[u.variable] = where

    def distinct_names(self, uncertain: list[Uncertain], outputs: list[str]) -> None:
        """Germ labels and outputs share one results dataset: names must not collide there."""
        taken = {name: "a reserved name of the results" for name in RESERVED_NAMES}
        taken.update({name: f"the output {name!r}" for name in outputs})
        for u in uncertain:
            for germ in u.germ_names:
                for name in (germ, f"xi_{germ}"):
                    if name in taken:
                        raise self.c.fail(f"[uncertain.{u.name}]", f"the results name {name!r} collides with "
                                                                    f"{taken[name]}; rename the quantity")
                    taken[name] = f"[uncertain.{u.name}]"

    # -- outputs, method, execution, results

    def outputs(self, t: dict) -> list[str]:
        c = self.c
        c.keys("[outputs]", t, OUTPUT_KEYS)
        names = t.get("variables")
        if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
            raise c.fail("[outputs] variables", f"must be a non-empty array of variable names, got {names!r}")
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise c.fail("[outputs] variables", f"{dup!r} is listed twice")
        for name in names:
            var = self.variable(f"[outputs] variables {name!r}", name)
            if var is not None and (var.type not in RECORDABLE_TYPES or var.shape):
                raise c.fail(f"[outputs] variables {name!r}", f"has type {var.type}; outputs must be scalar "
                                                              "Real, Integer, Enumeration or Boolean")
        return list(names)

    def method(self, t: dict) -> MethodSpec:
        from fmuq.methods import METHOD_OPTIONS
        c = self.c
        if "name" not in t:
            raise c.fail("[method]", f"missing key 'name'; valid: {', '.join(sorted(METHOD_OPTIONS))}")
        name = c.string("[method] name", t["name"], tuple(sorted(METHOD_OPTIONS)))
        options = {k: v for k, v in t.items() if k != "name"}
        c.keys(f"[method] ({name})", options, set(METHOD_OPTIONS[name]))
        return MethodSpec(name=name, options=options)

    def execution(self, t: dict) -> ExecutionSpec:
        c = self.c
        c.keys("[execution]", t, EXECUTION_KEYS)
        executor = c.string("[execution] executor", t.get("executor", "processes"), EXECUTORS)
        if executor == "dask" and importlib.util.find_spec("distributed") is None:
            raise c.fail("[execution] executor", "\"dask\" needs dask.distributed: pip install \"fmuq[dask]\"")
        workers = c.integer("[execution] workers", t["workers"], 1) if "workers" in t else available_cores()
        timeout = c.number("[execution] timeout", t["timeout"], positive=True) if "timeout" in t else None
        scheduler = None
        if "scheduler" in t:
            if executor != "dask":
                raise c.fail("[execution] scheduler", f"needs executor = \"dask\" (executor is {executor!r})")
            scheduler = c.string("[execution] scheduler", t["scheduler"])
        return ExecutionSpec(
            executor=executor, workers=workers, timeout=timeout,
            retries=c.integer("[execution] retries", t.get("retries", 0), 0),
            recycle_after=c.integer("[execution] recycle_after", t.get("recycle_after", 500), 1),
            scheduler=scheduler, block_size=c.integer("[execution] block_size", t.get("block_size", 16), 1))

    def results(self, t: dict) -> Path:
        self.c.keys("[results]", t, RESULTS_KEYS)
        if "dir" in t:
            return self.resolve(self.c.string("[results] dir", t["dir"]))
        return self.base / "results" / self.path.stem

    def digest(self, model: ModelSpec) -> str:
        """sha256 of what determines the numbers: everything but [execution]/[results], the FMU, data files."""
        content = {k: v for k, v in self.data.items() if k not in ("execution", "results", "description")}
        content["model"] = {k: v for k, v in content["model"].items() if k != "fmu"}
        for key, leaf in (("parameters", lambda v: False), ("uncertain", _is_entry), ("inputs", _is_entry)):
            if isinstance(content.get(key), dict):  # `a.b = 1` and `"a.b" = 1` are the same study
                content[key] = _flatten(content[key], leaf)
        if self.info is not None:
            content["fmu_sha256"] = self.info.sha256
        elif model.fmu.is_file():
            content["fmu_sha256"] = sha256_file(model.fmu)
        content["files"] = self.files
        blob = json.dumps(content, sort_keys=True, default=str, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()


def available_cores() -> int:
    """Cores this process may use (the default worker count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _fmt(x: float | None, missing: str = "-inf") -> str:
    return missing if x is None else f"{x:g}"
