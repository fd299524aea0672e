"""solver.stop_when_converged: the host's convergence check stops every solver backend once the
outcome (damaged mass, largest remnant, fragment set) is unchanged over the window."""

from __future__ import annotations

import logging

import numpy as np
import pytest

import rubblebridge
import rubblebridge.plugins
from rubblebridge.analysis.converge import LEGACY, ConvergenceMonitor, rigid_residual_speed
from rubblebridge.backends import StageContext
from rubblebridge.model import OLIVINE, Snapshot
from rubblebridge.verify import problems as P

ENGINES = ["reference", "lammps-rubble", "lammps-smd", "lammps-peri"]


def small_impact():
    xt = P.lattice_sphere(4.0, 1.0)
    xp = P.lattice_sphere(1.0, 1.0, (0.2, 0.0, 6.0))
    pos = np.vstack([xt, xp])
    vel = np.zeros_like(pos)
    vel[len(xt):, 2] = -3000.0
    bid = np.r_[np.zeros(len(xt)), np.ones(len(xp))].astype(np.int8)
    return P.make_setup(pos, 1.0, OLIVINE, velocity=vel, body_id=bid, h=1.0)


def snap(setup, t, damage, position=None):
    """A snapshot of the set-up's body at rest (the projectile stopped where it starts, in contact)."""
    b = setup.body
    return Snapshot(step=int(t * 1e6), time=t, position=b.position if position is None else position,
                    velocity=np.zeros_like(b.velocity), density=b.density, energy=b.energy, damage=damage)


def test_monitor_waits_for_a_steady_window_and_resets_on_change():
    setup = small_impact()
    mon = ConvergenceMonitor(setup, window_s=1.0, tol=0.01)
    d0 = np.zeros(setup.body.n)
    d1 = d0.copy()
    d1[:40] = 1.0      # 40 particles fail between t = 1 and t = 1.5
    assert mon(snap(setup, 0.0, d0)) is None
    assert mon(snap(setup, 0.5, d0)) is None
    assert mon(snap(setup, 1.5, d1)) is None      # changed inside the window
    assert mon(snap(setup, 2.0, d1)) is None      # steady only since 1.5
    assert mon(snap(setup, 2.5, d1)) == "converged"
    assert mon.converged_at_s == 1.5
    n = len(mon.history)
    mon(snap(setup, 2.5, d1))          # the same snapshot again (a resumed solver re-emits it)
    assert len(mon.history) == n
    # a fragment flying off changes the fragment set: no convergence across it
    mon2 = ConvergenceMonitor(setup, window_s=1.0, tol=0.01)
    x = setup.body.position.copy()
    far = x.copy()
    cut = x[:, 2] > 2.5
    assert cut.sum() >= 10
    far[cut, 2] += 5.0
    assert mon2(snap(setup, 0.0, d0, x)) is None
    assert mon2(snap(setup, 1.2, d0, far)) is None
    assert mon2.history[-1][3] == 2 and mon2.history[0][3] == 1


@pytest.mark.parametrize("engine", ENGINES)
def test_every_solver_stops_when_converged(tmp_path, engine):
    setup = small_impact()
    cross = 4.0 / OLIVINE.C1
    t_end = 60 * cross
    mon = ConvergenceMonitor.for_setup(setup, window_crossings=3.0, tol=0.01)
    cls = rubblebridge.plugins.get_registry().get("solver", engine)
    snaps: list = []
    ctx = StageContext(workdir=tmp_path / engine, seed=0, resume=False, progress=False,
                       log=logging.getLogger("t"), snapshot_sink=snaps.append, should_stop=mon)
    res = cls(cls.Options.from_mapping({"t_end": t_end, "n_snapshots": 60}, where="solver")).run(setup, None, ctx)
    assert res.summary.get("stop_reason") == "converged", res.summary
    assert snaps[-1].time < 0.5 * t_end
    assert mon.converged_at_s is not None and snaps[-1].time - mon.converged_at_s >= mon.window_s * (1 - 1e-9)


# --------------------------------------------------------------------------- slow splits
# Synthetic histories on the small impact's target (257 particles on a unit cubic lattice,
# radius 4; the plane z = 2 holds 37 of them, the cap above it 22). Monitor window 1 (s in
# these units), so the rule as it was (LEGACY) decides on two snapshots 1 apart.

T_SPLIT = 12.0


