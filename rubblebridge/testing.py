"""Conformance test bases: one class per role that every backend's tests subclass
(shipped with the package, so a third-party plugin's tests use them from an install).

A new backend proves itself against the same tests (as MDAnalysis does for its
readers)::

    from rubblebridge.testing import GravityConformance

    class TestMyGravity(GravityConformance):
        backend_name = "mygrav"
        options = {"theta": 0.5}
        rtol = 1e-2          # accuracy vs the direct sum for an approximate method

The bases run the real backend; nothing is mocked. They need pytest (the ``test`` extra).
Aggregators and (opted-in) solvers are also checked for resuming: a run resumed from
what an earlier run left in its ``workdir`` gives the earlier answer.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import rubblebridge
from rubblebridge.backends import GravityOptions, StageContext
from rubblebridge.constants import G_SI
from rubblebridge.errors import InputError
from rubblebridge.physics.gravity import direct_sum
from rubblebridge.model import (Aggregate, Body, ImpactSetup, OLIVINE, PROJECTILE, PebbleSet, Snapshot,
                                SolverResult, TARGET)
from rubblebridge.reaccumulate import HandOff, Reaccumulation, bound_to_largest

__all__ = ["G", "AggregatorConformance", "FillerConformance", "GravityConformance", "ReaccumulatorConformance",
           "SolverConformance", "backends_plugin", "homologous_cloud", "small_pebbles", "sphere_excised",
           "tiny_impact"]

G = G_SI


def backends_plugin(*classes):
    """A plugin object registering ``classes`` (``build_registry(extra_plugins=[...])``): to
    test backends in-process, without an installed entry point."""
    class Plugin:
        @rubblebridge.hookimpl
        def rubblebridge_add_backends(self, register):
            for c in classes:
                register.add(c)
    return Plugin()


class _Base:
    role: str = ""
    backend_name: str = ""
    options: dict = {}

    @classmethod
    def make(cls, **extra):
        return rubblebridge.backend(cls.role, cls.backend_name, **{**cls.options, **extra})

    def test_listed_and_available(self):
        rows = [r for r in rubblebridge.backends(self.role) if r[1] == self.backend_name]
        assert rows, f"{self.backend_name} not registered for {self.role}"
        assert rows[0][2], f"{self.backend_name} unavailable: missing {rows[0][3]}"

    def test_unknown_option_is_refused_with_valid_keys(self):
        with pytest.raises(InputError, match="unknown key; valid keys are"):
            self.make(no_such_option_xyz=1)

    def test_options_roundtrip(self):
        b = self.make()
        again = type(b.options).from_mapping(b.options.to_dict())
        assert again == b.options


class GravityConformance(_Base):
    """accelerations/potentials against the exact direct sum."""

    role = "gravity"
    rtol = 5e-3   # p99 relative force error allowed vs direct (approximate methods)
    n = 3000

    def _particles(self, n, seed=1):
        rng = np.random.default_rng(seed)
        x = rng.normal(size=(n, 3)) * 100.0
        m = rng.uniform(1e6, 2e6, n)
        return x, m

    def test_shapes_dtypes(self):
        x, m = self._particles(200)
        acc, pot = self.make().compute(x, m)
        assert acc.shape == (200, 3) and pot.shape == (200,)
        assert acc.dtype == np.float64 and pot.dtype == np.float64
        assert np.all(np.isfinite(acc)) and np.all(pot < 0)

    def test_two_bodies_exact(self):
        x = np.array([[0.0, 0, 0], [10.0, 0, 0]])
        m = np.array([1e9, 3e9])
        acc, pot = self.make(softening=0.0).compute(x, m)
        np.testing.assert_allclose(acc[0], [G * 3e9 / 100.0, 0, 0], rtol=1e-12, atol=1e-30)
        np.testing.assert_allclose(acc[1], [-G * 1e9 / 100.0, 0, 0], rtol=1e-12, atol=1e-30)
        np.testing.assert_allclose(pot, [-G * 3e9 / 10.0, -G * 1e9 / 10.0], rtol=1e-12)

    def test_against_direct(self):
        x, m = self._particles(self.n)
        acc, pot = self.make().compute(x, m)
        ref_a, ref_p = direct_sum(x, m, GravityOptions().softening, GravityOptions().G)  # exact, numpy
        err = np.linalg.norm(acc - ref_a, axis=1) / np.linalg.norm(ref_a, axis=1)
        assert np.percentile(err, 99) <= self.rtol
        perr = np.abs(pot - ref_p) / np.abs(ref_p)
        assert np.percentile(perr, 99) <= self.rtol

    def test_momentum_balance(self):
        x, m = self._particles(self.n, seed=2)
        acc, _ = self.make().compute(x, m)
        net = np.linalg.norm((m[:, None] * acc).sum(0))
        scale = np.sum(m * np.linalg.norm(acc, axis=1))
        assert net / scale < max(self.rtol, 1e-10)

    def test_G_scales(self):
        x, m = self._particles(300, seed=3)
        a1, p1 = self.make().compute(x, m)
        a2, p2 = self.make(G=2 * G).compute(x, m)
        np.testing.assert_allclose(a2, 2 * a1, rtol=1e-12)
        np.testing.assert_allclose(p2, 2 * p1, rtol=1e-12)

    def test_ramp(self):
        x, m = self._particles(300, seed=4)
        b = self.make(t_ramp=1.0)
        a_full, _ = b.compute(x, m)
        a_half, _ = b.evaluate(x, m, t=0.5)
        np.testing.assert_allclose(a_half, 0.5 * a_full, rtol=1e-12, atol=0)

    def test_bad_arrays_refused(self):
        b = self.make()
        with pytest.raises(InputError):
            b.compute(np.zeros((5, 2)), np.ones(5))
        with pytest.raises(InputError):
            b.compute(np.zeros((5, 3)), np.ones(4))
        with pytest.raises(InputError):
            b.compute(np.full((5, 3), np.nan), np.ones(5))


def small_pebbles(n=60, seed=0, r_min=1.0, r_max=3.0, density=3214.0) -> PebbleSet:
    rng = np.random.default_rng(seed)
    return PebbleSet(radius=rng.uniform(r_min, r_max, n), density=density)


class AggregatorConformance(_Base):
    """A small cloud settles into an aggregate with the summary keys the pipeline needs."""

    role = "aggregator"
    pebbles_n = 60
    required_keys = ("packing_fraction", "ke_over_pe", "max_overlap_rel")

    @pytest.fixture(scope="class")
    @classmethod
    def result(cls, tmp_path_factory):
        ctx = StageContext(workdir=tmp_path_factory.mktemp("agg"), seed=7, progress=False)
        peb = small_pebbles(cls.pebbles_n)
        return peb, cls.make().aggregate(peb, ctx)

    def test_returns_aggregate(self, result):
        peb, agg = result
        assert isinstance(agg, Aggregate)
        assert agg.n == peb.n
        np.testing.assert_allclose(np.sort(agg.radius), np.sort(peb.radius), rtol=1e-9)
        np.testing.assert_allclose(agg.mass.sum(), peb.mass.sum(), rtol=1e-9)

    def test_summary_keys(self, result):
        _, agg = result
        for k in self.required_keys:
            assert k in agg.summary and np.isfinite(agg.summary[k]), k

    def test_bound_and_compact(self, result):
        _, agg = result
        r = np.linalg.norm(agg.position - agg.centre_of_mass, axis=1)
        # settled pile: every pebble within a few pile radii of the centre of mass
        r_pile = (np.sum(agg.radius**3) / 0.5) ** (1 / 3)
        assert np.median(r) < 2 * r_pile

    #: options that make the backend write its resume files often (e.g. a short checkpoint interval)
    checkpoint_options: dict = {}

    def test_resume_reproduces(self, tmp_path):
        """A run with ``ctx.resume`` in the workdir of an earlier run (its checkpoints left there,
        as after a crash at the last of them) gives the earlier answer; so does a resume in an
        empty workdir (nothing to resume: a fresh start)."""
        peb = small_pebbles(self.pebbles_n, seed=2)
        runs = []
        for resume, wd in ((False, "a"), (True, "a"), (True, "b")):
            ctx = StageContext(workdir=tmp_path / wd, seed=5, progress=False, resume=resume)
            runs.append(self.make(**self.checkpoint_options).aggregate(peb, ctx))
        for again in runs[1:]:
            np.testing.assert_array_equal(again.position, runs[0].position)
            np.testing.assert_array_equal(again.radius, runs[0].radius)


def sphere_excised(R=20.0, dx=1.0):
    """An Excised body with a few large pebbles inside a sphere (needs rubblebridge.excise)."""
    from rubblebridge.excise import ExciseOptions, excise
    from rubblebridge.shapes import ShapeOptions, load_shape

    rng = np.random.default_rng(3)
    # a cubic packing of equal spheres filling a larger sphere
    a = 2 * 5.0
    g = np.arange(-40, 41, a)
    pos = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    pos = pos[np.linalg.norm(pos, axis=1) < 40]
    rad = np.full(len(pos), 5.0)
    agg = Aggregate(position=pos + rng.normal(0, 1e-6, pos.shape), velocity=np.zeros_like(pos), radius=rad,
                    mass=OLIVINE.rho0 * 4 / 3 * np.pi * rad**3, density=OLIVINE.rho0)
    shape = load_shape(ShapeOptions(kind="sphere", radius=R), Path("."))
    return excise(agg, shape, ExciseOptions(), h=dx, rng=rng)


class FillerConformance(_Base):
    """Fill an excised sphere; particle arrays consistent, bulk porosity as requested."""

    role = "filler"
    dx = 1.0
    porosity_key = "bulk_porosity"

    @pytest.fixture(scope="class")
    @classmethod
    def body(cls, tmp_path_factory):
        ex = sphere_excised(dx=cls.dx)
        ctx = StageContext(workdir=tmp_path_factory.mktemp("fill"), seed=11, progress=False)
        return ex, cls.make().fill(ex, OLIVINE, ctx)

    def test_body(self, body):
        ex, b = body
        assert isinstance(b, Body) and b.n > 100
        assert np.all(ex.shape.contains(b.position))
        assert np.all(b.body_id == TARGET)
        assert b.summary["n_particles"] == b.n

    def test_bulk_porosity_matches_particles(self, body):
        ex, b = body
        phi = 1 - b.volume.sum() / ex.shape.volume
        assert abs(phi - b.summary[self.porosity_key]) < 0.01

    def test_reproducible(self, body, tmp_path):
        ex, b = body
        ctx = StageContext(workdir=tmp_path, seed=11, progress=False)
        b2 = self.make().fill(ex, OLIVINE, ctx)
        np.testing.assert_array_equal(b.position, b2.position)


def tiny_impact(n_side=8, dx=1.0, speed=2000.0) -> ImpactSetup:
    """A cube target and a small cube projectile of olivine (SI)."""
    g = (np.arange(n_side) - (n_side - 1) / 2) * dx
    t = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    gp = (np.arange(3) - 1.0) * dx
    p = np.array(np.meshgrid(gp, gp, gp, indexing="ij")).reshape(3, -1).T
    p = p + [0, 0, (n_side / 2 + 2.5) * dx]
    x = np.vstack([t, p])
    n = len(x)
    rho = OLIVINE.rho0
    body = Body.from_arrays(x, rho * dx**3, dx, rho, spacing=dx,
                            velocity=np.vstack([np.zeros_like(t), np.tile([0, 0, -speed], (len(p), 1))]),
                            body_id=np.r_[np.zeros(len(t), np.int8), np.ones(len(p), np.int8)])
    mt, mp = rho * dx**3 * len(t), rho * dx**3 * len(p)
    return ImpactSetup(body=body, materials=(OLIVINE,), impact_point=[0, 0, n_side / 2 * dx],
                       impact_velocity=[0, 0, -speed], target_mass=mt, projectile_mass=mp,
                       q_J_per_kg=0.5 * mp * speed**2 / mt)


class SolverConformance(_Base):
    """A tiny impact: snapshots written, mass and momentum conserved, arrays consistent."""

    role = "solver"
    options = {"t_end": 2e-5, "n_snapshots": 2}
    momentum_rtol = 1e-6

    @pytest.fixture(scope="class")
    @classmethod
    def run(cls, tmp_path_factory):
        snaps: list[Snapshot] = []
        ctx = StageContext(workdir=tmp_path_factory.mktemp("solver"), seed=1, progress=False,
                           snapshot_sink=snaps.append)
        setup = tiny_impact()
        result = cls.make().run(setup, None, ctx)
        return setup, snaps, result

    def test_result_and_snapshots(self, run):
        setup, snaps, result = run
        assert isinstance(result, SolverResult)
        assert len(snaps) >= 2 and snaps[0].time == 0.0
        assert snaps[-1].time > 0 and result.final.time == snaps[-1].time
        assert all(s.position.shape == (setup.body.n, 3) for s in snaps)
        times = [s.time for s in snaps]
        assert times == sorted(times)

    def test_initial_snapshot_is_setup(self, run):
        setup, snaps, _ = run
        np.testing.assert_allclose(snaps[0].position, setup.body.position, rtol=0, atol=1e-9)

    def test_momentum_conserved(self, run):
        setup, snaps, _ = run
        m = setup.body.mass
        p0 = (m[:, None] * snaps[0].velocity).sum(0)
        p1 = (m[:, None] * snaps[-1].velocity).sum(0)
        assert np.linalg.norm(p1 - p0) <= self.momentum_rtol * np.linalg.norm(p0)

    def test_target_responds(self, run):
        setup, snaps, _ = run
        tgt = setup.body.body_id == TARGET
        assert np.abs(snaps[-1].velocity[tgt]).max() > 0

    #: set True where the solver resumes from ``ctx.last_snapshot`` (with its own files in workdir)
    resumable = False

    def test_resume_from_snapshot(self, tmp_path):
        """Resumed from its next-to-last snapshot (``ctx.resume``, ``ctx.last_snapshot``) in the
        workdir of the run that wrote it, the solver writes the same last snapshot."""
        if not self.resumable:
            pytest.skip(f"{self.backend_name}: resumable = False")
        setup = tiny_impact()
        snaps: list[Snapshot] = []
        ctx = StageContext(workdir=tmp_path, seed=1, progress=False, snapshot_sink=snaps.append)
        self.make().run(setup, None, ctx)
        assert len(snaps) >= 3, "needs n_snapshots >= 2 (three snapshots with the initial one)"
        again: list[Snapshot] = []
        ctx = StageContext(workdir=tmp_path, seed=1, progress=False, resume=True, last_snapshot=snaps[-2],
                           snapshot_sink=again.append)
        self.make().run(setup, None, ctx)
        assert again and again[-1].time == snaps[-1].time
        # it continued from the snapshot: nothing before it was computed again
        assert min(s.time for s in again) >= snaps[-2].time, [s.time for s in again]
        # round-off of a restarted sum: relative to the body's size and fastest speed
        x, v = snaps[-1].position, snaps[-1].velocity
        np.testing.assert_allclose(again[-1].position, x, rtol=0, atol=1e-12 * float(np.abs(x).max()))
        np.testing.assert_allclose(again[-1].velocity, v, rtol=0, atol=1e-12 * float(np.abs(v).max()))


def homologous_cloud(n=100, k=0.5, seed=3, fill=0.2, density=3000.0, G=G) -> HandOff:
    """n spheres (radii 0.8-1.2 m, no two touching) at random in a sphere of volume filling ``fill``,
    moving radially at v = k v_esc(R) x / R, v_esc(R) = sqrt(2 G M / R): a homologous flow (no two
    spheres approach while it lasts) in which every shell has energy (k^2 - 1) G M(<d) / d per unit
    mass, negative (it falls back) for k < 1, positive (it escapes) for k > 1. Target radius: the
    cloud's, so t_ff = sqrt(R^3 / (G M))."""
    from rubblebridge.packing import place_in_sphere

    rng = np.random.default_rng(seed)
    r = rng.uniform(0.8, 1.2, n)
    m = 4.0 / 3.0 * np.pi * r**3 * density
    R = float((np.sum(r**3) / fill) ** (1.0 / 3.0))
    x = place_in_sphere(r, R, rng)
    v = k * np.sqrt(2.0 * G * m.sum() / R) * x / R
    return HandOff.from_spheres(m, r, x, v, target_radius=R, G=G)


