"""The storing work on the study's thread, replayed deterministically: the same runs fed to a ResultsStore
(3000 runs, one output on 101 times: bench_runs' CoSimulation case), CPU seconds of the study's thread
(time.thread_time), per phase, old code against new code alternated in one run.

    python bench/bench_storage.py [--base DIR] [--runs 3000] [--repeat 7]

--base DIR: a copy of the code to compare with (e.g. `mkdir DIR && git archive main | tar -x -C DIR`); each
round runs one fresh child process per code version (this checkout, then DIR), alternately, and the
min / median of the rounds are printed side by side. Without --base only this checkout is measured.

What a child replays (blocks of BLOCK runs, a flush every FLUSH_EVERY blocks, as a 0.5 s flush of 50 ms
blocks does):
  - workers: the runs packed and pickled beforehand (what the worker processes do; their CPU per run is
    printed as `worker pack+pickle`), then on the study's thread: unpickling (processes.py does it: counted
    in the parent's CPU, not in storage), opening the store, prepare_results (run_study's, when the runs
    go to other processes), append_block + flush, finalise;
  - serial: packing on the study's thread (the serial executor's), with the store's work as above but
    results.nc prepared in finalise (run_study's serial path).
Storage target (issue 11): < 2 % of the wall time, i.e. with bench_runs' walls (about 0.47 s with 2
workers, 0.84 s serial, on an idle machine) < 9.4 ms and < 16.9 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import machine  # bench/machine.py: the side processes' environment

BLOCK = 160
FLUSH_EVERY = 10
PHASES = ("unpickle", "open", "blocks", "finalise", "storage", "pack", "serial_total")
# finalise_wall: finalise's wall time (it waits for results.nc's writer thread: its fsync, and its finish
# while the dataset is made); wall: the whole replay's, from the opening to finalise's return


@dataclass
class ReplayStudy:
    """What the store needs of a Study."""

    digest: str = "bench-storage"
    text: str = "[model]\nfmu = 'bench.fmu'\n"
    path: Path = Path("bench.toml")
    outputs: list = field(default_factory=lambda: ["y"])

    def physical_values(self, xi):
        return {"c": 100.0 + 20.0 * xi[:, 0], "m": 1.0 + 0.1 * xi[:, 1]}


def child(runs: int, mode: str) -> dict[str, float]:
    import numpy as np

    from fmuq.fmu.runner import RunResult
    from fmuq.plan import Plan
    from fmuq.records import RecordPacker
    from fmuq.store import ResultsStore

    times = np.linspace(0.0, 1.0, 101)
    rng = np.random.default_rng(0)
    germ = rng.uniform(-1, 1, (runs, 2))
    results = [RunResult(i, "ok", "", {"y": np.cos((8 + germ[i, 0]) * times) * (1 + i * 1e-4)},
                         3e-4 + 1e-8 * i) for i in range(runs)]
    plan = Plan("montecarlo", germ, ["c", "m"], {"seed": 0})
    study = ReplayStudy()
    clock = time.thread_time
    out = {name: 0.0 for name in PHASES}
    chunks = [results[i:i + BLOCK] for i in range(0, runs, BLOCK)]
    with tempfile.TemporaryDirectory() as tmp:
        # one small study stored first: imports and first calls (xarray's first Dataset imports dask and
        # scipy, ~0.7 s) are the process's one-offs, not the storing work
        probe = ResultsStore(Path(tmp) / "probe", study, Plan("montecarlo", germ[:2], ["c", "m"]), times)
        packer = probe.packer()
        probe.append_block(packer(results[:2]))
        probe.finalise()
        probe.close()
        if mode == "workers":
            t0 = clock()
            messages = [pickle.dumps(packer(chunk), protocol=5) for chunk in chunks]
            out["worker"] = (clock() - t0) / runs
            t0 = clock()
            blocks = [pickle.loads(m) for m in messages]
            out["unpickle"] = clock() - t0
        wall = time.perf_counter()
        t0 = clock()
        store = ResultsStore(Path(tmp) / "results", study, plan, times, fresh=True, flush_seconds=1e9)
        t1 = clock()
        out["open"] = t1 - t0
        if mode == "workers":
            store.prepare_results()
            t = clock()
            store._results._prepared.result()  # done in the background while the runs go (~0.45 s)
            t1 += clock() - t
            for k, block in enumerate(blocks):
                store.append_block(block)
                if k % FLUSH_EVERY == FLUSH_EVERY - 1:
                    store.flush()
                    time.sleep(0.05)  # the runs go on (0.5 s between flushes): the store's threads' time
        else:
            for k, chunk in enumerate(chunks):
                t = clock()
                block = packer(chunk)
                out["pack"] += clock() - t
                store.append_block(block)
                if k % FLUSH_EVERY == FLUSH_EVERY - 1:
                    store.flush()
        t2, w2 = clock(), time.perf_counter()
        out["blocks"] = t2 - t1 - out["pack"]
        ds = store.finalise()
        out["finalise"], out["finalise_wall"] = clock() - t2, time.perf_counter() - w2
        out["wall"] = time.perf_counter() - wall
        store.close()
        assert int((ds.status.values == "ok").sum()) == runs
    out["storage"] = out["open"] + out["blocks"] + out["finalise"]
    out["serial_total"] = out["storage"] + out["pack"]
    import fmuq
    out["code"] = str(Path(fmuq.__file__).resolve().parents[1])
    return out


def run_child(code: Path, runs: int, mode: str) -> dict[str, float]:
    env = machine.side_environment(code, OPENBLAS_NUM_THREADS="1")
    done = subprocess.run([sys.executable, __file__, "--child", mode, "--runs", str(runs)], env=env,
                          capture_output=True, text=True, check=True, cwd=code)
    out = json.loads(done.stdout.splitlines()[-1])
    if Path(out.pop("code")) != code:
        raise SystemExit(f"the child imported fmuq from elsewhere than {code}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", type=Path, help="a copy of the code to compare with")
    parser.add_argument("--runs", type=int, default=3000)
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--child", choices=("workers", "serial"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.runs, args.child)))
        return
    here = Path(__file__).resolve().parents[1]
    versions = {"new": here, **({"base": args.base.resolve()} if args.base else {})}
    load = os.getloadavg()[0]
    got: dict = {(v, m): [] for v in versions for m in ("workers", "serial")}
    for _ in range(args.repeat):
        for mode in ("workers", "serial"):
            for name, code in versions.items():
                got[name, mode].append(run_child(code, args.runs, mode))
    print(f"{args.runs} runs, 1 output x 101 times, blocks of {BLOCK}, a flush every {FLUSH_EVERY} blocks; "
          f"{args.repeat} alternating rounds; load average {load:.1f} before, {os.getloadavg()[0]:.1f} after")
    print("ms: CPU of the study's thread (time.thread_time) but finalise_wall and wall; min / median of the rounds")
    for mode, phases in (("workers", ("unpickle", "open", "blocks", "finalise", "finalise_wall", "storage")),
                         ("serial", ("pack", "open", "blocks", "finalise", "finalise_wall", "storage",
                                     "serial_total"))):
        print(f"\n{mode}" + ("  (target: storage < 9.4 ms = 2 % of a 0.47 s wall)" if mode == "workers" else
                            "  (target: storage + packing < 16.9 ms = 2 % of a 0.84 s wall)"))
        print(f"  {'':14s}" + "".join(f"{name:>20s}" for name in versions))
        for phase in (*phases, "wall"):
            cells = []
            for name in versions:
                values = [r[phase] * 1e3 for r in got[name, mode]]
                cells.append(f"{min(values):9.2f} / {statistics.median(values):7.2f}")
            print(f"  {phase:14s}" + "".join(f"{c:>20s}" for c in cells))
        if mode == "workers":
            print(f"  {'worker pack+pickle per run (us)':s} " + "  ".join(
                f"{name} {min(r['worker'] for r in got[name, mode]) * 1e6:.2f}" for name in versions))


if __name__ == "__main__":
    main()
