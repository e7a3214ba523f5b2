"""Files written so that a reader never sees half of one: under a temporary name in the file's own folder, flushed
to disk, renamed onto the final name, and the folder flushed too (a rename is durable only once its folder is), with
the mode any other new file of the user's gets (the umask's). One way of doing it, for every file the project
writes: FMUs, SSP archives, a run's outputs, checkpoints.

The temporary name is ``.<name>.<random>.part<suffix>`` beside the file (never in another folder, so the rename
never crosses a file system and is atomic).
"""
from __future__ import annotations

import errno
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Optional

__all__ = ["file_mode", "atomic_path", "fsync_dir", "fsync_file", "free_bytes", "describe_os_error",
           "DISK_ERRNOS", "TEMP_MARK", "is_temporary"]

#: what marks a temporary name (``.<name>.<random>.part<suffix>``)
TEMP_MARK = ".part"
#: the errors of a disk that cannot take a file: full, over quota, read-only, not allowed, failing
DISK_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO, errno.EFBIG}

_UMASK: list = []


def file_mode() -> int:
    """The mode a new file gets under this process's umask (0644 under the usual 022): what a file written under a
    temporary name (mkstemp: 0600) is given before it is renamed into place."""
    if not _UMASK:
        mask = os.umask(0o022)
        os.umask(mask)
        _UMASK.append(mask)
    return 0o666 & ~_UMASK[0]


def fsync_dir(folder: Path) -> None:
    """Flush a folder's entries (the renames into it) to disk; a no-op where folders cannot be opened (Windows)."""
    try:
        fd = os.open(str(folder), os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # a file system that does not sync folders
        pass
    finally:
        os.close(fd)


def fsync_file(path: Path) -> None:
    """Flush one file's content to disk."""
    fd = os.open(str(path), os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def is_temporary(name: str) -> bool:
    """Whether a file name is one of :func:`atomic_path`'s temporary names."""
    return name.startswith(".") and TEMP_MARK in name


@contextmanager
def atomic_path(path: Path, durable: bool = True) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` for the block to write; when the block succeeds, flush it to disk
    (``durable``), give it the umask's mode and rename it onto ``path``, then flush the folder. Whatever fails, the
    temporary file goes and ``path`` is as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=TEMP_MARK + path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        if durable:
            fsync_file(Path(tmp))
        os.chmod(tmp, file_mode())  # the umask's mode (mkstemp's is 0600), as any other new file of the user's
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    if durable:
        fsync_dir(path.parent)


def free_bytes(path: Path) -> Optional[int]:
    """The bytes free to this user on the file system of ``path`` (or of its nearest existing parent)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return None


def _size(b: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if b >= scale:
            return f"{b / scale:.1f} {unit}"
    return f"{b} B"


def describe_os_error(exc: OSError, path: Optional[Path] = None) -> str:
    """One line for a failed write: the file, the system's reason and, for a full disk, what is free there."""
    where = path if path is not None else (exc.filename or "a file")
    reason = exc.strerror or str(exc)
    line = f"{where}: {reason}"
    if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        free = free_bytes(Path(where))
        if free is not None:
            line += f" ({_size(free)} free on its file system)"
    return line


def file_sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes (hex), read in chunks of 4 MiB."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    return h.hexdigest()
