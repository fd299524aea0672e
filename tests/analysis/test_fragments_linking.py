"""Fragment linking is robust on both lattices and under the strain of intact material (MODEL.md §10).

Bodies come from the real ``lattice`` filler on a small embedded simulant (overlapping pebbles in a
10 m sphere, dx = 0.7 m; rubble = the default porosity profile at bulk porosity 0.3). Links: contacts
within 1.2 x the measured lattice spacing (between the first neighbour shell at dx and the second at
sqrt 2 dx, cubic and hcp) plus the initial body's bridging bonds (the minimum spanning forest of its
contact components within sqrt 3 dx), each held until stretched by the same factor. Perturbations: a
random jitter of 1e-6 dx and a uniform stretch of 1e-3 (elastic strains of intact rock are ~1e-3).

A porous body is not one connected lattice by contacts: a few sites lose every first-shell neighbour
to the random vacancies and touch the body only along an edge (sqrt 2 dx) or a corner (*orphans*:
51 fragments, 53 of 8549 sites, in the cubic rubble body here). The bridging bonds attach them; the
checks below are that every undamaged body is one fragment, that a one-particle crack through any
lattice plane still splits a body (the bonds are a forest over the initial components, so they
cannot re-join what a crack separates), and that each check fails with the rule broken on purpose.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from rubblebridge.analysis import AnalysisOptions, analyse
from rubblebridge.analysis.fragments import (BOND_REACH, DEFAULT_LINK_FACTOR, InitialBonds, find_fragments,
                                             initial_bonds, lattice_geometry)
from rubblebridge.backends import StageContext
from rubblebridge.errors import InputError
from rubblebridge.excise import GRAZING, INSIDE, Excised
from rubblebridge.model import OLIVINE, Snapshot
from rubblebridge.shapes import Shape

R, DX = 10.0, 0.7
KINDS = ("rubble", "monolith-random", "monolith-solid")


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
        for kind in KINDS:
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
@pytest.mark.parametrize("kind", KINDS)
def test_undamaged_body_is_one_fragment_under_jitter_and_stretch(bodies, lattice, kind):
    body = bodies[lattice, kind]
    geo = lattice_geometry(body.position, body.spacing)
    assert geo.spacing_m == pytest.approx(DX, rel=1e-9) and geo.lattice == lattice
    # contacts alone: exactly the first-shell components of the exact lattice (orphans included)
    contacts = find_fragments(body.position, geo.spacing_m, body.mass)
    assert same_partition(contacts, first_shell_components(body.position, DX))
    n_contact = int(contacts.max()) + 1
    bonds = initial_bonds(body.position, geo.spacing_m)
    assert bonds.n_contact_components == n_contact and bonds.n_components == 1
    assert bonds.n == n_contact - 1  # a spanning forest: one bond per orphan component
    assert np.all(bonds.length_m <= BOND_REACH * DX * (1 + 1e-9))
    if kind == "monolith-solid":
        assert n_contact == 1
    elif (lattice, kind) == ("cubic", "rubble"):  # the case of the issue (51 by contacts, measured)
        assert n_contact > 20
    for how in ("jitter", "stretch"):
        x = perturbed(body.position, how, DX)
        for f in (0.9 * DEFAULT_LINK_FACTOR, DEFAULT_LINK_FACTOR, 1.1 * DEFAULT_LINK_FACTOR):
            b = initial_bonds(body.position, geo.spacing_m, link_length_factor=f)
            assert find_fragments(x, geo.spacing_m, body.mass, link_length_factor=f, bonds=b).max() == 0, (how, f)
        # broken on purpose (contacts only): the orphans are fragments again
        assert find_fragments(x, geo.spacing_m, body.mass).max() + 1 == n_contact
    # through analyse: the default factor, reported with the length used and the lattice it found
    snap = Snapshot(step=1, time=1.0, position=perturbed(body.position, "stretch", DX), velocity=body.velocity,
                    density=body.density, energy=body.energy, damage=body.damage)
    s = analyse(body, snap, AnalysisOptions(gravity_backend="none", figures=False)).summary
    assert s["link_length_factor"] == DEFAULT_LINK_FACTOR == 1.2
    assert s["link_length_m"] == pytest.approx(1.2 * DX) and s["lattice"] == lattice
    assert s["n_fragments"] == s["n_fragments_initial"] == 1
    assert s["n_fragments_initial_contacts"] == n_contact and s["n_bridging_bonds"] == n_contact - 1
    assert s["m_lr_fraction"] == pytest.approx(1.0, rel=1e-12)


#: crack planes: unit normal and layer spacing (in dx) of the lattice planes
PLANES = {"cubic": {"{100}": ((1.0, 0.0, 0.0), 1.0), "{110}": ((2**-0.5, 2**-0.5, 0.0), 2**-0.5)},
          "hcp": {"basal": ((0.0, 0.0, 1.0), (2.0 / 3.0) ** 0.5)}}


def crack_outcomes(body, normal, layer_dx, bonds_of, *, factor=DEFAULT_LINK_FACTOR, modes=("removed", "opened")):
    """For every lattice plane (3 layers or more from the surface), a crack one particle wide: the
    plane removed (fully damaged in place) or the half beyond it moved 1 dx along the normal (open,
    all particles intact). Yields (plane, mode, split, across): split when the fragments holding
    most of each side differ; across: indices of the particles in the other side's fragment."""
    x0 = body.position
    nrm = np.asarray(normal)
    u = x0 @ nrm / (layer_dx * DX)
    layer = np.round(u - u.min()).astype(int)
    bonds = bonds_of(x0)
    for c in range(3, int(layer.max()) - 2):
        for mode in modes:
            if mode == "removed":
                x, mask, side = x0, layer != c, np.sign(layer - c)
            else:
                x, mask, side = x0 + (layer >= c)[:, None] * nrm * DX, np.ones(len(x0), bool), np.where(
                    layer >= c, 1, -1)
            lab = find_fragments(x, DX, body.mass, mask, link_length_factor=factor, bonds=bonds)
            ok = lab >= 0
            fa = np.bincount(lab[ok & (side < 0)]).argmax()
            fb = np.bincount(lab[ok & (side > 0)]).argmax()
            across = np.flatnonzero(ok & (((side < 0) & (lab == fb)) | ((side > 0) & (lab == fa))))
            yield c, mode, fa != fb, across


