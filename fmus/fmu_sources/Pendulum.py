"""pythonfmu script: the reference mechanism (fmus/pendulum.py) as an FMI 2.0 co-simulation FMU.

Built by `python -m fmus.build`, which packages the `fmus` model code (multibody engine + pendulum.py)
as project files, so inside the FMU `fmus.pendulum` is importable from the resources folder.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

from fmus.multibody import ConvergenceError
from fmus.slave import ModelSlave
from fmus.pendulum import INPUT_INFO, OUTPUT_INFO, PARAMETER_INFO, PendulumParameters
from fmus.pendulum import Pendulum as PendulumModel


class Pendulum(ModelSlave, Fmi2Slave):
    author = "fmuq"
    description = ("Planar four-body lift-arm mechanism of the reference work (Figure 3-1): driven (mode 0) "
                   "or force-driven by f_act (mode 1, HHT-alpha); pin reactions from the multipliers")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        defaults = PendulumParameters()
        for name, (_, text) in PARAMETER_INFO.items():
            setattr(self, name, getattr(defaults, name))
            kind = Integer if name == "mode" else Real
            self.register_variable(kind(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed, description=text))
        self.f_act = 0.0
        self.register_variable(Real("f_act", causality=Fmi2Causality.input,
                                    variability=Fmi2Variability.continuous, description=INPUT_INFO["f_act"][1]))
        self.register_outputs(OUTPUT_INFO)
        self._start = 0.0
        self._start_model()

    def _start_model(self) -> None:
        params = PendulumParameters(**{n: getattr(self, n) for n in PARAMETER_INFO})
        params.mode = int(params.mode)
        self._model = PendulumModel(params)
        self._model.f_act = float(self.f_act)
        self._model.initialize(self._start)
        self._out = self._model.outputs()

    def do_step(self, current_time, step_size):
        self._model.f_act = float(self.f_act)
        try:
            self._model.advance(current_time + step_size)
        except ConvergenceError as err:
            self.log(str(err))
            return False
        self._out = self._model.outputs()
        return True
