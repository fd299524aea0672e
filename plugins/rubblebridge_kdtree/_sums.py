"""The force/potential sums over the interaction lists of :mod:`._interact` (numba): from
stored lists, fused with the walk (leaf by leaf, nothing stored), and the direct terms of
the particles summed outside the tree.

G = 1 here; the caller scales. Sign conventions: acceleration of particle i is
sum_j m_j (x_j - x_i) / (|x_ij|^2 + zeta)^(3/2); potential -sum_j m_j / sqrt(|x_ij|^2 + zeta).
A particle-cell (PC) term with d = x_cm - x_i, r^2 = |d|^2 + zeta:
  a   += M d / r^3 - Q d / r^5 + (5/2) (d.Q.d) d / r^7
  phi -= M / r + (1/2) (d.Q.d) / r^5
(Q traceless, about the centre of mass; quadrupole terms dropped when disabled).

Threads take the groups of leaves as the walks do (:mod:`._interact`); every particle's sums
run in a fixed order, so results do not depend on the thread count.

The kernels here call the walks of :mod:`._interact`: numba's cache (``cache=True``) checks
only the source file of the function it compiled, so after editing ``_interact.py`` remove the
cached ``_sums.*.nbi`` / ``.nbc`` files of ``__pycache__`` (or touch this file).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

from ._interact import _active_groups, _layout, _phase1, _walk_buffers, walk_leaf


@numba.njit(cache=True, inline="always", fastmath=True, error_model="numpy")
def _rsqrt(r2):  # pragma: no cover - compiled
    """1/sqrt(r2) (0 for r2 <= 1e-36, coincident points): single-precision
    estimate and one Newton step, relative error ~1e-14 (positions are scaled
    to O(1) by the caller). No inf/NaN is ever formed (fastmath-safe)."""
    ok = r2 > 1e-36
    r2s = r2 if ok else 1.0
    r0 = np.float64(np.float32(1.0) / np.sqrt(np.float32(r2s)))
    r = r0 * (1.5 - 0.5 * r2s * r0 * r0)
    return r if ok else 0.0


@numba.njit(cache=True, inline="always", fastmath=True, error_model="numpy")
def _stage(o0, o1, o2, pp, npp, pc, npc, P, ms, lo, hi, node, sx, sy, sz, sm, cb):  # pragma: no cover - compiled
    """The sources of one leaf in single precision, relative to its first particle (o0, o1, o2;
    the offsets of accepted cells are >= R_open, so relative rounding ~1e-7): the particles of
    the PP leaves into sx, sy, sz, sm (returns their count), the PC cells (mass, centre of mass,
    quadrupole) into the rows of cb."""
    ns = 0
    for u in range(npp):
        L = pp[u]
        for s in range(lo[L], hi[L]):
            sx[ns] = np.float32(P[0, s] - o0)
            sy[ns] = np.float32(P[1, s] - o1)
            sz[ns] = np.float32(P[2, s] - o2)
            sm[ns] = np.float32(ms[s])
            ns += 1
    for u in range(npc):
        B = pc[u]
        cb[0, u] = np.float32(node[B, 0])
        cb[1, u] = np.float32(node[B, 1] - o0)
        cb[2, u] = np.float32(node[B, 2] - o1)
        cb[3, u] = np.float32(node[B, 3] - o2)
        for f in range(4, 10):
            cb[f, u] = np.float32(node[B, f])
    return ns


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def eval_leaf(a, b, pp, npp, pc, npc, P, ms, lo, hi, node, zeta, quad,
              sx, sy, sz, sm, cb, idx, acc, pot, pm):  # pragma: no cover - compiled
    """Accelerations and potentials of the particles [a, b) of one leaf with pm set (the
    targets, by tree slot) from its lists; writes acc[idx[s]], pot[idx[s]] (original order).
    A particle's sums do not depend on which others are evaluated."""
    o0 = P[0, a]
    o1 = P[1, a]
    o2 = P[2, a]
    ns = _stage(o0, o1, o2, pp, npp, pc, npc, P, ms, lo, hi, node, sx, sy, sz, sm, cb)
    cM = cb[0]
    cx = cb[1]
    cy = cb[2]
    cz = cb[3]
    qxx = cb[4]
    qyy = cb[5]
    qzz = cb[6]
    qxy = cb[7]
    qxz = cb[8]
    qyz = cb[9]
    z32 = np.float32(zeta)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    tiny = np.float32(1e-36)
    half = np.float32(0.5)
    c25 = np.float32(2.5)
    for i in range(a, b):
        if not pm[i]:
            continue
        xi = P[0, i]
        yi = P[1, i]
        zi = P[2, i]
        ax = 0.0
        ay = 0.0
        az = 0.0
        p = 0.0
        # particle-particle: own leaf
        for j in range(a, b):
            if j == i:
                continue
            dx = P[0, j] - xi
            dy = P[1, j] - yi
            dz = P[2, j] - zi
            r2 = dx * dx + dy * dy + dz * dz + zeta
            rinv = _rsqrt(r2)
            mr = ms[j] * rinv
            mr3 = mr * rinv * rinv
            ax += mr3 * dx
            ay += mr3 * dy
            az += mr3 * dz
            p -= mr
        fx = np.float32(xi - o0)
        fy = np.float32(yi - o1)
        fz = np.float32(zi - o2)
        bx = np.float32(0.0)
        by = np.float32(0.0)
        bz = np.float32(0.0)
        bp = np.float32(0.0)
        # particle-particle with the other leaves (single precision)
        for j in range(ns):
            dx = sx[j] - fx
            dy = sy[j] - fy
            dz = sz[j] - fz
            r2 = dx * dx + dy * dy + dz * dz + z32
            ok = r2 > tiny
            rinv = one / np.sqrt(r2 if ok else one)
            rinv = rinv if ok else zero
            mr = sm[j] * rinv
            mr3 = mr * rinv * rinv
            bx += mr3 * dx
            by += mr3 * dy
            bz += mr3 * dz
            bp -= mr
        if quad:
            for u in range(npc):
                dx = cx[u] - fx
                dy = cy[u] - fy
                dz = cz[u] - fz
                r2 = dx * dx + dy * dy + dz * dz + z32
                rinv = one / np.sqrt(r2)
                rinv2 = rinv * rinv
                mr = cM[u] * rinv
                qdx = qxx[u] * dx + qxy[u] * dy + qxz[u] * dz
                qdy = qxy[u] * dx + qyy[u] * dy + qyz[u] * dz
                qdz = qxz[u] * dx + qyz[u] * dy + qzz[u] * dz
                dqd = dx * qdx + dy * qdy + dz * qdz
                r5 = rinv2 * rinv2 * rinv
                c1 = mr * rinv2 + c25 * dqd * r5 * rinv2
                bx += c1 * dx - r5 * qdx
                by += c1 * dy - r5 * qdy
                bz += c1 * dz - r5 * qdz
                bp -= mr + half * dqd * r5
        else:
            for u in range(npc):
                dx = cx[u] - fx
                dy = cy[u] - fy
                dz = cz[u] - fz
                r2 = dx * dx + dy * dy + dz * dz + z32
                rinv = one / np.sqrt(r2)
                mr = cM[u] * rinv
                mr3 = mr * rinv * rinv
                bx += mr3 * dx
                by += mr3 * dy
                bz += mr3 * dz
                bp -= mr
        ax += bx
        ay += by
        az += bz
        p += bp
        o = idx[i]
        acc[o, 0] = ax
        acc[o, 1] = ay
        acc[o, 2] = az
        pot[o] = p


