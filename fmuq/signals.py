"""SIGINT and SIGTERM as a request to stop at the next safe point, never an exception in arbitrary code.

Why: a KeyboardInterrupt raised wherever the main thread happens to be can land in a weakref callback
(and be swallowed: the study "succeeds"), inside matplotlib (an "internal error") or between two writes
of a checkpoint block. `fmuq run` and `fmuq report` install `install()`: a signal only sets a flag.
The code then stops where stopping is safe: `check()` between runs and between phases, and
`interruptible()` around the blocking waits of the executors, where raising at once is harmless.
`deferred()` holds the signals while a block of the checkpoint is written, whoever installed the
handlers (a script using the Python API keeps Python's own KeyboardInterrupt, delivered after the block).
A second signal while a stop is pending exits at once (128 + signal number), nothing being half-written:
checkpoint blocks are held by `deferred()` and every other file is renamed into place when complete.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

SIGNALS = tuple(s for s in (signal.SIGINT, getattr(signal, "SIGTERM", None)) if s is not None)


class StopRequested(KeyboardInterrupt):
    """The user asked fmuq to stop (Ctrl-C or SIGTERM); `signum` says which signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum  # the shell's convention: 130 for SIGINT, 143 for SIGTERM


class _State:
    requested: int | None = None   # the first signal received since install()
    installed = False
    waiting = 0                    # depth of interruptible() sections
    holding = 0                    # depth of deferred() sections
    exit_pending: int | None = None


_state = _State()


def _on_signal(signum: int, frame: object) -> None:
    if _state.requested is not None:  # a second signal: the user insists
        if _state.holding:
            _state.exit_pending = signum
            return
        _hard_exit(signum)
    _state.requested = signum
    if _state.waiting and not _state.holding:
        raise StopRequested(signum)


def _hard_exit(signum: int) -> None:
    try:
        sys.stderr.write(f"fmuq: {signal.Signals(signum).name} again: stopping at once\n")
        sys.stderr.flush()
    finally:
        os._exit(128 + signum)


def install() -> None:
    """Make SIGINT and SIGTERM requests to stop (main thread only; the CLI calls it)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for signum in SIGNALS:
        signal.signal(signum, _on_signal)
    _state.requested, _state.installed, _state.exit_pending = None, True, None


def uninstall() -> None:
    """Back to Python's defaults (tests)."""
    if _state.installed and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        if len(SIGNALS) > 1:
            signal.signal(SIGNALS[1], signal.SIG_DFL)
    _state.requested, _state.installed, _state.exit_pending = None, False, None


def requested() -> int | None:
    """The signal number of a pending stop request, or None."""
    return _state.requested


def check() -> None:
    """A safe point: raise StopRequested if a stop was asked for."""
    if _state.requested is not None:
        raise StopRequested(_state.requested)


@contextmanager
def interruptible() -> Iterator[None]:
    """A blocking wait that a signal may end at once (StopRequested), e.g. waiting for workers."""
    check()
    _state.waiting += 1
    try:
        yield
    finally:
        _state.waiting -= 1


@contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM while a block is written; deliver them after it. With fmuq's handlers a
    signal only sets the flag anyway; with Python's default ones (the API in a script), they are
    swapped for a recorder here and the signal is raised again once the block is on disk."""
    main = threading.current_thread() is threading.main_thread()
    if _state.installed or not main:
        _state.holding += 1
        try:
            yield
        finally:
            _state.holding -= 1
            if not _state.holding and _state.exit_pending is not None:
                _hard_exit(_state.exit_pending)
        return
    caught: list[int] = []
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    for s in SIGNALS:
        signal.signal(s, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        for s in dict.fromkeys(caught):
            signal.raise_signal(s)
