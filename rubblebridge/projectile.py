"""The projectile (MODEL.md §6): a monolithic sphere aimed at a point of the target.

    setup = make_impact(target_body, shape, material, ImpactOptions(radius=10, speed=5000, angle_deg=45))
    impact_summary(setup)  # {"q_J_per_kg": ..., "q_erg_per_g": ..., ...}

Geometry (body frame of the shape, SI):

* impact point p: where the ray from the origin along the direction
  (``lon_deg``/``lat_deg`` or ``direction``; default +x) leaves the shape;
  n = outward surface normal at p;
* velocity v = speed (cos(a) (-n) + sin(a) t), a = ``angle_deg`` between v and
  the inward normal (0 = head-on); t is the unit tangent at azimuth
  ``azimuth_deg`` measured from local north (the +z axis projected on the
  tangent plane; +y where n is parallel to z) towards east (z x n);
* the projectile's leading point (its centre minus R_imp n) travels along v and
  starts ``height`` above the tangent plane at p, so it would reach p itself:
  centre c = p + R_imp n - v/|v| height / cos(a).

The projectile is cut from the target's lattice type and spacing (sites within
R_imp of its centre), same particle mass, density rho0 and h; body_id 1.
Q = 0.5 M_imp v^2 / M_target with the particle masses summed.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import InputError
from .lattice import LATTICES, sites_in_ball
from .model import PROJECTILE, Body, ImpactSetup, Material
from .options import Options, opt
from .geometry import unit_vector
from .shapes import check_surface_point, lonlat_to_direction

log = logging.getLogger("rubblebridge.projectile")


lonlat_direction = lonlat_to_direction  # unit vector (cos lat cos lon, cos lat sin lon, sin lat)


@dataclass(frozen=True)
class ImpactOptions(Options):
    """Options of the projectile / impact setup (run-file table ``[impact]``). SI units."""

    radius: float = opt(gt=0.0, doc="projectile radius R_imp", unit="m")
    speed: float = opt(gt=0.0, doc="impact speed |v|", unit="m/s")
    angle_deg: float = opt(0.0, ge=0.0, lt=90.0, doc="angle between velocity and inward surface normal "
                                                     "(0 = head-on)", unit="deg")
    azimuth_deg: float = opt(0.0, ge=-360.0, le=360.0, doc="direction of the velocity's tangential part, "
                                                           "from local north towards east", unit="deg")
    lon_deg: float | None = opt(None, ge=-360.0, le=360.0, doc="longitude of the impact point", unit="deg")
    lat_deg: float | None = opt(None, ge=-90.0, le=90.0, doc="latitude of the impact point", unit="deg")
    direction: tuple[float, float, float] | None = opt(None, scale_free=True, doc="direction of the impact point from the "
                                                                 "body centre (default +x)")
    height: float | None = opt(None, ge=0.0, doc="gap between the projectile's leading point and the "
                                                 "tangent plane at t = 0 (default 2 h + dx)", unit="m")
    lattice: str = opt("auto", choices=("auto",) + LATTICES,
                       doc="projectile lattice; auto = the target's (from its summary)")

    def validate(self) -> None:
        check_surface_point("impact", self.lon_deg, self.lat_deg, self.direction)

    def unit_direction(self) -> np.ndarray:
        if self.direction is not None:
            return unit_vector(self.direction)
        if self.lon_deg is not None:
            return lonlat_direction(self.lon_deg, self.lat_deg)
        return np.array([1.0, 0.0, 0.0])


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(north, east) unit tangents at outward normal n: north = +z projected, east = z x n."""
    z = np.array([0.0, 0.0, 1.0])
    east = np.cross(z, n)
    if np.linalg.norm(east) < 1e-9:  # at a pole: east = y x n, north = +/-y
        east = np.cross(np.array([0.0, 1.0, 0.0]), n)
    east /= np.linalg.norm(east)
    north = np.cross(n, east)
    return north / np.linalg.norm(north), east


