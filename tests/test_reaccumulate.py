"""Re-accumulation (MODEL.md §10): hand-off of fragments as spheres, the REBOUND reaccumulator
(real REBOUND, kdtree gravity, the aggregator's collision resolver), the optional stage, and
Q*_D vs Q*_S in campaigns."""

from __future__ import annotations

import json
import math
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

import rubblebridge
from rubblebridge.backends import G_SI, StageContext
from rubblebridge.errors import InputError
from rubblebridge.model import FLAG_ERODED, Body, Snapshot
from rubblebridge.reaccumulate import HandOff, bound_to_largest, contacts, handoff, push_apart

TINY = Path(__file__).parent / "data" / "tiny.toml"
RHO = 3000.0


def _backend(**kw):
    names = {(r, n) for r, n, ok, _ in rubblebridge.backends() if ok}
    if ("reaccumulator", "rebound") not in names:
        pytest.skip("the rebound reaccumulator is not available")
    return rubblebridge.backend("reaccumulator", "rebound", **kw)


def _run(ho, tmp_path, resume=False, **kw):
    return _backend(**kw).reaccumulate(ho, StageContext(workdir=tmp_path, progress=False, resume=resume))


def homologous_cloud(n: int, k: float, seed: int = 3, G: float = G_SI) -> HandOff:
    """n equal spheres (r = 1 m) at random in a sphere of volume filling 0.3, moving radially at k
    times the local escape speed v_esc(d) = sqrt(2 G M(<d) / d): the energy of every shell,
    (k^2 - 1) G M(<d) / d, is negative for k < 1 (it falls back) and positive for k > 1 (it
    escapes); the flow is homologous, so shells never cross."""
    rng = np.random.default_rng(seed)
    r = np.full(n, 1.0)
    m = 4.0 / 3.0 * np.pi * r**3 * RHO
    R = float((n / 0.3) ** (1.0 / 3.0))
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    d = R * rng.uniform(0.0, 1.0, n) ** (1.0 / 3.0)
    vesc = np.sqrt(2.0 * G * m.sum() * (d / R) ** 3 / d)
    return HandOff.from_spheres(m, r, u * d[:, None], k * vesc[:, None] * u, target_radius=R)


# --------------------------------------------------------------------------- hand-off


def test_handoff_makes_one_sphere_per_fragment_and_free_particle():
    """Two fragments (a 3x3x3 block at rest, a 2x2x2 block moving), three fully damaged free
    particles and one eroded particle: masses, volume-equivalent radii, centres of mass and
    velocities are the sums and mass-weighted means of their particles."""
    dx = 1.0
    g = np.arange(3.0)
    a = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    b = np.stack(np.meshgrid(g[:2], g[:2], g[:2], indexing="ij"), -1).reshape(-1, 3) + [10.0, 0, 0]
    free = np.array([[20.0, 0, 0], [20.0, 5, 0], [20.0, 10, 0]])
    ero = np.array([[40.0, 0, 0]])
    x = np.concatenate([a, b, free, ero])
    n = len(x)
    m = np.full(n, RHO * dx**3)
    m[27] *= 2.0  # one heavier particle in fragment b (its centre of mass moves)
    dens = np.full(n, RHO)
    v = np.zeros((n, 3))
    v[27:35] = [0.0, 2.0, 0.0]
    v[35:38] = [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]
    dmg = np.zeros(n)
    dmg[35:38] = 1.0
    flags = np.zeros(n, np.uint8)
    flags[38] = FLAG_ERODED
    body = Body.from_arrays(x, m, np.full(n, dx), dens, spacing=dx, velocity=v, damage=dmg, flags=flags)
    snap = Snapshot(step=1, time=0.5, position=x, velocity=v, density=dens, energy=np.zeros(n), damage=dmg)
    ho = handoff(body, snap, link_length_factor=1.2)
    assert ho.n == 5 and list(ho.n_particles) == [27, 8, 1, 1, 1] and list(ho.fragment_id) == [0, 1, -1, -1, -1]
    np.testing.assert_allclose(ho.mass_kg, RHO * np.array([27, 9, 1, 1, 1]), rtol=1e-14)
    # volume from m / rho of each particle: the heavier particle counts twice
    np.testing.assert_allclose(ho.radius_m, (3 * np.array([27, 9, 1, 1, 1]) / (4 * np.pi)) ** (1 / 3), rtol=1e-14)
    np.testing.assert_allclose(ho.position_m[0], [1, 1, 1], atol=1e-14)
    wb = m[27:35] / m[27:35].sum()
    np.testing.assert_allclose(ho.position_m[1], (wb[:, None] * b).sum(0), atol=1e-13)
    np.testing.assert_allclose(ho.velocity_m_s[1], [0, 2, 0], atol=1e-14)
    np.testing.assert_allclose(ho.velocity_m_s[2:], v[35:38], atol=1e-14)
    assert ho.eroded_mass_kg == pytest.approx(RHO) and ho.total_mass_kg == pytest.approx(m.sum())
    # a stated density overrides the particles' own: r = (3 m / (4 pi rho))^(1/3)
    ho2 = handoff(body, snap, link_length_factor=1.2, density=2 * RHO)
    np.testing.assert_allclose(ho2.radius_m, ho.radius_m * 0.5 ** (1 / 3), rtol=1e-13)
    # the analysis stage's labels are used as given
    fid = np.full(n, -1)
    ho3 = handoff(body, snap, fragment_id=fid)
    assert ho3.n == n - 1 and (ho3.fragment_id == -1).all()
    with pytest.raises(InputError, match="density"):
        handoff(body, snap, density=-1.0)
    # free-fall time of the target: sqrt(R^3 / (G M)) with R = sqrt(5/3) r_g
    M = m[body.body_id == 0].sum()
    assert ho.t_ff_s == pytest.approx(math.sqrt(ho.target_radius_m**3 / (G_SI * M)), rel=1e-12)


