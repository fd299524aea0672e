"""The state the reaccumulator carries between segments (:class:`LoopState`: body table,
simulation order, frame, history) and its checkpoint files (an .npz beside REBOUND's binary
snapshot, named by a fingerprint of the hand-off and the options)."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

ARCHIVE = "rebound_reaccumulate.bin"
STATE = "rebound_reaccumulate_state.npz"
HISTORY = ("t_s", "m_lr_fraction", "largest_body_fraction", "n_bodies", "dt_s")


def fingerprint(ho, opts, seed) -> str:
    h = hashlib.sha256()
    for a in (ho.mass_kg, ho.radius_m, ho.position_m, ho.velocity_m_s):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr((ho.target_mass_kg, ho.target_radius_m, ho.t_ff_s)).encode())
    h.update(json.dumps(opts.to_dict(), sort_keys=True, default=str).encode())
    h.update(str(int(seed)).encode())
    return h.hexdigest()


def atomic_savez(path: Path, **arrays) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


class LoopState:
    """The state carried between segments (body table, sim order, frame, history)."""

    def __init__(self, ho, opts):
        n = ho.n
        self.m = ho.mass_kg.astype(float).copy()
        self.r = ho.radius_m.astype(float).copy()
        M = float(self.m.sum())
        com = (self.m[:, None] * ho.position_m).sum(0) / M
        vcom = (self.m[:, None] * ho.velocity_m_s).sum(0) / M
        self.com0, self.vcom0 = com, vcom  # hand-off frame -> its centre-of-mass frame
        self.x = ho.position_m - com
        self.v = ho.velocity_m_s - vcom
        self.status = np.zeros(n, np.int8)  # 0 integrated, 1 escaped, 2 merged into parent
        self.parent = np.arange(n)
        self.ids = np.arange(n)
        self.fo = np.zeros(3)  # simulation frame = centre-of-mass frame shifted by fo + fv (t - ft)
        self.fv = np.zeros(3)
        self.ft = 0.0
        self.hist = {k: [] for k in HISTORY}
        self.k = 0
        self.n_merges = 0
        self.n_steps = 0
        self.wall = 0.0

    def arrays(self) -> dict:
        return {"m": self.m, "r": self.r, "x": self.x, "v": self.v, "status": self.status, "parent": self.parent,
                "ids": self.ids, "fo": self.fo, "fv": self.fv, "ft": np.array(self.ft), "k": np.array(self.k),
                "n_merges": np.array(self.n_merges), "n_steps": np.array(self.n_steps), "wall": np.array(self.wall),
                **{"hist_" + k: np.asarray(v, float) for k, v in self.hist.items()}}

    def restore(self, z) -> None:
        for a in ("m", "r", "x", "v", "fo", "fv"):
            setattr(self, a, z[a].astype(float).copy())
        self.status = z["status"].astype(np.int8).copy()
        self.parent = z["parent"].astype(np.int64).copy()
        self.ids = z["ids"].astype(np.int64).copy()
        self.ft = float(z["ft"])
        self.k, self.n_merges, self.n_steps = int(z["k"]), int(z["n_merges"]), int(z["n_steps"])
        self.wall = float(z["wall"])
        self.hist = {k: list(z["hist_" + k]) for k in HISTORY}

    def shift(self, t: float) -> np.ndarray:
        return self.fo + self.fv * (t - self.ft)
