"""The command line around bad input: usage errors, the console process, and what happens to stored runs
when the study changes (the table of malformed studies and FMUs is tests/test_malformed_inputs.py)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import netCDF4
import pytest
import xarray as xr

from conftest import REPO
from fmuq.cli import main
from test_malformed_inputs import GOOD, assert_one_line_error, md_folder, run_cli  # noqa: F401 (a fixture)


def test_command_line_errors(md_folder, tmp_path, capsys):
    (md_folder / "good.toml").write_text(GOOD)
    code, _, err = run_cli(["run", md_folder / "good.toml", "--executor", "processes", "--scheduler", "tcp://a:1"],
                           capsys)
    assert_one_line_error(code, err, ["--scheduler needs --executor dask"])
    code, _, err = run_cli(["run", md_folder / "good.toml", "--workers", "0"], capsys)
    assert_one_line_error(code, err, ["--workers must be >= 1"])
    code, _, err = run_cli(["run", md_folder / "good.toml", "--retry-failed", "--fresh"], capsys)
    assert_one_line_error(code, err, ["--retry-failed", "--fresh", "give one of them"])
    code, _, err = run_cli(["report", tmp_path / "nothing"], capsys)
    assert_one_line_error(code, err, ["nothing", "results folder not found"])
    (tmp_path / "empty").mkdir()
    code, _, err = run_cli(["report", tmp_path / "empty"], capsys)
    assert_one_line_error(code, err, ["results.nc: not found", "fmuq run"])
    code, _, err = run_cli(["inspect", tmp_path / "absent.fmu"], capsys)
    assert_one_line_error(code, err, ["absent.fmu", "FMU file not found"])
    with pytest.raises(SystemExit) as exit_info:
        main(["vaildate", "x.toml"])
    _, err = capsys.readouterr()
    assert exit_info.value.code == 2 and len(err.strip().splitlines()) == 1 and "invalid choice" in err


def test_console_subprocess_has_no_traceback(md_folder):
    """The real process: exit status 2, one line, no traceback; --debug shows it."""
    path = md_folder / "sub.toml"
    path.write_text(GOOD.replace('"spring.c"', '"spring.k"'))
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-m", "fmuq.cli", "validate", str(path)], capture_output=True,
                          text=True, env=env, cwd=md_folder)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "closest: " in proc.stderr and "'spring.c'" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "fmuq.cli", "validate", str(path), "--debug"],
                          capture_output=True, text=True, env=env, cwd=md_folder)
    assert proc.returncode != 0 and "Traceback" in proc.stderr


def test_run_then_changed_study_is_refused_without_losing_results(md_folder, tmp_path, capsys):
    """`fmuq run` end to end (3 runs), then an edited study: one-line refusal, exit 2, results untouched."""
    shutil.copy(md_folder / "Mass_Damper.fmu", tmp_path / "Mass_Damper.fmu")
    study = tmp_path / "tiny.toml"
    text = GOOD.replace("stop = 1.0", "stop = 0.2").replace('name = "montecarlo"', 'name = "linear"')
    text = text[:text.index("[uncertain.push]")] + text[text.index("[outputs]"):]
    study.write_text(text)
    code, out, err = run_cli(["run", study, "--quiet"], capsys)
    assert code == 0, err
    results = tmp_path / "results" / "tiny"
    assert (results / "statistics.nc").is_file() and "runs           3: 3 ok" in out
    before = (results / "results.nc").read_bytes()
    # a report at a time the analysis did not store: analysed again from the unchanged study file
    code, out, err = run_cli(["report", results, "-o", tmp_path / "again", "--times", "0.13"], capsys)
    assert code == 0, err
    assert "analysis       again" in out
    assert sorted((tmp_path / "again" / "figures").glob("distributions_*.png"))
    assert "| 0.13 |" in (tmp_path / "again" / "summary.md").read_text()
    study.write_text(text.replace("upper = 120.0", "upper = 130.0"))
    code, _, err = run_cli(["run", study, "--quiet"], capsys)
    assert_one_line_error(code, err, ["different version of the study", "--fresh"])
    assert (results / "results.nc").read_bytes() == before


def _records(results: Path) -> int:
    with netCDF4.Dataset(results / "checkpoint.nc") as nc:
        return len(nc.dimensions["record"])


def test_fixing_an_analysis_option_reanalyses_the_stored_runs(md_folder, tmp_path, capsys):
    """samples/quantiles/pdf_times are not in the digest: changing them after a run computes no run again
    (the checkpoint gains no record, the run times are the stored ones) and gives new statistics."""
    shutil.copy(md_folder / "Mass_Damper.fmu", tmp_path / "Mass_Damper.fmu")
    study = tmp_path / "reanalyse.toml"
    text = GOOD.replace("stop = 1.0", "stop = 0.2").replace('name = "montecarlo"',
                                                            'name = "collocation"\norder = 1\nsamples = 300')
    text = text.replace("[0.0, 0.5, 1.0]", "[0.0, 0.1, 0.2]")
    study.write_text(text)
    code, out, err = run_cli(["run", study, "--quiet"], capsys)
    assert code == 0, err
    results = tmp_path / "results" / "reanalyse"
    first = xr.load_dataset(results / "results.nc")
    stats = xr.load_dataset(results / "statistics.nc")
    runs = first.sizes["run"]
    assert "runs           10: 10 ok" in out and runs == 10  # 3 terms x 3 + the nominal run
    assert stats.sizes["sample"] == 300 and stats.sizes["quantile"] == 7
    records = _records(results)

    study.write_text(text.replace("samples = 300", "samples = 120\nquantiles = [0.1, 0.9]\npdf_times = [0.1]"))
    code, out, err = run_cli(["run", study, "--quiet"], capsys)
    assert code == 0, err
    again = xr.load_dataset(results / "results.nc")
    stats = xr.load_dataset(results / "statistics.nc")
    assert _records(results) == records  # not one run recomputed
    assert list(again["seconds"].values) == list(first["seconds"].values)
    assert again.attrs["study_digest"] == first.attrs["study_digest"]
    assert "samples = 120" in again.attrs["study_text"]
    assert stats.sizes["sample"] == 120 and list(stats["quantile"].values) == [0.1, 0.9]
    assert list(stats["pdf_time"].values) == pytest.approx([0.1])