def test_contacts_and_push_apart_handle_a_broad_size_range():
    """One 20 m sphere among 400 small ones: the pair search finds exactly the brute-force
    contacts, and push-apart leaves no overlap above the tolerance."""
    rng = np.random.default_rng(5)
    x = np.concatenate([[[0.0, 0, 0]], rng.uniform(-30, 30, (400, 3))])
    r = np.concatenate([[20.0], rng.uniform(0.5, 1.0, 400)])
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    i, j = np.triu_indices(len(r), 1)
    brute = {(a, b) for a, b in zip(i, j) if d[a, b] < r[a] + r[b] + 0.1}
    assert {tuple(p) for p in contacts(x, r, 0.1)} == brute and len(brute) > 50
    m = r**3
    xn, sweeps, after, before = push_apart(x, r, m, 1e-3)
    assert before > 1.0 and after <= 1e-3 and sweeps > 0
    dn = np.linalg.norm(xn[:, None] - xn[None], axis=2)
    assert (r[i] + r[j] - dn[i, j]).max() <= 1e-3
    assert np.linalg.norm(xn[0] - x[0]) < 1.0  # the heavy sphere hardly moves


def test_bound_to_largest_is_iterative():
    """A body unbound from the remnant alone (0.5 v^2 = 0.45 G M / d at 3 d, binding 0.333 G M / d)
    is bound once a bound companion (0.5 M at rest at d) joins: 1.5 M at 8 d / 3 binds 0.5625 G M / d
    (the iteration of MODEL.md §10); a body at 10 d with 0.5 v^2 = 0.2 G M / d stays unbound
    (binding 0.15 G M / d even with the companion)."""
    M, d = 1e12, 1000.0
    gm = G_SI * M / d
    x = np.array([[0.0, 0, 0], [d, 0, 0], [3 * d, 0, 0], [0, 10 * d, 0]])
    m = np.array([M, 0.5 * M, 1.0, 1.0])
    v = np.array([[0.0, 0, 0], [0, 0, 0], [0, math.sqrt(0.9 * gm), 0], [math.sqrt(0.4 * gm), 0, 0]])
    seed = np.array([True, False, False, False])
    assert list(bound_to_largest(x, v, m, seed)) == [True, True, True, False]
    # without the companion the body at 3 d is unbound
    assert list(bound_to_largest(x[[0, 2]], v[[0, 2]], m[[0, 2]], seed[[0, 2]])) == [True, False]


# --------------------------------------------------------------------------- REBOUND, known answers


def test_two_spheres_bounce_or_stay_by_restitution_and_escape_speed(tmp_path):
    """Head-on contact at speed u: with restitution e the pair separates at e u; it stays
    together (one contact cluster) when e u < v_esc = sqrt(2 G (m1 + m2) / (r1 + r2)) and
    escapes (two bodies) when e u > v_esc. Measured with e = 0.4 at e u = 0.75 and 1.25 v_esc."""
    e = 0.4
    r1, r2 = 1.0, 0.7
    m1, m2 = (4 / 3 * np.pi * np.array([r1, r2]) ** 3 * RHO)
    vesc = math.sqrt(2 * G_SI * (m1 + m2) / (r1 + r2))
    out = {}
    for f in (0.75, 1.25):
        u = f * vesc / e
        x = np.array([[0.0, 0, 0], [r1 + r2 + 1e-3, 0, 0]])
        v = np.array([[m2 / (m1 + m2) * u, 0, 0], [-m1 / (m1 + m2) * u, 0, 0]])
        ho = HandOff.from_spheres([m1, m2], [r1, r2], x, v, target_radius=5.0)
        res = _run(ho, tmp_path / f"{f}", restitution=e, friction=0.0, t_ff_multiple=20.0)
        out[f] = res.summary
    assert out[0.75]["m_lr_fraction"] == pytest.approx(1.0, rel=1e-12) and out[0.75]["n_escaped"] == 0
    assert out[1.25]["m_lr_fraction"] == pytest.approx(m1 / (m1 + m2), rel=1e-12) and out[1.25]["n_escaped"] == 1