def all_initial_pairs(x0: np.ndarray) -> InitialBonds:
    """Broken on purpose: bonds to every initial neighbour within f max(d_i, d_j) (d: initial
    nearest-neighbour distance), i.e. a per-particle Lagrangian link length, not a forest."""
    d = cKDTree(x0).query(x0, k=2)[0][:, 1]
    p = cKDTree(x0).query_pairs(1.2 * d.max() * (1 + 1e-9), output_type="ndarray")
    r = np.linalg.norm(x0[p[:, 0]] - x0[p[:, 1]], axis=1)
    k = r <= 1.2 * np.maximum(d[p[:, 0]], d[p[:, 1]]) * (1 + 1e-9)
    return InitialBonds(p[k], r[k], DX, 1.2, float(r[k].max()), 0, 0)


@pytest.mark.parametrize("lattice,kind", [("cubic", "rubble"), ("hcp", "rubble"), ("cubic", "monolith-solid")])
def test_one_particle_crack_splits_the_body_on_every_lattice_plane(bodies, lattice, kind):
    """Every plane of each orientation (cubic {100}, {110}; hcp basal, across which the layers are
    1.63 dx apart), removed or opened by 1 dx, splits the body into two fragments. Only orphans
    (sites with no first-shell neighbour at t = 0) whose bond crosses the crack go with the far
    side (at most 2 particles, measured). A per-particle link length f max(d_i, d_j) re-joins the
    sides at orphans (measured: 17 of 35 {110} planes in cubic rubble, 2 of 29 basal planes in hcp
    rubble), and contacts at 1.5 dx at every {110} plane: both fail this check."""
    body = bodies[lattice, kind]
    orphans = np.flatnonzero(find_fragments(body.position, DX, body.mass) > 0)
    for name, (nrm, sp) in PLANES[lattice].items():
        res = list(crack_outcomes(body, nrm, sp, lambda x0: initial_bonds(x0, DX)))
        assert len(res) >= 2 * 20
        assert all(split for _, _, split, _ in res), (name, [r[:2] for r in res if not r[2]])
        assert all(np.isin(a, orphans).all() for *_, a in res), name
        if (lattice, kind, name) == ("cubic", "rubble", "{110}"):  # the per-particle rule bridges at orphans
            broken = list(crack_outcomes(body, nrm, sp, all_initial_pairs, modes=("removed",)))
            assert not all(split for *_, split, _ in broken)
        if name == "{110}":  # contacts reaching past the second shell bridge every {110} crack
            wide = list(crack_outcomes(body, nrm, sp, lambda x0: None, factor=1.5, modes=("removed",)))
            assert not any(split for *_, split, _ in wide)


