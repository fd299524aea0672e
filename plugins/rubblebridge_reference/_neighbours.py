"""The reference solver's neighbour pairs (cKDTree; minimum image on periodic axes)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree


class Neighbours:
    """Pair list i < j of active particles within 2 h_ij + skin, with scatter matrices."""

    def __init__(self, dim: int, periodic: np.ndarray, lo: np.ndarray, length: np.ndarray, skin: float):
        self.dim, self.periodic, self.lo, self.length, self.skin = dim, periodic, lo, length, skin
        self.n_builds = 0

    def build(self, x: np.ndarray, active: np.ndarray, h: np.ndarray) -> None:
        n = x.shape[0]
        idx = np.flatnonzero(active)
        pts = x[idx, :self.dim] - self.lo[:self.dim]
        box = np.where(self.periodic[:self.dim], self.length[:self.dim], 0.0)
        if np.any(box > 0):
            pts = np.where(box > 0, np.mod(pts, np.where(box > 0, box, 1.0)), pts)
            pts = np.where((box > 0) & (pts >= box), 0.0, pts)  # mod can round up to L
        rmax = 2.0 * float(h[idx].max()) + self.skin if idx.size else 0.0
        if idx.size > 1:
            tree = cKDTree(pts, boxsize=box if np.any(box > 0) else None)
            pr = tree.query_pairs(rmax, output_type="ndarray")
        else:
            pr = np.zeros((0, 2), dtype=np.intp)
        i, j = idx[pr[:, 0]], idx[pr[:, 1]]
        hij = 0.5 * (h[i] + h[j])
        if i.size:  # keep pairs within their own support + skin
            dx = self.separation(x, i, j)
            keep = np.einsum("pk,pk->p", dx, dx) < (2.0 * hij + self.skin) ** 2
            i, j, hij = i[keep], j[keep], hij[keep]
        self.i, self.j, self.hij = i, j, hij
        npair = i.size
        cols = np.arange(npair)
        ones = np.ones(npair)
        self.Si = sp.csr_matrix((ones, (i, cols)), shape=(n, npair))
        self.Sj = sp.csr_matrix((ones, (j, cols)), shape=(n, npair))
        self.x_ref = x.copy()
        self.n_builds += 1

    def separation(self, x: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """x_i - x_j with the minimum image on periodic axes; zero beyond dim."""
        dx = x[i] - x[j]
        if self.dim < 3:
            dx[:, self.dim:] = 0.0
        for k in np.flatnonzero(self.periodic[:self.dim]):
            L = self.length[k]
            dx[:, k] -= L * np.round(dx[:, k] / L)
        return dx

    def moved(self, x: np.ndarray, active: np.ndarray) -> float:
        """Largest displacement of an active particle since the build (m)."""
        d = x - self.x_ref
        for k in np.flatnonzero(self.periodic):
            L = self.length[k]
            d[:, k] -= L * np.round(d[:, k] / L)
        if self.dim < 3:
            d[:, self.dim:] = 0.0
        d2 = np.einsum("ik,ik->i", d, d)[active]
        return float(np.sqrt(d2.max())) if d2.size else 0.0