def test_slow_contact_merges_conserving_mass_momentum_and_volume(tmp_path):
    """merge = true: two spheres touching at half their mutual escape speed become one sphere
    of mass m1 + m2, radius (r1^3 + r2^3)^(1/3), moving with the pair's centre-of-mass velocity."""
    r1, r2 = 1.0, 0.6
    m1, m2 = 4 / 3 * np.pi * np.array([r1, r2]) ** 3 * RHO
    vesc = math.sqrt(2 * G_SI * (m1 + m2) / (r1 + r2))
    x = np.array([[0.0, 0, 0], [r1 + r2 + 1e-3, 0, 0]])
    v = np.array([[0.0, 0.3 * vesc, 0], [-0.5 * vesc, 0.3 * vesc, 0]])
    ho = HandOff.from_spheres([m1, m2], [r1, r2], x, v, target_radius=5.0)
    res = _run(ho, tmp_path, merge=True)
    s = res.summary
    assert s["n_merges"] == 1 and res.n == 1 and list(res.body_of) == [0, 0]
    assert res.mass_kg[0] == pytest.approx(m1 + m2, rel=1e-14)
    assert res.radius_m[0] == pytest.approx((r1**3 + r2**3) ** (1 / 3), rel=1e-14)
    vcm = (m1 * v[0] + m2 * v[1]) / (m1 + m2)
    np.testing.assert_allclose(res.velocity_m_s[0], vcm, atol=1e-9 * vesc)


@pytest.mark.parametrize("merge", [False, True])
def test_cloud_below_escape_speed_collapses_above_it_disperses(tmp_path, merge):
    """Homologous cloud of 150 spheres: at k = 0.5 of the local escape speed every shell is bound
    and the cloud falls back into one body (merge) or one cluster of touching bodies; at k = 2
    every shell is unbound and the cloud disperses. Tolerance: a few bodies may be flung out
    by collisions in the collapse (5 % of the mass); the dispersing flow keeps only mutually
    bound neighbour pairs together (largest cluster below 5 %)."""
    lo = _run(homologous_cloud(150, 0.5), tmp_path / "lo", merge=merge).summary
    hi = _run(homologous_cloud(150, 2.0), tmp_path / "hi", merge=merge).summary
    assert lo["m_lr_fraction"] >= 0.95 and lo["bound_mass_fraction"] >= 0.95
    if merge:
        assert lo["largest_body_fraction"] >= 0.95
    assert hi["m_lr_fraction"] < 0.05 and hi["bound_mass_fraction"] < 0.05 and hi["escaped_mass_fraction"] > 0.95


def test_collapse_check_fails_without_gravity(tmp_path):
    """The same bound cloud with gravity 100x too weak in the integration (G / 100; the hand-off
    speeds still use the true G) flies apart: the collapse check above would fail."""
    broken = _run(homologous_cloud(150, 0.5), tmp_path, G=G_SI / 100).summary
    assert broken["m_lr_fraction"] < 0.5


def test_resumed_run_follows_the_uninterrupted_path(tmp_path):
    """A run resumed from its last checkpoint (every t_ff) ends in exactly the state of the
    uninterrupted run."""
    ho = homologous_cloud(60, 0.5)
    a = _run(ho, tmp_path, t_ff_multiple=3.0, checkpoint_interval=1.0)
    assert (tmp_path / "rebound_reaccumulate_state.npz").exists()
    b = _run(ho, tmp_path, resume=True, t_ff_multiple=3.0, checkpoint_interval=1.0)
    np.testing.assert_array_equal(a.position_m, b.position_m)
    np.testing.assert_array_equal(a.velocity_m_s, b.velocity_m_s)
    assert a.summary["n_steps"] == b.summary["n_steps"]
    assert len(a.history["t_s"]) == len(b.history["t_s"])


