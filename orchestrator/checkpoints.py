"""Checkpoints of a run, so that a kill -9, a time limit, preemption or a power loss costs at most the simulated time
since the last one: ``cdl-cosim run ... --checkpoint-every T``, then the same command with ``--resume``.

**What a checkpoint is.** A folder ``<out>/incomplete/checkpoints/<seq>/`` with one file per process
(``rank-<r>.npz``) and a manifest (``manifest.json``) written last. A process's file holds, at one communication
point where the run is at rest (after the communication, before the step): every FMU instance's serialised state,
the bus, the stepping algorithm's arrays (:mod:`orchestrator.fmi_master.snapshot`), the evaluation's running sums
(in the order they were added, so the metrics come out bit for bit), and where each series file was (a CSV's
bytes, a Parquet series' segment). Process 0's file also holds the run's record: the phases done (their metrics,
``W_bar``, ``W_final``), the metrics so far. The manifest names the phase, the point, the processes, the run's
identity (:func:`identity`) and every file's size and SHA-256.

**Committed atomically** (as SCR and VeloC commit theirs): each process writes its file under a temporary name,
flushes it to disk and renames it (:func:`cdl_fmu.files.atomic_path`); every process reports its file's size and
digest to process 0; only when all have, process 0 writes the manifest (the same way), and only then are the
checkpoints before the last two removed. A kill at any instant leaves the last committed checkpoint whole: one
without its manifest is not a checkpoint. A process that fails (an MPI abort) never reports, so nothing is
committed.

**Where.** At every communication point whose time in its phase is a positive multiple of T (the same points in
every process); at the end of every phase (the phase's results, no FMU state); and where a stop request (SIGINT,
SIGTERM, SIGUSR1) ended the run.

**Resume.** The newest manifest is read; the run's identity must be the checkpoint's (one line naming what differs,
exit 2, nothing changed); each process checks its file's size and digest (a corrupt or torn checkpoint: one line,
and the one before is used; none left: exit 2). The run is then set up as usual, every FMU's state and the master's
restored, the restored FMUs' state outputs compared with the saved ones, the series files cut back to the
checkpoint, and the run continues: its files are those of an uninterrupted run.
"""
from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from cdl_fmu.files import atomic_path, file_sha256, fsync_dir

from .fmi_master.errors import BadInput

__all__ = ["CheckpointError", "Checkpoints", "Resumed", "identity", "FORMAT", "KEEP"]

#: the format of a checkpoint (its manifest's "format")
FORMAT = "cdl-fmu-checkpoint-1"
#: committed checkpoints kept (the newest, and the one before should the newest be damaged)
KEEP = 2
#: a single process writes its checkpoints while the run steps on (the file, its digest, the manifest: numpy's
#: writes, hashlib and fsync release the interpreter's lock), so that a checkpoint costs the run its snapshot only
BACKGROUND = True


class CheckpointError(BadInput):
    """A checkpoint that cannot be used: another run's, none that verifies (one line, exit 2)."""


