"""fmuq's fixed-step co-simulation master: Jacobi or Gauss-Seidel over FMI 2.0 and 3.0 co-simulation FMUs.

Why fmuq has its own master (FMPy 0.3.32's container FMU and SSP simulator were evaluated first, see
docs/ARCHITECTURE.md): the container is Jacobi-only with zero-order hold and the SSP simulator re-extracts
and re-instantiates every FMU per run. This master keeps one instance per component for many runs
(reset() in between), steps Jacobi or Gauss-Seidel, optionally holds linearly extrapolated inputs, and at
every communication point propagates values in dependency order so direct-feedthrough outputs are
consistent there. This module and fmuq/fmu/ are the only places that import fmpy.

Step k, [t_k, t_k + h], inputs are held constant over the step (FMI 2.0 / 3.0 co-simulation without
intermediate updates or event mode):
  jacobi        every component steps from the values at t_k: u = y_k ("constant") or the mid-step value of
                the linear extrapolation y_k + (y_k - y_{k-1}) / 2 ("linear");
  gauss-seidel  components step in the order they are listed; an input whose source already stepped takes
                y_{k+1} ("constant") or (y_k + y_{k+1}) / 2 ("linear"), the others as in Jacobi.
Expected global order in h: 1 with "constant", 2 with "linear" (measured in tests/test_system_reference.py).
"""

from __future__ import annotations

import time as _time
from pathlib import Path

import numpy as np
from fmpy.simulation import instantiate_fmu

from fmuq.fmu.archive import extract_fmu, remove_extracted
from fmuq.fmu.model import read_description

from .spec import Component, SystemSpec, split_name
from .validate import SystemInfo

REAL = frozenset({"Real", "Float64", "Float32"})
#: the FMPy accessor suffix (getX / setX) of every FMI 2.0 / 3.0 type (Enumeration as FMPy maps it)
ACCESS = {"2": {"Real": "Real", "Integer": "Integer", "Enumeration": "Integer", "Boolean": "Boolean",
                "String": "String"},
          "3": {**{t: t for t in ("Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
                                  "Int64", "UInt64", "Boolean", "String")}, "Enumeration": "Int64"}}


def spec_reuse(spec: SystemSpec) -> str:
    return getattr(spec, "reuse", "reset")


class MasterTimeout(Exception):
    """The soft time limit of the spec passed between two communication steps."""


class ComponentFailure(Exception):
    """An FMU call failed; the message names the component."""


class Slave:
    """One component's FMU instance (FMI 2.0 or 3.0) with name-based get/set by type and the few lifecycle
    calls whose signatures differ between the versions (reused across runs via reset())."""

    def __init__(self, comp: Component, folder: Path):
        self.name, self.folder = comp.name, folder
        md = read_description(comp.fmu)
        self.v3 = md.fmiVersion.startswith("3")
        access = ACCESS["3" if self.v3 else "2"]
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.type = {v.name: v.type for v in md.modelVariables}
        self.suffix = {v.name: access.get(v.type) for v in md.modelVariables}
        self.fmu = instantiate_fmu(str(folder), md, "CoSimulation")  # FMPy's, with its logger callbacks
        self.used = False

    def set(self, name: str, value) -> None:
        kind, suffix = self.type[name], self.suffix[name]
        if kind in REAL:
            value = float(value)
        elif kind == "Boolean":
            value = bool(value)
        elif kind == "String":
            value = str(value)
        elif suffix is not None:
            value = int(value)
        if suffix is None:
            raise ComponentFailure(f"{self.name}.{name}: type {kind} cannot be set")
        getattr(self.fmu, "set" + suffix)([self.vr[name]], [value])

    def get(self, name: str) -> float:
        suffix = self.suffix[name]
        if suffix is None or suffix == "String":
            raise ComponentFailure(f"{self.name}.{name}: type {self.type[name]} cannot be exchanged or recorded")
        return float(getattr(self.fmu, "get" + suffix)([self.vr[name]])[0])

    def setup(self, start: float, stop: float) -> None:
        """Before the start values: FMI 2.0 fixes the experiment here (FMI 3.0 on entering initialisation)."""
        if not self.v3:
            self.fmu.setupExperiment(None, start, stop)

    def enter_initialization(self, start: float, stop: float) -> None:
        if self.v3:
            self.fmu.enterInitializationMode(tolerance=None, startTime=start, stopTime=stop)
        else:
            self.fmu.enterInitializationMode()

    def step(self, t: float, h: float) -> None:
        if not self.v3:
            self.fmu.doStep(t, h)
            return
        _, terminate, early, last = self.fmu.doStep(t, h)
        if terminate or early:
            why = "asked to terminate" if terminate else "returned early"
            raise RuntimeError(f"the FMU {why} at t={last:.6g} (fmi3DoStep from t={t:.6g}, h={h:g})")


def _call(slave: Slave, what: str, fn, *args):
    try:
        return fn(*args)
    except Exception as exc:  # fmpy raises plain Exceptions for FMI error statuses
        text = " ".join(str(exc).split()) or type(exc).__name__
        raise ComponentFailure(f"component {slave.name!r}: {what}: {text}") from None


