"""The reference driver: each run is one fmpy.simulate_fmu call on the reused instance.

Kept as `driver = "fmpy"` so that the lean drivers can always be checked against FMPy itself (the
tests run both on the same FMUs) and as a fallback for FMU features the lean drivers do not cover.
"""

from __future__ import annotations

import numpy as np
from fmpy import simulate_fmu


class FmpyDriver:
    def __init__(self, spec, description, grid: np.ndarray):
        self.spec = spec
        self.description = description
        self.folder: str = ""

    def bind(self, fmu) -> None:
        self.folder = fmu.unzipDirectory

    def simulate(self, fmu, values: dict, table: np.ndarray | None) -> tuple[np.ndarray, dict]:
        spec = self.spec
        step = getattr(spec, "communication_step", None) if spec.fmi_type == "CoSimulation" else None
        result = simulate_fmu(
            self.folder, validate=True, start_time=spec.start, stop_time=spec.stop, solver=spec.solver,
            step_size=spec.step_size, relative_tolerance=spec.tolerance,
            output_interval=step or spec.output_interval, record_events=False, fmi_type=spec.fmi_type,
            start_values=values, input=table, output=list(spec.outputs), timeout=spec.timeout,
            model_description=self.description, fmu_instance=fmu,
        )
        times = np.asarray(result["time"], dtype=np.float64)
        return times, {name: np.asarray(result[name], dtype=np.float64) for name in spec.outputs}

    def close(self) -> None:
        pass
