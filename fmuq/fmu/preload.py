"""What a worker process needs to run FMUs, imported once by the process executor's fork server
(fmuq.execution.prestart.PRELOAD) so that every worker forked from it starts with it loaded."""

from fmpy import sundials  # noqa: F401 - FMPy's CVode (model exchange), loaded by LeanCVode

from . import drivers_cs, drivers_me, runner, solvers, steploop  # noqa: F401

steploop.load()  # the C step loop built (the first time on this machine) and loaded once, for every worker
