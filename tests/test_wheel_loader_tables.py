"""The wheel-loader FMU ships its default per-time responses (fmus/loader/tables.py, computed by fmus.build):
the stored arrays are the in-process model's own values, and the FMU run with them equals the in-process model
bit for bit."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from fmus.loader import tables
from fmus.loader.model import KINEMATIC, LoaderParameters, WheelLoader

START, STOP, H = 26.0, 27.2, 0.02
NAMES = ["FBx", "FBy", "FAx", "FAy", "FKx", "FHy", "lift_force", "tilt_force", "bucket_angle", "B_height",
         "payload", "rack_stop_applied", "constraint_violation"]   # (the impulses start from the START output)


@pytest.fixture(scope="module")
def loader_fmu(reference_fmus):
    return reference_fmus / "WheelLoader.fmu"


@pytest.fixture(scope="module")
def reference_model() -> WheelLoader:
    """The in-process model, its responses computed along the default grid from 0 (as fmus.build does)."""
    model = WheelLoader(LoaderParameters(payload_mass=8000.0), kinematics={})
    model.simulate(STOP, H)
    return model


def test_the_stored_table_is_the_models_own(loader_fmu, tmp_path, reference_model):
    with zipfile.ZipFile(loader_fmu) as z:
        members = [n for n in z.namelist() if n.startswith(f"resources/{tables.FILE}/")]
        assert members and all(z.getinfo(n).compress_type == zipfile.ZIP_STORED for n in members)  # mappable
        z.extractall(tmp_path, members)
    stored = tables.load(tmp_path / "resources" / tables.FILE)
    assert isinstance(stored.responses._response, np.ndarray) and not stored.responses._response.flags.writeable
    assert stored.key == LoaderParameters().response_key()
    np.testing.assert_array_equal(stored.cycle.lift, reference_model.cycle.lift)
    assert stored.cycle._coeffs == reference_model.cycle._coeffs
    keys = list(reference_model.kinematics)
    assert len(keys) == round(STOP / H) + 1 and len(stored.responses) == round(tables.GRID_STOP / 0.01) + 1
    for key in keys[::97] + keys[-3:]:
        mine, theirs = reference_model.kinematics[key], stored.responses.get(key)
        for field in ("q", "qd", "qdd"):
            np.testing.assert_array_equal(getattr(theirs, field), getattr(mine, field))
        assert theirs.response == mine.response and theirs.kinematic == mine.kinematic   # lists of floats: exact
    assert stored.responses.get(round(STOP + 0.013, 9)) is None   # off the grid: computed in a run
    # the 0.01 s points in between (reached along another path): a fresh Newton solve agrees to its tolerance
    fresh = WheelLoader(LoaderParameters(), kinematics={})
    for t in (0.01, 26.79, 70.27, 99.99):
        mine, theirs = fresh._entry(t, None), stored.responses.get(t)
        np.testing.assert_allclose(theirs.response, mine.response, rtol=1e-9, atol=1e-6)
        for name, a, b in zip(KINEMATIC, theirs.kinematic, mine.kinematic):   # (angles: mod 2 pi on another path)
            assert a == pytest.approx(b, rel=1e-9, abs=1e-9), name


def test_fmu_with_its_table_equals_the_in_process_model_bit_for_bit(loader_fmu, reference_model):
    """FMPy's co-simulation loop over [START, STOP] with constant inputs (interpolation is exact for both) and
    payload_mass = 8000 (not in the table's key: responses are per kg) against the in-process model on the
    responses it computed along the grid from 0."""
    from fmpy import simulate_fmu

    stop, (dx, dy) = 123e3, (-41e3, 17e3)
    signal = np.array([(0.0, stop, dx, dy), (100.0, stop, dx, dy)],
                      dtype=[("time", float), ("rack_stop", float), ("dig_fx", float), ("dig_fy", float)])
    res = simulate_fmu(str(loader_fmu), start_time=START, stop_time=STOP, output_interval=H, input=signal,
                       output=NAMES, start_values={"payload_mass": 8000.0})
    ref = reference_model.simulate(STOP, H, rack_stop=lambda s: stop, dig=lambda s: (dx, dy), t0=START)
    assert len(res) == len(ref["time"]) == round((STOP - START) / H) + 1
    # from the first step on: FMPy sets the inputs after initialisation, so the FMU's output at START used
    # the inputs' start values (0), while simulate() applies the input of START before initialize()
    for name in NAMES:
        np.testing.assert_array_equal(res[name][1:], ref[name][1:], err_msg=name)
    assert np.ptp(res["FBx"]) > 5e4   # the window holds the first impact's pose change and the payload fill


def test_the_fmu_ships_the_bytecode_of_its_own_sources(loader_fmu):
    """fmus.build adds an unchecked-hash pyc (this interpreter's tag) for every Python file among the resources,
    so a process loading the FMU compiles nothing; each one is the bytecode of the source shipped beside it."""
    import importlib.util
    import marshal
    import sys

    with zipfile.ZipFile(loader_fmu) as z:
        names = set(z.namelist())
        sources = [n for n in names if n.startswith("resources/") and n.endswith(".py")]
        assert "resources/fmus/loader/model.py" in sources and "resources/WheelLoader.py" in sources
        for name in sources:
            folder, _, file = name.rpartition("/")
            pyc = f"{folder}/__pycache__/{file[:-3]}.{sys.implementation.cache_tag}.pyc"
            assert pyc in names, pyc
            data, source = z.read(pyc), z.read(name)
            assert data[:4] == importlib.util.MAGIC_NUMBER
            assert int.from_bytes(data[4:8], "little") == 0b01      # hash-based, not checked against the source
            assert data[8:16] == importlib.util.source_hash(source), name
            assert marshal.loads(data[16:]).co_code == compile(source, name, "exec", dont_inherit=True).co_code
