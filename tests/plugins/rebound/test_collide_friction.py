"""The frictional hard-sphere resolver of the ``rebound`` aggregator, called by real REBOUND."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

rebound = pytest.importorskip("rebound")
pytest.importorskip("llvmlite")

from rebound.simulation import CollisionS, Simulation  # noqa: E402
from rubblebridge_rebound import collide  # noqa: E402
from rubblebridge_rebound.collide import FrictionResolver, resolve_reference  # noqa: E402

from rubblebridge.errors import SolverError  # noqa: E402


def two_body(x1, v1, x2, v2, m1=1.0, m2=1.0, r1=1.0, r2=1.0):
    sim = rebound.Simulation()
    sim.add(m=m1, r=r1, x=x1[0], y=x1[1], z=x1[2], vx=v1[0], vy=v1[1], vz=v1[2])
    sim.add(m=m2, r=r2, x=x2[0], y=x2[1], z=x2[2], vx=v2[0], vy=v2[1], vz=v2[2])
    return sim


def velocities(sim):
    return np.array([[p.vx, p.vy, p.vz] for p in sim.particles])


def collide_once(resolver_pointer, sim, p1=0, p2=1):
    c = CollisionS()
    c.p1, c.p2 = p1, p2
    resolver_pointer(ctypes.byref(sim), c)
    return velocities(sim)


def random_collisions(n, seed):
    """Overlapping, approaching pairs in random geometry (some deeply overlapping)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        r1, r2 = rng.uniform(0.3, 2.0, 2)
        n_hat = rng.normal(size=3)
        n_hat /= np.linalg.norm(n_hat)
        d = (r1 + r2) * rng.uniform(0.3, 0.999)
        x1 = rng.normal(size=3)
        x2 = x1 - d * n_hat
        v1, v2 = rng.normal(size=3), rng.normal(size=3)
        if (v1 - v2) @ (x1 - x2) >= 0:
            v1, v2 = v2, v1
        out.append(dict(x1=x1, v1=v1, x2=x2, v2=v2, m1=rng.uniform(0.1, 5), m2=rng.uniform(0.1, 5), r1=r1, r2=r2))
    return out


@pytest.mark.parametrize("mcv", [0.0, 3.0])
def test_frictionless_resolver_is_reboundss_hardsphere(mcv):
    """friction = 0 gives REBOUND's own hardsphere rule (normal restitution and its minimum
    separation push), called on the same collisions through REBOUND's C function."""
    e = 0.4
    ours = FrictionResolver(e, mcv, 0.0)
    builtin = rebound.simulation.COLRFF(rebound.clibrebound.reb_collision_resolve_hardsphere)
    cor = rebound.simulation.CORFF(lambda sim, v: e)
    for case in random_collisions(40, seed=1):
        a = two_body(case["x1"], case["v1"], case["x2"], case["v2"], case["m1"], case["m2"], case["r1"], case["r2"])
        b = two_body(case["x1"], case["v1"], case["x2"], case["v2"], case["m1"], case["m2"], case["r1"], case["r2"])
        b._coefficient_of_restitution = cor
        b.minimum_collision_velocity = mcv
        got, want = collide_once(ours.pointer, a), collide_once(builtin, b)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-13)


def test_sticking_and_sliding_against_hand_computed_values():
    """Equal masses, head-on normal approach at 1 m/s along x with e = 0.4 (dv_n = 1.4) and
    mu = 0.5 (tangential impulse limit 0.7 m/s in relative velocity)."""
    res = FrictionResolver(0.4, 0.0, 0.5)
    # slow sliding (0.1 m/s < 0.7): it stops, the normal velocity reverses with e
    v = collide_once(res.pointer, two_body((0, 0, 0), (1.0, 0.1, 0), (1.9, 0, 0), (0, 0, 0)))
    np.testing.assert_allclose(v, [[0.3, 0.05, 0.0], [0.7, 0.05, 0.0]], atol=1e-14)
    # fast sliding (5 m/s > 0.7): Coulomb-limited, the relative tangential speed drops by 0.7
    v = collide_once(res.pointer, two_body((0, 0, 0), (1.0, 5.0, 0), (1.9, 0, 0), (0, 0, 0)))
    np.testing.assert_allclose(v, [[0.3, 4.65, 0.0], [0.7, 0.35, 0.0]], atol=1e-14)
    assert res.take_counts() == (2, 1)
    assert res.take_counts() == (0, 0)
    # separating or not touching: nothing happens
    for x2, v1 in (((1.9, 0, 0), (-1.0, 0.3, 0)), ((2.1, 0, 0), (1.0, 0.3, 0))):
        v = collide_once(res.pointer, two_body((0, 0, 0), v1, x2, (0, 0, 0)))
        np.testing.assert_array_equal(v, [v1, [0, 0, 0]])


