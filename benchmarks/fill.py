"""Benchmark: ``lattice`` filler on ~1e6 lattice sites with porosity calibration.

Target (issue 3): <= 5 s on 2 cores for 1e6 sites in pebbles, calibration included.
Peer measured in the same run: the same site -> pebble ownership done with
scipy cKDTree queries (pebbles bucketed by radius, k-nearest within the bucket's
largest radius; workers = 2), checked to give identical owners.

Target: an Itokawa-like sphere R = 164 m; pebbles from the power law alpha = 2.5,
R in [6.86, 32.8] m placed at random (overlapping) until the void fraction is
~0.15; phi_b = 0.30, solid-inside profile.

    NUMBA_NUM_THREADS=2 python benchmarks/fill.py [--sites 1e6]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def make_pile(R: float, void: float, rng: np.random.Generator):
    from rubblebridge.model import GRAZING, INSIDE, Excised
    from rubblebridge.pebbles import sample_radii
    from rubblebridge.shapes import Shape

    V = 4 / 3 * np.pi * R**3
    r = sample_radii(200_000, 2.5, 6.86, 32.8, rng)
    vol = np.cumsum(4 / 3 * np.pi * r**3)
    # Boolean model: void = exp(-n v / V_region), region = ball of radius R + r_max
    Vreg = 4 / 3 * np.pi * (R + 32.8) ** 3
    n = int(np.searchsorted(vol, -np.log(void) * Vreg))
    r = r[:n]
    c = rng.uniform(-1, 1, (3 * n, 3))
    c = c[np.linalg.norm(c, axis=1) < 1][:n] * (R + 32.8)
    keep = np.linalg.norm(c, axis=1) - r < R
    c, r = c[keep], r[keep]
    st = np.where(np.linalg.norm(c, axis=1) + r <= R, INSIDE, GRAZING).astype(np.int8)
    v = 4 / 3 * np.pi * r**3
    shape = Shape.sphere(R)
    return Excised(shape=shape, position=c, radius=r, status=st, inside_volume=v, equivalent_radius=r,
                   pebble_id=np.arange(len(r), dtype=np.int32)), V


def ckdtree_owner(points: np.ndarray, centres: np.ndarray, radii: np.ndarray, workers: int = 2):
    """Peer: min |x - X_i| / R_i <= 1 over pebbles, by cKDTree queries per radius bucket."""
    from scipy.spatial import cKDTree

    best = np.full(len(points), np.inf)
    owner = np.full(len(points), -1, np.int64)
    lo = radii.min()
    bucket = np.floor(np.log2(radii / lo)).astype(int)
    for b in np.unique(bucket):
        idx = np.flatnonzero(bucket == b)
        tree = cKDTree(centres[idx])
        rmax = radii[idx].max()
        todo = np.arange(len(points))
        k = 8
        while len(todo):
            kk = min(k, len(idx))
            d, j = tree.query(points[todo], k=kk, distance_upper_bound=rmax, workers=workers)
            d = d.reshape(len(todo), kk)
            j = j.reshape(len(todo), kk)
            ok = np.isfinite(d)
            jj = np.where(ok, j, 0)
            ratio = np.where(ok, d / radii[idx][jj], np.inf)
            ratio[ratio > 1] = np.inf
            m = ratio.argmin(1)
            rm = ratio[np.arange(len(todo)), m]
            better = rm < best[todo]
            best[todo[better]] = rm[better]
            owner[todo[better]] = idx[jj[np.arange(len(todo)), m]][better]
            full = ok[:, -1] if kk < len(idx) else np.zeros(len(todo), bool)  # may have missed some
            todo = todo[full]
            k *= 2
    return owner, best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sites", type=float, default=1e6, help="lattice sites inside the pebbles and the shape")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    from rubblebridge.backends import StageContext
    from rubblebridge.lattice import LatticeGrid
    from rubblebridge.model import OLIVINE
    from rubblebridge_lattice import RNG_STREAM, LatticeOptions
    from rubblebridge_lattice._fill import fill_lattice

    rng = np.random.default_rng(args.seed)
    R, void = 164.0, 0.15
    ex, V = make_pile(R, void, rng)
    dx = (V * (1 - void) / args.sites) ** (1 / 3)
    opts = LatticeOptions(dx=dx, bulk_porosity=0.30)
    ctx = StageContext(workdir=".", seed=args.seed, progress=False)

    # JIT warm-up (not counted): a coarse fill of the same pile
    fill_lattice(ex, OLIVINE, LatticeOptions(dx=8 * dx, bulk_porosity=0.30), ctx.rng(RNG_STREAM))

    tm: dict = {}
    t0 = time.perf_counter()
    body = fill_lattice(ex, OLIVINE, opts, ctx.rng(RNG_STREAM), timings=tm)
    t_fill = time.perf_counter() - t0
    s = body.summary

    # peer: cKDTree ownership of the same sites (lattice sites inside the shape)
    grid = LatticeGrid.covering(*ex.shape.bounds, dx, "cubic")
    pts = grid.positions()
    inside = ex.shape.contains(pts)
    pts = pts[inside]
    from rubblebridge_lattice._kernel import assign_sites

    _, own_kernel, _ = assign_sites(np.asarray(ex.position), np.asarray(ex.radius), opts.h, grid.i0, grid.j0,
                                    grid.k0, grid.ni, grid.nj, grid.nk, dx, dx, dx, False)
    own_kernel = own_kernel.reshape(-1)[inside]
    t1 = time.perf_counter()
    owner, _ = ckdtree_owner(pts, np.asarray(ex.position), np.asarray(ex.radius))
    t_peer = time.perf_counter() - t1
    n_peer = int(np.count_nonzero(owner >= 0))
    same = bool(np.array_equal(owner, own_kernel))

    print(f"machine load (uptime): {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}, "
          f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', 'unset')}")
    print(f"pebbles: {ex.n} (R {ex.radius.min():.2f}-{ex.radius.max():.2f} m), sphere R = {R} m, "
          f"dx = {dx:.4f} m")
    print(f"lattice sites in pebbles and shape: {s['n_sites']} (box {grid.size}); "
          f"particles {s['n_particles']}")
    print(f"bulk porosity {s['bulk_porosity']:.6f} (requested 0.30, error {s['calibration_error']:+.2e}), "
          f"k = {s['k']:.5f}, lattice void fraction {s['void_fraction_lattice']:.4f}, "
          f"contact particles {s['n_contact_particles']}")
    print("fill breakdown (s): " + ", ".join(f"{k} {v:.3f}" for k, v in tm.items()))
    print(f"FILL TOTAL: {t_fill:.3f} s for {s['n_sites'] / 1e6:.3f}e6 sites (target <= 5 s) -> "
          f"{'PASS' if t_fill <= 5.0 else 'FAIL'}")
    print(f"peer cKDTree ownership only (workers=2): {t_peer:.3f} s, owners found {n_peer} "
          f"(lattice kernel: {s['n_sites']}); owners {'IDENTICAL' if same else 'DIFFER'}")
    print(f"ratio peer ownership / lattice ownership (assign + inside): "
          f"{t_peer / (tm['assign_s'] + tm['inside_s']):.1f}x; peer / whole fill: {t_peer / t_fill:.2f}x")


if __name__ == "__main__":
    main()
