"""The LAMMPS instance of a run and what every LAMMPS runner (``lammps-smd`` / ``lammps-peri``,
:mod:`.engine`; ``lammps-rubble``, :mod:`.rubble`) does with it.

One :class:`Session` per run: a LAMMPS instance on MPI.COMM_WORLD whose stdout
(MACHDYN prints with printf even with ``-screen none``) is captured at fd level
into ``workdir/lammps.out``; the LAMMPS log goes to ``workdir/log.lammps``. Both
end up in ``SolverResult.log``. Every command goes through :meth:`Session.cmd`,
which turns a LAMMPS error into :class:`SolverError` quoting the command.
Self-gravity enters through ``fix external pf/callback`` (:func:`attach_gravity`); the
per-atom arrays of the ranks are gathered by atom id (:func:`gather_by_tag`) and the snapshots
handed to the sink (:func:`emit_snapshot`).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from rubblebridge.backends import StageContext
from rubblebridge.errors import SolverError
from rubblebridge.model import Snapshot

from . import _mpi, script
from .capture import fd_capture

log = logging.getLogger("rubblebridge.lammps")


class Session:
    """A LAMMPS instance with captured output and SolverError on failure."""

    def __init__(self, workdir: Path):
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.out = self.workdir / "lammps.out"
        self.logfile = self.workdir / "log.lammps"
        self.rank, self.size = _mpi.rank_size()
        lammps = _mpi.lammps_module()
        args = ["-screen", "none", "-log", str(self.logfile), "-nocite"]
        with fd_capture(self.out):
            comm = _mpi.comm()
            self.lmp = lammps.lammps(cmdargs=args, comm=comm) if comm is not None else lammps.lammps(cmdargs=args)
        self.history: list[str] = []

    def cmd(self, c: str) -> None:
        self.history.append(c)
        log.debug("rank %d: %s", self.rank, c[:200])
        try:
            with fd_capture(self.out):
                self.lmp.command(c)
        except Exception as e:  # LAMMPS raises a plain Exception with "ERROR: ..."
            msg = str(e).strip()
            raise SolverError(f"LAMMPS command failed: {c!r}: {msg}") from None

    def cmds(self, cs: list[str]) -> None:
        for c in cs:
            self.cmd(c)

    # -- state -------------------------------------------------------------------------
    def natoms(self) -> int:
        return int(self.lmp.get_natoms())

    def nlocal(self) -> int:
        return int(self.lmp.extract_setting("nlocal"))

    def atom(self, name: str, cols: int = 1) -> np.ndarray:
        a = self.lmp.numpy.extract_atom(name)
        n = self.nlocal()
        if a is None:
            raise SolverError(f"LAMMPS has no per-atom property {name!r}")
        a = np.array(a[:n], copy=True)
        return a.reshape(n, cols) if cols > 1 else a.reshape(n)

    def compute_atom(self, cid: str) -> np.ndarray:
        lammps = _mpi.lammps_module()
        with fd_capture(self.out):
            a = self.lmp.numpy.extract_compute(cid, lammps.LMP_STYLE_ATOM, lammps.LMP_TYPE_VECTOR)
        return np.array(a[: self.nlocal()], copy=True)

    def compute_array(self, cid: str) -> np.ndarray:
        lammps = _mpi.lammps_module()
        with fd_capture(self.out):
            a = self.lmp.numpy.extract_compute(cid, lammps.LMP_STYLE_ATOM, lammps.LMP_TYPE_ARRAY)
        return np.array(a[: self.nlocal()], copy=True)

    def fix_scalar(self, fid: str) -> float:
        lammps = _mpi.lammps_module()
        return float(self.lmp.numpy.extract_fix(fid, lammps.LMP_STYLE_GLOBAL, lammps.LMP_TYPE_SCALAR))

    def step(self) -> int:
        return int(self.lmp.extract_global("ntimestep"))

    def dt(self) -> float:
        return float(self.lmp.extract_global("dt"))

    def thermo(self, key: str) -> float:
        with fd_capture(self.out):
            return float(self.lmp.get_thermo(key))

    def text(self) -> str:
        parts = []
        for p in (self.out, self.logfile):
            if p.exists():
                parts.append(f"===== {p.name} =====\n" + p.read_text(errors="replace"))
        return "\n".join(parts)

    def close(self) -> None:
        try:
            with fd_capture(self.out):
                self.lmp.close()
        except Exception:  # pragma: no cover - closing a failed instance
            pass



def attach_gravity(session: Session, coupler, every: int) -> None:
    """``fix external pf/callback`` calling ``coupler`` every ``every`` steps, its energy counted."""
    session.cmd(f"fix {script.GRAVITY_FIX} all external pf/callback {every} 1")
    session.cmd(f"fix_modify {script.GRAVITY_FIX} energy yes")
    session.lmp.set_fix_external_callback(script.GRAVITY_FIX, coupler, None)


def gather_by_tag(session: Session, arrays: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray] | None:
    """Local per-atom arrays -> full arrays ordered by atom id (rank 0; None elsewhere).

    Adds ``present`` (bool): atoms LAMMPS still has (lost atoms are absent)."""
    tag = session.atom("id").astype(np.int64)
    comm = _mpi.comm()
    if comm is not None and comm.Get_size() > 1:
        parts = comm.gather((tag, arrays), root=0)
        if comm.Get_rank() != 0:
            return None
    else:
        parts = [(tag, arrays)]
    out: dict[str, np.ndarray] = {}
    present = np.zeros(n, bool)
    for t, arrs in parts:
        idx = t - 1
        present[idx] = True
        for k, a in arrs.items():
            if k not in out:
                out[k] = np.zeros((n, *a.shape[1:]), a.dtype)
            out[k][idx] = a
    out["present"] = present
    return out


def emit_snapshot(ctx: StageContext, size: int, rank: int, snap: Snapshot | None) -> None:
    """Hand a snapshot to ctx.snapshot_sink. Under MPI the sink runs on rank 0 only (the
    archive is written once), except a collect-only sink that is safe everywhere — a list's
    ``append`` or a callable with ``all_ranks = True`` — which gets the snapshot on every rank."""
    sink = ctx.snapshot_sink
    if sink is None:
        return
    if size > 1:
        everywhere = isinstance(getattr(sink, "__self__", None), list) or getattr(sink, "all_ranks", False)
        if everywhere:
            snap = _mpi.comm().bcast(snap, root=0)
        elif rank != 0:
            return
    if snap is not None:
        sink(snap)

