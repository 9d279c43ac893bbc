"""The study: a TOML file -> a validated Study (schema.py), checked against the FMU before anything runs.

Modules: schema (the dataclasses), loader (load_study, per-table readers), reader (typed value checks, key
vocabulary), fmu_checks (against the modelDescription), quantities ([uncertain]/[inputs]), tables (time
tables, CSV), realise (a node -> FMU values), digest (what makes resume refuse a changed study).
"""

from fmuq.study.loader import load_study
from fmuq.study.schema import (ExecutionSpec, InputTable, KLSpec, MethodSpec, ModelSpec, ReportSpec, RunInputs,
                               Study, StudyError, Uncertain, available_cores)

__all__ = ["ExecutionSpec", "InputTable", "KLSpec", "MethodSpec", "ModelSpec", "ReportSpec", "RunInputs", "Study",
           "StudyError", "Uncertain", "available_cores", "load_study"]
