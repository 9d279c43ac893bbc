"""Cost per run of the coupled system (Actuator + force-driven Pendulum through fmuq's master) against the
sum of its components run alone through FmuRunner at the same communication step.

    python bench/bench_system.py [--out DIR] [--runs 3] [--step 0.01]

Alone, each component gets the coupled run's own signals as an input table (the pendulum f_act(t), the
actuator phi1(t), phi1_dot(t)), so both sides do the same model work; the difference is the master's
exchange (get/set per connection per step) and Python's loop. Wall seconds, medians of --runs, both
measured in this run (a ratio, not an absolute speed).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fmuq.fmu import FmuRunner, RunnerSpec, RunTask  # noqa: E402
from fmuq.system import Component, Connection, SystemRunner, SystemSpec  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=None, help="folder with the built FMUs (default: build now)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--step", type=float, default=0.01)
    args = ap.parse_args(argv)
    folder = args.out
    if folder is None:
        folder = Path(tempfile.mkdtemp(prefix="bench-system-"))
        subprocess.run([sys.executable, "-m", "fmus.build", "--out", str(folder)], check=True, cwd=REPO,
                       capture_output=True)
    h, stop = args.step, 1.0
    spec = SystemSpec(
        components=[Component("actuator", folder / "Actuator.fmu"),
                    Component("pendulum", folder / "Pendulum.fmu", {"mode": 1})],
        connections=[Connection("pendulum.phi1", "actuator.phi1"), Connection("pendulum.phi1_dot", "actuator.phi1_dot"),
                     Connection("actuator.f_act", "pendulum.f_act")],
        start=0.0, stop=stop, output_interval=h, communication_step=h,
        outputs=["pendulum.phi1", "pendulum.phi1_dot", "pendulum.Fr2y", "actuator.f_act"])
    grid = np.arange(0.0, stop + 1e-9, h)
    system_s, pend_s, act_s = [], [], []
    with SystemRunner(spec) as system:
        for i in range(args.runs):
            t0 = time.perf_counter()
            res = system.run(RunTask(i, {}))
            system_s.append(time.perf_counter() - t0)
    out = res.outputs

    def alone(fmu, params, inputs, outputs):
        rspec = RunnerSpec(fmu_path=folder / fmu, fmi_type="CoSimulation", start=0.0, stop=stop,
                           output_interval=h, outputs=outputs, parameters=params, communication_step=h)
        times = []
        with FmuRunner(rspec) as runner:
            for i in range(args.runs):
                t0 = time.perf_counter()
                r = runner.run(RunTask(i, {}, inputs))
                assert r.status == "ok", r.message
                times.append(time.perf_counter() - t0)
        return times

    pend_s = alone("Pendulum.fmu", {"mode": 1}, {"f_act": (grid, out["actuator.f_act"])}, ["phi1", "Fr2y"])
    act_s = alone("Actuator.fmu", {}, {"phi1": (grid, out["pendulum.phi1"]),
                                      "phi1_dot": (grid, out["pendulum.phi1_dot"])}, ["f_act"])
    s, p, a = (statistics.median(x) for x in (system_s, pend_s, act_s))
    print(f"communication step {h:g} s, 1 s simulated, median of {args.runs} runs (wall s):")
    print(f"| system (Gauss-Seidel) | pendulum alone | actuator alone | sum alone | system / sum |")
    print(f"|---|---|---|---|---|")
    print(f"| {s:.3f} | {p:.3f} | {a:.3f} | {p + a:.3f} | {s / (p + a):.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
