"""The reference solver's resume checkpoints: the whole state (deviatoric stress and strain
history are not in the archive's snapshots), the rates, the time series and the counters, one
.npz per checkpointed snapshot in the run's workdir (the two newest kept).

:class:`Checkpoints` is a base of :class:`~._solver.ReferenceRun` (``ctx``, ``n``, ``h``, ``nb``,
``series``, ``e_ext``, ``e0``, ``e_scale`` and the wall-time counters come from it).
"""

from __future__ import annotations

import os
import time as _time
from pathlib import Path

import numpy as np

from rubblebridge.errors import SolverError
from rubblebridge.model import Snapshot

from ._state import SERIES, Rates, State

CHECKPOINT_PREFIX = "reference-checkpoint-"


class Checkpoints:
    """Writing and reading the checkpoints of a :class:`~._solver.ReferenceRun` (module docstring)."""

    def checkpoint(self, st: State, rt: Rates, step: int, t: float, k_out: int) -> None:
        wd = Path(self.ctx.workdir)
        wd.mkdir(parents=True, exist_ok=True)
        path = wd / f"{CHECKPOINT_PREFIX}{step:010d}.npz"
        tmp = path.with_suffix(".tmp")
        arrays = {f"state_{k}": getattr(st, k) for k in State.KEYS}
        arrays.update({f"rates_{k}": getattr(rt, k) for k in Rates.KEYS
                       if getattr(rt, k) is not None})
        arrays.update({f"series_{k}": np.array(v) for k, v in self.series.items()})
        arrays.update(step=step, t=t, k_out=k_out, e_ext=self.e_ext, e0=self.e0, e_scale=self.e_scale,
                      n=self.n, n_builds=self.nb.n_builds,  # counters continue on resume
                      wall_s=self._wall_before + _time.perf_counter() - self._wall0)
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
        old = sorted(wd.glob(f"{CHECKPOINT_PREFIX}*.npz"))[:-2]  # keep the two newest
        for f in old:
            f.unlink(missing_ok=True)

    def restore(self, snap: Snapshot):
        path = Path(self.ctx.workdir) / f"{CHECKPOINT_PREFIX}{snap.step:010d}.npz"
        if not path.exists():
            raise SolverError(f"reference: cannot resume at step {snap.step}: no checkpoint {path} "
                              "(deviatoric stress and strain history are not in the snapshot)", step=snap.step)
        with np.load(path) as z:
            if int(z["n"]) != self.n:
                raise SolverError(f"reference: checkpoint {path} holds {int(z['n'])} particles, setup {self.n}")
            st = State(*(z[f"state_{k}"].copy() for k in State.KEYS))
            rt = Rates(**{k: (z[f"rates_{k}"].copy() if f"rates_{k}" in z else None) for k in Rates.KEYS})
            self.series = {k: list(z[f"series_{k}"]) for k in SERIES}
            self.e_ext, self.e0, self.e_scale = float(z["e_ext"]), float(z["e0"]), float(z["e_scale"])
            step, t, k_out = int(z["step"]), float(z["t"]), int(z["k_out"])
            self._builds_before = int(z["n_builds"]) if "n_builds" in z else None
            self._wall_before = float(z["wall_s"]) if "wall_s" in z else 0.0
        scale = float(np.abs(st.x).max()) + float(self.h.max())
        if not np.allclose(st.x, snap.position, rtol=0, atol=1e-6 * scale) or not np.isclose(t, snap.time):
            raise SolverError(f"reference: checkpoint {path} does not match the archive's snapshot at step "
                              f"{snap.step}", step=snap.step)
        return st, rt, step, t, k_out
