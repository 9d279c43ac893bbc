"""Plumbing shared by the pythonfmu scripts of fmus/ (packaged into each FMU by fmus.build).

A model object with initialize(t0), advance(t) and outputs() -> dict sits behind the FMI slave; the mixin
registers the outputs, fixes the parameters when initialisation ends and answers get_real from the last
output dict (pythonfmu's generic getter loop costs ~25 % of a step).
"""

from __future__ import annotations

from pythonfmu import Fmi2Causality, Fmi2Variability, Real


class ModelSlave:
    """Mixin placed before Fmi2Slave; the slave defines _start_model() and do_step()."""

    def register_outputs(self, output_info: dict) -> None:
        self._output_vr = {}
        for name, (_, text) in output_info.items():
            var = Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                       description=text, getter=lambda n=name: self._out[n])
            self.register_variable(var)
            self._output_vr[var.value_reference] = name

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._start = float(start_time)

    def exit_initialization_mode(self):
        self._start_model()  # parameters are fixed from here on

    def get_real(self, vrs):
        out, names, vars_ = self._out, self._output_vr, self.vars
        return [out[names[vr]] if vr in names else float(vars_[vr].getter()) for vr in vrs]
