"""lammps-rubble (the compiled LAMMPS plugin) against the reference solver: one discretisation,
so both agree to round-off on the first steps; a wrong constant in the plugin breaks it.
Also: building (cache, concurrent first runs, no compiler), MPI, gravity refresh, resume."""

from __future__ import annotations

import dataclasses
import logging
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import rubblebridge
import rubblebridge.plugins
from rubblebridge.backends import StageContext
from rubblebridge.model import OLIVINE
from rubblebridge.verify import problems as P

pytest.importorskip("lammps")
pytest.importorskip("mpi4py")

BIN = Path(sys.prefix) / "bin"
#: fields compared after the first steps
FIELDS = ("position", "velocity", "density", "deviatoric_stress", "plastic_strain", "damage")
#: agreement required after 20 steps (relative to each field's largest magnitude): round-off
#: is ~1e-15; 1e-6 leaves room for the summation order of another neighbour list, nothing more
TOL = 1e-6


def run(engine: str, setup, opts: dict, tmp_path: Path, gravity=None, tag: str = ""):
    cls = rubblebridge.plugins.get_registry().get("solver", engine)
    solver = cls(cls.Options.from_mapping(opts, where="solver"))
    snaps: list = []
    ctx = StageContext(workdir=tmp_path / f"{engine}{tag}", seed=0, resume=False, progress=False,
                       log=logging.getLogger("test"), snapshot_sink=snaps.append)
    res = solver.run(setup, gravity, ctx)
    return snaps, res


def rel_diffs(a, b, box=None) -> dict[str, float]:
    out = {}
    for k in FIELDS:
        x, y = np.asarray(getattr(a, k), float), np.asarray(getattr(b, k), float)
        d = x - y
        if k == "position" and box is not None:
            d -= box * np.round(d / box)
        scale = np.abs(x).max()
        out[k] = float(np.abs(d).max() / scale) if scale > 0 else float(np.abs(d).max())
    return out


def porous_impact(radius_dx: float = 9.0, porosity: float = 0.3, speed: float = 5000.0, seed: int = 1):
    """~2000-particle porous sphere (sites removed at random) hit at 5 km/s, h = dx."""
    xt = P.lattice_sphere(radius_dx, 1.0)
    xt = xt[np.random.default_rng(seed).random(len(xt)) > porosity]
    xp = P.lattice_sphere(2.0, 1.0, (0.3, 0.0, radius_dx + 3.0))
    pos = np.vstack([xt, xp])
    vel = np.zeros_like(pos)
    vel[len(xt):, 2] = -speed
    bid = np.r_[np.zeros(len(xt)), np.ones(len(xp))].astype(np.int8)
    return P.make_setup(pos, 1.0, OLIVINE, velocity=vel, body_id=bid, h=1.0)


def case(name: str):
    if name == "elastic_wave":
        s, _, _ = P.ElasticWaveProblem().setup("reference")
        return s, np.array([P.ElasticWaveProblem.nx * 1.0, P.COLUMN_WIDTH, P.COLUMN_WIDTH])
    if name == "planar_shock_2kms":
        s, _, _ = P.PlanarShock2().setup("reference")
        return s, None
    return porous_impact(), None


FIRST_STEPS = {"t_end": 1.0, "n_snapshots": 1, "max_steps": 20}


@pytest.mark.parametrize("name", ["elastic_wave", "planar_shock_2kms", "porous_impact_5kms"])
def test_same_discretisation_first_steps(tmp_path, name):
    setup, box = case(name)
    a, _ = run("reference", setup, FIRST_STEPS, tmp_path)
    b, _ = run("lammps-rubble", setup, FIRST_STEPS, tmp_path)
    assert a[-1].step == b[-1].step == 20
    assert b[-1].time == pytest.approx(a[-1].time, rel=1e-12)
    d = rel_diffs(a[-1], b[-1], box)
    assert max(d.values()) <= TOL, d
    if name == "porous_impact_5kms":   # the comparison is not vacuous: the state has moved
        assert a[-1].plastic_strain.max() > 0.1 and a[-1].damage.max() == 1.0
        assert np.abs(a[-1].deviatoric_stress).max() > 1e8


@pytest.mark.parametrize("broken", [{"gamma": 0.5}, {"mu_i": 0.0}])
def test_wrong_plugin_constant_fails_the_comparison(tmp_path, broken):
    """The same comparison with one material constant changed in the plugin only must fail."""
    setup = porous_impact()
    a, _ = run("reference", setup, FIRST_STEPS, tmp_path)
    wrong = dataclasses.replace(setup, materials=(dataclasses.replace(OLIVINE, **broken),))
    b, _ = run("lammps-rubble", wrong, FIRST_STEPS, tmp_path)
    assert max(rel_diffs(a[-1], b[-1]).values()) > 100 * TOL


