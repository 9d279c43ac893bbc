"""Where runs happen: serial, local processes, dask.distributed, behind one interface (base.Executor)."""

from fmuq.execution.base import Executor, available_cores, get_executor
from fmuq.status import RunStatus

__all__ = ["Executor", "RunStatus", "available_cores", "get_executor"]
