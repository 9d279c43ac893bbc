"""Executors: the same numbers, bit for bit, from every backend and worker count; reuse and recycling."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from conftest import build_pythonfmu
from fmuq.execution import get_executor
from fmuq.execution.processes import ProcessExecutor
from fmuq.execution.progress import Progress
from fmuq.orchestrate import run_study
from fmuq.plan import Plan
from fmuq.study import ExecutionSpec, load_study

FMUS = Path(__file__).parent / "fmus"


def mass_damper_study(tmp: Path, fmu: Path, results: str) -> Path:
    path = tmp / f"{results}.toml"
    path.write_text(f"""
[model]
fmu = "{fmu}"
fmi_type = "ModelExchange"
stop = 1.0
output_interval = 0.01

[uncertain.stiffness]
variable = "spring.c"
distribution = "uniform"
lower = 9000.0
upper = 11000.0

[uncertain.mass]
variable = "mass.m"
distribution = "uniform"
lower = 0.9
upper = 1.1

[outputs]
variables = ["y", "mass.v"]

[method]
name = "montecarlo"
runs = 10

[results]
dir = "{tmp / results}"
""")
    return path


def random_plan(study, runs: int, seed: int = 1) -> Plan:
    germ = np.random.default_rng(seed).uniform(-1, 1, (runs, len(study.germ_names)))
    return Plan("montecarlo", germ, list(study.germ_names), {"sampling": "random", "seed": seed})


def test_every_executor_gives_the_same_bits(mass_damper_fmu, tmp_path):
    runs = 10
    results = {}
    for label, executor, workers in [("serial", "serial", 1), ("processes1", "processes", 1),
                                     ("processes2", "processes", 2), ("dask2", "dask", 2)]:
        study = load_study(mass_damper_study(tmp_path, mass_damper_fmu, label))
        plan = random_plan(study, runs)
        results[label] = run_study(study, plan, progress=False, executor=executor, workers=workers)
    reference = results["serial"]
    assert list(reference.status.values) == ["ok"] * runs
    for label, ds in results.items():
        for name in ("y", "mass.v"):
            assert np.array_equal(ds[name].values, reference[name].values), (label, name)
        assert np.array_equal(ds["stiffness"].values, reference["stiffness"].values)
        on_disk = xr.load_dataset(tmp_path / label / "results.nc")
        assert np.array_equal(on_disk["y"].values, reference["y"].values)
    # the runs are the FMU's numbers: one node against a direct FMPy simulation
    from fmpy import simulate_fmu

    direct = simulate_fmu(str(mass_damper_fmu), fmi_type="ModelExchange", stop_time=1.0, output_interval=0.01,
                          start_values={"spring.c": float(reference["stiffness"][3]),
                                        "mass.m": float(reference["mass"][3])}, output=["y"])
    np.testing.assert_allclose(np.interp(reference.time, direct["time"], direct["y"]), reference["y"][3],
                               rtol=0, atol=1e-12)
    # the dataset layout of ARCHITECTURE.md
    ds = reference
    assert set(ds.dims) == {"run", "time"} and ds.sizes["time"] == 101
    assert {"xi_stiffness", "stiffness", "xi_mass", "mass"} <= set(ds.coords)
    assert ds["y"].dtype == np.float64 and ds["mass.v"].attrs["units"] == "m/s"
    assert ds["mass.v"].attrs["long_name"] == "Absolute velocity of component"
    for key in ("study_text", "study_digest", "fmu_guid", "fmu_sha256", "fmuq_version", "created"):
        assert ds.attrs[key], key
    assert ds.attrs["fmu_guid"] == "{98cf8448-d86d-4ecd-bdec-ce2b9a664fbd}"


@pytest.fixture(scope="module")
def p_fmu(tmp_path_factory) -> Path:
    return build_pythonfmu(FMUS / "iso_misbehave.py", tmp_path_factory.mktemp("p_fmu"))


def test_workers_are_recycled_and_reuse_one_runner(tmp_path, p_fmu):
    study = load_study(_p_study(tmp_path, p_fmu))
    p = np.array([1.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0])
    plan = Plan("montecarlo", ((p - 0.5) / 20 * 2 - 1)[:, None], ["p"])
    executor = ProcessExecutor(workers=1, recycle_after=3)
    ds = run_study(study, plan, progress=False, executor=executor)
    assert executor.started == 3  # runs 1-3, 4-6, 7
    assert list(ds.status.values) == ["ok"] * len(p)
    np.testing.assert_allclose(ds["y"].values, ds["p"].values[:, None] * (1 + ds.time.values[None, :]),
                               rtol=1e-12)


def _p_study(tmp: Path, fmu: Path) -> Path:
    path = tmp / "p.toml"
    path.write_text(f"""
