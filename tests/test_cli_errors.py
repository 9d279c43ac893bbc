"""Bad input: every malformed study or FMU is one line on stderr naming the problem, exit code 2."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import REPO, build_pythonfmu
from fmuq.cli import main

GOOD = '''
[model]
fmu = "Mass_Damper.fmu"
stop = 1.0
output_interval = 0.01

[parameters]
"damper.d" = 12.0

[uncertain.stiffness]
variable = "spring.c"
distribution = "uniform"
lower = 80.0
upper = 120.0

[uncertain.push]
variable = "f"
time = [0.0, 0.5, 1.0]
mean = [0.0, 1.0, 1.0]
std = [0.0, 0.1, 0.1]

[outputs]
variables = ["y"]

[method]
name = "montecarlo"

[execution]
executor = "serial"
'''

PROBE = '''
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real, Integer


class CliProbe(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.n = 1
        self.x = 0.0
        self.register_variable(Integer("n", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def do_step(self, t, dt):
        self.x += dt * self.n
        return True
'''


def _swap(old: str, new: str):
    def edit(text: str) -> str:
        assert old in text, old
        return text.replace(old, new)
    return edit


def _add(extra: str):
    return lambda text: text + extra


# (id, edit of the good study text, expected fragments of the one-line message)
STUDY_CASES = [
    ("toml-syntax", _swap("stop = 1.0", "stop = = 1.0"), ["invalid TOML", "line"]),
    ("unknown-top-table", _swap("[outputs]", "[outptus]"), ["unknown key 'outptus'", "did you mean 'outputs'"]),
    ("unknown-model-key", _swap("stop = 1.0", "stpo = 1.0"), ["[model]", "'stpo'", "did you mean 'stop'"]),
    ("missing-fmu", _swap('"Mass_Damper.fmu"', '"Nope.fmu"'), ["[model] fmu", "Nope.fmu", "not found"]),
    ("stop-before-start", _swap("stop = 1.0", "stop = 1.0\nstart = 2.0"), ["[model] stop", "must be > start"]),
    ("bad-fmi-type", _swap("stop = 1.0", 'stop = 1.0\nfmi_type = "CoSim"'),
     ["[model] fmi_type", "did you mean 'CoSimulation'", "ModelExchange"]),
    ("solver-for-cs", _swap("stop = 1.0", 'stop = 1.0\nsolver = "CVode"'),
     ["[model] solver", '"ModelExchange" only']),
    ("unknown-variable", _swap('"spring.c"', '"spring.k"'),
     ["[uncertain.stiffness]", "'spring.k'", "closest", "'spring.c'"]),
    ("output-not-settable", _swap('variable = "spring.c"', 'variable = "y"'),
     ["[uncertain.stiffness]", "'y' cannot be set", "causality 'output'"]),
    ("calculated-parameter", _swap('variable = "spring.c"', 'variable = "spring.flange_b.s"'),
     ["'spring.flange_b.s' cannot be set", "calculatedParameter"]),
    ("local-without-start", _swap('variable = "spring.c"', 'variable = "mass.a"'),
     ["'mass.a' cannot be set", "local variable"]),
    ("support-below-min", _swap("lower = 80.0", "lower = -10.0"),
     ["[uncertain.stiffness]", "uniform support [-10, 120]", "below 'spring.c'", "min = 0"]),
    ("normal-tail-below-min", _swap('distribution = "uniform"\nlower = 80.0\nupper = 120.0',
                                    'distribution = "normal"\nmean = 1.0\nstd = 0.8'),
     ["normal support [-inf, inf]", "probability 0.106 below 'spring.c'", "min = 0"]),
    ("unknown-distribution", _swap('"uniform"', '"unifrom"'),
     ["[uncertain.stiffness] distribution", "did you mean 'uniform'", "lognormal"]),
    ("missing-distribution-parameter", _swap("upper = 120.0\n", ""), ["[uncertain.stiffness]", "upper"]),
    ("misspelt-distribution-parameter", _swap("upper = 120.0", "uper = 120.0"),
     ["[uncertain.stiffness]", "'uper'", "did you mean 'upper'"]),
    ("no-distribution", _swap('distribution = "uniform"\n', ""), ["missing key 'distribution'", "uniform"]),
    ("empty-uncertain", _swap('variable = "spring.c"\ndistribution = "uniform"\nlower = 80.0\nupper = 120.0\n', ""),
     ["[uncertain.stiffness]", "missing key 'distribution'"]),
    ("table-not-monotonic", _swap("time = [0.0, 0.5, 1.0]", "time = [0.0, 0.6, 0.5]"),
     ["[uncertain.push]", "strictly increasing", "0.5 follows 0.6"]),
    ("table-short", _swap("time = [0.0, 0.5, 1.0]", "time = [0.0, 0.5, 0.9]"),
     ["[uncertain.push]", "covers [0, 0.9]", "[0, 1]"]),
    ("table-lengths", _swap("std = [0.0, 0.1, 0.1]", "std = [0.0, 0.1]"), ["'std' has 2 values", "'time' has 3"]),
    ("table-negative-std", _swap("std = [0.0, 0.1, 0.1]", "std = [0.0, -0.1, 0.1]"),
     ["[uncertain.push] std", ">= 0"]),
    ("table-on-parameter", _swap('variable = "f"', 'variable = "damper.d"'),
     ["[uncertain.push]", "'damper.d' has causality 'parameter'", "inputs: f"]),
    ("table-with-distribution", _swap('variable = "f"', 'variable = "f"\ndistribution = "normal"'),
     ["[uncertain.push]", "takes no 'distribution'"]),
    ("table-csv-missing", _swap("time = [0.0, 0.5, 1.0]\nmean = [0.0, 1.0, 1.0]\nstd = [0.0, 0.1, 0.1]",
                                'table = "missing.csv"'), ["[uncertain.push] table", "missing.csv", "not found"]),
    ("kl-zero-modes", _add("[uncertain.push.kl]\ncorrelation_time = 0.1\nmodes = 0\n"),
     ["[uncertain.push].kl modes", "integer >= 1"]),
    ("unknown-method", _swap('name = "montecarlo"', 'name = "montecarl"'),
     ["[method] name", "did you mean 'montecarlo'", "collocation"]),
    ("unknown-method-option", _swap('name = "montecarlo"', 'name = "montecarlo"\nsampels = 10'),
     ["[method] (montecarlo)", "'sampels'", "did you mean 'samples'"]),
    ("bad-executor", _swap('executor = "serial"', 'executor = "threads"'),
     ["[execution] executor", "'threads'", "serial, processes, dask"]),
    ("zero-workers", _swap('executor = "serial"', "workers = 0"), ["[execution] workers", "integer >= 1"]),
    ("scheduler-without-dask", _swap('executor = "serial"', 'scheduler = "tcp://x:8786"'),
     ["[execution] scheduler", "needs executor = \"dask\""]),
    ("negative-timeout", _swap('executor = "serial"', "timeout = -1"), ["[execution] timeout", "> 0"]),
    ("unknown-output", _swap('variables = ["y"]', 'variables = ["y", "mass.vv"]'),
     ["[outputs] variables 'mass.vv'", "closest", "'mass.v'"]),
    ("duplicate-output", _swap('variables = ["y"]', 'variables = ["y", "y"]'), ["'y' is listed twice"]),
    ("fixed-wrong-type", _swap('"damper.d" = 12.0', '"damper.d" = "twelve"'),
     ["[parameters] 'damper.d'", "finite number", "'twelve'"]),
    ("fixed-out-of-range", _swap('"damper.d" = 12.0', '"damper.d" = -1.0'),
     ["[parameters] 'damper.d'", "outside 'damper.d''s range [0, inf]"]),
    ("set-twice", _swap('"damper.d" = 12.0', '"spring.c" = 1.0'),
     ["[uncertain.stiffness]", "'spring.c' is already set in [parameters]"]),
    ("name-collides-with-output", _swap("[uncertain.stiffness]", "[uncertain.y]"),
     ["[uncertain.y]", "'y' collides with the output 'y'"]),
    ("reserved-name", _swap("[uncertain.stiffness]", "[uncertain.status]"),
     ["[uncertain.status]", "'status' collides with a reserved name"]),
    ("missing-method", _swap('[method]\nname = "montecarlo"', ""), ["missing table [method]"]),
]


@pytest.fixture(scope="module")
def md_folder(tmp_path_factory, mass_damper_fmu) -> Path:
    folder = tmp_path_factory.mktemp("cli")
    shutil.copy(mass_damper_fmu, folder / "Mass_Damper.fmu")
    return folder


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code: int, err: str, fragments: list[str]) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("fmuq: error: ") and "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0], f"{fragment!r} not in {lines[0]!r}"


def test_good_study_validates(md_folder, capsys):
    (md_folder / "good.toml").write_text(GOOD)
    code, out, err = run_cli(["validate", md_folder / "good.toml"], capsys)
    assert code == 0, err
    assert "spring.c ~ uniform" in out and "runs over 2 germ dimensions" in out and out.strip().endswith("ok")


@pytest.mark.parametrize("case", STUDY_CASES, ids=[c[0] for c in STUDY_CASES])
def test_malformed_study(md_folder, capsys, case):
    name, edit, fragments = case
    path = md_folder / f"{name}.toml"
    path.write_text(edit(GOOD))
    code, _, err = run_cli(["validate", path], capsys)
    assert_one_line_error(code, err, fragments)
    assert str(path) in err or "invalid TOML" in err


def test_study_file_missing(tmp_path, capsys):
    code, _, err = run_cli(["validate", tmp_path / "absent.toml"], capsys)
    assert_one_line_error(code, err, ["absent.toml", "study file not found"])


def _copy_zip(src: Path, dest: Path, rename=None, drop=(), extra=None, replace=None) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            if item.filename in drop:
                continue
            data = (replace or {}).get(item.filename, zin.read(item.filename))
            zout.writestr(rename(item.filename) if rename else item.filename, data)
        for name, data in (extra or {}).items():
            zout.writestr(name, data)
    return dest


def _corrupt_crc(src: Path, dest: Path) -> Path:
    data = bytearray(src.read_bytes())
    with zipfile.ZipFile(src) as archive:
        info = archive.getinfo("modelDescription.xml")
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + 100
    data[start:start + 8] = b"\x00\x01\x02\x03\x04\x05\x06\x07"
    dest.write_bytes(bytes(data))
    return dest


FMU_CASES = [
    ("not-a-zip", lambda src, d: (d / "x.fmu").write_text("just text") and d / "x.fmu", ["not a valid FMU"]),
    ("truncated-zip", lambda src, d: (d / "x.fmu").write_bytes(src.read_bytes()[: 50000]) and d / "x.fmu",
     ["not a valid FMU"]),
    ("bad-crc", lambda src, d: _corrupt_crc(src, d / "x.fmu"), ["corrupt FMU archive"]),
    ("zip-slip", lambda src, d: _copy_zip(src, d / "x.fmu", extra={"../../etc/evil": "x"}),
     ["unsafe zip member '../../etc/evil'"]),
    ("absolute-member", lambda src, d: _copy_zip(src, d / "x.fmu", extra={"/tmp/evil": "x"}),
     ["unsafe zip member"]),
    ("other-platform-only", lambda src, d: _copy_zip(
        src, d / "x.fmu", rename=lambda n: n.replace("linux64/Mass_Damper.so", "win64/Mass_Damper.dll")),
     ["no binary for this platform (linux64)", "win64"]),
    ("no-model-description", lambda src, d: _copy_zip(src, d / "x.fmu", drop={"modelDescription.xml"}),
     ["no modelDescription.xml"]),
    ("bad-xml", lambda src, d: _copy_zip(src, d / "x.fmu", replace={"modelDescription.xml": b"<fmiModel"}),
     ["invalid modelDescription.xml"]),
]


@pytest.mark.parametrize("case", FMU_CASES, ids=[c[0] for c in FMU_CASES])
def test_malformed_fmu(md_folder, tmp_path, capsys, case):
    name, make, fragments = case
    fmu = make(md_folder / "Mass_Damper.fmu", tmp_path)
    study = tmp_path / "s.toml"
    study.write_text(GOOD.replace('"Mass_Damper.fmu"', f'"{fmu.name}"'))
    code, _, err = run_cli(["validate", study], capsys)
    assert_one_line_error(code, err, ["[model] fmu", "x.fmu"] + fragments)
    if name != "other-platform-only":  # inspect needs no binary for this machine
        code, _, err = run_cli(["inspect", fmu], capsys)
        assert_one_line_error(code, err, fragments)


@pytest.fixture(scope="module")
def probe_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("cliprobe")
    script = folder / "CliProbe.py"
    script.write_text(PROBE)
    build_pythonfmu(script, folder)
    return folder


PROBE_STUDY = '''
[model]
fmu = "CliProbe.fmu"
stop = 1.0
output_interval = 0.1
{model}
[uncertain.n]
{uncertain}
[outputs]
variables = ["x"]
[method]
name = "montecarlo"
'''


@pytest.mark.parametrize("case", [
    ("integer-continuous", "", 'distribution = "uniform"\nlower = 1.0\nupper = 2.0',
     ["[uncertain.n]", "'n' has type Integer", "Real"]),
    ("no-me-interface", 'fmi_type = "ModelExchange"', 'distribution = "uniform"\nlower = 1.0\nupper = 2.0',
     ["[model] fmi_type", "no ModelExchange interface", "valid: CoSimulation"]),
], ids=lambda c: c[0])
def test_malformed_for_fmu_types(probe_folder, capsys, case):
    name, model, uncertain, fragments = case
    path = probe_folder / f"{name}.toml"
    path.write_text(PROBE_STUDY.format(model=model, uncertain=uncertain))
    code, _, err = run_cli(["validate", path], capsys)
    assert_one_line_error(code, err, fragments)


def test_integer_fixed_parameter_needs_an_integer(probe_folder, capsys):
    path = probe_folder / "int.toml"
    path.write_text(PROBE_STUDY.format(model="", uncertain='variable = "x"\ndistribution = "uniform"\nlower = 1.0'
                                       '\nupper = 2.0').replace("[outputs]", "[parameters]\nn = 1.5\n[outputs]"))
    code, _, err = run_cli(["validate", path], capsys)
    assert_one_line_error(code, err, ["[parameters] 'n'", "Integer: use an integer", "1.5"])


def test_command_line_errors(md_folder, tmp_path, capsys):
    (md_folder / "good.toml").write_text(GOOD)
    code, _, err = run_cli(["run", md_folder / "good.toml", "--executor", "processes", "--scheduler", "tcp://a:1"],
                           capsys)
    assert_one_line_error(code, err, ["--scheduler needs --executor dask"])
    code, _, err = run_cli(["run", md_folder / "good.toml", "--workers", "0"], capsys)
    assert_one_line_error(code, err, ["--workers must be >= 1"])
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
