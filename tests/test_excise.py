"""Excision (MODEL.md §5): classification, void fraction, contact area, target void fraction, forced pebble."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.optimize import brentq

from rubblebridge.errors import InputError
from rubblebridge.excise import (GRAZING, INSIDE, ExciseOptions, contact_discs, excise,
                                 lens_volume)
from rubblebridge.model import Aggregate
from rubblebridge.shapes import Shape, lonlat_to_direction, read_mesh

A, GAP = 1.0, 0.1          # lattice pebble radius and gap (m)
L = 2 * A + GAP            # lattice constant
H = 0.3                    # smoothing length (contact when gap < H)


def lattice_aggregate(n=10, a=A, spacing=L) -> Aggregate:
    """n^3 equal spheres on a simple cubic lattice; the centre of mass is a cell corner at n*spacing/2."""
    c = (np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) * spacing
    return Aggregate(position=c, velocity=np.zeros_like(c), radius=np.full(len(c), a),
                     mass=np.full(len(c), 1.0), density=1.0)


def random_aggregate(seed=0, n=1500, r_min=0.4, r_max=1.6, alpha=2.5, R=14.0) -> Aggregate:
    """Random sequential addition (largest first, no overlaps) of power-law pebbles in a ball (loose: void ~0.75)."""
    rng = np.random.default_rng(seed)
    u = rng.random(n)
    r = ((r_max ** -alpha - r_min ** -alpha) * u + r_min ** -alpha) ** (-1 / alpha)
    r = np.sort(r)[::-1]
    pos = np.zeros((0, 3))
    rad = np.zeros(0)
    for ri in r:
        for _ in range(200):
            x = rng.uniform(-R, R, 3)
            if np.linalg.norm(x) > R - ri:
                continue
            if len(rad) == 0 or np.all(np.linalg.norm(pos - x, axis=1) >= rad + ri):
                pos = np.vstack([pos, x])
                rad = np.append(rad, ri)
                break
    return Aggregate(position=pos, velocity=np.zeros_like(pos), radius=rad, mass=rad**3, density=1.0)


def box_shape(side: float) -> Shape:
    b = trimesh.creation.box(extents=[side] * 3)
    return Shape.from_mesh(b.vertices, b.faces, name="box")


def cubic_void(s: float) -> float:
    """Void fraction of a cubic lattice of spheres of radius s*A (lattice constant L), s*A < L/sqrt(2)."""
    r = s * A
    hc = max(r - L / 2, 0.0)
    return 1 - (4 / 3 * np.pi * r**3 - 6 * np.pi * hc**2 * (3 * r - hc) / 3) / L**3


OPTS = dict(n_estimate=200_000)


def test_cubic_lattice_void_fraction_and_contacts():
    ex = excise(lattice_aggregate(), box_shape(4 * L), ExciseOptions(**OPTS), h=H, rng=np.random.default_rng(1))
    s = ex.summary
    assert s["void_fraction"] == pytest.approx(cubic_void(1.0), abs=1.5e-3)
    assert s["void_fraction_sum"] == pytest.approx(cubic_void(1.0), rel=1e-9)
    assert (s["n_inside"], s["n_grazing"], s["n_outside"]) == (64, 0, 936)
    # 4x4x4 pebbles: 3 * 4 * 4 * 3 = 144 neighbour pairs at gap 0.1 < h, each a disc of the spheres grown by h/2
    assert s["n_contacts"] == 144
    assert s["contact_area_m2"] == pytest.approx(144 * np.pi * ((A + H / 2) ** 2 - (L / 2) ** 2), rel=1e-12)
    assert s["overlap_volume_m3"] == 0 and s["radius_scale"] == 1.0
    assert s["volume_m3"] == pytest.approx((4 * L) ** 3) and np.all(ex.status == INSIDE)
    assert np.allclose(np.abs(ex.position).max(), 1.5 * L)
    # a contact gap below the lattice gap: no contacts
    ex2 = excise(lattice_aggregate(), box_shape(4 * L), ExciseOptions(contact_gap=0.05, **OPTS), h=H)
    assert ex2.summary["n_contacts"] == 0 and ex2.summary["contact_area_m2"] == 0


def test_grazing_pebbles_cut_through_their_centres():
    """Box faces through pebble centres: inside parts are 1/2, 1/4, 1/8 of a pebble."""
    ex = excise(lattice_aggregate(), box_shape(3 * L), ExciseOptions(**OPTS), h=H, rng=np.random.default_rng(2))
    n_cut = np.isclose(np.abs(ex.position), 1.5 * L).sum(1)
    assert np.array_equal(ex.status == GRAZING, n_cut > 0)
    v_peb = 4 / 3 * np.pi * A**3
    assert np.allclose(ex.inside_volume, v_peb * 0.5**n_cut, rtol=0.02)
    assert np.allclose(ex.equivalent_radius, A * 0.5 ** (n_cut / 3), rtol=0.01)
    assert ex.summary["void_fraction"] == pytest.approx(cubic_void(1.0), abs=1.5e-3)
    assert (ex.summary["n_inside"], ex.summary["n_grazing"]) == (8, 56)


def test_two_spheres_contact_disc_and_lens():
    pos = np.array([[0.0, 0, 0], [3.05, 0, 0]])
    rad = np.array([1.0, 2.0])
    pairs, area, centre, d = contact_discs(pos, rad, 0.1)
    a, b, dd = 1.05, 2.05, 3.05
    x = (dd**2 + a**2 - b**2) / (2 * dd)
    assert pairs.tolist() == [[0, 1]] and area[0] == pytest.approx(np.pi * (a**2 - x**2), rel=1e-12)
    assert centre[0] == pytest.approx([x, 0, 0])
    assert len(contact_discs(pos, rad, 0.04)[0]) == 0           # gap 0.05 >= 0.04: no contact
    # lens volume: equal spheres at d = R have the textbook 5 pi R^3 / 12
    assert lens_volume(np.array([1.0]), np.array([1.0]), np.array([1.0]))[0] == pytest.approx(5 * np.pi / 12)
    assert lens_volume(np.array([2.5]), np.array([1.0]), np.array([1.0]))[0] == 0


def test_target_void_fraction_on_cubic_lattice():
    target = 0.30
    ex = excise(lattice_aggregate(), box_shape(4 * L), ExciseOptions(target_void_fraction=target, **OPTS), h=H,
                rng=np.random.default_rng(3))
    s_exact = brentq(lambda s: cubic_void(s) - target, 1.0, 1.4)
    assert ex.radius_scale == pytest.approx(s_exact, abs=2e-3)
    assert abs(ex.summary["void_fraction"] - target) < 0.005
    assert abs(cubic_void(ex.radius_scale) - target) < 0.005
    assert np.allclose(ex.radius, A * ex.radius_scale)
    # 144 neighbour lenses inside the box plus those cut by the faces (radii grew past the faces)
    assert ex.summary["overlap_volume_m3"] > 0 and ex.summary["n_grazing"] > 0
    assert ex.summary["void_fraction_clean"] == pytest.approx(cubic_void(1.0), abs=1.5e-3)


@pytest.fixture(scope="module")
def pile() -> Aggregate:
    return random_aggregate()


def test_fixed_radius_scale_gives_the_lattice_void_fraction_of_that_scale():
    """excise.radius_scale = s scales every radius by s: on the cubic lattice the void fraction is
    the analytic one of that scale (not a target), and s with a target is refused."""
    s = 1.15
    ex = excise(lattice_aggregate(), box_shape(4 * L), ExciseOptions(radius_scale=s, **OPTS), h=H,
                rng=np.random.default_rng(3))
    assert ex.radius_scale == s and np.allclose(ex.radius, A * s)
    assert abs(ex.summary["void_fraction"] - cubic_void(s)) < 0.005
    assert ex.summary["void_fraction"] < ex.summary["void_fraction_clean"] - 0.05
    with pytest.raises(InputError, match="radius_scale = 1.15: give it or target_void_fraction"):
        ExciseOptions(radius_scale=s, target_void_fraction=0.3)


def _mc_union_void(ex, n=300_000, seed=99) -> float:
    """Independent plain Monte-Carlo estimate of the union void fraction of an Excised."""
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(seed)
    lo, hi = ex.shape.bounds
    p = rng.uniform(lo, hi, (n, 3))
    p = p[ex.shape.contains(p)]
    d, i = cKDTree(ex.position).query(p, k=16)
    covered = np.any(d <= ex.radius[np.minimum(i, len(ex.radius) - 1)], axis=1)
    return 1 - covered.mean()


def test_target_void_fraction_random_pile_and_reproducible(pile):
    shape = Shape.sphere(8.0)
    opts = ExciseOptions(target_void_fraction=0.45, **OPTS)
    ex = excise(pile, shape, opts, h=0.2, rng=np.random.default_rng(5))
    assert ex.radius_scale > 1 and abs(ex.summary["void_fraction"] - 0.45) < 0.005
    assert abs(_mc_union_void(ex) - 0.45) < 0.005
    assert ex.summary["overlap_volume_m3"] > 0
    assert ex.summary["void_fraction_clean"] > 0.3
    again = excise(pile, shape, opts, h=0.2, rng=np.random.default_rng(5))
    for k in ("position", "radius", "status", "inside_volume", "equivalent_radius", "pebble_id"):
        assert np.array_equal(getattr(ex, k), getattr(again, k))
    assert ex.summary == again.summary
    # ids point into the aggregate
    assert np.allclose(pile.position[ex.pebble_id] - ex.origin, ex.position)
    assert np.allclose(pile.radius[ex.pebble_id] * ex.radius_scale, ex.radius)


def test_clean_packing_void_fraction_matches_monte_carlo(pile):
    ex = excise(pile, Shape.ellipsoid([9.0, 7.0, 5.0]), ExciseOptions(**OPTS), h=0.2)
    assert abs(ex.summary["void_fraction"] - _mc_union_void(ex)) < 0.005
    # no overlaps: the union is the sum of the inside parts
    assert ex.summary["void_fraction"] == pytest.approx(ex.summary["void_fraction_sum"], abs=3e-3)
    assert ex.summary["n_inside"] + ex.summary["n_grazing"] + ex.summary["n_outside"] == pile.n


def test_refusals(pile):
    with pytest.raises(InputError, match="must lie inside the aggregate"):
        excise(pile, Shape.sphere(20.0), ExciseOptions(**OPTS), h=0.2)
    with pytest.raises(InputError, match=r"already .*Achievable with 1 <= s <= 1.6: 0\.\d+ to 0\.\d+"):
        excise(pile, Shape.sphere(8.0), ExciseOptions(target_void_fraction=0.9, **OPTS), h=0.2)
    with pytest.raises(InputError, match="max_radius_scale = 1.05"):
        excise(pile, Shape.sphere(8.0), ExciseOptions(target_void_fraction=0.05, max_radius_scale=1.05, **OPTS),
               h=0.2)
    with pytest.raises(InputError, match="contact_gap"):
        excise(pile, Shape.sphere(8.0), ExciseOptions(**OPTS))
    with pytest.raises(InputError, match="target_void_fraction = 1.5"):
        ExciseOptions.from_mapping({"target_void_fraction": 1.5}, where="excise")
    with pytest.raises(InputError, match="centre"):
        ExciseOptions.from_mapping({"centre": "middle"}, where="excise")
    with pytest.raises(InputError, match="exactly one"):
        ExciseOptions.from_mapping({"forced_pebble": {"radius": 1.0}}, where="excise")
    with pytest.raises(InputError, match="outside the shape"):
        excise(pile, Shape.sphere(8.0), ExciseOptions(forced_pebble={"radius": 5.0, "lon_deg": 0, "lat_deg": 0,
                                                                     "depth": 12.0}, **OPTS), h=0.2)


def test_forced_pebble(pile):
    fp = {"radius": 3.0, "lon_deg": 30.0, "lat_deg": -20.0, "depth": 0.5}
    ex = excise(pile, Shape.sphere(8.0), ExciseOptions(forced_pebble=fp, **OPTS), h=0.2)
    k = np.flatnonzero(ex.pebble_id == pile.n)
    assert len(k) == 1
    c = ex.position[k[0]]
    assert ex.radius[k[0]] == 3.0 and ex.status[k[0]] == INSIDE
    assert c == pytest.approx((8.0 - 0.5 - 3.0) * lonlat_to_direction(30.0, -20.0), abs=1e-9)
    others = np.arange(ex.n) != k[0]
    gap = np.linalg.norm(ex.position[others] - c, axis=1) - ex.radius[others] - 3.0
    assert gap.min() >= 0 and ex.summary["n_removed_by_forced"] > 0
    # scaling keeps the forced pebble's radius
    ex2 = excise(pile, Shape.sphere(8.0), ExciseOptions(forced_pebble=fp, target_void_fraction=0.5, **OPTS),
                 h=0.2)
    assert ex2.radius[ex2.pebble_id == pile.n][0] == 3.0 and abs(ex2.summary["void_fraction"] - 0.5) < 0.005


def test_mesh_shape_excision_and_figure(tmp_path):
    steins = read_mesh(Path(__file__).resolve().parents[1] / "inputs/shapes/steins_ROS_ST_K020_OSPCLAM_U_V1.obj")
    shape = steins.scaled(7.0 / steins.bounding_radius())      # fits the 14 m pile
    agg = random_aggregate(seed=1, n=2500, r_min=0.3, r_max=1.2, R=12.0)
    with pytest.raises(InputError, match="must lie inside"):
        excise(agg, steins.scaled(13.0 / steins.bounding_radius()), ExciseOptions(**OPTS), h=0.2)
    ex = excise(agg, shape.scaled(0.8), ExciseOptions(**OPTS), h=0.2)
    s = ex.summary
    assert s["volume_m3"] == pytest.approx(shape.volume * 0.8**3)
    assert 0.3 < s["void_fraction"] < 0.9 and s["n_grazing"] > 0 and s["contact_area_m2"] > 0
    assert np.all(ex.equivalent_radius[ex.status == GRAZING] <= ex.radius[ex.status == GRAZING] + 1e-12)
    from rubblebridge.figures import stage_figures
    from rubblebridge.figures.excise import fit_alpha
    paths = stage_figures("excise", tmp_path, ex)
    assert paths[0].exists() and paths[0].stat().st_size > 10_000
    from rubblebridge.pebbles import sample_radii
    r = sample_radii(20_000, 2.5, 0.5, 2.0, np.random.default_rng(0))  # the sampler's convention
    assert fit_alpha(r, 0.5, 2.0) == pytest.approx(2.5, abs=0.08)


def test_near_pairs_match_brute_force(pile):
    from rubblebridge.excise import near_pairs
    p, r = pile.position[:600], pile.radius[:600]
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) - r[:, None] - r[None]
    i, j = np.nonzero(np.triu(d < 0.3, 1))
    assert np.array_equal(near_pairs(p, r, 0.3), np.column_stack([i, j]))
