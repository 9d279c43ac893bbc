"""Safe access to the FMU zip archive: checks before anything is loaded, extraction exactly once."""

from __future__ import annotations

import hashlib
import os
import zipfile
import zlib

try:
    import fcntl
except ImportError:  # Windows: extracted without a lock (_locked)
    fcntl = None
from pathlib import Path, PurePosixPath

from . import tempdirs
from .errors import FmuError, StudyFolderError


def sha256_file(path: Path) -> str:
    """Content hash of the FMU, recorded in results and used by the study digest."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for chunk in iter(lambda: stream.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _unsafe_member(name: str) -> bool:
    """True for members that would land outside the extraction folder (zip slip)."""
    normalized = name.replace("\\", "/")
    path = PurePosixPath(normalized)
    return normalized.startswith("/") or ".." in path.parts or (len(normalized) > 1 and normalized[1] == ":")


def check_archive(path: Path) -> list[str]:
    """Open the archive, verify every member's CRC and path; return the member names."""
    path = Path(path)
    if not path.exists():
        raise FmuError(f"{path}: FMU file not found")
    if path.is_dir():
        raise FmuError(f"{path}: is a directory, expected an .fmu file (a zip archive)")
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
            bad = archive.testzip()
    except zipfile.BadZipFile as exc:
        raise FmuError(f"{path}: not a valid FMU (zip archive): {exc}") from None
    except (OSError, EOFError, ValueError, NotImplementedError, RuntimeError, zlib.error) as exc:
        raise FmuError(f"{path}: corrupt FMU archive: {exc}") from None
    if bad is not None:
        raise FmuError(f"{path}: corrupt FMU archive: bad CRC for member {bad!r}")
    unsafe = [name for name in names if _unsafe_member(name)]
    if unsafe:
        raise FmuError(f"{path}: unsafe zip member {unsafe[0]!r} (absolute path or '..'); refusing to extract")
    if "modelDescription.xml" not in names:
        raise FmuError(f"{path}: not an FMU: no modelDescription.xml at the archive root")
    return names


#: top-level folders of an FMU that running its binary never reads (FMI 2.0 / 3.0: C sources for compiling
#: it, documentation for people); not extracted. fmuq runs binary FMUs only (open_fmu refuses others).
NOT_RUN = ("sources/", "documentation/")


def extract_fmu(path: Path, dest: Path | None = None, checked: bool = False) -> Path:
    """Extract what running the FMU needs (all but NOT_RUN) once into dest (or a new temp folder) and
    return that folder.

    Why not all: an exported model often ships its whole C runtime under sources/ (Mass_Damper: 190 of
    its 203 members), and writing those cost a study 30-50 ms of CPU before any worker could start.
    checked=True skips the CRC pass when the caller has just run check_archive (members are always
    re-checked against escaping the folder).
    """
    if not checked:
        check_archive(path)
    target = Path(dest) if dest is not None else tempdirs.make()
    target.mkdir(parents=True, exist_ok=True)
    root = target.resolve()
    with zipfile.ZipFile(path) as archive:
        for member in archive.infolist():
            if member.filename.replace("\\", "/").startswith(NOT_RUN):
                continue
            out = (root / member.filename).resolve()
            if root != out and root not in out.parents:
                raise FmuError(f"{path}: unsafe zip member {member.filename!r}; refusing to extract")
            archive.extract(member, root)
    return root


def extract_shared(path: Path, folder: Path) -> Path:
    """The study's one extraction of the FMU at `folder`, made by the first process that needs it (a worker, the
    preflight's runner, the serial runner) while the others wait on a lock beside it, then use it.

    Why not in the study's process before its workers start: there it lengthened the preparation the workers
    overlap (the wheel-loader FMU: 0.02-0.04 s of 2 cores' worth). Extracted under a temporary name and renamed,
    so a process killed halfway leaves no half folder under the final name. A failure is a StudyFolderError, one
    line (the archive's fault as check_archive says it, else the disk's), which stops the study: no run could
    start."""
    folder = Path(folder)
    try:
        with _locked(folder.with_name(folder.name + ".lock")):
            if folder.is_dir():
                return folder
            partial = folder.with_name(f"{folder.name}.{os.getpid()}.tmp")
            try:  # no separate CRC pass first: extracting reads every member through its CRC check
                extract_fmu(path, partial, checked=True)
            except BaseException:
                remove_extracted(partial)
                raise
            try:
                os.rename(partial, folder)
            except OSError:  # (no lock) another process renamed its copy first
                remove_extracted(partial)
                if not folder.is_dir():
                    raise
    except OSError as exc:
        raise StudyFolderError(f"{path}: cannot extract the FMU into {folder.parent}: "
                               f"{exc.strerror or exc}") from None
    except FmuError as exc:
        raise StudyFolderError(str(exc)) from None
    except Exception:
        try:
            check_archive(path)  # the one-line reason when the archive is at fault (changed since it was loaded)
        except FmuError as exc:
            raise StudyFolderError(str(exc)) from None
        raise
    tempdirs.sweep_once()  # the folders of killed studies go, now that this one's is made (the lock released)
    return folder


class _locked:
    """An exclusive lock on a file (flock: released by the kernel if the holder dies); where there is no
    fcntl (Windows) no lock: then two processes may both extract, and each renames its own complete copy
    or finds the other's."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fd = -1

    def __enter__(self) -> None:
        if fcntl is None:
            return
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        fcntl.flock(self.fd, fcntl.LOCK_EX)

    def __exit__(self, *exc: object) -> None:
        if self.fd >= 0:
            os.close(self.fd)  # (closing releases the lock)


def remove_extracted(folder: Path) -> None:
    """Delete an extraction folder (best effort: a loaded DLL may still hold files on Windows); a temporary one
    (fmuq.fmu.tempdirs) also releases its lock."""
    tempdirs.remove(folder)
