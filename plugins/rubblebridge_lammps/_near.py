"""Kernels of the held long-range self-gravity field of ``lammps-rubble`` (numba).

The pair style evaluates the short-range part of the field (pair terms within rc, smoothly cut;
``src/pair_rubble_sph.h``) at every step; the long-range rest, the tree field minus that part at
the particle's last evaluation, is held. These kernels do the O(N) work of a held call: the
displacement statistics and error estimate (:func:`held_stats`), the point-mass correction
outside the body (:func:`outside_delta`) and, in one pass over the local atoms, the force
written to LAMMPS with the sums for the decision (:func:`held_pass`).
SI units.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import prange

@numba.njit(cache=True)
def held_stats(xn, x_rel, m, R, GM, aref):  # pragma: no cover - compiled
    """One pass over all particles: the centre of mass cm (3,) of xn, the displacements
    d_i = |(x_i - cm) - x_rel_i| (N,) m, their mass-weighted rms and maximum (m), and the
    estimated rms error of the held field relative to aref: e_i = d_i |grad a|(r_i) / aref with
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
        e = di * g / aref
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


#: the held-call kernels split the atoms into this many contiguous chunks (a fixed number, so the
#: sums do not depend on the thread count) and add the chunks' sums in chunk order
NCHUNK = 16


@numba.njit(cache=True)
def _combine(part, col_max):  # pragma: no cover - compiled
    """The chunks' partial results part (NCHUNK, k) combined in chunk order: sums, and the
    maximum in column col_max (-1: none)."""
    tot = np.zeros(part.shape[1])
    for c in range(part.shape[0]):
        for k in range(part.shape[1]):
            if k == col_max:
                tot[k] = max(tot[k], part[c, k])
            else:
                tot[k] += part[c, k]
    return tot


@numba.njit(parallel=True, cache=True)
def mass_moments(x, m):  # pragma: no cover - compiled
    """(sum m, sum m x, sum m y, sum m z) of the rows x (N, 3), m (N,)."""
    n = x.shape[0]
    part = np.zeros((NCHUNK, 4))
    step = (n + NCHUNK - 1) // NCHUNK
    for c in prange(NCHUNK):
        mt = 0.0
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        for i in range(c * step, min(n, (c + 1) * step)):
            mt += m[i]
            c0 += m[i] * x[i, 0]
            c1 += m[i] * x[i, 1]
            c2 += m[i] * x[i, 2]
        part[c, 0] = mt
        part[c, 1] = c0
        part[c, 2] = c1
        part[c, 3] = c2
    s = _combine(part, -1)
    return s[0], s[1], s[2], s[3]


