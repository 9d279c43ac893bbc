"""The lean model-exchange driver: FMPy's simulateME loop on a reused FMU2Model / FMU3Model.

The loop is FMPy's (fmpy.simulation.simulateME, record_events off): initialisation and the initial
event iteration, the communication points (the next output point, cut at input events and at the
FMU's time events), the solver step, setTime, continuous inputs, completedIntegratorStep, event
mode with the discrete-state iteration and the solver reset; outputs are read at the output points.
The solver (fmuq.fmu.solvers) is created once per driver, in the first run right after
initialisation as FMPy creates it, and re-initialised for each further run.
"""

from __future__ import annotations

import math
import time as _time
from ctypes import byref, c_bool, c_double, c_int, c_size_t, c_void_p

import numpy as np

from .calls import WARNING, check
from .drivers_cs import Driver
from .inputs import Inputs
from .solvers import LeanCVode, LeanEuler


class _ModelCalls:
    """The FMU functions the solvers and the loop call per step, with FMPy's status check."""

    def __init__(self, driver: "ModelExchangeDriver"):
        calls = driver.calls
        self.c = calls.component
        self.prefix = calls.prefix
        vector = (c_void_p, c_void_p, c_size_t)
        self._set_time = calls.function("SetTime", c_void_p, c_double)
        self._set_x = calls.function("SetContinuousStates", *vector)
        self._get_x = calls.function("GetContinuousStates", *vector)
        self._get_dx = calls.function("GetContinuousStateDerivatives" if calls.v3 else "GetDerivatives", *vector)
        self._get_z = calls.function("GetEventIndicators", *vector)
        self._get_nominals = calls.function("GetNominalsOfContinuousStates", *vector)
        flag = c_bool if calls.v3 else c_int
        self._completed = calls.function("CompletedIntegratorStep", c_void_p, flag, c_void_p, c_void_p)
        self._flags = (flag(), flag())
        self._flag_refs = (byref(self._flags[0]), byref(self._flags[1]))
        self.inputs: Inputs = Inputs(None, None)

    def _fail(self, function, status: int) -> None:
        check(function.__name__, status)

    def set_time(self, t: float) -> None:
        if (status := self._set_time(self.c, t)) > WARNING:
            self._fail(self._set_time, status)

    def set_x(self, address: int, n: int) -> None:
        if (status := self._set_x(self.c, address, n)) > WARNING:
            self._fail(self._set_x, status)

    def get_x(self, address: int, n: int) -> None:
        if (status := self._get_x(self.c, address, n)) > WARNING:
            self._fail(self._get_x, status)

    def get_dx(self, address: int, n: int) -> None:
        if (status := self._get_dx(self.c, address, n)) > WARNING:
            self._fail(self._get_dx, status)

    def get_z(self, address: int, n: int) -> None:
        if (status := self._get_z(self.c, address, n)) > WARNING:
            self._fail(self._get_z, status)

    def get_nominals(self, address: int, n: int) -> None:
        if (status := self._get_nominals(self.c, address, n)) > WARNING:
            self._fail(self._get_nominals, status)

    def apply_inputs(self, t: float) -> None:
        self.inputs.apply(t)

    def completed_integrator_step(self) -> tuple[bool, bool]:
        if (status := self._completed(self.c, 1, *self._flag_refs)) > WARNING:
            self._fail(self._completed, status)
        return bool(self._flags[0].value), bool(self._flags[1].value)


