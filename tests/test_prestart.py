"""`fmuq run` starts the workers' fork server before its imports (fmuq.execution.prestart): every way out
of the command leaves no process behind, and a serial study never starts one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import psutil
import pytest

from conftest import build_pythonfmu
from fmuq.execution.prestart import uses_fork_server
from fmuq.store import read_completed
from test_resume import write_study

REPO = Path(__file__).resolve().parents[1]
FMUS = Path(__file__).parent / "fmus"

pytestmark = pytest.mark.skipif(not uses_fork_server(), reason="workers fork from a fork server on Linux only")

# cli.main in a fresh process, recording the fork servers prestart.start() started (their pids), and whether
# each is still there once main() has returned (the process itself has not exited yet)
DRIVER = """
import json, os, sys
from fmuq.execution import prestart
import fmuq.cli as cli
started = []
original = prestart.start
def recording(*args, **kwargs):
    began = original(*args, **kwargs)
    started.append(prestart.server_pid() if began else None)
    return began
prestart.start = recording
code = cli.main(sys.argv[1:])
alive = []
for pid in filter(None, started):    # None: a call that found the server running (run_study's warm_up)
    try:
        os.kill(pid, 0)
        alive.append(pid)
    except ProcessLookupError:
        pass
print(json.dumps({"code": code, "started": started, "alive": alive, "running": prestart.running(),
                  "matplotlib": "matplotlib" in sys.modules}))
"""


def drive(*argv: str) -> tuple[dict, str]:
    out = subprocess.run([sys.executable, "-c", DRIVER, *argv], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


def bad_study(tmp_path: Path, executor: str | None = None) -> Path:
    """Valid TOML, so the CLI reads its [execution] early; an error the study's loading reports."""
    path = tmp_path / "bad.toml"
    execution = f'\n[execution]\nexecutor = "{executor}"\n' if executor else ""
    path.write_text(f'[model]\nfmu = "{tmp_path / "missing.fmu"}"\nstop = 1.0\n'
                    '[uncertain.p]\ndistribution = "uniform"\nlower = 1.0\nupper = 2.0\n'
                    '[outputs]\nvariables = ["y"]\n[method]\nname = "montecarlo"\nruns = 4\n' + execution)
    return path


def test_an_error_in_the_study_file_leaves_no_fork_server(tmp_path):
    got, err = drive("run", str(bad_study(tmp_path)))
    assert got["code"] == 2
    assert err.strip().splitlines() == [err.strip()] and "missing.fmu" in err and "Traceback" not in err
    assert len(got["started"]) == 1 and got["started"][0] is not None  # it was started early ...
    assert got["alive"] == [] and not got["running"]  # ... and is gone (reaped) before the command returned


def test_a_serial_study_never_starts_a_fork_server(tmp_path):
    got, _ = drive("run", "--executor", "serial", str(bad_study(tmp_path)))
    assert got["code"] == 2 and got["started"] == [] and not got["running"]
    got, _ = drive("run", str(bad_study(tmp_path, executor="serial")))
    assert got["code"] == 2 and got["started"] == [] and not got["running"]
    got, _ = drive("run", str(bad_study(tmp_path, executor="processes")))  # the control: this one does
    assert got["code"] == 2 and got["started"][0] is not None and got["alive"] == []


def test_a_run_draws_its_figures_in_the_servers_workers(tmp_path):
    """The fork server `fmuq run` starts also preloads the report: its workers draw the figures, and the CLI
    process never imports matplotlib (about 0.6 s of its CPU)."""
    fmu = build_pythonfmu(FMUS / "resume_counter.py", tmp_path / "build")
    study = write_study(tmp_path, fmu, "drawn")
    got, err = drive("run", "--quiet", str(study))
    assert got["code"] == 0, err
    assert got["started"][0] is not None and got["matplotlib"] is False
    figures = sorted(p.name for p in (tmp_path / "drawn" / "figures").glob("*.png"))
    assert figures == ["distributions_y.png", "temporal_y.png"]
    assert all(name in (tmp_path / "drawn" / "summary.md").read_text() for name in figures)


FROZEN = """
import gc, json, sys
from fmuq.execution import prestart


def frozen(queue):
    queue.put(gc.get_freeze_count())


if __name__ == "__main__":
    prestart.start(report=sys.argv[1] == "report")
    queue = prestart.context().Queue()
    child = prestart.context().Process(target=frozen, args=(queue,))
    child.start()
    print(json.dumps(queue.get(timeout=120)))
    child.join()
"""


