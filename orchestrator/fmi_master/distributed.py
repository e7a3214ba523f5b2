"""MPI-distributed execution: the vehicles partitioned over ranks, each vehicle's four FMUs on one rank.

``mpiexec -n P cdl-cosim run SCENARIO --distributed``:

* vehicles are split in contiguous blocks, one per rank;
* a distributed-graph communicator is built from the fleet graph (rank r and s are neighbours when
  one of r's vehicles is adjacent to one of s's), and each step only the weights of halo
  vehicles travel, by a persistent ``Neighbor_alltoallv`` (MPI 4; the non-blocking call otherwise)
  on buffers allocated once, started as soon as the controllers have stepped and completed when the
  next step needs the sums, so the messages travel while the other instances step; the compiled loop
  starts and completes the persistent request itself (:meth:`Distribution.native_halves`);
* every rank runs the same stepping code as a single process on its vehicles, and the neighbour
  sums are formed in the same order (:func:`cdl_fmu.core.graph.neighbour_sums`), so the results
  are bit-identical to a single-process run;
* a stop request (SIGINT/SIGTERM) is agreed by an all-reduce every few steps, so all ranks stop at
  the same step; a failure on one rank aborts the whole job at once with that rank's message;
* rank 0 gathers the series, weights and metrics and writes the same outputs as a single process.
"""
from __future__ import annotations

import ctypes
import sys
from typing import List, Optional

import numpy as np

from .errors import DistributedError

__all__ = ["DistributedError", "Distribution"]


