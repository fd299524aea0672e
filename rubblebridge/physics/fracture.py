"""Tensile failure of Collins material (``Material.tensile_failure``; MODEL.md §7a). SI: Pa, s.

The thesis's model as written (``none``) fails in tension only where the Lundborg yield
stress has fallen to 0 (p < -105.8 MPa for olivine) and plastic flow has damaged it. The
variants add a tensile failure criterion to the same damage variable D (so D = 1 still
means no tension and the damaged Coulomb strength):

* ``pmin``: Autodyn's hydro tensile limit. D = 1 once the EOS pressure p < -T
  (T = ``tensile_strength``).
* ``principal``: principal-stress failure. D = 1 once the largest principal stress of
  sigma = S - p I exceeds T (tension positive).
* ``grady-kipp``: flaw activation with Weibull statistics (Grady & Kipp 1980; Benz &
  Asphaug 1994, 1995). Flaws with activation strains eps are distributed as
  n(eps) = k eps^m per m^3 of grain volume. Particle i (grain volume V_i = m_i / rho0)
  carries the flaws of a Poisson process in k V_i eps^m: its weakest flaw activates at
  eps_min,i = (E_i / (k V_i))^(1/m), E_i ~ Exp(1); further flaws activate at the mean rate,
  n_act(eps) = 1 + k V_i (eps^m - eps_min,i^m) for eps >= eps_min,i, at most n_tot =
  max(1, ln N) (Benz & Asphaug's N ln N flaws over N particles). The union over the
  particles is the Poisson process of the whole body, so the body's weakest flaw scales
  as (k V)^(-1/m): smaller bodies are stronger (the size dependence). The local tensile
  strain is eps = sigma_1 / E (E Young's modulus; sigma_1 of the undamaged EOS pressure).
  While eps >= eps_min,i, damage grows as d D^(1/3)/dt = c_g / h with c_g = crack_speed
  c_L (c_L the longitudinal wave speed), up to D <= n_act(eps) / n_tot; tension is carried
  as (1 - D) p.

The flaws are a pure function of the particle id (1-based, the LAMMPS atom id), the material's
``flaw_seed`` and the particle's grain volume (a splitmix64 hash), so both engines (and an
exported LAMMPS run) draw the same flaws without exchanging them. Every function here is
mirrored operation by operation in the LAMMPS plugin (src/rubble_material.h).
"""

from __future__ import annotations

import numpy as np

from ..model import Material

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def splitmix64(z: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser of ``z + golden`` (uint64, wrapping arithmetic)."""
    z = np.asarray(z, dtype=np.uint64) + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def flaw_uniform(ids: np.ndarray, seed: float) -> np.ndarray:
    """A uniform number in (0, 1) per particle id (1-based) and seed: ((z >> 11) + 1/2) 2^-53."""
    with np.errstate(over="ignore"):
        s = splitmix64(np.uint64(int(seed)))
        z = splitmix64(np.asarray(ids, dtype=np.uint64) ^ s)
    return ((z >> np.uint64(11)).astype(np.float64) + 0.5) * 2.0**-53


def young_modulus(mat: Material) -> float:
    """E = 9 K G / (3 K + G) with K = rho0 C1^2 (Pa)."""
    K, G = mat.bulk_modulus, mat.shear_modulus
    return 9.0 * K * G / (3.0 * K + G)


def weakest_flaw_strain(ids: np.ndarray, grain_volume: np.ndarray, mat: Material) -> np.ndarray:
    """eps_min,i = (-ln u_i / (k V_i))^(1/m) of particles ``ids`` with grain volumes V_i (m^3)."""
    u = flaw_uniform(ids, mat.flaw_seed)
    return np.power(-np.log(u) / (mat.weibull_k * np.asarray(grain_volume, float)), 1.0 / mat.weibull_m)


def flaws_total(n_particles: int) -> float:
    """n_tot = max(1, ln N): flaws per particle of Benz & Asphaug's N ln N."""
    return max(1.0, float(np.log(max(n_particles, 1))))


def active_flaws(eps: np.ndarray, eps_min: np.ndarray, grain_volume: np.ndarray, mat: Material,
                 n_tot: float) -> np.ndarray:
    """n_act(eps): 0 below the weakest flaw, else min(n_tot, 1 + k V (eps^m - eps_min^m))."""
    eps = np.asarray(eps, float)
    m, k = mat.weibull_m, mat.weibull_k
    grown = 1.0 + k * np.asarray(grain_volume, float) * (np.power(np.maximum(eps, 0.0), m) - np.power(eps_min, m))
    return np.where(eps >= eps_min, np.minimum(n_tot, grown), 0.0)


def max_principal(S: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Largest eigenvalue of sigma = S - p I (tension > 0, Pa) for (..., 3, 3) tensors S.

    Closed form for symmetric 3x3 matrices (trigonometric, Smith 1961), the same
    operations as the plugin's ``max_principal``."""
    S = np.asarray(S, float)
    a00, a11, a22 = S[..., 0, 0], S[..., 1, 1], S[..., 2, 2]
    a01, a02, a12 = S[..., 0, 1], S[..., 0, 2], S[..., 1, 2]
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    pp = np.sqrt(p2 / 6.0)
    ok = pp > 0.0
    inv = np.where(ok, 1.0 / np.where(ok, pp, 1.0), 0.0)
    c00, c11, c22, c01, c02, c12 = b00 * inv, b11 * inv, b22 * inv, a01 * inv, a02 * inv, a12 * inv
    det = (c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02))
    r = np.clip(0.5 * det, -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    lam = np.where(ok, q + 2.0 * pp * np.cos(phi), q)
    return lam - np.asarray(p, float)


def tension_factor(p: np.ndarray, damage: np.ndarray, mat: Material) -> np.ndarray:
    """The pressure the solver uses from the EOS pressure ``p`` (Collins): no tension at D = 1;
    with ``grady-kipp`` tension carried as (1 - D) p."""
    p = np.asarray(p, float)
    d = np.asarray(damage, float)
    if mat.tensile_failure == "grady-kipp":
        return np.where(p < 0.0, np.where(d >= 1.0, 0.0, (1.0 - d) * p), p)
    return np.where((d >= 1.0) & (p < 0.0), 0.0, p)


def tensile_damage(d: np.ndarray, p_eos: np.ndarray, S: np.ndarray, dt: float, h: np.ndarray,
                   eps_min: np.ndarray | None, grain_volume: np.ndarray | None, n_tot: float,
                   mat: Material) -> np.ndarray:
    """Damage after one step's tensile failure (``mat.tensile_failure``) at EOS pressure
    ``p_eos`` (Pa, undamaged) and deviatoric stress ``S`` (..., 3, 3); dt (s), h (m)."""
    d = np.asarray(d, float)
    mode = mat.tensile_failure
    if mode == "none":
        return d
    if mode == "pmin":
        return np.where(np.asarray(p_eos) < -mat.tensile_strength, 1.0, d)
    s1 = max_principal(S, p_eos)
    if mode == "principal":
        return np.where(s1 > mat.tensile_strength, 1.0, d)
    eps = s1 / young_modulus(mat)
    cap = active_flaws(eps, eps_min, grain_volume, mat, n_tot) / n_tot
    grow = mat.crack_speed * mat.longitudinal_wave_speed * dt / np.asarray(h, float)
    c = np.cbrt(d) + grow
    grown = c * c * c
    return np.where(cap > d, np.minimum(cap, grown), d)
