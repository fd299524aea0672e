"""Material (MODEL.md §7) -> the closest MACHDYN / PERI model. See MAPPING.md.

Each mapping returns the LAMMPS ``pair_coeff`` arguments for one type and a
list of approximations in words; the engine logs them as one warning.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from rubblebridge.errors import InputError
from rubblebridge.model import Material

EOS_SHOCK_NOTE = (
    "MACHDYN *EOS_SHOCK (TLSPH only) computes the mean stress as -p_H + rho Gamma (e - e0) with e0 = 0: the "
    "Grueneisen term has the wrong sign (pressure p_H - rho Gamma e instead of p_H + rho Gamma (e - e_H)), so "
    "the shocked pressure is low by about Gamma rho e (~ Gamma mu p_H / 2 on the Hugoniot) and the energy "
    "feedback is destabilising")


def elastic_constants(m: Material) -> tuple[float, float, float, float]:
    """K = rho0 C1^2, G, Young's modulus E and Poisson ratio nu (Pa, Pa, Pa, 1)."""
    K, G = m.bulk_modulus, m.shear_modulus
    E = 9.0 * K * G / (3.0 * K + G)
    nu = (3.0 * K - 2.0 * G) / (2.0 * (3.0 * K + G))
    return K, G, E, nu


def yield_stress(m: Material, override: float | None) -> float:
    if override is not None:
        return float(override)
    return m.yield_stress if m.strength == "linear-plastic" else m.Y_i0


def failure_strain(m: Material, override: float | None) -> float:
    """Ivanov failure strain at zero pressure, eps_f = max(eps_fc, B (0 - p_c)) = eps_fc."""
    if override is not None:
        return float(override)
    return max(m.eps_fc, m.B * (0.0 - m.p_c))


@dataclass(frozen=True)
class Mapped:
    coeff: str            # pair_coeff arguments after "i i"
    notes: tuple[str, ...]


def ulsph(m: Material, o) -> Mapped:
    K, G, _, _ = elastic_constants(m)
    c0 = math.sqrt(K / m.rho0)
    notes = []
    choice = o.ulsph_eos if o.ulsph_eos != "auto" else ("tait" if m.eos == "mie-gruneisen" else "linear")
    if choice == "tait":
        n = max(1.0, 4.0 * m.S1 - 1.0)
        eos = f"*EOS_TAIT {n!r}"
        notes.append(f"{m.name}: EOS {m.eos} -> ULSPH *EOS_TAIT p = (K/n)((rho/rho0)^n - 1), K = rho0 C1^2, "
                     f"n = 4 S1 - 1 = {n:g} (matches the Hugoniot slope dK/dp at mu = 0; no Grueneisen/thermal "
                     f"term, energy does not feed back into pressure)")
    else:
        eos = "*EOS_LINEAR"
        if m.eos != "linear":
            notes.append(f"{m.name}: EOS {m.eos} -> ULSPH *EOS_LINEAR, K = rho0 C1^2 = {K:.4g} Pa "
                         f"(no Hugoniot stiffening S1 = {m.S1}, no Grueneisen term; ULSPH has no shock EOS)")
    if m.strength == "hydro":
        strength = ""
    elif m.strength == "elastic":
        strength = f" *STRENGTH_LINEAR {G!r}"
    else:
        Y = yield_stress(m, o.yield_stress)
        strength = f" *STRENGTH_LINEAR_PLASTIC {G!r} {Y!r} 0.0"
        if m.strength == "collins":
            notes.append(f"{m.name}: Collins strength -> ULSPH linear elastic / ideally plastic von Mises at "
                         f"Y = {Y:.4g} Pa (no pressure dependence up to Y_M = {m.Y_M:.4g} Pa, no damaged branch)")
    if m.strength == "collins":
        notes.append(f"{m.name}: Ivanov damage -> none in ULSPH (no failure model); damage reported as the proxy "
                     f"min(1, eps_p / eps_f), eps_f = {failure_strain(m, o.failure_plastic_strain):.3g}")
    notes.append(f"{m.name}: erosion at eps_ero = {m.eps_ero} not modelled")
    coeff = (f"*COMMON {m.rho0!r} {c0!r} {o.q1!r} {o.heat_capacity!r} {o.hourglass!r} {eos}{strength} *END")
    return Mapped(coeff, tuple(notes) + tensile_note(m))