@pytest.mark.parametrize("mu", [0.1, 0.5, 2.0])
def test_friction_rule_conserves_momentum_and_dissipates(mu):
    res = FrictionResolver(0.4, 2.0, mu, omega=(0.02, -0.1, 0.05))
    for case in random_collisions(60, seed=2):
        sim = two_body(case["x1"], case["v1"], case["x2"], case["v2"], case["m1"], case["m2"], case["r1"], case["r2"])
        v = collide_once(res.pointer, sim)
        want = resolve_reference(**case, e=0.4, mcv=2.0, mu=mu, omega=(0.02, -0.1, 0.05))
        np.testing.assert_allclose(v, np.array(want), rtol=1e-12, atol=1e-13)
        m = np.array([case["m1"], case["m2"]])
        p0 = case["m1"] * case["v1"] + case["m2"] * case["v2"]
        np.testing.assert_allclose((m[:, None] * v).sum(0), p0, rtol=1e-12, atol=1e-12)
        # without the minimum-separation push the rule never adds kinetic energy
        sim0 = two_body(case["x1"], case["v1"], case["x2"], case["v2"], case["m1"], case["m2"], case["r1"], case["r2"])
        v0 = collide_once(FrictionResolver(0.4, 0.0, mu).pointer, sim0)
        ke = lambda vv: 0.5 * float((m * (vv**2).sum(1)).sum())  # noqa: E731
        assert ke(v0) <= ke(np.array([case["v1"], case["v2"]])) * (1 + 1e-12)


def test_rigid_rotation_of_the_pile_is_not_braked():
    """Two touching pebbles co-rotating with the pile (v21 = Omega x x21 plus a small approach):
    with Omega given, friction leaves the rotation alone; with Omega = 0 it would brake it."""
    omega = np.array([0.0, 0.0, 0.3])
    x1, x2 = np.array([1.0, 0.0, 0.0]), np.array([-0.9, 0.0, 0.0])
    v1 = np.cross(omega, x1) + [-0.01, 0, 0]
    v2 = np.cross(omega, x2) + [0.01, 0, 0]
    corot = collide_once(FrictionResolver(0.4, 0.0, 0.5, omega=omega).pointer, two_body(x1, v1, x2, v2))
    plain = collide_once(FrictionResolver(0.4, 0.0, 0.0).pointer, two_body(x1, v1, x2, v2))
    braked = collide_once(FrictionResolver(0.4, 0.0, 0.5).pointer, two_body(x1, v1, x2, v2))
    np.testing.assert_allclose(corot, plain, atol=1e-15)
    assert abs(braked[0, 1] - braked[1, 1]) < abs(plain[0, 1] - plain[1, 1]) - 0.01


def rebound_pair_run(resolve, t_end=3.0):
    """An oblique two-sphere collision integrated by REBOUND (direct collision search)."""
    sim = two_body((-3.0, 0.6, 0.1), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), m1=1.0, m2=2.0,
                   r1=0.5, r2=0.6)
    sim.integrator = "leapfrog"
    sim.dt = 1e-3
    sim.gravity = "none"
    sim.collision = "direct"
    if isinstance(resolve, FrictionResolver):
        resolve.install(sim)
    else:
        sim.collision_resolve = "hardsphere"
        sim.coefficient_of_restitution = lambda s, v: 0.4
    sim.integrate(t_end)
    return sim


