"""Runs in the calling process, one reused runner: the reference backend and the debugging one.

No isolation: an FMU that hangs or kills its process takes the study with it (use `processes`).
While the runs go on, what the process holds once the runner is built is out of the cyclic collector's
reach (gc.freeze, as in a worker process: a run that allocates many objects otherwise pays full
collections traversing the whole study process again and again); it is released after the last run.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Iterable
from typing import Any

from fmuq.execution.base import (Executor, OnResult, RunnerFactory, TaskFeed, build_runner,
                                 default_runner, recycle_limit, recycling, run_guarded)


class SerialExecutor(Executor):
    def __init__(self, retries: int = 0, recycle_after: int | None = None, recycle_auto: bool = False,
                 runner_factory: RunnerFactory = default_runner) -> None:
        self.retries = retries
        self.recycle_after = recycle_after
        self.recycle_auto = recycle_auto and bool(recycle_after)  # lengthened for short runs, as the workers'
        self.runner_factory = runner_factory

    @classmethod
    def from_spec(cls, spec: Any, runner_factory: RunnerFactory = default_runner) -> SerialExecutor:
        return cls(retries=getattr(spec, "retries", 0) or 0,
                   recycle_after=recycling(spec, 0)[0], recycle_auto=recycling(spec, 0)[1],
                   runner_factory=runner_factory)

    def map_runs(self, spec: Any, tasks: Iterable[Any], on_result: OnResult) -> None:
        feed = TaskFeed(tasks, self.retries)
        began = time.perf_counter()
        runner, error = build_runner(self.runner_factory, spec)
        build, limit = time.perf_counter() - began, self.recycle_after
        runs, run_seconds = 0, 0.0
        frozen = gc.get_freeze_count() == 0  # someone else's freeze is theirs to undo
        if frozen:
            gc.freeze()
        try:
            while (task := feed.next()) is not None:
                if limit and self.recycle_auto and runs:  # the rule of execution.base.recycle_limit
                    limit = recycle_limit(build, run_seconds / runs)
                if limit and runs >= limit:
                    if runner is not None:
                        runner.close()
                    runner, error = build_runner(self.runner_factory, spec)
                    runs, run_seconds = 0, 0.0
                result = run_guarded(runner, task, error)
                runs += 1
                run_seconds += result.seconds
                if (final := feed.settle(result)) is not None:
                    on_result(final)
        finally:
            if frozen:
                gc.unfreeze()
            if runner is not None:
                runner.close()
