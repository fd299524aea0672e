"""The long-range self-gravity field that ``lammps-rubble`` holds between evaluations
(:class:`HeldField`, the state under :class:`~.held_gravity.RefreshingGravity`, which decides when
and where it is re-evaluated).

The field is kept by atom id on every rank (atoms change ranks while it is held), without the
ramp: the backend's field minus the pair style's short-range part (``pair_style rubble/sph ...
gravity G zeta rc``, read back from the fix's per-atom state) at each particle's last evaluation,
with the positions relative to the centre of mass then. Between evaluations it is corrected
outside the body (radius R of the uniform sphere of its inertia, R^2 = 5/3 <r^2>_m) by the change
of the body's point-mass field, and re-evaluated on subsets (a hot set, a partial refresh); at a
full evaluation the field held until then is compared with the fresh one (the error and each
particle's error rate, :func:`._near.collect`).
"""

from __future__ import annotations

import time

import numpy as np

from rubblebridge.constants import G_SI

from . import _mpi
from .gravity import GravityCoupler, _threads, allgather_by_id
from .rubble_script import FIX, GN


class HeldField(GravityCoupler):
    """GravityCoupler keeping the long-range field (tree minus short range, no ramp) of every
    atom by id between evaluations; the pair style's short-range part (pair terms within ``rc``,
    smoothly cut) is applied fresh at every call."""

    def __init__(self, session, gravity, n: int, *, time_fn, rc: float, smooth: bool = True):
        super().__init__(session, gravity, "smd", n, time_fn=time_fn)
        self.rc = rc
        self.smooth = smooth
        self.G = float(getattr(gravity.options, "G", G_SI))
        self.zeta = float(getattr(gravity.options, "softening", 0.0))
        self.x_rel: np.ndarray | None = None    # positions (by id) relative to the centre of mass at each
        #                                          particle's last evaluation, every rank (None: none yet)
        self.acc_all: np.ndarray | None = None  # held long-range field without the ramp (by id), every rank
        self.pot_all: np.ndarray | None = None
        self.corr_acc: np.ndarray | None = None  # correction of the held field (by id), without the ramp
        self.part: np.ndarray | None = None      # particles re-evaluated since the full evaluation
        self._gn: tuple | None = None            # (ids, short-range (nlocal, 4)) of this rank, last call
        self.since = 0                           # held calls since the full evaluation
        self.partial_refreshes = 0
        self.partial_particles = 0
        self.near_seconds = 0.0
        self._error: float | None = None         # the measured error of the field replaced at the last call
        self._frame: tuple | None = None      # (x_rel, M, R) of the last full evaluation
        self._lc: dict | None = None             # the held state in local order (see _local)
        self.ncall = 0                           # calls so far
        self.t_eval = np.zeros(n, dtype=np.int64)  # call of each particle's last evaluation (by id)
        self._rates = np.zeros(n)

    def split(self) -> tuple[float, float, float] | None:
        """(G, zeta, rc) for the pair style's short-range gravity; None: no split."""
        return (self.G, self.zeta, self.rc) if self.rc > 0 else None

    # -- the state of the held field ------------------------------------------------------
    def _positions(self, tags, xl) -> np.ndarray:
        """Current positions of all atoms (by id), every rank."""
        if self.size > 1:
            return allgather_by_id(self.comm, tags, xl, np.zeros((self.n, 3)))
        from . import _near  # noqa: PLC0415

        return _near.scatter_rows(np.ascontiguousarray(xl), tags - 1, self.n)

    def _short(self, nlocal: int) -> np.ndarray:
        """The pair style's short-range field of the local atoms (nlocal, 4): a (m/s^2), phi (J/kg),
        without the ramp; zeros without the split."""
        if self.rc <= 0:
            return np.zeros((nlocal, 4))
        lammps = _mpi.lammps_module()
        a = self.s.lmp.numpy.extract_fix(FIX, lammps.LMP_STYLE_ATOM, lammps.LMP_TYPE_ARRAY)
        return a[:nlocal, GN:GN + 4]   # a view: valid until LAMMPS reallocates its atom arrays

    def _stats(self, xn):
        from . import _near  # noqa: PLC0415

        self._cm, d, rms, dmax, est = _near.held_stats(xn, self.x_rel, self.M, self.R, self.GM, self.aref)
        return d, rms, dmax, est

    def _refresh_part(self, xn, tags, gn, sel: np.ndarray) -> None:
        """Fresh long-range field (no ramp) on the particles sel (ids - 1) at the positions xn:
        the tree minus the pair style's short-range part; each rank evaluates its own atoms."""
        own = np.full(self.n, -1, dtype=np.int64)
        own[tags - 1] = np.arange(len(tags))
        mine = sel[own[sel] >= 0] if self.size > 1 else sel
        err = None
        try:
            tb = time.perf_counter()
            with _threads(self.threads):
                acc, pot = self.gravity.evaluate(xn, self.M, None, targets=mine)
            self.backend_seconds += time.perf_counter() - tb
            near = gn[own[mine]]
            acc, pot = np.asarray(acc).reshape(-1, 3) - near[:, :3], np.asarray(pot).reshape(-1) - near[:, 3]
        except BaseException as e:  # noqa: BLE001
            acc, pot, err = np.zeros((len(mine), 3)), np.zeros(len(mine)), e
        if self.size > 1:
            fails = [f for f in self.comm.allgather(None if err is None else repr(err)) if f is not None]
            if err is None and fails:
                err = RuntimeError(f"gravity backend failed on another rank: {fails[0]}")
            buf = np.full((self.n, 4), np.nan)
            allgather_by_id(self.comm, mine + 1, np.column_stack([acc, pot]), buf)
            acc, pot = buf[sel, :3], buf[sel, 3]
        if err is not None:
            raise err
        self.acc_all[sel] = acc
        self.pot_all[sel] = pot
        if self.part is None:
            self.part = np.zeros(self.n, dtype=bool)
        self.part[sel] = True
        self.x_rel[sel] = xn[sel] - (self.M @ xn) / self.M_tot
        self.t_eval[sel] = self.ncall
        c = self._lc
        if c is not None and np.array_equal(c["tags"], tags):
            loc = own[sel]
            ok = loc >= 0   # this rank's atoms among sel: their rows of the local cache
            if c["x_rel_full"] is c["x_rel"]:
                c["x_rel_full"] = c["x_rel"].copy()
            c["acc"][loc[ok]] = self.acc_all[sel[ok]]
            c["pot"][loc[ok]] = self.pot_all[sel[ok]]
            c["x_rel"][loc[ok]] = self.x_rel[sel[ok]]
        else:
            self._lc = None
        self.partial_refreshes += 1
        self.partial_particles += len(sel)

    def _correct(self, xn) -> None:
        """Correction of the held long-range field (into corr_acc, no ramp): the change of the
        body's point-mass field for the particles outside it then and now."""
        from . import _near  # noqa: PLC0415

        t0 = time.perf_counter()
        self._cm = (self.M @ xn) / self.M_tot
        if self.corr_acc is None:
            self.corr_acc = np.zeros((self.n, 3))
        else:
            self.corr_acc[:] = 0.0
        if self.smooth:
            _near.outside_delta(xn, self.x_rel, self._cm, self.R, self.GM, 1.0, self.corr_acc)
        self.near_seconds += time.perf_counter() - t0

    def _now(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(tags, positions (nlocal, 3), short-range field (nlocal, 4)) of this rank's atoms now."""
        nlocal = self.s.nlocal()
        tags = np.asarray(self.s.lmp.numpy.extract_atom("id")[:nlocal], dtype=np.int64)
        xl = np.array(self.s.lmp.numpy.extract_atom("x")[:nlocal], dtype=np.float64)
        return tags, xl, np.array(self._short(nlocal))

    @property
    def x_last(self) -> np.ndarray:
        """Positions of all atoms (by id) now: where the last call applied the field (between
        calls LAMMPS moves no atom). Collective under MPI."""
        tags, xl, _ = self._now()
        return self._positions(tags, xl)

    def applied(self) -> np.ndarray | None:
        """The acceleration applied at the last call to every atom (by id): held long-range field,
        its correction, the short-range part, the ramp. Collective under MPI (every rank gets it)."""
        if self.acc_all is None:
            return None
        tags, xl, gn = self._now()
        self._correct(self._positions(tags, xl))
        if self.size > 1:
            near = allgather_by_id(self.comm, tags, gn[:, :3], np.zeros((self.n, 3)))
        else:
            near = np.zeros((self.n, 3))
            near[tags - 1] = gn[:, :3]
        return (self.acc_all + self.corr_acc + near) * self.gravity.ramp(self.time_fn())

    def _eval_t(self):
        return None   # the held field is kept without the ramp; the ramp is applied at each call

    def _local(self, tags: np.ndarray) -> dict:
        """The held state of this rank's atoms in their local order (rebuilt when LAMMPS has
        sorted or exchanged atoms, or the held field changed)."""
        c = self._lc
        if c is not None and len(c["tags"]) == len(tags) and np.array_equal(c["tags"], tags):
            return c
        ids = tags - 1
        x_rel = self.x_rel[ids]
        full = self.x_rel_full[ids] if self.part is not None else x_rel   # one array while they agree
        c = self._lc = {"tags": tags.copy(), "acc": self.acc_all[ids], "pot": self.pot_all[ids],
                        "x_rel": x_rel, "x_rel_full": full, "m": self.M[ids]}
        return c

    def _collect(self, tags, acc, pot) -> None:
        """The long-range field (tree minus the short-range part) of every atom (by id) on every
        rank: atoms change ranks while it is held; the body's frame (positions relative to the
        centre of mass, the radius R of the uniform sphere of its inertia) and its surface gravity
        G M / R^2, the scale of the relative errors (max |a| is set by the closest pair of point
        masses: measured to jump 1-28x between evaluations of one impact, while max |a| of the
        smooth field is G M / R^2 to 1-3 %); and the error of the held field (as
        :func:`.held_gravity.field_error`) with each particle's rate (:func:`_near.collect`)."""
        from . import _near  # noqa: PLC0415

        _, gn = self._gn
        ids = tags - 1
        self._frame = _near.body_frame(self.X, self.M)   # X, M: every atom, every rank (the base call)
        _, mt, R = self._frame
        aref = self.G * mt / R**2 if R > 0 else 0.0   # surface_gravity(X, M, G), from the frame
        held = self.acc_all is not None and self.x_rel is not None and self.since > 0 and aref > 0
        none = np.zeros((0, 3))
        cols, rate, se2 = _near.collect(ids, np.ascontiguousarray(acc), np.ascontiguousarray(pot), gn,
                                        self.acc_all if held else none,
                                        self.corr_acc if held and self.corr_acc is not None else none,
                                        held, self.M, self.t_eval, self.ncall, self._rates, aref or 1.0)
        if self.size > 1:
            buf = allgather_by_id(self.comm, tags, cols, np.zeros((self.n, 4)))
            se2 = float(self.comm.allreduce(se2))
            if held:
                rates = allgather_by_id(self.comm, tags, rate[:, None], np.zeros((self.n, 1)))[:, 0]
        else:
            buf = _near.scatter_rows(cols, ids, self.n)
            if held:
                rates = _near.scatter_rows(rate[:, None], ids, self.n)[:, 0]
        self._error = None
        if held:
            # error rate of each particle: its error over the age of its field (calls); a field
            # re-evaluated in this very call (a hot set or partial refresh before a full
            # evaluation was found due) says nothing: its particles keep their last rate (measured
            # 2026-12-15: else the hot set, just refreshed, drops out of the next one, and its
            # error returns at the next full evaluation, 1.0e-3 against a 6e-4 target)
            self._error = float(np.sqrt(se2 / mt) / aref)
            self._rates = rates
        self.acc_all, self.pot_all = np.ascontiguousarray(buf[:, :3]), np.ascontiguousarray(buf[:, 3])