@numba.njit(cache=True)
def _max_leaf(lo, hi, depth):  # pragma: no cover - compiled
    first = (1 << depth) - 1
    mx = 1
    for q in range(1 << depth):
        mx = max(mx, hi[first + q] - lo[first + q])
    return mx


@numba.njit(parallel=True, cache=True, error_model="numpy")
def fused(P, ms, idx, lo, hi, node, wk, ctr, rcell, depth, zeta, quad, nthreads, leafmask,
          pm):  # pragma: no cover
    """Walk and evaluate leaf by leaf without storing the lists, the leaves with
    leafmask set only, in them the particles with pm set (by tree slot). Returns acc
    (N, 3), pot (N,) (0 for the other particles) and the per-leaf list lengths npp, npc."""
    n = P.shape[1]
    nleaf, first, glev, sh, ngroups, gfirst = _layout(depth)
    acc = np.zeros((n, 3))
    pot = np.zeros(n)
    npp_all = np.zeros(nleaf, dtype=np.int64)
    npc_all = np.zeros(nleaf, dtype=np.int64)
    maxleaf = _max_leaf(lo, hi, depth)
    act = _active_groups(lo, hi, depth, leafmask)
    nact = act.shape[0]
    for t in prange(nthreads):
        cap = 512
        pp = np.empty(cap, dtype=np.int32)
        pc, fr, frl, stack, lstack = _walk_buffers()
        sx = np.empty(cap * maxleaf, dtype=np.float32)
        sy = np.empty(cap * maxleaf, dtype=np.float32)
        sz = np.empty(cap * maxleaf, dtype=np.float32)
        sm = np.empty(cap * maxleaf, dtype=np.float32)
        cb = np.empty((10, cap), dtype=np.float32)
        for ga in range(t, nact, nthreads):
            g = act[ga]
            G = gfirst + g
            npcg, nfr, pc, fr, frl, stack, lstack = _phase1(G, glev, depth, wk, ctr, rcell, pc, fr, frl,
                                                            stack, lstack)
            for q in range(g << sh, (g + 1) << sh):
                A = first + q
                if hi[A] == lo[A] or not leafmask[q]:
                    continue
                npp, npc = walk_leaf(A, depth, fr, frl, nfr, wk, ctr, rcell, pp, pc, npcg, stack, lstack)
                if npp > pp.shape[0] or npc > pc.shape[0] or max(npp, npc) > cap:
                    cap = max(2 * cap, max(npp, npc))
                    pp = np.empty(cap, dtype=np.int32)
                    pc2 = np.empty(cap, dtype=np.int32)
                    pc2[:npcg] = pc[:npcg]
                    pc = pc2
                    sx = np.empty(cap * maxleaf, dtype=np.float32)
                    sy = np.empty(cap * maxleaf, dtype=np.float32)
                    sz = np.empty(cap * maxleaf, dtype=np.float32)
                    sm = np.empty(cap * maxleaf, dtype=np.float32)
                    cb = np.empty((10, cap), dtype=np.float32)
                    npp, npc = walk_leaf(A, depth, fr, frl, nfr, wk, ctr, rcell, pp, pc, npcg, stack, lstack)
                npp_all[q] = npp
                npc_all[q] = npc
                eval_leaf(lo[A], hi[A], pp, npp, pc, npc, P, ms, lo, hi, node, zeta, quad,
                          sx, sy, sz, sm, cb, idx, acc, pot, pm)
    return acc, pot, npp_all, npc_all


