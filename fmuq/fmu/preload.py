"""What a worker process needs to run FMUs, imported once by the process executor's fork server
(fmuq.execution.prestart.PRELOAD) so that every worker forked from it starts with it loaded."""

from fmpy import sundials  # noqa: F401 - FMPy's CVode (model exchange), loaded by LeanCVode

from . import drivers_cs, drivers_me, runner, solvers  # noqa: F401
