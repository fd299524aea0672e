"""The ``rebound`` aggregator: real REBOUND collapses of small pebble clouds (MODEL.md §4)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import rubblebridge
from rubblebridge.backends import StageContext
from rubblebridge.errors import InputError, SolverError
from rubblebridge.model import Aggregate
from rubblebridge.packing import max_overlap
from rubblebridge.pebbles import PebbleOptions, sample_pebbles

pytest.importorskip("rebound")

from rubblebridge.testing import AggregatorConformance

SUMMARY_KEYS = ("packing_fraction", "packing_fraction_rcp_estimate", "ke_over_pe", "max_overlap_rel", "max_overlap_rel_before_cleanup",
                "coordination_number", "n_pebbles", "radius_m", "t_settle_s", "t_ff_s", "wall_time_s",
                "n_escaped", "settled")
PROFILE_KEYS = ("shell_r_m", "shell_median_mass_kg", "shell_packing_fraction")


def pebbles(n, alpha=2.5, r_min=1.0, r_max=3.0, seed=5, v_min=0.0):
    o = PebbleOptions(n=n, alpha=alpha, r_min=r_min, r_max=r_max, v_min=v_min)
    return sample_pebbles(o, 3214.0, np.random.default_rng(seed))


FAST = {"t_max": 20.0}


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    peb = pebbles(250)
    ctx = StageContext(workdir=tmp_path_factory.mktemp("agg"), seed=3, progress=False)
    t0 = time.perf_counter()
    agg = rubblebridge.backend("aggregator", "rebound", **FAST).aggregate(peb, ctx)
    return peb, agg, time.perf_counter() - t0


def test_small_aggregation_settles(small):
    peb, agg, wall = small
    assert isinstance(agg, Aggregate) and agg.n == peb.n
    s = agg.summary
    for k in SUMMARY_KEYS:
        assert k in s and np.isfinite(s[k]), k
    for k in PROFILE_KEYS:
        assert len(agg.profiles[k]) == 25, k
    assert s["settled"] == 1
    o = rubblebridge.backend("aggregator", "rebound").options
    assert s["ke_over_pe"] < o.rattle_factor * s["rattle_floor_over_pe"]
    # a settled pile cannot be quieter than its own resting-contact rattle
    assert s["ke_over_rattle_floor"] > 1.0
    assert s["vmax_over_vesc"] < 0.05
    assert s["max_overlap_rel"] <= 1e-3 * (1 + 1e-9)
    assert max_overlap(agg.position, agg.radius) / peb.radius.min() <= 1e-3 * (1 + 1e-9)
    assert 0.45 < s["packing_fraction"] < 0.8
    assert 3.0 < s["coordination_number"] < 8.0
    # mass and radii are those of the pebbles; positions about the centre of mass
    np.testing.assert_array_equal(agg.radius, peb.radius)
    np.testing.assert_allclose(agg.mass, peb.mass)
    assert np.linalg.norm(agg.centre_of_mass) < 0.05 * s["radius_m"]
    # a compact pile: outer radius close to the volume-equivalent radius at ~0.6 packing
    r_eq = (np.sum(peb.radius**3) / 0.6) ** (1 / 3)
    assert 0.8 * r_eq < s["radius_m"] < 1.4 * r_eq
    assert s["t_settle_s"] > s["t_ff_s"]  # a collapse takes at least a free-fall time


def test_energy_is_dissipated_by_collisions(small):
    _, agg, _ = small
    ke = agg.profiles["history_ke_over_pe"]
    # the collapse converts potential energy to kinetic energy which the inelastic collisions remove
    assert ke.max() > 1e-2
    assert ke[-1] < 1e-3 * ke.max()


def test_both_gravity_modules_settle_alike(tmp_path):
    """kdtree gravity through additional_forces and REBOUND's own tree give the same kind of
    pile: settled, radius and packing within the run-to-run scatter, and the collapse (the
    kinetic energy peak, set by gravity alone) at the same time."""
    peb = pebbles(150, seed=21)
    out = {}
    for g in ("kdtree", "rebound"):
        out[g] = rubblebridge.backend("aggregator", "rebound", gravity=g, **FAST).aggregate(
            peb, StageContext(workdir=tmp_path / g, seed=2, progress=False))
    for agg in out.values():
        assert agg.summary["settled"] == 1 and agg.summary["n_escaped"] == 0
    a, b = out["kdtree"].summary, out["rebound"].summary
    assert a["radius_m"] == pytest.approx(b["radius_m"], rel=0.1)
    assert abs(a["packing_fraction"] - b["packing_fraction"]) < 0.08
    peak = [agg.profiles["history_t_s"][np.argmax(agg.profiles["history_ke_over_pe"])] for agg in out.values()]
    assert peak[0] == pytest.approx(peak[1], rel=0.1)


def test_gravity_failure_inside_rebound_is_raised(tmp_path, monkeypatch):
    """An exception in the additional_forces callback cannot cross REBOUND's C loop: it is kept
    and raised as a SolverError after the segment (a fake: the real backend does not fail)."""
    def boom(self, x, m):
        raise FloatingPointError("injected")

    monkeypatch.setattr(type(rubblebridge.backend("gravity", "kdtree")), "compute", boom)
    with pytest.raises(SolverError, match="injected"):
        rubblebridge.backend("aggregator", "rebound", **FAST).aggregate(
            pebbles(30, seed=2), StageContext(workdir=tmp_path, seed=2, progress=False))


def test_interrupt_inside_the_gravity_callback_stays_an_interrupt(tmp_path, monkeypatch):
    """Ctrl-C lands in the Python callback; it must reach the caller as KeyboardInterrupt
    (so the run stops and can resume), not as a solver failure (a fake: the signal is injected)."""
    def interrupted(self, x, m):
        raise KeyboardInterrupt

    monkeypatch.setattr(type(rubblebridge.backend("gravity", "kdtree")), "compute", interrupted)
    with pytest.raises(KeyboardInterrupt):
        rubblebridge.backend("aggregator", "rebound", **FAST).aggregate(
            pebbles(30, seed=2), StageContext(workdir=tmp_path, seed=2, progress=False))


def test_friction_gives_a_looser_pile(tmp_path):
    """The same 400 pebbles with Coulomb friction 0.5 (default) and frictionless: friction
    packs looser (measured 0.644 vs 0.692) with fewer contacts, and most frictional
    impulses are Coulomb-limited (sliding)."""
    peb = pebbles(400, seed=1)
    out = {mu: rubblebridge.backend("aggregator", "rebound", friction=mu, **FAST).aggregate(
        peb, StageContext(workdir=tmp_path / str(mu), seed=1, progress=False)).summary for mu in (0.0, 0.5)}
    a, b = out[0.0], out[0.5]
    assert a["settled"] == b["settled"] == 1
    assert b["packing_fraction"] < a["packing_fraction"] - 0.02
    assert b["coordination_number"] < a["coordination_number"]
    assert a["friction_collisions"] == 0 and b["friction_collisions"] > 10 * peb.n
    assert 0.2 < b["friction_sliding_fraction"] < 0.95


def test_bulk_speed_sets_aside_small_rattlers():
    from rubblebridge_rebound.engine import bulk_speed

    m = np.array([1.0, 1.0, 1.0, 1e-5, 2e-5])
    v = np.array([0.01, 0.02, 0.03, 0.5, 0.2])
    vb, moving = bulk_speed(v, m, 1e-4, 0.05)
    assert vb == 0.03 and moving == pytest.approx(3e-5 / m.sum())
    assert bulk_speed(v, m, 0.0, 0.05)[0] == 0.5  # no allowance: the plain maximum
    assert bulk_speed(v, m, 1e-5 / m.sum(), 0.05)[0] == 0.2  # only the lightest fits


def test_same_seed_same_aggregate(tmp_path):
    peb = pebbles(100, seed=8)
    runs = [rubblebridge.backend("aggregator", "rebound", **FAST).aggregate(
        peb, StageContext(workdir=tmp_path / f"s{seed}_{i}", seed=seed, progress=False))
        for i, seed in enumerate((3, 3, 4))]
    np.testing.assert_array_equal(runs[0].position, runs[1].position)
    assert runs[0].summary["t_settle_s"] == runs[1].summary["t_settle_s"]
    assert not np.array_equal(runs[0].position, runs[2].position)  # the seed places the cloud


def test_resume_after_kill(tmp_path):
    """Kill an aggregation after its first checkpoint, resume it, and get the uninterrupted answer."""
    opts = dict(FAST, checkpoint_interval=0.5)
    script = textwrap.dedent(f"""
        import logging, numpy as np, rubblebridge, sys
        logging.basicConfig(level=logging.INFO)
        from rubblebridge.backends import StageContext
        from rubblebridge.pebbles import PebbleOptions, sample_pebbles
        peb = sample_pebbles(PebbleOptions(n=120, alpha=2.5, r_min=1.0, r_max=3.0), 3214.0,
                             np.random.default_rng(9))
        ctx = StageContext(workdir=sys.argv[1], seed=4, progress=False, resume=sys.argv[2] == "1")
        agg = rubblebridge.backend("aggregator", "rebound", **{opts!r}).aggregate(peb, ctx)
        np.save(sys.argv[1] + "/final.npy", agg.position)
    """)
    work = tmp_path / "killed"
    work.mkdir()
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", script, str(work), "0"], env=env)
    state = work / "rebound_aggregate_state.npz"
    deadline = time.time() + 240
    while not state.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert state.exists(), "no checkpoint written"
    if proc.poll() is None:
        proc.kill()
    proc.wait()
    assert not (work / "final.npy").exists(), "finished before it could be killed; lower checkpoint_interval"
    k_saved = int(np.load(state)["k"])
    assert k_saved > 0
    res = subprocess.run([sys.executable, "-c", script, str(work), "1"], env=env, check=True, timeout=300,
                         capture_output=True, text=True)
    assert "resuming rebound aggregation" in res.stderr  # it did continue from the checkpoint
    resumed = np.load(work / "final.npy")

    clean = tmp_path / "clean"
    clean.mkdir()
    subprocess.run([sys.executable, "-c", script, str(clean), "0"], env=env, check=True, timeout=300)
    np.testing.assert_array_equal(resumed, np.load(clean / "final.npy"))


def test_unsettled_run_fails_clearly(tmp_path):
    peb = pebbles(60, seed=1)
    ctx = StageContext(workdir=tmp_path, seed=1, progress=False)
    with pytest.raises(SolverError, match="did not settle within t_max"):
        rubblebridge.backend("aggregator", "rebound", t_max=0.5, settle_window=0.2).aggregate(peb, ctx)
    agg = rubblebridge.backend("aggregator", "rebound", t_max=0.5, settle_window=0.2,
                               allow_unsettled=True).aggregate(peb, ctx)
    assert agg.summary["settled"] == 0 and agg.n == 60


def test_elastic_pile_stalls_early(tmp_path):
    """Physics broken on purpose (restitution 1, no friction: nothing dissipates the collapse):
    the KE stays near virial, no segment is quiet, and the run fails after stall_window t_ff
    (measured 5.9 t_ff), long before t_max = 30, naming the stall."""
    peb = pebbles(60, seed=1)
    opts = dict(restitution=1.0, friction=0.0, stall_window=2.0, t_max=30.0)
    with pytest.raises(SolverError, match="stalled at t = ") as e:
        rubblebridge.backend("aggregator", "rebound", **opts).aggregate(
            peb, StageContext(workdir=tmp_path / "a", seed=1, progress=False))
    t_stop = float(str(e.value).split("stalled at t = ")[1].split()[0])
    assert 2.0 <= t_stop < 10.0  # the cloud's elastic breathing (~t_ff) can delay the flat-KE test
    # the same pebbles with the default inelastic contacts settle
    agg = rubblebridge.backend("aggregator", "rebound", **FAST).aggregate(
        peb, StageContext(workdir=tmp_path / "b", seed=1, progress=False))
    assert agg.summary["settled"] == 1


def test_state_saves_and_restores_itself(tmp_path):
    """The loop state round-trips through its checkpoint file field by field."""
    from rubblebridge.pile import SettleRule
    from rubblebridge_rebound.state import AggregationState

    rng = np.random.default_rng(0)
    st = AggregationState.start("abc", rng.normal(size=(7, 3)), rng.normal(size=(7, 3)), [0.0, 0.0, 1e-4])
    st.k, st.n_coll, st.ov_run, st.archive = 12, 345, 0.25, "snap.bin"
    st.escaped[3] = True
    st.x_prev = rng.normal(size=(7, 3))
    st.record(t=1.0, ke=2e-4, floor=3e-5, vmax=float("inf"), vbulk=0.1, vinst=0.2, ov=0.01)
    st.monitor.update(SettleRule(window=3, vmax=1.0, floor_factor=10.0), 2e-4, 3e-5, 0.1)
    st.save(tmp_path / "s.npz")
    again = AggregationState.load(tmp_path / "s.npz")
    for f in ("k", "n_coll", "n_slide", "ov_run", "archive", "fingerprint", "frame_t", "wall"):
        assert getattr(again, f) == getattr(st, f) and type(getattr(again, f)) is type(getattr(st, f)), f
    for f in ("ids", "x_all", "v_all", "escaped", "omega", "x_prev", "com_prev", "frame_o", "frame_v"):
        np.testing.assert_array_equal(getattr(again, f), getattr(st, f))
    assert again.monitor == st.monitor
    assert np.isnan(again.hist["vmax"][0]) and again.hist["ke"] == st.hist["ke"]


def test_unbound_pebbles_escape_and_are_kept(tmp_path):
    """A hot cloud (|v| ~ v_esc) loses pebbles; they leave the integration but stay in the result."""
    probe = pebbles(80, seed=5)
    M = probe.mass.sum()
    v_esc = np.sqrt(2 * 6.674e-11 * M / ((np.sum(probe.radius**3) / 0.6) ** (1 / 3)))
    peb = pebbles(80, seed=5, v_min=0.5 * v_esc)  # the loose cloud's escape speed is ~v_esc/1.6
    ctx = StageContext(workdir=tmp_path, seed=2, progress=False)
    agg = rubblebridge.backend("aggregator", "rebound", t_max=6.0, allow_unsettled=True).aggregate(peb, ctx)
    s = agg.summary
    assert agg.n == peb.n
    assert 0 < s["n_escaped"] < 0.5 * peb.n
    assert s["n_cluster"] + s["n_detached"] + s["n_escaped"] == peb.n
    # the bound rest is still a compact pile about the origin (re-centred after each loss)
    assert s["n_cluster"] > 10 and s["radius_m"] < s["cloud_radius_m"]


@pytest.mark.parametrize("key, value, match", [
    ("filling_factor", 0.5, r"filling_factor = 0.5: must be > 0"),
    ("restitution", 1.5, r"restitution = 1.5: must be >= 0"),
    ("friction", -0.1, r"friction = -0.1: must be >= 0"),
    ("dt_factor", 0, r"dt_factor = 0"),
    ("settle_window", 50.0, r"settle_window = 50.0: must be < t_max"),
    ("box_factor", 3.0, r"box_factor = 3.0: must exceed"),
    ("rattle_factor", 0.5, r"rattle_factor = 0.5: must be > 1"),
    ("stall_window", 0.2, r"stall_window = 0.2: must be 0 or >= settle_window = 0.5"),
    ("plateau_drop", 1.0, r"plateau_drop = 1.0: must be > 0"),
])
def test_options_validated(key, value, match):
    with pytest.raises(InputError, match=match):
        rubblebridge.backend("aggregator", "rebound", **{key: value})


def test_figures(small, tmp_path):
    from rubblebridge.figures.aggregate import plot_aggregate_slice, plot_radial_profile, slice_circles

    _, agg, _ = small
    p1 = plot_aggregate_slice(agg, tmp_path / "slice.png")
    p2 = plot_radial_profile(agg, tmp_path / "profile.png")
    assert p1.stat().st_size > 5000 and p2.stat().st_size > 5000
    idx, c, rc = slice_circles(agg.position, agg.radius)
    assert idx.size > 5 and np.all(rc <= agg.radius[idx])


class TestReboundConformance(AggregatorConformance):
    backend_name = "rebound"
    options = dict(FAST)
    checkpoint_options = {"checkpoint_interval": 0.5}


@pytest.mark.slow
def test_2000_pebbles_alpha_2_5(tmp_path):
    """Issue 3 'Done when': >= 2000 pebbles (alpha 2.5, the Itokawa size range) settle with
    KE/|PE| < 1e-4, max overlap < 1 % of R_min after clean-up, and a packing fraction inside
    half the radius of 0.5-0.7 (measured 0.680 with the default friction 0.5; frictionless
    piles reach random close packing, 0.70-0.71 here). ~80-100 s."""
    peb = pebbles(2000, alpha=2.5, r_min=6.86, r_max=32.8, seed=11)
    ctx = StageContext(workdir=tmp_path, seed=11, progress=False)
    agg = rubblebridge.backend("aggregator", "rebound").aggregate(peb, ctx)
    s = agg.summary
    print({k: s[k] for k in SUMMARY_KEYS + ("vmax_over_vesc", "n_steps", "t_settle_t_ff", "friction",
                                            "friction_sliding_fraction")})
    assert s["friction"] == 0.5
    assert s["settled"] == 1
    assert s["ke_over_pe"] < 1e-4
    assert s["max_overlap_rel"] < 0.01
    assert 0.5 <= s["packing_fraction"] <= 0.7
    # friction keeps the pile below the frictionless random close packing of these radii
    assert s["packing_fraction"] < s["packing_fraction_rcp_estimate"]


@pytest.mark.parametrize("alpha, r_min, r_max, n_steps_max", [
    (4.0, 3.0, 9.0, 60_000),       # issue 15: KE/|PE| 1.1e-4 at 30 t_ff, over the old fixed 1e-4
    (4.0, 20.58, 32.8, 40_000),    # MODEL §11 matrix: the highest floor (KE/|PE| ~2e-4)
    # MODEL §11 matrix: the broadest sizes, the lowest floor (KE/|PE| ~1e-5)
    pytest.param(1.95, 6.86, 82.0, 200_000, marks=pytest.mark.slow),
])
def test_matrix_cases_settle_with_defaults(tmp_path, alpha, r_min, r_max, n_steps_max):
    """300 pebbles of MODEL §11's extreme parameter sets (and issue 15's alpha 4 / 3-9 m) settle
    with default options, just above the pile's own rattle floor (1.5-2.5x measured), within ~10 t_ff.
    ~1 s each for the first two, ~9 s the third (measured: 2.1, 2.1, 6.8 t_ff)."""
    peb = pebbles(300, alpha=alpha, r_min=r_min, r_max=r_max, seed=5)
    s = rubblebridge.backend("aggregator", "rebound").aggregate(
        peb, StageContext(workdir=tmp_path, seed=5, progress=False)).summary
    print({k: s[k] for k in ("t_settle_t_ff", "ke_over_pe", "ke_over_rattle_floor", "vmax_bulk_over_vesc",
                             "packing_fraction", "n_steps", "wall_time_s")})
    assert s["settled"] == 1 and s["n_escaped"] == 0
    assert s["ke_over_rattle_floor"] > 1.0  # a resting pile cannot be quieter than its rattle floor
    assert 1.0 < s["t_settle_t_ff"] < 10.0 and s["n_steps"] < n_steps_max
    assert 0.5 < s["packing_fraction"] < s["packing_fraction_rcp_estimate"]
