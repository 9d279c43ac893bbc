"""What an FMU prints goes to a private file, never to fmuq's own stdout/stderr.

An FMU (or FMPy on its behalf: "Warning: missing input ...", the default logger) writes to file
descriptors 1 and 2 of the process it runs in. Left alone, that text interleaves between workers,
ignores --quiet and, when fmuq's stdout is a closed pipe (`fmuq run ... | head`), makes the FMU's
own write fail with EPIPE inside the run. So each process sends fd 1 and 2 to an unlinked temporary
file: a worker process for good (install(permanent=True)), the calling process (serial executor,
dask worker threads) only while a run executes. Per run, the text written since the run began is
available (the last TAIL_BYTES of it) for the message of a run that failed; the file is emptied when
it grows past MAX_BYTES. Costs per run: two lseek calls (plus a few dup/dup2/close in the per-run mode).
"""

from __future__ import annotations

import io
import os
import sys
import tempfile

TAIL_BYTES = 4096
MAX_BYTES = 1 << 20


def _flush() -> None:
    out, err = sys.stdout, sys.stderr
    # (once per run: the original streams are flushed again only when they were replaced)
    streams = (out, err) if out is sys.__stdout__ and err is sys.__stderr__ else (out, err, sys.__stdout__,
                                                                                  sys.__stderr__)
    for stream in streams:
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):
            pass  # a closed or broken stream: its text is lost either way


class OutputCapture:
    def __init__(self, permanent: bool) -> None:
        self._file = tempfile.TemporaryFile(prefix="fmuq-output-")
        self.fd = self._file.fileno()
        self.permanent = permanent
        self._saved: tuple[int, int] | None = None
        self._streams: tuple = (None, None)
        # sys.stdout / sys.stderr may not write to fd 1 / 2 (pytest replaces them, so may a host
        # program): in the per-run mode they are swapped for this text stream on the same file
        self._text = io.TextIOWrapper(io.FileIO(os.dup(self.fd), "w"), encoding="utf-8", errors="replace",
                                      write_through=True)
        self._began = 0
        if permanent:
            _flush()
            os.dup2(self.fd, 1)
            os.dup2(self.fd, 2)

    def begin(self) -> None:
        """Mark the start of a run (and, per-run mode, point fd 1 and 2 at the file)."""
        if not self.permanent:
            _flush()  # the caller's own pending text goes where it was going
            # the caller's fd 1 and 2 as they are now (a host such as pytest re-points them between runs)
            self._saved = (os.dup(1), os.dup(2))
            os.dup2(self.fd, 1)
            os.dup2(self.fd, 2)
            self._streams = (sys.stdout, sys.stderr)
            sys.stdout = sys.stderr = self._text
        self._began = os.lseek(self.fd, 0, os.SEEK_CUR)

    def end(self) -> str:
        """Text written since begin() (its last TAIL_BYTES); the caller's streams are restored."""
        _flush()
        if not self.permanent and self._saved is not None:
            sys.stdout, sys.stderr = self._streams
            for fd, saved in ((1, self._saved[0]), (2, self._saved[1])):
                os.dup2(saved, fd)
                os.close(saved)
            self._saved = None
        now = os.lseek(self.fd, 0, os.SEEK_CUR)
        text = ""
        if now > self._began:
            first = max(self._began, now - TAIL_BYTES)
            text = os.pread(self.fd, now - first, first).decode("utf-8", "replace")
        if now > MAX_BYTES:
            os.ftruncate(self.fd, 0)
            os.lseek(self.fd, 0, os.SEEK_SET)
        return text


_CAPTURE: OutputCapture | None = None


def install(permanent: bool = False) -> OutputCapture:
    """This process's capture (created once; a worker process asks for the permanent kind first)."""
    global _CAPTURE
    if _CAPTURE is None:
        _CAPTURE = OutputCapture(permanent)
    return _CAPTURE
