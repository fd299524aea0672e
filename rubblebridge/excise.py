"""Excision: cut a shape out of a settled aggregate (MODEL.md §5).

    excised = excise(aggregate, shape, ExciseOptions(...), h=dx, rng=ctx.rng("excise"))

The shape is centred on the aggregate's centre of mass (or a given point) and
must lie inside the aggregate. Pebbles are classified *inside* (status 1),
*grazing* (status 2, cut by the surface) or outside (dropped). An optional
forced pebble is placed just under a surface point first (removing the pebbles
it overlaps); an optional target void fraction is reached by scaling all pebble
radii about their centres by one common factor s >= 1.

Void fraction = 1 - (union volume of pebbles inside the shape) / (shape volume),
estimated by stratified (jittered-lattice) sampling with ``n_estimate`` points
inside the shape: one uniform random point per cubic cell, so the estimate is
unbiased and does not alias with regular packings. For every sample point we compute rho = min_i |x - X_i| / R_i (the
filler's ownership rule); the point is covered at scale s iff rho <= s, so the
void fraction as a function of s is exactly ``mean(rho > s)`` on that sample and
the target is met by inverting it (a bisection on the estimator, solved exactly).

Inside check: the aggregate's radius is that of the uniform ball with the same
mass-weighted second moment, R_agg^2 = (5/3) sum m (|x - x_com|^2 + 0.6 a^2) / M;
the shape's farthest surface point from the aggregate's centre of mass must lie
within R_agg (1 + inside_tolerance). ``void_fraction_outer_shell`` (points x with
x / 0.9 outside the shape) against ``void_fraction_core`` shows a thin cover.

Contact (MODEL.md §5): two body pebbles whose gap is below h; its area is the
intersection disc of the two spheres each enlarged by h/2, counted when the disc
centre lies inside the shape. All SI.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError
from .model import GRAZING, INSIDE, OUTSIDE, Excised  # noqa: F401 (Excised lives in model; kept importable here)
from .options import Options, opt
from .geometry import unit_vector
from .shapes import Shape, check_surface_point, lonlat_to_direction

log = logging.getLogger("rubblebridge.excise")


@dataclass(frozen=True)
class ForcedPebbleOptions(Options):
    """A pebble of radius ``radius`` placed just under a surface point.

    The surface point is where the ray from the body centre along the direction
    (``lon_deg``/``lat_deg`` or ``direction``) leaves the shape; the pebble's
    centre lies ``depth + radius`` below it along the inward surface normal
    (``along = "normal"``) or towards the centre (``"radial"``).
    """

    radius: float = opt(gt=0.0, doc="forced pebble radius", unit="m")
    lon_deg: float | None = opt(None, ge=-360.0, le=360.0, doc="longitude of the surface point", unit="deg")
    lat_deg: float | None = opt(None, ge=-90.0, le=90.0, doc="latitude of the surface point", unit="deg")
    direction: tuple[float, float, float] | None = opt(None, doc="direction of the surface point (body frame)",
                                                          scale_free=True)
    depth: float = opt(0.0, ge=0.0, doc="depth of the pebble's top below the surface point", unit="m")
    along: str = opt("normal", choices=("normal", "radial"), doc="direction in which the pebble is sunk")

    def validate(self) -> None:
        check_surface_point("forced_pebble", self.lon_deg, self.lat_deg, self.direction, required=True)

    def unit_direction(self) -> np.ndarray:
        if self.direction is not None:
            return unit_vector(self.direction)
        return lonlat_to_direction(self.lon_deg, self.lat_deg)


@dataclass(frozen=True)
class ExciseOptions(Options):
    """Options of the excision stage (run-file table ``[excise]``)."""

    centre: str | tuple[float, float, float] = opt(
        "com", doc='"com" (aggregate centre of mass) or [x, y, z] of the aggregate frame', unit="m")
    target_void_fraction: float | None = opt(None, gt=0.0, lt=1.0,
                                             doc="scale all radii by s >= 1 to reach this void fraction")
    radius_scale: float | None = opt(None, ge=1.0, le=3.0, doc="scale all radii by this fixed s instead "
                                     "(the void fraction then follows the packing, as in a study of pebble sets)",
                                     unit="1")
    contact_gap: float | None = opt(None, gt=0.0, doc="contact when gap < this (default: h)", unit="m")
    forced_pebble: ForcedPebbleOptions | dict | None = opt(None, doc="pebble placed under a surface point "
                                                          "(table: radius, lon_deg/lat_deg or direction, depth)")
    n_estimate: int = opt(1_000_000, ge=1000, doc="sample points of the void-fraction estimator (jittered lattice)")
    max_radius_scale: float = opt(1.6, gt=1.0, le=3.0, doc="largest allowed radius scale s")
    n_sample_grazing: int = opt(16, ge=4, le=40,
                                doc="grid points per pebble diameter for a grazing pebble's inside volume")
    inside_tolerance: float = opt(0.05, ge=0.0, le=0.5,
                                  doc="shape may reach this fraction of the aggregate radius beyond it")

    def validate(self) -> None:
        if isinstance(self.forced_pebble, dict):   # parsed here so its own messages reach the user
            object.__setattr__(self, "forced_pebble",
                               ForcedPebbleOptions.from_mapping(self.forced_pebble, where="excise.forced_pebble"))
        if self.radius_scale is not None and self.target_void_fraction is not None:
            raise InputError(f"excise.radius_scale = {self.radius_scale:g}: give it or target_void_fraction "
                             f"= {self.target_void_fraction:g}, not both")
        if isinstance(self.centre, str) and self.centre != "com":
            raise InputError(f"excise.centre = {self.centre!r}: must be \"com\" or [x, y, z]")


# --------------------------------------------------------------------------- helpers


def aggregate_radius(position: np.ndarray, radius: np.ndarray, mass: np.ndarray) -> float:
    """Radius (m) of the uniform ball with the aggregate's mass-weighted second moment.

    For pebbles filling a ball of radius R uniformly, sum m (|x - x_com|^2 + 0.6 a^2) / M = 0.6 R^2.
    """
    com = (mass[:, None] * position).sum(0) / mass.sum()
    r2 = ((position - com) ** 2).sum(1) + 0.6 * radius**2
    return float(np.sqrt((mass * r2).sum() / mass.sum() / 0.6))


def _unit_ball_grid(n: int) -> np.ndarray:
    g = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return p[(p**2).sum(1) <= 1.0]


def sphere_inside_volume(shape: Shape, centres: np.ndarray, radii: np.ndarray, n_per_diameter: int = 16
                         ) -> np.ndarray:
    """Volume (K,) m^3 of each sphere's part inside the shape (grid quadrature, n^3 * pi/6 points each)."""
    g = _unit_ball_grid(n_per_diameter)
    out = np.empty(len(radii))
    batch = max(1, 2_000_000 // len(g))
    for s in range(0, len(radii), batch):
        c, r = centres[s:s + batch], radii[s:s + batch]
        pts = (c[:, None, :] + r[:, None, None] * g[None]).reshape(-1, 3)
        frac = shape.contains(pts).reshape(len(c), len(g)).mean(1)
        out[s:s + batch] = frac * (4.0 / 3.0) * np.pi * r**3
    return out


@dataclass(frozen=True)
class JitteredSample:
    """One uniform random point per cubic cell of ``spacing`` m over a shape's bounding box,
    kept where inside: an unbiased volume sample that does not alias with regular packings.

    points (M,3) m; cell_point (nx,ny,nz) int64 index of the cell's point or -1; lo (3,) m grid origin.
    """

    points: np.ndarray
    cell_point: np.ndarray
    lo: np.ndarray
    spacing: float

    @classmethod
    def inside(cls, shape: Shape, spacing: float, rng: np.random.Generator) -> "JitteredSample":
        lo, hi = shape.bounds
        n = np.maximum(np.ceil((hi - lo) / spacing).astype(int), 1)
        cell_point = np.full(tuple(n), -1, np.int64)
        ia, ib = np.meshgrid(np.arange(n[0]), np.arange(n[1]), indexing="ij")
        ab = np.column_stack([ia.ravel(), ib.ravel()])
        out, count = [], 0
        chunk = max(1, int(2_000_000 // max(1, len(ab))))
        for s in range(0, n[2], chunk):
            ks = np.arange(s, min(n[2], s + chunk))
            idx = np.column_stack([np.repeat(ab, len(ks), 0), np.tile(ks, len(ab))])
            p = lo + spacing * (idx + rng.uniform(0.0, 1.0, idx.shape))
            keep = shape.contains(p)
            idx = idx[keep]
            cell_point[idx[:, 0], idx[:, 1], idx[:, 2]] = np.arange(count, count + len(idx))
            count += len(idx)
            out.append(p[keep])
        return cls(np.concatenate(out), cell_point, np.asarray(lo, float), float(spacing))

    def coverage_ratio(self, centres: np.ndarray, radii: np.ndarray, max_ratio: float) -> np.ndarray:
        """rho (M,) = min_i |x - X_i| / R_i over the spheres; inf where every ratio exceeds ``max_ratio``.

        A point is covered by the spheres scaled by s about their centres iff rho <= s.
        """
        from .meshops import coverage_kernel
        rho = np.full(len(self.points), np.inf)
        if len(centres):
            coverage_kernel(self.points, self.cell_point, self.lo, self.spacing,
                            np.ascontiguousarray(centres, float), np.ascontiguousarray(radii, float),
                            float(max_ratio), rho)
        return rho


def lens_volume(d: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection volume (m^3) of spheres of radii a, b at centre distance d (0 if apart)."""
    d = np.asarray(d, float)
    out = np.zeros(np.broadcast(d, a, b).shape)
    a, b = np.broadcast_to(a, out.shape), np.broadcast_to(b, out.shape)
    cut = d < a + b
    inner = cut & (d <= np.abs(a - b))
    out[inner] = 4.0 / 3.0 * np.pi * np.minimum(a, b)[inner] ** 3
    m = cut & ~inner
    dm, am, bm = d[m], a[m], b[m]
    out[m] = np.pi * (am + bm - dm) ** 2 * (dm**2 + 2 * dm * (am + bm) - 3 * (am - bm) ** 2) / (12 * dm)
    return out


def near_pairs(position: np.ndarray, radius: np.ndarray, gap: float) -> np.ndarray:
    """Pairs (P,2), i < j, of spheres with centre gap d - R_i - R_j < gap.

    Spheres are binned by radius (factors of 2) so that a small pebble is not
    searched against the largest pebble's reach.
    """
    from scipy.spatial import cKDTree
    n = len(radius)
    if n < 2:
        return np.zeros((0, 2), np.int64)
    edges = radius.min() * 2.0 ** np.arange(0, np.ceil(np.log2(radius.max() / radius.min())) + 2)
    cls = np.clip(np.searchsorted(edges, radius, side="right") - 1, 0, len(edges) - 1)
    groups = [np.flatnonzero(cls == c) for c in np.unique(cls)]
    trees = [cKDTree(position[g]) for g in groups]
    rmax = [radius[g].max() for g in groups]
    out = []
    for a in range(len(groups)):
        for b in range(a, len(groups)):
            reach = rmax[a] + rmax[b] + gap
            if a == b:
                pr = trees[a].query_pairs(reach, output_type="ndarray")
                i, j = groups[a][pr[:, 0]], groups[a][pr[:, 1]]
            else:
                m = trees[a].sparse_distance_matrix(trees[b], reach, output_type="ndarray")
                i, j = groups[a][m["i"]], groups[b][m["j"]]
            if len(i):
                d = np.sqrt(((position[i] - position[j]) ** 2).sum(1))
                k = d - radius[i] - radius[j] < gap
                out.append(np.column_stack([np.minimum(i[k], j[k]), np.maximum(i[k], j[k])]))
    if not out:
        return np.zeros((0, 2), np.int64)
    pairs = np.concatenate(out).astype(np.int64)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def contact_discs(position: np.ndarray, radius: np.ndarray, gap: float):
    """Pairs (P,2) with centre gap d - R_i - R_j < gap, their disc area (P,) m^2, disc centre (P,3) m
    and centre distance (P,) m.

    The disc is the intersection circle of the two spheres enlarged by gap/2 (MODEL.md §5).
    """
    pairs = near_pairs(position, radius, gap)
    if len(pairs) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0), np.zeros((0, 3)), np.zeros(0)
    i, j = pairs[:, 0], pairs[:, 1]
    dvec = position[j] - position[i]
    d = np.sqrt((dvec**2).sum(1))
    a, b = radius[i] + 0.5 * gap, radius[j] + 0.5 * gap
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (d**2 + a**2 - b**2) / (2 * d)
    r2 = np.where(d > np.abs(a - b), a**2 - x**2, 0.0)   # nested spheres: no disc
    area = np.pi * np.maximum(r2, 0.0)
    centre = position[i] + np.where(d > 0, x / np.where(d > 0, d, 1), 0)[:, None] * dvec
    return pairs, area, centre, d


# --------------------------------------------------------------------------- excision


@dataclass(frozen=True)
class _Pebbles:
    """The aggregate's pebbles in the shape frame after placing the forced pebble (last, when given)."""

    position: np.ndarray
    radius: np.ndarray
    ids: np.ndarray
    forced: np.ndarray
    n_removed: int = 0
    info: dict[str, Any] = field(default_factory=dict)


def _place_forced(fp: ForcedPebbleOptions, body: Shape, pos: np.ndarray, rad0: np.ndarray) -> _Pebbles:
    """Put the forced pebble under its surface point, removing the pebbles it overlaps."""
    u = fp.unit_direction()
    sp = body.surface_point(u)
    inward = -body.surface_normal(sp) if fp.along == "normal" else -u
    c = sp + (fp.depth + fp.radius) * inward
    if not body.contains(c[None])[0]:
        raise InputError(f"excise.forced_pebble: the centre {np.round(c, 3).tolist()} m of the "
                         f"{fp.radius:g} m pebble lies outside the shape; use a smaller radius or depth")
    hit = np.sqrt(((pos - c) ** 2).sum(1)) < rad0 + fp.radius
    n_removed = int(hit.sum())
    ids = np.append(np.arange(len(rad0), dtype=np.int64)[~hit], len(rad0))
    info = {"forced_pebble_x_m": float(c[0]), "forced_pebble_y_m": float(c[1]),
            "forced_pebble_z_m": float(c[2]), "forced_pebble_radius_m": float(fp.radius),
            "n_removed_by_forced": n_removed}
    log.info("forced pebble R = %.4g m at %s m; removed %d overlapping pebbles", fp.radius,
             np.round(c, 2).tolist(), n_removed)
    return _Pebbles(np.vstack([pos[~hit], c]), np.append(rad0[~hit], fp.radius), ids,
                    np.append(np.zeros(len(ids) - 1, bool), True), n_removed, info)


def _candidates(body: Shape, peb: _Pebbles, smax: float) -> tuple[np.ndarray, np.ndarray]:
    """Pebbles that can touch the shape at the largest scale: (indices, signed distance (all pebbles) m)."""
    pos, rad0, forced = peb.position, peb.radius, peb.forced
    reach = np.where(forced, rad0, rad0 * smax)
    near = np.sqrt((pos**2).sum(1)) <= body.bounding_radius() + reach
    cand = np.flatnonzero(near)
    sd = np.full(len(rad0), np.inf)
    sd[cand] = body.signed_distance(pos[cand], cap=reach[cand])
    return cand[sd[cand] < reach[cand]], sd


def _coverage(body: Shape, peb: _Pebbles, cand: np.ndarray, smax: float, spacing: float,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The void-fraction estimator's sample points (M,3) m (cell ``spacing`` m) and their coverage ratio rho (M,)."""
    pos, rad0, forced = peb.position, peb.radius, peb.forced
    sample = JitteredSample.inside(body, spacing, rng)
    pts = sample.points
    free = cand[~forced[cand]]
    rho = sample.coverage_ratio(pos[free], rad0[free], smax)
    if forced.any():
        k = np.flatnonzero(forced)[0]
        inf_forced = np.sqrt(((pts - pos[k]) ** 2).sum(1)) <= rad0[k]
        rho[inf_forced] = 0.0   # the forced pebble is not scaled
    return pts, rho


def _scale_for_target(rho: np.ndarray, target: float, smax: float, void_clean: float) -> float:
    """The radius scale s in [1, smax] with void fraction mean(rho > s) = target."""
    m_pts = len(rho)
    s = 1.0
    void_max_s = float(np.mean(rho > smax))
    if void_clean < target - 0.005:
        raise InputError(
            f"excise.target_void_fraction = {target}: the clean packing's void fraction is already "
            f"{void_clean:.4f} (below the target; radii would have to shrink). Achievable with "
            f"1 <= s <= {smax:g}: {void_max_s:.4f} to {void_clean:.4f}")
    if void_max_s > target:
        raise InputError(
            f"excise.target_void_fraction = {target}: needs a radius scale above "
            f"max_radius_scale = {smax:g}; achievable with 1 <= s <= {smax:g}: "
            f"{void_max_s:.4f} to {void_clean:.4f}")
    if void_clean > target:
        # void(s) = mean(rho > s) is a step function; solve it exactly (the limit of a bisection)
        rs = np.sort(rho)
        kk = int(round(target * m_pts))           # points left uncovered
        lo_s, hi_s = rs[m_pts - kk - 1], rs[m_pts - kk] if kk > 0 else rs[m_pts - 1]
        s = float(max(1.0, 0.5 * (lo_s + hi_s) if np.isfinite(hi_s) else lo_s))
    log.info("target void fraction %.4f: radius scale s = %.6f (clean packing %.4f)", target, s, void_clean)
    return s


def _classify(body: Shape, peb: _Pebbles, cand: np.ndarray, sd: np.ndarray, s: float, n_sample_grazing: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Inside / grazing with the scaled radii: (kept indices, radii, status, inside volume m^3)."""
    rad = np.where(peb.forced, peb.radius, peb.radius * s)
    status_all = np.zeros(len(rad), np.int8)
    in_c = cand[sd[cand] <= -rad[cand]]
    gr_c = cand[np.abs(sd[cand]) < rad[cand]]
    status_all[in_c] = INSIDE
    status_all[gr_c] = GRAZING
    keep = np.flatnonzero(status_all > 0)
    k_rad, k_stat = rad[keep], status_all[keep]
    v_in = (4.0 / 3.0) * np.pi * k_rad**3
    gz = k_stat == GRAZING
    if gz.any():
        v_in[gz] = sphere_inside_volume(body, peb.position[keep][gz], k_rad[gz], n_sample_grazing)
    return keep, k_rad, k_stat, v_in


def excise(aggregate, shape: Shape, opts: ExciseOptions | None = None, h: float | None = None,
           rng: np.random.Generator | None = None) -> Excised:
    """Cut ``shape`` out of ``aggregate`` (see the module doc). ``h`` (m): smoothing length,
    the default contact gap; ``rng``: seeds the void-fraction sample."""
    opts = ExciseOptions() if opts is None else opts
    if not isinstance(opts, ExciseOptions):
        opts = ExciseOptions.from_mapping(opts, where="excise")
    rng = np.random.default_rng(0) if rng is None else rng
    gap = opts.contact_gap if opts.contact_gap is not None else h
    if gap is None or not (np.isfinite(gap) and gap > 0):
        raise InputError(f"excise: contact_gap = {opts.contact_gap!r} and h = {h!r}: "
                         "give h (the fill spacing) or excise.contact_gap > 0 (m)")

    mass = np.asarray(aggregate.mass, float)
    pos_a = np.asarray(aggregate.position, float)
    rad0 = np.asarray(aggregate.radius, float)
    com = (mass[:, None] * pos_a).sum(0) / mass.sum()
    origin = com if isinstance(opts.centre, str) else np.asarray(opts.centre, float)
    body = shape.centred()
    n_agg = len(rad0)

    # --- the shape must lie inside the aggregate
    r_agg = aggregate_radius(pos_a, rad0, mass)
    r_shape = body.bounding_radius(about=com - origin)
    if r_shape > r_agg * (1.0 + opts.inside_tolerance):
        raise InputError(
            f"excise: the shape ({body.name or body.kind}, equivalent radius {body.equivalent_radius:.4g} m) "
            f"reaches {r_shape:.4g} m from the aggregate's centre of mass but the aggregate's radius is "
            f"{r_agg:.4g} m ({n_agg} pebbles); the shape must lie inside the aggregate: use a larger "
            f"aggregate, a smaller shape or excise.inside_tolerance")

    # --- forced pebble
    peb = _Pebbles(pos_a - origin, rad0, np.arange(n_agg, dtype=np.int64), np.zeros(n_agg, bool))
    if opts.forced_pebble is not None:
        peb = _place_forced(opts.forced_pebble, body, peb.position, rad0)

    # --- candidates: pebbles that can touch the shape at the largest scale; void-fraction estimator sample
    smax = opts.max_radius_scale if opts.target_void_fraction is not None else (opts.radius_scale or 1.0)
    cand, sd = _candidates(body, peb, smax)
    vol = body.volume
    pts, rho = _coverage(body, peb, cand, smax, (vol / opts.n_estimate) ** (1.0 / 3.0), rng)
    m_pts = len(pts)
    void_clean = float(np.mean(rho > 1.0))
    s = float(opts.radius_scale or 1.0)
    if opts.target_void_fraction is not None:
        s = _scale_for_target(rho, opts.target_void_fraction, smax, void_clean)
    void = float(np.mean(rho > s))
    outer = ~body.contains(pts / 0.9)          # outer shell: x / 0.9 outside the shape (~27 % of V)
    void_outer = float(np.mean(rho[outer] > s)) if outer.any() else float("nan")
    void_core = float(np.mean(rho[~outer] > s)) if (~outer).any() else float("nan")

    # --- classification with the scaled radii
    keep, k_rad, k_stat, v_in = _classify(body, peb, cand, sd, s, opts.n_sample_grazing)
    k_pos = peb.position[keep]
    r_eq = np.cbrt(3.0 * v_in / (4.0 * np.pi))

    # --- contacts and overlaps among the body's pebbles
    pairs, area, dcen, dist = contact_discs(k_pos, k_rad, gap)
    in_disc = body.contains(dcen) if len(dcen) else np.zeros(0, bool)
    lens = lens_volume(dist, k_rad[pairs[:, 0]], k_rad[pairs[:, 1]]) if len(pairs) else np.zeros(0)

    n_in, n_gr = int((k_stat == INSIDE).sum()), int((k_stat == GRAZING).sum())
    summary = {
        "volume_m3": float(vol), "equivalent_radius_m": float(body.equivalent_radius),
        "void_fraction": void, "void_fraction_clean": void_clean,
        "void_fraction_stderr": float(np.sqrt(max(void * (1 - void), 1e-12) / max(m_pts, 1))),
        "void_fraction_sum": float(1.0 - v_in.sum() / vol), "n_estimate_points": int(m_pts),
        "void_fraction_outer_shell": void_outer, "void_fraction_core": void_core,
        "contact_area_m2": float(area[in_disc].sum()), "n_contacts": int(in_disc.sum()),
        "contact_gap_m": float(gap), "n_inside": n_in, "n_grazing": n_gr,
        "n_outside": int(n_agg - peb.n_removed - (n_in + n_gr - int(peb.forced[keep].sum()))),
        "radius_scale": float(s), "overlap_volume_m3": float(lens.sum()),
        "overlap_volume_excess_m3": float(v_in.sum() - (1.0 - void) * vol),
        "max_overlap_rel": float(np.max((k_rad[pairs[:, 0]] + k_rad[pairs[:, 1]] - dist)
                                        / np.minimum(k_rad[pairs[:, 0]], k_rad[pairs[:, 1]]), initial=0.0)),
        "aggregate_radius_m": r_agg, "shape_bounding_radius_m": r_shape,
        "pebble_volume_inside_m3": float(v_in.sum()),
        **peb.info,
        **{f"shape_{k}": v for k, v in body.info.items() if isinstance(v, (int, float))},
    }
    log.info("excised %s: V = %.4g m^3, %d inside, %d grazing, void fraction %.4f, contact area %.4g m^2 "
             "(%d contacts)", body.name or body.kind, vol, n_in, n_gr, void, summary["contact_area_m2"],
             summary["n_contacts"])
    return Excised(shape=body, position=k_pos, radius=k_rad, status=k_stat, inside_volume=v_in,
                   equivalent_radius=r_eq, pebble_id=peb.ids[keep].astype(np.int32), radius_scale=s,
                   origin=origin, summary=summary)
