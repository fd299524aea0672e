"""Particle sets the verification problems are built from (SI units).

Every problem is a 3-D particle set every engine can express: quasi-1-D columns
along x in a thin box periodic in y and z (waves, shocks), or small spheres in an
open domain. Smoothing length h = H_OVER_DX dx on a simple cubic lattice: at
h = dx the SPH gradient of a linear field on that lattice is 2.0 % too large
(wave speeds 2 % fast); at h = 1.3 dx it is 0.65 % small (see the ``kernel``
problem), so the wave and shock problems use h = 1.3 dx.
"""


from __future__ import annotations

import numpy as np

from ..model import Body, ImpactSetup, Material

H_OVER_DX = 1.3
#: lattice sites across the periodic y and z directions: > 2 (2h + skin) / dx for SPH and
#: > 2 (horizon + skin) / dx = 7.2 for PERI (horizon 3 dx), so every engine runs the columns
COLUMN_WIDTH = 8
#: the piston columns (planar shocks: no engine without an EOS runs them) stay at 6
SHOCK_WIDTH = 6


def lattice_sphere(radius: float, dx: float, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Simple cubic lattice sites (spacing dx, through the centre) with |x - c| <= radius."""
    k = int(np.ceil(radius / dx)) + 1
    g = np.arange(-k, k + 1) * dx
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pts = pts[np.linalg.norm(pts, axis=1) <= radius * (1 + 1e-12)]
    return pts + np.asarray(centre, dtype=float)


def column(nx: int, dx: float, width: int = COLUMN_WIDTH) -> tuple[np.ndarray, np.ndarray]:
    """Lattice column of nx x width x width sites at (k + 1/2) dx; returns (positions, layer index)."""
    ix, iy, iz = np.meshgrid(np.arange(nx), np.arange(width), np.arange(width), indexing="ij")
    pos = (np.stack([ix, iy, iz], -1).reshape(-1, 3) + 0.5) * dx
    return pos, ix.reshape(-1)


def make_setup(pos, dx, material: Material, *, velocity=None, h=None, energy=None, body_id=None,
               fixed=None, periodic=(False, False, False), box=None, density=None,
               damage=None) -> ImpactSetup:
    """ImpactSetup of lattice sites ``pos`` (spacing dx, m) at ``density`` (default rho0;
    particle mass density dx^3), one material, SI."""
    n = pos.shape[0]
    h = H_OVER_DX * dx if h is None else h
    rho = material.rho0 if density is None else float(density)
    m = rho * dx**3
    body = Body.from_arrays(pos, m, h, rho, spacing=dx, velocity=velocity, energy=energy,
                            body_id=np.zeros(n, np.int8) if body_id is None else body_id,
                            damage=damage)
    bid = np.asarray(body.body_id)
    mt = float(m * np.sum(bid == 0))
    mp = float(m * np.sum(bid == 1))
    vel = body.velocity
    vimp = vel[bid == 1].mean(0) if mp > 0 else np.zeros(3)
    q = 0.5 * mp * float(vimp @ vimp) / mt if mt > 0 else 0.0
    return ImpactSetup(body=body, materials=(material,), impact_point=np.zeros(3), impact_velocity=vimp,
                       target_mass=mt, projectile_mass=mp, q_J_per_kg=q, fixed_velocity=fixed,
                       periodic=periodic, box=box)


def centre_plane_momentum(snapshots, setup, layer: np.ndarray, nx: int, dx: float,
                          width: int = COLUMN_WIDTH) -> tuple[np.ndarray, np.ndarray, float]:
    """For a column of ``nx`` layers: (times s, x-momentum of the half x >= the centre plane
    kg m/s per snapshot, the column's cross-section m^2). The impulse transmitted across the
    centre plane per area is (P[0] - P) / area, from masses and velocities only."""
    m = np.asarray(setup.body.mass)
    right = layer >= nx // 2
    ts = np.array([s.time for s in snapshots])
    P = np.array([float(np.sum(m[right] * s.velocity[right, 0])) for s in snapshots])
    return ts, P, (width * dx) ** 2


def layer_means(values: np.ndarray, layer: np.ndarray, nx: int) -> np.ndarray:
    cnt = np.bincount(layer, minlength=nx)
    return np.bincount(layer, weights=values, minlength=nx) / np.maximum(cnt, 1)
