"""Near-field update of a held self-gravity field (numba).

The held field a_i(t_ref) of a particle that moved since t_ref is corrected by the change of
its pair terms with the particles within ``rc`` of it, now or at t_ref:

    delta a_i = sum_j G m_j [ x_ij / (|x_ij|^2 + zeta)^(3/2) ]_now - [ same ]_ref
    delta phi_i = -sum_j G m_j [ 1 / sqrt(|x_ij|^2 + zeta) ]_now - [ same ]_ref

over j != i with |x_ij| < rc at either time (x_ij = x_j - x_i; SI units). The candidates come from
a spatial hash of cells of side rc (a linked list per bucket; distinct cells that share a bucket
only add candidates, which the distance test removes), so the cost is O(N) to hash plus ~27 cells
per moved particle.
"""

from __future__ import annotations

import numba
import numpy as np

_P1, _P2, _P3 = 73856093, 19349663, 83492791


@numba.njit(cache=True, inline="always")
def _bucket(ix, iy, iz, nb):  # pragma: no cover - compiled
    return ((ix * _P1) ^ (iy * _P2) ^ (iz * _P3)) % nb


@numba.njit(cache=True)
def spatial_hash(x, rc):  # pragma: no cover - compiled
    """Buckets of cells of side rc over positions x (N, 3) m: (head (nb,), nxt (N,), cell (N, 3))."""
    n = x.shape[0]
    nb = 2 * n + 1
    head = np.full(nb, -1, dtype=np.int64)
    nxt = np.full(n, -1, dtype=np.int64)
    cell = np.empty((n, 3), dtype=np.int64)
    inv = 1.0 / rc
    for i in range(n):
        ix = np.int64(np.floor(x[i, 0] * inv))
        iy = np.int64(np.floor(x[i, 1] * inv))
        iz = np.int64(np.floor(x[i, 2] * inv))
        cell[i, 0] = ix
        cell[i, 1] = iy
        cell[i, 2] = iz
        b = _bucket(ix, iy, iz, nb)
        nxt[i] = head[b]
        head[b] = i
    return head, nxt, cell


@numba.njit(cache=True, inline="always")
def _unit(x, i, j, zeta):  # pragma: no cover - compiled
    """x_ij / (|x_ij|^2 + zeta)^(3/2) and -1 / sqrt(|x_ij|^2 + zeta) (x_ij = x_j - x_i)."""
    dx = x[j, 0] - x[i, 0]
    dy = x[j, 1] - x[i, 1]
    dz = x[j, 2] - x[i, 2]
    r2 = dx * dx + dy * dy + dz * dz + zeta
    if r2 <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    rinv = 1.0 / np.sqrt(r2)
    r3 = rinv * rinv * rinv
    return r3 * dx, r3 * dy, r3 * dz, -rinv