def tlsph(m: Material, o) -> Mapped:
    K, G, E, nu = elastic_constants(m)
    notes = []
    if m.eos == "mie-gruneisen" and o.eos_shock == "upstream":
        eos = f"*EOS_SHOCK {m.C1!r} {m.S1!r} {m.gamma!r}"
        notes.append(f"{m.name}: Mie-Grueneisen -> TLSPH *EOS_SHOCK with Gamma = {m.gamma} and a known upstream "
                     f"defect: {EOS_SHOCK_NOTE}")
    elif m.eos == "mie-gruneisen" and o.eos_shock == "hugoniot":
        eos = f"*EOS_SHOCK {m.C1!r} {m.S1!r} 0.0"
        notes.append(f"{m.name}: Mie-Grueneisen -> TLSPH *EOS_SHOCK with Gamma = 0: p = p_H(rho), exact on the "
                     f"principal Hugoniot (e = e_H there), no thermal pressure off it (release, reshock); "
                     f"works around the upstream sign error of the Grueneisen term")
    else:
        eos = "*EOS_LINEAR"
        if m.eos != "linear":
            notes.append(f"{m.name}: EOS {m.eos} -> TLSPH *EOS_LINEAR, K = {K:.4g} Pa from E, nu (no Hugoniot "
                         "stiffening, no Grueneisen term)")
    if m.strength == "hydro":
        strength = " *STRENGTH_LINEAR_PLASTIC 0.0 0.0"
        notes.append(f"{m.name}: hydro -> TLSPH linear plastic with zero yield stress")
    elif m.strength == "elastic":
        strength = " *STRENGTH_LINEAR"
    else:
        Y = yield_stress(m, o.yield_stress)
        strength = f" *STRENGTH_LINEAR_PLASTIC {Y!r} 0.0"
        if m.strength == "collins":
            notes.append(f"{m.name}: Collins strength -> TLSPH linear elastic / ideally plastic von Mises at "
                         f"Y = {Y:.4g} Pa (no pressure dependence, no damaged Coulomb branch)")
    failure = ""
    if m.strength == "collins" and o.failure:
        eps_f = failure_strain(m, o.failure_plastic_strain)
        failure = f" *FAILURE_MAX_PLASTIC_STRAIN {eps_f!r}"
        notes.append(f"{m.name}: Ivanov damage D = eps_p / eps_f -> TLSPH *FAILURE_MAX_PLASTIC_STRAIN {eps_f:.3g} "
                     "(pressure-independent eps_f; failed particles are removed from the TLSPH interaction)")
    notes.append(f"{m.name}: erosion at eps_ero = {m.eps_ero} -> TLSPH deletes particles with det F outside [0.2, 2]")
    coeff = (f"*COMMON {m.rho0!r} {E!r} {nu!r} {o.q1!r} {o.q2!r} {o.hourglass!r} {o.heat_capacity!r} "
             f"{eos}{strength}{failure} *END")
    return Mapped(coeff, tuple(notes) + tensile_note(m))


#: PMB micromodulus calibrations (``LammpsPeriOptions.micromodulus``)
MICROMODULI = ("lattice", "continuum")
#: longitudinal (uniaxial-strain) modulus of PMB in units of K: Poisson ratio 1/4, G = 3K/5
PMB_M_OVER_K = 1.8


@dataclass(frozen=True)
class PmbLatticeSums:
    """Sums over one site's PMB bond family on a perfect lattice, as LAMMPS forms it.

    Lengths in units of the lattice spacing dx (hcp: nearest-neighbour distance).
    Partners: sites with xi^2 <= delta^2 (``fix PERI_NEIGH``); lam: ``pair peri/pmb``'s
    horizon volume scale, (delta + lc/2 - xi) / lc for |xi - delta| <= lc/2 with
    lc = dx (``lattice sc dx``), else 1. With V the partners' volume (m^3):

    * longitudinal (uniaxial-strain) modulus along x, M = C11 = c V dx ``modulus``,
      ``modulus`` = (1/2) sum_j lam_j xi_j (xi_jx / xi_j)^4;
    * fracture energy of a crack normal to x, G0 = c s0^2 V dx^2 ``fracture``,
      ``fracture`` = (1/4) sum_j lam_j xi_j |xi_jx|
      (continuum limits: V dx ``modulus`` -> pi delta^4 / 10, V dx^2 ``fracture`` -> pi delta^5 / 10).
    """

    lattice: str
    horizon: float
    n_partners: int
    modulus: float
    fracture: float


