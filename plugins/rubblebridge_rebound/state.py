"""The aggregation loop's state: one object that saves itself to, and restores itself from,
a checkpoint (an .npz beside REBOUND's own snapshot of the simulation)."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rubblebridge.pile import SettleMonitor

#: per-segment histories kept in the state (and returned as ``history_*`` profiles)
HISTORY = ("t", "ke", "floor", "vmax", "vbulk", "vinst", "ov")


@dataclass
class AggregationState:
    """Everything the REBOUND loop carries from one segment to the next (mutable).

    SI units. ``ids``: indices (into the pebble set) of the pebbles still integrated;
    ``x_all``/``v_all`` (N,3): state of every pebble in the first frame (escapers keep
    theirs at removal); the simulation runs in a frame moved by ``frame_o`` m +
    ``frame_v`` m/s (t - ``frame_t`` s) from the first frame (re-centred after pebbles
    leave). ``x_prev``/``com_prev``: positions and centre of mass at the start of the
    segment ((0,3) before the first); ``omega``: the pile's rotation rate (rad/s);
    ``k``: segments done; ``archive``: file name of REBOUND's snapshot of this state."""

    fingerprint: str
    ids: np.ndarray
    x_all: np.ndarray
    v_all: np.ndarray
    escaped: np.ndarray
    omega: np.ndarray
    k: int = 0
    frame_o: np.ndarray = field(default_factory=lambda: np.zeros(3))
    frame_v: np.ndarray = field(default_factory=lambda: np.zeros(3))
    frame_t: float = 0.0
    x_prev: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    com_prev: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ov_run: float = 0.0
    n_coll: int = 0
    n_slide: int = 0
    wall: float = 0.0
    archive: str = ""
    monitor: SettleMonitor = field(default_factory=SettleMonitor)
    hist: dict = field(default_factory=lambda: {h: [] for h in HISTORY})

    @classmethod
    def start(cls, fingerprint: str, x0, v0, omega) -> "AggregationState":
        """The state before the first segment: all pebbles integrated at x0 (N,3) m, v0 m/s."""
        n = x0.shape[0]
        return cls(fingerprint=fingerprint, ids=np.arange(n), x_all=x0.copy(), v_all=v0.copy(),
                   escaped=np.zeros(n, dtype=bool), omega=np.asarray(omega, dtype=np.float64).copy())

    def shift(self, t: float) -> np.ndarray:
        """Offset (m) of the simulation frame at time t s from the first frame."""
        return self.frame_o + self.frame_v * (t - self.frame_t)

    def record(self, **values: float) -> None:
        """Append one segment's numbers to the histories (keys of HISTORY)."""
        for h in HISTORY:
            v = float(values[h])
            self.hist[h].append(v if np.isfinite(v) else np.nan)

    # ---------------------------------------------------------------- persistence
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat name -> array mapping of every field (nested monitor and histories prefixed)."""
        out: dict[str, np.ndarray] = {}
        for f in dataclasses.fields(self):
            val = getattr(self, f.name)
            if f.name == "monitor":
                for g in dataclasses.fields(val):
                    v = getattr(val, g.name)
                    out["monitor_" + g.name] = np.asarray(v, dtype=np.float64 if isinstance(v, list) else None)
            elif f.name == "hist":
                out.update({"hist_" + h: np.asarray(val[h], dtype=np.float64) for h in HISTORY})
            else:
                out[f.name] = np.asarray(val)
        return out

    @classmethod
    def from_arrays(cls, z) -> "AggregationState":
        """Inverse of :meth:`to_arrays` (``z``: a mapping such as an open NpzFile)."""
        kw = {}
        for f in dataclasses.fields(cls):
            if f.name == "monitor":
                kw["monitor"] = SettleMonitor(**{
                    g.name: ([float(v) for v in z["monitor_" + g.name]] if g.type == "list"
                             else int(z["monitor_" + g.name])) for g in dataclasses.fields(SettleMonitor)})
            elif f.name == "hist":
                kw["hist"] = {h: [float(v) for v in z["hist_" + h]] for h in HISTORY}
            else:
                kw[f.name] = _restore(z[f.name], f.type)
        return cls(**kw)

    def save(self, path: Path) -> None:
        """Write the state to ``path`` (.npz) atomically (a temporary file, then a rename)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, **self.to_arrays())
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path) -> "AggregationState":
        with np.load(path, allow_pickle=False) as z:
            return cls.from_arrays(z)


def _restore(a: np.ndarray, kind: str):
    if kind == "int":
        return int(a)
    if kind == "float":
        return float(a)
    if kind == "str":
        return str(a)
    return np.array(a, copy=True)
