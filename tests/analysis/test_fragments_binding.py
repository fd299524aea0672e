"""Per-fragment bound/unbound (MODEL.md §10): mutual escape speed, iteration, free particles.

Known answers: the two-body energy (bound iff v_rel^2 / 2 < G (M + m) / d), cross-checked with
REBOUND's orbital elements (e < 1 iff bound, with the masses of both bodies).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import rubblebridge
from rubblebridge.analysis import AnalysisOptions, analyse
from rubblebridge.analysis.escape import bind_fragments
from rubblebridge.backends import G_SI
from rubblebridge.model import Body, Snapshot

RHO, DX = 3000.0, 1.0
M_P = RHO * DX**3  # particle mass, kg


def block(n: int, origin) -> np.ndarray:
    g = np.arange(n) * DX
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + np.asarray(origin, float)


def two_fragments(factor: float, d: float = 40.0):
    """A 5^3 remnant and a 3^3 fragment, centres d apart along x; the fragment moves tangentially
    at ``factor`` x the mutual escape speed relative to the remnant (total momentum zero)."""
    a = block(5, (-2.0, -2.0, -2.0))            # centre of mass at the origin
    b = block(3, (d - 1.0, -1.0, -1.0))         # centre of mass at (d, 0, 0)
    m1, m2 = M_P * len(a), M_P * len(b)
    vesc = math.sqrt(2 * G_SI * (m1 + m2) / d)
    vrel = np.array([0.0, factor * vesc, 0.0])
    v = np.concatenate([np.tile(-m2 / (m1 + m2) * vrel, (len(a), 1)), np.tile(m1 / (m1 + m2) * vrel, (len(b), 1))])
    x = np.concatenate([a, b])
    body = Body.from_arrays(x, M_P, DX, RHO, spacing=DX)
    snap = Snapshot(step=1, time=1.0, position=x, velocity=v, density=body.density, energy=body.energy,
                    damage=np.zeros(len(x)))
    return body, snap, m1, m2, vesc


def rebound_eccentricity(m1, m2, d, vrel):
    rebound = pytest.importorskip("rebound")
    sim = rebound.Simulation()
    sim.G = G_SI
    sim.add(m=m1)
    sim.add(m=m2, x=d, vy=vrel)
    return sim.particles[1].orbit(primary=sim.particles[0]).e


@pytest.mark.parametrize("factor,bound", [(0.98, True), (1.02, False)])
def test_two_fragments_just_inside_and_outside_the_mutual_escape_speed(factor, bound):
    body, snap, m1, m2, vesc = two_fragments(factor)
    res = analyse(body, snap, AnalysisOptions(gravity_backend="none", figures=False))
    s = res.summary
    assert s["n_fragments"] == 2 and s["m_lr_kg"] == pytest.approx(m1)
    frac2 = m2 / (m1 + m2)
    assert s["unbound_mass_fraction"] == pytest.approx(0.0 if bound else frac2)
    assert s["bound_mass_fraction"] == pytest.approx(1.0 if bound else 1 - frac2)
    # both fragments are target material: the bound aggregate is all of it, or the remnant alone
    assert s["bound_aggregate_mass_fraction"] == pytest.approx(1.0 if bound else m1 / (m1 + m2))
    assert s["n_bound_fragments"] == int(bound) and s["n_unbound_fragments"] == int(not bound)
    fs = res.curves["fragment_speeds"]
    # the fragment's speed and distance are relative to the remnant without it: v_rel and d exactly
    assert fs["speed_rel_m_s"][1] == pytest.approx(factor * vesc, rel=1e-9)
    assert fs["distance_m"][1] == pytest.approx(40.0, rel=1e-9)
    assert fs["escape_speed_m_s"][1] == pytest.approx(vesc, rel=1e-9)
    # independent answer: REBOUND's two-body orbit (masses of both) is elliptic iff bound
    e = rebound_eccentricity(m1, m2, 40.0, factor * vesc)
    assert (e < 1.0) == bound
    # broken on purpose: an escape speed from the remnant's mass alone calls the bound pair unbound
    assert factor * vesc > math.sqrt(2 * G_SI * m1 / 40.0)


def test_binding_iterates_until_the_bound_set_is_stable():
    """C is bound only to A + B (not to A alone); B is bound to A. Iteration 1 adds B, 2 adds C,
    3 changes nothing."""
    m = np.array([1e9, 5e8, 1e6])
    x = np.array([[0.0, 0, 0], [30.0, 0, 0], [90.0, 0, 0]])
    v_a = math.sqrt(2 * G_SI * (m[0] + m[2]) / 90.0)          # C vs A alone
    x_ab = (m[0] * x[0] + m[1] * x[1]) / (m[0] + m[1])
    v_ab = math.sqrt(2 * G_SI * (m[0] + m[1] + m[2]) / (90.0 - x_ab[0]))
    assert v_ab > 1.2 * v_a
    v = np.zeros((3, 3))
    v[2, 1] = 0.5 * (v_a + v_ab)
    r = bind_fragments(m, x, v, G=G_SI)
    assert r.bound.tolist() == [True, True, True] and r.converged and r.iterations == 3
    assert r.aggregate_mass_kg == pytest.approx(m.sum())
    # without the iteration (one pass against A alone) C would be unbound
    one = bind_fragments(m, x, v, G=G_SI, max_iter=1)
    assert one.bound.tolist() == [True, True, False] and not one.converged


def test_remnant_ringing_is_not_escape_but_free_particles_are_fragments():
    """A remnant whose particles ring at 100 x its escape speed (zero net momentum) is bound as a
    whole; the per-particle diagnostic calls every particle unbound (the failure MODEL §10 names).
    A fully damaged particle (a one-particle fragment) outside it is bound when slow, unbound when fast."""
    x = block(7, (-3.0, -3.0, -3.0))
    n = len(x)
    M = M_P * n
    vesc_surface = math.sqrt(2 * G_SI * M / 4.0)
    rng = np.random.default_rng(2)
    v = rng.normal(0.0, 100 * vesc_surface, (n, 3))
    v -= v.mean(0)
    d = 12.0
    xs = np.concatenate([x, [[d, 0.0, 0.0], [-d, 0.0, 0.0]]])
    vf = math.sqrt(2 * G_SI * (M + M_P) / d)
    vs = np.concatenate([v, [[0.0, 0.9 * vf, 0.0], [0.0, 1.1 * vf, 0.0]]])
    dmg = np.r_[np.zeros(n), 1.0, 1.0]
    body = Body.from_arrays(xs, M_P, DX, RHO, spacing=DX)
    snap = Snapshot(step=1, time=1.0, position=xs, velocity=vs, density=body.density, energy=body.energy, damage=dmg)
    res = analyse(body, snap, AnalysisOptions(figures=False), gravity=rubblebridge.backend("gravity", "direct"))
    s = res.summary
    assert s["n_fragments"] == 1 and s["n_free_particles"] == 2
    assert res.particles["unbound"].tolist() == [False] * n + [False, True]
    assert s["unbound_mass_fraction"] == pytest.approx(1 / (n + 2))
    assert s["free_particle_mass_fraction"] == pytest.approx(2 / (n + 2))
    assert s["unbound_mass_fraction_per_particle"] > 0.99  # the diagnostic counts the ringing
