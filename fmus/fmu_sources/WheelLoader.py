"""pythonfmu script: the 980G-class Z-bar loader linkage (fmus/loader) as an FMI 2.0 co-simulation FMU.

Built by `python -m fmus.build`, which packages the `fmus` model code (multibody engine + loader package)
as project files, so inside the FMU `fmus.loader.model` is importable from the resources folder.
"""

from pathlib import Path

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

from fmus.loader import tables
from fmus.loader.cycle import Cycle
from fmus.loader.model import INPUT_INFO, OUTPUT_INFO, PARAMETER_INFO, LoaderParameters, WheelLoader as Model
from fmus.slave import ModelSlave

#: parameters except payload_mass -> (cycle, per-time responses), kept at module level: pythonfmu re-creates
#: the slave object on reset, and rebuilding the cycle (inverse kinematics of the length table) or
#: recomputing the prescribed motion and its load responses (WheelLoader.kinematics in fmus/loader/model.py)
#: would cost more than a run. The responses are per kg of payload, so runs with another payload reuse both.
_SHARED: dict = {}
_LAST: list = []   # the last model built (reused when the next run has the same parameters)
#: the responses of the start values, computed when the FMU was built (fmus/loader/tables.py): loaded once
#: per process from the resources, [None] when absent
_PRECOMPUTED: list = []


def _precomputed(resources: str | None):
    if not _PRECOMPUTED:
        path = Path(resources or ".") / tables.FILE
        _PRECOMPUTED.append(tables.load(path) if resources and path.is_dir() else None)
    return _PRECOMPUTED[0]


class WheelLoader(ModelSlave, Fmi2Slave):
    author = "fmuq"
    description = ("Planar Z-bar front linkage of a 980G-class wheel loader, kinematically driven by a ~100 s "
                   "working cycle of lift/tilt cylinder lengths; inputs rack_stop, dig_fx, dig_fy; pin "
                   "reactions from the multipliers (both sides lumped)")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=100.0, step_size=0.02)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        defaults = LoaderParameters()
        for name, (_, text) in PARAMETER_INFO.items():
            setattr(self, name, getattr(defaults, name))
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed, description=text))
        for name, (_, text) in INPUT_INFO.items():
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous, description=text))
        self.register_outputs(OUTPUT_INFO)
        self._start = 0.0
        self._start_model()

    def _start_model(self) -> None:
        params = LoaderParameters(**{n: float(getattr(self, n)) for n in PARAMETER_INFO})
        if _LAST and _LAST[0].params == params:
            self._model = _LAST[0]
        else:
            key = params.response_key()
            if key not in _SHARED:
                if len(_SHARED) >= 2:  # a study varies these rarely: keep the memory bounded
                    _SHARED.clear()
                table = _precomputed(self.resources)
                if table is not None and table.key == key:
                    _SHARED[key] = (table.cycle, table.responses)
                else:
                    _SHARED[key] = (Cycle.build(params.geometry()), {})
            cycle, responses = _SHARED[key]
            self._model = Model(params, kinematics=responses, cycle=cycle)
            _LAST[:] = [self._model]
        self._set_inputs()
        self._model.initialize(self._start)
        self._out = self._model.outputs()

    def _set_inputs(self) -> None:
        m = self._model
        m.rack_stop, m.dig_fx, m.dig_fy = float(self.rack_stop), float(self.dig_fx), float(self.dig_fy)

    def do_step(self, current_time, step_size):
        self._set_inputs()
        try:
            self._model.advance(current_time + step_size)
        except (RuntimeError, ValueError) as err:   # fmus.multibody.ConvergenceError is a RuntimeError
            self.log(str(err))
            return False
        self._out = self._model.outputs()
        return True
