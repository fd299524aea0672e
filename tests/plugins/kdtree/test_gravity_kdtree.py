"""k-D tree gravity (``kdtree``): accuracy against the exact direct sum and analytic
potentials, monotone theta, tree reuse, ramp, option validation, edge cases."""

from __future__ import annotations

import subprocess
import sys

import numba
import numpy as np
import pytest

import rubblebridge
from rubblebridge.errors import InputError

from conformance import GravityConformance

G = 6.674e-11


def uniform_sphere(n, R=1.0, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    return u * (R * rng.uniform(0, 1, n) ** (1 / 3))[:, None]


def clumpy(n, seed=0):
    """20 % uniform background (unit sphere) + 20 Plummer clumps."""
    rng = np.random.default_rng(seed)
    nb = n // 5
    parts = [uniform_sphere(nb, seed=seed + 1)]
    cnt = np.full(20, (n - nb) // 20)
    cnt[: n - nb - cnt.sum()] += 1
    for c in range(20):
        ctr = uniform_sphere(1, R=0.8, seed=seed + 100 + c)[0]
        a = rng.uniform(0.01, 0.05)
        r = np.minimum(a / np.sqrt(rng.uniform(0, 1, cnt[c]) ** (-2 / 3) - 1), 0.5)
        u = rng.normal(size=(cnt[c], 3))
        u /= np.linalg.norm(u, axis=1)[:, None]
        parts.append(ctr + u * r[:, None])
    return np.concatenate(parts)


def errors(acc, pot, ref_a, ref_p):
    ea = np.linalg.norm(acc - ref_a, axis=1) / np.linalg.norm(ref_a, axis=1)
    ep = np.abs(pot - ref_p) / np.abs(ref_p)
    return ea, ep


def kd(**o):
    return rubblebridge.backend("gravity", "kdtree", **o)


@pytest.fixture(scope="module")
def sets():
    out = {}
    for name, x in (("uniform", uniform_sphere(30000, R=500.0, seed=3)), ("clumpy", clumpy(30000, seed=4) * 500.0)):
        m = np.random.default_rng(5).uniform(0.5, 1.5, x.shape[0]) * 1e9
        ref = rubblebridge.backend("gravity", "direct").compute(x, m)
        out[name] = (x, m, ref)
    return out


# ----------------------------------------------------------------------------- accuracy


@pytest.mark.parametrize("name", ["uniform", "clumpy"])
def test_default_accuracy_vs_direct(sets, name):
    x, m, (ra, rp) = sets[name]
    acc, pot = kd().compute(x, m)
    ea, ep = errors(acc, pot, ra, rp)
    assert np.median(ea) <= 5e-4 and np.percentile(ea, 99) <= 2e-3, (np.median(ea), np.percentile(ea, 99))
    assert np.percentile(ep, 99) <= 2e-4
    # momentum: the approximate forces are nearly antisymmetric
    net = np.linalg.norm((m[:, None] * acc).sum(0)) / np.sum(m * np.linalg.norm(acc, axis=1))
    assert net < 1e-3


@pytest.mark.parametrize("name", ["uniform", "clumpy"])
def test_theta_monotone(sets, name):
    x, m, (ra, rp) = sets[name]
    med, p99, pmed, work = [], [], [], []
    for theta in (1.0, 0.8, 0.6, 0.4, 0.3):
        g = kd(theta=theta)
        ea, ep = errors(*g.compute(x, m), ra, rp)
        med.append(np.median(ea))
        p99.append(np.percentile(ea, 99))
        pmed.append(np.median(ep))
        work.append(g.last_stats["pc_per_particle"] + g.last_stats["pp_leaves_per_leaf"])
    assert np.all(np.diff(med) < 0) and np.all(np.diff(p99) < 0) and np.all(np.diff(pmed) < 0), (med, p99, pmed)
    assert np.all(np.diff(work) > 0)
    assert med[-1] < 1e-4
    assert p99[-1] < 4e-4  # no precision floor (cancellations at the centres of clumps)


def test_monopole_and_cycle_split(sets):
    x, m, (ra, rp) = sets["clumpy"]
    ea_q, _ = errors(*kd().compute(x, m), ra, rp)
    ea_m, _ = errors(*kd(quadrupole=False).compute(x, m), ra, rp)
    assert np.median(ea_m) > 2 * np.median(ea_q)  # the quadrupole terms matter
    assert np.percentile(ea_m, 99) < 2e-2
    gc = kd(split="cycle")
    ea_c, _ = errors(*gc.compute(x, m), ra, rp)
    assert np.percentile(ea_c, 99) <= 2e-3


def test_softening_matches_direct():
    x = uniform_sphere(4000, R=10.0, seed=8)
    m = np.full(4000, 1e6)
    zeta = 0.5  # m^2, comparable to the spacing^2
    ra, rp = rubblebridge.backend("gravity", "direct", softening=zeta).compute(x, m)
    ea, ep = errors(*kd(softening=zeta).compute(x, m), ra, rp)
    assert np.percentile(ea, 99) < 2e-3 and np.percentile(ep, 99) < 2e-4


def lattice_sphere(R, a):
    k = int(np.ceil(R / a))
    g = np.arange(-k, k + 1) * a
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return x[np.linalg.norm(x, axis=1) < R]


def test_uniform_sphere_potential_analytic():
    """Interior of a homogeneous sphere: Phi = -G M (3 R^2 - r^2) / (2 R^3).

    Particles on a simple-cubic lattice (spacing a): the discrete sum at a lattice
    site differs from the continuum by the lattice's Madelung term +2.8373 G m / a
    (sum'_n 1/|n| minus the continuum integral for the SC lattice)."""
    a = 1.0
    x = lattice_sphere(30.5, a)  # ~1.2e5 particles
    n = x.shape[0]
    mp = 1e6
    m = np.full(n, mp)
    M = m.sum()
    R = (3 * n * a**3 / (4 * np.pi)) ** (1 / 3)  # volume-equivalent radius
    _, pot = kd().compute(x, m)
    r = np.linalg.norm(x, axis=1)
    inner = r < 0.8 * R
    expect = -G * M * (3 * R**2 - r**2) / (2 * R**3) + 2.8373 * G * mp / a
    rel = np.abs(pot[inner] / expect[inner] - 1)
    assert rel.max() < 1e-3, rel.max()
    assert np.median(rel) < 3e-4


def test_potential_energy_uniform_sphere(sets):
    x, m, (_, rp) = sets["uniform"]
    W = kd().potential_energy(x, m)
    assert W < 0
    assert abs(W / (0.5 * np.dot(m, rp)) - 1) < 5e-5
    M = m.sum()
    assert abs(W / (-0.6 * G * M**2 / 500.0) - 1) < 2e-2  # homogeneous sphere, finite N


def test_lists_follow_the_documented_criterion():
    """Two-phase walk: a PC cell B satisfies |x_cm(B) - x_cell(X)| - rcell(X) >
    (2/sqrt3) bmax(B)/theta + rcell(B) for X = A's group node (always when B is
    larger than the group) or X = the leaf A itself, and aspect(B) <= c_max, so
    every particle of A is farther than R_open(B) from x_cm(B); PP leaves fail
    the leaf test; every other particle is covered exactly once."""
    from rubblebridge_kdtree import KDTreeOptions, _interact, build_tree, make_lists

    x = clumpy(4000, seed=91)
    m = np.ones(4000)
    o = KDTreeOptions(theta=0.7, n_emax=8)
    t, P, _ = build_tree(x, m, o)
    L = make_lists(t)
    first = (1 << t.depth) - 1
    glev = _interact.group_level(t.depth)
    assert glev < t.depth
    ropen = 2 / np.sqrt(3) * t.bmax / 0.7 + t.rcell
    level = np.floor(np.log2(np.arange(len(t.lo)) + 1)).astype(int)
    n_group_only = 0
    for q in range(0, 1 << t.depth, 7):
        A = first + q
        G = ((A + 1) >> (t.depth - glev)) - 1

        def test(X, cells):
            return np.linalg.norm(t.node[cells, 1:4] - t.ctr[X], axis=1) - t.rcell[X] > ropen[cells]

        pc = L.pc[L.pc_ptr[q]:L.pc_ptr[q + 1]]
        pp = L.pp[L.pp_ptr[q]:L.pp_ptr[q + 1]]
        by_group, by_leaf = test(G, pc), test(A, pc)
        assert np.all(by_group | by_leaf) and np.all(t.aspect[pc] <= o.c_max)
        assert np.all(by_group[level[pc] < glev])
        n_group_only += int(np.sum(by_group & ~by_leaf))
        members = P[:, t.lo[A]:t.hi[A]].T
        dmin = np.min(np.linalg.norm(t.node[pc, None, 1:4] - members[None], axis=2), axis=1)
        assert np.all(dmin > ropen[pc])
        assert not np.any(test(A, pp) & (t.aspect[pp] <= o.c_max))
        covered = np.zeros(4000, int)
        for k in np.concatenate([pc, pp, [A]]):
            covered[t.lo[k]:t.hi[k]] += 1
        assert np.all(covered == 1)
    assert n_group_only > 0  # the group phase does decide some cells on its own


# ----------------------------------------------------------------------------- reuse


def _reference_from_lists(tree, lists, x, m, options):
    """Independent numpy evaluation of given interaction lists: cell moments
    straight from the members, sums in double precision."""
    idx = tree.idx
    xs = x[idx]
    ms = m[idx]
    lo, hi = tree.lo, tree.hi
    first = (1 << tree.depth) - 1
    zeta = options.softening
    acc = np.zeros_like(xs)
    pot = np.zeros(len(ms))

    def cell(k):
        y = xs[lo[k]:hi[k]]
        w = ms[lo[k]:hi[k]]
        M = w.sum()
        c = (w[:, None] * y).sum(0) / M
        d = y - c
        Q = 3 * np.einsum("i,ij,ik->jk", w, d, d) - np.eye(3) * np.sum(w * (d**2).sum(1))
        return M, c, Q

    nn = len(lo)
    CM, CC, CQ = np.zeros(nn), np.zeros((nn, 3)), np.zeros((nn, 3, 3))
    for k in range(nn):
        if hi[k] > lo[k]:
            CM[k], CC[k], CQ[k] = cell(k)
    for q in range(1 << tree.depth):
        A = first + q
        a, b = lo[A], hi[A]
        if b == a:
            continue
        src = [np.arange(a, b)] + [np.arange(lo[L], hi[L]) for L in lists.pp[lists.pp_ptr[q]:lists.pp_ptr[q + 1]]]
        src = np.concatenate(src)
        d = xs[src][None, :, :] - xs[a:b][:, None, :]  # (targets, sources, 3)
        r2 = (d**2).sum(2) + zeta
        self_pair = src[None, :] == np.arange(a, b)[:, None]
        w = np.where(self_pair, 0.0, ms[src][None, :] / np.where(self_pair, 1.0, r2) ** 1.5)
        acc[a:b] += np.einsum("ts,tsk->tk", w, d)
        pot[a:b] -= np.where(self_pair, 0.0, ms[src][None, :] / np.sqrt(np.where(self_pair, 1.0, r2))).sum(1)
        B = lists.pc[lists.pc_ptr[q]:lists.pc_ptr[q + 1]]
        d = CC[B][None, :, :] - xs[a:b][:, None, :]  # (targets, cells, 3)
        r = np.sqrt((d**2).sum(2) + zeta)
        Qd = np.einsum("cjk,tck->tcj", CQ[B], d)
        dQd = (Qd * d).sum(2)
        M = CM[B][None, :]
        acc[a:b] += (((M / r**3 + 2.5 * dQd / r**7)[:, :, None] * d) - Qd / r[:, :, None] ** 5).sum(1)
        pot[a:b] -= (M / r + 0.5 * dQd / r**5).sum(1)
    out_a = np.empty_like(acc)
    out_p = np.empty_like(pot)
    out_a[idx] = acc * options.G
    out_p[idx] = pot * options.G
    return out_a, out_p


def test_reuse_equals_fresh_evaluation_over_same_lists():
    from rubblebridge_kdtree import evaluate_lists

    n = 3000
    x0 = uniform_sphere(n, R=50.0, seed=21)
    m = np.random.default_rng(22).uniform(1e6, 3e6, n)
    g = kd(n_steps=5)
    g.evaluate(x0, m)
    assert not g.last_reused and g.n_builds == 1
    tree, lists = g.tree, g.lists
    # small motion: well inside R_save x leaf size
    x1 = x0 + np.random.default_rng(23).normal(size=x0.shape) * 1e-3
    a1, p1 = g.evaluate(x1, m)
    assert g.last_reused and g.n_reuses == 1 and g.n_builds == 1
    assert g.tree is tree and g.lists is lists
    # the same lists, evaluated afresh (moments rebuilt from the new positions)
    fa, fp = evaluate_lists(tree, lists, x1, m, g.options)
    np.testing.assert_array_equal(a1, fa)
    np.testing.assert_array_equal(p1, fp)
    # and an independent double-precision numpy evaluation of those lists
    ra, rp = _reference_from_lists(tree, lists, x1, m, g.options)
    ea, ep = errors(a1, p1, ra, rp)
    assert ea.max() < 1e-5 and ep.max() < 1e-6
    # still accurate against the exact sum
    da, dp = rubblebridge.backend("gravity", "direct").compute(x1, m)
    ea, _ = errors(a1, p1, da, dp)
    ef, _ = errors(*kd().compute(x1, m), da, dp)
    assert np.percentile(ea, 99) < 1.2 * np.percentile(ef, 99) + 1e-4


def test_lists_stored_in_one_walk_whatever_the_buffer_guess():
    """make_lists stores the lists in one walk into buffers sized by a guess; leaves beyond it
    are walked again: the lists are those of a counting walk followed by a filling one, for any
    guess, all leaves or some; a tree built for a few targets (a hot set) lists their leaves,
    a full call on it then lists the rest and gives the bits of the full lists."""
    from rubblebridge_kdtree import _interact, all_leaves, build_tree, evaluate_lists, make_lists

    n = 3000
    x0 = uniform_sphere(n, R=50.0, seed=27)
    m = np.random.default_rng(28).uniform(1e6, 3e6, n)
    tree = build_tree(x0, m, kd().options)[0]
    every = all_leaves(tree)
    some = every.copy()
    some[1::3] = 0
    for mask in (every, some):
        t = tree
        npp, npc = _interact.count_lists(t.lo, t.hi, t.wk, t.ctr, t.rcell, t.depth, numba.get_num_threads(), mask)
        ref = (np.r_[0, np.cumsum(npp)], np.r_[0, np.cumsum(npc)])
        seen = set()
        for guess in (None, (1, 1), (0.5 * npp[mask == 1].mean(), 0.9 * npc[mask == 1].mean()), (1e3, 1e4)):
            L = make_lists(tree, mask, guess)
            np.testing.assert_array_equal(L.pp_ptr, ref[0])
            np.testing.assert_array_equal(L.pc_ptr, ref[1])
            seen.add((L.pp.tobytes(), L.pc.tobytes()))
        # the guesses reach both paths: all stored in the one walk, and most leaves walked again
        caps = {"tiny": (8, 8), "ample": (int(npp.sum()) + 1, int(npc.sum()) + 1)}
        rest = {k: _interact.make_lists(t.lo, t.hi, t.wk, t.ctr, t.rcell, t.depth, 1, mask, *c)[-1]
                for k, c in caps.items()}
        assert rest["ample"] == 0 and rest["tiny"] > 0.9 * mask.sum()
        assert len(seen) == 1   # the same lists whether all, some or none of the leaves fitted
        # and they are the lists the documented criterion gives (the filling walk)
        pp = np.empty(ref[0][-1], dtype=np.int32)
        pc = np.empty(ref[1][-1], dtype=np.int32)
        rows, unused = np.empty((1, 0), dtype=np.int32), np.empty(0, dtype=np.int64)
        _interact._walk_all(t.lo, t.hi, t.wk, t.ctr, t.rcell, t.depth, numba.get_num_threads(), _interact.FILL,
                            ref[0], pp, ref[1], pc, npp, npc, mask, rows, rows, unused, unused, unused)
        assert seen == {(pp.tobytes(), pc.tobytes())}
    # the hot-set path: a build for a few targets, then full calls on the kept tree
    hot = np.arange(0, n, 97)
    g = kd(n_steps=10)
    g.evaluate(x0, m, targets=hot)
    tree, part = g.tree, g.listed.copy()
    assert 0 < part.sum() < 0.2 * part.size
    full = make_lists(tree)
    rng = np.random.default_rng(29)
    for k in range(2):
        xk = x0 + rng.normal(size=x0.shape) * 1e-3
        a, p = g.evaluate(xk, m)
        assert g.last_reused and g.tree is tree and g.listed.sum() == part.size
        fa, fp = evaluate_lists(tree, full, xk, m, g.options)
        np.testing.assert_array_equal(a, fa)
        np.testing.assert_array_equal(p, fp)
    # broken on purpose: the moments of the build (not of the current positions) in the sums
    # change the bits the comparison checks
    sa, _ = evaluate_lists(tree, full, x0, m, g.options)
    assert np.abs(sa - a).max() > 1e-6 * np.abs(a).max()


def test_first_evaluate_equals_compute():
    x = clumpy(5000, seed=31) * 100.0
    m = np.full(5000, 1e7)
    g = kd()
    a1, p1 = g.evaluate(x, m)
    a2, p2 = g.compute(x, m)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(p1, p2)


def test_rebuild_after_n_steps():
    x = uniform_sphere(2000, R=10.0, seed=41)
    m = np.full(2000, 1e6)
    g = kd(n_steps=3)
    flags = []
    for k in range(7):
        g.evaluate(x + 1e-6 * k, m)
        flags.append(g.last_reused)
    assert flags == [False, True, True, False, True, True, False]
    assert g.n_builds == 3 and g.n_reuses == 4


def test_rebuild_after_large_motion():
    x = uniform_sphere(2000, R=10.0, seed=42)
    m = np.full(2000, 1e6)
    g = kd(r_save=0.4, n_direct=0)
    g.evaluate(x, m)
    x2 = x.copy()
    x2[7] += 20.0  # one particle leaves its leaf by far more than R_save x size
    a, p = g.evaluate(x2, m)
    assert not g.last_reused and g.n_builds == 2
    assert g.last_excursion == 0.0
    # a rebuilt result is a fresh one
    a2, p2 = kd().compute(x2, m)
    np.testing.assert_array_equal(a, a2)
    # reuse disabled: always rebuilds
    h = kd(reuse=False)
    h.evaluate(x, m)
    h.evaluate(x, m)
    assert h.n_builds == 2 and not h.last_reused
    # particle count changed: rebuild
    g.evaluate(x[:1500], m[:1500])
    assert not g.last_reused


def _escapee_reference(tree, lists, x, m, options, esc):
    """numpy: the kept lists with the escapees (original indices) massless, plus their direct
    pull on every particle, and each escapee's plain direct field (double precision)."""
    m0 = m.copy()
    m0[esc] = 0.0
    ra, rp = _reference_from_lists(tree, lists, x, m0, options)
    for e in esc:
        d = x[e] - x
        r2 = (d**2).sum(1) + options.softening
        r2[e] = np.inf
        ra += options.G * m[e] * d / r2[:, None] ** 1.5
        rp -= options.G * m[e] / np.sqrt(r2)
    da, dp = rubblebridge.backend("gravity", "direct", G=options.G, softening=options.softening).compute(x, m)
    ra[esc], rp[esc] = da[esc], dp[esc]
    return ra, rp


def test_escapees_summed_directly():
    """A few particles that left their leaves (beyond r_save) are taken out of the kept tree and
    summed directly: the result is that of the kept lists with them massless plus their direct
    terms, as accurate as a fresh tree; more than n_direct of them rebuild."""
    n = 3000
    x0 = uniform_sphere(n, R=50.0, seed=24)
    m = np.random.default_rng(25).uniform(1e6, 3e6, n)
    g = kd(n_steps=50, n_direct=4)
    g.evaluate(x0, m)
    tree, lists = g.tree, g.lists
    x1 = x0 + np.random.default_rng(26).normal(size=x0.shape) * 1e-3
    esc = np.array([5, 700, 2100])
    x1[esc] += [[30.0, 0.0, 0.0], [0.0, -12.0, 3.0], [0.0, 0.0, 80.0]]   # two inside the body, one out
    a1, p1 = g.evaluate(x1, m)
    assert g.last_reused and g.last_direct == 3 and g.n_builds == 1 and g.tree is tree
    ra, rp = _escapee_reference(tree, lists, x1, m, g.options, esc)
    ea, ep = errors(a1, p1, ra, rp)
    assert ea.max() < 1e-5 and ep.max() < 1e-6
    # the escapees' own fields and the body's are as accurate as a fresh tree's
    da, dp = rubblebridge.backend("gravity", "direct").compute(x1, m)
    ea, _ = errors(a1, p1, da, dp)
    ef, _ = errors(*kd().compute(x1, m), da, dp)
    assert ea[esc].max() < 1e-10
    assert np.percentile(ea, 99) < 1.2 * np.percentile(ef, 99) + 1e-4
    # broken on purpose: the escapees kept in their leaves (the old lists, their masses in the
    # moments: the cells they stretch are accepted too close) fail the accuracy bound; without
    # their direct pull the others miss it
    ka, kp = _reference_from_lists(tree, lists, x1, m, g.options)
    assert np.percentile(errors(ka, kp, da, dp)[0], 99) > 1.2 * np.percentile(ef, 99) + 1e-4
    m0 = m.copy()
    m0[esc] = 0.0
    na, npot = _reference_from_lists(tree, lists, x1, m0, g.options)
    assert errors(na, npot, ra, rp)[0].max() > 1e-5
    # targets: the same bits as the full call
    h = kd(n_steps=50, n_direct=4)
    h.evaluate(x0, m)
    tg = np.r_[esc, np.arange(0, n, 7)]
    ta, tp = h.evaluate(x1, m, targets=tg)
    np.testing.assert_array_equal(ta, a1[tg])
    np.testing.assert_array_equal(tp, p1[tg])
    # one escapee more than n_direct: a rebuild
    x2 = x1.copy()
    x2[[11, 12]] += 40.0
    g.evaluate(x2, m)
    assert not g.last_reused and g.n_builds == 2 and g.last_direct == 0


def test_ramp_and_reset():
    x = uniform_sphere(1000, R=10.0, seed=51)
    m = np.full(1000, 1e6)
    g = kd(t_ramp=2e-3)
    a_full, p_full = g.compute(x, m)
    a0, _ = g.evaluate(x, m, t=0.0)
    assert np.all(a0 == 0)
    a, p = g.evaluate(x, m, t=5e-4)
    assert g.last_reused
    np.testing.assert_allclose(a, 0.25 * a_full, rtol=1e-12)
    np.testing.assert_allclose(p, 0.25 * p_full, rtol=1e-12)
    a, _ = g.evaluate(x, m, t=1.0)
    np.testing.assert_allclose(a, a_full, rtol=1e-12)
    g.reset()
    assert g.tree is None
    g.evaluate(x, m)
    assert not g.last_reused


# ----------------------------------------------------------------------------- options, edges


@pytest.mark.parametrize("key,value,match", [
    ("theta", 0.0, "theta = 0.0: must be > 0"),
    ("theta", -1, "theta"),
    ("n_emax", 0, "n_emax = 0: must be >= 1"),
    ("n_emax", 2.5, "n_emax = 2.5: must be an integer"),
    ("c_max", 0.5, "c_max = 0.5: must be >= 1"),
    ("r_save", -0.1, "r_save = -0.1: must be >= 0"),
    ("n_steps", 0, "n_steps = 0: must be >= 1"),
    ("split", "median", "split = 'median': must be one of"),
    ("quadrupole", "yes", "quadrupole = 'yes': must be true or false"),
    ("softening", -1.0, "softening"),
    ("bogus", 1, "unknown key"),
])
def test_option_validation(key, value, match):
    with pytest.raises(InputError, match=match):
        kd(**{key: value})


def test_one_and_two_bodies():
    acc, pot = kd().compute(np.array([[1.0, 2.0, 3.0]]), np.array([5.0]))
    assert np.all(acc == 0) and np.all(pot == 0)
    x = np.array([[0.0, 0, 0], [0.0, 3.0, 4.0]])
    m = np.array([2e9, 5e9])
    zeta = 1e-2
    for o in ({}, {"n_emax": 1}):
        acc, pot = kd(softening=zeta, **o).compute(x, m)
        s = (25.0 + zeta) ** 1.5
        rtol = 1e-12 if not o else 1e-6  # n_emax = 1: two leaves, single-precision PP
        np.testing.assert_allclose(acc[0], G * 5e9 * np.array([0, 3, 4]) / s, rtol=rtol)
        np.testing.assert_allclose(acc[1], -G * 2e9 * np.array([0, 3, 4]) / s, rtol=rtol)
        np.testing.assert_allclose(pot, [-G * 5e9 / np.sqrt(25 + zeta), -G * 2e9 / np.sqrt(25 + zeta)], rtol=rtol)
    acc, pot = kd().compute(np.zeros((0, 3)), np.zeros(0))
    assert acc.shape == (0, 3) and pot.shape == (0,)


@pytest.mark.parametrize("n", [3, 17, 100, 1025])
def test_small_n_and_coincident_points(n):
    rng = np.random.default_rng(n)
    x = rng.normal(size=(n, 3))
    x[1] = x[0]  # coincident pair, no softening: contributes nothing, no NaN
    m = rng.uniform(1, 2, n)
    ra, rp = rubblebridge.backend("gravity", "direct", softening=0.0).compute(x, m)
    for ne in (1, 8):
        acc, pot = kd(softening=0.0, n_emax=ne).compute(x, m)
        assert np.all(np.isfinite(acc)) and np.all(np.isfinite(pot))
        ea, ep = errors(acc, pot, ra, rp)
        # a few particles: single cells dominate, so only the bulk is tight
        assert np.median(ea) < 5e-3 and ea.max() < 3e-2 and ep.max() < 3e-3


def test_flat_and_collinear_sets():
    """Zero-thickness cells are not 'elongated': a flat disc stays O(N log N)."""
    rng = np.random.default_rng(61)
    n = 8000
    x = np.zeros((n, 3))
    x[:, :2] = rng.uniform(-1, 1, (n, 2))
    m = np.ones(n)
    g = kd(G=1.0)
    acc, pot = g.compute(x, m)
    ra, rp = rubblebridge.backend("gravity", "direct", G=1.0).compute(x, m)
    ea, _ = errors(acc, pot, ra, rp)
    # in-plane forces of a sheet nearly cancel inside: relative errors are larger
    assert np.median(ea) < 1e-3 and np.percentile(ea, 99) < 1.5e-2
    assert g.last_stats["pp_leaves_per_leaf"] < 0.2 * g.last_stats["n_leaves"]
    line = np.zeros((500, 3))
    line[:, 0] = np.sort(rng.uniform(0, 1, 500))
    acc, _ = kd(G=1.0).compute(line, np.ones(500))
    assert np.all(np.isfinite(acc)) and np.all(acc[:, 1:] == 0)


def test_deterministic_and_thread_independent():
    x = clumpy(6000, seed=71)
    m = np.random.default_rng(72).uniform(1, 2, 6000)
    a1, p1 = kd().compute(x, m)
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        a2, p2 = kd().compute(x, m)
    finally:
        numba.set_num_threads(old)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(p1, p2)
    # input order changes the tree (median ties), not the physics
    perm = np.random.default_rng(73).permutation(6000)
    a3, _ = kd().compute(x[perm], m[perm])
    d = np.linalg.norm(a3 - a1[perm], axis=1) / np.linalg.norm(a1[perm], axis=1)
    assert np.percentile(d, 99) < 1e-3


def test_plugin_import_is_light():
    code = ("import sys, rubblebridge_kdtree, rubblebridge; "
            "b = rubblebridge.backend('gravity', 'kdtree'); "
            "assert 'rubblebridge_kdtree._interact' not in sys.modules; "
            "assert 'rubblebridge_kdtree._sums' not in sys.modules; "
            "assert 'rubblebridge_kdtree._tree' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["uniform", "clumpy"])
def test_accuracy_1e5_vs_direct(name):
    n = 100_000
    x = uniform_sphere(n, seed=81) if name == "uniform" else clumpy(n, seed=82)
    m = np.full(n, 1.0 / n)
    ra, rp = rubblebridge.backend("gravity", "direct", G=1.0).compute(x, m)
    ea, ep = errors(*kd(G=1.0).compute(x, m), ra, rp)
    assert np.median(ea) <= 5e-4 and np.percentile(ea, 99) <= 2e-3
    assert np.median(ep) <= 1e-4 and np.percentile(ep, 99) <= 5e-4


class TestKDTreeConformance(GravityConformance):
    backend_name = "kdtree"
    rtol = 2e-3


# ----------------------------------------------------------------------------- targets


def test_targets_equal_the_full_evaluation_to_the_bit():
    """compute_on / evaluate(targets=): only the leaves holding targets are walked and
    evaluated, and each target gets the bits of the full evaluation, so a field split
    over ranks (each its own atoms) does not depend on the number of ranks. Also through
    tree reuse, with the target set changing between calls (lists extended to the union)."""
    n = 6000
    x = clumpy(n, seed=81) * 300.0
    m = np.random.default_rng(82).uniform(1e6, 2e6, n)
    g = kd()
    a, p = g.compute(x, m)
    left = np.flatnonzero(x[:, 0] < np.median(x[:, 0]))           # a spatial half, as one rank's atoms
    a_l, p_l = g.compute_on(x, m, left)
    assert np.array_equal(a_l, a[left]) and np.array_equal(p_l, p[left])
    # broken on purpose: a rank that saw only its own atoms' masses gets another field
    m_own = np.zeros(n)
    m_own[left] = m[left]
    a_bad, _ = g.compute_on(x, m_own, left)
    assert np.abs(a_bad - a[left]).max() > 0.1 * np.abs(a[left]).max()
    # a spatial half touches about half the leaves: the subset is not computed in full and sliced
    st = g.last_stats
    assert st["n_leaves_evaluated"] < 0.7 * st["n_leaves"]
    scattered = np.random.default_rng(83).permutation(n)[:500]     # unsorted, any order
    a_s, p_s = g.compute_on(x, m, scattered)
    assert np.array_equal(a_s, a[scattered]) and np.array_equal(p_s, p[scattered])
    # per-step path: two "ranks" (each its half, halves swapping) against one full evaluate
    full, ranks = kd(n_steps=4), (kd(n_steps=4), kd(n_steps=4))
    rng = np.random.default_rng(84)
    xk = x.copy()
    for k in range(6):
        xk = xk + rng.normal(size=x.shape) * 0.02
        af, pf = full.evaluate(xk, m, t=None)
        own = (xk[:, 0] < np.median(xk[:, 0])) ^ bool(k % 2)
        for r, sel in ((ranks[0], np.flatnonzero(own)), (ranks[1], np.flatnonzero(~own))):
            ar, pr = r.evaluate(xk, m, targets=sel)
            assert r.last_reused == full.last_reused
            assert np.array_equal(ar, af[sel]) and np.array_equal(pr, pf[sel]), k
    assert full.n_reuses >= 3   # the reuse path was exercised


def test_targets_out_of_range_are_refused():
    x = uniform_sphere(100, seed=85)
    m = np.ones(100)
    with pytest.raises(InputError, match=r"targets.*\[0, 99\]"):
        kd().compute_on(x, m, np.array([3, 100]))
    with pytest.raises(InputError, match="targets"):
        kd().evaluate(x, m, targets=np.array([0.5]))
