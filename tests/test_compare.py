"""`fmuq compare` on the pendulum (Pendulum.fmu built by fmus.build): collocation, a small Monte Carlo and
the linear method through `fmuq run`; the comparison's numbers are those of the three statistics files."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from fmuq.cli import main
from test_html_report import ReportParser

STUDIES = Path(__file__).resolve().parents[1] / "studies"
METHODS = {
    "collocation": 'name = "collocation"\nterms = 5\npoints = 15\nrule = "hammersley"',
    "montecarlo": 'name = "montecarlo"\nruns = 24\nseed = 2',
    "linear": 'name = "linear"',
}
TIMES = (0.1, 0.2)


def study_file(tmp: Path, fmu: Path, method: str) -> Path:
    """studies/pendulum_uniform.toml, 0.3 s and two outputs, with another [method]."""
    text = (STUDIES / "pendulum_uniform.toml").read_text()
    text = re.sub(r'^fmu = ".*"$', f'fmu = "{fmu.as_posix()}"', text, flags=re.M)
    text = text.replace("stop = 1.0", "stop = 0.3")
    text = re.sub(r"^variables = .*$", 'variables = ["Fr2y", "Fr3x"]', text, flags=re.M)
    text = re.sub(r"^\[method\]\n(?:[^\[\n].*\n)*", f"[method]\n{METHODS[method]}\npdf_times = [0.1, 0.2]\n\n",
                  text, flags=re.M)
    path = tmp / f"pendulum_{method}.toml"
    path.write_text(text + f'\n[results]\ndir = "{method}"\n')
    return path


@pytest.fixture(scope="module")
def folders(reference_fmus, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("compare")
    out = []
    for method in METHODS:
        assert main(["run", str(study_file(tmp, reference_fmus / "Pendulum.fmu", method)), "--quiet",
                     "--executor", "serial"]) == 0
        out.append(tmp / method)
    return tmp, out


def test_compare_table_equals_the_statistics_files(folders, capsys):
    tmp, dirs = folders
    capsys.readouterr()
    code = main(["compare", *map(str, dirs), "-o", str(tmp / "cmp"), "--times", *map(str, TIMES)])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "drawing" in err and "comparison.md" in out
    stats = [xr.load_dataset(d / "statistics.nc") for d in dirs]
    for d in dirs:      # statistics.nc as readable as the other files (not mkstemp's 0600)
        assert (d / "statistics.nc").stat().st_mode & 0o777 == (d / "results.nc").stat().st_mode & 0o777
    rows = list(csv.DictReader((tmp / "cmp" / "comparison.csv").open()))
    assert len(rows) == 2 * len(TIMES)
    labels = ["PCE collocation", "Monte Carlo", "linear/quadratic"]
    for row in rows:
        for s, label in zip(stats, labels):
            i = int(np.abs(s["time"].values - float(row["time [s]"])).argmin())
            for var in ("mean", "std"):
                assert float(row[f"{label} {var}"]) == float(s[var].sel(output=row["output"]).values[i])
    # the HTML table: the same numbers (6 significant digits), the Monte Carlo intervals, units
    parser = ReportParser()
    parser.feed((tmp / "cmp" / "report.html").read_text())
    (table,) = [t for t in parser.tables if t["caption"].startswith("Mean and std")]
    rows = [r for r in table["rows"] if r]
    header = table["header"]
    assert header[0] == "output [unit]" and "Monte Carlo mean 95% CI" in header
    # collocation has bootstrap intervals (issue 9), the linear method none: no empty CI columns
    assert "PCE collocation mean 95% CI" in header
    assert not any(h.startswith("linear") and "CI" in h for h in header)
    mc = stats[1]
    for r in rows:
        output = r[0].split(" [")[0]
        assert r[0] == f"{output} [N]"
        i = int(np.abs(mc["time"].values - float(r[1])).argmin())
        for s, label in zip(stats, labels):
            value = float(r[header.index(f"{label} mean")])
            assert value == pytest.approx(float(s["mean"].sel(output=output).values[i]), rel=1e-5)
        lo, hi = (float(x) for x in r[header.index("Monte Carlo mean 95% CI")].strip("[]").split(","))
        assert lo == pytest.approx(float(mc["mean_ci_low"].sel(output=output).values[i]), rel=1e-5)
        assert hi == pytest.approx(float(mc["mean_ci_high"].sel(output=output).values[i]), rel=1e-5)
    assert len(parser.images) == 4 and all(i["src"].startswith("data:image/png;base64,") for i in parser.images)


def test_compare_refuses_times_outside_the_span(folders, capsys):
    tmp, dirs = folders
    code = main(["compare", *map(str, dirs), "-o", str(tmp / "bad"), "--times", "9"])
    _, err = capsys.readouterr()
    assert code == 2 and "--times 9: outside the simulated span [0, 0.3] s" in err
    code = main(["report", str(dirs[0]), "--times", "9"])
    _, err = capsys.readouterr()
    assert code == 2 and "outside the simulated span" in err and len(err.strip().splitlines()) == 1
