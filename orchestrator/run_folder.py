"""A run's output folder: it holds one complete run, or none, never half of one, and never loses a user's file.

* The run in progress writes into ``<out>/incomplete/`` (its *staging* folder): series, metrics, weights, figures
  and checkpoints. ``<out>`` itself keeps the previous complete run, byte for byte, until the new one completes.
* When the run completes, it is *committed*: a journal (``incomplete/COMMIT``, flushed to disk) names its files,
  then each is renamed into ``<out>`` (same folder, so every rename is atomic), the previous run's own files that
  the new one does not have are removed, and the staging folder goes. A kill in the middle of a commit leaves the
  journal; the next run into the folder finishes the commit first (it only renames and removes what the journal
  says), so the folder never stays mixed.
* A run that fails or is interrupted leaves ``<out>`` as it was; its rows so far, its ``metrics.json`` (marked
  incomplete) and its checkpoints stay in ``<out>/incomplete/``, where ``--resume`` continues it. The next run into
  the folder without ``--resume`` starts that staging folder afresh.
* Only a run's own files (:data:`orchestrator.outputs.OWN_FILES`, the figures) are ever replaced or removed: a
  user's files in the folder stay.
* One run at a time: ``<out>/.cdl-cosim.lock`` is locked (``flock``) while a run writes the folder; a second run
  into it is one line and exit 2, the first unharmed. The lock goes with the process (a kill included).
* A folder holding a complete run of another kind (an SSP run's and a scenario's) is not replaced unless the user
  asks (``--replace``).

Why not the other way round (move the previous run aside, write the new one in place): a kill -9, a time limit or
a full disk would then leave the folder holding half a run and the complete one somewhere else, and every tool that
reads the folder (``cdl-cosim compare``, the API, a user's script) would read the half run.
"""
from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path
from typing import List, Optional

from cdl_fmu.files import atomic_path, describe_os_error, fsync_dir, is_temporary

from .fmi_master.errors import BadInput

__all__ = ["RunFolder", "OutputFolderError", "STAGING", "LOCK", "check_output_path", "check_output_file",
           "check_output_folder", "run_kind_of", "KINDS"]

#: the staging folder of the run in progress, inside the output folder
STAGING = "incomplete"
#: the lock a run holds on its output folder
LOCK = ".cdl-cosim.lock"
#: the commit journal, inside the staging folder
JOURNAL = "COMMIT"
#: what marks a staging folder as ours
MARKER = ".cdl-cosim-run"
#: the kinds of run a folder can hold
KINDS = ("scenario", "ssp")


class OutputFolderError(BadInput):
    """An output folder that cannot take a run (read-only, a file, inside the FMU cache, busy, or holding a run of
    another kind): one line, exit 2, before anything is built."""


def run_kind_of(metrics: dict) -> str:
    """The kind of run a metrics.json describes ("scenario" or "ssp")."""
    return metrics.get("run") or ("ssp" if "source" in metrics else "scenario")


def _read_metrics(folder: Path) -> Optional[dict]:
    try:
        return json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None


