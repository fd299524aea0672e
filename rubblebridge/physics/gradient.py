"""Kernel-gradient correction of the velocity gradient (MODEL.md §8).

In a porous lattice body at h = dx the plain SPH gradient is badly normalised: the identity
M_i = sum_j V_j (x_j - x_i) (x) grad_i W_ij = I holds only to trace/3 ~ 0.8. The corrected
velocity gradient (Randles & Libersky 1996; Bonet & Lok 1999) is

    L_i <- L_i M_i^-1,   L_i^ab = sum_j V_j (v_j - v_i)^a grad_i W_ij^b,

exact for linear velocity fields. Momentum and energy keep the plain, symmetric gradient
(momentum conserved exactly). Where M_i is near-singular (few neighbours, thin ejecta) the
plain gradient is kept: det(M) <= DET_REL (||M||_F / sqrt 3)^3 (a rank-deficient M, one or two
neighbours, has a round-off determinant of either sign and a meaningless adjugate) or
||M||_F ||M^-1||_F > KAPPA_MAX (3 for M = I).

The inverse is the adjugate over the determinant, written out in the same order as the
compiled LAMMPS plugin (``rubblebridge_lammps/src/rubble_material.h``), so that both
engines evaluate the same expression.
"""

from __future__ import annotations

import numpy as np

#: largest Frobenius condition number ||M|| ||M^-1|| of a corrected particle (3 for M = I)
KAPPA_MAX = 100.0
#: smallest det(M) relative to (||M||_F / sqrt 3)^3 (1 for M = I)
DET_REL = 1e-3


def correct(L: np.ndarray, M: np.ndarray, active: np.ndarray | None = None, dim: int = 3,
            kappa_max: float = KAPPA_MAX) -> tuple[np.ndarray, np.ndarray]:
    """(L M^-1, fallback mask) for (N,3,3) L and M; rows where M is near-singular (or not
    ``active``) keep L and are flagged (inactive rows are not flagged). ``dim`` < 3 corrects
    only the leading dim x dim block."""
    n = L.shape[0]
    out = L.copy()
    act = np.ones(n, bool) if active is None else np.asarray(active, bool)
    if dim < 3:
        B = M[:, :dim, :dim]
        with np.errstate(all="ignore"):
            det = np.linalg.det(B)
            sc = np.sqrt(np.einsum("nab,nab->n", B, B)) / np.sqrt(dim)
            ok = act & (det > DET_REL * sc**dim)
            inv = np.zeros_like(B)
            inv[ok] = np.linalg.inv(B[ok])
            kap = np.sqrt(np.einsum("nab,nab->n", B, B)) * np.sqrt(np.einsum("nab,nab->n", inv, inv))
        ok &= kap <= kappa_max
        out[ok, :, :dim] = np.einsum("nac,ncb->nab", L[ok][:, :, :dim], inv[ok])
        return out, act & ~ok
    m = M.reshape(n, 9)
    c00 = m[:, 4] * m[:, 8] - m[:, 5] * m[:, 7]
    c01 = m[:, 5] * m[:, 6] - m[:, 3] * m[:, 8]
    c02 = m[:, 3] * m[:, 7] - m[:, 4] * m[:, 6]
    det = m[:, 0] * c00 + m[:, 1] * c01 + m[:, 2] * c02
    sc = np.sqrt(np.einsum("nk,nk->n", m, m)) / np.sqrt(3.0)
    ok = act & (det > DET_REL * sc * sc * sc)
    with np.errstate(all="ignore"):
        inv = np.stack([c00 / det,
                        (m[:, 2] * m[:, 7] - m[:, 1] * m[:, 8]) / det,
                        (m[:, 1] * m[:, 5] - m[:, 2] * m[:, 4]) / det,
                        c01 / det,
                        (m[:, 0] * m[:, 8] - m[:, 2] * m[:, 6]) / det,
                        (m[:, 2] * m[:, 3] - m[:, 0] * m[:, 5]) / det,
                        c02 / det,
                        (m[:, 1] * m[:, 6] - m[:, 0] * m[:, 7]) / det,
                        (m[:, 0] * m[:, 4] - m[:, 1] * m[:, 3]) / det], axis=1)
        kap = np.sqrt(np.einsum("nk,nk->n", m, m)) * np.sqrt(np.einsum("nk,nk->n", inv, inv))
    ok &= kap <= kappa_max
    if ok.any():
        out[ok] = np.einsum("nac,ncb->nab", L[ok], inv[ok].reshape(-1, 3, 3))
    return out, act & ~ok
