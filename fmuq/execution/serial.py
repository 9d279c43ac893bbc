"""Runs in the calling process, one reused runner: the reference backend and the debugging one.

No isolation: an FMU that hangs or kills its process takes the study with it (use `processes`).
While the runs go on, what the process holds once the runner is built is out of the cyclic collector's
reach (gc.freeze, as in a worker process: a run that allocates many objects otherwise pays full
collections traversing the whole study process again and again); it is released after the last run.
"""

from __future__ import annotations

import gc
from collections.abc import Iterable
from typing import Any

from fmuq.execution.base import (Executor, OnResult, RunnerFactory, TaskFeed, build_runner,
                                 default_runner, run_guarded)


class SerialExecutor(Executor):
    def __init__(self, retries: int = 0, recycle_after: int | None = None,
                 runner_factory: RunnerFactory = default_runner) -> None:
        self.retries = retries
        self.recycle_after = recycle_after
        self.runner_factory = runner_factory

    @classmethod
    def from_spec(cls, spec: Any, runner_factory: RunnerFactory = default_runner) -> SerialExecutor:
        return cls(retries=getattr(spec, "retries", 0) or 0,
                   recycle_after=getattr(spec, "recycle_after", None), runner_factory=runner_factory)

    def map_runs(self, spec: Any, tasks: Iterable[Any], on_result: OnResult) -> None:
        feed = TaskFeed(tasks, self.retries)
        runner, error = build_runner(self.runner_factory, spec)
        runs = 0
        frozen = gc.get_freeze_count() == 0  # someone else's freeze is theirs to undo
        if frozen:
            gc.freeze()
        try:
            while (task := feed.next()) is not None:
                if self.recycle_after and runs >= self.recycle_after:
                    if runner is not None:
                        runner.close()
                    runner, error = build_runner(self.runner_factory, spec)
                    runs = 0
                result = run_guarded(runner, task, error)
                runs += 1
                if (final := feed.settle(result)) is not None:
                    on_result(final)
        finally:
            if frozen:
                gc.unfreeze()
            if runner is not None:
                runner.close()
