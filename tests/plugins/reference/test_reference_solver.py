"""The ``reference`` SPH solver: conservation, failure reporting, resume, geometry options."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import rubblebridge
from rubblebridge.backends import GravityBackend, GravityOptions, StageContext
from rubblebridge.errors import InputError, SolverError
from rubblebridge.model import OLIVINE
from rubblebridge.physics import hugoniot
from rubblebridge.verify.problems import column, lattice_sphere, make_setup

from conformance import SolverConformance


class TestReferenceConformance(SolverConformance):
    backend_name = "reference"
    # the tiny impact starts with a 2 dx gap = the kernel support (2h): run until contact
    options = {"t_end": 3e-4, "n_snapshots": 2}
    momentum_rtol = 1e-12


def small_impact(r_t=4.0, r_p=1.5, speed=5500.0, mat=OLIVINE):
    xt = lattice_sphere(r_t, 1.0)
    xp = lattice_sphere(r_p, 1.0, (0.4, 0.0, r_t + r_p + 1.0))
    pos = np.vstack([xt, xp])
    vel = np.zeros_like(pos)
    vel[len(xt):] = [300.0, 100.0, -speed]
    bid = np.r_[np.zeros(len(xt)), np.ones(len(xp))].astype(np.int8)
    return make_setup(pos, 1.0, mat, velocity=vel, body_id=bid, h=1.0)


def run(setup, gravity=None, tmp=None, sink=None, resume=False, last=None, **opts):
    snaps = []
    ctx = StageContext(workdir=Path(tmp), progress=False, snapshot_sink=sink or snaps.append,
                       resume=resume, last_snapshot=last)
    res = rubblebridge.backend("solver", "reference", **opts).run(setup, gravity, ctx)
    return res, snaps


@pytest.mark.parametrize("integrator", ["leapfrog", "rk2"])
def test_impact_conserves_momentum_and_energy(tmp_path, integrator):
    setup = small_impact()
    res, snaps = run(setup, tmp=tmp_path, t_end=1.2e-3, n_snapshots=3, integrator=integrator)
    ts = res.timeseries
    p = np.array([ts[f"momentum_{c}_kg_m_s"] for c in "xyz"]).T
    assert np.abs(p - p[0]).max() <= 1e-12 * np.linalg.norm(p[0])
    e = ts["e_tot_J"]
    assert abs(e[-1] - e[0]) <= 1e-2 * e[0]
    assert ts["e_int_J"][-1] > 0.05 * e[0]          # the impact did heat the target
    assert snaps[-1].damage.max() == 1.0            # and damaged it (Collins + Ivanov)
    assert (snaps[-1].plastic_strain > 0).any()
    assert len(snaps) == 4 and snaps[0].step == 0
    assert set(ts) >= {"time_s", "mass_kg", "momentum_x_kg_m_s", "e_kin_J", "e_int_J", "e_grav_J", "e_tot_J"}
    assert res.summary["particle_steps_per_s"] > 0


def test_eroded_particles_leave_the_interactions(tmp_path):
    setup = small_impact(speed=8000.0)
    res, snaps = run(setup, tmp=tmp_path, t_end=1.5e-3, n_snapshots=6)
    a, b = snaps[-2], snaps[-1]
    both = a.eroded & b.eroded
    assert both.any()
    # no forces: eroded particles move ballistically (no gravity here)
    np.testing.assert_array_equal(a.velocity[both], b.velocity[both])
    np.testing.assert_allclose(b.position[both], a.position[both] + (b.time - a.time) * a.velocity[both],
                               rtol=0, atol=1e-9)


class NaNGravity(GravityBackend):
    """A broken gravity backend: NaN for one particle from the third call on."""

    name = "nan-test"
    Options = GravityOptions

    def __init__(self, particle, after=3, value=np.nan):
        super().__init__(GravityOptions(t_ramp=0.0))
        self.calls, self.particle, self.after, self.value = 0, particle, after, value

    def compute(self, x, m):
        self.calls += 1
        acc = np.zeros_like(x)
        if self.calls > self.after:
            acc[self.particle] = self.value
        return acc, np.zeros(len(m))


def test_nan_raises_solver_error_naming_step_and_particle(tmp_path):
    setup = small_impact()
    snaps = []
    with pytest.raises(SolverError, match="particle 17") as err:
        run(setup, NaNGravity(17), tmp=tmp_path, sink=snaps.append, t_end=1e-3, n_snapshots=2)
    assert err.value.particle == 17 and err.value.step >= 1
    assert len(snaps) == 1 and snaps[0].step == 0  # the last good snapshot was written


def test_energy_blowup_raises(tmp_path):
    setup = small_impact()
    with pytest.raises(SolverError, match="energy blow-up") as err:
        run(setup, NaNGravity(5, after=2, value=1e12), tmp=tmp_path, t_end=1e-3, n_snapshots=2)
    assert err.value.particle == 5 and err.value.step is not None


def test_resume_continues_to_the_same_answer(tmp_path):
    setup = small_impact()
    opts = dict(t_end=8e-4, n_snapshots=4)
    full, snaps_full = run(setup, tmp=tmp_path / "a", **opts)

    archive = []

    def crashing_sink(s):
        if len(archive) == 3:
            raise KeyboardInterrupt  # killed while writing the 4th snapshot
        archive.append(s)

    with pytest.raises(KeyboardInterrupt):
        run(setup, tmp=tmp_path / "b", sink=crashing_sink, **opts)
    res, snaps = run(setup, tmp=tmp_path / "b", resume=True, last=archive[-1], **opts)
    assert snaps[0].step > archive[-1].step
    assert res.final.step == full.final.step
    scale = np.abs(full.final.position).max()
    np.testing.assert_allclose(res.final.position, full.final.position, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(res.final.velocity, full.final.velocity, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(res.final.plastic_strain, full.final.plastic_strain, rtol=1e-7, atol=1e-12)
    assert len(res.timeseries["time_s"]) == len(full.timeseries["time_s"])


def test_resume_without_checkpoint_is_a_clear_error(tmp_path):
    setup = small_impact()
    _, snaps = run(setup, tmp=tmp_path / "a", t_end=4e-4, n_snapshots=2, checkpoint_every=0)
    with pytest.raises(SolverError, match="no checkpoint"):
        run(setup, tmp=tmp_path / "a", resume=True, last=snaps[1], t_end=4e-4, n_snapshots=2)


def test_body_at_rest_stops_early(tmp_path):
    setup = make_setup(lattice_sphere(3.0, 1.0), 1.0, OLIVINE)
    res, snaps = run(setup, tmp=tmp_path, t_end=1.0, n_snapshots=5)
    assert res.summary["stop_reason"] == "at_rest" and res.n_steps <= 2
    assert snaps[-1].time < 1.0


def test_periodic_box_uniform_motion_is_exact(tmp_path):
    pos, _ = column(8, 1.0)
    vel = np.tile([120.0, -30.0, 7.0], (len(pos), 1))
    setup = make_setup(pos, 1.0, OLIVINE, velocity=vel, periodic=(True, True, True),
                       box=((0, 0, 0), (8.0, 6.0, 6.0)))
    res, snaps = run(setup, tmp=tmp_path, t_end=2e-3, n_snapshots=2)
    f = snaps[-1]
    np.testing.assert_allclose(f.velocity, vel, rtol=1e-12)
    np.testing.assert_allclose(f.density, OLIVINE.rho0, rtol=1e-12)
    assert np.all(f.position >= 0) and np.all(f.position < [8.0, 6.0, 6.0])  # wrapped into the box


def test_periodic_box_too_thin_is_refused(tmp_path):
    pos, _ = column(8, 1.0, width=3)
    setup = make_setup(pos, 1.0, OLIVINE, periodic=(False, True, True), box=((0, 0, 0), (8.0, 3.0, 3.0)))
    with pytest.raises(InputError, match="periodic length"):
        run(setup, tmp=tmp_path, t_end=1e-4)


def test_one_dimensional_piston_shock(tmp_path):
    """dimension = 1: piston at 1.5 km/s into hydro olivine; shock speed within 3 %."""
    mat = dataclasses.replace(OLIVINE, strength="hydro")
    n = 300
    pos = np.zeros((n, 3))
    pos[:, 0] = (np.arange(n) + 0.5) * 1.0
    fixed = np.arange(n) < 3
    up = 1500.0
    vel = np.zeros((n, 3))
    vel[fixed, 0] = up
    setup = dataclasses.replace(make_setup(pos, 1.0, mat, velocity=vel, fixed=fixed, h=1.0), dimension=1)
    # 1-D mass per particle: rho0 dx (kg/m^2 column); make_setup used rho0 dx^3 = same for dx = 1
    us = hugoniot.shock_speed(up, mat)
    res, snaps = run(setup, tmp=tmp_path, t_end=200.0 / us, n_snapshots=10)
    xs, ts = [], []
    for s in snaps[3:]:
        v = s.velocity[:, 0]
        k = np.flatnonzero(v >= up / 2).max()
        xs.append(s.position[k, 0] + (v[k] - up / 2) / (v[k] - v[k + 1]) * (s.position[k + 1, 0] - s.position[k, 0]))
        ts.append(s.time)
    assert np.polyfit(ts, xs, 1)[0] == pytest.approx(us, rel=0.03)
    assert np.all(snaps[-1].velocity[fixed, 0] == up)
    ts = res.timeseries  # the piston's work is booked in e_ext_J: e_tot - e_ext is conserved
    cons = ts["e_tot_J"] - ts["e_ext_J"]
    assert ts["e_ext_J"][-1] > 0.5 * ts["e_tot_J"][-1]
    assert abs(cons[-1] - cons[0]) <= 1e-2 * ts["e_tot_J"][-1]
    assert np.all(snaps[-1].position[:, 1:] == 0)
    behind = slice(10, int(0.6 * np.flatnonzero(snaps[-1].velocity[:, 0] >= up / 2).max()))
    assert snaps[-1].pressure[behind].mean() == pytest.approx(hugoniot.shock_pressure(up, mat), rel=0.05)


def test_gravity_needs_open_3d_domain(tmp_path):
    pos, _ = column(8, 1.0)
    setup = make_setup(pos, 1.0, OLIVINE, periodic=(True, True, True), box=((0, 0, 0), (8.0, 6.0, 6.0)))
    with pytest.raises(InputError, match="self-gravity"):
        run(setup, rubblebridge.backend("gravity", "direct"), tmp=tmp_path, t_end=1e-4)


def test_bad_options_are_refused():
    with pytest.raises(InputError, match="integrator"):
        rubblebridge.backend("solver", "reference", integrator="euler")
    with pytest.raises(InputError, match="alpha"):
        rubblebridge.backend("solver", "reference", alpha=-1.0)


def _last_checkpoint(tmp):
    files = sorted(Path(tmp).glob("reference-checkpoint-*.npz"))
    return dict(np.load(files[-1]))


@pytest.mark.parametrize("model", ["collins", "linear-plastic"])
def test_deviatoric_stress_stays_on_or_inside_the_yield_surface(tmp_path, model):
    from rubblebridge.physics import eos, strength

    mat = dataclasses.replace(OLIVINE, strength=model, yield_stress=50e6)
    setup = small_impact(speed=3000.0, mat=mat)
    run(setup, tmp=tmp_path, t_end=8e-4, n_snapshots=2)
    z = _last_checkpoint(tmp_path)
    S, rho, e, D = z["state_S"], z["state_rho"], z["state_e"], z["state_D"]
    p = eos.pressure(rho, e, mat)
    if model == "collins":
        p = np.where(D >= 1, np.maximum(p, 0), p)
    y = strength.yield_stress(p, D, mat)
    seq = strength.von_mises(S)
    assert seq.max() > 0.5 * y.min()          # stresses did build up
    assert np.all(seq <= y * (1 + 1e-9) + 1e-6)
    np.testing.assert_allclose(np.trace(S, axis1=1, axis2=2), 0, atol=1e-6 * seq.max())  # deviatoric
    np.testing.assert_allclose(S, np.swapaxes(S, 1, 2), atol=1e-9 * seq.max())          # symmetric


def test_fully_damaged_material_carries_no_tension(tmp_path):
    from rubblebridge_reference._solver import ReferenceRun

    setup = make_setup(lattice_sphere(2.0, 1.0), 1.0, OLIVINE)
    ctx = StageContext(workdir=tmp_path, progress=False)
    rr = ReferenceRun(setup, None, ctx, rubblebridge.backend("solver", "reference").options)
    st = rr.initial_state()
    st.rho[:] = 0.99 * OLIVINE.rho0                # expanded: tension in intact material
    st.D[:3] = 1.0
    p = rr.pressure(st)
    assert np.all(p[:3] == 0.0) and np.all(p[3:] < 0)


def test_damping_time_removes_kinetic_energy_and_books_it(tmp_path):
    pos, _ = column(8, 1.0)
    vel = np.tile([50.0, 0.0, 0.0], (len(pos), 1))
    setup = make_setup(pos, 1.0, OLIVINE, velocity=vel, periodic=(True, True, True),
                       box=((0, 0, 0), (8.0, 6.0, 6.0)))
    tau = 5e-4
    res, snaps = run(setup, tmp=tmp_path, t_end=1e-3, n_snapshots=2, damping_time=tau)
    # leapfrog with dt/tau ~ 0.07: exp(-t/tau) to ~1 %
    assert snaps[-1].velocity[:, 0].mean() == pytest.approx(50.0 * np.exp(-2.0), rel=0.02)
    ts = res.timeseries
    np.testing.assert_allclose(ts["e_tot_J"] - ts["e_ext_J"], ts["e_tot_J"][0], rtol=1e-4)
