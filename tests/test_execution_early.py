"""Process workers started ahead of their study (ProcessExecutor.start, orchestrate.start_workers): they are the
ones that run the study, they learn the final spec, and run_study ends them whatever happens."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from conftest import build_pythonfmu
from fmuq.execution.processes import ProcessExecutor
from fmuq.fmu import RunnerSpec, RunTask
from fmuq.fmu.runner import output_grid
from fmuq.orchestrate import run_study, start_workers
from fmuq.plan import Plan
from fmuq.study import load_study

FMUS = Path(__file__).parent / "fmus"
GRID = output_grid(0.0, 1.0, 0.1)


@pytest.fixture(scope="module")
def sticky_fmu(tmp_path_factory) -> Path:
    return build_pythonfmu(FMUS / "sticky_reset.py", tmp_path_factory.mktemp("sticky"))


def _spec(fmu: Path, output: str, **kw) -> RunnerSpec:
    return RunnerSpec(**{**dict(fmu_path=fmu, fmi_type="CoSimulation", start=0.0, stop=1.0, output_interval=0.1,
                                outputs=[output]), **kw})


def _run(executor: ProcessExecutor, spec: RunnerSpec, tasks: list[RunTask]) -> dict[int, object]:
    got: dict[int, object] = {}
    executor.map_runs(spec, tasks, lambda r: got.__setitem__(r.index, r))
    return got


def test_the_worker_started_ahead_runs_the_study(sticky_fmu):
    """The sticky FMU's reset keeps the last run's state (x(0) = the previous run's end). The first run on the
    worker started ahead starts at x(0) = 0.5 (the truth: x = 0.5 + p t), and the pool map_runs uses is the
    one started."""
    executor = ProcessExecutor(workers=1, recycle_after=None)
    spec = _spec(sticky_fmu, "x")
    executor.start(spec)
    got = _run(executor, spec, [RunTask(0, {"p": 1.0})])
    assert got[0].status == "ok"
    np.testing.assert_allclose(got[0].outputs["x"], 0.5 + 1.0 * GRID, atol=1e-12)
    assert executor.started == 1  # the early worker ran the study: no second one was forked


class _Receiver:
    def __init__(self, executor: ProcessExecutor) -> None:
        self.executor, self.events = executor, []

    def __call__(self, result) -> None:
        self.events.append(result.index)

    def runs_started(self) -> None:
        pool = self.executor._pool
        self.processes = [w.process for w in pool]
        self.events.append(("started", [(len(w.queue), w.ready) for w in pool], self.executor._exhausted))


def test_the_receiver_hears_once_when_every_worker_has_its_first_tasks(sticky_fmu):
    """runs_started() (the orchestrator then starts results.nc's fixed part): once, before any result, when both
    workers started ahead and ready have tasks. Both workers are gone when map_runs returns."""
    executor = ProcessExecutor(workers=2, recycle_after=None)
    spec = _spec(sticky_fmu, "x")
    executor.start(spec)
    executor._ahead._thread.join()
    assert all(worker.conn.poll(60) for worker in executor._ahead.workers)  # both loaded: 'ready' is waiting
    receiver = _Receiver(executor)
    executor.map_runs(spec, [RunTask(i, {"p": 1.0}) for i in range(6)], receiver)
    first, *rest = receiver.events
    assert first[0] == "started" and sorted(rest) == list(range(6))
    assert all(queued and ready for queued, ready in first[1]) and len(first[1]) == 2  # both had tasks
    assert len(receiver.processes) == 2 and not executor._pool and not executor._leaving.workers
    assert not any(process.is_alive() for process in receiver.processes)


def test_the_receiver_hears_while_a_worker_is_still_loading(monkeypatch):
    """The worker started ahead has its first task while the second takes a second to load: runs_started()
    comes once, then (the parent would only wait), not when the slow worker is ready."""
    from worker_probe import SlowToLoad

    executor = ProcessExecutor(workers=2, recycle_after=None, runner_factory=SlowToLoad)
    executor.start(None, runs=1)
    executor._ahead._thread.join()  # forked (with the environment as it is now)
    assert executor._ahead.workers[0].conn.poll(60)  # and loaded: its 'ready' is waiting
    monkeypatch.setenv("FMUQ_PROBE_SLOW", "1")  # the second worker, forked by map_runs, loads slowly
    receiver = _Receiver(executor)
    executor.map_runs(None, [RunTask(i) for i in range(3)], receiver)
    started = [e for e in receiver.events if isinstance(e, tuple)]
    assert len(started) == 1 and started[0][1] == [(1, True), (0, False)]  # one task out, the other loading
    assert sorted(e for e in receiver.events if not isinstance(e, tuple)) == list(range(3))
    executor.close()


def test_the_runs_spec_reaches_a_worker_started_ahead(sticky_fmu):
    """Started with reuse = "reset", run with "reinstantiate" (the preflight's verdict, learnt later): the second
    run on the same worker starts clean too (with "reset" it would start at the first run's end, 1.5)."""
    executor = ProcessExecutor(workers=1, recycle_after=None)
    executor.start(_spec(sticky_fmu, "x", reuse="reset"))
    got = _run(executor, _spec(sticky_fmu, "x", reuse="reinstantiate"), [RunTask(0, {"p": 1.0}), RunTask(1, {"p": 2.0})])
    for index, p in ((0, 1.0), (1, 2.0)):
        np.testing.assert_allclose(got[index].outputs["x"], 0.5 + p * GRID, atol=1e-12)
    assert executor.started == 1


def _study(tmp: Path, fmu: Path):
    path = tmp / "sticky.toml"
    path.write_text(f"""
[model]
fmu = "{fmu}"
stop = 1.0
output_interval = 0.1

[uncertain.p]
distribution = "uniform"
lower = 1.0
upper = 3.0

[outputs]
variables = ["x"]

[method]
name = "montecarlo"

[execution]
executor = "processes"
workers = 2
reuse = "reinstantiate"

[results]
dir = "{tmp / 'results'}"
""")
    return load_study(path)


def test_run_study_runs_on_the_started_workers_and_ends_them(sticky_fmu, tmp_path):
    study = _study(tmp_path, sticky_fmu)
    germ = np.linspace(-1, 1, 6)[:, None]
    started = start_workers(study, runs=6)
    backend = started.backend
    results = run_study(study, Plan("montecarlo", germ, ["p"]), progress=False, started=started)
    assert list(results.status.values) == ["ok"] * 6
    p = results["p"].values
    np.testing.assert_allclose(results["x"].values, 0.5 + p[:, None] * GRID[None, :], atol=1e-12)
    assert backend.started == 2 and not backend._pool and not backend._ahead.workers and not backend._leaving.workers
    assert started.extraction.folder is None  # removed


def test_started_workers_end_when_run_study_refuses_the_plan(sticky_fmu, tmp_path):
    study = _study(tmp_path, sticky_fmu)
    started = start_workers(study)
    workers = started.backend._ahead
    workers._thread.join()
    processes = [w.process for w in workers.workers]
    assert len(processes) == 2
    with pytest.raises(ValueError, match="germs"):
        run_study(study, Plan("montecarlo", np.zeros((2, 1)), ["q"]), progress=False, started=started)
    assert not any(process.is_alive() for process in processes)
    assert started.extraction.folder is None


def test_no_workers_are_started_for_another_executor(sticky_fmu, tmp_path):
    assert start_workers(_study(tmp_path, sticky_fmu), executor="serial") is None


# ----------------------------------------------------------------------------- the memory-growth guard

@pytest.fixture(scope="module")
def leaky_fmu(tmp_path_factory) -> Path:
    return build_pythonfmu(FMUS / "leaky.py", tmp_path_factory.mktemp("leaky"))


@pytest.mark.parametrize("leak_mb, workers_started", [(0.0, 1), (16.0, 3)])
def test_a_worker_that_grows_past_the_limit_is_replaced(leaky_fmu, monkeypatch, leak_mb, workers_started):
    """leaky keeps leak_mb MiB per run for good. With the limit at 40 MiB of growth over a worker's size after its
    first block, and one run per block: a worker's 4th result shows 48 MiB (3 x 16), it gets no more runs, ends
    the one queued and is replaced: 14 runs take 3 workers (5 + 5 + 4 runs). Without a leak 1 worker does them
    all (the default recycling alone keeps a worker for 500 runs). Every run is ok either way, y = p (1 + t)."""
    import fmuq.execution.processes as processes

    monkeypatch.setattr(processes, "RECYCLE_GROWTH", 40 * 2 ** 20)
    monkeypatch.setattr(processes, "BLOCK_SECONDS", 1e-9)  # one run per block, two blocks queued
    executor = ProcessExecutor.from_spec(type("Spec", (), {"workers": 1, "recycle_after": None})())
    p = [1.0 + i for i in range(14)]
    got = _run(executor, _spec(leaky_fmu, "y"), [RunTask(i, {"p": v, "leak_mb": leak_mb}) for i, v in enumerate(p)])
    assert [got[i].status for i in range(14)] == ["ok"] * 14
    for i, v in enumerate(p):
        np.testing.assert_allclose(got[i].outputs["y"], v * (1.0 + GRID), rtol=1e-12)
    assert executor.started == workers_started


def test_a_leak_the_guard_caught_reaches_the_results_and_the_statistics(leaky_fmu, monkeypatch, tmp_path):
    """The same leak through run_study and the Monte Carlo statistics: the results' findings and the statistics'
    warnings name the 3 workers that grew past the limit (each after its 4th result, as above: the third has no
    successor, nothing is left) and their growth (48 MiB: the 3 runs' 16 MiB after the first block set the base);
    the runs themselves are exact, y = p (1 + t)."""
    import fmuq.execution.processes as processes
    from fmuq import findings
    from fmuq.methods import analyze_results

    monkeypatch.setattr(processes, "RECYCLE_GROWTH", 40 * 2 ** 20)
    monkeypatch.setattr(processes, "BLOCK_SECONDS", 1e-9)
    path = tmp_path / "leaky.toml"
    path.write_text(f"""
[model]
fmu = "{leaky_fmu}"
stop = 1.0
output_interval = 0.1

[parameters]
leak_mb = 16.0

[uncertain.p]
distribution = "uniform"
lower = 1.0
upper = 3.0

[outputs]
variables = ["y"]

[method]
name = "montecarlo"

[execution]
executor = "processes"
workers = 1

[results]
dir = "{tmp_path / 'results'}"
""")
    study = load_study(path)
    plan = Plan("montecarlo", np.linspace(-1, 1, 14)[:, None], ["p"])
    results = run_study(study, plan, progress=False)
    np.testing.assert_allclose(results["y"].values, results["p"].values[:, None] * (1.0 + GRID), rtol=1e-12)
    (found,) = findings.load(results.attrs)
    assert found.check == "memory" and found.extra["workers"] == 3 and found.limit == 40
    assert 47 <= found.value <= 60  # 48 MiB kept, plus what the runtime allocated meanwhile
    stats = analyze_results(results, study)
    assert any(line.startswith("[memory]") and "3 worker process(es)" in line for line in findings.lines(stats.attrs))


# ----------------------------------------------------------------------------- the study's end

def test_the_last_runs_go_to_the_idle_worker(tmp_path_factory):
    """3 runs on 2 workers, the first 1.5 s long, the others 0.05 s. A worker gets a second block queued behind
    its running one only while more runs are left than workers: so the worker running the long one holds
    nothing else, and the other does both short runs (with the queued block the long run's worker would
    hold the second run too, and the other worker would idle for 1.5 s)."""
    fmu = build_pythonfmu(FMUS / "pid_timed.py", tmp_path_factory.mktemp("pid"))
    executor = ProcessExecutor(workers=2, recycle_after=None)
    got = _run(executor, _spec(fmu, "pid"), [RunTask(i, {"seconds": s}) for i, s in enumerate([1.5, 0.05, 0.05])])
    assert [got[i].status for i in range(3)] == ["ok"] * 3
    pid = [got[i].outputs["pid"][-1] for i in range(3)]
    assert pid[1] == pid[2] != pid[0]


def _started_ahead(monkeypatch, hurry: bool) -> list:
    """Two SlowToLoad workers (a second each) started ahead on a machine of 2 cores: (the workers, when the first
    had loaded by its 'ready'), after the starting thread is done, or after map_runs' take() came at once."""
    import fmuq.execution.processes as processes
    from worker_probe import SlowToLoad

    monkeypatch.setattr(processes, "available_cores", lambda: 2)
    monkeypatch.setenv("FMUQ_PROBE_SLOW", "1")
    executor = ProcessExecutor(workers=2, recycle_after=None, runner_factory=SlowToLoad)
    executor.start(None)
    if not hurry:
        executor._ahead._thread.join()
    workers = executor._ahead.take()
    try:
        kind, loaded = workers[0].conn.recv()
        assert kind == "ready" and workers[1].conn.poll(60)  # the second loaded too
        return [worker.started_at for worker in workers], loaded
    finally:
        for worker in workers:
            worker.kill()


def test_workers_started_ahead_load_one_at_a_time_beside_the_preparing_parent(monkeypatch):
    """With 2 cores and the parent preparing on one, the second worker is forked once the first has loaded (its
    'ready' says when, on the same monotonic clock), not beside it."""
    (first, second), loaded = _started_ahead(monkeypatch, hurry=False)
    assert loaded - first >= 1.0 and second >= loaded


def test_map_runs_taking_the_workers_forks_the_rest_at_once(monkeypatch):
    """take() (map_runs begins: the parent no longer prepares) does not wait for the first worker's load."""
    (first, second), loaded = _started_ahead(monkeypatch, hurry=True)
    assert second - first < 0.5 and second < loaded


def test_closing_before_map_runs_forks_no_more_workers(monkeypatch):
    """A study that stops before its runs (close() without map_runs) ends the worker loading and forks none of
    those still waiting their turn."""
    import fmuq.execution.processes as processes
    from worker_probe import SlowToLoad

    monkeypatch.setattr(processes, "available_cores", lambda: 2)
    monkeypatch.setenv("FMUQ_PROBE_SLOW", "1")
    executor = ProcessExecutor(workers=2, recycle_after=None, runner_factory=SlowToLoad)
    executor.start(None)
    while executor.started < 1:
        time.sleep(0.01)
    first = executor._ahead.workers[0].process
    executor.close()
    assert executor.started == 1 and not first.is_alive()
