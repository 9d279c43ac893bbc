"""`fmuq run STUDY --fresh --quiet` end to end, A/B between checkouts, alternating, with the machine's share.

    python bench/bench_run_ab.py [--study studies/wheel_loader_rackstop.toml] [--repeats 5]
                                 [--env NAME=VALUE ...] CHECKOUT[:LABEL] [CHECKOUT[:LABEL] ...]
        (each checkout needs fmus/build/WheelLoader.fmu: python -m fmus.build)

Each repeat runs the study once per checkout (the order rotating), each in a fresh Python process with
PYTHONPATH = the checkout and its own results folder. A checkout may be given twice with different
environments: CHECKOUT:LABEL:NAME=VALUE,NAME=VALUE. Printed per run: the wall from the process's start to
its exit, the CPU seconds of everything it started (the CLI, its fork server, the run, preflight and figure
workers: the measuring process is their subreaper, so every one is reaped and counted), and what the rest of
the machine used meanwhile (others = /proc/stat's busy time minus that; steal = the hypervisor's). Target
(issue 11): the wheel-loader rack stop <= 10 s on 2 cores. A run whose others + steal exceed 5 % of the
capacity (CPUs x wall) is marked noisy; the medians are printed over all runs and over the clean ones.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import machine  # noqa: E402

PR_SET_CHILD_SUBREAPER = 36


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _reap_all() -> None:
    """Wait for every descendant left (orphans come to this process, the subreaper)."""
    while True:
        try:
            os.wait()
        except ChildProcessError:
            return


def run_once(checkout: Path, study: Path, env: dict[str, str], folder: Path) -> dict:
    (folder / study.parent.name).mkdir()
    for item in study.parent.iterdir():   # the study's relative paths (FMU, tables) still resolve
        if item.name != "results" and item != study:
            (folder / study.parent.name / item.name).symlink_to(item)
    (folder / "fmus").symlink_to(checkout / "fmus")
    local = folder / study.parent.name / study.name
    shutil.copy(study, local)
    cpu = _children_cpu()
    before = machine.sample()
    began = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "fmuq.cli", "run", str(local), "--fresh", "--quiet"],
                         cwd=folder, capture_output=True, text=True,
                         env=machine.side_environment(checkout, **env, OPENBLAS_NUM_THREADS="1"))
    wall = time.perf_counter() - began
    after = machine.sample()
    _reap_all()
    if out.returncode:
        raise SystemExit(f"{checkout}: exit {out.returncode}: {out.stderr.strip()[-1500:]}")
    used = _children_cpu() - cpu
    w = machine.window(before, after)
    others = max(0.0, (after.busy - before.busy) / machine.TICK - used)
    capacity = w["capacity"]
    return {"wall": wall, "cpu": used, "others": others, "steal": w["steal"],
            "clean": (others + w["steal"]) / capacity < machine.CLEAN, "capacity": capacity,
            "load": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkouts", nargs="+", help="CHECKOUT[:LABEL[:NAME=VALUE,...]]")
    p.add_argument("--study", type=Path, default=Path("studies/wheel_loader_rackstop.toml"))
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    ctypes.CDLL(None).prctl(PR_SET_CHILD_SUBREAPER, 1)
    variants = []
    for item in args.checkouts:
        path, label, env = (item.split(":") + ["", ""])[:3]
        variants.append((Path(path).resolve(), label or path,
                         dict(kv.split("=", 1) for kv in env.split(",") if kv)))
    got: dict[str, list[dict]] = {label: [] for _, label, _ in variants}
    print(f"{args.study}: fmuq run --fresh --quiet, {args.repeats} repeats; target <= 10 s; "
          f"load {os.getloadavg()[0]:.1f}", flush=True)
    for r in range(args.repeats):
        order = variants[r % len(variants):] + variants[:r % len(variants)]
        for checkout, label, env in order:
            folder = Path(tempfile.mkdtemp(prefix="fmuq-ab-"))
            try:
                t = run_once(checkout, checkout / args.study, env, folder)
            finally:
                shutil.rmtree(folder, ignore_errors=True)
            got[label].append(t)
            print(f"  {r + 1} {label:24s} wall {t['wall']:6.2f} s, cpu {t['cpu']:6.2f} s; others {t['others']:5.2f} s, "
                  f"steal {t['steal']:4.2f} s ({100 * (t['others'] + t['steal']) / t['capacity']:.0f} % of "
                  f"{t['capacity']:.1f} cpu-s){'' if t['clean'] else ' NOISY'}; load {t['load']:.1f}", flush=True)
    for label, runs in got.items():
        clean = [t for t in runs if t["clean"]]
        line = (f"{label:24s} median wall {np.median([t['wall'] for t in runs]):.2f} s "
                f"({min(t['wall'] for t in runs):.2f}-{max(t['wall'] for t in runs):.2f}), "
                f"cpu {np.median([t['cpu'] for t in runs]):.2f} s")
        if clean:
            line += (f"; over the {len(clean)} clean runs: wall {np.median([t['wall'] for t in clean]):.2f} s, "
                     f"cpu {np.median([t['cpu'] for t in clean]):.2f} s")
        print(line + "; target <= 10 s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
