"""Fragment linking is robust on both lattices and under the strain of intact material (MODEL.md §10).

Bodies come from the real ``lattice`` filler on a small embedded simulant (overlapping pebbles in a
10 m sphere, dx = 0.7 m). The link length is 1.2 x the measured lattice spacing: between the first
neighbour shell (dx, cubic and hcp) and the second (sqrt 2 dx). Perturbations: a random jitter of
1e-6 dx and a uniform stretch of 1e-3 (elastic strains of intact rock are ~1e-3).

A porous body (rubble, monolith-random) is not one connected lattice: a few sites lose every
first-shell neighbour to the random vacancies and touch the body only along an edge (sqrt 2 dx) or
a corner. Those *orphans* are a property of the fill, present at every link length below sqrt 2 dx
(the old 1.0 h included); the checks below are that the perturbations change nothing, that a solid
body is exactly one fragment, and that the orphans are exactly the sites with no first-shell path.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from rubblebridge.analysis import AnalysisOptions, analyse
from rubblebridge.analysis.fragments import DEFAULT_LINK_FACTOR, find_fragments, lattice_geometry
from rubblebridge.backends import StageContext
from rubblebridge.excise import GRAZING, INSIDE, Excised
from rubblebridge.model import OLIVINE, Snapshot
from rubblebridge.shapes import Shape

R, DX = 10.0, 0.7


def simulant(seed: int = 0, n: int = 120) -> Excised:
    """Overlapping pebbles (radii 2-5 m) covering most of a 10 m sphere."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(-R - 2, R + 2, (8 * n, 3))
    c = c[np.linalg.norm(c, axis=1) < R + 2][:n]
    r = rng.uniform(2.0, 5.0, len(c))
    keep = np.linalg.norm(c, axis=1) - r < R
    c, r = c[keep], r[keep]
    d = np.linalg.norm(c, axis=1)
    return Excised(shape=Shape.sphere(R), position=c, radius=r,
                   status=np.where(d + r <= R, INSIDE, GRAZING).astype(np.int8),
                   inside_volume=4 / 3 * np.pi * r**3, equivalent_radius=r,
                   pebble_id=np.arange(len(r), dtype=np.int32))


@pytest.fixture(scope="module")
def bodies(tmp_path_factory):
    from rubblebridge_lattice import LatticeFiller, LatticeOptions

    ex = simulant()
    out = {}
    for lattice in ("cubic", "hcp"):
        for kind in ("rubble", "monolith-random", "monolith-solid"):
            opts = LatticeOptions(dx=DX, lattice=lattice, body=kind, bulk_porosity=0.30)
            ctx = StageContext(workdir=tmp_path_factory.mktemp("fill"), seed=5, progress=False)
            out[lattice, kind] = LatticeFiller(opts).fill(ex, OLIVINE, ctx)
    return out


