"""FMUs that travel to remote workers by content: a per-user cache of FMU files named by their sha256.

A remote dask worker does not see the client's files. So the client names each FMU of the runner spec
(one FMU, or every component of a system) by its sha256; a worker that has no verified copy in its
cache says which it lacks, receives those bytes once, checks their sha256 and stores them; then it runs
from its own copies (and, for a single FMU, from one extraction of it in the cache, shared by the
workers of that machine). The cache outlives the study, so the next study on the same cluster sends
nothing. Files appear under their final name only once complete (temp name + rename), so workers that
fill the cache at the same time do not see each other's half-written files. Deleting the cache folder
is always safe.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path
from typing import Any

CHUNK = 1 << 20


def cache_dir() -> Path:
    """$FMUQ_CACHE, else $XDG_CACHE_HOME/fmuq/fmus, else ~/.cache/fmuq/fmus (created, private)."""
    root = os.environ.get("FMUQ_CACHE")
    if root:
        folder = Path(root)
    else:
        base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
        folder = Path(base) / "fmuq" / "fmus"
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    return folder


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(CHUNK):
            h.update(chunk)
    return h.hexdigest()


def fmu_files(spec: Any) -> list[Path]:
    """The FMU files a runner spec needs: a system's components, or the one FMU."""
    if hasattr(spec, "components"):
        return [Path(c.fmu) for c in spec.components]
    if hasattr(spec, "fmu_path"):
        return [Path(spec.fmu_path)]
    return []


def fingerprints(spec: Any) -> dict[str, str]:
    """Client side: path (as the spec names it) -> sha256, for every FMU of the spec."""
    return {str(path): sha256_of(path) for path in fmu_files(spec)}


def _verified(path: Path, sha: str) -> bool:
    try:
        return sha256_of(path) == sha
    except OSError:
        return False


def _store(folder: Path, sha: str, data: bytes) -> Path:
    """Put received bytes in the cache under their sha256, after checking it."""
    got = hashlib.sha256(data).hexdigest()
    if got != sha:
        raise ValueError(f"an FMU arrived damaged (sha256 {got[:12]}, expected {sha[:12]})")
    target = folder / f"{sha}.fmu"
    tmp = folder / f"{sha}.fmu.{os.getpid()}.tmp"
    with open(tmp, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, target)
    return target


def _extracted(folder: Path, sha: str, fmu: Path) -> Path:
    """The cache's extraction of an FMU, made once per machine by the first worker that needs it
    (fmuq.fmu.archive.extract_shared: the others wait for it; renamed into place when complete)."""
    from fmuq.fmu.archive import extract_shared

    return extract_shared(fmu, folder / sha)


def localise(spec: Any, shas: dict[str, str], payload: dict[str, bytes] | None = None) -> tuple[Any, list[str]]:
    """Worker side: (the spec with its FMU paths pointing into this machine's cache, []) or (None, the
    sha256s this worker lacks). Received `payload` bytes (sha256 -> bytes) are checked and stored first."""
    folder = cache_dir()
    for sha, data in (payload or {}).items():
        _store(folder, sha, data)
    local, missing = {}, []
    for name, sha in shas.items():
        path = folder / f"{sha}.fmu"
        if _verified(path, sha):
            local[name] = path
        else:
            path.unlink(missing_ok=True)  # a damaged copy is not a copy
            missing.append(sha)
    if missing:
        return None, sorted(set(missing))
    if hasattr(spec, "components"):
        components = [dataclasses.replace(c, fmu=local[str(c.fmu)]) for c in spec.components]
        return dataclasses.replace(spec, components=components), []
    name = str(spec.fmu_path)
    changes = {"fmu_path": local[name]}
    if hasattr(spec, "extracted"):
        changes["extracted"] = _extracted(folder, shas[name], local[name])
    return dataclasses.replace(spec, **changes), []
