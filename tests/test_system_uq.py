"""Uncertainty through the coupled system (force-driven Pendulum + Actuator FMUs, Gauss-Seidel): collocation
(order 3, 40 runs) inside the 95 % intervals of a 2000-run Monte Carlo for the B-pin force's mean and std at
six times, both through the same co-simulation. The CI-sized version of
studies/system_pendulum_actuator_compare.py: 0.6 s instead of 1 s and a 20 ms step for the master and both
components' internal integrators (the study: 10 ms, HHT 2 ms, RK4 1 ms), whose numerical error is checked
here to stay below a quarter of the Monte Carlo std at every compared time."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fmuq.fmu import RunTask
from fmuq.methods import get_method
from fmuq.orchestrate import run_study
from fmuq.study import load_study
from fmuq.system import Component, Connection, SystemRunner, SystemSpec

OUT = "pendulum.Fr2y"
TIMES = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
STEP = 0.02


def study_text(folder: Path, method: str) -> str:
    return f'''
[model]
stop = 0.6
output_interval = 0.1
communication_step = {STEP}
master = "gauss-seidel"

[[model.components]]
name = "actuator"
fmu = "{folder / 'Actuator.fmu'}"
parameters = {{ step = {STEP} }}

[[model.components]]
name = "pendulum"
fmu = "{folder / 'Pendulum.fmu'}"
parameters = {{ mode = 1, step = {STEP} }}

[[model.connections]]
from = "pendulum.phi1"
to = "actuator.phi1"

[[model.connections]]
from = "pendulum.phi1_dot"
to = "actuator.phi1_dot"

[[model.connections]]
from = "actuator.f_act"
to = "pendulum.f_act"

[uncertain.gain]
variable = "actuator.Kp"
distribution = "uniform"
lower = 0.016
upper = 0.024

[uncertain.area]
variable = "actuator.A"
distribution = "uniform"
lower = 0.0009
upper = 0.0011

[uncertain.payload]
variable = "pendulum.m2"
distribution = "uniform"
lower = 0.9
upper = 1.1

[outputs]
variables = ["{OUT}"]

[method]
{method}
nominal = false

[execution]
workers = 2
'''


def nominal(folder: Path, step: float, inner: float) -> np.ndarray:
    spec = SystemSpec(components=[Component("actuator", folder / "Actuator.fmu", {"step": inner}),
                                  Component("pendulum", folder / "Pendulum.fmu", {"mode": 1, "step": inner})],
                      connections=[Connection("pendulum.phi1", "actuator.phi1"),
                                   Connection("pendulum.phi1_dot", "actuator.phi1_dot"),
                                   Connection("actuator.f_act", "pendulum.f_act")],
                      start=0.0, stop=0.6, output_interval=0.1, communication_step=step, outputs=[OUT])
    with SystemRunner(spec) as runner:
        result = runner.run(RunTask(0, {}))
    assert result.status == "ok", result.message
    return result.outputs[OUT]


@pytest.mark.slow
def test_collocation_inside_montecarlo_intervals_through_the_system(reference_fmus, tmp_path):
    stats = {}
    for name, method in (("pce", 'name = "collocation"\norder = 3\noversampling = 2'),
                         ("mc", 'name = "montecarlo"\nruns = 2000\nsampling = "sobol"\nseed = 1')):
        path = tmp_path / f"{name}.toml"
        path.write_text(study_text(reference_fmus, method))
        study = load_study(path)
        plan = get_method(study.method.name).design(study)
        results = run_study(study, plan, progress=False, executor="processes", workers=2)
        assert int((results.status == "ok").sum()) == {"pce": 40, "mc": 2000}[name]
        stats[name] = get_method(study.method.name).analyze(results, study).sel(output=OUT)
    pce, mc = stats["pce"], stats["mc"]
    inside = []
    for t in TIMES:
        p, m = pce.sel(time=t, method="nearest"), mc.sel(time=t, method="nearest")
        inside.append((t, float(m.mean_ci_low) <= float(p["mean"]) <= float(m.mean_ci_high),
                       float(m.std_ci_low) <= float(p["std"]) <= float(m.std_ci_high),
                       float(p["mean"]), float(m["mean"]), float(p["std"]), float(m["std"])))
    print("t, mean inside, std inside, PCE mean, MC mean, PCE std, MC std:", inside)
    assert all(mean_ok and std_ok for _, mean_ok, std_ok, *_ in inside), inside
    # honest at this step: the co-simulation error of the nominal run (vs 2 ms everywhere) is below the std
    coarse, fine = nominal(reference_fmus, STEP, STEP), nominal(reference_fmus, 0.002, 0.002)
    std = np.array([float(mc["std"].sel(time=t, method="nearest")) for t in TIMES])
    error = np.abs(coarse - fine)[1:]
    print("error / std at", TIMES, ":", np.round(error / std, 3))
    assert np.all(error < 0.25 * std), (error, std)
