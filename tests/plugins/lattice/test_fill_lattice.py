"""The ``lattice`` filler (MODEL.md §6): ownership rule, profiles, calibration, reference bodies."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

import rubblebridge
from rubblebridge.backends import StageContext
from rubblebridge.errors import InputError
from rubblebridge.excise import GRAZING, INSIDE, Excised
from rubblebridge.lattice import LatticeGrid, site_volume, sites_in_ball
from rubblebridge.model import FLAG_CONTACT, OLIVINE
from rubblebridge.shapes import Shape
from rubblebridge_lattice import LatticeFiller, LatticeOptions
from rubblebridge_lattice.profiles import PROFILES, checked_profile, linear_mean, volume_mean

from conformance import FillerConformance

R_BODY = 20.0


def make_excised(centres, radii, R=R_BODY) -> Excised:
    """A sphere of radius R (m) with the given pebbles (SI), status from the geometry."""
    centres = np.asarray(centres, float).reshape(-1, 3)
    radii = np.asarray(radii, float)
    d = np.linalg.norm(centres, axis=1)
    status = np.where(d + radii <= R, INSIDE, GRAZING).astype(np.int8)
    vol = 4 / 3 * np.pi * radii**3
    return Excised(shape=Shape.sphere(R), position=centres, radius=radii, status=status, inside_volume=vol,
                   equivalent_radius=radii, pebble_id=np.arange(len(radii), dtype=np.int32) + 100)


def random_pile(seed=0, n=300, r_lo=2.0, r_hi=7.0, R=R_BODY) -> Excised:
    """Overlapping pebbles (Boolean model, radii spread 3.5x) covering most of the sphere."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(-R - 2, R + 2, (8 * n, 3))
    c = c[np.linalg.norm(c, axis=1) < R + 2][:n]
    r = rng.uniform(r_lo, r_hi, len(c))
    keep = np.linalg.norm(c, axis=1) - r < R  # touches the shape
    return make_excised(c[keep], r[keep], R)


@pytest.fixture(scope="module")
def pile():
    return random_pile()


def ctx(tmp_path, seed=5):
    return StageContext(workdir=tmp_path, seed=seed, progress=False)


def fill(ex, tmp_path, seed=5, profile_fn=None, **opts):
    opts.setdefault("dx", 1.0)
    return LatticeFiller(LatticeOptions(**opts), profile_fn=profile_fn).fill(ex, OLIVINE, ctx(tmp_path, seed))


# ------------------------------------------------------------------ ownership rule


def brute_owner(x, ex, h):
    """min |x - X_i| / R_i over pebbles with ratio <= 1 (-1 if none); count of pebbles within R_i + h."""
    d = np.linalg.norm(x[:, None, :] - ex.position[None], axis=2)
    ratio = d / ex.radius[None]
    ratio_in = np.where(ratio <= 1, ratio, np.inf)
    own = np.where(np.isfinite(ratio_in.min(1)), ratio_in.argmin(1), -1)
    near = (d <= ex.radius[None] + h).sum(1)
    return own, ratio_in.min(1), near


@pytest.mark.parametrize("lattice", ["cubic", "hcp"])
def test_kernel_matches_brute_force(lattice):
    from rubblebridge.lattice import row_spacings
    from rubblebridge_lattice._kernel import assign_sites

    ex = random_pile(seed=3, n=60, r_lo=1.0, r_hi=9.0, R=12.0)
    dx, h = 0.9, 1.3
    grid = LatticeGrid.covering(*ex.shape.bounds, dx, lattice)
    rho, owner, near = assign_sites(np.asarray(ex.position), np.asarray(ex.radius), h, grid.i0, grid.j0,
                                    grid.k0, grid.ni, grid.nj, grid.nk, *row_spacings(dx, lattice),
                                    lattice == "hcp")
    x = grid.positions()
    own_ref, rho_ref, near_ref = brute_owner(x, ex, h)
    np.testing.assert_array_equal(owner.ravel(), own_ref)
    np.testing.assert_allclose(rho.ravel()[own_ref >= 0], rho_ref[own_ref >= 0], rtol=1e-12)
    np.testing.assert_array_equal(near.ravel(), near_ref)
    assert (own_ref >= 0).mean() > 0.5 and (near_ref >= 2).any()


# ------------------------------------------------------------------ profiles


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_profiles_linear_mean_is_one(name):
    assert linear_mean(PROFILES[name]) == pytest.approx(1.0, abs=1e-6)