def test_resolver_inside_a_rebound_run():
    """REBOUND calls the compiled resolver from its own collision loop: with friction = 0 the
    run follows REBOUND's hardsphere run; with friction the pair conserves momentum, loses more
    energy, and leaves with less relative sliding."""
    a = rebound_pair_run(FrictionResolver(0.4, 0.0, 0.0))
    b = rebound_pair_run("hardsphere")
    np.testing.assert_allclose(velocities(a), velocities(b), rtol=1e-10, atol=1e-12)
    res = FrictionResolver(0.4, 0.0, 0.5)
    c = rebound_pair_run(res)
    n, _ = res.take_counts()
    assert n >= 1
    vb, vc = velocities(b), velocities(c)
    m = np.array([1.0, 2.0])
    np.testing.assert_allclose((m[:, None] * vc).sum(0), [1.0, 0.0, 0.0], atol=1e-12)
    ke = lambda v: 0.5 * float((m * (v**2).sum(1)).sum())  # noqa: E731
    assert ke(vc) < ke(vb) < 0.5
    assert not np.allclose(vc, vb)


def sliding_pebble(mu, v0=1.0, g=1.0, R=1e4, r=1.0, dt=1e-3, t_end=5.0):
    """A 1 m pebble launched at v0 along the top of a R = 10 km sphere whose gravity at the
    surface is g (a flat floor on the scale of the slide; v0^2 / R << g): REBOUND integrates
    the resting contact as a chatter of hard-sphere collisions. Returns (arc length slid, v_x)."""
    sim = rebound.Simulation()
    sim.G = 1.0
    sim.add(m=g * R * R, r=R)
    sim.add(m=1.0, r=r, z=R + r, vx=v0)
    sim.integrator = "leapfrog"
    sim.dt = dt
    sim.gravity = "basic"
    sim.collision = "direct"
    sim.minimum_collision_velocity = 0.02 / dt  # the aggregator's default separation_rate
    res = FrictionResolver(0.4, sim.minimum_collision_velocity, mu)
    res.install(sim)
    sim.integrate(t_end, exact_finish_time=0)
    p, f = sim.particles[1], sim.particles[0]
    return R * np.arctan2(p.x - f.x, p.z - f.z), p.vx, res.take_counts()


@pytest.mark.parametrize("mu", [0.25, 0.5, 1.0])
def test_sliding_pebble_stops_after_the_coulomb_distance(mu):
    """Kinetic friction decelerates a sliding pebble at mu g: it stops after v0^2 / (2 mu g)
    (measured 2.0000, 1.0002, 0.5001 m for mu 0.25, 0.5, 1 against 2, 1, 0.5 m), even though
    the normal force is only the time average of discrete collision impulses."""
    dist, vx, (n, sliding) = sliding_pebble(mu)
    assert dist == pytest.approx(1.0 / (2.0 * mu), rel=2e-3)
    assert abs(vx) < 1e-3
    assert n > 4000 and 0 < sliding < n  # a collision nearly every step; the last ones stick
    # frictionless, it keeps sliding at v0
    dist0, vx0, _ = sliding_pebble(0.0)
    assert dist0 == pytest.approx(5.0, rel=2e-3) and vx0 == pytest.approx(1.0, rel=2e-3)


def test_failed_calling_convention_check_is_a_clear_error(monkeypatch):
    """The self-check of a new resolver (ctypes passes the collision struct by the C ABI)
    refuses to run on a mismatch (faked here: the real check passes on this platform)."""
    monkeypatch.setattr(collide, "resolve_reference", lambda *a, **k: (np.zeros(3), np.ones(3)))
    with pytest.raises(SolverError, match="calling-convention check.*friction = 0"):
        FrictionResolver(0.4, 0.0, 0.5)


def test_non_finite_rotation_rate_is_refused():
    res = FrictionResolver(0.4, 0.0, 0.5)
    with pytest.raises(SolverError, match="non-finite pile rotation rate"):
        res.omega = (np.nan, 0.0, 0.0)


def test_rebound_structures_as_the_trampoline_assumes():
    """The trampoline reads r->N, r->particles and the collision's p1/p2 at the offsets ctypes
    gives; this pins the 64-bit layout it was built for."""
    assert ctypes.sizeof(ctypes.c_size_t) == 8
    assert Simulation.N.offset % 8 == 0 and Simulation._particles.offset % 8 == 0
    assert (CollisionS.p1.offset, CollisionS.p2.offset) == (0, 8)
    assert ctypes.sizeof(CollisionS) > 16  # passed in memory (byval) on System V x86-64
