"""Displacement from the initial positions, slices, and crack-like bands (MODEL.md §10).

A *band* is a connected set (link length as for fragments, in units of the
lattice spacing, on the initial positions, so it maps onto the body's structure) of non-eroded particles whose
displacement lies in [d_lo, d_hi): material that moved more than its
surroundings without being thrown out, as along cracks between pebbles. Its
*length* is the extent along its principal axis (largest eigenvector of the
position covariance); *max_extent* the largest bounding-box side. SI units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fragments import DEFAULT_LINK_FACTOR, find_fragments


def displacement(initial_position: np.ndarray, final_position: np.ndarray) -> np.ndarray:
    """|x_final - x_initial| per particle (N,) m."""
    return np.linalg.norm(np.asarray(final_position, float) - np.asarray(initial_position, float), axis=1)


def slice_mask(position: np.ndarray, centre: np.ndarray, axis: int, half_width: float) -> np.ndarray:
    """Particles within ``half_width`` (m) of the plane through ``centre`` normal to ``axis`` (0,1,2)."""
    return np.abs(np.asarray(position, float)[:, axis] - float(np.asarray(centre)[axis])) <= half_width


@dataclass(frozen=True)
class Bands:
    """band_id (N,) int (-1 = none, 0 = largest band); per band (B,): n_particles, length_m
    (principal-axis extent), width_m (second axis extent), max_extent_m (largest bounding-box
    side), contact_fraction (share of its particles flagged FLAG_CONTACT)."""

    band_id: np.ndarray
    n_particles: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    max_extent_m: np.ndarray
    contact_fraction: np.ndarray

    @property
    def n(self) -> int:
        return int(self.n_particles.shape[0])


def _extent(p: np.ndarray) -> tuple[float, float, float]:
    box = float(np.ptp(p, axis=0).max()) if len(p) else 0.0
    if len(p) < 2:
        return 0.0, 0.0, box
    q = p - p.mean(0)
    w, vec = np.linalg.eigh(q.T @ q)
    proj = q @ vec[:, ::-1]
    return float(np.ptp(proj[:, 0])), float(np.ptp(proj[:, 1])), box


def find_bands(initial_position: np.ndarray, h: np.ndarray, mass: np.ndarray, disp: np.ndarray,
               d_lo: float, d_hi: float, *, include: np.ndarray | None = None, contact: np.ndarray | None = None,
               link_length_factor: float = DEFAULT_LINK_FACTOR, min_particles: int = 10) -> Bands:
    """Bands of particles with d_lo <= displacement < d_hi (m) of at least ``min_particles``."""
    n = disp.shape[0]
    sel = (disp >= d_lo) & (disp < d_hi)
    if include is not None:
        sel &= include
    lab = find_fragments(initial_position, h, mass, sel, link_length_factor=link_length_factor)
    counts = np.bincount(lab[lab >= 0], minlength=int(lab.max()) + 1 if (lab >= 0).any() else 0)
    # re-rank by particle count, drop small ones
    keep = np.flatnonzero(counts >= min_particles)
    keep = keep[np.argsort(-counts[keep], kind="stable")]
    remap = np.full(counts.size + 1, -1, np.int64)
    remap[keep] = np.arange(keep.size)
    band = np.where(lab >= 0, remap[np.where(lab >= 0, lab, counts.size)], -1)
    x = np.asarray(initial_position, float)
    cflag = np.zeros(n, bool) if contact is None else np.asarray(contact, bool)
    order = np.argsort(band, kind="stable")
    bounds = np.searchsorted(band[order], np.arange(keep.size + 1))
    L, W, E, C = (np.zeros(keep.size) for _ in range(4))
    for b in range(keep.size):
        members = order[bounds[b]:bounds[b + 1]]
        L[b], W[b], E[b] = _extent(x[members])
        C[b] = cflag[members].mean() if members.size else 0.0
    return Bands(band, counts[keep] if keep.size else np.zeros(0, np.int64), L, W, E, C)