class Distribution:
    """The partition of a graph's vertices over the ranks of MPI.COMM_WORLD, and its exchange buffers.

    Each rank holds only its part: its vertices' rows and the halo it receives (the rows of the other ranks'
    vertices adjacent to its own), in ``W_full`` (local rows first, in vertex order, then the halo by rank), and
    sends only its halo rows. ``row_of(vertices)`` gives the rows of ``W_full`` that hold them.
    """

    @staticmethod
    def check_ranks(size: int, n: int) -> None:
        """DistributedError unless ``size`` ranks can share ``n`` vertices (2 or more ranks, each with a vertex)."""
        if size < 2:
            raise DistributedError("--distributed must run under mpiexec with 2 or more ranks "
                                   "(e.g. mpiexec -n 2 cdl-cosim run paper --distributed)")
        if size > n:
            raise DistributedError(f"{size} ranks for {n} vehicles: a rank would have no vehicle")

    @staticmethod
    def block(n: int, size: int, rank: int) -> int:
        """How many of ``n`` vertices rank ``rank`` of ``size`` holds (contiguous blocks, the first ones a vertex
        larger: numpy's array_split), without making the partition."""
        return n // size + (1 if rank < n % size else 0)

    def __init__(self, n: int, indptr: np.ndarray, indices: np.ndarray, width: int):
        try:
            from mpi4py import MPI
        except ImportError:
            raise DistributedError("--distributed needs mpi4py and an MPI runtime: "
                                   "pip install 'cdl-fmu[mpi]'") from None
        self.MPI = MPI
        comm = MPI.COMM_WORLD
        self.rank, self.size = comm.Get_rank(), comm.Get_size()
        self.check_ranks(self.size, n)
        self.n, self.width = n, width
        bounds = np.array([self.block(n, self.size, r) for r in range(self.size)]).cumsum()
        self.starts = np.concatenate([[0], bounds[:-1]])
        self.owner = np.repeat(np.arange(self.size), np.diff(np.concatenate([[0], bounds])))
        lo, hi = int(self.starts[self.rank]), int(bounds[self.rank])
        self.blocks = [list(range(int(a), int(b))) for a, b in zip(self.starts, bounds)]
        self.local: List[int] = list(range(lo, hi))
        # what each neighbouring rank needs from me, and what I need from it (halo vertices only)
        indptr, indices = np.asarray(indptr, dtype=np.int64), np.asarray(indices, dtype=np.int64)
        rows = np.repeat(np.arange(lo, hi, dtype=np.int64), np.diff(indptr[lo:hi + 1]))
        cols = indices[indptr[lo]:indptr[hi]]
        far = self.owner[cols] != self.rank
        rows, cols, ranks = rows[far], cols[far], self.owner[cols[far]]
        self.neighbours = sorted(set(ranks.tolist()))
        self.send_rows = [np.unique(rows[ranks == r]).tolist() for r in self.neighbours]  # r needs my i
        self.recv_rows = [np.unique(cols[ranks == r]).tolist() for r in self.neighbours]  # I need r's j
        self.graph = comm.Create_dist_graph_adjacent(self.neighbours, self.neighbours, reorder=False)
        self.comm = comm
        n_local = hi - lo
        halo = np.array([g for rows_ in self.recv_rows for g in rows_], dtype=np.int64)
        self._halo = halo
        # row indices as int64: NumPy indexes with them, and the compiled loop's halves read them (loop.c, Mpi)
        self.send_idx = np.array([g - lo for rows_ in self.send_rows for g in rows_], dtype=np.int64)
        self.recv_idx = n_local + np.arange(len(halo), dtype=np.int64)
        self.sendbuf = np.zeros((len(self.send_idx), width))
        self.recvbuf = np.zeros((len(self.recv_idx), width))
        scount = [len(r) * width for r in self.send_rows]
        rcount = [len(r) * width for r in self.recv_rows]
        self._send = [self.sendbuf, (scount, _displ(scount)), MPI.DOUBLE]
        self._recv = [self.recvbuf, (rcount, _displ(rcount)), MPI.DOUBLE]
        # a persistent neighbour collective (MPI 4) on those buffers: set up once, started every step
        try:
            self._exchange = self.graph.Neighbor_alltoallv_init(self._send, self._recv)
        except (AttributeError, NotImplementedError, MPI.Exception):
            self._exchange = None
        self._flag = np.zeros(1, dtype=np.int64)
        self._request = None
        self._pending_flag = np.zeros(1, dtype=np.int64)  # shared with the compiled loop's halves
        self._status = MPI.Status()
        #: this rank's part of the full matrix: its rows, then the halo
        self.W_full = np.zeros((n_local + len(halo), width))
        self.local_idx = np.arange(n_local, dtype=np.int64)
        self._lo = lo

    def row_of(self, vertices: np.ndarray) -> np.ndarray:
        """The rows of :attr:`W_full` that hold these vertices (-1: not held here, not adjacent to this rank)."""
        v = np.asarray(vertices, dtype=np.int64)
        out = np.full(v.shape, -1, dtype=np.int64)
        mine = (v >= self._lo) & (v < self._lo + len(self.local))
        out[mine] = v[mine] - self._lo
        if len(self._halo):
            order = np.argsort(self._halo)
            at = np.searchsorted(self._halo[order], v[~mine])
            at = np.minimum(at, len(order) - 1)
            hit = self._halo[order][at] == v[~mine]
            out[~mine] = np.where(hit, self.recv_idx[order][at], -1)
        return out

    @property
    def root(self) -> bool:
        return self.rank == 0

    @property
    def _pending(self) -> bool:
        """An exchange was started and not yet waited for (by these halves or the compiled loop's)."""
        return bool(self._pending_flag[0])

    @_pending.setter
    def _pending(self, value: bool) -> None:
        self._pending_flag[0] = value

    def native_halves(self) -> Optional[dict]:
        """What the compiled loop needs to run :meth:`start` and :meth:`finish` itself, in C (``loop.c``, ``Mpi``):
        MPI_Start and MPI_Wait from the MPI library mpi4py loaded, the addresses of the persistent request and of
        a status, and this Distribution's own buffers (float64) and row indices (int64), allocated once and read and
        written in place by the halves in C. None without a persistent request (MPI before 4), or where the
        library's functions cannot be found: then the loop calls these halves."""
        if self._exchange is None:
            return None
        try:
            lib = ctypes.CDLL(self.MPI.__file__)  # mpi4py's module; its MPI library is a dependency
            start, wait = (ctypes.cast(getattr(lib, f), ctypes.c_void_p).value for f in ("MPI_Start", "MPI_Wait"))
            request, status = self.MPI._addressof(self._exchange), self.MPI._addressof(self._status)
        except (OSError, AttributeError, TypeError):
            return None
        if not (start and wait and request and status):
            return None
        return dict(start=start, wait=wait, request=request, status=status, sendbuf=self.sendbuf,
                    send_idx=self.send_idx, recvbuf=self.recvbuf, recv_idx=self.recv_idx, local_idx=self.local_idx,
                    pending=self._pending_flag, W_full=self.W_full)

    def error(self, code: int) -> Exception:
        """The mpi4py exception of an MPI error code (from the compiled loop's halves)."""
        return self.MPI.Exception(code)

    # ------------------------------------------------------------------- per step
    def start(self, W_local: np.ndarray) -> None:
        """Send this rank's halo weights to the neighbouring ranks and post the receives (returns at
        once: the master steps its other instances meanwhile). Pairs with :meth:`finish`."""
        if self._pending:
            self.finish()
        self.sendbuf[...] = W_local[self.send_idx]
        self.W_full[self.local_idx] = W_local
        if self._exchange is not None:
            self._exchange.Start()
        else:
            self._request = self.graph.Ineighbor_alltoallv(self._send, self._recv)
        self._pending = True

    def finish(self) -> np.ndarray:
        """This rank's part of the weights (:attr:`W_full`: its vertices' rows, then the halo received from the
        neighbouring ranks)."""
        if self._pending:
            (self._exchange or self._request).Wait()
            self._pending = False
            self.W_full[self.recv_idx] = self.recvbuf
        return self.W_full

    def agree(self, value: int) -> int:
        """The largest of the ranks' values (0: no rank raised a flag), by an all-reduce on a buffer."""
        self._flag[0] = value
        self.comm.Allreduce(self.MPI.IN_PLACE, self._flag, op=self.MPI.MAX)
        return int(self._flag[0])

    def abort(self, message: str) -> None:
        print(f"cdl-cosim: rank {self.rank}: {message}", file=sys.stderr, flush=True)
        self.comm.Abort(1)


def _displ(counts):
    out, acc = [], 0
    for c in counts:
        out.append(acc)
        acc += c
    return out