@numba.njit(parallel=True, cache=True, error_model="numpy")
def eval_lists(P, ms, idx, lo, hi, node, depth, zeta, quad, pp_ptr, pp, pc_ptr, pc, nthreads,
               leafmask, pm):  # pragma: no cover
    """Accelerations (N, 3) and potentials (N,) from stored lists and current moments,
    for the particles with pm set (by tree slot) in the leaves with leafmask set (0 for
    the others; the lists of those leaves must be stored)."""
    n = P.shape[1]
    nleaf, first, glev, sh, ngroups, gfirst = _layout(depth)
    acc = np.zeros((n, 3))
    pot = np.zeros(n)
    maxleaf = _max_leaf(lo, hi, depth)
    cap_pp = 1
    cap_pc = 1
    for q in range(nleaf):
        cap_pp = max(cap_pp, pp_ptr[q + 1] - pp_ptr[q])
        cap_pc = max(cap_pc, pc_ptr[q + 1] - pc_ptr[q])
    act = _active_groups(lo, hi, depth, leafmask)
    nact = act.shape[0]
    for t in prange(nthreads):
        sx = np.empty(cap_pp * maxleaf, dtype=np.float32)
        sy = np.empty(cap_pp * maxleaf, dtype=np.float32)
        sz = np.empty(cap_pp * maxleaf, dtype=np.float32)
        sm = np.empty(cap_pp * maxleaf, dtype=np.float32)
        cb = np.empty((10, cap_pc), dtype=np.float32)
        for ga in range(t, nact, nthreads):
            g = act[ga]
            for q in range(g << sh, (g + 1) << sh):
                A = first + q
                if hi[A] == lo[A] or not leafmask[q]:
                    continue
                a0 = pp_ptr[q]
                c0 = pc_ptr[q]
                eval_leaf(lo[A], hi[A], pp[a0:pp_ptr[q + 1]], pp_ptr[q + 1] - a0,
                          pc[c0:pc_ptr[q + 1]], pc_ptr[q + 1] - c0, P, ms, lo, hi, node, zeta, quad,
                          sx, sy, sz, sm, cb, idx, acc, pot, pm)
    return acc, pot