def test_options_are_validated():
    with pytest.raises(InputError, match="t_ff_multiple"):
        _backend(t_ff_multiple=-1.0)
    with pytest.raises(InputError, match="box_factor"):
        _backend(escape_radius=10.0, box_factor=20.0)
    with pytest.raises(InputError, match="restitution"):
        _backend(restitution=1.5)


# --------------------------------------------------------------------------- the stage


def _tiny(**tables) -> dict:
    data = tomllib.loads(TINY.read_text())
    for k, v in tables.items():
        data[k] = v
    return data


def test_stage_is_off_without_a_table_and_leaves_earlier_hashes_alone(tmp_path):
    from rubblebridge import runfile
    from rubblebridge.run import Run

    off = Run.from_dict(_tiny(), output=tmp_path / "a.h5md")
    on = Run.from_dict(_tiny(reaccumulate={"t_ff_multiple": 5.0}), output=tmp_path / "b.h5md")
    dis = Run.from_dict(_tiny(reaccumulate={"enabled": False}), output=tmp_path / "c.h5md")
    assert not off.stage_on("reaccumulate") and on.stage_on("reaccumulate") and not dis.stage_on("reaccumulate")
    assert off.config.stage_hash("analysis") == on.config.stage_hash("analysis")
    assert runfile.STAGES[-1] == "reaccumulate"
    with pytest.raises(InputError, match="reaccumulate.t_ff_multiple"):
        Run.from_dict(_tiny(reaccumulate={"t_ff_multiple": 0.0}))
    with pytest.raises(InputError, match="reaccumulate"):
        Run.from_dict(_tiny(reaccumulate={"t_ff_multipel": 1.0}))
    with pytest.raises(InputError, match="is off"):
        off.load("reaccumulate")


@pytest.mark.slow
def test_sub_and_super_catastrophic_impacts_after_reaccumulation(tmp_path):
    """The tiny 7 m rubble pile (reference SPH, 3 ms), then 10 t_ff of re-accumulation: a 0.7 m
    projectile at 300 m/s (Q = 125 J/kg) leaves M_lr/M_target >= 0.5, a 1 m one at 5 km/s
    (Q = 9.5e4 J/kg) < 0.5. Measured: 0.996 and 0.435 (the SPH M_lr: gravity of a 7 m body binds
    nothing that moves at m/s). 37 s at load average 4.7 on 2 cores (186 s at load 10)."""
    from rubblebridge.run import Run

    base = _tiny(reaccumulate={"t_ff_multiple": 10.0})
    base["solver"]["t_end"] = 3e-3
    base["aggregate"]["allow_unsettled"] = True
    shared = tmp_path / "shared.h5md"
    Run.from_dict(base, output=shared, name="tiny", progress=False).execute(until="fill")
    out = {}
    for name, radius, speed in (("sub", 0.7, 300.0), ("super", 1.0, 5000.0)):
        d = json.loads(json.dumps(base))
        d["impact"].update(radius=radius, speed=speed)
        path = tmp_path / f"{name}.h5md"
        shutil.copyfile(shared, path)
        s = Run.from_dict(d, output=path, name="tiny", progress=False).execute()
        out[name] = s
        r = s["reaccumulate"]
        assert r["t_end_s"] > 0 and r["n_bodies_initial"] >= 1 and "m_lr_fraction_before" in r
    assert out["sub"]["reaccumulate"]["m_lr_fraction"] >= 0.5
    assert out["super"]["reaccumulate"]["m_lr_fraction"] < 0.5


# --------------------------------------------------------------------------- campaigns


