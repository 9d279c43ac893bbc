"""Where runs happen: serial, local processes, dask.distributed, behind one interface (base.Executor).

The names below are imported on first use, so that `fmuq.execution.prestart` (the fork server, started
before the CLI's imports) does not pull numpy in with this package."""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["Executor", "RunStatus", "available_cores", "get_executor"]
_HOME = {"Executor": "fmuq.execution.base", "available_cores": "fmuq.execution.base",
         "get_executor": "fmuq.execution.base", "RunStatus": "fmuq.status"}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