def _probe_writable(folder: Path) -> Optional[str]:
    """Why ``folder`` (or, where it does not exist yet, the nearest folder above it) cannot be written, or None."""
    p = folder.absolute()
    while not p.exists():
        if p == p.parent:
            return f"{folder}: no folder above it exists"
        p = p.parent
    if not p.is_dir():
        return f"{p}: is a file, not a folder"
    try:
        fd = os.open(str(p / f".cdl-cosim-probe.{os.getpid()}"), os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
        os.close(fd)
        os.unlink(p / f".cdl-cosim-probe.{os.getpid()}")
    except OSError as exc:
        reason = exc.strerror or str(exc)
        return f"{p}: cannot be written ({reason})" + (" " if p == folder.absolute() else
                                                        f", so {folder} cannot be made")
    return None


def check_output_path(out: Path, what: str = "--out") -> None:
    """One line (OutputFolderError) when ``out`` cannot be a run's output folder: a file, inside the FMU build cache,
    a staging folder itself, or on a folder that cannot be written (read-only, no permission)."""
    from cdl_fmu.toolchain import cache_root

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputFolderError(f"{out}: is a file, not a folder (give {what} a folder)")
    try:
        cache = cache_root().resolve()
        inside = out.resolve() == cache or cache in out.resolve().parents
    except OSError:
        inside = False
    if inside:
        raise OutputFolderError(f"{out}: is inside the FMU build cache ({cache}), which the project manages; give "
                                f"{what} another folder")
    if out.name == STAGING and (out / MARKER).exists():
        raise OutputFolderError(f"{out}: is the staging folder of a run into {out.parent}; give {what} "
                                f"{out.parent} (or another folder)")
    why = _probe_writable(out)
    if why is not None:
        raise OutputFolderError(why.rstrip())


def check_output_file(path: Path, what: str = "--out") -> None:
    """One line (OutputFolderError) when the file ``path`` cannot be written where it is to go (its folder
    read-only, or not a folder), before anything is built."""
    path = Path(path)
    if path.is_dir():
        raise OutputFolderError(f"{path}: is a folder (give {what} a file's name)")
    why = _probe_writable(path.parent)
    if why is not None:
        raise OutputFolderError(why.rstrip())


def check_output_folder(folder: Path, what: str = "--out") -> None:
    """One line (OutputFolderError) when a folder of outputs (built FMUs, a sweep) cannot be written."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputFolderError(f"{folder}: is a file, not a folder (give {what} a folder)")
    why = _probe_writable(folder)
    if why is not None:
        raise OutputFolderError(why.rstrip())


class RunFolder:
    """The output folder ``out`` of one run of ``kind`` (:data:`KINDS`), for the run's duration: ``open()`` locks it,
    finishes a commit a killed run left, and gives the staging folder; ``commit()`` puts a complete run in place;
    ``close()`` unlocks."""

    def __init__(self, out: Path, kind: str = "scenario", replace: bool = False):
        self.out = Path(out)
        self.kind, self.replace = kind, replace
        self.staging = self.out / STAGING
        self._lock_fd: Optional[int] = None
        #: the run the folder held when this one started (its metrics.json), if it was complete
        self.previous: Optional[dict] = None
        #: an interrupted run's staging folder that this run started afresh (its metrics.json), if there was one
        self.replaced: Optional[dict] = None
        #: ... and whether it had checkpoints
        self.had_checkpoints = False

    # ------------------------------------------------------------------ checks and the lock
    def check(self) -> None:
        """Everything that can be known before the run is built: the path, write permission, the kind of the run
        the folder holds (one line, OutputFolderError)."""
        check_output_path(self.out)
        m = _read_metrics(self.out)
        if m is not None and m.get("complete") and run_kind_of(m) != self.kind and not self.replace:
            other = run_kind_of(m)
            what = {"ssp": "an SSP archive's run", "scenario": "a scenario's run"}
            raise OutputFolderError(f"{self.out}: holds {what[other]} ({m.get('source') or m.get('scenario')}); "
                                    f"this is {what[self.kind]}: give another --out, or --replace to replace it")

    def acquire(self) -> None:
        """Check the folder, lock it (one run at a time) and finish a commit a killed run left."""
        self.check()
        try:
            self.created = not self.out.exists()
            self.out.mkdir(parents=True, exist_ok=True)
            self._lock()
            self._finish_commit()
            m = _read_metrics(self.out)
            self.previous = m if m is not None and m.get("complete") else None
            if self.staging.exists() and not (self.staging / MARKER).exists():
                raise OutputFolderError(f"{self.staging}: a folder of yours is where a run keeps its work in "
                                        "progress; move it, or give another --out")
        except OSError as exc:
            self.close()
            raise OutputFolderError(describe_os_error(exc)) from None
        except BaseException:
            self.close()
            raise

    def prepare(self, resume: bool = False) -> Path:
        """The staging folder, kept as it is to ``resume`` a run from it, else made afresh; returns it."""
        self.fresh = not resume
        try:
            if not resume and self.staging.exists():
                self.replaced = _read_metrics(self.staging) or {}
                self.had_checkpoints = (self.staging / "checkpoints").is_dir()
                shutil.rmtree(self.staging)
            self.staging.mkdir(exist_ok=True)
            (self.staging / MARKER).touch()
        except OSError as exc:
            raise OutputFolderError(describe_os_error(exc)) from None
        return self.staging

    def open(self, resume: bool = False) -> Path:
        """:meth:`acquire`, then :meth:`prepare`."""
        self.acquire()
        try:
            return self.prepare(resume)
        except BaseException:
            self.close()
            raise

    def _lock(self) -> None:
        import fcntl

        path = self.out / LOCK
        while True:
            fd = os.open(str(path), os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise
                try:
                    pid = path.read_text().strip() or "?"
                except OSError:
                    pid = "?"
                raise OutputFolderError(f"{self.out}: another run (process {pid}) is writing into this folder; "
                                        "wait for it to end, or give another --out") from None
            try:  # the file we locked is still the lock (not one a run ending just now removed)
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                self._lock_fd = fd
                return
            os.close(fd)

    def abandon(self) -> None:
        """Nothing was run (bad input found while setting up): a staging folder made afresh goes, and the output
        folder too if this run made it; a staging folder kept to resume stays as it was."""
        if getattr(self, "fresh", False):
            shutil.rmtree(self.staging, ignore_errors=True)
        if getattr(self, "created", False):
            self.close()
            try:
                self.out.rmdir()
            except OSError:
                pass

    def close(self) -> None:
        """Unlock (the lock file goes with it)."""
        if self._lock_fd is not None:
            try:
                (self.out / LOCK).unlink(missing_ok=True)
            except OSError:
                pass
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> "RunFolder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ commit
    def commit(self) -> None:
        """Put the complete run of the staging folder in place of the previous one (see the module docstring)."""
        entries = [e for e in _entries(self.staging) if e != MARKER and not e.startswith("checkpoints")]
        with atomic_path(self.staging / JOURNAL) as tmp:
            tmp.write_text(json.dumps({"install": entries}), encoding="utf-8")
        self._finish_commit()

    def _finish_commit(self) -> None:
        """Roll a written journal forward (idempotent: a second call after a kill does the rest)."""
        journal = self.staging / JOURNAL
        if not journal.exists():
            return
        from .figures import FIGURE_FILES
        from .outputs import OWN_FILES

        install = json.loads(journal.read_text(encoding="utf-8"))["install"]
        keep = {e.split("/")[0] for e in install}
        for name in OWN_FILES:  # the previous run's own files the new run does not have
            if name not in keep:
                _remove_own(self.out / name)
        for name in FIGURE_FILES:
            if f"figures/{name}" not in install:
                (self.out / "figures" / name).unlink(missing_ok=True)
        for entry in install:
            src, dst = self.staging / entry, self.out / entry
            if not src.exists() and not src.is_symlink():
                continue  # installed before a kill
            dst.parent.mkdir(parents=True, exist_ok=True)
            if (dst.is_dir() and not dst.is_symlink()) or (dst.exists() and src.is_dir()):
                _remove_own(dst)  # a folder is not replaced by a rename: the previous run's goes first
            os.replace(src, dst)
        fsync_dir(self.out)
        if (self.out / "figures").is_dir():
            fsync_dir(self.out / "figures")
            try:
                (self.out / "figures").rmdir()  # only if it is empty (no figure, nothing of the user's)
            except OSError:
                pass
        shutil.rmtree(self.staging, ignore_errors=True)
        fsync_dir(self.out)


def _entries(staging: Path) -> List[str]:
    """What a commit installs: the staging folder's files and series folders, as paths relative to it (a Parquet
    series folder whole, the figures one by one), no temporary file."""
    out = []
    for p in sorted(staging.iterdir()):
        if is_temporary(p.name) or p.name in (JOURNAL,):
            continue
        if p.is_dir() and p.name == "figures":
            out += [f"figures/{f.name}" for f in sorted(p.iterdir()) if not is_temporary(f.name)]
        else:
            out.append(p.name)
    return out


def _remove_own(p: Path) -> None:
    """A run's own file, or its Parquet series folder (its segment files, then the folder if nothing else is in
    it)."""
    if p.is_dir() and not p.is_symlink():
        for part in p.iterdir():
            if part.suffix == ".parquet" or is_temporary(part.name):
                part.unlink()
        try:
            p.rmdir()
        except OSError:
            pass
    else:
        p.unlink(missing_ok=True)

