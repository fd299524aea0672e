"""The run archive: one HDF5 (H5MD) file per run, written atomically, checksummed, resumable.

One module per job: :mod:`~rubblebridge.archive.store` (the :class:`Archive`: files,
transactions, stages, verification), :mod:`~rubblebridge.archive.trajectory` (writing the H5MD
trajectory and observables), :mod:`~rubblebridge.archive.trajectory_read` (reading and checking
them), :mod:`~rubblebridge.archive.h5util` (checksums, dataclass serialisation). The layout is
in :mod:`rubblebridge.archive.store`.
"""

from __future__ import annotations

from .h5util import has_hdf5_signature, read_object, write_object  # noqa: F401
from .store import FORMAT, STRUCTURE, Archive, NotAnArchive  # noqa: F401
from .trajectory import POSITION_SCALE, POSITION_UNIT, TRAJECTORY_STAGE  # noqa: F401

Archive.__module__ = __name__   # the public path
NotAnArchive.__module__ = __name__
