"""fmuq.study: parsing, defaults, the germ layout, realise/physical_values and the digest."""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from fmuq.study import StudyError, available_cores, load_study

BASE = '''
[model]
fmu = "Mass_Damper.fmu"

[parameters]
damper.d = 12.0          # dotted keys mean dotted FMU names
"fixed.s0" = 1.0

[uncertain.stiffness]
variable = "spring.c"
distribution = "uniform"
lower = 8000.0
upper = 12000.0

[uncertain.mass.m]
distribution = "lognormal"
mu = 0.0
sigma = 0.1

[uncertain.push]
variable = "f"
table = "push.csv"

[outputs]
variables = ["y"]

[method]
name = "montecarlo"
'''


@pytest.fixture
def folder(tmp_path, mass_damper_fmu) -> Path:
    shutil.copy(mass_damper_fmu, tmp_path / "Mass_Damper.fmu")
    (tmp_path / "push.csv").write_text("# time, mean, std without a header\n0,0,0\n0.5,5,1\n1.0,5,1\n")
    (tmp_path / "study.toml").write_text(BASE)
    return tmp_path


def test_defaults_and_layout(folder):
    study = load_study(folder / "study.toml")
    m = study.model
    assert (m.start, m.stop, m.fmi_type) == (0.0, 1.0, "CoSimulation")  # default experiment, first interface
    assert m.output_interval == pytest.approx(1.0 / 500)
    assert m.fmu == folder / "Mass_Damper.fmu"
    assert study.parameters == {"damper.d": 12.0, "fixed.s0": 1.0}
    assert [u.name for u in study.uncertain] == ["stiffness", "mass.m", "push"]
    assert study.uncertain[1].variable == "mass.m"
    assert study.germ_names == ["stiffness", "mass.m", "push"]
    assert [g.family for g in study.germs] == ["legendre", "hermite", "hermite"]
    assert [d.name if d else None for d in study.distributions] == ["uniform", "lognormal", None]
    assert study.results_dir == folder / "results" / "study"
    e = study.execution
    assert (e.executor, e.workers, e.timeout, e.retries, e.scheduler) == ("processes", available_cores(), None, 0,
                                                                         None)
    assert study.method.name == "montecarlo" and study.method.options == {}
    assert study.text == BASE


def test_realise_and_physical_values(folder):
    study = load_study(folder / "study.toml")
    run = study.realise(np.array([1.0, 0.0, -2.0]))
    assert run.parameters == {"spring.c": 12000.0, "mass.m": 1.0}
    t, u = run.inputs["f"]
    assert t.tolist() == [0.0, 0.5, 1.0] and u.tolist() == [0.0, 3.0, 3.0]
    values = study.physical_values(np.array([[-1.0, 1.0, 0.5], [0.0, 0.0, 0.0]]))
    assert values["stiffness"].tolist() == [8000.0, 10000.0]
    assert values["mass.m"] == pytest.approx([np.exp(0.1), 1.0])
    assert np.isnan(values["push"]).all()
    spec = study.runner_spec()
    assert spec.parameters == study.parameters and spec.outputs == ["y"] and spec.fmi_type == "CoSimulation"
    with pytest.raises(ValueError, match="3 germs"):
        study.realise(np.zeros(2))


def test_inline_tables_results_dir_and_deterministic_inputs(folder):
    text = BASE.replace('table = "push.csv"', 'time = [0.0, 2.0]\nmean = [1.0, 1.0]\nstd = [0.1, 0.1]')
    text += '\n[results]\ndir = "out/here"\n[execution]\nexecutor = "dask"\nscheduler = "tcp://h:8786"\n'
    (folder / "inline.toml").write_text(text)
    study = load_study(folder / "inline.toml")
    assert study.results_dir == folder / "out" / "here"
    assert study.execution.scheduler == "tcp://h:8786"
    assert study.uncertain[2].table.std.tolist() == [0.1, 0.1]
    det = BASE.replace('[uncertain.push]\nvariable = "f"\ntable = "push.csv"\n',
                       '[inputs.f]\ntime = [0.0, 1.0]\nvalues = [0.0, 4.0]\n')
    (folder / "det.toml").write_text(det)
    study = load_study(folder / "det.toml")
    assert study.germ_names == ["stiffness", "mass.m"]
    assert study.realise(np.zeros(2)).inputs["f"][1].tolist() == [0.0, 4.0]


