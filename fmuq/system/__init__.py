"""Systems of FMUs: several components, their connections and a fixed-step master, run as one black box."""

from .runner import SystemRunner, system_runner
from .spec import EXTRAPOLATIONS, MASTERS, Component, Connection, SystemDefinitionError, SystemSpec, split_name
from .validate import SystemInfo, check_system

__all__ = ["Component", "Connection", "EXTRAPOLATIONS", "MASTERS", "SystemDefinitionError", "SystemInfo",
           "SystemRunner", "SystemSpec", "check_system", "split_name", "system_runner"]
