"""Interaction lists: the two-phase group/leaf walk (numba), counted, stored (CSR arrays over
leaves) or walked leaf by leaf by the fused evaluation (:mod:`._sums`, which evaluates the
lists and calls the walks below from its own kernels).

Work is spread over threads by interleaving the groups of 2**GROUP_LEVELS
leaves (thread t takes groups t, t + T, ...), which balances clumpy particle sets without a dynamic
scheduler; a leaf's lists do not depend on which other leaves are walked, nor on the thread count.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

GROUP_LEVELS = 2  # a group node holds 2**GROUP_LEVELS leaves: the unit of phase 1 and of scheduling


# The two walks below spell out their stack pushes and list appends: the same
# code in small inline="always" helpers measured 2x slower (count_lists, clumpy
# set, N = 1e6: 1.47 s instead of 0.67 s).


@numba.njit(cache=True, error_model="numpy")
def walk_group(G, glev, wk, ctr, rcell, pc, fr, frl, stack, lstack):  # pragma: no cover
    """Phase 1 of the interaction lists of the leaves below group node G (level
    glev): cells B not containing G with |x_cm(B) - x_cell(G)| - rcell(G) > R_open(B)
    are accepted for every leaf of G and written into pc; the others (G itself and
    the cells that fail the test) go to the frontier (fr, frl: node ids and
    levels), where each leaf goes on alone (:func:`walk_leaf`). Writes up to the
    capacity; returns the full counts (npc, nfr). wk[B] = (x_cm, y_cm, z_cm,
    R_open) with R_open = inf for cells that must be opened (aspect > C_max) and
    -1 for empty cells."""
    g0 = ctr[G, 0]
    g1 = ctr[G, 1]
    g2 = ctr[G, 2]
    rG = rcell[G]
    G1 = G + 1
    npc = 0
    nfr = 0
    stack[0] = 0
    lstack[0] = 0
    sp = 1
    while sp > 0:
        sp -= 1
        B = stack[sp]
        lev = lstack[sp]
        r = wk[B, 3]
        if r < 0.0:
            continue  # empty
        if lev <= glev and (G1 >> (glev - lev)) == B + 1:  # B contains G
            if lev < glev:
                stack[sp] = 2 * B + 2
                stack[sp + 1] = 2 * B + 1
                lstack[sp] = lev + 1
                lstack[sp + 1] = lev + 1
                sp += 2
            else:  # B == G: its leaves' mutual interactions are decided per leaf
                if nfr < fr.shape[0]:
                    fr[nfr] = B
                    frl[nfr] = lev
                nfr += 1
            continue
        d0 = wk[B, 0] - g0
        d1 = wk[B, 1] - g1
        d2 = wk[B, 2] - g2
        t = r + rG
        if d0 * d0 + d1 * d1 + d2 * d2 > t * t:
            if npc < pc.shape[0]:
                pc[npc] = B
            npc += 1
        elif lev < glev:  # larger than G: opened here
            stack[sp] = 2 * B + 2
            stack[sp + 1] = 2 * B + 1
            lstack[sp] = lev + 1
            lstack[sp + 1] = lev + 1
            sp += 2
        else:
            if nfr < fr.shape[0]:
                fr[nfr] = B
                frl[nfr] = lev
            nfr += 1
    return npc, nfr


@numba.njit(cache=True, error_model="numpy")
def walk_leaf(A, depth, fr, frl, nfr, wk, ctr, rcell, pp, pc, npc0, stack, lstack):  # pragma: no cover
    """Phase 2: the lists of leaf node A from its group's frontier (fr, frl, nfr).
    A frontier cell B not containing A is accepted for PC (written into pc after
    the group's npc0 cells) when |x_cm(B) - x_cell(A)| - rcell(A) > R_open(B);
    else an opened leaf joins pp, an opened cell's children are tested in turn.
    stack, lstack hold at least nfr + 2 depth + 2 entries. Writes up to the
    capacities; returns the full counts (npp, npc) with npc including npc0."""
    a0 = ctr[A, 0]
    a1 = ctr[A, 1]
    a2 = ctr[A, 2]
    rA = rcell[A]
    A1 = A + 1
    npp = 0
    npc = npc0
    for u in range(nfr):  # popped in frontier order
        stack[u] = fr[nfr - 1 - u]
        lstack[u] = frl[nfr - 1 - u]
    sp = nfr
    while sp > 0:
        sp -= 1
        B = stack[sp]
        lev = lstack[sp]
        r = wk[B, 3]
        if r < 0.0:
            continue  # empty
        if (A1 >> (depth - lev)) == B + 1:  # B contains A
            if lev < depth:
                stack[sp] = 2 * B + 2
                stack[sp + 1] = 2 * B + 1
                lstack[sp] = lev + 1
                lstack[sp + 1] = lev + 1
                sp += 2
            continue  # B == A: the leaf's own pairs are summed separately
        d0 = wk[B, 0] - a0
        d1 = wk[B, 1] - a1
        d2 = wk[B, 2] - a2
        t = r + rA
        if d0 * d0 + d1 * d1 + d2 * d2 > t * t:
            if npc < pc.shape[0]:
                pc[npc] = B
            npc += 1
        elif lev == depth:
            if npp < pp.shape[0]:
                pp[npp] = B
            npp += 1
        else:
            stack[sp] = 2 * B + 2
            stack[sp + 1] = 2 * B + 1
            lstack[sp] = lev + 1
            lstack[sp + 1] = lev + 1
            sp += 2
    return npp, npc


def group_level(depth):
    """Level of the group nodes: GROUP_LEVELS above the leaves (the root for shallow trees)."""
    return max(depth - GROUP_LEVELS, 0)


_group_level = numba.njit(cache=True)(group_level)


@numba.njit(cache=True, error_model="numpy")
def _phase1(G, glev, depth, wk, ctr, rcell, pc, fr, frl, stack, lstack):  # pragma: no cover
    """walk_group into pc[:npc] and the frontier, growing the buffers as needed
    (pc keeps room for the leaves' own cells). Returns (npc, nfr, pc, fr, frl,
    stack, lstack) with stack and lstack large enough for walk_leaf."""
    npc, nfr = walk_group(G, glev, wk, ctr, rcell, pc, fr, frl, stack, lstack)
    if npc > pc.shape[0] or nfr > fr.shape[0]:
        pc = np.empty(max(2 * pc.shape[0], 2 * npc), dtype=np.int32)
        fr = np.empty(max(2 * fr.shape[0], 2 * nfr), dtype=np.int64)
        frl = np.empty(fr.shape[0], dtype=np.int64)
        walk_group(G, glev, wk, ctr, rcell, pc, fr, frl, stack, lstack)
    need = nfr + 2 * depth + 8
    if stack.shape[0] < need:
        stack = np.empty(2 * need, dtype=np.int64)
        lstack = np.empty(2 * need, dtype=np.int64)
    return npc, nfr, pc, fr, frl, stack, lstack


@numba.njit(cache=True)
def _layout(depth):  # pragma: no cover - compiled
    """(nleaf, first leaf node, group level, leaf-to-group shift, ngroups, first group node)."""
    nleaf = 1 << depth
    glev = _group_level(depth)
    ngroups = 1 << glev
    return nleaf, nleaf - 1, glev, depth - glev, ngroups, ngroups - 1


@numba.njit(cache=True)
def _active_groups(lo, hi, depth, leafmask):  # pragma: no cover - compiled
    """Ids (0..ngroups-1) of the groups holding at least one non-empty leaf with leafmask set."""
    nleaf, first, glev, sh, ngroups, gfirst = _layout(depth)
    out = np.empty(ngroups, dtype=np.int64)
    k = 0
    for g in range(ngroups):
        for q in range(g << sh, (g + 1) << sh):
            if leafmask[q] and hi[first + q] > lo[first + q]:
                out[k] = g
                k += 1
                break
    return out[:k]


@numba.njit(cache=True)
def _walk_buffers():  # pragma: no cover - compiled
    """Initial per-thread buffers of the walk: pc, frontier ids and levels, two stacks (grown on demand)."""
    return (np.empty(512, dtype=np.int32), np.empty(512, dtype=np.int64), np.empty(512, dtype=np.int64),
            np.empty(1024, dtype=np.int64), np.empty(1024, dtype=np.int64))


COUNT, FILL, STORE = 0, 1, 2   # the modes of _walk_all


@numba.njit(parallel=True, cache=True, error_model="numpy")
def _walk_all(lo, hi, wk, ctr, rcell, depth, nthreads, mode, pp_ptr, pp, pc_ptr, pc,
              npp_all, npc_all, leafmask, bpp, bpc, owner, off_pp, off_pc):  # pragma: no cover - compiled
    """Both walks of every leaf with leafmask set, group by group. A leaf's lists do not
    depend on which other leaves are walked.

    * COUNT: only the list lengths, into npp_all, npc_all;
    * FILL: the lists into the CSR arrays (pp_ptr, pp, pc_ptr, pc) sized by a count;
    * STORE: the lengths, and the lists of each thread's leaves one after the other in
      its row of bpp, bpc (nthreads, capacity): each leaf's thread into owner and its
      offsets in that row into off_pp, off_pc (left -1 where the row was full)."""
    nleaf, first, glev, sh, ngroups, gfirst = _layout(depth)
    act = _active_groups(lo, hi, depth, leafmask)
    nact = act.shape[0]
    cap_pp = bpp.shape[1]
    cap_pc = bpc.shape[1]
    for t in prange(nthreads):
        none = np.empty(0, dtype=np.int32)
        pcg, fr, frl, stack, lstack = _walk_buffers()
        upp = 0
        upc = 0
        for ga in range(t, nact, nthreads):
            g = act[ga]
            G = gfirst + g
            npcg, nfr, pcg, fr, frl, stack, lstack = _phase1(G, glev, depth, wk, ctr, rcell, pcg, fr, frl,
                                                             stack, lstack)
            for q in range(g << sh, (g + 1) << sh):
                A = first + q
                if hi[A] == lo[A] or not leafmask[q]:
                    continue
                if mode == FILL:
                    c0 = pc_ptr[q]
                    pc[c0:c0 + npcg] = pcg[:npcg]
                    walk_leaf(A, depth, fr, frl, nfr, wk, ctr, rcell, pp[pp_ptr[q]:pp_ptr[q + 1]],
                              pc[c0:pc_ptr[q + 1]], npcg, stack, lstack)
                    continue
                if mode == STORE and upc + npcg <= cap_pc:
                    bpc[t, upc:upc + npcg] = pcg[:npcg]
                    npp, npc = walk_leaf(A, depth, fr, frl, nfr, wk, ctr, rcell, bpp[t, upp:], bpc[t, upc:],
                                         npcg, stack, lstack)
                else:
                    npp, npc = walk_leaf(A, depth, fr, frl, nfr, wk, ctr, rcell, none, none, npcg,
                                         stack, lstack)
                npp_all[q] = npp
                npc_all[q] = npc
                if mode == STORE:
                    owner[q] = t
                    if upp + npp <= cap_pp and upc + npc <= cap_pc:
                        off_pp[q] = upp
                        off_pc[q] = upc
                        upp += npp
                        upc += npc


@numba.njit(cache=True, error_model="numpy")
def count_lists(lo, hi, wk, ctr, rcell, depth, nthreads, leafmask):  # pragma: no cover
    """List lengths (npp, npc) of the leaves with leafmask set (0 elsewhere), (nleaf,) each: the
    counting walk alone (make_lists stores in one walk; the tests check it against this)."""
    nleaf = 1 << depth
    npp_all = np.zeros(nleaf, dtype=np.int64)
    npc_all = np.zeros(nleaf, dtype=np.int64)
    ptr = np.zeros(1, dtype=np.int64)
    ids = np.empty(0, dtype=np.int32)
    rows = np.empty((1, 0), dtype=np.int32)
    _walk_all(lo, hi, wk, ctr, rcell, depth, nthreads, COUNT, ptr, ids, ptr, ids, npp_all, npc_all, leafmask,
              rows, rows, ptr, ptr, ptr)
    return npp_all, npc_all


@numba.njit(parallel=True, cache=True)
def _gather_rows(buf, owner, off, ptr, out):  # pragma: no cover - compiled
    """out[ptr[q]:ptr[q+1]] = buf[owner[q], off[q]:...] for the leaves stored (off >= 0)."""
    for q in prange(ptr.shape[0] - 1):
        o = off[q]
        if o >= 0:
            k = ptr[q + 1] - ptr[q]
            out[ptr[q]:ptr[q + 1]] = buf[owner[q], o:o + k]


@numba.njit(cache=True, error_model="numpy")
def make_lists(lo, hi, wk, ctr, rcell, depth, nthreads, leafmask, cap_pp, cap_pc):  # pragma: no cover
    """Stored interaction lists: CSR arrays (pp_ptr, pp, pc_ptr, pc) over leaves
    (empty for the leaves without leafmask). One walk stores them into per-thread rows
    of cap_pp, cap_pc entries (a guess of each thread's share); the leaves that did not
    fit are walked again into their place. The lists do not depend on the guess."""
    nleaf = 1 << depth
    first = nleaf - 1
    bpp = np.empty((nthreads, max(cap_pp, 1)), dtype=np.int32)
    bpc = np.empty((nthreads, max(cap_pc, 1)), dtype=np.int32)
    npp_all = np.zeros(nleaf, dtype=np.int64)
    npc_all = np.zeros(nleaf, dtype=np.int64)
    owner = np.zeros(nleaf, dtype=np.int64)
    off_pp = np.full(nleaf, -1, dtype=np.int64)
    off_pc = np.full(nleaf, -1, dtype=np.int64)
    pp_ptr = np.zeros(nleaf + 1, dtype=np.int64)
    pc_ptr = np.zeros(nleaf + 1, dtype=np.int64)
    ids = np.empty(0, dtype=np.int32)
    _walk_all(lo, hi, wk, ctr, rcell, depth, nthreads, STORE, pp_ptr, ids, pc_ptr, ids, npp_all, npc_all, leafmask,
              bpp, bpc, owner, off_pp, off_pc)
    rest = np.zeros(nleaf, dtype=np.uint8)
    nrest = 0
    for q in range(nleaf):
        pp_ptr[q + 1] = pp_ptr[q] + npp_all[q]
        pc_ptr[q + 1] = pc_ptr[q] + npc_all[q]
        if leafmask[q] and off_pp[q] < 0 and hi[first + q] > lo[first + q]:   # not stored
            rest[q] = 1
            nrest += 1
    pp = np.empty(pp_ptr[nleaf], dtype=np.int32)
    pc = np.empty(pc_ptr[nleaf], dtype=np.int32)
    _gather_rows(bpp, owner, off_pp, pp_ptr, pp)
    _gather_rows(bpc, owner, off_pc, pc_ptr, pc)
    if nrest:
        _walk_all(lo, hi, wk, ctr, rcell, depth, nthreads, FILL, pp_ptr, pp, pc_ptr, pc, npp_all, npc_all, rest,
                  bpp, bpc, owner, off_pp, off_pc)
    return pp_ptr, pp, pc_ptr, pc, nrest
