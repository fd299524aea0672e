"""Load the MPI library and LAMMPS in the order the ``lammps`` wheel needs.

The wheel's ``liblammps.so`` links MPICH's ``libmpi.so.12`` without an rpath, so a
bare ``import lammps`` fails in a plain venv. Importing :mod:`mpi4py` first
(which loads the same MPICH from the venv) makes the symbol available; as a
fallback the library is loaded with ``RTLD_GLOBAL`` from ``sys.prefix/lib``.
Everything here is imported lazily (inside backend methods), never at plugin import.
"""

from __future__ import annotations

import ctypes
import os
import sys
from functools import lru_cache
from pathlib import Path
from types import ModuleType


@lru_cache(maxsize=1)
def mpi():
    """The ``mpi4py.MPI`` module (initialises MPI), or None when mpi4py is missing."""
    try:
        from mpi4py import MPI  # noqa: PLC0415
    except ImportError:
        return None
    return MPI


def _preload_libmpi() -> None:
    for d in (Path(sys.prefix) / "lib", Path(sys.base_prefix) / "lib"):
        lib = d / "libmpi.so.12"
        if lib.exists():
            ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
            return


@lru_cache(maxsize=1)
def lammps_module() -> ModuleType:
    """The ``lammps`` Python package, with MPI loaded first."""
    if mpi() is None:
        _preload_libmpi()
    import lammps  # noqa: PLC0415

    return lammps


def comm():
    """MPI.COMM_WORLD, or None without mpi4py."""
    m = mpi()
    return None if m is None else m.COMM_WORLD


def rank_size() -> tuple[int, int]:
    c = comm()
    return (0, 1) if c is None else (c.Get_rank(), c.Get_size())


def lmp_executable() -> str:
    """Path of the ``lmp`` binary shipped with the wheel (venv bin/), else ``lmp`` on PATH."""
    cand = Path(sys.prefix) / "bin" / "lmp"
    return str(cand) if cand.exists() else "lmp"


def mpirun_executable() -> str:
    cand = Path(sys.prefix) / "bin" / "mpirun"
    return str(cand) if cand.exists() else "mpirun"


def env_for_lmp() -> dict[str, str]:
    """Environment for running ``lmp`` as a subprocess (library path of the venv's MPICH)."""
    env = dict(os.environ)
    lib = str(Path(sys.prefix) / "lib")
    env["LD_LIBRARY_PATH"] = lib + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")
    return env


def stop_reason(ctx, snap) -> str | None:
    """The host's ``ctx.should_stop`` for the snapshot just emitted, decided on rank 0 and
    shared with every rank (collective under MPI)."""
    if ctx.should_stop is None:
        return None
    c = comm()
    rank = 0 if c is None else c.Get_rank()
    why = ctx.should_stop(snap if rank == 0 else None) if rank == 0 else None
    if c is not None and c.Get_size() > 1:
        why = c.bcast(why, root=0)
    return why
