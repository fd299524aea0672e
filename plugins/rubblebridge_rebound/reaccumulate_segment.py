"""What the reaccumulator does between two segments (imported lazily by
:func:`.reaccumulate.run_reaccumulation`): merging of touching pairs slower than their mutual
escape speed, and the choice of the bodies that leave the integration (module docstring of
:mod:`.reaccumulate`). Positions and velocities are about the centre of mass of the integrated
bodies, in simulation order."""

from __future__ import annotations

import math

import numpy as np

from rubblebridge.reaccumulate import components, contacts


def matching(pairs: np.ndarray, m: np.ndarray) -> np.ndarray:
    """A greedy matching of candidate merge pairs, heaviest pairs first: each body merges at
    most once per segment, so a chain of touching bodies grows pair by pair instead of
    collapsing into one sphere at its centre of mass at once."""
    if pairs.size == 0:
        return pairs.reshape(0, 2)
    order = np.argsort(-(m[pairs[:, 0]] + m[pairs[:, 1]]), kind="stable")
    used = np.zeros(m.size, bool)
    keep = []
    for a, b in pairs[order]:
        if not (used[a] or used[b]):
            used[a] = used[b] = True
            keep.append((a, b))
    return np.array(keep, np.int64).reshape(-1, 2)


def merge_slow_contacts(st, ids, x, v, m, r, gap: float, G: float):
    """Merge the matched slow contacts (:func:`matching`) into their heaviest member (lowest index
    on ties): mass, momentum and volume conserved, at the centre of mass. Updates x, v in place
    and ``st`` (masses, radii, status, parents, merge count); returns (m, r, gone): copies of m, r
    with the merged values, and the members merged away (None, m and r unchanged: no merge)."""
    p = contacts(x, r, gap)
    if p.size:
        i, j = p[:, 0], p[:, 1]
        dv = np.linalg.norm(v[i] - v[j], axis=1)
        slow = dv * dv < 2.0 * G * (m[i] + m[j]) / (r[i] + r[j])
        p = matching(p[slow], m)
    if not p.size:
        return m, r, None
    lab = components(ids.size, p)
    k = int(lab.max()) + 1
    cnt = np.bincount(lab, minlength=k)
    grp = cnt[lab] > 1
    M_g = np.bincount(lab, weights=m, minlength=k)
    X_g = np.stack([np.bincount(lab, weights=m * x[:, d], minlength=k) for d in range(3)], 1) / M_g[:, None]
    V_g = np.stack([np.bincount(lab, weights=m * v[:, d], minlength=k) for d in range(3)], 1) / M_g[:, None]
    R_g = np.bincount(lab, weights=r**3, minlength=k) ** (1.0 / 3.0)
    # survivor: the heaviest member (lowest index on ties)
    order = np.lexsort((np.arange(ids.size), -m, lab))
    first = np.ones(ids.size, bool)
    first[1:] = lab[order][1:] != lab[order][:-1]
    surv = np.full(k, -1, np.int64)
    surv[lab[order][first]] = order[first]
    gone = grp & (np.arange(ids.size) != surv[lab])
    s_idx = np.flatnonzero(grp & ~gone)
    g = lab[s_idx]
    m = m.copy()
    r = r.copy()
    m[s_idx], r[s_idx], x[s_idx], v[s_idx] = M_g[g], R_g[g], X_g[g], V_g[g]
    st.m[ids[s_idx]], st.r[ids[s_idx]] = M_g[g], R_g[g]
    st.status[ids[gone]] = 2
    st.parent[ids[gone]] = ids[surv[lab[gone]]]
    st.n_merges += int(gone.sum())
    return m, r, gone


def escapers(x, v, m, r, remove, gap: float, G: float, R: float, opts, box: float):
    """The bodies (not in ``remove``) that leave: unbound and leaving both about the centre of
    mass of the integrated bodies and about the largest cluster of touching bodies (the remnant;
    a fast projectile drags the overall centre of mass), point mass = all integrated mass, and
    beyond ``escape_radius`` R or faster than ``fast_escape`` v_esc; or bound beyond
    ``escape_radius`` R with an apocentre beyond 0.45 box sides. Never all of them, never one of
    the largest cluster. Returns (out, mass of the largest cluster, v_esc of the integrated mass)."""
    keep_mask = ~remove
    kidx = np.flatnonzero(keep_mask)
    klab = components(kidx.size, contacts(x[kidx], r[kidx], gap))
    cm_k = np.bincount(klab, weights=m[kidx])
    in_lr = np.zeros(m.size, bool)
    in_lr[kidx[klab == int(np.argmax(cm_k))]] = True
    m_lr_now = float(cm_k.max())
    Mi = float(m[keep_mask].sum())
    vesc = math.sqrt(2.0 * G * Mi / R)
    mu = G * Mi
    X_lr = (m[in_lr, None] * x[in_lr]).sum(0) / m[in_lr].sum()
    V_lr = (m[in_lr, None] * v[in_lr]).sum(0) / m[in_lr].sum()
    out = keep_mask.copy()
    for xc, vc in ((np.zeros(3), np.zeros(3)), (X_lr, V_lr)):
        dx, dv = x - xc, v - vc
        d = np.linalg.norm(dx, axis=1)
        radial = np.einsum("ij,ij->i", dx, dv)
        sp2 = np.einsum("ij,ij->i", dv, dv)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            e = 0.5 * sp2 - mu / np.maximum(d, 1e-300)
            hv = np.cross(dx, dv)
            h2 = np.einsum("ij,ij->i", hv, hv)
            ecc = np.sqrt(np.maximum(1.0 + 2.0 * e * h2 / mu**2, 0.0))
            apo = np.where(e < 0, -mu / (2.0 * e) * (1.0 + ecc), np.inf)
        far = d > opts.escape_radius * R
        out &= (radial > 0) & (((e >= 0) & (far | (sp2 > (opts.fast_escape * vesc) ** 2)))
                               | ((apo > 0.45 * box) & far))
    out &= ~in_lr
    if out.all() or (keep_mask & ~out).sum() == 0:  # never empty the simulation
        heavy = int(np.argmax(np.where(keep_mask, m, -1.0)))
        out[heavy] = False
    return out, m_lr_now, vesc