[model]
fmu = "{fmu}"
stop = 1.0
output_interval = 0.1

[uncertain.p]
distribution = "uniform"
lower = 0.5
upper = 20.5

[outputs]
variables = ["y"]

[method]
name = "montecarlo"

[results]
dir = "{tmp / 'results'}"
""")
    return path


def test_get_executor_by_name_only():
    assert type(get_executor(ExecutionSpec(executor="serial"))).__name__ == "SerialExecutor"
    assert get_executor(ExecutionSpec(executor="processes", workers=3)).workers == 3
    with pytest.raises(ValueError, match="unknown executor 'mpi'"):
        get_executor(ExecutionSpec(executor="mpi"))


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_on_a_terminal_and_quiet_elsewhere():
    tty, log = _Tty(), io.StringIO()
    for stream in (tty, log):
        bar = Progress(10, done=2, stream=stream, interval=0.0)
        for status in ["ok"] * 6 + ["timeout", "crashed"]:
            bar.update(status)
        bar.close(["run 8: timeout: no result after 1 s"])
    assert "10/10 runs" in tty.getvalue() and "runs/s" in tty.getvalue() and "ETA" in tty.getvalue()
    assert "failures 2" in tty.getvalue()
    lines = log.getvalue().splitlines()
    assert len(lines) == 2 and "\r" not in log.getvalue()
    assert lines[0].startswith("fmuq: 8 runs in") and "2 resumed" in lines[0]
    assert "2 failed (1 crashed, 1 timeout)" in lines[0]


@pytest.mark.parametrize("executor", ["serial", "processes"])
def test_a_runner_that_cannot_start_fails_every_run_and_the_study_completes(tmp_path, p_fmu, executor):
    study = load_study(_p_study(tmp_path, p_fmu))
    plan = Plan("montecarlo", np.zeros((3, 1)), ["p"])
    # int(spec) raises TypeError: a factory that fails, picklable by reference without importing this
    # (heavy) test module in every worker
    ds = run_study(study, plan, progress=False, executor=executor, workers=2, runner_factory=int)
    assert list(ds.status.values) == ["failed"] * 3
    assert all(m.startswith("could not start the FMU: TypeError: int()") for m in ds.message.values)


def test_dask_through_a_scheduler_address(tmp_path, p_fmu, monkeypatch):
    from distributed import LocalCluster

    monkeypatch.setenv("FMUQ_CACHE", str(tmp_path / "cache"))  # a scheduler address: the FMU travels there
    study = load_study(_p_study(tmp_path, p_fmu))
    plan = Plan("montecarlo", np.array([[-0.95], [-0.05], [0.45]]), ["p"])  # p = 1, 10, 15
    serial = run_study(study, plan, progress=False, executor="serial")
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster:
        study.execution.scheduler = cluster.scheduler_address
        ds = run_study(study, plan, fresh=True, progress=False, executor="dask")
    assert list(ds.status.values) == ["ok"] * 3
    np.testing.assert_array_equal(ds["y"].values, serial["y"].values)
    assert [p.read_bytes() for p in (tmp_path / "cache").glob("*.fmu")] == [p_fmu.read_bytes()]


def test_run_guarded_and_the_retry_feed():
    from fmuq.execution.base import TaskFeed, run_guarded
    from fmuq.fmu import RunResult, RunTask

    class NaNRunner:
        def run(self, task):
            return RunResult(task.index, "ok", "", {"y": np.array([1.0, np.nan])}, 0.1)

    class RaisingRunner:
        def run(self, task):
            raise RuntimeError("line one\nline two")

    nan = run_guarded(NaNRunner(), RunTask(3))
    assert (nan.status, nan.message) == ("nonfinite", "non-finite values in y") and nan.outputs is not None
    assert run_guarded(RaisingRunner(), RunTask(4)).message == "RuntimeError: line one line two"

    feed = TaskFeed([RunTask(0), RunTask(1)], retries=1)
    first = feed.next()
    assert feed.settle(RunResult(0, "crashed", "worker died", None, 0.0)) is None  # queued again
    assert feed.next() is first  # retries go first
    final = feed.settle(RunResult(0, "crashed", "worker died", None, 0.0))
    assert final.message == "worker died (after 2 attempts)"
    task = feed.next()
    feed.requeue(task)  # never ran: not an attempt
    assert feed.next() is task and feed.settle(RunResult(1, "timeout", "late", None, 0.0)) is None
    assert feed.next().index == 1 and feed.next() is None


def test_workers_see_the_environment_and_folder_of_the_parent_now(tmp_path, monkeypatch):
    """On Linux workers fork from a server started earlier (warm_up): they still take the parent's
    environment and working directory as they are when the worker starts, not the server's."""
    import os

    from fmuq.execution.prestart import start as warm_up
    from fmuq.execution.prestart import uses_fork_server
    from fmuq.fmu import RunnerSpec, RunTask
    from worker_probe import Probe

    spec = RunnerSpec(fmu_path=Path("probe.fmu"), fmi_type="CoSimulation", start=0.0, stop=1.0,
                      output_interval=1.0, outputs=["y"])
    warm_up()
    seen: dict[int, str] = {}
    with ProcessExecutor(workers=2, runner_factory=Probe) as executor:
        executor.map_runs(spec, [RunTask(i) for i in range(4)], lambda r: seen.__setitem__(r.index, r.message))
    monkeypatch.setenv("FMUQ_PROBE", "set after the server started")
    monkeypatch.chdir(tmp_path)
    with ProcessExecutor(workers=2, runner_factory=Probe, recycle_after=2) as executor:
        executor.map_runs(spec, [RunTask(i) for i in range(4, 10)], lambda r: seen.__setitem__(r.index, r.message))
        assert executor.started >= 3  # recycled: successors ran some of these runs
    later = {seen[i].rsplit(" ", 1)[0] for i in range(4, 10)}
    assert later == {f"set after the server started {tmp_path}"}
    assert all(seen[i].startswith("- ") for i in range(4))
    parents = {int(seen[i].rsplit(" ", 1)[1]) for i in range(10)}
    if uses_fork_server():
        assert os.getpid() not in parents  # forked by the server, not by this process
    else:
        assert parents == {os.getpid()}