def test_profile_volume_means():
    # 3 int r^2 f dr: 1.644 for solid-inside (MODEL.md §6), 5/8 for solid-outside, 1 for constant
    assert volume_mean(PROFILES["solid-inside"]) == pytest.approx(1.6438055, abs=1e-6)
    assert volume_mean(PROFILES["solid-outside"]) == pytest.approx(0.625, abs=1e-6)
    f = PROFILES["solid-inside"]
    assert f(np.array([0.0]))[0] == 0 and f(np.array([1.0]))[0] == 2.0


def test_realised_pebble_porosity_is_volume_mean(tmp_path):
    """One pebble filling the sphere: porosity = k * volume mean of the profile (to sampling noise)."""
    rp = R_BODY + 0.5
    ex = make_excised([[0, 0, 0]], [rp])
    rmax = R_BODY / rp  # the shape cuts the pebble at r = 0.976
    r = np.linspace(0, rmax, 200001)
    for name in ("solid-inside", "solid-outside", "constant"):
        vm = np.trapezoid(3 * r**2 * PROFILES[name](r), r) / rmax**3   # volume mean over the cut pebble
        b = fill(ex, tmp_path, profile=name, bulk_porosity=0.30)
        s = b.summary
        assert abs(s["bulk_porosity"] - 0.30) <= 1e-4
        vf = s["void_fraction_lattice"]
        assert abs(vf) < 0.01
        # ~ 33500 sites: binomial noise on the removed fraction ~ 0.0025 absolute
        assert vf + (1 - vf) * s["k"] * vm == pytest.approx(0.30, abs=0.01), name


def test_profile_shape_realised_radially(tmp_path):
    """solid-inside removes sites near the rim, keeps the centre: void probability follows k f(r)."""
    ex = make_excised([[0, 0, 0]], [R_BODY + 0.5])
    b = fill(ex, tmp_path, profile="solid-inside", bulk_porosity=0.30)
    k = b.summary["k"]
    grid_sites = sites_in_ball(R_BODY, 1.0)
    grid_sites = grid_sites[ex.shape.contains(grid_sites)]
    r_all = np.linalg.norm(grid_sites, axis=1) / (R_BODY + 0.5)
    r_kept = np.linalg.norm(b.position, axis=1) / (R_BODY + 0.5)
    edges = np.array([0.0, 0.5, 0.7, 0.85, 0.975])
    n_all = np.histogram(r_all, edges)[0]
    n_kept = np.histogram(r_kept, edges)[0]
    void = 1 - n_kept / n_all
    for lo, hi, v, n in zip(edges[:-1], edges[1:], void, n_all):
        rr = r_all[(r_all >= lo) & (r_all < hi)]
        expect = k * PROFILES["solid-inside"](rr).mean()
        assert abs(v - expect) < 4 * np.sqrt(expect * (1 - expect) / n) + 1e-3, (lo, hi, v, expect)


def test_custom_profile_equals_constant(tmp_path, pile):
    a = fill(pile, tmp_path, profile="constant", bulk_porosity=0.3)
    b = fill(pile, tmp_path, profile_fn=lambda r: np.ones_like(r), bulk_porosity=0.3)
    np.testing.assert_array_equal(a.position, b.position)
    assert a.summary["k"] == b.summary["k"]


def test_bad_custom_profile_refused():
    with pytest.raises(InputError, match="profile_fn"):
        checked_profile(lambda r: -r)
    with pytest.raises(InputError, match="profile_fn"):
        checked_profile(lambda r: 1.0)
    with pytest.raises(InputError, match="needs a profile_fn"):
        LatticeFiller(LatticeOptions(dx=1.0, profile="custom"))


# ------------------------------------------------------------------ calibration


@pytest.mark.parametrize("phi_b", [0.20, 0.30, 0.40])
@pytest.mark.parametrize("profile", ["solid-inside", "solid-outside", "constant"])
def test_calibrated_bulk_porosity(tmp_path, pile, phi_b, profile):
    b = fill(pile, tmp_path, bulk_porosity=phi_b, profile=profile)
    s = b.summary
    V = pile.shape.volume
    realised = 1 - b.n * site_volume(1.0) / V
    assert s["bulk_porosity"] == pytest.approx(realised, abs=1e-12)
    assert abs(realised - phi_b) <= 0.002
    assert abs(realised - phi_b) <= 0.5 * site_volume(1.0) / V + 1e-12   # exact to half a site
    assert s["void_fraction_lattice"] < phi_b and 0 < s["k"] <= s["k_max"]
    assert s["n_particles"] == b.n and np.all(pile.shape.contains(b.position))
    assert np.all(b.pebble_id >= 100)  # excised ids, every particle in a pebble
    assert s["particle_mass_kg"] == pytest.approx(OLIVINE.rho0 * 1.0)
    assert s["h_m"] == 1.0 and np.all(b.h == 1.0) and np.all(b.mass == OLIVINE.rho0)
    assert np.all(b.velocity == 0) and np.all(b.energy == 0) and np.all(b.body_id == 0)