@numba.njit(parallel=True, cache=True)
def held_pass(f, x, near, x_rel, x_rel_full, m, scale, acc, pot, cm, R, GM, aref, ramp,
              smooth):  # pragma: no cover - compiled
    """One pass over the local atoms (all arrays in local order) of a held call: the force
    f[i] = scale_i ramp (acc_i + c_i + near_i[:3]) with c_i the change of the body's point-mass
    field when i is outside the sphere of radius R then and now (``smooth``: as
    :func:`outside_delta`), and the sums for the decision (as :func:`held_stats`, with the centre
    of mass cm given): sum m d^2, max d, sum m e^2 against x_rel, the same two sums against
    x_rel_full, and the energy 0.5 ramp sum m (pot + near[:, 3]) (J). Parallel over NCHUNK
    chunks (measured on 1e5 atoms after an SPH step, 2 threads: 2.2 ms, serial 4.1 ms)."""
    n = x.shape[0]
    R2 = R * R
    g_in = GM / (R2 * R)
    part = np.zeros((NCHUNK, 6))
    step = (n + NCHUNK - 1) // NCHUNK
    for c in prange(NCHUNK):
        s_d2 = 0.0
        s_e2 = 0.0
        s_f2 = 0.0
        s_fe2 = 0.0
        dmax2 = 0.0
        en = 0.0
        for i in range(c * step, min(n, (c + 1) * step)):
            p0 = x[i, 0] - cm[0]
            p1 = x[i, 1] - cm[1]
            p2 = x[i, 2] - cm[2]
            r2 = p0 * p0 + p1 * p1 + p2 * p2
            xr0 = x_rel[i, 0]
            xr1 = x_rel[i, 1]
            xr2 = x_rel[i, 2]
            q0 = p0 - xr0
            q1 = p1 - xr1
            q2 = p2 - xr2
            d2 = q0 * q0 + q1 * q1 + q2 * q2
            mi = m[i]
            a0 = acc[i, 0] + near[i, 0]
            a1 = acc[i, 1] + near[i, 1]
            a2 = acc[i, 2] + near[i, 2]
            if r2 < R2:
                g2 = g_in * g_in
            else:
                fa = GM / (r2 * np.sqrt(r2))
                g2 = 4.0 * fa * fa
                if smooth:
                    s2 = xr0 * xr0 + xr1 * xr1 + xr2 * xr2
                    if s2 > R2:
                        fb = GM / (s2 * np.sqrt(s2))
                        a0 += -fa * p0 + fb * xr0
                        a1 += -fa * p1 + fb * xr1
                        a2 += -fa * p2 + fb * xr2
            s_d2 += mi * d2
            dmax2 = max(dmax2, d2)
            s_e2 += mi * d2 * g2
            q0 = p0 - x_rel_full[i, 0]
            q1 = p1 - x_rel_full[i, 1]
            q2 = p2 - x_rel_full[i, 2]
            d2 = q0 * q0 + q1 * q1 + q2 * q2
            s_f2 += mi * d2
            s_fe2 += mi * d2 * g2
            s = scale[i] * ramp
            f[i, 0] = s * a0
            f[i, 1] = s * a1
            f[i, 2] = s * a2
            en += mi * (pot[i] + near[i, 3])
        part[c, 0] = s_d2
        part[c, 1] = dmax2
        part[c, 2] = s_e2
        part[c, 3] = s_f2
        part[c, 4] = s_fe2
        part[c, 5] = en
    tot = _combine(part, 1)
    ia2 = 1.0 / (aref * aref)
    return tot[0], np.sqrt(tot[1]), tot[2] * ia2, tot[3], tot[4] * ia2, 0.5 * ramp * tot[5]


@numba.njit(cache=True)
def body_frame(x, m):  # pragma: no cover - compiled
    """Positions relative to the centre of mass (N, 3) m, the total mass (kg) and the radius R (m)
    of the uniform sphere with the particles' moment of inertia, R^2 = 5/3 <|x - x_cm|^2>_m
    (0 without mass)."""
    n = x.shape[0]
    mt = 0.0
    c = np.zeros(3)
    for i in range(n):
        mt += m[i]
        for a in range(3):
            c[a] += m[i] * x[i, a]
    rel = np.empty((n, 3))
    if mt <= 0.0:
        rel[:] = x
        return rel, 0.0, 0.0
    c /= mt
    s = 0.0
    for i in range(n):
        r2 = 0.0
        for a in range(3):
            d = x[i, a] - c[a]
            rel[i, a] = d
            r2 += d * d
        s += m[i] * r2
    return rel, mt, np.sqrt(5.0 / 3.0 * s / mt)


@numba.njit(cache=True)
def collect(ids, acc, pot, near, acc_all, corr, held, m, t_eval, ncall, rates_last, aref):  # pragma: no cover
    """At a full evaluation, for the local atoms (ids = tags - 1; acc (k, 3), pot (k,) the fresh
    field; near (k, 4) the pair style's short-range part): the long-range columns (k, 4) to hold
    (acc - near, pot - near), and, when ``held``, the error of the field held until now
    (acc_all[ids] + corr[ids] + near, corr of size 0: none) against the fresh one: sum m e^2
    (m^2/s^4) and each atom's rate e / aref / age (age in calls since its last evaluation; an
    atom evaluated in this very call keeps rates_last[id])."""
    k = ids.shape[0]
    cols = np.empty((k, 4))
    rate = np.zeros(k)
    se2 = 0.0
    use_corr = corr.shape[0] > 0
    for r in range(k):
        i = ids[r]
        for a in range(3):
            cols[r, a] = acc[r, a] - near[r, a]
        cols[r, 3] = pot[r] - near[r, 3]
        if held:
            e2 = 0.0
            for a in range(3):
                d = acc_all[i, a] + near[r, a] - acc[r, a]
                if use_corr:
                    d += corr[i, a]
                e2 += d * d
            se2 += m[i] * e2
            age = ncall - t_eval[i]
            rate[r] = np.sqrt(e2) / aref / age if age > 0 else rates_last[i]
    return cols, rate, se2