@pytest.mark.parametrize("workers, runs, recycle_after, expected", [(1, 6, 3, 2), (1, 9, 3, 3), (1, 7, 3, 3)])
def test_no_worker_is_started_that_would_get_no_run(workers, runs, recycle_after, expected):
    """A recycled worker's successor starts ahead only while runs remain beyond what the running workers
    can still take: when the runs divide into whole worker lifetimes no successor is left idle at the end
    (each would have cost a worker's start-up on the cores the last runs need)."""
    from fmuq.fmu import RunnerSpec, RunTask
    from worker_probe import Probe

    spec = RunnerSpec(fmu_path=Path("probe.fmu"), fmi_type="CoSimulation", start=0.0, stop=1.0,
                      output_interval=1.0, outputs=["y"])
    seen = {}
    with ProcessExecutor(workers=workers, runner_factory=Probe, recycle_after=recycle_after) as executor:
        executor.map_runs(spec, [RunTask(i) for i in range(runs)], lambda r: seen.__setitem__(r.index, r))
        assert executor.started == expected
    assert sorted(seen) == list(range(runs)) and all(r.status == "ok" for r in seen.values())
    assert len({int(r.message.rsplit(" ", 1)[1]) for r in seen.values()}) >= 1


def test_a_worker_sends_a_full_block_of_results_without_waiting_for_the_parent():
    """The worker's end of the pipe gets a send buffer that takes the largest results message the parent
    asks for (blocks.send_buffer): written with nobody reading, it fits whole, where the default buffer
    would block (checked on a non-blocking socket: no timing involved)."""
    import multiprocessing
    import socket

    from fmuq.execution.blocks import send_buffer

    def fits(conn, size: int) -> bool:
        sock = socket.socket(fileno=conn.fileno())
        try:
            sock.setblocking(False)
            sock.sendall(b"x" * size)
            return True
        except BlockingIOError:
            return False
        finally:
            sock.detach()

    reader, writer = multiprocessing.Pipe()
    capacity = send_buffer(writer)
    assert capacity >= 1 << 16 and fits(writer, capacity)
    plain_reader, plain = multiprocessing.Pipe()
    if capacity >= 1 << 20:  # the kernel allowed the enlargement (net.core.wmem_max): the default cannot take it
        assert not fits(plain, capacity)
    for conn in (reader, writer, plain_reader, plain):
        conn.close()
    executor = ProcessExecutor(workers=1)  # and no block is planned larger than that message
    executor._run_time, executor._bytes_per_run, executor._result_bytes = 1e-6, 10_000.0, 100_000
    assert executor._block_size() == 10