def edge_orphan():
    """A 5^3 cubic block (dx = 1) and one site touching it only along an edge, at (5, 5, 2): its
    face neighbours (4, 5, 2), (5, 4, 2) are vacancies, its bond to (4, 4, 2) is sqrt 2 long."""
    g = np.arange(5.0)
    blk = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return np.concatenate([blk, [[5.0, 5.0, 2.0]]])


def test_bridging_bond_breaks_at_the_same_stretch_as_a_contact():
    """The orphan's sqrt 2 bond holds up to a stretch of f (1.2, and 1.32 at +10 %) and breaks
    beyond it, as a first-shell contact (length 1) breaks beyond f."""
    x0 = edge_orphan()
    for f in (1.2, 1.32):
        b = initial_bonds(x0, 1.0, link_length_factor=f)
        assert b.n == 1 and b.length_m[0] == pytest.approx(2**0.5) and b.n_contact_components == 2
        axis = (x0[-1] - [4.0, 4.0, 2.0]) / 2**0.5
        for stretch, k in ((f * (1 - 1e-6), 1), (f * (1 + 1e-6), 2)):
            x = x0.copy()
            x[-1] = [4.0, 4.0, 2.0] + axis * 2**0.5 * stretch
            assert find_fragments(x, 1.0, 1.0, link_length_factor=f, bonds=b).max() + 1 == k, (f, stretch)
        # the bond needs both ends intact: the anchor fully damaged frees the orphan
        mask = np.ones(len(x0), bool)
        mask[np.flatnonzero(np.all(x0 == [4.0, 4.0, 2.0], axis=1))] = False
        assert find_fragments(x0, 1.0, 1.0, mask, link_length_factor=f, bonds=b).max() + 1 == 2


def test_bonds_stay_within_one_body_and_within_the_reach():
    """No bond joins two groups (target / projectile) however close, nor pieces farther apart than
    sqrt 3 dx (a corner contact); the bonds are the same on a second call (deterministic)."""
    x0 = edge_orphan()
    grp = np.zeros(len(x0), np.int8)
    grp[-1] = 1  # the edge site is another body
    assert initial_bonds(x0, 1.0, group=grp).n == 0
    far = np.concatenate([x0[:-1], [[4.0 + 1.01, 4.0 + 1.01, 4.0 + 1.01]]])  # corner, just beyond sqrt 3
    assert initial_bonds(far, 1.0).n == 0
    near = np.concatenate([x0[:-1], [[5.0, 5.0, 5.0]]])  # corner neighbour of (4, 4, 4), sqrt 3
    b1, b2 = initial_bonds(near, 1.0), initial_bonds(near, 1.0)
    assert b1.n == 1 and b1.length_m[0] == pytest.approx(3**0.5)
    assert np.array_equal(b1.pairs, b2.pairs) and np.array_equal(b1.length_m, b2.length_m)


def test_bad_input_names_the_key():
    x0 = edge_orphan()
    with pytest.raises(InputError, match="spacing = 0"):
        initial_bonds(x0, 0.0)
    with pytest.raises(InputError, match="reach = 1.1"):
        initial_bonds(x0, 1.0, reach=1.1)
    with pytest.raises(InputError, match="link_length_factor = -1"):
        initial_bonds(x0, 1.0, link_length_factor=-1.0)
    b = initial_bonds(x0, 1.0)
    with pytest.raises(InputError, match="same body"):
        find_fragments(x0[:10], 1.0, 1.0, bonds=b)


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
