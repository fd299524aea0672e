"""Impact analysis: fragments, slope fit, escape, binding energy, Q*_D, bands, figures, archive glue."""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

import rubblebridge
from rubblebridge.analysis import (AnalysisOptions, analyse, binding_energy_J, find_fragments, q_star,
                                   specific_binding_energy_erg_per_g, specific_binding_energy_J_per_kg)
from rubblebridge.analysis.displacement import find_bands
from rubblebridge.analysis.distribution import fit_slope
from rubblebridge.analysis.escape import classify
from rubblebridge.analysis.figures import figures_dir, plot_mlr_vs_q, write_figures
from rubblebridge.analysis.qstar import QSTAR_NOTE
from rubblebridge.archive import Archive
from rubblebridge.backends import G_SI
from rubblebridge.errors import InputError
from rubblebridge.model import OLIVINE, Body, ImpactSetup, Snapshot


def cube(n: int, dx: float = 1.0, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    g = np.arange(n) * dx
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + np.asarray(origin)


def ball(radius: float, dx: float) -> np.ndarray:
    n = int(np.ceil(radius / dx))
    x = cube(2 * n + 1, dx, (-n * dx,) * 3)
    return x[np.linalg.norm(x, axis=1) <= radius]


def snapshot_of(body: Body, position=None, velocity=None, damage=None, eroded=None, time=1.0) -> Snapshot:
    return Snapshot(step=1, time=time, position=body.position if position is None else position,
                    velocity=body.velocity if velocity is None else velocity, density=body.density,
                    energy=body.energy, damage=body.damage if damage is None else damage, eroded=eroded)


# --------------------------------------------------------------------------- fragments


@pytest.mark.parametrize("k", [1, 3, 5])
def test_k_separated_lattices_give_k_fragments(k):
    rng = np.random.default_rng(k)
    sizes = rng.integers(3, 7, size=k)
    parts = [cube(int(s), 1.0, (10.0 * i, 0.0, 0.0)) for i, s in enumerate(sizes)]
    x = np.concatenate(parts)
    lab = find_fragments(x, 1.0, 2.0, link_length_factor=1.0)
    assert lab.max() + 1 == k and (lab >= 0).all()
    counts = np.bincount(lab)
    assert list(counts) == sorted((int(s) ** 3 for s in sizes), reverse=True)  # id 0 = most massive
    # a link length just below the lattice spacing leaves every particle on its own
    assert find_fragments(x, 1.0, 2.0, link_length_factor=0.99).max() + 1 == len(x)


def test_fully_damaged_layer_splits_a_body():
    x = cube(8)
    body = Body.from_arrays(x, 1.0, 1.0, 3000.0, spacing=1.0)
    damage = np.where(x[:, 2] == 3.0, 1.0, 0.0)
    opts = AnalysisOptions(gravity_backend="none", figures=False)
    res = analyse(body, snapshot_of(body, damage=damage), opts)
    assert res.summary["n_fragments"] == 2
    assert res.summary["m_lr_fraction"] == pytest.approx(4 * 64 / 512)  # z = 4..7 (4 layers) vs 0..2 (3)
    assert list(res.fragments.n_particles) == [256, 192]
    assert res.summary["damaged_target_mass_fraction"] == pytest.approx(64 / 512)
    # the same layer at D = 0.99 does not split it; nor does the geometry-only proxy at D = 1
    assert analyse(body, snapshot_of(body, damage=damage * 0.99), opts).summary["n_fragments"] == 1
    geo = AnalysisOptions(gravity_backend="none", figures=False, damage_proxy="geometry")
    assert analyse(body, snapshot_of(body, damage=damage), geo).summary["n_fragments"] == 1
    # eroded particles are left out like damaged ones
    er = analyse(body, snapshot_of(body, eroded=damage > 0), geo)
    assert er.summary["n_fragments"] == 2 and er.summary["eroded_mass_fraction"] == pytest.approx(64 / 512)


def test_variable_smoothing_length_links_by_pair_mean():
    x = np.array([[0.0, 0, 0], [1.5, 0, 0], [3.5, 0, 0]])
    h = np.array([1.0, 2.0, 1.0])  # pair means 1.5 and 1.5: first pair linked, second (2.0 apart) not
    lab = find_fragments(x, h, 1.0)
    assert lab[0] == lab[1] != lab[2]


def test_fragment_table_composition():
    a = cube(3)
    b = cube(2, 1.0, (20.0, 0, 0))
    x = np.concatenate([a, b])
    n = len(x)
    v = np.zeros((n, 3))
    v[len(a):] = [5.0, 0, 0]
    body = Body.from_arrays(x, 1.0, 1.0, 3000.0, spacing=1.0, velocity=v,
                            pebble_id=np.r_[np.zeros(14, np.int32), np.ones(13, np.int32), -np.ones(8, np.int32)],
                            body_id=np.r_[np.zeros(len(a), np.int8), np.ones(len(b), np.int8)])
    res = analyse(body, snapshot_of(body), AnalysisOptions(gravity_backend="none", figures=False))
    t = res.fragments
    assert t.n == 2
    assert list(t.n_particles) == [27, 8] and list(t.n_pebbles) == [2, 0]
    assert t.target_fraction[0] == 1.0 and t.target_fraction[1] == 0.0
    np.testing.assert_allclose(t.centre_of_mass_m[0], [1, 1, 1])
    np.testing.assert_allclose(t.velocity_m_s[1], [5, 0, 0])
    assert res.summary["m_lr_fraction"] == 1.0  # target mass = body_id 0 only
    # Q from the initial body: 0.5 * 8 * 25 / 27
    assert res.summary["q_J_per_kg"] == pytest.approx(0.5 * 8 * 25 / 27)
    assert res.summary["q_erg_per_g"] == pytest.approx(1e4 * 0.5 * 8 * 25 / 27)


# --------------------------------------------------------------------------- N(>m) slope


def test_slope_fit_recovers_a_synthetic_power_law():
    rng = np.random.default_rng(7)
    b, lo, hi = 0.83, 1.0, 1e5
    u = rng.random(2000)
    m = (lo**-b - u * (lo**-b - hi**-b)) ** (-1.0 / b)   # N(>m) ~ m^-0.83 on [1, 1e5]
    fit = fit_slope(m, m_lo=lo, m_hi=hi)
    assert fit.reason == ""
    assert abs(fit.slope + b) < 3 * fit.slope_err
    assert 0.005 < fit.slope_err < 0.05          # ~ b / sqrt(n)
    assert fit.slope_lsq == pytest.approx(-b, abs=0.1)
    assert fit.n == 2000


def test_slope_fit_of_particle_counts_is_continuity_corrected():
    rng = np.random.default_rng(5)
    b = 0.8
    u = rng.random(3000)
    k = np.round((1.5**-b - u * (1.5**-b - 1e4**-b)) ** (-1.0 / b))  # fragments of k >= 2 particles
    fit = fit_slope(k * 3.0, m_lo=2 * 3.0, quantum=3.0)           # particle mass 3 kg
    assert abs(fit.slope + b) < 3 * fit.slope_err
    biased = fit_slope(k * 3.0, m_lo=2 * 3.0)                       # continuous fit: far off
    assert biased.slope < -b - 5 * biased.slope_err


def test_slope_fit_refuses_politely_with_too_few_fragments():
    fit = fit_slope(np.array([3.0, 2.0, 1.5]), m_lo=1.0)
    assert math.isnan(fit.slope) and math.isnan(fit.slope_err)
    assert "only 3 fragments" in fit.reason and "at least 5" in fit.reason


def test_slope_fit_through_analyse_excludes_the_largest_remnant():
    rng = np.random.default_rng(3)
    # one big block plus many well separated fragments of n_i particles, n_i ~ power law
    parts = [cube(10)]
    sizes = np.clip(np.round((1 - rng.random(300)) ** (-1 / 0.7)), 1, 60).astype(int)
    for i, s in enumerate(sizes):
        line = np.zeros((s, 3))
        line[:, 0] = np.arange(s)
        parts.append(line + [0.0, 30.0 + 5.0 * (i % 20), 30.0 + 5.0 * (i // 20)])
    x = np.concatenate(parts)
    body = Body.from_arrays(x, 1.0, 1.0, 3000.0, spacing=1.0)
    opts = AnalysisOptions(gravity_backend="none", figures=False, fit_min_particles=1)
    res = analyse(body, snapshot_of(body), opts)
    s = res.summary
    assert s["n_fragments"] == 301 and s["m_lr_kg"] == 1000.0
    assert s["fragment_fit_n"] == 300 and s["fragment_fit_m_hi_kg"] == sizes.max()
    assert s["fragment_slope"] < 0 and s["fragment_slope_err"] > 0
    np.testing.assert_array_equal(res.curves["fragment_cdf"]["mass_kg"], np.sort(sizes.astype(float))[::-1])


# --------------------------------------------------------------------------- escape and binding energy


@pytest.fixture(scope="module")
def sphere_body():
    dx, R = 1.0, 8.0
    x = ball(R, dx)
    return Body.from_arrays(x, 3000.0 * dx**3, dx, 3000.0, spacing=dx)


@pytest.mark.parametrize("factor,unbound", [(1.02, True), (0.98, False)])
def test_escape_at_the_surface_of_a_uniform_sphere(sphere_body, factor, unbound):
    grav = rubblebridge.backend("gravity", "direct")
    M = sphere_body.total_mass
    r = 8.0 + 1.0  # at the surface: the next lattice site beyond the outermost particle (linked to it)
    vesc = math.sqrt(2 * G_SI * M / r)
    x = np.concatenate([sphere_body.position, [[r, 0.0, 0.0]]])
    v = np.zeros_like(x)
    v[-1] = [0.0, factor * vesc, 0.0]
    m = np.r_[sphere_body.mass, 1e-6]
    body = Body.from_arrays(x, m, 1.0, 3000.0, spacing=1.0, velocity=v)
    res = analyse(body, snapshot_of(body), AnalysisOptions(figures=False), gravity=grav)
    assert res.summary["n_fragments"] == 1  # the test particle belongs to the remnant
    # the per-particle diagnostic sees it escape; per fragment it is part of the remnant: bound
    assert res.particles["unbound_per_particle"][-1] == unbound
    assert not res.particles["unbound_per_particle"][:-1].any()
    assert not res.particles["unbound"].any() and res.summary["unbound_mass_fraction"] == 0.0
    # the direct-sum potential of the lattice sphere at its surface is -GM/r to 0.3 %
    assert res.particles["escape_speed_m_s"][-1] == pytest.approx(vesc, rel=0.005)
    frac = 1e-6 / m.sum()
    assert res.summary["unbound_mass_fraction_per_particle"] == pytest.approx(frac if unbound else 0.0)
    assert res.summary["bound_mass_fraction_per_particle"] == pytest.approx(
        1 - res.summary["unbound_mass_fraction_per_particle"])


def test_escape_speed_is_relative_to_the_largest_remnant(sphere_body):
    grav = rubblebridge.backend("gravity", "direct")
    n = sphere_body.n
    drift = np.tile([100.0, 0.0, 0.0], (n, 1))  # the whole body moving: nothing escapes
    res = classify(sphere_body.position, drift, sphere_body.mass, [100.0, 0, 0], gravity=grav)
    assert not res.unbound.any() and np.all(res.speed_rel_m_s == 0)
    res2 = classify(sphere_body.position, drift, sphere_body.mass, [0.0, 0, 0], gravity=grav)
    assert res2.unbound.all()


def test_steins_binding_energy():
    G = 6.674e-11
    # MODEL.md §11: V = 76 km^3, grain density 3200 kg/m^3, phi_b = 0.40 -> M = 1.459e14 kg (quoted 1.45e14)
    M_exact = 76e9 * 3200 * 0.6
    assert binding_energy_J(M_exact, 2630.0, G) == pytest.approx(3.24e14, rel=0.005)
    # with the rounded M = 1.45e14 kg the energy is 3.20e14 J (rounding of M), 2.2e4 erg/g
    assert binding_energy_J(1.45e14, 2630.0, G) == pytest.approx(3.24e14, rel=0.015)
    assert specific_binding_energy_erg_per_g(1.45e14, 2630.0, G) == pytest.approx(2.2e4, rel=0.01)
    assert specific_binding_energy_J_per_kg(1.45e14, 2630.0, G) == pytest.approx(2.2, rel=0.01)


# --------------------------------------------------------------------------- Q*_D


def test_qstar_linear_interpolation_and_bracket():
    qs = q_star([1e3, 2e3, 3e3, 4e3], [0.9, 0.7, 0.4, 0.1])
    assert len(qs.crossings) == 1
    assert qs.q_star_J_per_kg == pytest.approx(2e3 + 1e3 * 0.2 / 0.3)
    assert (qs.q_lo_J_per_kg, qs.q_hi_J_per_kg) == (2e3, 3e3)
    assert qs.q_star_erg_per_g == pytest.approx(1e4 * qs.q_star_J_per_kg)
    assert qs.crossings[0].direction == -1
    assert qs.crossings[0].q_log_J_per_kg == pytest.approx(2e3 * 1.5 ** (0.2 / 0.3))
    assert "Q*_S" in qs.note and qs.summary()["note"] == QSTAR_NOTE
    # order of the runs does not matter
    assert q_star([3e3, 1e3, 4e3, 2e3], [0.4, 0.9, 0.1, 0.7]).q_star_J_per_kg == pytest.approx(qs.q_star_J_per_kg)


def test_qstar_non_monotone_series_reports_every_crossing():
    qs = q_star([1, 2, 3, 4, 5], [0.8, 0.4, 0.6, 0.3, 0.2])
    np.testing.assert_allclose([c.q_J_per_kg for c in qs.crossings], [1.75, 2.5, 3 + 1 / 3])
    assert [c.direction for c in qs.crossings] == [-1, 1, -1]
    assert qs.q_star_J_per_kg == pytest.approx(1.75) and (qs.q_lo_J_per_kg, qs.q_hi_J_per_kg) == (1, 2)
    assert qs.summary()["n_crossings"] == 3


def test_qstar_exact_hit_and_no_crossing():
    hit = q_star([1, 2, 3], [0.9, 0.5, 0.1])
    assert len(hit.crossings) == 1 and hit.q_star_J_per_kg == 2 and hit.crossings[0].q_lo_J_per_kg == 2
    above = q_star([1, 2, 3], [0.9, 0.8, 0.7])
    assert math.isnan(above.q_star_J_per_kg) and "Q*_D > 3" in above.reason and above.q_lo_J_per_kg == 3
    below = q_star([1, 2, 3], [0.3, 0.2, 0.1])
    assert math.isnan(below.q_star_J_per_kg) and "Q*_D < 1" in below.reason
    assert "2 distinct" in q_star([1, 1], [0.9, 0.1]).reason
    with pytest.raises(InputError):
        q_star([1, 2], [0.5])


# --------------------------------------------------------------------------- displacement bands


def test_crack_like_band_is_found_with_its_length():
    x = cube(12).astype(float)
    body = Body.from_arrays(x, 1.0, 1.0, 3000.0, spacing=1.0)
    final = x.copy()
    plane = (x[:, 0] == 5.0) & (x[:, 2] <= 8.0)     # a 12 x 9 sheet of particles
    final[plane, 0] += 0.4                          # moved 0.4 h: in the band range [0.1, 1) h
    final[x[:, 0] >= 9.0, 0] += 5.0                 # a block thrown further: not a band
    res = analyse(body, snapshot_of(body, position=final), AnalysisOptions(gravity_backend="none", figures=False))
    b = res.bands
    assert b.n == 1 and b.n_particles[0] == plane.sum()
    assert b.length_m[0] == pytest.approx(11.0) and b.width_m[0] == pytest.approx(8.0)
    assert res.summary["n_bands"] == 1 and res.summary["band_longest_m"] == pytest.approx(11.0)
    assert res.summary["displacement_max_m"] == pytest.approx(5.0)
    assert (res.particles["band_id"][plane] == 0).all() and (res.particles["band_id"][~plane] == -1).all()
    direct = find_bands(x, 1.0, 1.0, res.particles["displacement_m"], 0.1, 1.0, min_particles=200)
    assert direct.n == 0  # the sheet has 108 particles


# --------------------------------------------------------------------------- options


def test_options_validate_with_the_key_in_the_message():
    with pytest.raises(InputError, match=r"analysis\.link_length_factor = -1"):
        AnalysisOptions.from_mapping({"link_length_factor": -1}, where="analysis")
    with pytest.raises(InputError, match=r"analysis\.damage_proxy"):
        AnalysisOptions.from_mapping({"damage_proxy": "peri"}, where="analysis")
    with pytest.raises(InputError, match=r"analysis\.band_displacement"):
        AnalysisOptions.from_mapping({"band_displacement": [1.0, 0.5]}, where="analysis")
    with pytest.raises(InputError, match="valid keys"):
        AnalysisOptions.from_mapping({"link_length": 1.0}, where="analysis")
    body = Body.from_arrays(cube(2), 1.0, 1.0, 3000.0, spacing=1.0)
    snap = Snapshot(step=0, time=0.0, position=np.zeros((3, 3)), velocity=np.zeros((3, 3)), density=np.ones(3),
                    energy=np.zeros(3), damage=np.zeros(3))
    with pytest.raises(InputError, match="same particles"):
        analyse(body, snap)


# --------------------------------------------------------------------------- an impact-like state, figures, archive


@pytest.fixture(scope="module")
def impact_state():
    """A lattice ball hit from +z: crater material damaged and ejected, some pebbles, a projectile."""
    rng = np.random.default_rng(11)
    dx = 1.0
    xt = ball(7.0, dx)
    xp = ball(1.0, dx) + [0, 0, 9.0]
    x = np.concatenate([xt, xp])
    n, nt = len(x), len(xt)
    peb = np.where(xt[:, 0] > 0, 0, 1).astype(np.int32)
    peb[np.abs(xt[:, 0]) < 1] = -1
    v0 = np.zeros((n, 3))
    v0[nt:] = [0, 0, -300.0]
    body = Body.from_arrays(x, 3000.0, dx, 3000.0, spacing=dx, velocity=v0, pebble_id=np.r_[peb, -np.ones(n - nt)],
                            body_id=np.r_[np.zeros(nt), np.ones(n - nt)].astype(np.int8))
    r = np.linalg.norm(x - [0, 0, 7.0], axis=1)
    crater = r < 3.5
    vel = np.zeros((n, 3))
    vel[crater] = (x[crater] - [0, 0, 4.3]) / np.linalg.norm(x[crater] - [0, 0, 4.3], axis=1)[:, None] * 0.5
    vel[crater] += rng.normal(0, 0.05, (crater.sum(), 3))
    pos = x + vel * 30.0
    dmg = np.clip(1.2 - r / 5.0, 0, 1)
    snap = snapshot_of(body, position=pos, velocity=vel, damage=dmg)
    setup = ImpactSetup(body=body, materials=(OLIVINE,), impact_point=np.array([0, 0, 7.0]),
                        impact_velocity=np.array([0, 0, -300.0]), target_mass=float(body.mass[:nt].sum()),
                        projectile_mass=float(body.mass[nt:].sum()),
                        q_J_per_kg=0.5 * body.mass[nt:].sum() * 300.0**2 / body.mass[:nt].sum())
    return body, snap, setup


def test_analyse_an_impact_like_state(impact_state):
    body, snap, setup = impact_state
    res = analyse(body, snap, AnalysisOptions(gravity_backend="direct", figures=False),
                  impact_point=setup.impact_point)
    s = res.summary
    for key in ("m_lr_fraction", "n_fragments", "fragment_slope", "fragment_slope_err", "unbound_mass_fraction",
                "bound_mass_fraction", "m_lr_kg", "q_J_per_kg", "q_erg_per_g"):
        assert key in s
    assert 0.5 < s["m_lr_fraction"] < 1.0
    assert s["unbound_mass_fraction"] > 0.0  # 0.5 m/s >> escape speed of a 7 m ball (~ 5 mm/s)
    assert s["unbound_mass_fraction"] + s["bound_mass_fraction"] == pytest.approx(1.0)
    assert s["q_J_per_kg"] == pytest.approx(setup.q_J_per_kg)
    svd = res.curves["speed_vs_distance"]
    assert svd["mass_kg"].sum() == pytest.approx(body.total_mass)


def test_figures_are_written_with_their_data(impact_state, tmp_path):
    body, snap, setup = impact_state
    res = analyse(body, snap, AnalysisOptions(gravity_backend="direct", fit_min_fragments=3),
                  impact_point=setup.impact_point)
    out = figures_dir(tmp_path / "RUN.h5")
    assert out == tmp_path / "RUN_figures"
    paths = write_figures(res, body, snap, out)
    names = {p.name for p in paths}
    assert {"fragment_cdf.png", "fragment_cdf.csv", "fragments.csv", "speed_distribution.png",
            "speed_histogram.csv", "speed_vs_distance.csv", "slice_displacement.png", "slice_damage.png",
            "slice_pebble.png", "slice.csv"} <= names
    for p in paths:
        assert p.exists() and p.stat().st_size > 0
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader(line for line in (out / "fragments.csv").open() if not line.startswith("#")))
    assert len(rows) == res.fragments.n and float(rows[0]["mass_kg"]) == pytest.approx(res.summary["m_lr_kg"])
    qs = q_star([1, 2, 3, 4], [0.9, 0.7, 0.4, 0.1])
    p2 = plot_mlr_vs_q([1, 2, 3, 4], [0.9, 0.7, 0.4, 0.1], qs, tmp_path / "camp")
    text = p2[1].read_text()
    assert "Q*_S" in text and "crossing" in text and p2[0].stat().st_size > 0


def test_analyse_command_writes_the_analysis_stage(impact_state, tmp_path):
    from rubblebridge.archive import Archive
    from rubblebridge.cli import main

    body, snap, setup = impact_state
    a = Archive(tmp_path / "RUN.h5")
    a.write_stage("impact", setup, {"q_J_per_kg": setup.q_J_per_kg}, "x")
    first = snapshot_of(body, time=0.0)
    a.start_trajectory(body, Snapshot(**{**first.__dict__, "step": 0}))
    a.append_snapshot(snap)
    rc = main(["analyse", str(a.path), "--set", "gravity_backend=direct", "--set", "fit_min_fragments=3"])
    assert rc == 0
    s = a.summaries()["analysis"]
    for key in ("m_lr_fraction", "n_fragments", "fragment_slope", "unbound_mass_fraction"):
        assert key in s
    assert s["complete"] and 0.5 < s["m_lr_fraction"] < 1.0
    assert (tmp_path / "RUN_figures" / "fragment_cdf.png").exists()
    back = a.read_stage("analysis")  # the stage output round-trips through the archive
    assert back.fragments.n == s["n_fragments"]
    np.testing.assert_array_equal(back.particles["fragment_id"], a.read_stage("analysis").particles["fragment_id"])
    assert main(["analyse", str(tmp_path / "missing.h5")]) == 2
    assert main(["analyse", str(a.path), "--set", "link_length_factor=0"]) == 2


# --------------------------------------------------------------------------- campaigns (full pipeline)

TINY = Path(__file__).resolve().parents[1] / "data" / "tiny.toml"


def _pipeline_or_skip(solver: str = "reference"):
    names = {(r, n) for r, n, ok, _ in rubblebridge.backends() if ok}
    for need in (("aggregator", "rebound"), ("filler", "lattice"), ("solver", solver)):
        if need not in names:
            pytest.skip(f"{need[0]} backend {need[1]!r} not available yet")


def _campaign_file(tmp_path, campaign: dict, **changes) -> Path:
    import tomllib

    data = tomllib.loads(TINY.read_text())
    for dotted, v in changes.items():
        t, k = dotted.split(".")
        data.setdefault(t, {})[k] = v
    data["campaign"] = campaign
    lines = []
    for k in ("seed", "name"):
        lines.append(f"{k} = {json.dumps(data.pop(k))}")
    for t, tab in data.items():
        lines.append(f"[{t}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in tab.items()]
    p = tmp_path / "camp.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_campaign_file_is_validated(tmp_path):
    _pipeline_or_skip()
    from rubblebridge.pipeline.campaign import Campaign

    with pytest.raises(InputError, match=r"\[campaign\]: missing"):
        Campaign.load(TINY)
    with pytest.raises(InputError, match="campaign.values"):
        Campaign.load(_campaign_file(tmp_path, {"vary": "impact.radius", "values": [1.0]}))
    with pytest.raises(InputError, match="campaign.processes"):
        Campaign.load(_campaign_file(tmp_path, {"vary": "impact.radius", "values": [1.0, 2.0], "processes": 0}))
    with pytest.raises(InputError, match="impact"):
        Campaign.load(_campaign_file(tmp_path, {"vary": "impact.radios", "values": [1.0, 2.0]}))
    cp = Campaign.load(_campaign_file(tmp_path, {"vary": "impact.speed", "values": [1e3, 2e3], "name": "c"}))
    assert [m.archive.name for m in cp.members()] == ["00_speed_1000.h5md", "01_speed_2000.h5md"]
    assert cp.output_dir == tmp_path / "runs" / "c"


def test_campaign_shares_the_stages_before_the_varied_key():
    from rubblebridge.pipeline.campaign import shared_until

    assert shared_until("impact.radius") == "fill" and shared_until("impact.speed") == "fill"
    assert shared_until("fill.dx") == "aggregate"       # excise depends on fill.dx
    assert shared_until("fill.bulk_porosity") == "excise"
    assert shared_until("pebbles.alpha") is None
    assert shared_until("analysis.link_length_factor") == "impact"


@pytest.mark.slow
def test_campaign_of_four_runs_yields_qstar_with_bracket(tmp_path):
    """Four impact speeds of a 1.4 m projectile on the tiny 7 m target (reference SPH, 3 ms: the shock
    crosses it): M_lr/M_target falls through 0.5. Measured (rebound aggregate, link 1.2 dx): 0.995, 0.903,
    0.580, 0.435 at 0.3, 1, 2, 3 km/s -> Q*_S = 4.4e4 J/kg (4.4e8 erg/g), bracket [2.6e4, 5.9e4] J/kg;
    ~65 s on 2 busy cores. (With the old exact-h linking a 0.7 m projectile already gave 0.424 at 1 km/s:
    most of that "disruption" was the fragment definition.)"""
    _pipeline_or_skip()
    from rubblebridge.cli import main

    path = _campaign_file(tmp_path, {"vary": "impact.speed", "values": [300.0, 1000.0, 2000.0, 3000.0],
                                     "processes": 2, "name": "qs"},
                          **{"solver.t_end": 3e-3, "impact.radius": 1.4, "aggregate.allow_unsettled": True})
    assert main(["campaign", str(path)]) == 0
    out = tmp_path / "runs" / "qs"
    summary = json.loads((out / "campaign.json").read_text())
    assert len(summary["members"]) == 4 and not any(m["error"] for m in summary["members"])
    q = [m["q_J_per_kg"] for m in summary["members"]]
    assert q == sorted(q) and q[0] > 0
    qs = summary["qstar"]
    assert qs["q_star_J_per_kg"] is not None and "Q*_S" in summary["note"]
    # a cratering impact (Q = 75 J/kg) leaves the target nearly whole; Q*_S is the linear interpolation
    # between the two members whose M_lr straddles 0.5 (the known-answer series: test_reaccumulate.py)
    m = [x["m_lr_fraction"] for x in summary["members"]]
    assert m[0] > 0.9 and m[-1] < 0.5
    i = next(k for k in range(len(m) - 1) if (m[k] - 0.5) * (m[k + 1] - 0.5) < 0)
    assert (qs["q_star_lo_J_per_kg"], qs["q_star_hi_J_per_kg"]) == (q[i], q[i + 1])
    assert qs["q_star_J_per_kg"] == pytest.approx(q[i] + (0.5 - m[i]) * (q[i + 1] - q[i]) / (m[i + 1] - m[i]))
    assert (out / "qs_figures" / "mlr_vs_q.png").exists() and (out / "qs_figures" / "mlr_vs_q.csv").exists()
    for m in summary["members"]:
        assert Archive(m["archive"]).stage_status("analysis")[0]
    # resumable: a second call skips every member
    t0 = time.perf_counter()
    assert main(["campaign", str(path)]) == 0
    again = json.loads((out / "campaign.json").read_text())
    assert all(m["skipped"] for m in again["members"]) and time.perf_counter() - t0 < 30
    assert again["qstar"]["q_star_J_per_kg"] == pytest.approx(qs["q_star_J_per_kg"])
