"""Fragment finder speed: 1e6 particles in <= 3 s (issue 7).

Body: a 100^3 simple-cubic lattice (dx = h = 1 m) with a fully damaged
hemispherical crater and a fully damaged plane, so it breaks into pieces.
Timed: ``find_fragments`` (cKDTree pairs + csgraph components) plus
``fragment_table``, on the exact lattice and on a lattice jittered by
sigma = 0.03 dx (a final-state-like disorder), at the default link length
1.2 dx and at 1.5 dx.

Peer, measured in the same run: ``scipy.ndimage.label`` (6-connectivity) on
the occupancy grid, the exact answer for the unjittered lattice at any link
length in [1, sqrt 2) dx (a grid method a particle code cannot use in general).
The fragment sizes must agree there; the ratio ours / peer is printed.

Bridging bonds (:func:`initial_bonds`), on a porous body: the same lattice with
a random vacancy fraction ``--vacancy`` (0.42 leaves ~0.5 % of the sites with
no face neighbour, as the rubble fill's porous rims do), the same damage, jitter
0.03 dx. Timed against the contacts-only linking in the same run: standalone
(bonds + labelling vs labelling) and as :func:`analyse` spends it (before: the
final labelling plus one of the t = 0 body for n_fragments_initial; now: the
bonds, which give n_fragments_initial, plus the final labelling), interleaved.

    python benchmarks/fragments.py [--n-side 100] [--vacancy 0.42]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy import ndimage

from rubblebridge.analysis.fragments import find_fragments, fragment_table, initial_bonds


def body(n_side: int, jitter: float, rng: np.random.Generator):
    g = np.arange(n_side, dtype=float)
    idx = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    c = n_side / 2
    crater = np.linalg.norm(idx - [c, c, n_side - 1], axis=1) < 0.3 * n_side
    plane = idx[:, 0] == np.floor(c)
    damage = np.where(crater | plane, 1.0, 0.0)
    x = idx + rng.normal(0.0, jitter, idx.shape) if jitter else idx
    return x, damage, idx.astype(int)


def timed(fn, repeat: int = 3):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-side", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--vacancy", type=float, default=0.42)
    a = ap.parse_args()
    n_side = a.n_side
    rng = np.random.default_rng(0)
    N = n_side**3
    print(f"fragments benchmark: N = {N:,} particles, cores = {os.cpu_count()}, load = {os.getloadavg()}")
    find_fragments(*body(10, 0.0, rng)[:1], 1.0, 1.0)  # warm-up (imports, first calls)

    x0, damage, ijk = body(n_side, 0.0, rng)
    ok = damage < 1.0
    grid = np.zeros((n_side,) * 3, bool)
    grid[tuple(ijk[ok].T)] = True
    t_peer, (peer_lab, n_peer) = timed(lambda: ndimage.label(grid), a.repeat)
    m = np.ones(N)
    zeros3 = np.zeros((N, 3))

    def ours(x, f):
        lab = find_fragments(x, 1.0, m, ok, link_length_factor=f)
        tab = fragment_table(lab, x, zeros3, m, np.full(N, -1), np.zeros(N, np.int8), damage)
        return lab, tab

    t0, (lab0, tab0) = timed(lambda: ours(x0, 1.2), a.repeat)
    assert tab0.n == n_peer, (tab0.n, n_peer)
    sizes_peer = np.sort(np.bincount(peer_lab[peer_lab > 0])[1:])[::-1]
    assert np.array_equal(tab0.n_particles, sizes_peer), "fragment sizes differ from ndimage.label"
    print(f"peer scipy.ndimage.label (grid): {t_peer:.3f} s, {n_peer} fragments")
    print(f"ours, exact lattice, 1.2 dx    : {t0:.3f} s, {tab0.n} fragments (same as the peer), "
          f"ratio ours/peer = {t0 / t_peer:.1f}")
    xj, _, _ = body(n_side, 0.03, rng)
    worst = t0
    for f in (1.2, 1.5):
        t, (_, tab) = timed(lambda: ours(xj, f), a.repeat)
        worst = max(worst, t)
        print(f"ours, jitter 0.03 dx, {f:.1f} dx  : {t:.3f} s, {tab.n} fragments, "
              f"M_lr/M_intact = {tab.mass_kg[0] / ok.sum():.4f}, ratio ours/peer = {t / t_peer:.1f}")
    print(f"target: <= 3 s for 1e6 particles -> worst {worst:.2f} s: {'PASS' if worst <= 3.0 else 'FAIL'}")
    bridging_bonds(x0, xj, ok, m, a.vacancy, a.repeat)


def bridging_bonds(x0: np.ndarray, xj: np.ndarray, ok: np.ndarray, m: np.ndarray, vacancy: float,
                   repeat: int) -> None:
    """Contacts only vs contacts + bridging bonds on a porous body (module docstring)."""
    keep = np.random.default_rng(1).random(len(x0)) >= vacancy
    y0, y, okp, mp = x0[keep], xj[keep], ok[keep], m[keep]
    t_old = t_b = t_new = t_t0 = np.inf
    for _ in range(repeat):  # interleaved, best of each (a shared machine's load drifts)
        t_old = min(t_old, timed(lambda: find_fragments(y, 1.0, mp, okp, link_length_factor=1.2), 1)[0])
        t_t0 = min(t_t0, timed(lambda: find_fragments(y0, 1.0, mp, link_length_factor=1.2), 1)[0])
        t, bonds = timed(lambda: initial_bonds(y0, 1.0, link_length_factor=1.2), 1)
        t_b = min(t_b, t)
        t_new = min(t_new, timed(lambda: find_fragments(y, 1.0, mp, okp, link_length_factor=1.2, bonds=bonds), 1)[0])
    lab_old = find_fragments(y, 1.0, mp, okp, link_length_factor=1.2)
    lab_new = find_fragments(y, 1.0, mp, okp, link_length_factor=1.2, bonds=bonds)
    print(f"porous body: {len(y0):,} particles (vacancy {vacancy}); t = 0: {bonds.n_contact_components} contact "
          f"components -> {bonds.n_components} with {bonds.n} bridging bonds ({t_b:.3f} s)")
    print(f"  final state, contacts only     : {t_old:.3f} s, {lab_old.max() + 1} fragments, "
          f"M_lr/M_intact = {np.bincount(lab_old[lab_old >= 0]).max() / okp.sum():.4f}")
    print(f"  final state, + bridging bonds  : {t_new:.3f} s, {lab_new.max() + 1} fragments, "
          f"M_lr/M_intact = {np.bincount(lab_new[lab_new >= 0]).max() / okp.sum():.4f}")
    print(f"  t = 0 body, contacts only      : {t_t0:.3f} s (what analyse spent on n_fragments_initial before)")
    print(f"  ratio new/old standalone (bonds + labelling vs labelling) = {(t_b + t_new) / t_old:.2f}; as analyse "
          f"spends it (bonds + labelling vs t = 0 + final labelling) = {(t_b + t_new) / (t_t0 + t_old):.2f}")


if __name__ == "__main__":
    main()