def test_model_exchange_settings(folder):
    text = BASE.replace('fmu = "Mass_Damper.fmu"', 'fmu = "Mass_Damper.fmu"\nfmi_type = "ModelExchange"\n'
                        'solver = "Euler"\nstep_size = 0.001\noutput_interval = 0.01\nstop = 0.5')
    (folder / "me.toml").write_text(text)
    m = load_study(folder / "me.toml").model
    assert (m.fmi_type, m.solver, m.step_size, m.output_interval, m.stop) == ("ModelExchange", "Euler", 0.001,
                                                                             0.01, 0.5)


def _digest(folder: Path, text: str, name: str = "d.toml") -> str:
    (folder / name).write_text(text)
    return load_study(folder / name).digest


def test_digest_tracks_content_not_form(folder):
    base = _digest(folder, BASE)
    assert _digest(folder, "# a comment\n" + BASE.replace("lower = 8000.0", "lower   =   8000.0")) == base
    assert _digest(folder, BASE + "\n[execution]\nworkers = 1\n[results]\ndir = 'elsewhere'\n") == base
    assert _digest(folder, BASE, name="renamed.toml") == base
    assert _digest(folder, BASE.replace("damper.d = 12.0", '"damper.d" = 12.0')) == base
    assert _digest(folder, BASE.replace("upper = 12000.0", "upper = 12500.0")) != base
    # design options change the runs; analysis options only how the same runs are summarised
    for design in ("runs = 7", "seed = 3", 'sampling = "sobol"', "nominal = false"):
        assert _digest(folder, BASE.replace('"montecarlo"', f'"montecarlo"\n{design}')) != base, design
    for analysis in ("samples = 7", "quantiles = [0.5]", "grid_points = 20", "pdf_times = [0.5]",
                     "confidence = 0.9"):
        assert _digest(folder, BASE.replace('"montecarlo"', f'"montecarlo"\n{analysis}')) == base, analysis
    (folder / "push.csv").write_text("0,0,0\n0.5,5,2\n1.0,5,1\n")
    assert _digest(folder, BASE) != base
    (folder / "push.csv").write_text("# time, mean, std without a header\n0,0,0\n0.5,5,1\n1.0,5,1\n")
    assert _digest(folder, BASE) == base
    fmu = folder / "Mass_Damper.fmu"
    with zipfile.ZipFile(fmu, "a") as archive:  # same model, different file: a changed FMU
        archive.writestr("resources/note.txt", "rebuilt")
    assert _digest(folder, BASE) != base


def test_without_fmu_check(tmp_path):
    (tmp_path / "push.csv").write_text("time,mean,std\n0,0,0\n1,1,1\n")
    (tmp_path / "s.toml").write_text(BASE.replace("[model]", "[model]\nstop = 1.0"))
    study = load_study(tmp_path / "s.toml", check_fmu=False)
    assert study.fmu is None and study.germ_names == ["stiffness", "mass.m", "push"]
    with pytest.raises(StudyError, match="not found"):
        load_study(tmp_path / "s.toml")


def test_error_is_a_single_line_naming_the_file(folder):
    (folder / "bad.toml").write_text(BASE.replace('"spring.c"', '"spring.k"'))
    with pytest.raises(StudyError) as info:
        load_study(folder / "bad.toml")
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(folder / "bad.toml"))
    assert "[uncertain.stiffness]" in message and "'spring.c'" in message


def test_karhunen_loeve_germs(folder):
    text = BASE + '\n[uncertain.push.kl]\ncorrelation_time = 0.1\nmodes = 3\n'
    text = text.replace('[model]\nfmu = "Mass_Damper.fmu"', '[model]\nfmu = "Mass_Damper.fmu"\noutput_interval = 0.01')
    (folder / "kl.toml").write_text(text)
    study = load_study(folder / "kl.toml")
    assert study.germ_names == ["stiffness", "mass.m", "push_1", "push_2", "push_3"]
    assert study.distributions[2:] == [None, None, None]
    t, u = study.realise(np.array([0.0, 0.0, 1.0, 0.0, 0.0])).inputs["f"]
    assert len(t) == 101 and np.array_equal(t, study.times)
    mean = np.interp(t, [0, 0.5, 1], [0, 5, 5])
    assert not np.allclose(u, mean)
    assert np.array_equal(study.realise(np.zeros(5)).inputs["f"][1], mean)
