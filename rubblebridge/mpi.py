"""MPI detection: the world communicator only when started by mpirun/mpiexec with several
ranks (serial runs never initialise MPI)."""

from __future__ import annotations

import os


def mpi_comm():
    """MPI.COMM_WORLD when started by mpirun/mpiexec with more than one rank, else None
    (mpi4py is imported only then, so serial runs never initialise MPI)."""
    size = 1
    for var in ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS"):
        try:
            size = max(size, int(os.environ.get(var, "1")))
        except ValueError:
            pass
    if size <= 1:
        return None
    try:
        from mpi4py import MPI
    except ImportError:  # pragma: no cover - mpi4py is a dependency
        return None
    comm = MPI.COMM_WORLD
    return comm if comm.Get_size() > 1 else None
