"""The simulant's stage data: PebbleSet -> Aggregate -> Excised (with a Shape) -> Body.

Part of :mod:`rubblebridge.model` (import from there). All SI; arrays validated and read-only.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..arrays import check_lengths as _check_n, freeze_fields as _freeze_fields, frozen_array as _arr  # noqa: F401
from ..errors import InputError
# the materials live in their own module; re-exported here (the public path of the stage data)
from ..material import MATERIALS, OLIVINE, OLIVINE_DEFAULT, OLIVINE_THESIS, Material  # noqa: F401

if TYPE_CHECKING:  # pragma: no cover
    from ..geometry import Shape

# particle flag bits (Body.flags)
FLAG_CONTACT = 1      #: within one h of another pebble (contact zone)
FLAG_ERODED = 2       #: removed by erosion / failure (kept in arrays, ignored by analysis)

TARGET, PROJECTILE = 0, 1  #: Body.body_id values
OUTSIDE, INSIDE, GRAZING = 0, 1, 2  #: Excised.status values (OUTSIDE: dropped, never stored)


# --------------------------------------------------------------------------- pebbles


@dataclass(frozen=True)
class PebbleSet:
    """Spherical pebbles before aggregation.

    radius (N,) m; density kg/m^3 (grain density); position (N,3) m and
    velocity (N,3) m/s (initial cloud, zeros when not yet placed).
    """

    radius: np.ndarray
    density: float
    position: np.ndarray | None = None
    velocity: np.ndarray | None = None

    def __post_init__(self) -> None:
        _freeze_fields(self, {"radius": (np.float64, (-1,)), "position": (np.float64, (-1, 3)),
                              "velocity": (np.float64, (-1, 3))})
        n = self.radius.shape[0]
        if n < 1:
            raise InputError("PebbleSet.radius: must hold at least 1 pebble")
        if np.any(self.radius <= 0):
            raise InputError("PebbleSet.radius: all radii must be > 0")
        if not (np.isfinite(self.density) and self.density > 0):
            raise InputError(f"PebbleSet.density = {self.density}: must be > 0")
        if self.position is None:
            object.__setattr__(self, "position", _arr("position", np.zeros((n, 3)), np.float64, (-1, 3)))
        if self.velocity is None:
            object.__setattr__(self, "velocity", _arr("velocity", np.zeros((n, 3)), np.float64, (-1, 3)))
        _check_n(self, ("position", "velocity"), n)

    @property
    def n(self) -> int:
        return int(self.radius.shape[0])

    @property
    def mass(self) -> np.ndarray:
        """kg"""
        return self.density * (4.0 / 3.0) * np.pi * self.radius**3


@dataclass(frozen=True)
class Aggregate:
    """A settled gravitational aggregate of pebbles.

    position (N,3) m, velocity (N,3) m/s, radius (N,) m, mass (N,) kg;
    time: simulated time s; summary: flat diagnostics with units in the keys
    (``packing_fraction``, ``ke_over_pe``, ``max_overlap_rel``, ...);
    profiles: named 1-D arrays (e.g. ``shell_r_m``, ``shell_median_mass_kg``).
    """

    position: np.ndarray
    velocity: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    density: float
    time: float = 0.0
    summary: dict = field(default_factory=dict)
    profiles: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        _freeze_fields(self, {"position": (np.float64, (-1, 3)), "velocity": (np.float64, (-1, 3)),
                              "radius": (np.float64, (-1,)), "mass": (np.float64, (-1,))})
        _check_n(self, ("velocity", "radius", "mass"), self.position.shape[0])
        if np.any(self.radius <= 0) or np.any(self.mass <= 0):
            raise InputError("Aggregate: radii and masses must be > 0")

    @property
    def n(self) -> int:
        return int(self.radius.shape[0])

    @property
    def centre_of_mass(self) -> np.ndarray:
        return (self.mass[:, None] * self.position).sum(0) / self.mass.sum()


# --------------------------------------------------------------------------- excised


@dataclass(frozen=True)
class Excised:
    """Pebbles of an aggregate that lie in (or are cut by) a shape (MODEL.md §5).

    shape: the :class:`~rubblebridge.geometry.Shape` in the body frame (its volume centroid at
    the origin); position (K,3) m pebble centres in the body frame; radius (K,) m after the
    common scale factor; status (K,) int8 (INSIDE 1, GRAZING 2); inside_volume (K,) m^3 of each
    pebble's part inside the shape; equivalent_radius (K,) m of that part; pebble_id (K,) int32
    index into the aggregate (the forced pebble, if any, gets id ``aggregate.n``); radius_scale:
    the factor s; origin (3,) m: the excision centre in the aggregate frame (body = aggregate -
    origin); summary: flat numbers (keys in :mod:`rubblebridge.excise`).
    """

    shape: "Shape"
    position: np.ndarray
    radius: np.ndarray
    status: np.ndarray
    inside_volume: np.ndarray
    equivalent_radius: np.ndarray
    pebble_id: np.ndarray
    radius_scale: float = 1.0
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    summary: dict = field(default_factory=dict, compare=False)

    ARRAYS = {"position": (np.float64, (-1, 3)), "radius": (np.float64, (-1,)), "status": (np.int8, (-1,)),
              "inside_volume": (np.float64, (-1,)), "equivalent_radius": (np.float64, (-1,)),
              "pebble_id": (np.int32, (-1,))}

    def __post_init__(self) -> None:
        _freeze_fields(self, self.ARRAYS)
        object.__setattr__(self, "origin", _arr("Excised.origin", self.origin, np.float64, (3,)))
        _check_n(self, tuple(self.ARRAYS), self.position.shape[0])
        if np.any(self.radius <= 0):
            raise InputError("Excised.radius: all radii must be > 0")
        if not np.all(np.isin(self.status, (INSIDE, GRAZING))):
            raise InputError("Excised.status: must be 1 (inside) or 2 (grazing)")
        object.__setattr__(self, "radius_scale", float(self.radius_scale))

    @property
    def n(self) -> int:
        return int(self.radius.shape[0])


# --------------------------------------------------------------------------- body


@dataclass(frozen=True)
class Body:
    """SPH particles (one body, or target + projectile concatenated).

    position (N,3) m; velocity (N,3) m/s; mass (N,) kg; h (N,) m smoothing
    length; density (N,) kg/m^3; energy (N,) J/kg specific internal energy;
    material_id (N,) int32; pebble_id (N,) int32 (-1 = none); body_id (N,) int8
    (0 target, 1 projectile); damage (N,) in [0, 1]; flags (N,) uint8 bit set
    (FLAG_CONTACT, FLAG_ERODED); spacing: lattice spacing dx m; summary: flat
    numbers of the stage that made it (units in the key names).
    """

    position: np.ndarray
    velocity: np.ndarray
    mass: np.ndarray
    h: np.ndarray
    density: np.ndarray
    energy: np.ndarray
    material_id: np.ndarray
    pebble_id: np.ndarray
    body_id: np.ndarray
    damage: np.ndarray
    flags: np.ndarray
    spacing: float
    summary: dict = field(default_factory=dict, compare=False)

    ARRAYS = {"position": (np.float64, (-1, 3)), "velocity": (np.float64, (-1, 3)),
              "mass": (np.float64, (-1,)), "h": (np.float64, (-1,)), "density": (np.float64, (-1,)),
              "energy": (np.float64, (-1,)), "material_id": (np.int32, (-1,)),
              "pebble_id": (np.int32, (-1,)), "body_id": (np.int8, (-1,)),
              "damage": (np.float64, (-1,)), "flags": (np.uint8, (-1,))}

    def __post_init__(self) -> None:
        _freeze_fields(self, self.ARRAYS)
        _check_n(self, tuple(self.ARRAYS), self.position.shape[0])
        if np.any(self.mass <= 0) or np.any(self.h <= 0) or np.any(self.density <= 0):
            raise InputError("Body: mass, h and density must be > 0")
        if np.any((self.damage < 0) | (self.damage > 1)):
            raise InputError("Body.damage: must lie in [0, 1]")
        if not (np.isfinite(self.spacing) and self.spacing > 0):
            raise InputError(f"Body.spacing = {self.spacing}: must be > 0")

    @classmethod
    def from_arrays(cls, position, mass, h, density, *, spacing: float, velocity=None, energy=None,
                    material_id=None, pebble_id=None, body_id=None, damage=None, flags=None) -> "Body":
        """Build with defaults for the optional per-particle fields."""
        n = np.shape(position)[0]
        z = np.zeros(n)
        return cls(position=position, velocity=np.zeros((n, 3)) if velocity is None else velocity,
                   mass=np.broadcast_to(mass, (n,)), h=np.broadcast_to(h, (n,)),
                   density=np.broadcast_to(density, (n,)),
                   energy=z if energy is None else energy,
                   material_id=np.zeros(n, np.int32) if material_id is None else material_id,
                   pebble_id=np.full(n, -1, np.int32) if pebble_id is None else pebble_id,
                   body_id=np.zeros(n, np.int8) if body_id is None else np.broadcast_to(body_id, (n,)),
                   damage=z if damage is None else damage,
                   flags=np.zeros(n, np.uint8) if flags is None else flags, spacing=spacing)

    @property
    def n(self) -> int:
        return int(self.position.shape[0])

    @property
    def volume(self) -> np.ndarray:
        """m^3 per particle (mass / density)."""
        return self.mass / self.density

    @property
    def total_mass(self) -> float:
        return float(self.mass.sum())

    def select(self, mask: np.ndarray) -> "Body":
        return dataclasses.replace(self, **{k: getattr(self, k)[mask] for k in self.ARRAYS})

    def replace(self, **changes: Any) -> "Body":
        return dataclasses.replace(self, **changes)

    @staticmethod
    def concatenate(*bodies: "Body") -> "Body":
        sp = bodies[0].spacing
        return Body(**{k: np.concatenate([getattr(b, k) for b in bodies]) for k in Body.ARRAYS}, spacing=sp,
                    summary={})
