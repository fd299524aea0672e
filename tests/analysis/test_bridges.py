"""Single-particle necks (rubblebridge.analysis.bridges) against brute force: remove each
vertex, label the rest, take the lighter side of the largest split."""

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from rubblebridge.analysis.bridges import neck_masses


def brute(n, pairs, mass):
    out = np.zeros(n)
    full = _components(n, pairs, np.ones(n, bool))
    for v in range(n):
        keep = np.ones(n, bool)
        keep[v] = False
        lab = _components(n, pairs, keep)
        comp = full[v]
        members = np.flatnonzero((full == comp) & keep)
        sides = {}
        for i in members:
            sides[lab[i]] = sides.get(lab[i], 0.0) + mass[i]
        if len(sides) > 1:
            out[v] = sum(sides.values()) - max(sides.values())   # all but the heaviest piece
    return out


def _components(n, pairs, keep):
    ok = keep[pairs[:, 0]] & keep[pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
    p = pairs[ok]
    g = coo_matrix((np.ones(len(p)), (p[:, 0], p[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]


def test_a_path_and_two_blobs_on_one_particle():
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4]])
    np.testing.assert_array_equal(neck_masses(5, pairs, np.ones(5)), [0, 1, 2, 1, 0])
    # two triangles joined through vertex 3 (a triangle's vertices split nothing)
    pairs = np.array([[0, 1], [1, 2], [2, 0], [2, 3], [3, 4], [4, 5], [5, 6], [6, 4]])
    m = np.array([1, 1, 1, 5, 1, 1, 10.0])
    got = neck_masses(7, pairs, m)
    # removing 3 leaves {0,1,2} = 3 and {4,5,6} = 12; removing 2: {0,1} = 2 lost; removing 4: {5,6} = 11
    # stays, {0,1,2,3} = 8 is lost
    np.testing.assert_allclose(got, [0, 0, 2, 3, 8, 0, 0])


@pytest.mark.parametrize("seed", range(12))
def test_random_graphs_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 40))
    k = int(rng.integers(0, 3 * n))
    pairs = rng.integers(0, n, (k, 2))          # duplicates, self loops, several components
    mass = rng.uniform(0.1, 3.0, n)
    np.testing.assert_allclose(neck_masses(n, pairs, mass), brute(n, pairs, mass), rtol=1e-12, atol=0)


def test_a_lattice_slab_has_no_neck_until_cut_to_one_particle():
    """A 6x6x3 cubic block joined to another by a 1-particle chain: only the chain holds mass."""
    pts = [(x, y, z) for x in range(6) for y in range(6) for z in range(3)]
    a = np.array(pts, float)
    b = a + [0, 0, 5]
    chain = np.array([[2, 2, 3], [2, 2, 4]], float)
    x = np.concatenate([a, b, chain])
    from scipy.spatial import cKDTree

    pairs = cKDTree(x).query_pairs(1.2, output_type="ndarray")
    held = neck_masses(len(x), pairs, np.ones(len(x)))
    # only the chain (each holds a 108-particle block) and its two anchors (107) are necks
    assert np.count_nonzero(held) == 4 and sorted(held[held > 0]) == [107, 107, 108, 108]