def test_refused_below_void_fraction_with_range(tmp_path, pile):
    ok = fill(pile, tmp_path, bulk_porosity=0.3).summary
    lo, hi = ok["achievable_porosity_min"], ok["achievable_porosity_max"]
    assert 0.02 < lo < 0.2 and 0.5 < hi < 1
    with pytest.raises(InputError, match=r"bulk_porosity = 0.01.*void fraction.*achievable range") as e:
        fill(pile, tmp_path, bulk_porosity=0.01)
    assert f"[{lo:.4f}, {hi:.4f}]" in str(e.value)
    with pytest.raises(InputError, match=r"k <= 0.5.*achievable range") as e:
        fill(pile, tmp_path, bulk_porosity=0.95)
    assert f"[{lo:.4f}, {hi:.4f}]" in str(e.value)
    # the edges of the range are reachable
    edge = fill(pile, tmp_path, bulk_porosity=round(lo + 0.001, 4)).summary
    assert abs(edge["bulk_porosity"] - round(lo + 0.001, 4)) < 1e-4


def test_lattice_void_fraction_matches_continuum(tmp_path, pile):
    """The k = 0 porosity equals the pebbles' void fraction in the shape (Monte Carlo, 2e5 points)."""
    rng = np.random.default_rng(0)
    p = rng.uniform(-R_BODY, R_BODY, (400_000, 3))
    p = p[pile.shape.contains(p)]
    tree = cKDTree(p)
    covered = np.zeros(len(p), bool)
    for c, r in zip(pile.position, pile.radius):
        covered[tree.query_ball_point(c, r)] = True
    s = fill(pile, tmp_path, bulk_porosity=0.3).summary
    assert s["void_fraction_lattice"] == pytest.approx(1 - covered.mean(), abs=0.006)


# ------------------------------------------------------------------ reference bodies


def test_monolith_random(tmp_path, pile):
    b = fill(pile, tmp_path, body="monolith-random", bulk_porosity=0.30)
    s = b.summary
    assert abs(s["bulk_porosity"] - 0.30) <= 0.002
    assert np.all(b.pebble_id == -1) and s["n_contact_particles"] == 0 and not np.any(b.flags)
    assert abs(s["void_fraction_lattice"]) < 0.01 and s["k"] == pytest.approx(0.30, abs=0.01)
    # uniform: the inner half and the outer shell have the same porosity
    sites = sites_in_ball(R_BODY, 1.0)
    sites = sites[pile.shape.contains(sites)]
    for lo, hi in ((0, 0.79 * R_BODY), (0.79 * R_BODY, R_BODY)):
        n_all = np.count_nonzero((np.linalg.norm(sites, axis=1) >= lo) & (np.linalg.norm(sites, axis=1) < hi))
        rr = np.linalg.norm(b.position, axis=1)
        n_kept = np.count_nonzero((rr >= lo) & (rr < hi))
        assert 1 - n_kept / n_all == pytest.approx(0.30, abs=0.015)


def test_monolith_solid(tmp_path, pile):
    b = fill(pile, tmp_path, body="monolith-solid")
    s = b.summary
    sites = sites_in_ball(R_BODY, 1.0)
    assert b.n == np.count_nonzero(pile.shape.contains(sites))
    assert s["k"] == 0 and abs(s["bulk_porosity"]) < 0.005 and np.all(b.pebble_id == -1)


# ------------------------------------------------------------------ contact zones


def two_pebbles(gap=0.0, R=12.0):
    return make_excised([[-5 - gap / 2, 0, 0], [5 + gap / 2, 0, 0]], [5.0, 5.0], R)