def plane_and_cap(setup):
    z = setup.body.position[:, 2]
    tgt = setup.body.body_id == 0
    return tgt & (z == 2.0), tgt & (z > 2.5)


def creeping_history(setup, t_split=T_SPLIT, dt=0.5, t_last=30.0):
    """Damage on the plane z = 2 grows steadily, D = t / t_split, and severs it at t_split: the
    cap comes off (M_lr 1 -> 0.77, a second resolved fragment). Before that the damaged mass
    (D >= 1), M_lr and the fragment count do not move at all: only the damage field creeps."""
    plane, _ = plane_and_cap(setup)
    out = []
    for t in np.arange(0.0, t_last + dt / 2, dt):
        d = np.zeros(setup.body.n)
        d[plane] = min(1.0, t / t_split)
        out.append(snap(setup, float(t), d))
    return out


def frozen_history(setup, dt=0.5, t_last=30.0):
    """The same body with the damage of the creeping one at t = 6 (D = 0.5 on the plane), frozen."""
    plane, _ = plane_and_cap(setup)
    d = np.zeros(setup.body.n)
    d[plane] = 0.5
    return [snap(setup, float(t), d) for t in np.arange(0.0, t_last + dt / 2, dt)]


def drifting_history(setup, speed=0.1, dt=0.5, t_last=30.0):
    """No damage at all; the cap drifts off along z at ``speed``: its contacts with the plane
    below (length 1) pass the link length 1.2 at t = 0.2 / speed (2 at 0.1)."""
    _, cap = plane_and_cap(setup)
    b = setup.body
    out = []
    for t in np.arange(0.0, t_last + dt / 2, dt):
        x = b.position.copy()
        x[cap, 2] += speed * t
        v = np.zeros_like(x)
        v[cap, 2] = speed
        out.append(Snapshot(step=int(t * 1e6), time=float(t), position=x, velocity=v, density=b.density,
                            energy=b.energy, damage=np.zeros(b.n)))
    return out


def first_stop(mon, snaps):
    for s in snaps:
        if mon(s) is not None:
            return float(s.time)
    return None


def test_old_rule_stops_early_on_creeping_damage():
    """The rule as it was sees nothing happen before the split and stops after one window."""
    setup = small_impact()
    snaps = creeping_history(setup)
    old = ConvergenceMonitor(setup, window_s=1.0, tol=0.01, **LEGACY)
    t_stop = first_stop(old, snaps)
    assert t_stop is not None and t_stop < T_SPLIT
    assert old.history[-1][2] > 1.0           # M_lr at its stop: the whole target (and the projectile on it)
    final = ConvergenceMonitor(setup, window_s=1.0).measure(snaps[-1])
    assert final[2] == 2 and final[1] < 0.8   # the outcome it missed


def test_rule_waits_for_frozen_damage_and_the_split():
    setup = small_impact()
    snaps = creeping_history(setup)
    mon = ConvergenceMonitor(setup, window_s=1.0, tol=0.01)
    t_stop = first_stop(mon, snaps)
    assert t_stop is not None and t_stop > T_SPLIT, t_stop
    # blocked by the creep alone before the split, by the changed outcome just after it
    blocked = {}
    probe = ConvergenceMonitor(setup, window_s=1.0, tol=0.01)
    for s in snaps:
        probe(s)
        blocked[float(s.time)] = probe.last_check["blocked_by"]
    assert blocked[6.0] == "damage_growth" and blocked[T_SPLIT - 0.5] == "damage_growth"
    assert "m_lr" in blocked[T_SPLIT + 0.5] and "fragments" in blocked[T_SPLIT + 0.5]
    # it stops one window (max(1, t/4)) after the split, on the final outcome
    assert t_stop == pytest.approx(16.0)
    assert mon.converged_at_s == pytest.approx(T_SPLIT)
    assert mon.history[-1][2] == pytest.approx(mon.measure(snaps[-1])[1]) and mon.history[-1][3] == 2
    s = mon.summary()
    assert s["converged_since_s"] == pytest.approx(T_SPLIT) and s["converge_window_used_s"] == pytest.approx(4.0)
    assert s["converge_damage_growth_fraction"] == 0.0 and s["converge_blocked_by"] == ""


def test_rule_stops_on_a_frozen_history():
    setup = small_impact()
    mon = ConvergenceMonitor(setup, window_s=1.0, tol=0.01)
    assert first_stop(mon, frozen_history(setup)) == pytest.approx(1.0)
    assert mon.converged_at_s == 0.0