def impact_geometry(shape: Any, opts: ImpactOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(impact point p (3,) m, outward unit normal n (3,), unit velocity direction (3,))."""
    d = opts.unit_direction()
    p = np.asarray(shape.surface_point(d), float).reshape(3)
    n = np.asarray(shape.surface_normal(p), float).reshape(3)
    n = n / np.linalg.norm(n)
    if np.dot(n, p) <= 0 and np.linalg.norm(p) > 0:
        log.warning("impact: surface normal at the impact point points inwards relative to the centre")
    a = math.radians(opts.angle_deg)
    north, east = tangent_basis(n)
    az = math.radians(opts.azimuth_deg)
    t = math.cos(az) * north + math.sin(az) * east
    vdir = math.cos(a) * (-n) + math.sin(a) * t
    return p, n, vdir / np.linalg.norm(vdir)


def _target_lattice(target: Body, opts: ImpactOptions) -> str:
    if opts.lattice != "auto":
        return opts.lattice
    s = target.summary or {}
    if "hcp" in s:
        return "hcp" if int(s["hcp"]) else "cubic"
    vs = s.get("site_volume_m3")
    if vs is not None and math.isclose(vs, target.spacing**3 / math.sqrt(2.0), rel_tol=1e-9):
        return "hcp"
    return "cubic"


def make_impact(target: Body, shape: Any, material: Material, opts: ImpactOptions) -> ImpactSetup:
    """Target body + projectile sphere -> :class:`ImpactSetup` (SI).

    ``shape`` is the target's shape in the body frame (``surface_point``,
    ``surface_normal``); ``material`` the one material of target and projectile.
    """
    if not isinstance(opts, ImpactOptions):
        raise InputError(f"make_impact: opts must be ImpactOptions, got {type(opts).__name__}")
    if target.n == 0:
        raise InputError("make_impact: the target body has no particles")
    dx = float(target.spacing)
    lattice = _target_lattice(target, opts)
    h = float(np.median(target.h))
    if opts.radius < dx:
        raise InputError(f"impact.radius = {opts.radius}: must be >= the lattice spacing dx = {dx} m "
                         "(a projectile of at least a few particles)")
    s = target.summary or {}
    m_p = float(s.get("particle_mass_kg", material.rho0 * (dx**3 if lattice == "cubic"
                                                            else dx**3 / math.sqrt(2.0))))
    p, n, vdir = impact_geometry(shape, opts)
    height = opts.height if opts.height is not None else 2.0 * h + dx
    a = math.radians(opts.angle_deg)
    centre = p + opts.radius * n - vdir * height / math.cos(a)
    rel = sites_in_ball(opts.radius, dx, lattice)
    x = rel + centre
    npj = x.shape[0]
    v = opts.speed * vdir
    proj = Body.from_arrays(x, m_p, h, material.rho0, spacing=dx, velocity=np.tile(v, (npj, 1)),
                            body_id=np.full(npj, PROJECTILE, np.int8))
    from scipy.spatial import cKDTree

    gap = float(cKDTree(target.position).query(x, k=1)[0].min())
    if gap < 2.0 * h:
        log.warning("impact: closest projectile-target particle distance %.4g m is below the kernel "
                    "support 2h = %.4g m at t = 0 (increase impact.height)", gap, 2.0 * h)
    m_imp = proj.total_mass
    m_t = target.total_mass
    q = 0.5 * m_imp * opts.speed**2 / m_t
    if np.any(target.material_id != 0):
        raise InputError("make_impact: the target uses several materials; only material 0 is supported")
    body = Body.concatenate(target, proj)
    summary: dict[str, Any] = {}
    summary.update({
        "q_J_per_kg": q, "q_erg_per_g": q * 1e4, "projectile_mass_kg": m_imp, "target_mass_kg": m_t,
        "n_projectile": npj, "n_target": target.n, "speed_m_s": float(opts.speed),
        "angle_deg": float(opts.angle_deg), "azimuth_deg": float(opts.azimuth_deg),
        "projectile_radius_m": float(opts.radius), "height_m": float(height),
        "min_gap_m": gap,
    })
    for name, vec in (("impact_point", p), ("surface_normal", n), ("projectile_centre", centre)):
        unit = "" if name == "surface_normal" else "_m"
        summary.update({f"{name}_{c}{unit}": float(vec[i]) for i, c in enumerate("xyz")})
    body = dataclasses.replace(body, summary=summary)
    log.info("impact: R_imp = %.4g m (%d particles, %.4g kg), v = %.4g m/s at %.1f deg; Q = %.5g J/kg",
             opts.radius, npj, m_imp, opts.speed, opts.angle_deg, q)
    return ImpactSetup(body=body, materials=(material,), impact_point=p, impact_velocity=v,
                       target_mass=m_t, projectile_mass=m_imp, q_J_per_kg=q)


def impact_summary(setup: ImpactSetup) -> dict[str, float]:
    """Flat numbers of an impact setup (SI; Q also in erg/g = 1e4 J/kg)."""
    s = setup.body.summary or {}
    npj = int(np.count_nonzero(setup.body.body_id == PROJECTILE))
    speed = float(np.linalg.norm(setup.impact_velocity))
    if "angle_deg" in s:
        angle = float(s["angle_deg"])
    else:  # fall back to the radial direction as the normal
        pn = np.linalg.norm(setup.impact_point)
        angle = (math.degrees(math.acos(np.clip(-setup.impact_velocity @ setup.impact_point / (pn * speed),
                                                 -1, 1))) if pn > 0 and speed > 0 else float("nan"))
    return {"q_J_per_kg": float(setup.q_J_per_kg), "q_erg_per_g": float(setup.q_erg_per_g),
            "projectile_mass_kg": float(setup.projectile_mass), "target_mass_kg": float(setup.target_mass),
            "n_projectile": npj, "speed_m_s": speed, "angle_deg": angle}
