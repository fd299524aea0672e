"""The reference solver's material and rates (MODEL.md §7-8; the equations are in the docstring
of :mod:`._solver`): EOS pressure and sound speed, the radial return with damage, and every time
derivative of a state from its neighbour pairs (numpy expressions over the pairs i < j, each
pair used for both particles).

:class:`PairRates` is a base of :class:`~._solver.ReferenceRun`, whose set-up gives it ``n``,
``dim``, ``m``, ``h``, ``G``, ``strong``, ``has_strength``, ``groups`` (material, indices),
``eps_min``, ``v_grain``, ``n_tot``, ``fixed``, ``periodic``, ``length``, ``nb``
(:class:`~._neighbours.Neighbours`), ``gravity`` and the options ``o``.
"""

from __future__ import annotations

import numpy as np

from rubblebridge.physics import damage as dmg
from rubblebridge.physics import eos
from rubblebridge.physics import fracture as frac
from rubblebridge.physics import gradient as grad
from rubblebridge.physics import kernel as kern
from rubblebridge.physics import strength as stren

from ._state import Rates, State


class PairRates:
    """Material and rates of a :class:`~._solver.ReferenceRun` (module docstring)."""

    def pressure(self, st: State) -> np.ndarray:
        """EOS pressure (Pa); fully damaged Collins material carries no tension (with
        ``grady-kipp`` tension is carried as (1 - D) p)."""
        p = np.empty(self.n)
        for mat, ix in self.groups:
            p[ix] = eos.pressure(st.rho[ix], st.e[ix], mat)
            if mat.strength == "collins":
                p[ix] = frac.tension_factor(p[ix], st.D[ix], mat)
        return p

    def sound_speed(self, st: State) -> np.ndarray:
        c = np.empty(self.n)
        for mat, ix in self.groups:
            c[ix] = eos.longitudinal_sound_speed(st.rho[ix], st.e[ix], mat)
        return c

    def plastic(self, st: State, p: np.ndarray, final: bool, dt: float = 0.0) -> None:
        """Radial return of st.S onto the yield surface; when ``final`` also accumulate
        plastic strain and damage (Ivanov) from the return, then the tensile damage of the
        step (``Material.tensile_failure``, step ``dt``)."""
        for mat, ix in self.groups:
            if mat.strength in ("elastic", "hydro"):
                continue
            y = stren.yield_stress(p[ix], st.D[ix], mat)
            s, deps = stren.radial_return(st.S[ix], y, mat.shear_modulus)
            st.S[ix] = s
            if final:
                st.eps_p[ix] += deps
                if mat.strength == "collins":
                    st.D[ix] = dmg.damage_update(st.D[ix], deps, p[ix], mat)
                    if mat.tensile_failure != "none":
                        p_eos = eos.pressure(st.rho[ix], st.e[ix], mat)
                        st.D[ix] = frac.tensile_damage(st.D[ix], p_eos, st.S[ix], dt, self.h[ix], self.eps_min[ix],
                                                       self.v_grain[ix], self.n_tot, mat)
                    # the damage of this step lowers the yield stress: bring S onto the new
                    # surface (a softening stress drop; it adds no further plastic strain, so
                    # D stays the integral of d eps_p / eps_f of the returns)
                    y = stren.yield_stress(p[ix], st.D[ix], mat)
                    st.S[ix] = stren.radial_return(st.S[ix], y, mat.shear_modulus)[0]

    def rates(self, st: State, t: float) -> Rates:
        """All time derivatives at state ``st`` (pair arrays are component-major, (k, Npairs))."""
        n, nb = self.n, self.nb
        p = self.pressure(st)
        c = self.sound_speed(st)
        i, j, hij = nb.i, nb.j, nb.hij
        npair = i.size
        X = np.ascontiguousarray(st.x.T)
        V = np.ascontiguousarray(st.v.T)
        dx = np.take(X, i, axis=1) - np.take(X, j, axis=1)                                 # x_ij, (3, Np)
        if self.dim < 3:
            dx[self.dim:] = 0.0
        for k in np.flatnonzero(self.periodic[:self.dim]):
            L = self.length[k]
            dx[k] -= L * np.round(dx[k] / L)
        r2 = dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2]
        r = np.sqrt(r2)
        with np.errstate(invalid="ignore", divide="ignore"):
            fr = np.where(r > 0, kern.dw_dr(r, hij, self.dim) / r, 0.0)
        gw = fr * dx                                           # grad_i W_ij
        vij = np.take(V, i, axis=1) - np.take(V, j, axis=1)
        vgw = vij[0] * gw[0] + vij[1] * gw[1] + vij[2] * gw[2]
        # Monaghan artificial viscosity
        vdx = vij[0] * dx[0] + vij[1] * dx[1] + vij[2] * dx[2]
        mu = np.where(vdx < 0.0, hij * vdx / (r2 + (self.o.av_eta * hij) ** 2), 0.0)
        cb = 0.5 * (c[i] + c[j])
        rb = 0.5 * (st.rho[i] + st.rho[j])
        pi_ij = (-self.o.alpha * cb * mu + self.o.beta * mu * mu) / rb
        # f = T_ij . gW_ij with T_ij = sigma_i/rho_i^2 + sigma_j/rho_j^2 - Pi_ij I
        if self.has_strength:
            r2i = 1.0 / st.rho**2
            # symmetric sigma/rho^2 as 6 rows: xx, yy, zz, xy, xz, yz
            A = np.stack([(st.S[:, 0, 0] - p) * r2i, (st.S[:, 1, 1] - p) * r2i, (st.S[:, 2, 2] - p) * r2i,
                          st.S[:, 0, 1] * r2i, st.S[:, 0, 2] * r2i, st.S[:, 1, 2] * r2i])
            T = np.take(A, i, axis=1) + np.take(A, j, axis=1)
            T[:3] -= pi_ij
            f = np.empty((3, npair))
            f[0] = T[0] * gw[0] + T[3] * gw[1] + T[4] * gw[2]
            f[1] = T[3] * gw[0] + T[1] * gw[1] + T[5] * gw[2]
            f[2] = T[4] * gw[0] + T[5] * gw[1] + T[2] * gw[2]
        else:
            pr = p / st.rho**2
            f = -(pr[i] + pr[j] + pi_ij) * gw
        q = vij[0] * f[0] + vij[1] * f[1] + vij[2] * f[2]
        mi, mj = self.m[i], self.m[j]
        corr = self.has_strength and self.o.gradient_correction
        ncol = (23 if corr else 14) if self.has_strength else 5
        Pi = np.empty((ncol, npair))                           # rows summed onto i ...
        Pj = np.empty((ncol, npair))                           # ... and onto j
        Pi[0] = mj * vgw                                       # continuity
        Pj[0] = mi * vgw
        Pi[1:4] = mj * f                                       # momentum (grad_j W_ji = -gW_ij)
        Pj[1:4] = -mi * f
        Pi[4] = -0.5 * mj * q                                  # energy
        Pj[4] = -0.5 * mi * q
        if self.has_strength:  # velocity gradient: L_i^ab = -sum_j V_j v_ij^a gW_ij^b (same for j)
            vol = self.m / st.rho
            vi, vj = -vol[i], -vol[j]
            for a in range(3):
                for b in range(3):
                    o = vij[a] * gw[b]
                    Pi[5 + 3 * a + b] = vj * o
                    Pj[5 + 3 * a + b] = vi * o
            if corr:  # M_i^ab = -sum_j V_j x_ij^a gW_ij^b (same sign for j)
                for a in range(3):
                    for b in range(3):
                        o = dx[a] * gw[b]
                        Pi[14 + 3 * a + b] = vj * o
                        Pj[14 + 3 * a + b] = vi * o
        tot = np.asarray(nb.Si @ Pi.T + nb.Sj @ Pj.T) if npair else np.zeros((n, ncol))
        drho = tot[:, 0].copy()
        a = tot[:, 1:4].copy()
        de = tot[:, 4].copy()
        dS = np.zeros((n, 3, 3))
        geo = np.zeros(n)
        fallback = np.zeros(n, bool)
        if self.has_strength:
            L = tot[:, 5:14].reshape(n, 3, 3)
            if corr:
                L, fallback = grad.correct(L, tot[:, 14:23].reshape(n, 3, 3), active=~st.eroded, dim=self.dim)
            s = self.strong
            dS[s] = stren.jaumann_rate(st.S[s], L[s], self.G[s])
            geo = dmg.equivalent_strain_rate(0.5 * (L + np.swapaxes(L, 1, 2)))
        elif self.o.erosion:
            # hydro: geometric strain from the volumetric rate only (tr L = -drho/rho)
            geo = np.sqrt(2.0 / 3.0) * np.abs(drho / st.rho) / np.sqrt(3.0)
        a_grav = pot = None
        if self.gravity is not None:
            a_grav, pot = self.gravity.evaluate(st.x, self.m, t)
            a += a_grav
        damp = held = None
        if self.o.damping_time > 0:
            damp = -st.v / self.o.damping_time
            damp[self.fixed] = 0.0
            if self.dim < 3:
                damp[:, self.dim:] = 0.0
            a += damp
        if self.fixed.any():
            held = a[self.fixed].copy()
            a[self.fixed] = 0.0
        if self.dim < 3:
            a[:, self.dim:] = 0.0
        self.n_fallback = int(fallback.sum())
        return Rates(a, drho, de, dS, geo, p, c, a_grav, pot, damp, held)
