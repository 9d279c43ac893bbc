"""A plain-text progress bar on stderr: done/total, rate, ETA, failures; no dependency.

On a terminal the bar redraws in place (at most every `interval` s); elsewhere (logs, CI) it stays
quiet and only the final summary line is printed.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from typing import TextIO


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}:{rest // 60:02d}:{rest % 60:02d}" if hours else f"{rest // 60}:{rest % 60:02d}"


class Progress:
    def __init__(self, total: int, done: int = 0, stream: TextIO | None = None, enabled: bool = True,
                 interval: float = 0.2, width: int = 24) -> None:
        self.total, self.resumed = total, done
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.live = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval, self.width = interval, width
        self.counts: Counter[str] = Counter()
        self.started = time.monotonic()
        self._drawn = 0.0

    @property
    def new(self) -> int:
        return sum(self.counts.values())

    @property
    def failures(self) -> int:
        return self.new - self.counts.get("ok", 0)

    def update(self, status: str, runs: int = 1) -> None:
        self.counts[str(status)] += runs
        now = time.monotonic()
        if self.live and (now - self._drawn >= self.interval or self.resumed + self.new == self.total):
            self._drawn = now
            self.stream.write("\r" + self.line(now) + "\x1b[K")
            self.stream.flush()

    def line(self, now: float | None = None) -> str:
        elapsed = max(1e-9, (now or time.monotonic()) - self.started)
        done = self.resumed + self.new
        rate = self.new / elapsed
        left = self.total - done
        eta = _clock(left / rate) if rate > 0 else "?"
        filled = int(self.width * done / self.total) if self.total else self.width
        bar = "#" * filled + "." * (self.width - filled)
        return (f"[{bar}] {done}/{self.total} runs  {rate:.1f} runs/s  ETA {eta}  "
                f"failures {self.failures}")

    def summary(self) -> str:
        elapsed = time.monotonic() - self.started
        rate = self.new / elapsed if elapsed > 0 else 0.0
        parts = [f"fmuq: {self.new} runs in {elapsed:.1f} s ({rate:.1f} runs/s)"]
        if self.resumed:
            parts.append(f"{self.resumed} resumed from the checkpoint")
        bad = {k: v for k, v in sorted(self.counts.items()) if k != "ok"}
        parts.append(f"{self.failures} failed" + (" (" + ", ".join(f"{v} {k}" for k, v in bad.items()) + ")"
                                                   if bad else ""))
        return ", ".join(parts)

    def close(self, details: list[str] | None = None) -> None:
        """End the bar and print the summary line (plus up to a few failure details)."""
        if not self.enabled:
            return
        if self.live:
            self.stream.write("\r\x1b[K")
        self.stream.write(self.summary() + "\n")
        for line in details or []:
            self.stream.write(f"  {line}\n")
        self.stream.flush()
