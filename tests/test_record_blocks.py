"""Runs that travel as blocks: records packed (and digested) in a worker, tasks as parameter columns,
retries settled per block. Each is checked against the one-run-at-a-time path it replaces."""

from __future__ import annotations

from pathlib import Path

import netCDF4
import numpy as np

from fmuq import checkpoint as ckpt
from fmuq.execution.base import TaskFeed
from fmuq.execution.blocks import Planned, TaskBlock
from fmuq.fmu import RunResult
from fmuq.records import RecordPacker
from fmuq.store import ResultsStore
from tests.test_store import TIMES, FakeStudy, plan


def mixed_results() -> list[RunResult]:
    """ok runs, failures without outputs, a non-finite run with outputs, a long multi-byte message."""
    out = []
    for i in range(8):
        status = ["ok", "ok", "failed", "ok", "nonfinite", "crashed", "ok", "timeout"][i]
        outputs = {"y": i + TIMES, "a.b[1]": -i * TIMES} if status in ("ok", "nonfinite") else None
        if status == "nonfinite":
            outputs["y"] = outputs["y"].copy()
            outputs["y"][3] = np.nan
        message = {"failed": "é" * 300, "crashed": "worker process killed by SIGSEGV"}.get(status, "")
        out.append(RunResult(7 - i, status, message, outputs, 0.25 * i, log="printed" if message else ""))
    return out


def record_variables(folder: Path) -> dict[str, np.ndarray]:
    with netCDF4.Dataset(folder / ckpt.NAME) as nc:
        nc.set_auto_mask(False)
        return {name: np.asarray(var[:]) for name, var in nc.variables.items() if var.dimensions[:1] == ("record",)}


def test_a_packed_block_writes_the_records_one_run_at_a_time_writes(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    with ResultsStore(one, FakeStudy(), plan(), TIMES, block_size=3) as store:
        for result in mixed_results():
            store.append(result)
        by_run = store.finalise()
    with ResultsStore(two, FakeStudy(), plan(), TIMES, block_size=3) as store:
        results = mixed_results()
        store.append_block(store.packer()(results[:5]))  # digests made by the packer (a worker's side)
        store.append(results[5])
        store.append_block(store.packer()(results[6:]))
        by_block = store.finalise()
    a, b = record_variables(one), record_variables(two)
    assert set(a) == set(b) and len(a["run_index"]) == 8
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)  # checksums included
    for name in ("y", "a.b[1]", "status", "message", "seconds"):
        np.testing.assert_array_equal(by_run[name].values, by_block[name].values)
    # a reader that trusts nothing accepts every record the packer digested
    assert ckpt.read_checkpoint(two).status.values.tolist() == by_block.status.values.tolist()


def test_explicit_block_size_bounds_each_write_of_a_large_block(tmp_path):
    with ResultsStore(tmp_path, FakeStudy(), plan(), TIMES, block_size=3) as store:
        store.append_block(store.packer()(mixed_results()[:7]))  # 7 rows: written as 3 + 3 + 1
        assert store._records == 7 and len(store.completed) == 7


def test_a_retried_run_in_a_block_is_requeued_and_its_final_message_re_digested(tmp_path):
    feed = TaskFeed([Planned(i) for i in range(3)], retries=1)
    first = [feed.next() for _ in range(3)]
    results = [RunResult(t.index, "failed" if t.index == 1 else "ok", "boom" if t.index == 1 else "",
                         None if t.index == 1 else {"y": TIMES, "a.b[1]": TIMES}, 0.1) for t in first]
    with ResultsStore(tmp_path, FakeStudy(), plan(3), TIMES) as store:
        packer = store.packer()
        settled = feed.settle_block(packer(results))
        assert settled.index.tolist() == [0, 2]       # run 1 goes back for its second attempt
        again = feed.next()
        assert again.index == 1 and feed.next() is None
        final = feed.settle_block(packer([RunResult(1, "failed", "boom", None, 0.1)]))
        assert final.notes[0][0] == "boom (after 2 attempts)"
        store.append_block(settled)
        store.append_block(final)
        store.flush()
    ds = ckpt.read_checkpoint(tmp_path)  # verifies every digest: the restated message's too
    assert ds.status.values.tolist() == ["ok", "failed", "ok"]
    assert ds.message.values[1] == "boom (after 2 attempts)"


def test_task_block_makes_the_tasks_the_parent_would_have_made():
    values = np.array([[80.0 + 1e-13, 0.9], [101.25, 1.1], [np.pi, np.e]])
    block = TaskBlock.of([Planned(2), Planned(0)], ["spring.c", "mass.m"], values)
    tasks = list(block.tasks())
    assert [t.index for t in tasks] == [2, 0]
    assert tasks[0].parameters == {"spring.c": np.pi, "mass.m": np.e}
    assert tasks[1].parameters == {"spring.c": 80.0 + 1e-13, "mass.m": 0.9}
    assert all(type(v) is float for t in tasks for v in t.parameters.values()) and tasks[0].inputs == {}


def test_the_packer_keeps_what_the_parent_reports_for_runs_not_ok():
    block = RecordPacker(["y", "a.b[1]"], len(TIMES))(mixed_results())
    assert not block.all_ok()
    assert block.notes[2] == ("é" * 300, "printed")
    assert bytes(block.message[2]).rstrip(b"\0").decode() == "é" * 120   # clipped to 240 bytes, whole characters
    assert np.isnan(block.outputs[:, 2]).all() and block.outputs[0, 4, 3] != block.outputs[0, 4, 3]
    np.testing.assert_array_equal(block.digests(), ckpt.record_sums(block.index, block.code, block.seconds,
                                                                     block.message, list(block.outputs)))


def test_parameter_columns_are_the_stored_physical_values_and_what_realise_gives(mass_damper_fmu, tmp_path):
    """Runs of a parameter-only study take their values from study.physical_values (one vectorised call,
    the checkpoint's `physical`); the one-node realisation gives the same bits (affine, exp and ppf kinds)."""
    from fmuq.orchestrate import _Tasks
    from fmuq.plan import Plan
    from fmuq.study import load_study

    path = tmp_path / "study.toml"
    path.write_text(f"""
[model]
fmu = "{mass_damper_fmu}"
fmi_type = "ModelExchange"
stop = 1.0
output_interval = 0.01
[uncertain.stiffness]
variable = "spring.c"
distribution = "lognormal"
mu = 9.2
sigma = 0.05
[uncertain.mass]
variable = "mass.m"
distribution = "beta"
alpha = 2.0
beta = 3.0
lower = 0.9
upper = 1.1
[uncertain.damping]
variable = "damper.d"
distribution = "uniform"
lower = 1.0
upper = 2.0
[outputs]
variables = ["y"]
[method]
name = "montecarlo"
[results]
dir = "{tmp_path / 'results'}"
""")
    study = load_study(path)
    germ = np.random.default_rng(5).uniform(-1, 1, (400, 3)) * [3.0, 1.0, 1.0]
    plan = Plan("montecarlo", germ, list(study.germ_names))
    tasks = _Tasks(study, plan, list(range(400)))
    names, values = tasks.columns
    physical = study.physical_values(germ)
    assert names == ["spring.c", "mass.m", "damper.d"]
    for k, name in enumerate(study.germ_names):
        assert np.array_equal(values[:, k], physical[name])
    for task in tasks:
        assert task.parameters == study.realise(germ[task.index]).parameters, task.index
