"""FMUs travel to a remote dask cluster by content: workers started as separate processes (`dask scheduler`,
`dask worker`) in another working directory, where the study's relative FMU paths do not exist, run the
study from their own sha256-checked copies and give the serial executor's numbers bit for bit."""

from __future__ import annotations

import hashlib
import os
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import build_pythonfmu, vendor_fmu
from dask_processes import separate_cluster
from fmuq.execution.dask import DaskExecutor
from fmuq.orchestrate import run_study
from fmuq.plan import Plan
from fmuq.study import load_study
from test_system_study import study_text

FMUS = Path(__file__).parent / "fmus"


def p_study(runs_dir: str) -> str:
    return f"""
[model]
fmu = "model.fmu"
stop = 1.0
output_interval = 0.1

[uncertain.p]
distribution = "uniform"
lower = 0.5
upper = 8.5

[outputs]
variables = ["y"]

[method]
name = "montecarlo"

[results]
dir = "{runs_dir}"
"""


def plan_for(p_values) -> Plan:
    p = np.asarray(p_values, dtype=float)
    return Plan("montecarlo", ((p - 0.5) / 8.0 * 2.0 - 1.0)[:, None], ["p"])


def remote(study, plan, address: str, **options):
    executor = DaskExecutor(workers=2, scheduler=address, **options)
    try:
        return run_study(study, plan, progress=False, fresh=True, executor=executor), executor.events
    finally:
        executor.close()


def restart(address: str) -> None:
    """Every worker restarted by its nanny (a worker keeps its runners, and so its FMUs, across studies)."""
    from distributed import Client

    with Client(address) as client:
        client.restart(wait_for_workers=True)


@pytest.mark.slow
def test_fmus_travel_to_workers_that_cannot_see_them(tmp_path, monkeypatch, vendor_dir):
    client = tmp_path / "client"  # the study's folder: FMU paths relative to it
    client.mkdir()
    build = build_pythonfmu(FMUS / "iso_misbehave.py", tmp_path / "build")
    shutil.copy(build, client / "model.fmu")
    for name in ("ramp", "add"):
        shutil.copy(vendor_fmu(name, vendor_dir), client / f"{name}.fmu")
    (client / "single.toml").write_text(p_study("single"))
    (client / "system.toml").write_text(study_text({"ramp": "ramp.fmu", "add": "add.fmu"}))
    monkeypatch.chdir(client)
    single, system = load_study(Path("single.toml")), load_study(Path("system.toml"))
    # the studies name their FMUs relative to this folder (the loader makes them absolute, which the
    # workers, on this same machine, could open): relative paths exist here and not in theirs
    single = replace(single, model=replace(single.model, fmu=Path("model.fmu")))
    components = [replace(c, fmu=Path(c.fmu.name)) for c in system.model.system.components]
    system = replace(system, model=replace(system.model, system=replace(system.model.system,
                                                                        components=components)))
    assert single.runner_spec().fmu_path == Path("model.fmu")
    assert [c.fmu for c in system.runner_spec().components] == [Path("ramp.fmu"), Path("add.fmu")]

    healthy = [1.0, 7.0, 8.0, 0.7, 7.6]  # round(p) in {1, 7, 8}: y = p (1 + t)
    serial = run_study(single, plan_for(healthy), progress=False, executor="serial")
    system_plan = Plan("collocation", np.array([[-0.6], [0.1], [0.9]]), list(system.germ_names))
    system_serial = run_study(system, system_plan, progress=False, executor="serial")

    cache = tmp_path / "worker-cache"
    elsewhere = tmp_path / "elsewhere"
    with separate_cluster(elsewhere, workers=2, env={"FMUQ_CACHE": str(cache)}) as address:
        from distributed import Client

        with Client(address) as probe:  # the workers' working directory has none of the study's files
            assert set(probe.run(os.getcwd).values()) == {str(elsewhere)}
            assert not any(probe.run(os.path.exists, "model.fmu").values())

        # p = 5 aborts its worker: that run alone is crashed (found by the worker leaving the scheduler,
        # which itself would try the task again), the nanny restarts the worker, which finds its cache
        p_values = healthy[:2] + [5.0] + healthy[2:]
        ds, events = remote(single, plan_for(p_values), address, timeout=60.0)
        assert list(ds.status.values) == ["ok", "ok", "crashed", "ok", "ok", "ok"]
        ok = ds.status.values == "ok"
        assert np.array_equal(ds["y"].values[ok], serial["y"].values)
        assert 1 <= events["shipped"] <= 2  # once per worker at most (they share this machine's cache)

        sha = hashlib.sha256((client / "model.fmu").read_bytes()).hexdigest()
        assert (cache / f"{sha}.fmu").read_bytes() == (client / "model.fmu").read_bytes()
        assert (cache / sha / "modelDescription.xml").is_file()  # extracted once, in the cache

        # the system: each component travels; a second study sends nothing (cached across studies)
        ds, events = remote(system, system_plan, address, timeout=60.0)
        assert list(ds.status.values) == ["ok"] * 3
        for name in ("add.y", "r1.out"):
            assert np.array_equal(ds[name].values, system_serial[name].values), name
        assert 2 <= events["shipped"] <= 4
        restart(address)  # new worker processes: nothing in memory, only the cache on disk
        ds, events = remote(system, system_plan, address, timeout=60.0)
        assert events["shipped"] == 0 and list(ds.status.values) == ["ok"] * 3

        # a damaged copy in the cache is not used: it is sent again, checked, stored
        (cache / f"{sha}.fmu").write_bytes(b"not an FMU")
        restart(address)
        ds, events = remote(single, plan_for(healthy), address)
        assert np.array_equal(ds["y"].values, serial["y"].values) and events["shipped"] >= 1
        assert (cache / f"{sha}.fmu").read_bytes() == (client / "model.fmu").read_bytes()