@pytest.mark.slow
def test_small_impact_outcome_agrees(tmp_path):
    """To the end of a small impact (2 sound crossings, erosion on): M_lr and damaged mass
    fraction within 1 % (the run is one discretisation; only round-off and discrete thresholds
    may separate the engines)."""
    from rubblebridge.analysis.core import AnalysisOptions, analyse

    setup = porous_impact(radius_dx=7.0)
    t_end = 2 * 7.0 / OLIVINE.C1
    opts = {"t_end": t_end, "n_snapshots": 2}
    a, ra = run("reference", setup, opts, tmp_path)
    b, rb = run("lammps-rubble", setup, opts, tmp_path)
    ao = AnalysisOptions(figures=False, gravity_backend="none")
    sa = analyse(setup.body, a[-1], ao).summary
    sb = analyse(setup.body, b[-1], ao).summary
    assert sa["m_lr_fraction"] < 0.9 and sa["damaged_target_mass_fraction"] > 0.1   # something happened
    assert sb["m_lr_fraction"] == pytest.approx(sa["m_lr_fraction"], rel=0.01)
    assert sb["damaged_target_mass_fraction"] == pytest.approx(sa["damaged_target_mass_fraction"], rel=0.01)
    assert rb.summary["n_eroded"] == pytest.approx(ra.summary["n_eroded"], abs=max(2, 0.01 * ra.summary["n_eroded"]))


_MPI_SCRIPT = """
import logging, sys
from pathlib import Path
import numpy as np
sys.path.insert(0, {tests!r})
import rubblebridge, rubblebridge.plugins
from rubblebridge.backends import StageContext
from test_lammps_rubble import porous_impact, FIRST_STEPS
setup = porous_impact()
cls = rubblebridge.plugins.get_registry().get("solver", "lammps-rubble")
snaps = []
ctx = StageContext(workdir=Path({wd!r}), seed=0, resume=False, progress=False, log=logging.getLogger("t"),
                   snapshot_sink=snaps.append)
r = cls(cls.Options.from_mapping(FIRST_STEPS, where="solver")).run(setup, None, ctx)
from mpi4py import MPI
if MPI.COMM_WORLD.Get_rank() == 0:
    s = snaps[-1]
    np.savez({out!r}, n_ranks=r.summary["n_ranks"], step=s.step, **{{k: getattr(s, k) for k in
             ("position", "velocity", "density", "deviatoric_stress", "plastic_strain", "damage")}})
"""


