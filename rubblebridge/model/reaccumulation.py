"""The re-accumulation's stage data: HandOff (the impact's end state as spheres) ->
Reaccumulation (their gravitational re-accumulation). Part of :mod:`rubblebridge.model`; the
hand-off itself and the cluster helpers are :mod:`rubblebridge.reaccumulate`. SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..constants import G_SI
from ..errors import InputError


@dataclass(frozen=True)
class HandOff:
    """The impact's end state as spheres (B bodies).

    mass_kg (B,); radius_m (B,) volume-equivalent; position_m (B,3), velocity_m_s (B,3):
    centre of mass and its velocity, in the frame of the snapshot; n_particles (B,) SPH
    particles in each; fragment_id (B,) the analysis fragment (-1: a free particle);
    target_mass_kg, total_mass_kg (eroded particles included), eroded_mass_kg;
    target_radius_m (sqrt(5/3) r_g of the target at t = 0); t_ff_s = sqrt(R^3 / (G M));
    time_s: the snapshot's time; G (m^3 kg^-1 s^-2)."""

    mass_kg: np.ndarray
    radius_m: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    n_particles: np.ndarray
    fragment_id: np.ndarray
    target_mass_kg: float
    total_mass_kg: float
    eroded_mass_kg: float
    target_radius_m: float
    t_ff_s: float
    time_s: float = 0.0
    G: float = G_SI

    def __post_init__(self) -> None:
        n = np.asarray(self.mass_kg).shape[0]
        for f, shape in (("mass_kg", (n,)), ("radius_m", (n,)), ("position_m", (n, 3)),
                         ("velocity_m_s", (n, 3)), ("n_particles", (n,)), ("fragment_id", (n,))):
            a = np.array(getattr(self, f), dtype=np.int64 if f in ("n_particles", "fragment_id") else np.float64)
            if a.shape != shape:
                raise InputError(f"HandOff.{f}: shape {a.shape}, must be {shape}")
            a.setflags(write=False)
            object.__setattr__(self, f, a)
        if n and (np.any(self.mass_kg <= 0) or np.any(self.radius_m <= 0)):
            raise InputError("HandOff: masses and radii must be > 0")
        if not (self.target_mass_kg > 0 and self.target_radius_m > 0 and self.t_ff_s > 0):
            raise InputError(f"HandOff: target_mass_kg = {self.target_mass_kg}, target_radius_m = "
                             f"{self.target_radius_m}, t_ff_s = {self.t_ff_s}: must be > 0")

    @property
    def n(self) -> int:
        return int(self.mass_kg.shape[0])

    @classmethod
    def from_spheres(cls, mass, radius, position, velocity, *, target_mass: float | None = None,
                     target_radius: float | None = None, G: float = G_SI) -> "HandOff":
        """A hand-off of given spheres (tests, benchmarks): target = all of them by default,
        its radius the volume-equivalent radius of their total volume over a 0.6 packing."""
        m = np.asarray(mass, float)
        r = np.asarray(radius, float)
        M = float(m.sum()) if target_mass is None else float(target_mass)
        R = float((np.sum(r**3) / 0.6) ** (1 / 3)) if target_radius is None else float(target_radius)
        return cls(m, r, position, velocity, np.ones(m.size, np.int64), np.arange(m.size), M, float(m.sum()), 0.0,
                   R, math.sqrt(R**3 / (G * M)), 0.0, G)


@dataclass(frozen=True)
class Reaccumulation:
    """Outcome of a re-accumulation (F final bodies; merged bodies count once).

    mass_kg, radius_m (F,); position_m, velocity_m_s (F,3) at the end, or at removal for
    bodies that escaped (hand-off frame); escaped (F,) bool: taken out of the integration as
    leaving; cluster_id (F,) contact cluster (0 = largest remnant, -1 escaped); bound (F,)
    bound to the largest remnant (:func:`bound_to_largest`); body_of (B,) the final body each
    hand-off body ended in; history: per-segment arrays (``t_s``, ``m_lr_fraction`` largest
    cluster, ``largest_body_fraction``, ``n_bodies`` integrated, ``dt_s``); summary: flat
    numbers (units in the key names)."""

    mass_kg: np.ndarray
    radius_m: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    escaped: np.ndarray
    cluster_id: np.ndarray
    bound: np.ndarray
    body_of: np.ndarray
    history: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.mass_kg.shape[0])
