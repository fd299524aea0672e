"""``rubblebridge.run.Run``: the public path of the pipeline's scheduler,
:class:`rubblebridge.pipeline.run.Run` (kept for users and plugins)."""

from __future__ import annotations

from .mpi import mpi_comm  # noqa: F401 (re-exported)
from .pipeline.run import STAGES, Run  # noqa: F401 (re-exported)