class ModelExchangeDriver(Driver):
    def __init__(self, spec, description, grid: np.ndarray):
        self.step = float(spec.output_interval)
        super().__init__(spec, description, grid)
        if self.tolerance is None:
            self.tolerance = 1e-5  # simulateME's default
        self.nx = description.numberOfContinuousStates
        self.nz = description.numberOfEventIndicators
        self.completed_step = bool(description.modelExchange.needsCompletedIntegratorStep)
        self.solver_name = spec.solver or "CVode"
        if self.solver_name not in ("CVode", "Euler"):
            raise ValueError(f"Unknown solver: {self.solver_name}. Must be one of 'Euler' or 'CVode'.")
        self.solver = None
        self.model: _ModelCalls | None = None

    def bind(self, fmu) -> None:
        super().bind(fmu)
        self.model = _ModelCalls(self)
        if self.solver is not None:
            self.solver.rebind(self.model)

    def _solver(self, start: float, stop: float):
        if self.solver_name == "Euler":
            step = self.spec.step_size
            if step is None:  # simulate_fmu's default for the Euler step, checked as FMPy checks it
                step = 10 ** (np.round(np.log10(stop - start)) - 3)
            interval = self.step
            if not np.isclose(round(interval / step) * step, interval):
                raise Exception("output_interval must be a multiple of step_size for fixed step solvers")
            if self.solver is None:
                self.solver = LeanEuler(self.nx, self.nz, self.model)
            self.solver.start(start)
            return self.solver
        if self.solver is None:
            self.solver = LeanCVode(self.nx, self.nz, self.model, self.tolerance, start, (stop - start) / 50.0)
        self.solver.start(start)
        return self.solver

    def _event_iteration(self, fmu) -> tuple[bool, bool, float]:
        """newDiscreteStates / updateDiscreteStates until converged: (terminate, next defined, next time)."""
        update = fmu.updateDiscreteStates if self.v3 else fmu.newDiscreteStates
        needed, terminate, defined, next_time = True, False, False, 0.0
        while needed and not terminate:
            needed, terminate, _, _, defined, next_time = update()
        return terminate, defined, next_time

    def simulate(self, fmu, values: dict, table: np.ndarray | None) -> tuple[np.ndarray, dict]:
        spec = self.spec
        before, during = self.plan_values(values)
        start, stop = float(spec.start), float(spec.stop)
        began = _time.perf_counter()
        now = start
        if not self.v3:
            fmu.setupExperiment(startTime=start, stopTime=stop)
        inputs = self.inputs(table)
        self.model.inputs = inputs
        self.start_values.apply(fmu, before, values)
        if self.v3:
            fmu.enterInitializationMode(startTime=start, stopTime=stop)
            inputs.apply(now)
            self.start_values.apply(fmu, during, values)
        else:
            fmu.enterInitializationMode()
            self.start_values.apply(fmu, during, values)
            inputs.apply(now)
        fmu.exitInitializationMode()
        terminate, defined, next_time = self._event_iteration(fmu)
        if terminate:
            raise Exception("Model requested termination during initial event update.")
        fmu.enterContinuousTimeMode()
        solver = self._solver(start, stop)
        self.samples.clear()
        self._loop(fmu, inputs, solver, start, stop, began, defined, next_time)
        fmu.terminate()
        return self.recorded()

    def _loop(self, fmu, inputs: Inputs, solver, start: float, stop: float, began: float,
              defined: bool, next_time: float) -> None:
        isclose, inf = math.isclose, math.inf
        model, sample = self.model, self.samples.sample
        interval, timeout, completed = self.step, self.spec.timeout, self.completed_step
        has_inputs = inputs.t is not None
        now, n_steps, regular = start, 0, start
        while True:
            if isclose(now, regular):
                sample(now)
            if timeout is not None and _time.perf_counter() - began > timeout:
                break
            if now > stop or isclose(now, stop):
                break
            regular = start + (n_steps + 1) * interval
            target = regular
            input_time = inputs.next_event(now) if has_inputs else inf
            if target > input_time and not isclose(target, input_time):
                target = input_time
            if defined and target > next_time and not isclose(target, next_time):
                target = next_time
            if target > stop and not isclose(target, stop):
                target = stop
            input_event = isclose(target, input_time)
            time_event = defined and isclose(target, next_time)
            state_event, _, now = solver.step(now, target)
            model.set_time(now)
            if has_inputs:
                inputs.apply(now, discrete=False)
            if isclose(now, regular):
                n_steps += 1
            step_event = False
            if completed:
                step_event, terminate = model.completed_integrator_step()
                if terminate:
                    break
            if input_event or time_event or state_event or step_event:
                fmu.enterEventMode()
                if input_event:
                    inputs.apply(now, after_event=True)
                terminate, defined, next_time = self._event_iteration(fmu)
                if terminate:
                    break
                fmu.enterContinuousTimeMode()
                solver.reset(now)

    def close(self) -> None:
        if self.solver is not None:
            self.solver.close()
            self.solver = None
