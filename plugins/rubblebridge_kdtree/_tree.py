"""Balanced k-D tree: median-split build, cell moments and the reuse test (numba).

Layout: a complete binary tree in heap order (node k has children 2k+1, 2k+2),
all leaves at the same depth ``depth``; leaf j is node ``2**depth - 1 + j``.
Particles are permuted into tree order, so every node is an index range
``[lo[k], hi[k])`` of the sorted arrays. Positions are kept as a (3, N) array
``P`` (structure of arrays). Units are whatever the caller passes (SI).

Per node we store ``node[k] = (M, x_cm, y_cm, z_cm, Qxx, Qyy, Qzz, Qxy, Qxz, Qyz)``
with the traceless quadrupole Q_ab = sum m (3 y_a y_b - |y|^2 delta_ab),
y = x - x_cm; and the geometry: tight bounding box, cell centre (box centre),
``rcell`` = max |x_i - x_cell|, ``bmax`` = max |x_i - x_cm|, aspect ratio
(longest / shortest non-degenerate side).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

NODE_FIELDS = 10


@numba.njit(cache=True, inline="always", error_model="numpy")
def _swap(P, idx, i, j):  # pragma: no cover - compiled
    for a in range(3):
        t = P[a, i]
        P[a, i] = P[a, j]
        P[a, j] = t
    t2 = idx[i]
    idx[i] = idx[j]
    idx[j] = t2


@numba.njit(cache=True, error_model="numpy")
def _select(P, idx, axis, lo, hi, k):  # pragma: no cover - compiled
    """Rearrange [lo, hi] (inclusive) so that P[axis, k] is the k-th smallest,
    smaller-or-equal keys before it and greater-or-equal after (Hoare/Wirth)."""
    key = P[axis]
    left = lo
    right = hi
    while left < right:
        mid = (left + right) >> 1
        a = key[left]
        b = key[mid]
        c = key[right]
        if a > b:
            a, b = b, a
        if b > c:
            b = c
        if a > b:
            b = a
        pivot = b
        i = left
        j = right
        while i <= j:
            while key[i] < pivot:
                i += 1
            while key[j] > pivot:
                j -= 1
            if i <= j:
                _swap(P, idx, i, j)
                i += 1
                j -= 1
        if k <= j:
            right = j
        elif k >= i:
            left = i
        else:
            break


TOP = 6  # levels built level by level; below, whole subtrees per thread


@numba.njit(cache=True, error_model="numpy")
def _split_node(k, level, depth, cycle, P, idx, lo, hi, box):  # pragma: no cover - compiled
    """Tight box of node k; unless a leaf, median split into its children."""
    a = lo[k]
    b = hi[k]
    mn0 = np.inf
    mn1 = np.inf
    mn2 = np.inf
    mx0 = -np.inf
    mx1 = -np.inf
    mx2 = -np.inf
    for s in range(a, b):
        v0 = P[0, s]
        v1 = P[1, s]
        v2 = P[2, s]
        mn0 = min(mn0, v0)
        mx0 = max(mx0, v0)
        mn1 = min(mn1, v1)
        mx1 = max(mx1, v1)
        mn2 = min(mn2, v2)
        mx2 = max(mx2, v2)
    if b == a:
        mn0 = mn1 = mn2 = mx0 = mx1 = mx2 = 0.0
    box[k, 0] = mn0
    box[k, 1] = mn1
    box[k, 2] = mn2
    box[k, 3] = mx0
    box[k, 4] = mx1
    box[k, 5] = mx2
    if level == depth:
        return
    if cycle:
        axis = level % 3
    else:
        e0 = mx0 - mn0
        e1 = mx1 - mn1
        e2 = mx2 - mn2
        axis = 0
        if e1 > e0:
            axis = 1
        if e2 > max(e0, e1):
            axis = 2
    nl = (b - a) // 2
    if b - a >= 2:
        _select(P, idx, axis, a, b - 1, a + nl)
    lo[2 * k + 1] = a
    hi[2 * k + 1] = a + nl
    lo[2 * k + 2] = a + nl
    hi[2 * k + 2] = b


@numba.njit(parallel=True, cache=True, error_model="numpy")
def build(x, depth, cycle):  # pragma: no cover - compiled
    """Median-split k-D tree of ``depth`` levels below the root.

    x: (N, 3). cycle: split axis = level mod 3 instead of the longest side.
    Returns P (3, N) sorted positions, idx (N,) with P[:, s] = x[idx[s]],
    lo, hi (node ranges), box (nnodes, 6) tight boxes (min xyz, max xyz).
    """
    n = x.shape[0]
    nnodes = (1 << (depth + 1)) - 1
    P = np.empty((3, n))
    idx = np.empty(n, dtype=np.int64)
    for s in prange(n):
        P[0, s] = x[s, 0]
        P[1, s] = x[s, 1]
        P[2, s] = x[s, 2]
        idx[s] = s
    lo = np.zeros(nnodes, dtype=np.int64)
    hi = np.zeros(nnodes, dtype=np.int64)
    box = np.zeros((nnodes, 6))
    hi[0] = n
    top = min(TOP, depth)
    for level in range(top):
        first = (1 << level) - 1
        for q in prange(1 << level):
            _split_node(first + q, level, depth, cycle, P, idx, lo, hi, box)
    # each subtree rooted at level ``top`` is independent: one task per subtree
    for q in prange(1 << top):
        for r in range(depth - top + 1):
            level = top + r
            first = (1 << level) - 1
            for u in range(q << r, (q + 1) << r):
                _split_node(first + u, level, depth, cycle, P, idx, lo, hi, box)
    return P, idx, lo, hi, box


@numba.njit(parallel=True, cache=True, error_model="numpy")
def gather(x, m, idx):  # pragma: no cover - compiled
    """Sorted (3, N) positions and (N,) masses for a fixed permutation."""
    n = idx.shape[0]
    P = np.empty((3, n))
    ms = np.empty(n)
    for s in prange(n):
        i = idx[s]
        P[0, s] = x[i, 0]
        P[1, s] = x[i, 1]
        P[2, s] = x[i, 2]
        ms[s] = m[i]
    return P, ms


@numba.njit(cache=True, inline="always", error_model="numpy")
def _leaf_moments(P, ms, a, b, out):  # pragma: no cover - compiled
    M = 0.0
    sx = 0.0
    sy = 0.0
    sz = 0.0
    for s in range(a, b):
        w = ms[s]
        M += w
        sx += w * P[0, s]
        sy += w * P[1, s]
        sz += w * P[2, s]
    if M > 0.0:
        cx = sx / M
        cy = sy / M
        cz = sz / M
    else:  # massless cell: geometric mean of the members (or 0)
        cx = 0.0
        cy = 0.0
        cz = 0.0
        if b > a:
            for s in range(a, b):
                cx += P[0, s]
                cy += P[1, s]
                cz += P[2, s]
            cx /= b - a
            cy /= b - a
            cz /= b - a
    qxx = 0.0
    qyy = 0.0
    qzz = 0.0
    qxy = 0.0
    qxz = 0.0
    qyz = 0.0
    for s in range(a, b):
        w = ms[s]
        dx = P[0, s] - cx
        dy = P[1, s] - cy
        dz = P[2, s] - cz
        r2 = dx * dx + dy * dy + dz * dz
        qxx += w * (3.0 * dx * dx - r2)
        qyy += w * (3.0 * dy * dy - r2)
        qzz += w * (3.0 * dz * dz - r2)
        qxy += w * 3.0 * dx * dy
        qxz += w * 3.0 * dx * dz
        qyz += w * 3.0 * dy * dz
    out[0] = M
    out[1] = cx
    out[2] = cy
    out[3] = cz
    out[4] = qxx
    out[5] = qyy
    out[6] = qzz
    out[7] = qxy
    out[8] = qxz
    out[9] = qyz


@numba.njit(cache=True, inline="always", error_model="numpy")
def _merge(node, k, c1, c2):  # pragma: no cover - compiled
    """Moments of node k from its children (parallel-axis theorem)."""
    M1 = node[c1, 0]
    M2 = node[c2, 0]
    M = M1 + M2
    if M > 0.0:
        cx = (M1 * node[c1, 1] + M2 * node[c2, 1]) / M
        cy = (M1 * node[c1, 2] + M2 * node[c2, 2]) / M
        cz = (M1 * node[c1, 3] + M2 * node[c2, 3]) / M
    else:
        cx = 0.5 * (node[c1, 1] + node[c2, 1])
        cy = 0.5 * (node[c1, 2] + node[c2, 2])
        cz = 0.5 * (node[c1, 3] + node[c2, 3])
    node[k, 0] = M
    node[k, 1] = cx
    node[k, 2] = cy
    node[k, 3] = cz
    for f in range(4, 10):
        node[k, f] = node[c1, f] + node[c2, f]
    for c in (c1, c2):
        w = node[c, 0]
        dx = node[c, 1] - cx
        dy = node[c, 2] - cy
        dz = node[c, 3] - cz
        r2 = dx * dx + dy * dy + dz * dz
        node[k, 4] += w * (3.0 * dx * dx - r2)
        node[k, 5] += w * (3.0 * dy * dy - r2)
        node[k, 6] += w * (3.0 * dz * dz - r2)
        node[k, 7] += w * 3.0 * dx * dy
        node[k, 8] += w * 3.0 * dx * dz
        node[k, 9] += w * 3.0 * dy * dz


@numba.njit(cache=True, fastmath=True, error_model="numpy")
def _leaf_geometry(P, a, b, k, node, box, ctr, rcell, bmax):  # pragma: no cover - compiled
    c0 = 0.5 * (box[k, 0] + box[k, 3])
    c1 = 0.5 * (box[k, 1] + box[k, 4])
    c2 = 0.5 * (box[k, 2] + box[k, 5])
    ctr[k, 0] = c0
    ctr[k, 1] = c1
    ctr[k, 2] = c2
    m0 = node[k, 1]
    m1 = node[k, 2]
    m2 = node[k, 3]
    r2c = 0.0
    r2m = 0.0
    for s in range(a, b):
        d0 = P[0, s] - c0
        d1 = P[1, s] - c1
        d2 = P[2, s] - c2
        r2c = max(r2c, d0 * d0 + d1 * d1 + d2 * d2)
        d0 = P[0, s] - m0
        d1 = P[1, s] - m1
        d2 = P[2, s] - m2
        r2m = max(r2m, d0 * d0 + d1 * d1 + d2 * d2)
    rcell[k] = np.sqrt(r2c)
    bmax[k] = np.sqrt(r2m)


@numba.njit(cache=True, error_model="numpy")
def _up(k, P, ms, lo, hi, box, node, ctr, rcell, bmax, leaf, geom):  # pragma: no cover - compiled
    if leaf:
        _leaf_moments(P, ms, lo[k], hi[k], node[k])
        if geom:
            _leaf_geometry(P, lo[k], hi[k], k, node, box, ctr, rcell, bmax)
    else:
        _merge(node, k, 2 * k + 1, 2 * k + 2)
        if geom:  # exact over the members: box-corner bounds overestimate round clumps by ~sqrt(3)
            _leaf_geometry(P, lo[k], hi[k], k, node, box, ctr, rcell, bmax)


@numba.njit(parallel=True, cache=True, error_model="numpy")
def moments(P, ms, lo, hi, box, depth, geom):  # pragma: no cover - compiled
    """Cell data, bottom-up. node (nnodes, 10): mass, centre of mass, traceless
    quadrupole (exact: leaves from members, parents by the parallel-axis
    theorem). With geom: ctr (nnodes, 3) box centres, rcell = max|x - x_cell|
    and bmax = max|x - x_cm| (exact, over the members), aspect."""
    nnodes = lo.shape[0]
    node = np.zeros((nnodes, NODE_FIELDS))
    ctr = np.zeros((nnodes, 3))
    rcell = np.zeros(nnodes)
    bmax = np.zeros(nnodes)
    aspect = np.ones(nnodes)
    top = min(TOP, depth)
    for q in prange(1 << top):
        for r in range(depth - top, -1, -1):
            level = top + r
            first = (1 << level) - 1
            for u in range(q << r, (q + 1) << r):
                _up(first + u, P, ms, lo, hi, box, node, ctr, rcell, bmax, level == depth, geom)
    for level in range(top - 1, -1, -1):
        first = (1 << level) - 1
        for u in range(1 << level):
            _up(first + u, P, ms, lo, hi, box, node, ctr, rcell, bmax, level == depth, geom)
    if geom:
        for k in prange(nnodes):
            e0 = box[k, 3] - box[k, 0]
            e1 = box[k, 4] - box[k, 1]
            e2 = box[k, 5] - box[k, 2]
            emax = max(e0, max(e1, e2))
            # shortest non-degenerate side: a zero-thickness side (coplanar or
            # collinear members) does not make a cell elongated
            tiny = 1e-9 * emax
            emin = emax
            if e0 > tiny:
                emin = min(emin, e0)
            if e1 > tiny:
                emin = min(emin, e1)
            if e2 > tiny:
                emin = min(emin, e2)
            if emin > 0.0:
                aspect[k] = emax / emin
    return node, ctr, rcell, bmax, aspect


@numba.njit(parallel=True, cache=True, error_model="numpy")
def excursions(P, lo, hi, box, depth):  # pragma: no cover - compiled
    """Per particle (tree order, (N,)): dist(x_i, build box of its leaf) / (leaf size), leaf size
    = longest side of that box (0 inside the box; inf when it left a zero-size leaf)."""
    first = (1 << depth) - 1
    nleaf = 1 << depth
    out = np.zeros(P.shape[1])
    for q in prange(nleaf):
        k = first + q
        size = max(box[k, 3] - box[k, 0], max(box[k, 4] - box[k, 1], box[k, 5] - box[k, 2]))
        for s in range(lo[k], hi[k]):
            d2 = 0.0
            for a in range(3):
                v = P[a, s]
                if v < box[k, a]:
                    d2 += (box[k, a] - v) ** 2
                elif v > box[k, 3 + a]:
                    d2 += (v - box[k, 3 + a]) ** 2
            if d2 > 0.0:
                out[s] = np.sqrt(d2) / size if size > 0.0 else np.inf
    return out
