"""MACHDYN's stress as the host's pressure and deviatoric stress (``lammps-smd`` snapshots,
:mod:`.engine`, and the dumps read back by :mod:`.export`): TLSPH's Cauchy stress, ULSPH's
equation of state and stored deviator, and the current density of TLSPH from its
Green-Lagrange strain."""

from __future__ import annotations

import numpy as np


def det_f_from_green_strain(E6: np.ndarray) -> np.ndarray:
    """det F = sqrt(det(2E + I)) from TLSPH's Green-Lagrange strain (xx, yy, zz, xy, xz, yz)."""
    n = E6.shape[0]
    C = np.empty((n, 3, 3))
    xx, yy, zz, xy, xz, yz = (E6[:, k] for k in range(6))
    C[:, 0, 0], C[:, 1, 1], C[:, 2, 2] = 1 + 2 * xx, 1 + 2 * yy, 1 + 2 * zz
    C[:, 0, 1] = C[:, 1, 0] = 2 * xy
    C[:, 0, 2] = C[:, 2, 0] = 2 * xz
    C[:, 1, 2] = C[:, 2, 1] = 2 * yz
    d = np.linalg.det(C)
    return np.where(d > 0, np.sqrt(np.abs(d)), 1.0)


#: MACHDYN's Cauchy stress is tension positive: sigma = -p I + S (pair_smd_ulsph.cpp
#: AssembleStressTensor; TLSPH the same); tests/plugins/lammps/test_smd_stress.py flips this to show its checks fail
MACHDYN_TENSION_POSITIVE = True


def machdyn_stress(sig: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(p, S) from MACHDYN's per-atom Cauchy stress columns xx yy zz xy xz yz (N, >= 6), Pa
    (``compute smd/tlsph/stress``): p = -tr(sigma) / 3 (compression positive, the host's
    convention) and the deviator S = sigma + p I (N, 3, 3), ``Snapshot.deviatoric_stress``."""
    sign = 1.0 if MACHDYN_TENSION_POSITIVE else -1.0
    n = sig.shape[0]
    T = np.empty((n, 3, 3))
    T[:, 0, 0], T[:, 1, 1], T[:, 2, 2] = sig[:, 0], sig[:, 1], sig[:, 2]
    T[:, 0, 1] = T[:, 1, 0] = sig[:, 3]
    T[:, 0, 2] = T[:, 2, 0] = sig[:, 4]
    T[:, 1, 2] = T[:, 2, 1] = sig[:, 5]
    T *= sign
    p = -np.trace(T, axis1=1, axis2=2) / 3.0
    return p, T + p[:, None, None] * np.eye(3)


def ulsph_stress(rho: np.ndarray, types: np.ndarray, dev6: np.ndarray, layout) -> tuple[np.ndarray, np.ndarray]:
    """(p, S) of ULSPH, Pa: p = MACHDYN's EOS of each type (``*EOS_TAIT`` (rho0 c0^2 / n)
    ((rho/rho0)^n - 1) or ``*EOS_LINEAR`` rho0 c0^2 (rho/rho0 - 1), parameters read back from the
    pair_coeff lines) at MACHDYN's density rmass / vfrac, the expression AssembleStressTensor
    evaluates; S = MACHDYN's stored deviator (atom ``smd_stress``: xx xy xz yy yz zz). Not the
    ``smd/ulsph/stress`` compute: with *GRADIENT_CORRECTION it holds sigma K (K the kernel-gradient
    correction matrix, 1.058 sigma on the h = 1.3 dx lattice)."""
    sign = 1.0 if MACHDYN_TENSION_POSITIVE else -1.0
    nt = layout.ntypes
    rho0, c0, expo = np.ones(nt + 1), np.zeros(nt + 1), np.zeros(nt + 1)
    for line in layout.coeffs:
        f = line.split()
        if f[0] != f[1] or "*COMMON" not in f:
            continue
        t, k = int(f[0]), f.index("*COMMON")
        rho0[t], c0[t] = float(f[k + 1]), float(f[k + 2])
        if "*EOS_TAIT" in f:
            expo[t] = float(f[f.index("*EOS_TAIT") + 1])
    t = np.clip(types, 1, nt)
    r, K, ex = rho / rho0[t], rho0[t] * c0[t] ** 2, expo[t]
    tait = ex > 0
    p = np.where(tait, K / np.where(tait, ex, 1.0) * (r ** np.where(tait, ex, 1.0) - 1.0), K * (r - 1.0))
    S = np.empty((rho.shape[0], 3, 3))
    for (a, b), col in zip(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), range(6)):
        S[:, a, b] = S[:, b, a] = dev6[:, col]
    return sign * p, sign * S
