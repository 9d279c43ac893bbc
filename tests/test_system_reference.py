"""The coupled reference system (Actuator + force-driven Pendulum FMUs through fmuq's master) against its
monolithic equivalent: the same equations in one ODE (the pendulum's minimal-coordinate Lagrange
equation in phi1 + the actuator's pressure and integral states) solved by solve_ivp (DOP853, rtol 1e-12).
The co-simulation error must fall with the communication step at the master's order: 1 with inputs held
constant, 2 with linear extrapolation (measured as a log-log slope on phi1)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmus import actuator as act
from fmus.pendulum import PendulumParameters
from fmuq.fmu import RunTask
from fmuq.system import Component, Connection, SystemRunner, SystemSpec
from test_multibody import geometry, masses, tsda_length

P = PendulumParameters(mode=1)
A = act.ActuatorParameters()
STOP, INTERVAL = 0.96, 0.16


def monolithic(t, y):
    phi, w, pressure, z = y
    q, dq, ddq = geometry(phi, P)
    m = masses(P)
    mu, kappa = dq @ (m * dq), dq @ (m * ddq)
    length = tsda_length(q, P)
    dl = ((q[9] - q[6]) * (dq[9] - dq[6]) + (q[10] - q[7]) * (dq[10] - dq[7])) / length
    f = P.k * (length - P.l0) + P.c * dl * w - A.A * pressure  # TSDA + actuator force (tension positive)
    acc = (-P.g * (m[1::3] @ dq[1::3]) - f * dl - kappa * w * w) / mu
    return [w, acc, *act.rhs(A, t, pressure, z, phi, w)]


@pytest.fixture(scope="module")
def truth():
    t = np.arange(0.0, STOP + 1e-9, INTERVAL)
    sol = solve_ivp(monolithic, (0.0, STOP), [P.amplitude, 0.0, A.p0, 0.0], method="DOP853", rtol=1e-12,
                    atol=1e-12, t_eval=t)
    phi, w = sol.y[0], sol.y[1]
    acc = np.array([monolithic(ti, yi)[1] for ti, yi in zip(t, sol.y.T)])
    fr2y = P.m2 * (P.g + P.L1 * (np.cos(phi) * acc - np.sin(phi) * w**2))  # bucket: m2 (g + y_B'')
    return {"pendulum.phi1": phi, "pendulum.Fr2y": fr2y}


def coupled(folder, h: float, master: str, extrapolation: str) -> SystemSpec:
    return SystemSpec(
        components=[Component("actuator", folder / "Actuator.fmu"),
                    Component("pendulum", folder / "Pendulum.fmu", {"mode": 1})],
        connections=[Connection("pendulum.phi1", "actuator.phi1"),
                     Connection("pendulum.phi1_dot", "actuator.phi1_dot"),
                     Connection("actuator.f_act", "pendulum.f_act")],
        start=0.0, stop=STOP, output_interval=INTERVAL, communication_step=h,
        outputs=["pendulum.phi1", "pendulum.Fr2y"], master=master, extrapolation=extrapolation)


def errors(folder, truth, master, extrapolation, steps):
    out = []
    for h in steps:
        with SystemRunner(coupled(folder, h, master, extrapolation)) as runner:
            result = runner.run(RunTask(0, {}))
        assert result.status == "ok", result.message
        out.append({k: float(np.abs(result.outputs[k] - v).max()) for k, v in truth.items()})
    return out


@pytest.mark.parametrize("master, extrapolation, order", [("gauss-seidel", "constant", 1.0),
                                                          ("jacobi", "linear", 2.0)])
def test_cosimulation_error_falls_at_the_masters_order(reference_fmus, truth, master, extrapolation, order):
    steps = [0.032, 0.016, 0.008]
    errs = errors(reference_fmus, truth, master, extrapolation, steps)
    phi = [e["pendulum.phi1"] for e in errs]
    slope = np.polyfit(np.log(steps[:2]), np.log(phi[:2]), 1)[0]
    print(f"{master}/{extrapolation}: phi1 errors {phi}, slope {slope:.2f}; "
          f"Fr2y errors {[e['pendulum.Fr2y'] for e in errs]}")
    assert abs(slope - order) < 0.3
    assert phi[0] > phi[1] > phi[2]
    # the pendulum's own integrator (HHT, 1 ms) sets a floor near 2e-5 rad under a piecewise-constant f_act
    assert phi[2] < 1e-3