@pytest.mark.parametrize("mode", ["workers", "report"])
def test_the_servers_children_start_with_the_preload_frozen(tmp_path, mode):
    """What the server imported is out of the collector's reach in every process it forks (preloaded.py): a
    child's first full collection does not traverse it (about 0.1 s per worker with the report's modules)."""
    script = tmp_path / "frozen.py"
    script.write_text(FROZEN)
    out = subprocess.run([sys.executable, str(script), mode], capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout.strip().splitlines()[-1]) > (100_000 if mode == "report" else 20_000)  # 0 unfrozen


def test_stop_ends_a_server_still_importing():
    script = ("import json, os; from fmuq.execution import prestart; prestart.start(); "
              "pid = prestart.server_pid(); prestart.stop(); alive = True\n"
              "try:\n    os.kill(pid, 0)\nexcept ProcessLookupError:\n    alive = False\n"
              "print(json.dumps([pid, alive, prestart.running()]))")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    pid, alive, running = json.loads(out.stdout.strip().splitlines()[-1])
    assert pid and not alive and not running


def _marked(mark: str) -> list[psutil.Process]:
    found = []
    for proc in psutil.process_iter():
        try:
            if proc.environ().get("FMUQ_TEST_MARK") == mark:
                found.append(proc)
        except psutil.Error:
            continue
    return found


def test_ctrl_c_during_the_runs_leaves_no_process(tmp_path):
    fmu = build_pythonfmu(FMUS / "resume_counter.py", tmp_path / "build")
    study = write_study(tmp_path, fmu, "interrupted")
    mark = uuid.uuid4().hex
    env = {**os.environ, "PYTHONPATH": str(REPO), "FMUQ_EVAL_LOG": str(tmp_path / "log"), "FMUQ_EVAL_SLEEP": "0.15",
           "FMUQ_TEST_MARK": mark}
    run = subprocess.Popen([sys.executable, "-m", "fmuq.cli", "run", str(study), "--quiet"], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and run.poll() is None:
        try:
            if len(read_completed(tmp_path / "interrupted")) >= 4:
                break
        except ValueError:
            pass  # being created
        time.sleep(0.02)
    assert len(_marked(mark)) >= 3  # the command, its fork server and its workers (and the resource tracker)
    run.send_signal(signal.SIGINT)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 130, err
    assert "stopped by SIGINT during the runs" in err
    gone, alive = psutil.wait_procs(_marked(mark), timeout=10)
    assert not alive, [p.cmdline() for p in alive]


def _fresh(script: str) -> list:
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)})
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_the_server_is_launched_once_the_resource_tracker_sleeps():
    """start() starts multiprocessing's resource tracker, and the server once the tracker waits on its pipe (its
    state in /proc when the server's launch begins), so the two interpreter starts do not share the cores with
    the caller at once."""
    script = ("import json\nfrom fmuq.execution import prestart\nfrom multiprocessing import forkserver, resource_tracker\n"
              "seen = []\nlaunch = forkserver._forkserver.ensure_running\n"
              "def recording():\n"
              "    seen.append(prestart._state(resource_tracker._resource_tracker._pid))\n"
              "    launch()\n"
              "forkserver._forkserver.ensure_running = recording\n"
              "began = prestart.start()\npid = prestart.server_pid()\n"
              "print(json.dumps([began, pid, seen]))")
    began, pid, seen = _fresh(script)
    assert began and pid and seen[0] == "S"


def test_stop_before_the_launch_leaves_no_server():
    """stop() right after start() (a study file that fails at once): the launch is cancelled, or the server it
    launched is ended; no fork server is left, none appears later, and the process has no child left."""
    script = ("import json, time, psutil\nfrom fmuq.execution import prestart\nfrom multiprocessing import forkserver\n"
              "launches = []\nlaunch = forkserver._forkserver.ensure_running\n"
              "forkserver._forkserver.ensure_running = lambda: (launches.append(1), launch())\n"
              "prestart.start(); prestart.stop(); time.sleep(0.3)\n"
              "kids = [p for p in psutil.Process().children() if 'forkserver' in ' '.join(p.cmdline())]\n"
              "print(json.dumps([prestart.running(), prestart.server_pid(), len(kids), len(launches)]))")
    running, pid, kids, launches = _fresh(script)
    assert not running and pid is None and kids == 0
    assert launches == 0  # stop() came while the tracker was still starting: the launch was cancelled