def test_campaign_reports_qstar_d_with_the_stage_and_qstar_s_without(tmp_path, monkeypatch):
    """A series with a known answer: members whose M_lr falls linearly in Q. Without the stage the
    campaign interpolates analysis.m_lr_fraction = 1 - Q / Q0 (Q*_S = Q0 / 2); with it
    reaccumulate.m_lr_fraction = 1 - Q / (2 Q0) (Q*_D = Q0), Q*_S beside it; every output
    labelled. Linear interpolation is exact on linear data, so the tolerance is rounding."""
    from rubblebridge.pipeline import campaign as cmod

    Q0 = 1000.0

    def fake_member(data, base_dir, archive, name, progress):
        q = float(data["impact"]["speed"]) ** 2 / 1e3  # any known Q(v)
        s = {"impact": {"q_J_per_kg": q}, "analysis": {"q_J_per_kg": q, "m_lr_fraction": 1 - q / Q0}}
        if "reaccumulate" in data:
            s["reaccumulate"] = {"m_lr_fraction": 1 - q / (2 * Q0)}
        return s

    monkeypatch.setattr(cmod, "run_member", fake_member)
    monkeypatch.setattr(cmod, "_seed_shared_stages", lambda *a, **k: None)
    speeds = [300.0, 700.0, 1100.0, 1500.0]  # Q = 90, 490, 1210, 2250 J/kg: both crossings in [490, 1210]
    for on in (False, True):
        data = _tiny(campaign={"vary": "impact.speed", "values": speeds, "processes": 1, "name": f"c{on}"})
        if on:
            data["reaccumulate"] = {"t_ff_multiple": 5.0}
        cp = cmod.Campaign.from_dict(data, base_dir=tmp_path, output_dir=tmp_path / f"c{on}")
        res = cmod.run_campaign(cp, figures=True)
        summary = json.loads(res.summary_path.read_text())
        if not on:
            assert res.qstar.kind == "Q*_S" and summary["kind"] == "Q*_S" and "Q*_S" in summary["note"]
            assert res.qstar.q_star_J_per_kg == pytest.approx(Q0 / 2, rel=1e-12)
            assert (res.qstar.q_lo_J_per_kg, res.qstar.q_hi_J_per_kg) == pytest.approx((490.0, 1210.0))
            assert summary["qstar_s"] is None and summary["m_lr_source"] == "analysis.m_lr_fraction"
            assert "Q*_S from analysis" in cmod.report(res)
        else:
            assert res.qstar.kind == "Q*_D" and summary["m_lr_source"] == "reaccumulate.m_lr_fraction"
            assert res.qstar.q_star_J_per_kg == pytest.approx(Q0, rel=1e-12)
            assert (res.qstar.q_lo_J_per_kg, res.qstar.q_hi_J_per_kg) == pytest.approx((490.0, 1210.0))
            assert summary["qstar_s"]["q_star_J_per_kg"] == pytest.approx(Q0 / 2, rel=1e-12)
            assert "re-accumulation" in summary["note"] and "Q*_D" in cmod.report(res)
            assert "Q*_S (same members" in cmod.report(res)
        csv = (tmp_path / f"c{on}" / f"c{on}_figures" / "mlr_vs_q.csv").read_text()
        assert ("re-accumulation of the fragments" in csv) == on


def test_merging_pairs_each_body_at_most_once_per_segment():
    """A chain 0-1-2-3 of slow contacts (body 2 heaviest) merges pair by pair, heaviest pair first:
    (1, 2) then (0, 3) cannot pair (not in contact), so one segment merges only (1, 2) and leaves
    0 and 3 for later, instead of collapsing the whole chain into one sphere at once."""
    pytest.importorskip("rebound")
    from rubblebridge_rebound.reaccumulate_segment import matching as _matching

    m = np.array([1.0, 2.0, 5.0, 1.0])
    got = _matching(np.array([[0, 1], [1, 2], [2, 3]]), m)
    assert got.tolist() == [[1, 2]]
    got = _matching(np.array([[0, 1], [2, 3]]), m)
    assert sorted(got.tolist()) == [[0, 1], [2, 3]]


def test_contacts_find_every_pair_of_a_fragment_sphere_and_free_particles():
    """A hand-off's fragment sphere with free particles inside and around it, and fragments of
    a few sizes: contacts() (each sphere above 1.5 x the median radius searched on its own)
    returns exactly the overlapping pairs of a brute-force check, before and after push-apart."""
    from rubblebridge.reaccumulate import contacts, push_apart

    rng = np.random.default_rng(4)
    n = 400
    x = np.vstack([[0.0, 0.0, 0.0], [25.0, 0.0, 0.0], rng.uniform(-30, 30, (n, 3))])
    r = np.r_[20.0, 3.0, rng.choice([0.9, 0.9, 0.9, 1.6, 2.4], n)]
    m = 3000.0 * 4.0 / 3.0 * np.pi * r**3

    def brute(x):
        d = np.linalg.norm(x[:, None] - x[None], axis=2)
        i, j = np.nonzero(np.triu(d < r[:, None] + r[None], 1))
        return {(int(a), int(b)) for a, b in zip(i, j)}

    got = {tuple(map(int, p)) for p in contacts(x, r, 0.0)}
    assert got == brute(x) and len(got) > 100
    xn, sweeps, after, before = push_apart(x, r, m, 0.01 * 0.9, max_iter=2000)
    assert before > 10 * 0.9 and after <= 0.01 * 0.9
    d = np.linalg.norm(xn[:, None] - xn[None], axis=2) + np.eye(len(r)) * 1e9
    assert (r[:, None] + r[None] - d).max() <= 0.01 * 0.9 * (1 + 1e-9)   # no overlap left (brute force)