def pmb_bond_family(lattice: str, horizon: float) -> tuple[np.ndarray, np.ndarray]:
    """(xi (n, 3), lam (n,)) of a site's PMB partners on a perfect ``lattice`` (units of dx)."""
    from rubblebridge.lattice import check_lattice, row_spacings

    check_lattice(lattice)
    sx, sy, sz = row_spacings(1.0, lattice)
    n = int(math.ceil(horizon / min(sx, sy, sz))) + 2
    i, j, k = (a.ravel() for a in np.meshgrid(*(np.arange(-n, n + 1),) * 3, indexing="ij"))
    if lattice == "cubic":
        xi = np.stack([i, j, k], axis=1).astype(float)
    else:  # site (0, 0, 0) at the origin: rubblebridge.lattice hcp positions
        xi = np.stack([i + ((j + k) % 2) / 2.0, sy * (j + (k % 2) / 3.0), sz * k], axis=1)
    r2 = np.einsum("ij,ij->i", xi, xi)
    keep = (r2 > 0.0) & (r2 <= horizon * horizon)
    xi = xi[keep]
    r = np.sqrt(r2[keep])
    lam = np.where(np.abs(r - horizon) <= 0.5, horizon + 0.5 - r, 1.0)   # lc = 1 (dx)
    return xi, lam


@functools.lru_cache(maxsize=32)
def pmb_lattice_sums(lattice: str, horizon: float) -> PmbLatticeSums:
    """The bond-family sums of :class:`PmbLatticeSums` (``horizon`` = delta / dx)."""
    xi, lam = pmb_bond_family(lattice, float(horizon))
    r = np.linalg.norm(xi, axis=1)
    return PmbLatticeSums(lattice=lattice, horizon=float(horizon), n_partners=int(r.size),
                          modulus=float(0.5 * np.sum(lam * r * (xi[:, 0] / r) ** 4)),
                          fracture=float(0.25 * np.sum(lam * r * np.abs(xi[:, 0]))))