@pytest.mark.slow
def test_mpirun_two_ranks_agrees_with_reference(tmp_path):
    """mpirun -np 2 python: the plugin on 2 ranks (ghost exchange of the predicted state, local
    rates) agrees with the serial reference solver like the serial plugin does."""
    setup = porous_impact()
    a, _ = run("reference", setup, FIRST_STEPS, tmp_path)
    script = tmp_path / "mpi_run.py"
    out = tmp_path / "mpi.npz"
    script.write_text(_MPI_SCRIPT.format(tests=str(Path(__file__).parent), wd=str(tmp_path / "w"), out=str(out)))
    p = subprocess.run([str(BIN / "mpirun"), "-np", "2", sys.executable, str(script)], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    z = np.load(out)
    assert int(z["n_ranks"]) == 2 and int(z["step"]) == 20
    ref = a[-1]
    for k in FIELDS:
        x = np.asarray(getattr(ref, k), float)
        assert np.abs(z[k] - x).max() <= TOL * np.abs(x).max(), k


_MPI_GRAVITY_SCRIPT = """
import logging, sys
from pathlib import Path
import numpy as np
sys.path.insert(0, {tests!r})
import rubblebridge, rubblebridge.plugins
from rubblebridge.backends import StageContext
from rubblebridge_kdtree import KDTreeGravity
from test_lammps_rubble import porous_impact
from mpi4py import MPI


class Recording(KDTreeGravity):   # kdtree without reuse: each call is a fresh build, recorded
    seen = []

    def evaluate(self, positions, masses, t=None, targets=None):
        acc, pot = super().evaluate(positions, masses, t, targets)
        self.seen.append((np.array(positions), np.array(masses), targets, acc, pot))
        return acc, pot


setup = porous_impact()
cls = rubblebridge.plugins.get_registry().get("solver", "lammps-rubble")
snaps = []
ctx = StageContext(workdir=Path({wd!r}), seed=0, resume=False, progress=False, log=logging.getLogger("t"),
                   snapshot_sink=snaps.append)
g = Recording(Recording.Options(t_ramp=0.0, reuse={reuse}))
opts = {{"t_end": 1.0, "n_snapshots": 1, "max_steps": 60, "gravity_refresh_steps": 7}}
r = cls(cls.Options.from_mapping(opts, where="solver")).run(setup, g, ctx)
# the last full evaluation (every rank its own atoms; the partial ones evaluate a few)
sizes = np.sum(MPI.COMM_WORLD.allgather([len(c[2]) for c in g.seen]), axis=0)
last = int(np.flatnonzero(sizes == setup.body.n)[-1])
parts = MPI.COMM_WORLD.gather(g.seen[last], root=0)
if MPI.COMM_WORLD.Get_rank() == 0:
    s = snaps[-1]
    x, m = parts[0][0], parts[0][1]
    acc, pot = np.full((len(m), 3), np.nan), np.full(len(m), np.nan)
    for xx, mm, tg, a, p in parts:   # every rank saw the same positions and masses, and its own targets
        assert np.array_equal(xx, x) and np.array_equal(mm, m)
        acc[tg], pot[tg] = a, p
    np.savez({out!r}, x=x, m=m, acc=acc, pot=pot, n_targets=[len(p[2]) for p in parts],
             position=s.position, velocity=s.velocity, refreshes=r.summary["gravity_refreshes"],
             n_ranks=r.summary["n_ranks"], rank_max=r.summary["gravity_backend_s_rank_max"])
"""


@pytest.mark.slow
def test_mpirun_gravity_each_rank_its_own_atoms(tmp_path):
    """mpirun -np 2: each rank evaluates the kdtree field on its own atoms (positions shared, the
    same tree on both): the two halves of the last evaluation put together equal a serial
    evaluation of the same positions to the bit, and the 2-rank run with gravity agrees with the
    serial run like the gravity-free runs do (TOL: SPH summation order under MPI)."""
    setup = porous_impact()
    script = tmp_path / "mpi_grav.py"
    out = tmp_path / "mpi_grav.npz"
    script.write_text(_MPI_GRAVITY_SCRIPT.format(tests=str(Path(__file__).parent), wd=str(tmp_path / "w"),
                                                 out=str(out), reuse=False))
    p = subprocess.run([str(BIN / "mpirun"), "-np", "2", sys.executable, str(script)], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    z = np.load(out)
    assert int(z["n_ranks"]) == 2 and min(z["n_targets"]) > 0 and sum(z["n_targets"]) == setup.body.n
    full_a, full_p = rubblebridge.backend("gravity", "kdtree", t_ramp=0.0).compute(z["x"], z["m"])
    assert np.array_equal(z["acc"], full_a) and np.array_equal(z["pot"], full_p)
    grav = rubblebridge.backend("gravity", "kdtree", t_ramp=0.0)
    snaps, res = run("lammps-rubble", setup, {"t_end": 1.0, "n_snapshots": 1, "max_steps": 60,
                                              "gravity_refresh_steps": 7}, tmp_path, grav)
    assert int(z["refreshes"]) == res.summary["gravity_refreshes"]
    for k in ("position", "velocity"):
        x = np.asarray(getattr(snaps[-1], k))
        assert np.abs(z[k] - x).max() <= TOL * np.abs(x).max(), k


def test_gravity_refresh_against_every_step(tmp_path):
    """Held self-gravity (refresh at 0.05 h) against every-step gravity on a slowly deforming
    sphere: the applied accelerations differ by < 1e-3 of the field, while the field is
    evaluated on a fraction of the steps."""
    pos = P.lattice_sphere(5.0 * 10.0, 10.0)
    rng = np.random.default_rng(3)
    vel = rng.normal(0.0, 0.05, pos.shape)
    setup = P.make_setup(pos, 10.0, OLIVINE, velocity=vel, h=10.0)
    grav = rubblebridge.backend("gravity", "direct", softening=1.0, t_ramp=0.0)
    t_end = 60 * 0.3 * 10.0 / OLIVINE.longitudinal_wave_speed
    base = {"t_end": t_end, "n_snapshots": 3}
    a, ra = run("lammps-rubble", setup, {**base, "gravity_refresh_steps": 1}, tmp_path, grav, "every")
    b, rb = run("lammps-rubble", setup, {**base, "gravity_refresh": 0.05, "gravity_refresh_steps": 1000},
                tmp_path, grav, "held")
    assert ra.summary["gravity_refreshes"] == ra.summary["gravity_calls"]
    assert rb.summary["gravity_refreshes"] < 0.5 * rb.summary["gravity_calls"]
    for sa, sb in zip(a[1:], b[1:]):
        exact, _ = grav.compute(sb.position, setup.body.mass)
        err = np.abs(sb.gravity_acceleration - exact).max() / np.abs(exact).max()
        assert err < 1e-3
        assert np.abs(sa.position - sb.position).max() < 1e-6 * 10.0


def short_range_field(x, m, g, zeta, rc, taper=True):
    """Brute-force double loop (numpy) of the pair style's short-range gravity: a_i, phi_i of the
    pair terms within rc, times S(r) (1 to rc/2, C2 to 0 at rc; taper=False: S = 1 within rc)."""
    dx = x[:, None, :] - x[None, :, :]
    r2 = np.einsum("ijk,ijk->ij", dx, dx)
    r = np.sqrt(r2)
    t = np.clip(2.0 * r / rc - 1.0, 0.0, 1.0)
    S = (1.0 - t**3 * (10.0 - 15.0 * t + 6.0 * t * t)) if taper else np.ones_like(r)
    S = np.where((r < rc) & ~np.eye(len(x), dtype=bool), S, 0.0)
    rz = np.sqrt(r2 + zeta)
    np.fill_diagonal(rz, 1.0)
    acc = -g * np.einsum("ij,ijk->ik", m[None, :] * S / rz**3, dx)
    pot = -g * np.sum(m[None, :] * S / rz, axis=1)
    return acc, pot


def test_short_range_gravity_of_the_pair_style(tmp_path):
    """The pair style's short-range self-gravity (pair terms within rc = gravity_near h, smoothly
    cut) against a brute-force double loop to round-off, eroded atoms included; and the applied
    field at the first call (a full evaluation: tree minus short range, plus short range) equal to
    the backend's field. Broken on purpose: without the taper (S = 1 within rc) the loop differs."""
    from dataclasses import replace

    from rubblebridge_lammps import held_gravity as R

    setup = porous_impact()
    b = setup.body
    flags = b.flags.copy()
    flags[::37] |= 2   # a few eroded atoms: they still attract and are attracted
    setup = replace(setup, body=replace(b, flags=flags))
    grav = rubblebridge.backend("gravity", "direct", softening=0.01, t_ramp=0.0)
    seen = []
    orig = R.RefreshingGravity.__call__

    def call(self, *a):
        orig(self, *a)
        tags, gn = self._gn
        seen.append((self.x_last.copy(), tags.copy(), gn.copy(), self.applied()))

    R.RefreshingGravity.__call__ = call
    try:
        _, res = run("lammps-rubble", setup, {"t_end": 1.0, "n_snapshots": 1, "max_steps": 3, "gravity_near": 2.0},
                     tmp_path, grav)
    finally:
        R.RefreshingGravity.__call__ = orig
    assert res.summary["n_eroded"] >= int((flags & 2 != 0).sum()) > 0
    rc = 2.0 * float(b.h.min())
    for x, tags, gn, applied in seen:
        acc, pot = short_range_field(x, b.mass, grav.options.G, 0.01, rc)
        scale = np.abs(acc).max()
        np.testing.assert_allclose(gn[:, :3], acc[tags - 1], rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(gn[:, 3], pot[tags - 1], rtol=0, atol=1e-12 * np.abs(pot).max())
        bad, _ = short_range_field(x, b.mass, grav.options.G, 0.01, rc, taper=False)
        assert np.abs(bad[tags - 1] - gn[:, :3]).max() > 0.05 * scale
    x0, _, _, applied0 = seen[0]
    exact, _ = grav.compute(x0, b.mass)
    assert np.abs(applied0 - exact).max() <= 1e-12 * np.abs(exact).max()


def small_impact(radius_dx: float = 9.0, rp: float = 1.0, speed: float = 5000.0, seed: int = 1):
    """~2100-particle porous sphere (30 % of the sites removed) hit at 5 km/s by a 7-particle
    projectile (0.3 % of the mass: as the 1e5 body's 3 dx projectile is 0.1 %), h = dx."""
    xt = P.lattice_sphere(radius_dx, 1.0)
    xt = xt[np.random.default_rng(seed).random(len(xt)) > 0.3]
    xp = P.lattice_sphere(rp, 1.0, (0.3, 0.0, radius_dx + rp + 1.0))
    pos = np.vstack([xt, xp])
    vel = np.zeros_like(pos)
    vel[len(xt):, 2] = -speed
    bid = np.r_[np.zeros(len(xt)), np.ones(len(xp))].astype(np.int8)
    return P.make_setup(pos, 1.0, OLIVINE, velocity=vel, body_id=bid, h=1.0)


def held_field_errors(tmp_path, setup, opts, tag):
    """Run lammps-rubble with direct gravity and return, for every held call, the relative error
    of the applied field (:func:`held_gravity.field_error`: mass-weighted rms of |applied - exact| over
    the body's surface gravity G M / R^2) at the positions of that call (exact: a fresh direct
    sum), and the summary."""
    from rubblebridge_lammps import held_gravity as R

    grav = rubblebridge.backend("gravity", "direct", t_ramp=0.0)
    errs: list[float] = []
    orig = R.RefreshingGravity.__call__

    def call(self, *a):
        orig(self, *a)
        if self.acc_all is not None and self.since > 0:
            ex, _ = grav.compute(self.x_last, self.M)
            errs.append(R.field_error(self.applied(), ex, self.x_last, self.M, self.G))

    R.RefreshingGravity.__call__ = call
    try:
        _, res = run("lammps-rubble", setup, opts, tmp_path, grav, tag)
    finally:
        R.RefreshingGravity.__call__ = orig
    return np.array(errs), res.summary


def test_held_gravity_in_an_impact_meets_the_tolerance(tmp_path):
    """A 5 km/s impact (1.2 sound crossings of the target): at every held call the applied field
    (held long-range part, its correction, the pair style's short-range part; hot-set and partial
    re-evaluations) is within the tolerance of a fresh evaluation, and so is the error the run
    measures itself at each full evaluation (the oldest field: the end of each interval), both
    relative to the body's surface gravity (held_gravity.field_error). The intervals aim at
    ERROR_TARGET (0.75) x tolerance by a linear extrapolation in age; the test allows 1.5
    tolerance at the worst call and TRIGGER tolerance on average. Broken on purpose:
    the same policy at gravity_tolerance = 1 without the split (the last session's thresholds)
    fails it, in the sampled errors and in the run's own measured ones."""
    from rubblebridge_lammps import held_gravity as R

    setup = small_impact()
    opts = {"t_end": 1.2 * 9.0 / OLIVINE.C1, "n_snapshots": 1}
    tol = 1e-3
    errs, summ = held_field_errors(tmp_path, setup, opts, "default")
    assert len(errs) > 0.3 * summ["gravity_calls"]
    assert errs.max() <= 1.5 * tol and errs.mean() <= R.TRIGGER * tol
    assert summ["gravity_error_checks"] >= 5 and summ["gravity_error_max"] <= 1.5 * tol
    assert summ["gravity_refreshes"] < 0.5 * summ["gravity_calls"]
    old, old_summ = held_field_errors(tmp_path, setup, {**opts, "gravity_near": 0.0, "gravity_tolerance": 1.0,
                                                         "gravity_refresh": 0.05, "gravity_refresh_max": 2.0,
                                                         "gravity_refresh_steps": 50}, "old")
    assert old.max() > 5 * tol
    # the run's own measurement sees the stale field too (a measurement stuck at 0 would pass above)
    assert old_summ["gravity_error_max"] > 5 * tol


def test_error_scale_and_rates_at_a_full_evaluation():
    """The scale of the held field's errors, held_gravity.surface_gravity, is G M / R^2 of the uniform
    sphere (a lattice ball: the ball of its volume to (dx/R)^2; broken on purpose, R^2 = <r^2>
    without the 5/3 of a uniform sphere is 67 % off), field_error is relative to it, and
    _near.collect gives each atom its error rate |a_held - a_fresh| / scale / age, except an atom
    evaluated in the measuring call itself (age 0), which keeps its last rate (broken on purpose:
    the rate e / scale / max(1, age) of a just-refreshed field is 0, and the hot set it belonged
    to dropped out of the next one)."""
    from rubblebridge_lammps import _near
    from rubblebridge_lammps import held_gravity as R

    G = 6.674e-11
    x = P.lattice_sphere(10.0, 1.0)
    m = np.full(len(x), 3.0)
    r_ball = (3.0 * len(x) / (4.0 * np.pi)) ** (1.0 / 3.0)
    g_ball = G * m.sum() / r_ball**2
    assert abs(R.surface_gravity(x, m, G) / g_ball - 1.0) < (1.0 / 10.0) ** 2
    p = x - x.mean(axis=0)
    assert abs(G * m.sum() / np.mean(np.sum(p * p, axis=1)) / g_ball - 1.0) > 0.5
    a = np.random.default_rng(3).normal(size=x.shape) * g_ball
    shift = 1e-3 * R.surface_gravity(x, m, G) * np.array([0.6, 0.8, 0.0])
    assert R.field_error(a + shift, a, x, m, G) == pytest.approx(1e-3, rel=1e-9)

    ncall = 10
    ids = np.array([2, 0, 3, 1])                       # local order != id order
    fresh = np.arange(12.0).reshape(4, 3)
    held = np.zeros((4, 3))
    held[ids] = fresh + np.array([[3.0, 0, 0], [0, 4.0, 0], [0, 0, 1.0], [2.0, 0, 0]])
    near = np.zeros((4, 4))
    t_eval = np.array([ncall - 2, ncall - 1, ncall, ncall - 4])   # by id; id 2 evaluated in this call
    last = np.array([0.1, 0.2, 7.0, 0.4])
    mass = np.array([1.0, 2.0, 3.0, 4.0])
    cols, rate, se2 = _near.collect(ids, fresh, np.zeros(4), near, held, np.zeros((0, 3)), True, mass, t_eval,
                                    ncall, last, 0.5)
    np.testing.assert_array_equal(cols[:, :3], fresh)
    e = np.array([3.0, 4.0, 1.0, 2.0])               # |held - fresh| of the local atoms
    age = ncall - t_eval[ids]
    expect = np.where(age > 0, e / 0.5 / np.maximum(age, 1), last[ids])
    np.testing.assert_allclose(rate, expect, rtol=1e-15)
    assert rate[0] == 7.0 and (e / 0.5 / np.maximum(age, 1))[0] != 7.0
    assert se2 == pytest.approx(float(np.dot(mass[ids], e**2)), rel=1e-15)


def test_interval_plan_from_measured_rates():
    """The intervals after a full evaluation (RefreshingGravity._plan): 1 % of the particles with
    a 100x error rate become the hot set, re-evaluated alone at a short interval, the rest at a long
    one; each part's extrapolated error is ERROR_TARGET x tolerance / sqrt 2. Uniform rates: no
    hot set, one interval at ERROR_TARGET x tolerance. An error spread wider than HOT_MAX: the
    hot set is kept and the full interval is that of no hot set. Growth is capped at 2x the age
    measured, for the hot set at 2x its last interval."""
    from rubblebridge_lammps import held_gravity as R

    n = 10_000
    g = R.RefreshingGravity(None, rubblebridge.backend("gravity", "direct", t_ramp=0.0), n, time_fn=lambda: 0.0,
                            h_min=1.0, refresh=1.0, refresh_max=10.0, steps=5000, tolerance=1e-3)
    g.M, g.M_tot = np.ones(n), float(n)
    target = R.ERROR_TARGET * 1e-3

    def extrapolated(rates, sel, k):
        return np.sqrt(np.sum(g.M[sel] * (rates[sel] * k) ** 2) / g.M_tot)

    rates = np.full(n, 1e-6)
    fast = np.arange(0, n, 100)
    rates[fast] = 1e-4
    g._rates = rates
    g._plan(1000)
    assert g.hot is not None and np.array_equal(g.hot, fast)
    cold = np.setdiff1d(np.arange(n), fast)
    assert g.hot_interval < g.interval
    assert extrapolated(rates, fast, g.hot_interval) <= target / np.sqrt(2) < extrapolated(rates, fast, g.hot_interval + 1)
    assert extrapolated(rates, cold, g.interval) <= target / np.sqrt(2) < extrapolated(rates, cold, g.interval + 1)
    # the hot set's interval grows at most 2x per evaluation
    g._rates = rates / 100.0
    g._plan(1000)
    assert g.hot is not None and g.hot_interval == 2 * 53 == 2 * int(np.floor(target / np.sqrt(2) / 1e-5))
    g.hot = None
    g._rates = np.full(n, 1e-6)
    g._plan(1000)
    assert g.hot is None and g.interval == int(np.floor(target / 1e-6))
    spread = np.full(n, 1e-6)
    spread[: n // 10] = 3e-6   # twice HOT_MAX of the particles carry most of the error
    g._rates = spread
    g._plan(1000)
    whole = target / np.sqrt(np.mean(spread**2))
    assert g.hot is not None and len(g.hot) == int(R.HOT_MAX * n) and g.interval == int(np.floor(whole))
    g.interval = 1000
    g._plan(10)
    assert g.interval == 20   # at most 2x the age measured, whatever the last interval


def killed_and_resumed(setup, opts: dict, tmp_path: Path, gravity, after: int):
    """A lammps-rubble run "killed" once ``after`` snapshots were emitted, then resumed from its
    restart in the same workdir: (the resumed part's snapshots, its SolverResult). ``gravity``:
    a factory (each part gets a fresh backend, as a new process would)."""
    cls = rubblebridge.plugins.get_registry().get("solver", "lammps-rubble")
    wd = tmp_path / "resumed"
    first: list = []

    class Stop(Exception):
        pass

    def sink(s):
        first.append(s)
        if len(first) == after:
            raise Stop

    ctx = StageContext(workdir=wd, seed=0, resume=False, progress=False, log=logging.getLogger("t"),
                       snapshot_sink=sink)
    with pytest.raises(Stop):
        cls(cls.Options.from_mapping(opts, where="solver")).run(setup, gravity(), ctx)
    rest: list = []
    ctx = StageContext(workdir=wd, seed=0, resume=True, progress=False, log=logging.getLogger("t"),
                       snapshot_sink=rest.append, last_snapshot=first[-1])
    return rest, cls(cls.Options.from_mapping(opts, where="solver")).run(setup, gravity(), ctx)


def test_resume_reproduces_bitwise(tmp_path):
    """A run with tree gravity interrupted after a snapshot and resumed from its LAMMPS restart
    (the fix writes the whole material state) ends bit-identical to the uninterrupted run, and
    its counters continue."""
    setup = porous_impact(radius_dx=5.0)
    opts = {"t_end": 6 * 5.0 / OLIVINE.C1, "n_snapshots": 3, "restart_every": 1}

    def grav():
        return rubblebridge.backend("gravity", "kdtree", t_ramp=0.0)

    full, rfull = run("lammps-rubble", setup, opts, tmp_path, grav(), tag="full")
    rest, rres = killed_and_resumed(setup, opts, tmp_path, grav, after=3)   # initial + 2 snapshots
    assert rest[-1].step == full[-1].step
    assert rres.summary["resumed"] and rres.summary["resumed_exact"]
    # every counter counts the whole run, not only the resumed part (wall times aside)
    skip = ("wall", "_s_per", "particle_steps_per_s", "resumed", "gravity_callback_s", "gravity_backend_s",
            "gravity_near_s", "gravity_share", "gravity_in_run")
    keys = [k for k in rfull.summary if not any(x in k for x in skip)]
    assert {"gravity_calls", "gravity_refreshes", "gravity_partial_refreshes", "gravity_partial_particles",
            "gravity_refresh_reasons", "gravity_error_checks"} <= set(keys)
    assert rfull.summary["gravity_partial_refreshes"] > 0 or rfull.summary["gravity_refresh_reasons"]
    for k in keys:
        assert rres.summary[k] == rfull.summary[k], (k, rres.summary[k], rfull.summary[k])
    assert rres.timeseries["time_s"].tolist() == rfull.timeseries["time_s"].tolist()
    for k in ("position", "velocity", "density", "energy", "deviatoric_stress", "plastic_strain", "damage"):
        assert np.array_equal(getattr(rest[-1], k), getattr(full[-1], k)), k


# --------------------------------------------------------------------------- building


def test_build_cache_and_concurrent_first_runs(tmp_path):
    """Two processes building into an empty cache at once: one compiles, both get the same
    complete plugin; a changed source gives another key."""
    env = dict(os.environ, RUBBLEBRIDGE_CACHE=str(tmp_path / "cache"))
    code = "from rubblebridge_lammps.build import plugin_path; print(plugin_path())"
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    paths = {o[0].strip() for o in outs}
    assert len(paths) == 1
    so = Path(paths.pop())
    assert so.exists() and so.stat().st_size > 10000
    assert not list(so.parent.glob("*.tmp"))


def test_no_compiler_means_unavailable_and_exit_2(tmp_path):
    """Without a C++ compiler and no cached build: `backends` shows lammps-rubble unavailable with
    the reason; a run naming it exits 2 naming the fallback; other backends are unaffected."""
    env = dict(os.environ, RUBBLEBRIDGE_CACHE=str(tmp_path / "empty"), PATH=str(BIN), CXX="")
    rb = str(BIN / "rubblebridge")
    p = subprocess.run([rb, "backends"], env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    line = [ln for ln in p.stdout.splitlines() if "lammps-rubble" in ln][0]
    assert "no C++ compiler" in line and "lammps-smd" in line
    assert any("lammps-smd" in ln and "yes" in ln for ln in p.stdout.splitlines())
    qs = Path(__file__).resolve().parents[3] / "inputs" / "quickstart.toml"
    p = subprocess.run([rb, "validate", str(qs), "--set", "solver.backend=lammps-rubble"], env=env,
                       capture_output=True, text=True, timeout=120)
    if "--set" in p.stderr and "unrecognized" in p.stderr:   # pragma: no cover - older CLI
        pytest.fail("validate --set missing")
    assert p.returncode == 2, p.stdout + p.stderr
    assert "lammps-smd" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.slow
def test_export_runs_standalone_under_mpirun(tmp_path):
    """export (plugin + plugin load) -> mpirun -np 2 lmp -in in.impact, no Python: lands on every
    snapshot time and ends where the serial Python-API run ends (no gravity)."""
    from rubblebridge_lammps.export import export_lammps, import_dumps
    from rubblebridge_lammps.options import LammpsRubbleOptions

    setup = porous_impact(radius_dx=5.0)
    opts = LammpsRubbleOptions(t_end=4 * 5.0 / OLIVINE.C1, n_snapshots=4)
    api, _ = run("lammps-rubble", setup, {"t_end": opts.t_end, "n_snapshots": 4}, tmp_path)
    out = tmp_path / "export"
    files = export_lammps(setup, opts, None, out)
    assert (out / "rubble.so").exists() and "plugin load ./rubble.so" in (out / "in.impact").read_text()
    p = subprocess.run([str(BIN / "mpirun"), "-np", "2", str(BIN / "lmp"), "-in", "in.impact", "-screen", "none"],
                       cwd=out, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:] + (out / "log.lammps").read_text()[-3000:]
    snaps = import_dumps([out / "dump.impact.lammpstrj"], tmp_path / "imported.h5md")
    assert [s.time for s in snaps] == pytest.approx([s.time for s in api], rel=1e-12)
    a, b = api[-1], snaps[-1]
    assert np.abs(a.position - b.position).max() <= 1e-6 * np.abs(a.position).max()
    assert np.abs(a.plastic_strain - b.plastic_strain).max() <= 1e-6 * np.abs(a.plastic_strain).max()
    assert len(files) >= 6


def ejecta_setup(speed: float = 300.0, ejecta_speed: float = 200.0):
    """A small porous impact at 300 m/s plus three isolated particles flying off at 200 m/s from
    8 dx out (slower than the body's fastest particle: they do not set the time step)."""
    base = porous_impact(radius_dx=5.0, speed=speed)
    b = base.body
    extra = np.array([[8.0, 0.0, 0.0], [0.0, -8.0, 0.0], [0.0, 6.0, -6.0]])
    v_extra = ejecta_speed * extra / np.linalg.norm(extra, axis=1)[:, None]
    pos = np.vstack([b.position, extra])
    vel = np.vstack([b.velocity, v_extra])
    bid = np.r_[b.body_id, np.zeros(3, np.int8)]
    return P.make_setup(pos, 1.0, OLIVINE, velocity=vel, body_id=bid, h=1.0)


def test_far_field_ejecta_fly_on_ballistically_and_the_rest_is_unchanged(tmp_path):
    """Isolated unbound particles beyond far_field radii leave LAMMPS and move on straight lines:
    the same positions as when LAMMPS integrates them (nothing acts on an isolated particle
    without gravity), the body unchanged to round-off (the same steps: the ejecta do not set the
    time step; faster ones would, and the body's steps would lengthen), every particle in every
    snapshot."""
    setup = ejecta_setup()
    opts = {"t_end": 10 * 5.0 / OLIVINE.C1, "n_snapshots": 5}
    kept, rk = run("lammps-rubble", setup, {**opts, "far_field": 0.0}, tmp_path, tag="kept")
    gone, rg = run("lammps-rubble", setup, {**opts, "far_field": 1.2}, tmp_path, tag="gone")
    assert rk.summary["n_far_field"] == 0 and rg.summary["n_far_field"] == 3
    assert rk.n_steps == rg.n_steps
    n = setup.body.n
    assert all(s.position.shape == (n, 3) for s in gone)
    for a, b in zip(kept, gone):
        assert a.time == pytest.approx(b.time, rel=1e-12)
        np.testing.assert_allclose(b.position[-3:], a.position[-3:], rtol=1e-12)
        np.testing.assert_array_equal(b.velocity[-3:], a.velocity[-3:])
        d = rel_diffs(a, b)
        assert d["position"] < 1e-13 and d["velocity"] < 1e-9 and d["damage"] < 1e-9, d
    e_k = [rk.timeseries["e_kin_J"][-1], rg.timeseries["e_kin_J"][-1]]
    assert e_k[1] == pytest.approx(e_k[0], rel=1e-9)    # the ejecta's kinetic energy is still counted


def test_resume_with_far_field_ejecta_is_bitwise(tmp_path):
    setup = ejecta_setup()
    opts = {"t_end": 10 * 5.0 / OLIVINE.C1, "n_snapshots": 5, "far_field": 1.2, "restart_every": 1}
    full, rfull = run("lammps-rubble", setup, opts, tmp_path, tag="full")
    rest, rres = killed_and_resumed(setup, opts, tmp_path, lambda: None, after=4)
    assert rres.summary["n_far_field"] == rfull.summary["n_far_field"] == 3
    for k in ("position", "velocity", "density", "energy", "damage"):
        assert np.array_equal(getattr(rest[-1], k), getattr(full[-1], k)), k