def test_rule_waits_for_a_drifting_piece():
    """Damage frozen, outcome unchanged until the cap's contacts break at t = 2: the old rule
    stops at 1, the rigid-remnant criterion sees the cap (8.6 % of the remnant) drift at 0.1:
    it would open the slack 0.2 by 5 t."""
    setup = small_impact()
    snaps = drifting_history(setup)
    old = ConvergenceMonitor(setup, window_s=1.0, tol=0.01, **LEGACY)
    assert first_stop(old, snaps) == pytest.approx(1.0)
    mon = ConvergenceMonitor(setup, window_s=1.0, tol=0.01)
    t_stop = first_stop(mon, snaps)
    assert t_stop is not None and t_stop > 2.0
    assert mon.history[-1][3] == 2 and mon.history[-1][2] < 0.95
    probe = ConvergenceMonitor(setup, window_s=1.0, tol=0.01)
    for s in snaps[:3]:
        probe(s)
    assert probe.last_check["blocked_by"] == "remnant_motion"
    assert probe.last_check["internal_speed_m_s"] == pytest.approx(0.1, rel=0.15)
    # the rms speed of the same remnant is 0.1 sqrt(f (1 - f)) ~ 0.028 (f = 22/257): it would
    # not have seen the cap (0.028 x 4 x 1 < 0.2)
    x, v = snaps[2].position, snaps[2].velocity
    tgt = setup.body.body_id == 0
    assert rigid_residual_speed(x[tgt], v[tgt], setup.body.mass[tgt]) < 0.05


def test_rigid_residual_speed_ignores_rigid_motion():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 3))
    m = rng.uniform(1, 2, 200)
    omega, vc = np.array([0.3, -1.0, 2.0]), np.array([5.0, 0.0, -1.0])
    v = vc + np.cross(omega, x - (m[:, None] * x).sum(0) / m.sum())
    assert rigid_residual_speed(x, v, m) < 1e-9 and rigid_residual_speed(x, v, m, quantile=0.99) < 1e-9
    v2 = v.copy()
    v2[:10] += [0.0, 0.0, 1.0]           # a few particles moving on their own
    assert rigid_residual_speed(x, v2, m, quantile=0.99) > 0.5
    assert rigid_residual_speed(x[:1], v[:1], m[:1]) == 0.0


def test_options_reach_the_monitor():
    from rubblebridge.backends import SolverOptions
    from rubblebridge.pipeline.impact import convergence_monitor

    setup = small_impact()
    o = SolverOptions.from_mapping({"stop_when_converged": True, "converge_window": 3.0,
                                    "converge_window_fraction": 0.5, "converge_damage_tol": 0.0,
                                    "converge_horizon": 1.0}, where="solver")
    mon = convergence_monitor(setup, o)
    assert mon.damage_tol is None and mon.horizon is None and mon.window_fraction == 0.5
    assert mon.window_s == pytest.approx(3.0 * 4.0 / OLIVINE.C1, rel=0.1)
    mon = convergence_monitor(setup, SolverOptions.from_mapping({"stop_when_converged": True}, where="solver"))
    assert (mon.damage_step, mon.damage_tol, mon.window_fraction, mon.horizon) == (1e-3, 1e-3, 0.25, 5.0)
    assert mon.slack_m == pytest.approx(0.2)
    assert convergence_monitor(setup, SolverOptions()) is None