class Master:
    """The components of one system, loaded once; simulate() runs one evaluation on the output grid."""

    def __init__(self, spec: SystemSpec, info: SystemInfo):
        self.spec, self.info = spec, info
        self.order = [c.name for c in spec.components]
        self.folders: list[Path] = []
        self.retired: list[Slave] = []
        self.slaves = self._load()
        self.connections = info.exchange_order
        self.into = {name: [c for c in self.connections if c.target_component == name] for name in self.order}
        self.real = {c.target: info.variables[c.target].type in REAL for c in self.connections}

    def _load(self) -> dict[str, Slave]:
        slaves = {}
        for comp in self.spec.components:
            folder = extract_fmu(comp.fmu)
            self.folders.append(folder)
            slaves[comp.name] = Slave(comp, folder)
        return slaves

    def retire(self) -> None:
        """After a failure no instance is called again (pythonfmu corrupts state after an exception);
        fresh extractions and instances serve the next run."""
        self.retired.extend(self.slaves.values())
        self.slaves = self._load()

    def close(self) -> None:
        for slave in self.slaves.values():
            try:
                slave.fmu.freeInstance()
            except Exception:
                pass
        for folder in self.folders:
            remove_extracted(folder)

    # -- one run -----------------------------------------------------------------------------------

    def _values(self, parameters: dict) -> dict[str, dict]:
        per: dict[str, dict] = {c.name: dict(c.parameters) for c in self.spec.components}
        for name, value in {**self.spec.parameters, **parameters}.items():
            comp, var = split_name(name)
            per[comp][var] = value
        return per

    def _exchange(self) -> dict[str, float]:
        """Propagate every connection in dependency order; return the source values (point values)."""
        values = {}
        for c in self.connections:
            src = self.slaves[c.source_component]
            value = values[c.source] = _call(src, f"get {c.source_variable}", src.get, c.source_variable)
            dst = self.slaves[c.target_component]
            _call(dst, f"set {c.target_variable}", dst.set, c.target_variable, value)
        return values

    def _initialize(self, parameters: dict, tables: dict) -> None:
        start, stop = self.spec.start, self.spec.stop
        per = self._values(parameters)
        for name in self.order:
            s = self.slaves[name]
            if s.used and spec_reuse(self.spec) == "reinstantiate":  # a fresh instance of every component
                _call(s, "freeInstance", s.fmu.freeInstance)
                s = self.slaves[name] = Slave(self.spec.component(name), s.folder)
            elif s.used:
                _call(s, "reset", s.fmu.reset)
            s.used = True
            _call(s, "setupExperiment", s.setup, start, stop)
            for var, value in per[name].items():
                _call(s, f"set {var}", s.set, var, value)
            for target, (t, u) in tables.items():
                comp, var = split_name(target)
                if comp == name:
                    _call(s, f"set {var}", s.set, var, float(np.interp(start, t, u)))
            _call(s, "enterInitializationMode", s.enter_initialization, start, stop)
        for name in self.order:  # in file order: a component exits after those listed before it
            s = self.slaves[name]
            for c in self.into[name]:
                src = self.slaves[c.source_component]
                s.set(c.target_variable, _call(src, f"get {c.source_variable}", src.get, c.source_variable))
            _call(s, "exitInitializationMode", s.fmu.exitInitializationMode)

    def _held(self, target: str, now: float, before: float, after: float | None) -> float:
        """The value held over the step for one connected input (see the module docstring)."""
        linear = self.spec.extrapolation == "linear" and self.real[target]
        if after is not None:
            return 0.5 * (now + after) if linear else after
        return now + 0.5 * (now - before) if linear else now

    def simulate(self, parameters: dict, tables: dict, grid: np.ndarray, began: float) -> dict[str, np.ndarray]:
        spec, slaves = self.spec, self.slaves
        h = spec.communication_step
        every = int(round(spec.output_interval / h))
        n_steps = (len(grid) - 1) * every
        outputs = {name: np.empty(len(grid)) for name in spec.outputs}
        self._initialize(parameters, tables)
        now = self._exchange()
        before = dict(now)
        self._record(outputs, 0)
        gauss_seidel = spec.master == "gauss-seidel"
        for k in range(n_steps):
            t = spec.start + k * h
            for target, (tt, u) in tables.items():
                comp, var = split_name(target)
                _call(slaves[comp], f"set {var}", slaves[comp].set, var, float(np.interp(t, tt, u)))
            after: dict[str, float] = {}
            if not gauss_seidel:
                for c in self.connections:
                    slaves[c.target_component].set(c.target_variable,
                                                   self._held(c.target, now[c.source], before[c.source], None))
            for name in self.order:
                s = slaves[name]
                if gauss_seidel:
                    for c in self.into[name]:
                        s.set(c.target_variable, self._held(c.target, now[c.source], before[c.source],
                                                            after.get(c.source)))
                _call(s, f"doStep at t={t:.6g}", s.step, t, h)
                if gauss_seidel:
                    for c in self.connections:
                        if c.source_component == name:
                            after[c.source] = s.get(c.source_variable)
            before, now = now, self._exchange()
            if (k + 1) % every == 0:
                self._record(outputs, (k + 1) // every)
            if spec.timeout is not None and _time.perf_counter() - began > spec.timeout:
                raise MasterTimeout(f"timeout after {_time.perf_counter() - began:.3g} s at "
                                    f"t={t + h:.6g} (limit {spec.timeout} s)")
        for name in self.order:
            _call(slaves[name], "terminate", slaves[name].fmu.terminate)
        return outputs

    def _record(self, outputs: dict[str, np.ndarray], row: int) -> None:
        for name, column in outputs.items():
            comp, var = split_name(name)
            column[row] = _call(self.slaves[comp], f"get {var}", self.slaves[comp].get, var)
