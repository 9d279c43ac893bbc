"""Seconds per simulated second of the Pendulum at a 1 ms step: in-process vs through the FMU (FMPy).

    python bench/bench_pendulum.py [--fmu fmus/build/Pendulum.fmu] [--repeat 3]

Both sides do the same work per communication step (1 ms, and 10 ms for the last row; internal step 1 ms
throughout): advance the model and
read the outputs (in-process: Pendulum.advance + outputs(); FMU: fmi2DoStep + fmi2GetReal through FMPy's
FMU2Slave, instantiated once like a worker that reuses its instance). The two run side by side, step by
step, each step timed on both sides in thread CPU time, so that the load of a shared machine hits both
alike and descheduling is not counted; the run with
the median ratio of --repeat runs is printed. fmpy.simulate_fmu (extraction, instantiation, recording
included) is timed once for reference.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fmpy import extract, instantiate_fmu, read_model_description, simulate_fmu  # noqa: E402

from fmus.pendulum import OUTPUTS, Pendulum  # noqa: E402

H = 1e-3
T_END = 1.0
N = int(round(T_END / H))


def timed(fn) -> tuple[float, float]:
    c, w = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - c, time.perf_counter() - w


STUDY_OUTPUTS = ("Fr2y", "Fr3x", "Fr3y", "phi1")  # what a UQ study typically records


def lockstep(path: str, mode: int, names, comm: float = H) -> tuple[float, float]:
    """Run the in-process model and the FMU side by side, step by step, timing each side's step.

    Interleaving at every step makes the ratio robust to the load of a shared machine.
    Returns (in-process seconds, FMU seconds) for the 1 s run.
    """
    md = read_model_description(path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = instantiate_fmu(extract(path), md, fmi_type="CoSimulation")
    outs = [vr[n] for n in names]
    fmu.setupExperiment(startTime=0.0)
    fmu.setInteger([vr["mode"]], [mode])
    fmu.setReal([vr["step"]], [H])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    m = Pendulum(mode=mode, step=H)
    m.initialize(0.0)
    clock = time.thread_time  # CPU time of this thread: descheduling on a loaded machine does not count
    t_in = t_fmu = 0.0
    for k in range(int(round(T_END / comm))):
        t0 = clock()
        m.advance((k + 1) * comm)
        m.outputs()
        t1 = clock()
        fmu.doStep(k * comm, comm)
        fmu.getReal(outs)
        t2 = clock()
        t_in += t1 - t0
        t_fmu += t2 - t1
    fmu.terminate()
    fmu.freeInstance()
    return t_in, t_fmu


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fmu", type=Path, default=None, help="Pendulum.fmu (default: build into a temp folder)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    tmp = None
    if args.fmu is None:
        tmp = tempfile.TemporaryDirectory()
        subprocess.run([sys.executable, "-m", "fmus.build", "--out", tmp.name], check=True, cwd=REPO,
                       stdout=subprocess.DEVNULL)
        args.fmu = Path(tmp.name) / "Pendulum.fmu"
    path = str(args.fmu)
    print(f"Pendulum, {T_END:g} s simulated, internal step {H * 1e3:g} ms ({N} steps), communication step as given"
          f", median of {args.repeat} lockstep runs (CPU seconds of the thread)")
    for mode, label in ((0, "driven (kinematic analysis)"), (1, "force-driven (HHT)")):
        print(f"  mode {mode} {label}:")
        for comm, what, names in ((H, f"all {len(OUTPUTS)} outputs", OUTPUTS),
                                  (H, f"{len(STUDY_OUTPUTS)} outputs", STUDY_OUTPUTS),
                                  (10 * H, f"{len(STUDY_OUTPUTS)} outputs", STUDY_OUTPUTS)):
            runs = sorted((lockstep(path, mode, names, comm) for _ in range(args.repeat)), key=lambda r: r[1] / r[0])
            t_in, t_fmu = runs[len(runs) // 2]  # the run with the median ratio
            print(f"    communication {comm * 1e3:g} ms, reading {what:15s}: in-process {t_in:.3f} s, FMU via FMPy "
                  f"{t_fmu:.3f} s per simulated second; ratio {t_fmu / t_in:.3f} ({100 * (t_fmu / t_in - 1):+.1f} %)")
        t0 = time.perf_counter()
        simulate_fmu(path, stop_time=T_END, output_interval=H, start_values={"mode": mode}, output=list(OUTPUTS))
        print(f"    fmpy.simulate_fmu (extract, instantiate, record all outputs): {time.perf_counter() - t0:.3f} s")
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
