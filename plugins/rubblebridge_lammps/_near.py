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
def mass_moments(x, m):  # pragma: no cover - compiled
    """(sum m, sum m x, sum m y, sum m z) of the rows x (N, 3), m (N,)."""
    mt = 0.0
    c0 = 0.0
    c1 = 0.0
    c2 = 0.0
    for i in range(x.shape[0]):
        mt += m[i]
        c0 += m[i] * x[i, 0]
        c1 += m[i] * x[i, 1]
        c2 += m[i] * x[i, 2]
    return mt, c0, c1, c2


@numba.njit(cache=True)
def held_pass(f, x, near, x_rel, x_rel_full, m, scale, acc, pot, cm, R, GM, amax, ramp,
              smooth):  # pragma: no cover - compiled
    """One pass over the local atoms (all arrays in local order) of a held call: the force
    f[i] = scale_i ramp (acc_i + c_i + near_i[:3]) with c_i the change of the body's point-mass
    field when i is outside the sphere of radius R then and now (``smooth``: as
    :func:`outside_delta`), and the sums for the decision (as :func:`held_stats`, with the centre
    of mass cm given): sum m d^2, max d, sum m e^2 against x_rel, the same two sums against
    x_rel_full, and the energy 0.5 ramp sum m (pot + near[:, 3]) (J)."""
    R2 = R * R
    s_d2 = 0.0
    s_e2 = 0.0
    s_f2 = 0.0
    s_fe2 = 0.0
    dmax2 = 0.0
    en = 0.0
    g_in = GM / (R2 * R)
    for i in range(x.shape[0]):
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
    ia2 = 1.0 / (amax * amax)
    return s_d2, np.sqrt(dmax2), s_e2 * ia2, s_f2, s_fe2 * ia2, 0.5 * ramp * en
