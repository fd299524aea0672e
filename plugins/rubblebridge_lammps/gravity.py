"""Self-gravity in LAMMPS through ``fix external pf/callback``.

LAMMPS calls :class:`GravityCoupler` every ``gravity_every`` steps (post_force)
with its *local* atoms. Under MPI the positions and masses of all ranks are
gathered to rank 0 (mpi4py), ordered by atom id so the backend sees the same
particle order every call (its tree reuse depends on that), evaluated once
with ``gravity.evaluate(x, m, t)`` (which applies the ramp), and the
accelerations are scattered back. The force array of the fix is not zeroed by
LAMMPS: every row is assigned. The energy 0.5 sum m phi of each rank's atoms is
set with ``fix_external_set_energy_global`` (the fix sums it over ranks).

LAMMPS swallows Python exceptions raised inside the callback; they are stored
here and re-raised as :class:`SolverError` by the runner after the ``run``.

Mass: MACHDYN's ``rmass`` is the particle mass; PERI's ``rmass`` is the density
and its forces are force densities, so the gravitational mass is rho * V and the
force written is rmass * a in both cases.
"""

from __future__ import annotations

import time

import numpy as np

from . import _mpi, script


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
        self.X = np.zeros((n, 3))
        self.M = np.zeros(n)
        self.last_acc: np.ndarray | None = None
        self.last_step: int | None = None
        self.error: BaseException | None = None
        self.error_step: int | None = None
        self.seconds = 0.0          # wall time inside the callback (this rank)
        self.seconds_in_run = 0.0   # same, excluding the setup call of 'run 0'
        self.calls = 0
        self.backend_seconds = 0.0  # of which inside gravity.evaluate (rank 0)
        self._local_energy = 0.0

    def _masses(self, nlocal: int) -> tuple[np.ndarray, np.ndarray]:
        lmp = self.s.lmp
        rmass = np.array(lmp.numpy.extract_atom("rmass")[:nlocal], copy=True)
        if self.engine == "peri":
            vfrac = np.array(lmp.numpy.extract_atom("vfrac")[:nlocal], copy=True)
            return rmass * vfrac, rmass
        return rmass, rmass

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
            t = self.time_fn()
            if self.size > 1:
                parts = self.comm.gather((tags, xl, m), root=0)
            else:
                parts = [(tags, xl, m)]
            if self.rank == 0:
                self.M[:] = 0.0
                for tg, xx, mm in parts:
                    self.X[tg - 1] = xx
                    self.M[tg - 1] = mm
                try:
                    tb = time.perf_counter()
                    acc, pot = self.gravity.evaluate(self.X, self.M, t)
                    self.backend_seconds += time.perf_counter() - tb
                    acc = np.asarray(acc, dtype=np.float64).reshape(self.n, 3)
                    pot = np.asarray(pot, dtype=np.float64).reshape(self.n)
                    err = None
                except BaseException as e:  # noqa: BLE001 - tell the other ranks, then re-raise
                    acc, pot, err = np.zeros((self.n, 3)), np.zeros(self.n), e
                self.last_acc = acc
                self.last_pot = pot
                self.last_step = int(ntimestep)
                pieces = [(acc[tg - 1], pot[tg - 1], None if err is None else repr(err)) for tg, _, _ in parts]
            else:
                pieces, err = None, None
            if self.size > 1:
                a_loc, p_loc, remote = self.comm.scatter(pieces, root=0)
                if err is None and remote is not None:
                    err = RuntimeError(f"gravity backend failed on rank 0: {remote}")
            else:
                a_loc, p_loc, _ = pieces[0]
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
