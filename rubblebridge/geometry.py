"""Geometry of target shapes: the :class:`Shape` (sphere, ellipsoid, closed triangle mesh)
and the surface/rotation helpers it and the edits use (MODEL.md §5). Everything in metres.

A :class:`Shape` is a frozen dataclass holding only arrays, numbers, strings
and dicts (the run archive stores it field by field). Analytic shapes carry
``semi_axes``, ``centre`` and ``rotation`` (body = centre + rotation @ principal);
meshes carry ``vertices`` (V,3) m and ``faces`` (F,3), outward-oriented and
watertight. Mesh files: :mod:`rubblebridge.meshio`; run-file options and
loading: :mod:`rubblebridge.shapes`.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field

import numpy as np

from .arrays import frozen_array as _arr
from .errors import InputError

KINDS = ("sphere", "ellipsoid", "mesh")


def lonlat_to_direction(lon_deg: float, lat_deg: float) -> np.ndarray:
    """Unit vector (3,) of planetocentric longitude (from +x towards +y) and latitude (towards +z), degrees."""
    lon, lat = np.radians(lon_deg), np.radians(lat_deg)
    return np.array([np.cos(lat) * np.cos(lon), np.cos(lat) * np.sin(lon), np.sin(lat)])


def check_surface_point(where: str, lon_deg, lat_deg, vector, vector_key: str = "direction",
                        required: bool = False) -> None:
    """Validate a point given as ``lon_deg``/``lat_deg`` or as a vector (``direction`` or
    ``centre``): both angles or none, not both forms, a non-zero vector; with
    ``required`` exactly one form. Raises InputError naming ``where``."""
    has_ll = lon_deg is not None or lat_deg is not None
    if has_ll and (lon_deg is None or lat_deg is None):
        raise InputError(f"{where}: give both lon_deg and lat_deg")
    one = " (exactly one)" if required else ", not both"
    if has_ll and vector is not None:
        raise InputError(f"{where}: give either lon_deg/lat_deg or {vector_key} = [x, y, z]{one}")
    if required and not has_ll and vector is None:
        raise InputError(f"{where}: give either lon_deg/lat_deg or {vector_key} = [x, y, z]{one}")
    if vector is not None and vector_key == "direction":
        v = np.asarray(vector, float)
        if not np.isfinite(v).all():
            raise InputError(f"{where}.{vector_key} = {list(vector)}: must be finite")
        if not np.any(v != 0):
            raise InputError(f"{where}.{vector_key} = {list(vector)}: must be non-zero")


def unit_vector(v) -> np.ndarray:
    """``v / |v|`` without overflow or underflow: scaled by its largest component first, so
    ``[1e308, 1e308, 1e308]`` and ``[1e-320, 0, 0]`` normalise exactly (a zero vector is a ValueError)."""
    d = np.asarray(v, float)
    big = np.abs(d).max()
    if not big > 0 or not np.isfinite(big):
        raise ValueError(f"cannot normalise {d.tolist()}")
    d = d / big
    return d / np.linalg.norm(d)


def direction_to_lonlat(direction: np.ndarray) -> tuple[float, float]:
    d = unit_vector(direction)
    return float(np.degrees(np.arctan2(d[1], d[0]))), float(np.degrees(np.arcsin(np.clip(d[2], -1, 1))))


def rotation_matrix(euler_deg) -> np.ndarray:
    """3x3 matrix of extrinsic x-y-z Euler angles in degrees (scipy ``from_euler("xyz")``)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_euler("xyz", np.asarray(euler_deg, float), degrees=True).as_matrix()


# --------------------------------------------------------------------------- mesh geometry helpers


def mesh_volume_centroid(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, np.ndarray]:
    """Signed volume and volume centroid of a closed mesh (tetrahedra from the origin)."""
    tri = vertices[faces]
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v6 = np.einsum("ij,ij->i", a, np.cross(b, c))
    vol = v6.sum() / 6.0
    if vol == 0:
        return 0.0, np.zeros(3)
    cen = (v6[:, None] * (a + b + c)).sum(0) / (4.0 * v6.sum())
    return float(vol), cen