@numba.njit(cache=True)
def near_movers(movers, group, xn, xr0, xr1, m, zeta, rc, hn, hr0, hr1, g, acc, pot):  # pragma: no cover
    """Near pair corrections driven by the moved particles only (adds into acc (N, 3) m/s^2 and
    pot (N,) J/kg, times g = G): every pair (i, j) with i in ``movers`` (indices) and |x_ij| < rc
    now or in i's reference configuration changes a_i by g m_j [x_ij / r^3]_now - [.]_ref (as
    the pair-term difference of the module docstring), and, when j is not a mover, a_j by the opposite pair term g m_i (j's
    reference configuration). Pairs of two non-movers are left out: both moved < near_min.
    group[i] (0/1) picks the reference configuration xr0/xr1 (hash hr0/hr1) of particle i.
    Returns the number of particles corrected. Serial: same input, same sums."""
    n = xn.shape[0]
    is_mover = np.zeros(n, dtype=np.bool_)
    for t in range(movers.shape[0]):
        is_mover[movers[t]] = True
    touched = np.zeros(n, dtype=np.bool_)
    count = movers.shape[0]
    rc2 = rc * rc
    headn, nxtn, celln = hn[0], hn[1], hn[2]
    nbn = headn.shape[0]
    for t in range(movers.shape[0]):
        i = movers[t]
        gi = group[i]
        xri = xr0 if gi == 0 else xr1
        xro = xr1 if gi == 0 else xr0
        headr, nxtr, cellr = (hr0[0], hr0[1], hr0[2]) if gi == 0 else (hr1[0], hr1[1], hr1[2])
        nbr = headr.shape[0]
        mi = m[i]
        ax = 0.0
        ay = 0.0
        az = 0.0
        p = 0.0
        for pas in range(2):   # 0: neighbours now; 1: neighbours in i's reference that are not now
            if pas == 0:
                c0, c1, c2 = celln[i, 0], celln[i, 1], celln[i, 2]
            else:
                c0, c1, c2 = cellr[i, 0], cellr[i, 1], cellr[i, 2]
            for ox in range(-1, 2):
                for oy in range(-1, 2):
                    for oz in range(-1, 2):
                        cx, cy, cz = c0 + ox, c1 + oy, c2 + oz
                        if pas == 0:
                            j = headn[_bucket(cx, cy, cz, nbn)]
                        else:
                            j = headr[_bucket(cx, cy, cz, nbr)]
                        while j >= 0:
                            # distance first, the cell test (distinct cells sharing a bucket) only
                            # for the ~15 % within rc: fewer scattered reads per candidate
                            if pas == 0:
                                d2n = (xn[j, 0] - xn[i, 0]) ** 2 + (xn[j, 1] - xn[i, 1]) ** 2 + (xn[j, 2] - xn[i, 2]) ** 2
                                take = d2n < rc2 and celln[j, 0] == cx and celln[j, 1] == cy and celln[j, 2] == cz
                            else:
                                d2r = (xri[j, 0] - xri[i, 0]) ** 2 + (xri[j, 1] - xri[i, 1]) ** 2 + (xri[j, 2] - xri[i, 2]) ** 2
                                take = d2r < rc2 and cellr[j, 0] == cx and cellr[j, 1] == cy and cellr[j, 2] == cz
                                if take:
                                    d2n = (xn[j, 0] - xn[i, 0]) ** 2 + (xn[j, 1] - xn[i, 1]) ** 2 + (xn[j, 2] - xn[i, 2]) ** 2
                                    take = not d2n < rc2
                            if take and j != i:
                                ux, uy, uz, up = _unit(xn, i, j, zeta)
                                vx, vy, vz, vp = _unit(xri, i, j, zeta)
                                mj = m[j]
                                ax += mj * (ux - vx)
                                ay += mj * (uy - vy)
                                az += mj * (uz - vz)
                                p += mj * (up - vp)
                                if not is_mover[j]:
                                    if group[j] != gi:
                                        vx, vy, vz, vp = _unit(xro, i, j, zeta)
                                    acc[j, 0] -= g * mi * (ux - vx)
                                    acc[j, 1] -= g * mi * (uy - vy)
                                    acc[j, 2] -= g * mi * (uz - vz)
                                    pot[j] += g * mi * (up - vp)
                                    if not touched[j]:
                                        touched[j] = True
                                        count += 1
                            j = nxtn[j] if pas == 0 else nxtr[j]
        acc[i, 0] += g * ax
        acc[i, 1] += g * ay
        acc[i, 2] += g * az
        pot[i] += g * p
    return count