def test_the_default_recycling_is_lengthened_only_for_short_runs():
    """[execution] recycle_after left out: 500 runs, or as many as keep a replacement's start-up at 2 % of a
    worker's life (a count the user gives is kept as it is)."""
    from types import SimpleNamespace

    from fmuq.execution.base import RECYCLE_CAP, recycle_limit, recycling

    assert recycle_limit(startup=0.2, run_time=0.15) == 500          # 0.2 s / 75 s of runs: 0.3 %
    assert recycle_limit(startup=0.03, run_time=0.0003) == 5000      # 0.03 s / (0.02 * 0.3 ms)
    assert recycle_limit(startup=1.0, run_time=1e-6) == RECYCLE_CAP
    assert recycling(SimpleNamespace(recycle_after=3), 1000) == (3, False)
    assert recycling(SimpleNamespace(recycle_after=0), 1000) == (None, False)
    assert recycling(SimpleNamespace(recycle_after=None), 1000) == (500, True)
    assert recycling(SimpleNamespace(), 1000) == (1000, False)


@pytest.mark.parametrize("recycle_after, runs, expected", [(None, 1200, 1), (500, 1200, 3), (3, 30, 10)])
def test_short_runs_do_not_recycle_their_workers_by_default(recycle_after, runs, expected):
    """Near-instant runs on one worker: with the study default (recycle_after left out) the worker lives
    on past 500 runs; a count the user gives (500, 3) is kept: replaced every 500 or 3 runs."""
    from fmuq.fmu import RunnerSpec, RunTask
    from fmuq.study.schema import ExecutionSpec
    from worker_probe import Probe

    spec = RunnerSpec(fmu_path=Path("probe.fmu"), fmi_type="CoSimulation", start=0.0, stop=1.0,
                      output_interval=1.0, outputs=["y"])
    execution = ExecutionSpec(workers=1) if recycle_after is None else ExecutionSpec(workers=1,
                                                                                    recycle_after=recycle_after)
    seen = {}
    with ProcessExecutor.from_spec(execution, runner_factory=Probe) as executor:
        executor.map_runs(spec, [RunTask(i) for i in range(runs)], lambda r: seen.__setitem__(r.index, r))
        assert executor.started == expected
    assert sorted(seen) == list(range(runs)) and all(r.status == "ok" for r in seen.values())


@pytest.mark.parametrize("recycle_after, expected", [(None, 1), (500, 3)])
def test_the_serial_executor_recycles_its_runner_by_the_same_rule(recycle_after, expected):
    from fmuq.execution.serial import SerialExecutor
    from fmuq.fmu import RunnerSpec, RunTask
    from fmuq.study.schema import ExecutionSpec
    from worker_probe import Probe

    built = []
    spec = RunnerSpec(fmu_path=Path("probe.fmu"), fmi_type="CoSimulation", start=0.0, stop=1.0,
                      output_interval=1.0, outputs=["y"])
    execution = ExecutionSpec(workers=1) if recycle_after is None else ExecutionSpec(recycle_after=recycle_after)
    executor = SerialExecutor.from_spec(execution, runner_factory=lambda s: built.append(1) or Probe(s))
    seen = {}
    executor.map_runs(spec, [RunTask(i) for i in range(1200)], lambda r: seen.__setitem__(r.index, r))
    assert len(built) == expected and sorted(seen) == list(range(1200))
