"""Pre-impact shape edits on meshes (MODEL.md §5): crater fill and region levelling.

Both select the vertices within ``radius`` of a centre on the surface, fit a
plane, move the selected vertices onto it along its normal and blend the
displacement smoothly (a C1 smoothstep) to zero over a ring of width
``blend * radius`` outside the selection. Only vertices move, so the mesh stays
watertight with the same connectivity; an edit that would flip a face is
refused. Each returns ``(new_shape, volume_change_m3)``.

* crater fill: plane least-squares fitted to the selected vertices, then lifted
  along its outward normal by ``lift`` m (default ``None``: to the mean height of
  the rim, the outer ``rim_width`` fraction of the selection). With ``raise_only``
  (default) only the vertices below the plane move, outwards (a pure fill: on a
  curved body a plane through the rim would otherwise also cut the convex cap).
* level: plane fitted to the border of the region (the outer ``rim_width``
  fraction), no lift.

Centres are in the body frame (m) or planetocentric lon/lat (deg), the surface
point being the last exit of the ray from the origin.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .errors import InputError
from .options import Options, opt
from .geometry import Shape, check_surface_point, lonlat_to_direction

log = logging.getLogger("rubblebridge.edits")


@dataclass(frozen=True)
class _EditOptions(Options):
    radius: float = opt(gt=0.0, doc="radius of the edited region", unit="m")
    type: str = opt("crater_fill", choices=("crater_fill", "level"), doc="edit kind")
    lon_deg: float | None = opt(None, ge=-360.0, le=360.0, doc="longitude of the centre", unit="deg")
    lat_deg: float | None = opt(None, ge=-90.0, le=90.0, doc="latitude of the centre", unit="deg")
    centre: tuple[float, float, float] | None = opt(None, doc="centre in the body frame", unit="m")
    blend: float = opt(0.3, ge=0.0, le=2.0, doc="width of the blending ring, in units of radius")
    rim_width: float = opt(0.2, gt=0.0, le=1.0, doc="outer fraction of the region used as its rim/border")

    def validate(self) -> None:
        check_surface_point("edit", self.lon_deg, self.lat_deg, self.centre, vector_key="centre", required=True)

    def centre_point(self, shape: Shape) -> np.ndarray:
        if self.centre is not None:
            return np.asarray(self.centre, float)
        return shape.surface_point(lonlat_to_direction(self.lon_deg, self.lat_deg))


@dataclass(frozen=True)
class CraterFillOptions(_EditOptions):
    """``{type = "crater_fill", lon_deg, lat_deg (or centre), radius, lift, blend, rim_width}``."""

    type: str = opt("crater_fill", choices=("crater_fill",), doc="edit kind")
    lift: float | None = opt(None, doc="lift of the fitted plane along its normal (default: rim level)", unit="m")
    raise_only: bool = opt(True, doc="only move vertices outwards (fill without cutting high points)")


@dataclass(frozen=True)
class LevelOptions(_EditOptions):
    """``{type = "level", lon_deg, lat_deg (or centre), radius, blend, rim_width}``."""

    type: str = opt("level", choices=("level",), doc="edit kind")


EDITS = {"crater_fill": CraterFillOptions, "level": LevelOptions}


def parse_edit(table: Mapping[str, Any], where: str = "shape.edits") -> Options:
    if not isinstance(table, Mapping):
        raise InputError(f"{where} = {table!r}: must be a table with a 'type' key")
    t = table.get("type")
    if t not in EDITS:
        raise InputError(f"{where}.type = {t!r}: must be one of {list(EDITS)}")
    return EDITS[t].from_mapping(table, where=where)


def _fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = points.mean(0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    return c, vt[2]


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _flatten(shape: Shape, centre: np.ndarray, radius: float, *, plane_from: str, lift: float | None,
             blend: float, rim_width: float, what: str, raise_only: bool = False) -> tuple[Shape, float, dict]:
    if shape.kind != "mesh":
        shape = shape.to_mesh()
    v = shape.vertices
    r = np.linalg.norm(v - centre, axis=1)
    sel = r <= radius
    n_sel = int(sel.sum())
    if n_sel < 3:
        raise InputError(f"{what}: only {n_sel} vertices lie within radius = {radius:g} m of the centre "
                         f"{np.round(centre, 3).tolist()} m; the region must hold at least 3 (mesh edge "
                         f"length is about {np.median(np.linalg.norm(v[shape.faces[:, 0]] - v[shape.faces[:, 1]], axis=1)):.3g} m)")
    rim = sel & (r >= (1.0 - rim_width) * radius)
    if rim.sum() < 3:
        rim = sel
    fit_pts = v[rim] if plane_from == "rim" else v[sel]
    p0, n = _fit_plane(fit_pts)
    if n @ (centre - shape.centroid) < 0:   # outward
        n = -n
    h = (v - p0) @ n                          # height above the plane
    if lift is None:
        lift = float(h[rim].mean()) if plane_from == "all" else 0.0
    target = lift - h                         # displacement along n onto the lifted plane
    if raise_only:
        target = np.maximum(target, 0.0)
    w = np.where(sel, 1.0, 0.0)
    if blend > 0:
        ring = (~sel) & (r < radius * (1 + blend))
        w[ring] = 1.0 - _smoothstep((r[ring] - radius) / (blend * radius))
    new_v = v + (w * target)[:, None] * n
    # refuse face flips (a fold-over would make the surface self-intersect)
    tri0, tri1 = v[shape.faces], new_v[shape.faces]
    n0 = np.cross(tri0[:, 1] - tri0[:, 0], tri0[:, 2] - tri0[:, 0])
    n1 = np.cross(tri1[:, 1] - tri1[:, 0], tri1[:, 2] - tri1[:, 0])
    moved = np.any(w[shape.faces] > 0, axis=1)
    flipped = int(((n0 * n1).sum(1) <= 0)[moved].sum())
    if flipped:
        raise InputError(f"{what}: the edit would fold {flipped} faces over (radius = {radius:g} m, "
                         f"lift = {lift:g} m); use a smaller radius or a wider blend")
    new = dataclasses.replace(shape, vertices=new_v)
    dv = new.volume - shape.volume
    tm = new.trimesh
    if not tm.is_watertight:  # cannot happen (connectivity unchanged), kept as a guard
        raise InputError(f"{what}: result is not watertight")
    diag = {"n_vertices_selected": n_sel, "n_vertices_blended": int(((w > 0) & ~sel).sum()),
            "lift_m": float(lift), "plane_normal": n.tolist(),
            "max_displacement_m": float(np.abs(w * target).max())}
    log.info("%s: %d vertices projected, %d blended, lift %.4g m, volume change %.6g m^3",
             what, n_sel, diag["n_vertices_blended"], lift, dv)
    return new, float(dv), diag


def crater_fill(shape: Shape, centre, radius: float, lift: float | None = None, *, blend: float = 0.3,
                rim_width: float = 0.2, raise_only: bool = True) -> tuple[Shape, float]:
    """Fill a crater: plane fitted to the vertices within ``radius`` m of ``centre`` (3,) m,
    lifted by ``lift`` m (None: to the rim's mean height), selected vertices projected onto it
    (only outwards with ``raise_only``).

    Returns (shape, volume change m^3).
    """
    new, dv, _ = _flatten(shape, np.asarray(centre, float), float(radius), plane_from="all", lift=lift,
                          blend=blend, rim_width=rim_width, what="crater_fill",
                          raise_only=raise_only)
    return new, dv


def level_region(shape: Shape, centre, radius: float, *, blend: float = 0.3,
                 rim_width: float = 0.2) -> tuple[Shape, float]:
    """Level a region: plane fitted to the border (outer ``rim_width`` of the region), no lift.

    Returns (shape, volume change m^3).
    """
    new, dv, _ = _flatten(shape, np.asarray(centre, float), float(radius), plane_from="rim", lift=None,
                          blend=blend, rim_width=rim_width, what="level")
    return new, dv


def apply_edit(shape: Shape, e: Options) -> tuple[Shape, float]:
    """Apply a parsed edit (:class:`CraterFillOptions` or :class:`LevelOptions`)."""
    c = e.centre_point(shape)
    if e.type == "crater_fill":
        return crater_fill(shape, c, e.radius, e.lift, blend=e.blend, rim_width=e.rim_width,
                           raise_only=e.raise_only)
    return level_region(shape, c, e.radius, blend=e.blend, rim_width=e.rim_width)
