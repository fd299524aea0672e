"""Single-particle necks: the mass each particle alone holds on to a body.

A remnant whose piece hangs on one particle (an articulation point of its link graph) splits
when that particle fails. Measured on the quickstart (2026-12-24, 2 threads): a piece of 177
particles (2.6 % of the target) was joined to the remnant only through one particle with
D = 0.28 since 0.21 s; its damage crept from 0.345 s and it failed at 0.39 s, M_lr 0.673 ->
0.647, after the stop rule without this criterion had declared the outcome converged at 0.27 s.
:func:`neck_masses` finds such necks in linear time (iterative Tarjan depth-first search), so
the convergence monitor (:mod:`rubblebridge.analysis.converge`) can wait while a damaged one
holds a piece.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["neck_masses"]


def neck_masses(n: int, pairs: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """For each of ``n`` vertices of the undirected graph ``pairs`` (P, 2), the mass its
    component would lose besides the vertex itself if that vertex alone failed: everything but
    the heaviest of the pieces its removal leaves (0 for a vertex whose removal splits nothing).
    ``mass`` (n,) kg (or any weight)."""
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    mass = np.ascontiguousarray(mass, np.float64)
    if n == 0:
        return np.zeros(0)
    keep = pairs[:, 0] != pairs[:, 1]
    a, b = pairs[keep, 0], pairs[keep, 1]
    src = np.concatenate([a, b])
    dst = np.concatenate([b, a])
    order = np.argsort(src, kind="stable")
    adj = dst[order]
    start = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=start[1:])
    return _necks(n, start, adj, mass)


@numba.njit(cache=True)
def _necks(n, start, adj, mass):  # pragma: no cover - compiled
    disc = np.full(n, -1, np.int64)
    low = np.zeros(n, np.int64)
    parent = np.full(n, -1, np.int64)
    ptr = start[:-1].copy()
    sub = mass.copy()
    held = np.zeros(n)
    stack = np.empty(n, np.int64)
    sep = np.zeros(n)        # mass of the child subtrees a vertex's removal cuts off
    big = np.zeros(n)        # the heaviest of them
    cut = np.zeros(n, np.bool_)
    members = np.empty(n, np.int64)
    clock = 0
    for root in range(n):
        if disc[root] >= 0:
            continue
        top = 0
        stack[0] = root
        disc[root] = clock
        low[root] = clock
        clock += 1
        nm = 0
        while top >= 0:
            v = stack[top]
            if ptr[v] < start[v + 1]:
                w = adj[ptr[v]]
                ptr[v] += 1
                if disc[w] < 0:
                    parent[w] = v
                    disc[w] = clock
                    low[w] = clock
                    clock += 1
                    top += 1
                    stack[top] = w
                elif w != parent[v] and disc[w] < low[v]:
                    low[v] = disc[w]
            else:
                top -= 1
                members[nm] = v
                nm += 1
                p = parent[v]
                if p >= 0:
                    if low[v] < low[p]:
                        low[p] = low[v]
                    sub[p] += sub[v]
                    if low[v] >= disc[p]:   # removing p cuts v's subtree off
                        cut[p] = True
                        sep[p] += sub[v]
                        if sub[v] > big[p]:
                            big[p] = sub[v]
        total = sub[root]
        for k in range(nm):
            p = members[k]
            if not cut[p]:
                continue
            others = total - mass[p]
            side = others - sep[p]          # the piece that keeps p's parent (none for the root)
            heaviest = big[p] if big[p] > side else side
            lost = others - heaviest
            held[p] = lost if lost > 1e-12 * total else 0.0
    return held
