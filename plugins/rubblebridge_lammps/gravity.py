"""Self-gravity in LAMMPS through ``fix external pf/callback``.

LAMMPS calls :class:`GravityCoupler` every ``gravity_every`` steps (post_force)
with its *local* atoms. Under MPI every rank allgathers the positions and masses
of all atoms (ordered by atom id, so the backend sees the same particle order on
every rank and every call: its tree reuse depends on that) and evaluates the field
on its own atoms only, ``gravity.evaluate(x, m, t, targets=own ids)`` (which
applies the ramp): each rank builds the same tree and walks only the leaves that
hold its atoms, so the gravity work is shared by the ranks, and a backend whose
``compute_on`` is exact per target (kdtree, direct) gives the bits of a serial
evaluation. A backend without its own ``compute_on`` computes all and slices on
every rank. Each rank uses its share of the cores for the backend's threads
(numba: cores / ranks on the node). Each rank keeps the field of its own atoms
from the last call; a snapshot gathers it to rank 0 (:meth:`GravityCoupler.field_by_id`,
collective), so no call pays for that. A backend error on any rank is
raised on every rank. The force array of the fix is not zeroed by LAMMPS: every
row is assigned. The energy 0.5 sum m phi of each rank's atoms is set with
``fix_external_set_energy_global`` (the fix sums it over ranks).

LAMMPS swallows Python exceptions raised inside the callback; they are stored
here and re-raised as :class:`SolverError` by the runner after the ``run``.

Mass: MACHDYN's ``rmass`` is the particle mass; PERI's ``rmass`` is the density
and its forces are force densities, so the gravitational mass is rho * V and the
force written is rmass * a in both cases.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from rubblebridge.errors import SolverError
from rubblebridge.threads import numba_threads_at_most

from . import _mpi, script


def _node_share(comm) -> int:
    """Threads for one rank: the cores it may use divided by the ranks on its node."""
    aff = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if comm is None or comm.Get_size() == 1:
        return aff
    local = comm.Split_type(_mpi.mpi().COMM_TYPE_SHARED).Get_size()
    return max(1, min(aff, (os.cpu_count() or 1) // local))


_threads = numba_threads_at_most


def allgather_by_id(comm, tags: np.ndarray, cols: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Every rank's rows ``cols`` (nlocal, k) written into ``out`` (n, k) at ``tags - 1``, on
    every rank (one Allgatherv of doubles; ids travel as doubles, exact below 2**53)."""
    mpi = _mpi.mpi()
    k = out.shape[1]
    send = np.empty((len(tags), k + 1))
    send[:, 0] = tags
    send[:, 1:] = cols
    counts = np.asarray(comm.allgather(send.size), dtype=np.int64)
    recv = np.empty(int(counts.sum()))
    displ = np.r_[0, np.cumsum(counts)[:-1]]
    comm.Allgatherv(send.ravel(), [recv, counts, displ, mpi.DOUBLE])
    recv = recv.reshape(-1, k + 1)
    out[recv[:, 0].astype(np.int64) - 1] = recv[:, 1:]
    return out