def _canonical(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()


def _file_digest(path: Optional[Path]) -> Optional[str]:
    return None if path is None else file_sha256(Path(path))


def identity(rs, engine: str, models: Optional[dict], dist, weights: Optional[Path], kind: str = "scenario",
             extra: Optional[dict] = None, every: Optional[float] = None) -> dict:
    """What makes a run this run, for its checkpoints: the resolved scenario, each FMU's file digest and GUID, the
    flavour, interface, FMI version, stepping and loop, the processes and their partition, the weights it starts
    from, the versions of the project and of its numerical libraries, and the machine (its CPU type and system: a
    resume elsewhere is allowed, with a note). ``every``: the run's checkpoint interval, part of it where CVODE
    integrates (it restarts at each checkpoint's point)."""
    from importlib.metadata import PackageNotFoundError, version

    from cdl_fmu import __version__

    from .runner import run_kind

    versions = {"cdl-fmu": __version__, "python": platform.python_version()}
    for dist_name in ("numpy", "fmpy", "numba", "pyarrow"):  # their installed versions (none is imported for it)
        try:
            versions[dist_name] = version(dist_name)
        except PackageNotFoundError:
            versions[dist_name] = None
    fmus = {}
    for role, m in sorted((models or {}).items()):
        fmus[role] = {"file": Path(m.path).name, "sha256": file_sha256(Path(m.path)),
                      "guid": m.model_description.guid}
    scenario = rs.to_toml_dict() if rs is not None else None
    sim = (scenario or {}).get("simulation", {})
    cvode = (scenario or {}).get("fmus", {}).get("interface_type") == "me" and sim.get("integrator") == "cvode"
    sim.pop("checkpoint_every", None)  # how often a run is checkpointed does not change what it computes ...
    if cvode:  # ... but for CVODE, which restarts at every checkpoint's point
        sim["checkpoint_every"] = every
    out = {"kind": kind, "scenario": scenario, "run": run_kind(rs, engine) if rs is not None else {"engine": engine},
           "fmus": fmus, "ranks": 1 if dist is None else int(dist.size),
           "partition": None if dist is None else [int(x) for x in dist.starts],
           "weights": _file_digest(weights), "versions": versions,
           "machine": {"machine": platform.machine(), "system": platform.system(), "cpu": _cpu()}}
    out.update(extra or {})
    return out


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _first_difference(a, b, at: str = "") -> Optional[str]:
    """The first dotted key where two JSON-like values differ, with both values (None: equal)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            d = _first_difference(a.get(k), b.get(k), f"{at}.{k}" if at else str(k))
            if d is not None:
                return d
        return None
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            d = _first_difference(x, y, f"{at}[{i}]")
            if d is not None:
                return d
        return None
    if a != b:
        def short(v):
            s = json.dumps(v, default=str)
            return s if len(s) <= 60 else s[:57] + "..."
        return f"{at or 'the run'}: {short(a)} in the checkpoint, {short(b)} now"
    return None


#: the parts of a run's identity a resume must match, and how a difference is named
_MUST_MATCH = ("kind", "scenario", "ssp", "run", "fmus", "ranks", "partition", "weights", "versions")


@dataclass
class Resumed:
    """A verified checkpoint, loaded: where the run continues (``phase``, its index, the point ``k``, or k = -1: the
    phase starts afresh), this process's arrays and meta data, and process 0's run record."""

    seq: int
    phase: str
    phase_index: int
    k: int
    arrays: Dict[str, np.ndarray]
    meta: dict
    run: Optional[dict] = None
    done: Dict[str, dict] = field(default_factory=dict)


class Checkpoints:
    """The checkpoints of one run in ``<staging>/checkpoints`` (every ``every`` simulated seconds of each phase; None:
    only where a stop request ends it, or none at all with ``enabled`` False), committed as the module says, by
    every process of ``dist`` together."""

    def __init__(self, staging: Path, every: Optional[float], ident: dict, dist=None, enabled: bool = True):
        self.folder = Path(staging) / "checkpoints"
        self.every, self.identity, self.dist, self.enabled = every, ident, dist, enabled
        self.digest = hashlib.sha256(_canonical({k: ident.get(k) for k in _MUST_MATCH})).hexdigest()
        self.rank = 0 if dist is None else dist.rank
        self.seq = 0
        #: the run's time spent in commit [s] (the snapshot's copy; all of it when written in the call), the time
        #: spent writing (in the background or not), and how many checkpoints are committed
        self.spent, self.written, self.count = 0.0, 0.0, 0
        self._thread: Optional[threading.Thread] = None
        self._failed: Optional[BaseException] = None

    # ------------------------------------------------------------------ where
    def points(self, K: int, h: float):
        """``at(k0, k1)``: the checkpoint points of a phase of K steps of h in [k0, k1), the positive multiples of
        ``every`` before its last point."""
        if not self.enabled or not self.every:
            return None
        every = max(1, int(round(self.every / h)))

        def at(k0: int, k1: int):
            first = max(every, -(-k0 // every) * every)
            return range(first, min(k1, K), every)

        return at

    # ------------------------------------------------------------------ commit
    def _collective(self, value):
        return [value] if self.dist is None else self.dist.comm.allgather(value)

    def commit(self, meta: dict, arrays: Dict[str, np.ndarray], run: Optional[dict] = None,
               sync: Sequence[int] = ()) -> None:
        """One checkpoint of every process, with this process's ``meta`` (JSON) and ``arrays``; ``run`` (process 0):
        the run's record; ``sync``: file descriptors (the series') flushed to disk before the manifest is written.
        Raises WriteFailed in every process when any could not write its file (a full disk).

        A single process writes in the background (:data:`BACKGROUND`): the arrays (copied: the caller's may change)
        and the record (serialised now) go to a thread that flushes ``sync``, writes the file and the manifest and
        prunes, while the run steps on; the next commit (and :meth:`wait`) waits for it and raises what it met. A
        distributed run commits in the call (every process confirms its file to process 0 before the manifest)."""
        import time as _time

        t0 = _time.perf_counter()
        self.wait()
        self.seq += 1
        payload = {k: np.array(v, copy=True) for k, v in arrays.items()}
        payload["meta"] = np.frombuffer(_canonical(meta), dtype=np.uint8)
        if run is not None:
            payload["run"] = np.frombuffer(_canonical(run["record"]), dtype=np.uint8)
            for key, arr in run.get("arrays", {}).items():
                payload[f"run.{key}"] = np.array(arr, copy=True)
        job = (self.seq, payload, dict(meta), tuple(sync))
        if self.dist is None and BACKGROUND:
            self._thread = threading.Thread(target=self._background, args=job, name="cdl-checkpoint", daemon=True)
            self._thread.start()
        else:
            self._write(*job)
        self.spent += _time.perf_counter() - t0

    def wait(self) -> None:
        """The checkpoint being written in the background, committed (raises WriteFailed if it could not be)."""
        if self._thread is not None:
            self._thread.join()  # (interrupted here, the thread is still known to the next wait)
            self._thread = None
        failed, self._failed = self._failed, None
        if failed is not None:
            raise failed

    def _background(self, *job) -> None:
        from .series import WriteFailed

        try:
            self._write(*job)
        except WriteFailed as exc:
            self._failed = exc
        except BaseException as exc:  # an unexpected error: raised by the next wait, never lost with the thread
            self._failed = exc

    def _write(self, seq: int, payload: dict, meta: dict, sync: Sequence[int]) -> None:
        import time as _time

        from .series import WriteFailed

        t0 = _time.perf_counter()
        folder = self.folder / f"{seq:06d}"
        if self.rank == 0:
            folder.mkdir(parents=True, exist_ok=True)
        if self.dist is not None:
            self.dist.comm.barrier()  # the folder exists before any process writes into it
        name = f"rank-{self.rank:05d}.npz"
        error, entry = None, None
        try:
            for fd in sync:  # the series up to the checkpoint's point on disk before its manifest says so
                try:
                    os.fsync(fd)
                except OSError as exc:
                    from cdl_fmu.files import describe_os_error

                    raise WriteFailed(f"flushing the series to disk for a checkpoint: {describe_os_error(exc)}",
                                      meta.get("t", float("nan"))) from None
            with atomic_path(folder / name) as tmp, open(tmp, "wb") as f:
                np.savez(f, **payload)
            entry = {"name": name, "size": (folder / name).stat().st_size, "sha256": file_sha256(folder / name)}
        except OSError as exc:
            from cdl_fmu.files import describe_os_error

            error = f"writing a checkpoint: {describe_os_error(exc, folder / name)}"
        reports = self._collective((entry, error))
        errors = [e for _, e in reports if e]
        if errors:
            raise WriteFailed(errors[0], meta.get("t", float("nan")))
        if self.rank == 0:
            try:
                if seq == 1 or not (self.folder / "identity.json").exists():
                    with atomic_path(self.folder / "identity.json") as tmp:
                        tmp.write_bytes(_canonical(self.identity))
                manifest = {"format": FORMAT, "seq": seq, "identity": self.digest,
                            "phase": meta["phase"], "phase_index": meta["phase_index"], "k": meta["k"],
                            "t": meta.get("t"), "ranks": len(reports), "files": [e for e, _ in reports]}
                with atomic_path(folder / "manifest.json") as tmp:
                    tmp.write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
                self._prune()
            except OSError as exc:
                from cdl_fmu.files import describe_os_error

                error = f"writing a checkpoint: {describe_os_error(exc)}"
        errors = [e for e in self._collective(error) if e]
        if errors:
            raise WriteFailed(errors[0], meta.get("t", float("nan")))
        self.written += _time.perf_counter() - t0
        self.count += 1

    def _prune(self) -> None:
        """The committed checkpoints before the last :data:`KEEP`, and every uncommitted one before the newest."""
        committed = [p for p in self._folders() if (p / "manifest.json").exists()]
        keep = set(committed[-KEEP:])
        newest = committed[-1] if committed else None
        for p in self._folders():
            if p not in keep and (newest is None or p.name < newest.name):
                shutil.rmtree(p, ignore_errors=True)
        fsync_dir(self.folder)

    def _folders(self) -> List[Path]:
        if not self.folder.is_dir():
            return []
        return sorted(p for p in self.folder.iterdir() if p.is_dir() and p.name.isdigit())

    # ------------------------------------------------------------------ resume
    def load(self, note=print) -> Optional[Resumed]:
        """The newest committed checkpoint whose files verify (None: there is none: the run starts afresh). Its
        identity must be this run's: CheckpointError naming what differs. A damaged one is named in one line
        (``note``) and the one before is tried; CheckpointError when none verifies."""
        notes: List[str] = []
        found = self._load(notes.append)
        for line in notes:  # said only when a checkpoint is used: else the error says it in one line
            note(line)
        return found

    def _load(self, note) -> Optional[Resumed]:
        folders = [p for p in self._folders() if (p / "manifest.json").exists()] if self.rank == 0 else []
        manifests = []
        for p in reversed(folders):
            try:
                manifests.append((p, json.loads((p / "manifest.json").read_text(encoding="utf-8"))))
            except (OSError, ValueError):
                manifests.append((p, None))
        plan = self._plan(manifests, note) if self.rank == 0 else None
        if self.dist is not None:
            plan = self.dist.comm.bcast(plan, root=0)
        if isinstance(plan, str):
            raise CheckpointError(plan)
        if not plan:
            return None
        first = None
        for seq, entries in plan:  # newest first: each process checks its own file, all agree
            folder = self.folder / f"{seq:06d}"
            mine = next((e for e in entries if e["name"] == f"rank-{self.rank:05d}.npz"), None)
            why = self._check(folder, mine)
            whys = self._collective(why)
            bad = [w for w in whys if w]
            if bad:
                first = first or f"the newest, {folder.name}: {bad[0]}"
                if self.rank == 0:
                    note(f"cdl-cosim: checkpoint {folder} does not verify ({bad[0]}); using the one before it")
                continue
            return self._read(seq, folder)
        raise CheckpointError(f"{self.folder}: no checkpoint verifies ({first}); run without --resume to start "
                              "afresh")

    def _plan(self, manifests, note):
        """Process 0: the checkpoints to try, newest first, as (seq, files); a string: why none may be used."""
        plan = []
        for p, m in manifests:
            if m is None or m.get("format") != FORMAT:
                note(f"cdl-cosim: checkpoint {p} has no readable manifest; using the one before it")
                continue
            if m.get("identity") != self.digest:
                return self._difference(p)
            plan.append((int(m["seq"]), m["files"]))
        if manifests and not plan:
            return f"{self.folder}: no checkpoint verifies (each is damaged); run without --resume to start afresh"
        return plan

    def _difference(self, p: Path) -> str:
        try:
            saved = json.loads((self.folder / "identity.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            saved = None
        what = None
        if saved is not None:
            if saved.get("ranks") != self.identity.get("ranks"):
                return (f"--resume: the checkpoint in {p.parent} was made by {saved.get('ranks')} process(es), this "
                        f"run has {self.identity.get('ranks')}: resume it with the same number (mpiexec -n "
                        f"{saved.get('ranks')}), or run without --resume to start afresh")
            for key in _MUST_MATCH:
                what = _first_difference(saved.get(key), self.identity.get(key), key)
                if what is not None:
                    break
        what = what or "its identity"
        return (f"--resume: the checkpoint in {p.parent} is of another run ({what}); run it as it was, or without "
                "--resume to start afresh")

    def machine_note(self) -> Optional[str]:
        """One line when the checkpoint was made on another kind of machine (the resumed run may then differ from
        an uninterrupted one in its last bits)."""
        try:
            saved = json.loads((self.folder / "identity.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if saved.get("machine") != self.identity.get("machine"):
            a, b = saved.get("machine", {}), self.identity["machine"]
            return (f"cdl-cosim: the checkpoint was made on {a.get('cpu')} ({a.get('machine')}, {a.get('system')}); "
                    f"this is {b['cpu']} ({b['machine']}, {b['system']}): the run continues, and may differ from an "
                    "uninterrupted one in its last bits (another CPU's instructions and libm)")
        return None

    @staticmethod
    def _check(folder: Path, entry: Optional[dict]) -> Optional[str]:
        if entry is None:
            return "a process's file is not in its manifest"
        p = folder / entry["name"]
        try:
            size = p.stat().st_size
        except OSError:
            return f"{entry['name']} is missing"
        if size != entry["size"]:
            return f"{entry['name']} has {size} bytes, its manifest says {entry['size']}"
        if file_sha256(p) != entry["sha256"]:
            return f"{entry['name']}'s SHA-256 is not its manifest's"
        return None

    def _read(self, seq: int, folder: Path) -> Resumed:
        with np.load(folder / f"rank-{self.rank:05d}.npz", allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(arrays.pop("meta").tobytes())
        run = None
        done: Dict[str, dict] = {}
        if "run" in arrays:
            run = json.loads(arrays.pop("run").tobytes())
            run_arrays = {k[4:]: arrays.pop(k) for k in list(arrays) if k.startswith("run.")}
            for key, info in run.get("done", {}).items():
                done[key] = {**info, **{a.split(".", 1)[1]: v for a, v in run_arrays.items()
                                        if a.split(".", 1)[0] == key}}
        self.seq = seq
        return Resumed(seq, meta["phase"], int(meta["phase_index"]), int(meta["k"]), arrays, meta, run, done)

