"""The study's one extraction of its FMU, made by the first process that needs it (fmuq.fmu.archive.extract_shared).

Truths checked against the archive itself (zipfile's own listing and bytes), not against fmuq's extraction:
several processes at once extract exactly once and all see the same complete folder; a process killed in the
middle of extracting leaves no folder under the final name and the next one extracts it whole; a damaged
archive gives a one-line reason and no folder; a runner given the study's folder name fills it.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmuq.fmu import FmuError, FmuRunner, RunnerSpec, RunTask
from fmuq.fmu.archive import NOT_RUN, extract_shared


def _archive(path: Path) -> Path:
    """A zip laid out as an FMU: what extraction must copy (binaries, resources, the description) and what it
    must leave (sources/, documentation/); one member large enough that extracting takes a while."""
    rng = np.random.default_rng(1)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("modelDescription.xml", "<fmiModelDescription/>")
        archive.writestr("binaries/linux64/m.so", rng.bytes(200_000))
        archive.writestr("resources/table.npy", rng.bytes(3_000_000))
        archive.writestr("sources/m.c", "int main(void) { return 0; }")
        archive.writestr("documentation/index.html", "<html/>")
    return path


def _expected(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()
                if not name.startswith(NOT_RUN) and not name.endswith("/")}


def _found(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _extract_logged(fmu: str, folder: str, log: str, go: float, die: bool = False) -> None:
    """In a child process: extract_shared with every real extraction counted in `log` (die: exit halfway
    through the first member while holding the lock, as a killed worker would)."""
    import fmuq.fmu.archive as archive

    real = archive.extract_fmu

    def counted(path, dest=None, checked=False):
        with open(log, "a") as handle:
            handle.write(f"{os.getpid()}\n")
        if die:
            Path(dest).mkdir(parents=True)
            (Path(dest) / "modelDescription.xml").write_text("<fmiModel")  # half written
            os._exit(3)
        return real(path, dest, checked)

    archive.extract_fmu = counted
    while time.time() < go:
        time.sleep(0.001)
    archive.extract_shared(Path(fmu), Path(folder))


def _children(count: int, *args, die: bool = False) -> list[int]:
    ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    go = time.time() + 0.5
    procs = [ctx.Process(target=_extract_logged, args=(*args, go, die)) for _ in range(count)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(30)
    return [p.exitcode for p in procs]


def test_processes_at_once_extract_once_and_see_the_whole_folder(tmp_path):
    fmu = _archive(tmp_path / "m.fmu")
    study = tmp_path / "study"
    study.mkdir()
    folder, log = study / "fmu", tmp_path / "log"
    assert _children(3, str(fmu), str(folder), str(log)) == [0, 0, 0]
    assert len(log.read_text().split()) == 1  # one extraction for three processes
    assert _found(folder) == _expected(fmu)   # every member that running needs, byte for byte; no sources/
    assert sorted(p.name for p in study.iterdir()) == ["fmu", "fmu.lock"]  # no temporary folder left


def test_a_process_killed_while_extracting_leaves_no_folder_and_the_next_extracts_it(tmp_path):
    fmu = _archive(tmp_path / "m.fmu")
    study = tmp_path / "study"
    study.mkdir()
    folder, log = study / "fmu", tmp_path / "log"
    assert _children(1, str(fmu), str(folder), str(log), die=True) == [3]
    assert not folder.exists()  # the half extraction is under its temporary name only
    assert _children(1, str(fmu), str(folder), str(log)) == [0]  # the lock died with its holder
    assert len(log.read_text().split()) == 2
    assert _found(folder) == _expected(fmu)


def test_a_damaged_archive_says_why_in_one_line_and_leaves_nothing(tmp_path):
    fmu = _archive(tmp_path / "m.fmu")
    data = bytearray(fmu.read_bytes())
    with zipfile.ZipFile(fmu) as archive:
        info = archive.getinfo("resources/table.npy")
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + 1000
    data[start:start + 16] = bytes(16)
    fmu.write_bytes(bytes(data))
    study = tmp_path / "study"
    study.mkdir()
    with pytest.raises(FmuError) as caught:
        extract_shared(fmu, study / "fmu")
    message = str(caught.value)
    assert "\n" not in message and str(fmu) in message and ("corrupt" in message or "not a valid" in message)
    assert sorted(p.name for p in study.iterdir()) == ["fmu.lock"]


def test_a_runner_given_the_study_folder_fills_it_and_the_next_one_uses_it(mass_damper_fmu, tmp_path):
    study = tmp_path / "study"
    study.mkdir()
    spec = RunnerSpec(mass_damper_fmu, "CoSimulation", 0.0, 1.0, 0.1, ["y"], extracted=study / "fmu")
    first = FmuRunner(spec)
    try:
        assert first.folder == study / "fmu" and not first._own_folder
        assert _found(study / "fmu") == _expected(mass_damper_fmu)
        made = (study / "fmu" / "modelDescription.xml").stat().st_mtime_ns
        second = FmuRunner(spec)
        try:
            assert second.folder == study / "fmu"
            assert (study / "fmu" / "modelDescription.xml").stat().st_mtime_ns == made  # not extracted again
            a, b = first.run(RunTask(0)), second.run(RunTask(0))
            assert a.status == b.status == "ok"
            np.testing.assert_array_equal(a.outputs["y"], b.outputs["y"])
        finally:
            second.close()
    finally:
        first.close()


STUDY = '''
[model]
fmu = "{fmu}"
stop = 1.0
output_interval = 0.1

[uncertain.stiffness]
variable = "spring.c"
distribution = "uniform"
lower = 80.0
upper = 120.0

[outputs]
variables = ["y"]

[method]
name = "montecarlo"
runs = 4

[execution]
workers = 2

[results]
dir = "{results}"
'''


@pytest.mark.parametrize("how", ["serial", "processes", "early"])
def test_an_extraction_that_fails_stops_the_study_in_one_line_and_stores_no_run(mass_damper_fmu, tmp_path, how):
    """The archive checked when the study was loaded is damaged before the runs (as a disk that fills up would make
    the extraction fail): run_study stops with the archive's reason in one line, as the study's process did when
    it extracted, and no run is stored as failed (a resume runs them all)."""
    import shutil

    from fmuq.execution.worker_process import WorkerStartError
    from fmuq.methods import get_method
    from fmuq.orchestrate import run_study, start_workers
    from fmuq.store import ResultsStore
    from fmuq.study import load_study

    fmu = shutil.copy(mass_damper_fmu, tmp_path / "md.fmu")
    path = tmp_path / "s.toml"
    path.write_text(STUDY.format(fmu=fmu, results=tmp_path / "results"))
    study = load_study(path)
    plan = get_method(study.method.name).design(study)
    data = bytearray(Path(fmu).read_bytes())
    with zipfile.ZipFile(fmu) as archive:
        info = archive.getinfo("modelDescription.xml")
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + 100
    data[start:start + 8] = bytes(8)
    Path(fmu).write_bytes(bytes(data))
    started = start_workers(study) if how == "early" else None
    executor = "serial" if how == "serial" else "processes"
    with pytest.raises((FmuError, WorkerStartError)) as caught:
        run_study(study, plan, progress=False, executor=executor, started=started)
    message = str(caught.value)
    assert "\n" not in message and "md.fmu" in message and "corrupt FMU archive" in message
    with ResultsStore(study.results_dir, study, plan, study.times) as store:
        assert store.pending() == list(range(plan.runs))