class GravityCoupler:
    def __init__(self, session, gravity, engine: str, n: int, *, time_fn):
        self.s = session
        self.gravity = gravity
        self.engine = engine
        self.n = n
        self.time_fn = time_fn
        self.comm = _mpi.comm()
        self.size = 1 if self.comm is None else self.comm.Get_size()
        self.rank = 0 if self.comm is None else self.comm.Get_rank()
        self.threads = _node_share(self.comm if self.size > 1 else None)
        self.X = np.zeros((n, 3))
        self.M = np.zeros(n)
        self._last_local: tuple | None = None      # (ids, acc, pot) of this rank's atoms, last call
        self.last_step: int | None = None
        self.error: BaseException | None = None
        self.error_step: int | None = None
        self.seconds = 0.0          # wall time inside the callback (this rank)
        self.seconds_in_run = 0.0   # same, excluding the setup call of 'run 0'
        self.calls = 0
        self.backend_seconds = 0.0  # of which inside gravity.evaluate (this rank)
        self._local_energy = 0.0

    def threads_used(self) -> int:
        """Backend threads per rank: the share, or fewer where numba has fewer."""
        numba = sys.modules.get("numba")
        return self.threads if numba is None else max(1, min(self.threads, numba.get_num_threads()))

    def _masses(self, nlocal: int) -> tuple[np.ndarray, np.ndarray]:
        lmp = self.s.lmp
        rmass = np.array(lmp.numpy.extract_atom("rmass")[:nlocal], copy=True)
        if self.engine == "peri":
            vfrac = np.array(lmp.numpy.extract_atom("vfrac")[:nlocal], copy=True)
            return rmass * vfrac, rmass
        return rmass, rmass

    def _eval_t(self):
        """Time passed to gravity.evaluate (its ramp), s."""
        return self.time_fn()

    def _share(self, tags: np.ndarray, xl: np.ndarray, m: np.ndarray) -> None:
        """Positions and masses of all atoms (by id) into X, M on every rank."""
        if self.size > 1:
            buf = np.zeros((self.n, 4))   # an atom no rank holds (lost) has no mass
            allgather_by_id(self.comm, tags, np.column_stack([xl, m]), buf)
            self.X[:] = buf[:, :3]
            self.M[:] = buf[:, 3]
        else:
            self.M[:] = 0.0
            self.X[tags - 1] = xl
            self.M[tags - 1] = m

    def _field(self, tags: np.ndarray, t) -> tuple[np.ndarray, np.ndarray]:
        """The field on this rank's atoms (nlocal, 3), (nlocal,)."""
        tb = time.perf_counter()
        with _threads(self.threads):
            if self.size > 1:
                acc, pot = self.gravity.evaluate(self.X, self.M, t, targets=tags - 1)
            else:
                acc, pot = self.gravity.evaluate(self.X, self.M, t)
                acc = np.asarray(acc, dtype=np.float64).reshape(self.n, 3)[tags - 1]
                pot = np.asarray(pot, dtype=np.float64).reshape(self.n)[tags - 1]
        self.backend_seconds += time.perf_counter() - tb
        return (np.asarray(acc, dtype=np.float64).reshape(len(tags), 3),
                np.asarray(pot, dtype=np.float64).reshape(len(tags)))

    def _collect(self, tags: np.ndarray, acc: np.ndarray, pot: np.ndarray) -> None:
        """Keep this rank's field of the last call (for :meth:`field_by_id`)."""
        self._last_local = (tags, acc, pot)

    def field_by_id(self) -> np.ndarray | None:
        """The acceleration (n, 3) m/s^2 of every atom (by id) from the last call, on rank 0
        (None on the other ranks, and before the first call). Collective under MPI."""
        part = self._last_local
        parts = self.comm.gather(part, root=0) if self.size > 1 else [part]
        if self.rank != 0 or any(p is None for p in parts):
            return None
        A = np.zeros((self.n, 3))
        for tg, a, _ in parts:
            A[tg - 1] = a
        return A

    def __call__(self, caller, ntimestep, nlocal, tag, x, f):
        t0 = time.perf_counter()
        try:
            if self.error is not None:
                f[:nlocal] = 0.0
                return
            nlocal = int(nlocal)
            tags = np.asarray(tag[:nlocal], dtype=np.int64)
            xl = np.asarray(x[:nlocal], dtype=np.float64)
            m, scale = self._masses(nlocal)
            t = self._eval_t()
            self._share(tags, xl, m)
            try:
                a_loc, p_loc = self._field(tags, t)
                err = None
            except BaseException as e:  # noqa: BLE001 - tell the other ranks, then re-raise
                a_loc, p_loc, err = np.zeros((nlocal, 3)), np.zeros(nlocal), e
            if self.size > 1:   # a failure on any rank fails every rank (same step)
                fails = self.comm.allgather(None if err is None else repr(err))
                bad = [(r, msg) for r, msg in enumerate(fails) if msg is not None]
                if err is None and bad:
                    err = RuntimeError(f"gravity backend failed on rank {bad[0][0]}: {bad[0][1]}")
            self._collect(tags, a_loc, p_loc)
            self.last_step = int(ntimestep)
            if err is not None:
                raise err
            f[:nlocal] = scale[:, None] * a_loc
            self._local_energy = float(0.5 * np.sum(m * p_loc))
            self.s.lmp.fix_external_set_energy_global(script.GRAVITY_FIX, self._local_energy)
        except BaseException as e:  # noqa: BLE001 - LAMMPS would swallow it; keep and re-raise later
            if self.error is None:
                self.error = e
                self.error_step = int(ntimestep)
            try:
                f[:nlocal] = 0.0
            except Exception:  # pragma: no cover
                pass
        finally:
            dt = time.perf_counter() - t0
            self.seconds += dt
            if ntimestep > 0:
                self.seconds_in_run += dt
            self.calls += 1

    def energy_total(self) -> float:
        """Sum over ranks of 0.5 sum m phi (J), from the last call (collective under MPI)."""
        if self.size > 1:
            return float(self.comm.allreduce(self._local_energy))
        return self._local_energy


def raise_gravity_error(coupler) -> None:
    """Re-raise, as SolverError, an exception the gravity callback stored (LAMMPS swallows it)."""
    if coupler is not None and coupler.error is not None:
        err = coupler.error
        raise SolverError(f"gravity callback failed at step {coupler.error_step}: "
                          f"{type(err).__name__}: {err}", step=coupler.error_step) from err
