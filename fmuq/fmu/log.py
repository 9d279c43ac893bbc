"""The FMU's own log messages (its logger callback), kept for the message of a failed run.

FMPy's default callback prints every message to stdout, where it interleaves between workers and is
lost for the run that failed. This one keeps the last lines of the current run, bounded.
"""

from __future__ import annotations

from collections import deque

_LABELS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
MAX_LINES = 40
MAX_LINE = 400


def _text(value) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return "" if value is None else str(value)


class FmuLog:
    def __init__(self) -> None:
        self.lines: deque[str] = deque(maxlen=MAX_LINES)

    def fmi2(self, environment, instance_name, status, category, message) -> None:
        self._keep(status, message)

    def fmi3(self, environment, status, category, message) -> None:
        self._keep(status, message)

    def _keep(self, status, message) -> None:
        label = _LABELS[status] if isinstance(status, int) and 0 <= status < len(_LABELS) else str(status)
        text = " ".join(_text(message).split())[:MAX_LINE]
        self.lines.append(f"[{label}] {text}")

    def clear(self) -> None:
        self.lines.clear()

    def text(self) -> str:
        return "\n".join(self.lines)

    def tail(self, limit: int) -> str:
        """The last lines joined on one line, at most `limit` characters (the most recent kept)."""
        joined = " / ".join(self.lines)
        return joined if len(joined) <= limit else "..." + joined[-(limit - 3):]