@numba.njit(cache=True)
def held_stats(xn, x_rel, m, R, GM, amax):  # pragma: no cover - compiled
    """One pass over all particles: the centre of mass cm (3,) of xn, the displacements
    d_i = |(x_i - cm) - x_rel_i| (N,) m, their mass-weighted rms and maximum (m), and the
    estimated rms error of the held field relative to amax: e_i = d_i |grad a|(r_i) / amax with
    |grad a| = G M / R^3 inside the uniform sphere of radius R, 2 G M / r^3 outside."""
    n = xn.shape[0]
    mt = 0.0
    c0 = 0.0
    c1 = 0.0
    c2 = 0.0
    for i in range(n):
        mt += m[i]
        c0 += m[i] * xn[i, 0]
        c1 += m[i] * xn[i, 1]
        c2 += m[i] * xn[i, 2]
    if mt > 0.0:
        c0 /= mt
        c1 /= mt
        c2 /= mt
    d = np.empty(n)
    s_d2 = 0.0
    s_e2 = 0.0
    dmax = 0.0
    R2 = R * R
    for i in range(n):
        p0 = xn[i, 0] - c0
        p1 = xn[i, 1] - c1
        p2 = xn[i, 2] - c2
        q0 = p0 - x_rel[i, 0]
        q1 = p1 - x_rel[i, 1]
        q2 = p2 - x_rel[i, 2]
        d2 = q0 * q0 + q1 * q1 + q2 * q2
        di = np.sqrt(d2)
        d[i] = di
        dmax = max(dmax, di)
        s_d2 += m[i] * d2
        r2 = p0 * p0 + p1 * p1 + p2 * p2
        if r2 < R2:
            g = GM / (R2 * R)
        else:
            g = 2.0 * GM / (r2 * np.sqrt(r2))
        e = di * g / amax
        s_e2 += m[i] * e * e
    cm = np.array([c0, c1, c2])
    if mt <= 0.0:
        return cm, d, 0.0, dmax, 0.0
    return cm, d, np.sqrt(s_d2 / mt), dmax, np.sqrt(s_e2 / mt)


@numba.njit(cache=True)
def outside_delta(xn, x_rel, cm, R, GM, ramp, corr):  # pragma: no cover - compiled
    """corr_i += ramp [a(x_i - cm) - a(x_rel_i)] for the particles outside the sphere of radius R
    at both times, a(p) = -G M p / |p|^3 (the body as a point mass)."""
    R2 = R * R
    for i in range(xn.shape[0]):
        p0 = xn[i, 0] - cm[0]
        p1 = xn[i, 1] - cm[1]
        p2 = xn[i, 2] - cm[2]
        r2 = p0 * p0 + p1 * p1 + p2 * p2
        s2 = x_rel[i, 0] ** 2 + x_rel[i, 1] ** 2 + x_rel[i, 2] ** 2
        if r2 > R2 and s2 > R2:
            fa = GM / (r2 * np.sqrt(r2))
            fb = GM / (s2 * np.sqrt(s2))
            corr[i, 0] += ramp * (-fa * p0 + fb * x_rel[i, 0])
            corr[i, 1] += ramp * (-fa * p1 + fb * x_rel[i, 1])
            corr[i, 2] += ramp * (-fa * p2 + fb * x_rel[i, 2])


@numba.njit(cache=True)
def scatter_rows(rows, ids, n):  # pragma: no cover - compiled
    """(n, k) array with out[ids[i]] = rows[i] (0 where no row)."""
    out = np.zeros((n, rows.shape[1]))
    for i in range(ids.shape[0]):
        for a in range(rows.shape[1]):
            out[ids[i], a] = rows[i, a]
    return out


@numba.njit(cache=True)
def apply_held(f, ids, scale, ramp, acc, cacc, pot, cpot, m):  # pragma: no cover - compiled
    """f[i] = scale_i ramp (acc + cacc)[ids[i]] (N) for the local atoms; returns their energy
    0.5 sum m_i ramp (pot + cpot)[ids[i]] (J)."""
    e = 0.0
    for i in range(ids.shape[0]):
        k = ids[i]
        s = scale[i] * ramp
        f[i, 0] = s * (acc[k, 0] + cacc[k, 0])
        f[i, 1] = s * (acc[k, 1] + cacc[k, 1])
        f[i, 2] = s * (acc[k, 2] + cacc[k, 2])
        e += m[i] * (pot[k] + cpot[k])
    return 0.5 * ramp * e