def test_real_engine_split_after_the_old_stop(tmp_path):
    """lammps-rubble, a 932-particle olivine sphere (radius 6 dx) hit at 400 m/s, 40 crossings:
    the damage keeps creeping after the first quiet window and the remnant splits later (measured:
    quiet at 13-15 crossings, M_lr 0.448; split at 18, 0.376 and 3 resolved fragments; the same
    at 370 and 430 m/s). The old rule stops in the quiet window; the new one not before the split."""
    r = 6.0
    xt = P.lattice_sphere(r, 1.0)
    xp = P.lattice_sphere(1.0, 1.0, (0.2, 0.0, r + 2.0))
    pos = np.vstack([xt, xp])
    vel = np.zeros_like(pos)
    vel[len(xt):, 2] = -400.0
    bid = np.r_[np.zeros(len(xt)), np.ones(len(xp))].astype(np.int8)
    setup = P.make_setup(pos, 1.0, OLIVINE, velocity=vel, body_id=bid, h=1.0)
    cross = r / OLIVINE.C1
    cls = rubblebridge.plugins.get_registry().get("solver", "lammps-rubble")
    snaps: list = []
    ctx = StageContext(workdir=tmp_path, seed=0, resume=False, progress=False, log=logging.getLogger("t"),
                       snapshot_sink=snaps.append)
    cls(cls.Options.from_mapping({"t_end": 40 * cross, "n_snapshots": 40}, where="solver")).run(setup, None, ctx)
    old = ConvergenceMonitor.for_setup(setup, 2.0, 0.01, **LEGACY)
    t_old = first_stop(old, snaps[1:])
    new = ConvergenceMonitor.for_setup(setup, 2.0, 0.01)
    t_new = first_stop(new, snaps[1:])
    hist = np.array([h[:4] for h in new.history])
    assert t_old is not None
    m_old = hist[hist[:, 0] == t_old][0]
    later = hist[hist[:, 0] > t_old]
    assert later[:, 2].min() < 0.9 * m_old[2] and (later[:, 3] != m_old[3]).any()   # it split after
    # the last time the outcome changed (M_lr by > 1 % or the fragment count) in the record
    changed = [hist[k, 0] for k in range(1, len(hist))
               if abs(hist[k, 2] - hist[k - 1, 2]) > 0.01 * hist[k - 1, 2] or hist[k, 3] != hist[k - 1, 3]]
    assert t_new is None or t_new > max(changed), (t_new, changed)


def debris_history(setup, in_remnant: bool, dt=0.5, t_last=30.0):
    """The plane z = 2 failed (D = 1) from the start, so the cap above it is a detached fragment;
    damage creeps (D = t / 40, never reaching 1) either in the cap (debris grinding on) or in the
    particles just below the plane (inside the largest remnant)."""
    plane, cap = plane_and_cap(setup)
    z = setup.body.position[:, 2]
    below = (setup.body.body_id == 0) & (z == 1.0)
    creep = below if in_remnant else cap
    out = []
    for t in np.arange(0.0, t_last + dt / 2, dt):
        d = np.zeros(setup.body.n)
        d[plane] = 1.0
        d[creep] = t / 40.0
        out.append(snap(setup, float(t), d))
    return out


def test_damage_growth_counts_the_largest_remnant_only():
    """Damage growing in a detached fragment cannot move M_lr: the rule stops after one window;
    the same growth inside the largest remnant blocks it (the criterion can fail)."""
    setup = small_impact()
    mon = ConvergenceMonitor(setup, window_s=1.0, tol=0.01)
    assert first_stop(mon, debris_history(setup, in_remnant=False)) == pytest.approx(1.0)
    mon = ConvergenceMonitor(setup, window_s=1.0, tol=0.01)
    assert first_stop(mon, debris_history(setup, in_remnant=True)) is None
    assert "damage_growth" in mon.last_check["blocked_by"]


def necked_body():
    """Two 6 x 6 x 3 blocks of a cubic lattice (dx 1) joined by one particle: (2, 2, 3)."""
    a = np.array([(x, y, z) for x in range(6) for y in range(6) for z in range(3)], float)
    pos = np.vstack([a, a + [0, 0, 4], [[2.0, 2.0, 3.0]]])
    return P.make_setup(pos, 1.0, OLIVINE, body_id=np.zeros(len(pos), np.int8), h=1.0)


@pytest.mark.parametrize("neck_damage, neck_tol, stops", [
    (0.3, 0.01, False),    # a cracking particle holds half the body: wait
    (0.0, 0.01, True),     # an intact neck: no crack to grow
    (0.3, None, True),     # criterion off: the rule as before
    (0.3, 0.6, True),      # holds 49.8 % of the target, allowed up to 60 %
])
def test_rule_waits_while_a_damaged_particle_alone_holds_a_piece(neck_damage, neck_tol, stops):
    setup = necked_body()
    n = setup.body.n
    d = np.zeros(n)
    d[-1] = neck_damage
    mon = ConvergenceMonitor(setup, window_s=1.0, tol=0.01, neck_tol=neck_tol)
    snaps = [snap(setup, float(t), d) for t in np.arange(0.0, 10.25, 0.5)]
    t = first_stop(mon, snaps)
    assert (t is not None) == stops, mon.last_check
    if neck_tol is not None:
        assert mon.last_check["neck_fraction"] == pytest.approx(108 / n if neck_damage else 0.0)
    if not stops:
        assert mon.last_check["blocked_by"] == "thin_bridge"