def _ellipsoid_distance(y: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Unsigned distance of points y (M,3) (principal frame) to the ellipsoid with semi-axes e (3,).

    Eberly ("Distance from a point to an ellipse, an ellipsoid, or a hyperellipsoid"):
    the closest point is x_i = e_i^2 y_i / (t + e_i^2) with t the largest root of
    F(t) = sum (e_i y_i / (t + e_i^2))^2 - 1, found by bisection; points on the
    smallest axis' principal plane inside the focal ellipse take the degenerate branch.
    """
    order = np.argsort(-e)
    e = e[order]
    z = np.abs(y[:, order])
    e2 = e**2
    ey = e * z
    nz = z > 0
    lo = np.maximum(-e2[2], (-e2 + ey).max(1))
    hi = np.maximum(np.sqrt((ey**2).sum(1)), lo)

    def F(t):
        den = t[:, None] + e2
        with np.errstate(divide="ignore", invalid="ignore"):
            term = np.where(nz, (ey / np.where(den > 0, den, 1.0)) ** 2, 0.0)
        return term.sum(1) - 1.0

    for _ in range(110):
        mid = 0.5 * (lo + hi)
        pos = F(mid) > 0
        lo = np.where(pos, mid, lo)
        hi = np.where(pos, hi, mid)
    t = 0.5 * (lo + hi)
    den = t[:, None] + e2
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(nz, e2 * z / np.where(den > 0, den, 1.0), 0.0)
    d = np.sqrt(((x - z) ** 2).sum(1))
    # degenerate branch: no root above -e_3^2 (then y_i = 0 wherever e_i = e_3): the closest
    # point leaves the principal plane, x_i = e_i^2 y_i / (e_i^2 - e_3^2) for e_i > e_3
    deg = F(lo) < 0
    if np.any(deg):
        zd = z[deg]
        big = e2 > e2[2]
        xd = np.where(big, e2 * zd / np.where(big, e2 - e2[2], 1.0), 0.0)
        rem = np.maximum(1.0 - ((xd / e) ** 2).sum(1), 0.0)
        d[deg] = np.sqrt(((xd - zd) ** 2).sum(1) + e2[2] * rem)
    return d


# --------------------------------------------------------------------------- the shape


@dataclass(frozen=True)
class Shape:
    """A closed body shape in metres.

    kind: "sphere" | "ellipsoid" | "mesh"; semi_axes (3,) m (analytic kinds);
    centre (3,) m and rotation (3,3) (analytic kinds: body = centre + rotation @ principal);
    vertices (V,3) m and faces (F,3) int64 (mesh, outward, watertight);
    name; provenance (file, units, edits applied); info: flat numbers (e.g. edit volume changes).
    """

    kind: str
    semi_axes: np.ndarray | None = None
    centre: np.ndarray | None = None
    rotation: np.ndarray | None = None
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    name: str = ""
    provenance: str = ""
    info: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise InputError(f"Shape.kind = {self.kind!r}: must be one of {list(KINDS)}")
        if self.kind == "mesh":
            if self.vertices is None or self.faces is None:
                raise InputError("Shape(kind='mesh'): vertices and faces are required")
            object.__setattr__(self, "vertices", _arr("Shape.vertices", self.vertices, np.float64, (-1, 3)))
            object.__setattr__(self, "faces", _arr("Shape.faces", self.faces, np.int64, (-1, 3)))
            if len(self.faces) < 4:
                raise InputError(f"Shape.faces: {len(self.faces)} faces: a closed mesh needs at least 4")
            if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
                raise InputError("Shape.faces: vertex index out of range")
            object.__setattr__(self, "semi_axes", None)
            object.__setattr__(self, "centre", None)
            object.__setattr__(self, "rotation", None)
        else:
            if self.semi_axes is None:
                raise InputError(f"Shape(kind={self.kind!r}): semi_axes is required")
            ax = _arr("Shape.semi_axes", np.broadcast_to(self.semi_axes, (3,)), np.float64, (3,))
            if np.any(ax <= 0):
                raise InputError(f"Shape.semi_axes = {ax.tolist()}: must be > 0")
            if self.kind == "sphere" and not np.allclose(ax, ax[0], rtol=1e-12):
                raise InputError(f"Shape(kind='sphere').semi_axes = {ax.tolist()}: must be equal")
            object.__setattr__(self, "semi_axes", ax)
            object.__setattr__(self, "centre", _arr("Shape.centre", np.zeros(3) if self.centre is None
                                                    else self.centre, np.float64, (3,)))
            rot = np.eye(3) if self.rotation is None else np.asarray(self.rotation, float)
            if rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-9) \
                    or np.linalg.det(rot) < 0:
                raise InputError("Shape.rotation: must be a proper 3x3 rotation matrix")
            object.__setattr__(self, "rotation", _arr("Shape.rotation", rot, np.float64, (3, 3)))
            object.__setattr__(self, "vertices", None)
            object.__setattr__(self, "faces", None)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def sphere(cls, radius: float, centre=(0.0, 0.0, 0.0), name: str = "sphere") -> "Shape":
        """Sphere of ``radius`` m."""
        return cls(kind="sphere", semi_axes=np.full(3, float(radius)), centre=centre, name=name,
                   provenance=f"sphere R = {float(radius):.6g} m")

    @classmethod
    def ellipsoid(cls, semi_axes, centre=(0.0, 0.0, 0.0), rotation=None, name: str = "ellipsoid") -> "Shape":
        """Ellipsoid with semi-axes (a, b, c) m along the rotated x, y, z axes."""
        ax = np.asarray(semi_axes, float)
        return cls(kind="ellipsoid", semi_axes=ax, centre=centre, rotation=rotation, name=name,
                   provenance="ellipsoid semi-axes = " + ", ".join(f"{a:.6g}" for a in np.ravel(ax)) + " m")

    @classmethod
    def from_mesh(cls, vertices, faces, name: str = "mesh", provenance: str = "", info=None) -> "Shape":
        return cls(kind="mesh", vertices=vertices, faces=faces, name=name, provenance=provenance,
                   info=dict(info or {}))

    # ------------------------------------------------------------------ cached geometry
    @functools.cached_property
    def _contains_index(self):
        from .meshops import ContainsIndex
        return ContainsIndex(self.vertices, self.faces)

    @functools.cached_property
    def _distance_index(self):
        from .meshops import DistanceIndex
        return DistanceIndex(self.vertices, self.faces)

    @functools.cached_property
    def _mass_props(self) -> tuple[float, np.ndarray]:
        if self.kind == "mesh":
            return mesh_volume_centroid(self.vertices, self.faces)
        return float(4.0 / 3.0 * np.pi * np.prod(self.semi_axes)), self.centre.copy()

    @functools.cached_property
    def trimesh(self):
        """A trimesh.Trimesh (tessellated for analytic kinds: icosphere, 5 subdivisions)."""
        import trimesh
        if self.kind == "mesh":
            return trimesh.Trimesh(self.vertices, self.faces, process=False)
        ico = trimesh.creation.icosphere(subdivisions=5)
        v = self.centre + (ico.vertices * self.semi_axes) @ self.rotation.T
        return trimesh.Trimesh(v, ico.faces, process=False)

    # ------------------------------------------------------------------ properties
    @property
    def volume(self) -> float:
        """m^3"""
        return self._mass_props[0]

    @property
    def centroid(self) -> np.ndarray:
        """Volume centroid (3,) m."""
        return self._mass_props[1].copy()

    @property
    def equivalent_radius(self) -> float:
        """Radius of the sphere of equal volume, m."""
        return float((3.0 * self.volume / (4.0 * np.pi)) ** (1.0 / 3.0))

    @property
    def bounds(self) -> np.ndarray:
        """(2,3) array [[xmin, ymin, zmin], [xmax, ymax, zmax]] in m."""
        if self.kind == "mesh":
            return np.array([self.vertices.min(0), self.vertices.max(0)])
        ext = np.sqrt(((self.rotation * self.semi_axes) ** 2).sum(1))
        return np.array([self.centre - ext, self.centre + ext])

    @property
    def extents(self) -> np.ndarray:
        b = self.bounds
        return b[1] - b[0]

    def bounding_radius(self, about=None) -> float:
        """Largest distance (m) of the surface from ``about`` (default: the origin)."""
        o = np.zeros(3) if about is None else np.asarray(about, float)
        if self.kind == "mesh":
            return float(np.sqrt(((self.vertices - o) ** 2).sum(1)).max())
        return float(np.linalg.norm(self.centre - o) + self.semi_axes.max())

    # ------------------------------------------------------------------ queries
    def _principal(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, float).reshape(-1, 3) - self.centre) @ self.rotation

    def contains(self, points) -> np.ndarray:
        """Boolean (M,): points (M,3) m strictly inside the shape."""
        pts = np.asarray(points, float).reshape(-1, 3)
        if self.kind == "mesh":
            return self._contains_index.contains(pts)
        q = self._principal(pts) / self.semi_axes
        return np.einsum("ij,ij->i", q, q) < 1.0

    def distance_to_surface(self, points, cap=None) -> np.ndarray:
        """Unsigned distance (M,) m of points (M,3) to the surface.

        cap (m, scalar or (M,)): meshes may return a lower bound >= cap for points
        farther than cap (cheap; enough to classify against a radius).
        """
        pts = np.asarray(points, float).reshape(-1, 3)
        if self.kind == "mesh":
            return self._distance_index.query(pts, cap)[0]
        q = self._principal(pts)
        if self.kind == "sphere":
            return np.abs(np.sqrt(np.einsum("ij,ij->i", q, q)) - self.semi_axes[0])
        return _ellipsoid_distance(q, self.semi_axes)

    def signed_distance(self, points, cap=None) -> np.ndarray:
        """Signed distance (M,) m: negative inside, positive outside (``cap``: see distance_to_surface)."""
        pts = np.asarray(points, float).reshape(-1, 3)
        d = self.distance_to_surface(pts, cap)
        return np.where(self.contains(pts), -d, d)

    def surface_point(self, direction, origin=None) -> np.ndarray:
        """Point (3,) m where the ray from ``origin`` (default: the origin) along
        ``direction`` finally leaves the body (the last exit for non-convex meshes)."""
        d = np.asarray(direction, float)
        n = np.linalg.norm(d)
        if not (n > 0 and np.isfinite(n)):
            raise InputError(f"surface_point: direction = {d.tolist()}: must be a non-zero vector")
        d = d / n
        o = np.zeros(3) if origin is None else np.asarray(origin, float)
        if self.kind == "mesh":
            from .meshops import ray_hits
            t = ray_hits(self.vertices, self.faces, o, d)
            if len(t) == 0:
                raise InputError(f"surface_point: the ray from {o.tolist()} along {d.tolist()} misses the shape")
            return o + t[-1] * d
        # analytic: solve |A^-1 R^T (o + t d - c)|^2 = 1 for the larger root
        oq = ((o - self.centre) @ self.rotation) / self.semi_axes
        dq = (d @ self.rotation) / self.semi_axes
        a, b, c = dq @ dq, 2 * oq @ dq, oq @ oq - 1.0
        disc = b * b - 4 * a * c
        if disc < 0 or (-b + np.sqrt(disc)) <= 0:
            raise InputError(f"surface_point: the ray from {o.tolist()} along {d.tolist()} misses the shape")
        return o + (-b + np.sqrt(disc)) / (2 * a) * d

    def surface_normal(self, point) -> np.ndarray:
        """Outward unit normal (3,) at the surface point nearest to ``point`` (3,) m."""
        p = np.asarray(point, float).reshape(1, 3)
        if self.kind == "mesh":
            _, f = self._distance_index.query(p)
            tri = self.vertices[self.faces[f[0]]]
            nrm = np.cross(tri[1] - tri[0], tri[2] - tri[0])
            return nrm / np.linalg.norm(nrm)
        q = self._principal(p)[0]
        g = q / self.semi_axes**2
        nrm = self.rotation @ g
        nn = np.linalg.norm(nrm)
        if nn == 0:
            return self.rotation[:, 2].copy()
        return nrm / nn

    def lonlat_to_direction(self, lon_deg: float, lat_deg: float) -> np.ndarray:
        return lonlat_to_direction(lon_deg, lat_deg)

    def surface_point_lonlat(self, lon_deg: float, lat_deg: float) -> np.ndarray:
        """Surface point (3,) m at planetocentric lon/lat (degrees) seen from the origin."""
        return self.surface_point(lonlat_to_direction(lon_deg, lat_deg))

    def grid_inside(self, spacing: float, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Points (M,3) m of the cubic lattice offset + spacing * (i, j, k) lying inside."""
        if not spacing > 0:
            raise InputError(f"grid_inside: spacing = {spacing}: must be > 0")
        lo, hi = self.bounds
        off = np.asarray(offset, float)
        axes = [off[k] + spacing * np.arange(np.floor((lo[k] - off[k]) / spacing),
                                             np.ceil((hi[k] - off[k]) / spacing) + 1) for k in range(3)]
        out = []
        gx, gy = np.meshgrid(axes[0], axes[1], indexing="ij")
        xy = np.column_stack([gx.ravel(), gy.ravel()])
        chunk = max(1, int(2_000_000 // max(1, len(xy))))
        for s in range(0, len(axes[2]), chunk):
            zs = axes[2][s:s + chunk]
            pts = np.column_stack([np.repeat(xy, len(zs), 0), np.tile(zs, len(xy))])
            out.append(pts[self.contains(pts)])
        return np.concatenate(out) if out else np.zeros((0, 3))

    # ------------------------------------------------------------------ transforms
    def translated(self, offset) -> "Shape":
        off = np.asarray(offset, float)
        if self.kind == "mesh":
            return dataclasses.replace(self, vertices=self.vertices + off)
        return dataclasses.replace(self, centre=self.centre + off)

    def centred(self) -> "Shape":
        """Translated so that the volume centroid is at the origin."""
        return self.translated(-self.centroid)

    def rotated(self, matrix) -> "Shape":
        """Rotated about the origin by the 3x3 rotation ``matrix``."""
        r = np.asarray(matrix, float)
        if self.kind == "mesh":
            if np.linalg.det(r) < 0:
                raise InputError("Shape.rotated: matrix must be a proper rotation (det = +1)")
            return dataclasses.replace(self, vertices=self.vertices @ r.T)
        return dataclasses.replace(self, centre=r @ self.centre, rotation=r @ self.rotation)

    def scaled(self, factor: float) -> "Shape":
        """Scaled about the origin by ``factor`` > 0."""
        if not factor > 0:
            raise InputError(f"Shape.scaled: factor = {factor}: must be > 0")
        if self.kind == "mesh":
            return dataclasses.replace(self, vertices=self.vertices * factor)
        return dataclasses.replace(self, semi_axes=self.semi_axes * factor, centre=self.centre * factor)

    def to_mesh(self) -> "Shape":
        """A mesh shape (analytic kinds tessellated) - needed for shape edits."""
        if self.kind == "mesh":
            return self
        tm = self.trimesh
        return Shape.from_mesh(tm.vertices, tm.faces, name=self.name, provenance=self.provenance + "; tessellated",
                               info=self.info)

    def summary(self) -> dict:
        b = self.extents
        out = {"kind": self.kind, "volume_m3": self.volume, "equivalent_radius_m": self.equivalent_radius,
               "extent_x_m": float(b[0]), "extent_y_m": float(b[1]), "extent_z_m": float(b[2])}
        if self.kind == "mesh":
            out.update(n_vertices=int(len(self.vertices)), n_faces=int(len(self.faces)))
        out.update(self.info)
        return out
