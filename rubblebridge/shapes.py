"""Target shapes: sphere, ellipsoid and closed triangle meshes (MODEL.md §5).

    shape = load_shape(ShapeOptions.from_mapping(table, where="shape"), base_dir)
    shape.volume, shape.equivalent_radius, shape.contains(points)

A :class:`Shape` is a frozen dataclass holding only arrays, numbers, strings
and dicts (the run archive stores it field by field). Analytic shapes carry
``semi_axes``, ``centre`` and ``rotation`` (body = centre + rotation @ principal);
meshes carry ``vertices`` (V,3) m and ``faces`` (F,3), outward-oriented and
watertight. Everything in metres.

Mesh files (:func:`read_mesh`): OBJ (own parser: leading white space, ``f a/b/c``,
polygons, negative and 0-based indices), PDS ``.tab`` plate files (``v``/``f``
rows, 1-based), the ``nv nf`` text format (Eros) and, through trimesh, PLY/STL.
Coordinates are km or m (``units``).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .edits import apply_edit, parse_edit
from .errors import InputError
# the geometry and the mesh files live in their own modules; their names stay importable from here
from .geometry import (KINDS, Shape, check_surface_point, direction_to_lonlat, lonlat_to_direction,  # noqa: F401
                       mesh_volume_centroid, rotation_matrix)
from .meshio import MAX_HOLE_EDGES, UNITS, check_mesh, read_mesh  # noqa: F401
from .options import Options, opt

log = logging.getLogger("rubblebridge.shapes")

__all__ = ["KINDS", "UNITS", "MAX_HOLE_EDGES", "Shape", "ShapeOptions", "check_mesh", "check_surface_point",
           "direction_to_lonlat", "load_shape", "lonlat_to_direction", "mesh_volume_centroid", "read_mesh",
           "rotation_matrix"]


@dataclass(frozen=True)
class ShapeOptions(Options):
    """Run-file table ``[shape]``.

    Order of operations: read (``units`` -> m), centre on the volume centroid,
    apply ``edits`` (in the model's frame and size), re-centre, scale
    (``scale_to_volume`` or ``scale_to_radius``), rotate (``rotation_deg``).
    """

    kind: str = opt("sphere", choices=KINDS, doc="shape kind")
    radius: float | None = opt(None, gt=0.0, doc="sphere radius", unit="m")
    semi_axes: tuple[float, float, float] | None = opt(None, gt=0.0, doc="ellipsoid semi-axes", unit="m")
    path: str | None = opt(None, doc="mesh file, relative to the run file's folder")
    units: str = opt("km", choices=tuple(UNITS), doc="length unit of the mesh file")
    scale_to_volume: float | None = opt(None, gt=0.0, doc="scale to this volume", unit="m^3")
    scale_to_radius: float | None = opt(None, gt=0.0, doc="scale to this volume-equivalent radius", unit="m")
    rotation_deg: tuple[float, float, float] | None = opt(None, doc="extrinsic x-y-z Euler angles", unit="deg")
    edits: tuple = opt((), doc="list of edit tables: {type = 'crater_fill' | 'level', ...}")
    repair: bool = opt(True, doc="repair a non-watertight mesh when trimesh can (with a warning)")

    def validate(self) -> None:
        if self.kind == "sphere" and self.radius is None:
            raise InputError("shape.radius: required for kind = 'sphere' (m)")
        if self.kind == "ellipsoid" and self.semi_axes is None:
            raise InputError("shape.semi_axes: required for kind = 'ellipsoid' ([a, b, c] m)")
        if self.kind == "mesh" and not self.path:
            raise InputError("shape.path: required for kind = 'mesh' (mesh file)")
        if self.kind != "sphere" and self.radius is not None:
            raise InputError(f"shape.radius: only for kind = 'sphere' (kind = {self.kind!r})")
        if self.kind != "ellipsoid" and self.semi_axes is not None:
            raise InputError(f"shape.semi_axes: only for kind = 'ellipsoid' (kind = {self.kind!r})")
        if self.kind != "mesh" and self.path is not None:
            raise InputError(f"shape.path: only for kind = 'mesh' (kind = {self.kind!r})")
        if self.scale_to_volume is not None and self.scale_to_radius is not None:
            raise InputError("shape: give at most one of scale_to_volume and scale_to_radius")
        parsed = tuple(e if isinstance(e, Options) else parse_edit(e, where=f"shape.edits[{i}]")
                       for i, e in enumerate(self.edits))
        object.__setattr__(self, "edits", parsed)

    def to_dict(self) -> dict[str, Any]:
        d = super().to_dict()
        d["edits"] = [e.to_dict() for e in self.edits]
        return d


def load_shape(opts: ShapeOptions | Mapping[str, Any], base_dir: Path | str = ".") -> Shape:
    """Build the shape of a run file (see :class:`ShapeOptions` for the order of operations).

    The result is centred on its volume centroid; edit volume changes (m^3) are in ``shape.info``.
    """
    if not isinstance(opts, ShapeOptions):
        opts = ShapeOptions.from_mapping(opts, where="shape")
    if opts.kind == "sphere":
        shape = Shape.sphere(opts.radius)
    elif opts.kind == "ellipsoid":
        shape = Shape.ellipsoid(opts.semi_axes)
    else:
        p = Path(opts.path)
        if not p.is_absolute():
            p = Path(base_dir) / p
        shape = read_mesh(p, opts.units, repair=opts.repair)
    shape = shape.centred()
    if opts.edits:
        shape = shape.to_mesh()
        total = 0.0
        info = dict(shape.info)
        notes = []
        for i, e in enumerate(opts.edits):
            shape, dv = apply_edit(shape, e)
            info[f"edit{i}_{e.type}_volume_change_m3"] = dv
            total += dv
            notes.append(f"{e.type} R={e.radius:g} m dV={dv:.4g} m^3")
            log.info("shape edit %d (%s): volume change %.6g m^3", i, e.type, dv)
        info["edit_volume_change_m3"] = total
        shape = dataclasses.replace(shape, info=info,
                                    provenance=shape.provenance + "; edits: " + ", ".join(notes)).centred()
    if opts.scale_to_volume is not None or opts.scale_to_radius is not None:
        v = opts.scale_to_volume if opts.scale_to_volume is not None else 4.0 / 3.0 * np.pi * opts.scale_to_radius**3
        f = (v / shape.volume) ** (1.0 / 3.0)
        shape = shape.scaled(f)
        info = {k: (v * f**3 if k.endswith("_m3") else v) for k, v in shape.info.items()}
        shape = dataclasses.replace(shape, provenance=shape.provenance + f"; scaled by {f:.6g}",
                                    info={**info, "scale_factor": f})
    if opts.rotation_deg is not None:
        shape = shape.rotated(rotation_matrix(opts.rotation_deg))
    return shape