def first_shell_components(x: np.ndarray, dx: float) -> np.ndarray:
    """Components of the exact lattice by its first neighbour shell (pairs at dx to 1e-6)."""
    pairs = cKDTree(x).query_pairs(dx * (1 + 1e-6), output_type="ndarray")
    g = csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(x), len(x)))
    return connected_components(g, directed=False)[1]


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    pairs = np.unique(np.stack([a, b], 1), axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


def perturbed(x: np.ndarray, how: str, dx: float) -> np.ndarray:
    if how == "jitter":
        return x + np.random.default_rng(1).normal(0.0, 1e-6 * dx, x.shape)
    return x.mean(0) + (x - x.mean(0)) * (1.0 + 1e-3)


@pytest.mark.parametrize("lattice", ["cubic", "hcp"])
@pytest.mark.parametrize("kind", ["rubble", "monolith-random", "monolith-solid"])
def test_undamaged_body_is_one_fragment_under_jitter_and_stretch(bodies, lattice, kind):
    body = bodies[lattice, kind]
    geo = lattice_geometry(body.position, body.spacing)
    assert geo.spacing_m == pytest.approx(DX, rel=1e-9) and geo.lattice == lattice
    exact = find_fragments(body.position, geo.spacing_m, body.mass)
    truth = first_shell_components(body.position, DX)
    assert same_partition(exact, truth)  # 1.2 dx links exactly the first shell of the exact lattice
    n_orphan = int((exact > 0).sum())
    if kind == "monolith-solid":
        assert exact.max() == 0  # one fragment
    else:  # orphans of the random vacancies: < 1 % of the sites (measured 0.6 % cubic, <= 0.02 % hcp)
        assert n_orphan < 0.01 * body.n
    for how in ("jitter", "stretch"):
        lab = find_fragments(perturbed(body.position, how, DX), geo.spacing_m, body.mass)
        assert same_partition(lab, exact), how
        assert int(lab.max()) + 1 == int(exact.max()) + 1
    # through analyse: the default factor, reported with the length used and the lattice it found
    snap = Snapshot(step=1, time=1.0, position=perturbed(body.position, "stretch", DX), velocity=body.velocity,
                    density=body.density, energy=body.energy, damage=body.damage)
    s = analyse(body, snap, AnalysisOptions(gravity_backend="none", figures=False)).summary
    assert s["link_length_factor"] == DEFAULT_LINK_FACTOR == 1.2
    assert s["link_length_m"] == pytest.approx(1.2 * DX) and s["lattice"] == lattice
    assert s["n_fragments"] == s["n_fragments_initial"] == int(exact.max()) + 1
    assert s["m_lr_fraction"] > 0.99


@pytest.mark.parametrize("lattice", ["cubic", "hcp"])
def test_exact_dx_linking_fails_under_noise(bodies, lattice):
    """The old definition (link length = h = dx, factor 1.0) on the same solid body: a 1e-6 dx
    jitter cuts about half the first-shell links (measured 193 fragments cubic, 25 hcp: the rest
    still percolates), a 1e-3 stretch cuts all of them (every particle alone)."""
    body = bodies[lattice, "monolith-solid"]
    assert find_fragments(body.position, DX, body.mass, link_length_factor=1.0).max() == 0  # exact: one
    jit = find_fragments(perturbed(body.position, "jitter", DX), DX, body.mass, link_length_factor=1.0)
    assert jit.max() + 1 > 10
    st = find_fragments(perturbed(body.position, "stretch", DX), DX, body.mass, link_length_factor=1.0)
    assert st.max() + 1 == body.n


def test_link_factor_below_second_shell_keeps_edge_contacts_apart():
    """Two cubic blocks touching only along an edge (sqrt 2 dx apart) are two fragments at 1.2 dx
    and at 1.32 dx (+10 %), one at 1.5 dx: the default stays below the second shell."""
    g = np.arange(4.0)
    blk = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x = np.concatenate([blk, blk + [4.0, 4.0, 0.0]])  # (3,3,z) and (4,4,z): sqrt 2 apart
    for f, k in ((1.2, 2), (1.32, 2), (1.5, 1)):
        assert find_fragments(x, 1.0, 1.0, link_length_factor=f).max() + 1 == k


def _cracked_ball(seed: int = 3):
    """A jittered (0.03 dx) cubic ball, fully damaged in a crater and along three random planar
    cracks one to two particles thick: an impact-like end state with fragments of every size."""
    rng = np.random.default_rng(seed)
    n = 14
    g = np.arange(-n, n + 1, dtype=float)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x = x[np.linalg.norm(x, axis=1) <= n]
    dmg = np.zeros(len(x))
    dmg[np.linalg.norm(x - [0, 0, n], axis=1) < 6.0] = 1.0
    for _ in range(3):
        nrm = rng.normal(size=3)
        nrm /= np.linalg.norm(nrm)
        off = rng.uniform(-4, 4)
        dmg[np.abs(x @ nrm - off) < 0.75] = 1.0
    return x + rng.normal(0.0, 0.03, x.shape), dmg


def test_largest_remnant_is_insensitive_to_the_link_factor():
    """M_lr of a cracked, jittered body moves < 1 % for link factors 1.2 -+ 10 %; the exact-dx
    linking (1.0) loses most of it (the check fails with the old definition)."""
    x, dmg = _cracked_ball()
    ok = dmg < 1
    mlr = {}
    for f in (1.0, 1.08, 1.1, 1.2, 1.32):
        lab = find_fragments(x, 1.0, 1.0, ok, link_length_factor=f)
        mlr[f] = np.bincount(lab[lab >= 0]).max() / len(x)
    for f in (1.08, 1.32):
        assert abs(mlr[f] / mlr[1.2] - 1) < 0.01, mlr
    # around the old factor 1.0 the same criterion fails: half the first-shell pairs are cut
    assert abs(mlr[1.0] / mlr[1.1] - 1) > 0.01, mlr