def detect_lattice(position: np.ndarray, dx: float, sample: int = 20000) -> str | None:
    """"cubic", "hcp" or None from the nearest-neighbour count: sites with other sites within
    1.1 dx (m) have 6 of them on the simple cubic lattice and 12 on hcp (next shell at
    sqrt 2 dx on both); the 90th percentile of the count over up to ``sample`` particles
    (every k-th) decides, so that surface particles do not."""
    from scipy.spatial import cKDTree

    x = np.asarray(position, float)
    if x.shape[0] < 2:
        return None
    tree = cKDTree(x)
    q = x[:: max(1, x.shape[0] // sample)]
    d, _ = tree.query(q, k=14, distance_upper_bound=1.1 * dx)
    near = np.isfinite(d[:, 1:])
    if np.any(d[:, 1:][near] < 0.9 * dx):
        return None        # closer than the spacing: not a lattice of spacing dx
    count = near.sum(axis=1)
    p90 = float(np.percentile(count, 90))
    return "cubic" if p90 == 6 else "hcp" if p90 == 12 else None


def peri_s0(m: Material, o, delta: float, *, g0_per_s0sq: float | None = None) -> tuple[float, str]:
    """Critical stretch and how it was obtained (``delta`` in m). PMB from a fracture energy
    G0: ``g0_per_s0sq`` (J/m^2) = G0 / s0^2 of the lattice bond family, c V dx^2 S_G
    (:class:`PmbLatticeSums`); None: the continuum relation G0 = pi c s0^2 delta^5 / 10 with
    c = 18 K / (pi delta^4), s0 = sqrt(5 G0 / (9 K delta)). The strength estimate
    s0 = Y_i0 / E and a given s0 do not depend on c."""
    K, G, E, _ = elastic_constants(m)
    if o.s0 is not None:
        return float(o.s0), "given"
    if o.fracture_energy is not None:
        G0 = o.fracture_energy
        if o.pair_style == "pmb" and g0_per_s0sq is not None:
            return (math.sqrt(G0 / g0_per_s0sq),
                    f"PMB s0 = sqrt(G0 / (c V dx^2 S_G)) with the lattice bond family's S_G, G0 = {G0:g} J/m^2")
        if o.pair_style == "pmb":
            return math.sqrt(5.0 * G0 / (9.0 * K * delta)), f"PMB s0 = sqrt(5 G0 / (9 K delta)), G0 = {G0:g} J/m^2"
        den = (3.0 * G + (0.75 ** 4) * (K - 5.0 * G / 3.0)) * delta
        return math.sqrt(G0 / den), f"LPS s0 = sqrt(G0 / ((3G + (3/4)^4 (K - 5G/3)) delta)), G0 = {G0:g} J/m^2"
    return m.Y_i0 / E, f"s0 = Y_i0 / E = {m.Y_i0:.4g} / {E:.4g} (uniaxial tensile failure at Y_i0)"


def pmb_micromodulus(m: Material, o, dx: float, lattice: str | None = None,
                     volume: float | None = None) -> tuple[float, PmbLatticeSums | None, str]:
    """PMB micromodulus c (N m^-6), the lattice sums used (None: continuum) and
    how c was obtained. ``micromodulus = "lattice"`` with a known ``lattice`` and partner
    volume ``volume`` (m^3): c V dx S_M = 1.8 K, i.e. the longitudinal (uniaxial-strain)
    modulus C11 of the discrete bond family along the lattice x axis (hcp: in the basal
    plane) equals the continuum PMB value K + 4G/3 = 1.8 K (Poisson 1/4), so that
    c_L = sqrt(C11 / rho) is the continuum wave speed. Otherwise c = 18 K / (pi delta^4)."""
    K = elastic_constants(m)[0]
    delta = o.horizon * dx
    c_cont = 18.0 * K / (math.pi * delta ** 4)
    if o.micromodulus == "continuum":
        return c_cont, None, "c = 18 K / (pi delta^4) (continuum; option micromodulus = 'continuum')"
    if lattice is None:
        return c_cont, None, ("c = 18 K / (pi delta^4) (continuum: the particles are on neither a simple cubic "
                              "nor an hcp lattice of spacing dx, so micromodulus = 'lattice' has no lattice sum)")
    if volume is None:
        from rubblebridge.lattice import site_volume
        volume = site_volume(dx, lattice)
    sums = pmb_lattice_sums(lattice, float(o.horizon))
    c = PMB_M_OVER_K * K / (volume * dx * sums.modulus)
    axis = "x" if lattice == "cubic" else "x (basal plane)"
    return c, sums, (f"c = 1.8 K / (V dx S_M) = {c / c_cont:.4f} x 18 K / (pi delta^4): the {lattice} bond family "
                     f"({sums.n_partners} partners, delta = {o.horizon:g} dx, LAMMPS's horizon volume scale) gives "
                     f"the uniaxial-strain modulus C11 = 1.8 K along {axis} (micromodulus = 'lattice')")


def peri(m: Material, o, dx: float, lattice: str | None = None, volume: float | None = None) -> Mapped:
    """PERI pair_coeff for material ``m`` at spacing ``dx`` (m); PMB with ``micromodulus =
    "lattice"`` needs the particles' ``lattice`` ("cubic"/"hcp", see :func:`detect_lattice`)
    and partner volume ``volume`` (m^3; default the site volume)."""
    K, G, _, _ = elastic_constants(m)
    delta = o.horizon * dx
    notes = []
    if o.pair_style == "pmb":
        c, sums, how_c = pmb_micromodulus(m, o, dx, lattice, volume)
        g0 = None
        if sums is not None:
            from rubblebridge.lattice import site_volume
            V = site_volume(dx, lattice) if volume is None else volume
            g0 = c * V * dx * dx * sums.fracture
        s0, how = peri_s0(m, o, delta, g0_per_s0sq=g0)
    else:
        s0, how = peri_s0(m, o, delta)
    notes += [f"{m.name}: PERI critical stretch {s0:.4g} ({how})",
              f"{m.name}: EOS {m.eos} and strength {m.strength} -> linear peridynamic solid (no EOS, no plasticity, "
              "no pressure-dependent strength); damage = fraction of broken bonds"]
    if o.pair_style == "pmb":
        notes.append(f"{m.name}: PMB is bond-based: Poisson ratio fixed at 1/4, micromodulus {how_c}, "
                     f"K = {K:.4g} Pa (shear modulus not used)")
        coeff = f"{c!r} {delta!r} {s0!r} {o.alpha!r}"
    else:
        coeff = f"{K!r} {G!r} {delta!r} {s0!r} {o.alpha!r}"
    return Mapped(coeff, tuple(notes) + tensile_note(m))


def tensile_note(m: Material) -> tuple[str, ...]:
    """The note of a tensile failure criterion these engines do not model (lammps-rubble does)."""
    if m.tensile_failure == "none":
        return ()
    return (f"{m.name}: tensile_failure = {m.tensile_failure} not modelled (lammps-rubble and reference "
            "model it; material.name = 'olivine-thesis' is the model without it)",)


def check_material(m: Material) -> None:
    if not isinstance(m, Material):
        raise InputError(f"materials: {m!r} is not a Material")