@numba.njit(cache=True, inline="always", error_model="numpy")
def _direct_sum(P, ms, i, src, zeta):  # pragma: no cover - compiled
    """Acceleration and potential at particle slot i from the slots src (i itself skipped),
    double precision, in src order."""
    xi = P[0, i]
    yi = P[1, i]
    zi = P[2, i]
    ax = 0.0
    ay = 0.0
    az = 0.0
    p = 0.0
    for u in range(src.shape[0]):
        j = src[u]
        if j == i:
            continue
        dx = P[0, j] - xi
        dy = P[1, j] - yi
        dz = P[2, j] - zi
        r2 = dx * dx + dy * dy + dz * dz + zeta
        if r2 > 1e-36:
            rinv = 1.0 / np.sqrt(r2)
            mr = ms[j] * rinv
            mr3 = mr * rinv * rinv
            ax += mr3 * dx
            ay += mr3 * dy
            az += mr3 * dz
            p -= mr
    return ax, ay, az, p


@numba.njit(parallel=True, cache=True, error_model="numpy")
def add_direct(P, ms, idx, lo, hi, depth, leafmask, esc, zeta, acc, pot, pm):  # pragma: no cover - compiled
    """The particles ``esc`` (tree-order slots, ascending; their masses were 0 in the tree sums)
    summed directly, in double precision, for the particles with pm set in the leaves with
    leafmask set:
    the others get the escapees' terms added (in esc order); each escapee gets the plain sum
    over all other particles (in slot order) in place of its tree value. acc, pot in original
    order (idx), as :func:`eval_lists` leaves them."""
    n = P.shape[1]
    first = (1 << depth) - 1
    nleaf = 1 << depth
    is_esc = np.zeros(n, dtype=np.uint8)
    for u in range(esc.shape[0]):
        is_esc[esc[u]] = 1
    every = np.arange(n)
    for q in prange(nleaf):
        if not leafmask[q]:
            continue
        A = first + q
        for i in range(lo[A], hi[A]):
            if not pm[i]:
                continue
            o = idx[i]
            if is_esc[i]:
                ax, ay, az, p = _direct_sum(P, ms, i, every, zeta)
                acc[o, 0] = ax
                acc[o, 1] = ay
                acc[o, 2] = az
                pot[o] = p
            else:
                ax, ay, az, p = _direct_sum(P, ms, i, esc, zeta)
                acc[o, 0] += ax
                acc[o, 1] += ay
                acc[o, 2] += az
                pot[o] += p