@pytest.mark.parametrize("mode", ["weld", "damage", "density"])
def test_contact_flags_two_touching_pebbles(tmp_path, mode):
    ex = two_pebbles()
    dx = 0.5
    h = dx
    b = fill(ex, tmp_path, dx=dx, bulk_porosity=0.9, profile="constant", contact_zones=mode,
             contact_density_factor=0.4)
    own = b.pebble_id - 100
    other = ex.position[1 - own]
    expect = np.linalg.norm(b.position - other, axis=1) <= 5.0 + h
    flagged = (b.flags & FLAG_CONTACT) != 0
    np.testing.assert_array_equal(flagged, expect)
    assert flagged.sum() == b.summary["n_contact_particles"] > 0
    # the zone is a lens around the contact point at the origin
    assert np.all(np.abs(b.position[flagged, 0]) <= h + 1e-9)
    assert np.all(np.linalg.norm(b.position[flagged, 1:], axis=1) <= np.sqrt((5 + h) ** 2 - 5**2) + 1e-9)
    if mode == "damage":
        assert np.all(b.damage[flagged] == 1) and np.all(b.damage[~flagged] == 0)
    elif mode == "density":
        np.testing.assert_allclose(b.density[flagged], 0.4 * OLIVINE.rho0)
        np.testing.assert_allclose(b.mass[flagged] / b.density[flagged], dx**3)
        assert b.summary["bulk_porosity_mass"] > b.summary["bulk_porosity"]
    else:
        assert np.all(b.damage == 0) and np.all(b.density == OLIVINE.rho0)


def test_no_contact_when_gap_exceeds_h(tmp_path):
    b = fill(two_pebbles(gap=1.2), tmp_path, dx=0.5, bulk_porosity=0.9, profile="constant")
    assert b.summary["n_contact_particles"] == 0


# ------------------------------------------------------------------ lattices, seeds, options


def test_hcp_site_density_and_neighbours():
    dx = 1.0
    x = sites_in_ball(15.0, dx, "hcp")
    V = 4 / 3 * np.pi * 15.0**3
    assert len(x) * dx**3 / np.sqrt(2) == pytest.approx(V, rel=0.01)
    inner = x[np.linalg.norm(x, axis=1) < 10]
    d, _ = cKDTree(x).query(inner, k=13)
    np.testing.assert_allclose(d[:, 1:], 1.0, rtol=1e-9)   # 12 nearest neighbours at dx
    assert np.all(d[:, 12] > 0) and site_volume(2.0, "hcp") == pytest.approx(8 / np.sqrt(2))


def test_hcp_fill(tmp_path, pile):
    b = fill(pile, tmp_path, lattice="hcp", bulk_porosity=0.3)
    s = b.summary
    assert abs(s["bulk_porosity"] - 0.3) <= 0.002 and s["hcp"] == 1
    assert s["particle_mass_kg"] == pytest.approx(OLIVINE.rho0 / np.sqrt(2))
    assert 1 - b.volume.sum() / pile.shape.volume == pytest.approx(s["bulk_porosity"], abs=1e-9)


def test_same_seed_same_arrays(tmp_path, pile):
    a = fill(pile, tmp_path, seed=9)
    b = fill(pile, tmp_path, seed=9)
    c = fill(pile, tmp_path, seed=10)
    for k in a.ARRAYS:
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert a.n == c.n  # calibrated to the same count, different sites
    assert not np.array_equal(a.position, c.position)


@pytest.mark.parametrize("key,value,msg", [
    ("bulk_porosity", 1.0, "bulk_porosity = 1.0: must be >= 0.0 and < 1.0"),
    ("dx", 0.0, "dx = 0.0: must be > 0"),
    ("profile", "linear", "profile = 'linear': must be one of"),
    ("lattice", "fcc", "lattice = 'fcc': must be one of"),
    ("body", "solid", "body = 'solid': must be one of"),
])
def test_bad_options(key, value, msg):
    opts = {"dx": 1.0, key: value}
    with pytest.raises(InputError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        rubblebridge.backend("filler", "lattice", **opts)


def test_too_coarse_refused(tmp_path, pile):
    with pytest.raises(InputError, match="dx = 10"):
        fill(pile, tmp_path, dx=10.0)


def test_body_figures(tmp_path, pile):
    from rubblebridge.figures import stage_figures
    from rubblebridge.figures.body import slice_sites

    b = fill(pile, tmp_path, bulk_porosity=0.3, contact_zones="damage")
    x, occ = slice_sites(b, pile.shape)
    in_slice = np.abs(b.position[:, 2]) < 0.5
    assert occ.sum() == in_slice.sum() and np.all(x[:, 2] == 0)
    ball = sites_in_ball(R_BODY, 1.0)
    assert len(x) == np.count_nonzero(pile.shape.contains(ball[ball[:, 2] == 0]))
    paths = stage_figures("body", tmp_path / "figs", b, pile)
    assert [p.name for p in paths] == ["body_porosity_map.png", "body_slice.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


class TestLatticeConformance(FillerConformance):
    backend_name = "lattice"
    options = {"dx": 1.0, "bulk_porosity": 0.55}
