"""Materials (MODEL.md §7, §7a): the :class:`Material` parameters and the shipped materials.
SI: Pa, kg/m^3, m/s. Re-exported by :mod:`rubblebridge.model`, the stage-data module."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class Material:
    """Material parameters (MODEL.md §7). SI: Pa, kg/m^3, m/s.

    eos: ``mie-gruneisen`` (Hugoniot reference, C1, S1, gamma) or ``linear``
    (p = K mu with K = rho0 c0^2, c0 = C1).
    strength: ``collins`` (Lundborg intact / Coulomb damaged + Ivanov damage),
    ``elastic`` (linear elastic, shear modulus only), ``linear-plastic``
    (von Mises with ``yield_stress``) or ``hydro`` (no strength).
    tensile_failure (Collins only; ``rubblebridge.physics.fracture``): ``none`` (the
    thesis's model as written: tension fails only through Y -> 0 and plastic damage),
    ``pmin`` (hydro tensile limit: D = 1 once p < -tensile_strength), ``principal``
    (D = 1 once the largest principal stress exceeds tensile_strength) or ``grady-kipp``
    (Weibull flaws n(eps) = weibull_k eps^weibull_m per m^3, tensile damage growing as
    d D^(1/3)/dt = crack_speed c_L / h, tension carried as (1 - D) p).
    """

    name: str = "olivine"
    rho0: float = 3214.0
    gamma: float = 1.0
    C1: float = 6220.0
    S1: float = 0.83
    shear_modulus: float = 74.6e9
    Y_i0: float = 90e6
    mu_i: float = 0.8
    Y_M: float = 1500e6
    Y_d0: float = 1.0e6
    mu_d: float = 0.6
    Y_d_lim: float = 2500e6
    eps_fc: float = 1e-4
    B: float = 1e-11           # per Pa (table: 1e-5 per MPa)
    p_c: float = 300e6
    eps_ero: float = 0.9
    eos: str = "mie-gruneisen"
    strength: str = "collins"
    yield_stress: float = 90e6  # for strength = "linear-plastic"
    tensile_failure: str = "none"
    tensile_strength: float = 10e6   # Pa, for pmin / principal
    weibull_k: float = 4e35          # flaws per m^3 (Benz & Asphaug 1999 basalt: 4e29 cm^-3)
    weibull_m: float = 9.0           # Weibull exponent (BA99 basalt)
    crack_speed: float = 0.4         # crack growth speed / longitudinal wave speed
    flaw_seed: float = 1.0           # integer seed of the per-particle flaws (< 2^53)

    EOS_CHOICES = ("mie-gruneisen", "linear")
    STRENGTH_CHOICES = ("collins", "elastic", "linear-plastic", "hydro")
    TENSILE_CHOICES = ("none", "pmin", "principal", "grady-kipp")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type in ("float", float):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                    raise InputError(f"material.{f.name} = {v!r}: must be a finite number")
                object.__setattr__(self, f.name, float(v))
        for k in ("rho0", "C1", "shear_modulus"):
            if getattr(self, k) <= 0:
                raise InputError(f"material.{k} = {getattr(self, k)}: must be > 0")
        for k in ("S1", "gamma", "Y_i0", "mu_i", "Y_M", "Y_d0", "mu_d", "Y_d_lim", "eps_fc", "B", "p_c",
                  "yield_stress"):
            if getattr(self, k) < 0:
                raise InputError(f"material.{k} = {getattr(self, k)}: must be >= 0")
        if not 0 < self.eps_ero:
            raise InputError(f"material.eps_ero = {self.eps_ero}: must be > 0")
        if self.Y_M <= self.Y_i0:
            raise InputError(f"material.Y_M = {self.Y_M}: must be > Y_i0 = {self.Y_i0}")
        if self.eos not in self.EOS_CHOICES:
            raise InputError(f"material.eos = {self.eos!r}: must be one of {list(self.EOS_CHOICES)}")
        if self.strength not in self.STRENGTH_CHOICES:
            raise InputError(f"material.strength = {self.strength!r}: must be one of {list(self.STRENGTH_CHOICES)}")
        if self.tensile_failure not in self.TENSILE_CHOICES:
            raise InputError(f"material.tensile_failure = {self.tensile_failure!r}: must be one of "
                             f"{list(self.TENSILE_CHOICES)}")
        if self.tensile_failure != "none" and self.strength != "collins":
            raise InputError(f"material.tensile_failure = {self.tensile_failure!r}: needs strength = 'collins' "
                             f"(got {self.strength!r})")
        ranges = {"tensile_strength": (1e3, 1e10), "weibull_k": (1.0, 1e80), "weibull_m": (1.0, 50.0),
                  "crack_speed": (1e-3, 1.0), "flaw_seed": (0.0, 2.0**53)}
        for k, (lo, hi) in ranges.items():
            v = getattr(self, k)
            if not lo <= v <= hi:
                raise InputError(f"material.{k} = {v!r}: must be in [{lo:g}, {hi:g}]")
        for k, (hi, unit) in PLAUSIBLE_MAX.items():   # beyond any rock or metal
            v = getattr(self, k)
            if not v <= hi:
                raise InputError(f"material.{k} = {v!r}: must be <= {hi:g}{' ' + unit if unit else ''} "
                                 "(beyond any solid material)")
        if self.flaw_seed != int(self.flaw_seed):
            raise InputError(f"material.flaw_seed = {self.flaw_seed!r}: must be an integer")

    @property
    def bulk_modulus(self) -> float:
        """K = rho0 C1^2 (Pa), the linear-EOS modulus."""
        return self.rho0 * self.C1**2

    @property
    def poisson_ratio(self) -> float:
        K, G = self.bulk_modulus, self.shear_modulus
        return (3 * K - 2 * G) / (2 * (3 * K + G))

    @property
    def longitudinal_wave_speed(self) -> float:
        """sqrt((K + 4G/3)/rho0), m/s."""
        return float(np.sqrt((self.bulk_modulus + 4.0 * self.shear_modulus / 3.0) / self.rho0))

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any] | None, *, where: str = "material") -> "Material":
        """From a run-file table: ``name`` picks a shipped material, other keys override."""
        mapping = dict(mapping or {})
        name = mapping.pop("name", "olivine")
        if name not in MATERIALS:
            raise InputError(f"{where}.name = {name!r}: unknown material; shipped: {', '.join(MATERIALS)}")
        base = MATERIALS[name]
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(mapping) - names)
        if unknown:
            raise InputError(f"{where}.{unknown[0]}: unknown key; valid keys are: name, "
                             + ", ".join(sorted(names - {'name'})))
        try:
            return dataclasses.replace(base, **mapping)
        except InputError as e:
            raise InputError(str(e).replace("material.", f"{where}.", 1)) from None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


#: upper bounds (value, unit) of the material constants: an order of magnitude or more above any
#: rock, metal or ice (the lower bounds are checked above)
PLAUSIBLE_MAX = {"rho0": (1e5, "kg/m^3"), "gamma": (10.0, ""), "C1": (1e5, "m/s"), "S1": (10.0, ""),
                 "shear_modulus": (1e13, "Pa"), "Y_i0": (1e13, "Pa"), "Y_M": (1e13, "Pa"), "Y_d0": (1e13, "Pa"),
                 "Y_d_lim": (1e13, "Pa"), "yield_stress": (1e13, "Pa"), "p_c": (1e13, "Pa"), "mu_i": (10.0, ""),
                 "mu_d": (10.0, ""), "eps_fc": (1e30, ""), "B": (1e-3, "per Pa"), "eps_ero": (1e3, "")}
#: (eps_fc up to 1e30: the verification problems switch Ivanov damage off with eps_fc = 1e30)

#: the olivine proxy of MODEL.md §7 (Table 2.2 of the thesis) as written: the equations the
#: verification problems check (no tensile failure criterion beyond Y -> 0 and Ivanov damage)
OLIVINE = Material()
#: the shipped default ``olivine``: the same table with Grady-Kipp flaw damage (Benz & Asphaug
#: 1999 basalt Weibull k = 4e35 m^-3, m = 9; MODEL.md §7a), the variant the reproduction study
#: chose (README "Material: the published outcomes")
OLIVINE_DEFAULT = dataclasses.replace(OLIVINE, tensile_failure="grady-kipp")
#: the thesis's model as written, by name
OLIVINE_THESIS = dataclasses.replace(OLIVINE, name="olivine-thesis")
MATERIALS: dict[str, Material] = {"olivine": OLIVINE_DEFAULT, "olivine-thesis": OLIVINE_THESIS}
