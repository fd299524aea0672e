"""Far-field ejecta: isolated, unbound particles far from the body leave LAMMPS and fly on
ballistically, so the engine's domain stops growing with the fastest ejecta.

LAMMPS bins its whole (shrink-wrapped) box for the neighbour lists and the atom sort: one
particle of the projectile flying off at 1 km/s makes a box of kilometres, ~1e9 bins of ~1.7 m,
gigabytes of memory and minutes per snapshot (measured, issue 27: the quickstart run on to 2.7 s
reached 5.4 GB resident, LAMMPS's own count 2.4 GB, and a snapshot every 15 s where the first
0.3 s ran at 1.5 s each). At each snapshot a particle is taken out (``delete_atoms``, ids kept)
when it is

- farther than ``far_field`` volume-equivalent target radii from the centre of mass of the
  particles still in LAMMPS,
- isolated: no other particle within the kernel support 2 h_max (it interacts with nothing),
- outbound and unbound: moving away from that centre faster than the escape speed
  sqrt(2 G M / r) there.

From then on it moves on a straight line with its last velocity, its material state frozen
(its snapshot rows: x0 + v0 (t - t0)). What this neglects: the body's gravity on it (a velocity
change below v_esc^2 / v, e.g. 0.5 mm/s for 1 km/s ejecta of a 20 m body) and its gravity on the
body (one particle at > far_field radii). Every removal is written into the restart state, so a
resumed run is bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from rubblebridge.constants import G_SI

__all__ = ["FarField"]


class FarField:
    """The particles that left LAMMPS: ids (0-based), time of leaving, state then."""

    def __init__(self, n: int, r_far_m: float, support_m: float, G: float = G_SI):
        self.n, self.r_far, self.support, self.G = n, float(r_far_m), float(support_m), float(G)
        self.gone = np.zeros(n, bool)
        self.t0 = np.zeros(n)
        self.x0 = np.zeros((n, 3))
        self.v0 = np.zeros((n, 3))
        self.st: np.ndarray | None = None   # (n, k) frozen per-atom state columns

    @property
    def count(self) -> int:
        return int(self.gone.sum())

    def choose(self, t: float, pos: np.ndarray, vel: np.ndarray, mass: np.ndarray, present: np.ndarray) -> np.ndarray:
        """0-based ids of the present particles to take out now (see the module docstring)."""
        if self.r_far <= 0 or present.sum() < 2:
            return np.zeros(0, np.int64)
        idx = np.flatnonzero(present)
        x, v, m = pos[idx], vel[idx], mass[idx]
        mt = float(m.sum())
        c = (m[:, None] * x).sum(0) / mt
        vc = (m[:, None] * v).sum(0) / mt
        d = x - c
        r = np.sqrt(np.einsum("ij,ij->i", d, d))
        far = np.flatnonzero(r > self.r_far)
        if far.size == 0:
            return np.zeros(0, np.int64)
        du = v[far] - vc
        outward = np.einsum("ij,ij->i", d[far], du) > 0
        unbound = np.einsum("ij,ij->i", du, du) > 2.0 * self.G * mt / r[far]
        cand = far[outward & unbound]
        if cand.size == 0:
            return np.zeros(0, np.int64)
        dist, _ = cKDTree(x).query(x[cand], k=2)
        alone = dist[:, 1] > self.support
        return idx[cand[alone]]

    def take(self, ids: np.ndarray, t: float, pos: np.ndarray, vel: np.ndarray, st: np.ndarray) -> None:
        if self.st is None:
            self.st = np.zeros((self.n, st.shape[1]))
        self.gone[ids] = True
        self.t0[ids] = t
        self.x0[ids] = pos[ids]
        self.v0[ids] = vel[ids]
        self.st[ids] = st[ids]

    def fill(self, t: float, pos: np.ndarray, vel: np.ndarray, st: np.ndarray, present: np.ndarray) -> None:
        """The rows of the particles that left, at time t (in place)."""
        g = self.gone & ~present
        if not g.any():
            return
        pos[g] = self.x0[g] + self.v0[g] * (t - self.t0[g])[:, None]
        vel[g] = self.v0[g]
        st[g] = self.st[g]

    # -- restart state (JSON: floats round-trip exactly) -------------------------------
    def to_json(self) -> dict:
        ids = np.flatnonzero(self.gone)
        if ids.size == 0:
            return {}
        return {"ids": ids.tolist(), "t0": self.t0[ids].tolist(), "x0": self.x0[ids].tolist(),
                "v0": self.v0[ids].tolist(), "st": self.st[ids].tolist()}

    def load(self, state: dict) -> None:
        if not state:
            return
        ids = np.asarray(state["ids"], np.int64)
        st = np.asarray(state["st"], float)
        if self.st is None:
            self.st = np.zeros((self.n, st.shape[1]))
        self.gone[ids] = True
        self.t0[ids] = state["t0"]
        self.x0[ids] = state["x0"]
        self.v0[ids] = state["v0"]
        self.st[ids] = st