def test_a_worker_cache_takes_only_bytes_with_the_named_sha256(tmp_path, monkeypatch, vendor_dir):
    from fmuq.execution.fmu_cache import fingerprints, localise
    from fmuq.fmu import RunnerSpec
    from fmuq.system.spec import Component, SystemSpec

    monkeypatch.setenv("FMUQ_CACHE", str(tmp_path / "cache"))
    ramp, add = vendor_fmu("ramp", vendor_dir), vendor_fmu("add", vendor_dir)
    spec = RunnerSpec(fmu_path=ramp, fmi_type="CoSimulation", start=0.0, stop=1.0, output_interval=0.1,
                      outputs=["out"], parameters={})
    shas = fingerprints(spec)
    sha = hashlib.sha256(ramp.read_bytes()).hexdigest()
    assert shas == {str(ramp): sha}
    assert localise(spec, shas) == (None, [sha])  # an empty cache: the worker asks for it
    with pytest.raises(ValueError, match="arrived damaged"):
        localise(spec, shas, {sha: ramp.read_bytes()[:-1]})
    assert not list((tmp_path / "cache").iterdir())  # nothing kept of it
    local, missing = localise(spec, shas, {sha: ramp.read_bytes()})
    assert missing == [] and local.fmu_path == tmp_path / "cache" / f"{sha}.fmu"
    assert local.extracted == tmp_path / "cache" / sha and (local.extracted / "modelDescription.xml").is_file()
    assert localise(spec, shas)[0] == local  # from now on, from the cache alone

    system = SystemSpec(components=[Component("r", ramp), Component("a", add)], connections=[], start=0.0,
                        stop=1.0, output_interval=0.1, communication_step=0.1, outputs=["a.y"])
    shas = fingerprints(system)
    local, missing = localise(system, shas)
    assert local is None and missing == [hashlib.sha256(add.read_bytes()).hexdigest()]  # ramp is there
    local, _ = localise(system, shas, {missing[0]: add.read_bytes()})
    assert [c.fmu.parent for c in local.components] == [tmp_path / "cache"] * 2
