"""A dask cluster of separate processes for tests: `dask scheduler` and `dask worker` started through
the dask command line, in a folder of their own, as an operator would start them on other machines."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

REPO = Path(__file__).resolve().parents[1]


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.terminate()
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)


@contextmanager
def separate_cluster(folder: Path, workers: int = 1, nanny: bool = True,
                     env: dict[str, str] | None = None, startup: float = 120.0) -> Iterator[str]:
    """Start a scheduler and `workers` single-threaded workers with `folder` as their working
    directory; yield the scheduler address once every worker is registered."""
    from distributed import Client

    folder.mkdir(parents=True, exist_ok=True)
    environment = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
    scheduler_file = folder / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    log = open(folder / "cluster.log", "ab")
    processes = [subprocess.Popen(dask + ["scheduler", "--port", "0", "--no-dashboard", "--scheduler-file",
                                          str(scheduler_file)], cwd=folder, env=environment,
                                  stdout=log, stderr=log)]
    try:
        deadline = time.monotonic() + startup
        while not scheduler_file.exists():
            if time.monotonic() > deadline or processes[0].poll() is not None:
                raise RuntimeError(f"the dask scheduler did not start (see {folder / 'cluster.log'})")
            time.sleep(0.1)
        worker = dask + ["worker", "--scheduler-file", str(scheduler_file), "--nthreads", "1",
                         "--no-dashboard"] + ([] if nanny else ["--no-nanny"])
        processes += [subprocess.Popen(worker, cwd=folder, env=environment, stdout=log, stderr=log)
                      for _ in range(workers)]
        with Client(scheduler_file=str(scheduler_file), timeout=startup) as client:
            client.wait_for_workers(workers, timeout=startup)
            address = client.scheduler.address
        yield address
    finally:
        for process in reversed(processes):
            _stop(process)
        log.close()
