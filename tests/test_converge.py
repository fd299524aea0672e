"""solver.stop_when_converged: the host's convergence check stops every solver backend once the
outcome (damaged mass, largest remnant, fragment set) is unchanged over the window."""

from __future__ import annotations

import logging

import numpy as np
import pytest

import rubblebridge
import rubblebridge.plugins
from rubblebridge.analysis.converge import ConvergenceMonitor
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
    b = setup.body
    return Snapshot(step=int(t * 1e6), time=t, position=b.position if position is None else position,
                    velocity=b.velocity, density=b.density, energy=b.energy, damage=damage)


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
