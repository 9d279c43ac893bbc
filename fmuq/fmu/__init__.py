"""Everything that touches FMI; the only package of fmuq that imports fmpy."""

from .archive import extract_fmu, sha256_file
from .errors import FmuError
from .model import FmuInfo, Variable, inspect_fmu, open_fmu
from .runner import FmuRunner, RunnerSpec, RunResult, RunTask, output_grid

__all__ = ["FmuError", "FmuInfo", "FmuRunner", "RunResult", "RunTask", "RunnerSpec", "Variable",
           "extract_fmu", "inspect_fmu", "open_fmu", "output_grid", "sha256_file"]