class ReaccumulatorConformance(_Base):
    """Re-accumulation of a homologous cloud of spheres (:func:`homologous_cloud`): a cold one
    (k = 0.5) collapses into a largest remnant holding most of the mass, a hot one (k = 2)
    disperses; mass and momentum are conserved, the result's arrays agree with its summary and
    with the host's binding criterion; same seed, same result; a resume gives the earlier answer."""

    role = "reaccumulator"
    cloud_n = 100
    required_keys = ("m_lr_fraction", "bound_mass_fraction", "largest_body_fraction", "n_bodies")
    #: cold cloud: M_lr / M_target and the bound fraction at least this (a few bodies may be flung out)
    collapse_fraction = 0.9
    #: hot cloud: M_lr / M_target at most this (mutually bound neighbours may stay together)
    disperse_fraction = 0.1
    #: ``|sum m v (end) - sum m v (hand-off)| / sum m |v| (hand-off)``; exact pair forces give round-off
    momentum_rtol = 1e-6
    #: options that make the backend write its resume files often (e.g. a short checkpoint interval)
    checkpoint_options: dict = {}

    @pytest.fixture(scope="class")
    @classmethod
    def cold(cls, tmp_path_factory):
        wd = tmp_path_factory.mktemp("reacc")
        ho = homologous_cloud(cls.cloud_n, 0.5)
        ctx = StageContext(workdir=wd, seed=7, progress=False)
        return ho, cls.make(**cls.checkpoint_options).reaccumulate(ho, ctx), wd

    def test_returns_reaccumulation(self, cold):
        ho, res, _ = cold
        assert isinstance(res, Reaccumulation)
        f = res.n
        assert 1 <= f <= ho.n
        assert res.radius_m.shape == (f,) and res.position_m.shape == (f, 3) and res.velocity_m_s.shape == (f, 3)
        assert res.escaped.shape == (f,) and res.cluster_id.shape == (f,) and res.bound.shape == (f,)
        assert res.body_of.shape == (ho.n,) and res.body_of.min() >= 0 and res.body_of.max() < f
        assert np.all(np.bincount(res.body_of, minlength=f) >= 1), "a final body no hand-off body ended in"
        np.testing.assert_array_equal(res.cluster_id < 0, res.escaped)
        assert np.any(res.cluster_id == 0) and np.all(np.isfinite(res.position_m))

    def test_summary_keys_agree_with_the_arrays(self, cold):
        ho, res, _ = cold
        s = res.summary
        for k in self.required_keys:
            assert k in s and np.isfinite(s[k]), k
        assert s["n_bodies"] == res.n
        m = res.mass_kg
        assert s["m_lr_fraction"] == pytest.approx(m[res.cluster_id == 0].sum() / ho.target_mass_kg, rel=1e-9)
        assert s["largest_body_fraction"] == pytest.approx(m.max() / ho.target_mass_kg, rel=1e-9)
        assert s["bound_mass_fraction"] == pytest.approx(m[res.bound].sum() / ho.total_mass_kg, rel=1e-9)
        # bound: MODEL.md §10's iterative criterion about the largest remnant, on the returned bodies
        want = bound_to_largest(res.position_m, res.velocity_m_s, m, res.cluster_id == 0, self.make().options.G)
        np.testing.assert_array_equal(res.bound, want)

    def test_mass_conserved(self, cold):
        """Each final body holds the mass of the hand-off bodies that ended in it (merging adds)."""
        ho, res, _ = cold
        np.testing.assert_allclose(np.bincount(res.body_of, weights=ho.mass_kg, minlength=res.n), res.mass_kg,
                                   rtol=1e-12)

    def test_momentum_conserved(self, cold):
        ho, res, _ = cold
        p0 = (ho.mass_kg[:, None] * ho.velocity_m_s).sum(0)
        p1 = (res.mass_kg[:, None] * res.velocity_m_s).sum(0)
        scale = float(np.sum(ho.mass_kg * np.linalg.norm(ho.velocity_m_s, axis=1)))
        assert np.linalg.norm(p1 - p0) <= self.momentum_rtol * scale

    def test_cold_cloud_collapses(self, cold):
        _, res, _ = cold
        assert res.summary["m_lr_fraction"] >= self.collapse_fraction, res.summary["m_lr_fraction"]
        assert res.summary["bound_mass_fraction"] >= self.collapse_fraction, res.summary["bound_mass_fraction"]

    def test_hot_cloud_disperses(self, tmp_path):
        """k = 2 for 3 t_ff (the cloud's radius grows about tenfold)."""
        res = self.make(t_ff_multiple=3.0).reaccumulate(homologous_cloud(self.cloud_n, 2.0),
                                                        StageContext(workdir=tmp_path, seed=7, progress=False))
        assert res.summary["m_lr_fraction"] <= self.disperse_fraction, res.summary["m_lr_fraction"]
        assert res.summary["bound_mass_fraction"] <= self.disperse_fraction, res.summary["bound_mass_fraction"]

    def test_same_seed_same_result_and_resume(self, cold, tmp_path):
        """A fresh run with the same seed gives the same bodies; so does a run with ``ctx.resume``
        in the workdir of the first run (what it left there, as after a crash at its last checkpoint)."""
        ho, res, wd = cold
        for resume, where in ((False, tmp_path), (True, wd)):
            ctx = StageContext(workdir=where, seed=7, progress=False, resume=resume)
            again = self.make(**self.checkpoint_options).reaccumulate(ho, ctx)
            for f in ("mass_kg", "radius_m", "position_m", "velocity_m_s", "cluster_id", "body_of"):
                np.testing.assert_array_equal(getattr(again, f), getattr(res, f), err_msg=f"{f} (resume={resume})")
