"""Continuity across a resume: observables keep every row and counters count the whole run
(lammps-smd); a copy of a live archive's main file alone. The reference pipeline's resume is
in test_archive_integrity.py (it shares that module's run)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

import rubblebridge
from rubblebridge.archive import Archive
from rubblebridge.backends import StageContext
from rubblebridge.testing import tiny_impact


class _Stop(KeyboardInterrupt):
    """Raised to interrupt a run at a chosen snapshot (as Ctrl-C would)."""


@pytest.mark.slow
def test_lammps_resume_continues_observables_and_gravity_counters(tmp_path):
    pytest.importorskip("lammps")
    setup = tiny_impact()
    grav = rubblebridge.backend("gravity", "direct", G=1e3, softening=0.01, t_ramp=0.0)
    opts = dict(t_end=1e-3, n_snapshots=4)

    def run(workdir, sink, resume=False, last=None):
        ctx = StageContext(workdir=workdir, progress=False, snapshot_sink=sink, resume=resume, last_snapshot=last)
        return rubblebridge.backend("solver", "lammps-smd", **opts).run(setup, grav, ctx)

    full = run(tmp_path / "full", lambda s: None)
    snaps = []

    def stop_at_third(s):
        if len(snaps) == 3:
            raise _Stop()
        snaps.append(s)

    with pytest.raises(_Stop):
        run(tmp_path / "cut", stop_at_third)
    res = run(tmp_path / "cut", snaps.append, resume=True, last=snaps[-1])
    ts, tf = res.timeseries, full.timeseries
    np.testing.assert_allclose(ts["time_s"], tf["time_s"], rtol=1e-12)  # rows before the resume kept
    assert len(ts["e_kin_J"]) == opts["n_snapshots"] + 1
    # killed after the last restart: the resume takes the last snapshot again, one row per step
    again = run(tmp_path / "cut", snaps.append, resume=True, last=snaps[-1])
    np.testing.assert_allclose(again.timeseries["time_s"], tf["time_s"], rtol=1e-12)
    # the restart re-runs its setup call ('run 0') once more: one gravity call more, no more
    assert res.summary["gravity_calls"] - full.summary["gravity_calls"] in (0, 1)
    assert full.summary["gravity_calls"] >= full.n_steps
    assert 0 < res.summary["gravity_share_of_run"] <= 1.0
    assert res.summary["wall_run_s"] > 0


def test_copy_of_a_live_archive_refuses_to_pretend(tmp_path):
    """A live trajectory lives beside the main file: a copy of the main file alone has no
    snapshots (it resumes from the start), never a wrong one."""
    from rubblebridge.model import Body, Snapshot

    b = Body.from_arrays(np.random.default_rng(0).uniform(-1, 1, (20, 3)), 1.0, 1.0, 1.0, spacing=1.0)
    a = Archive(tmp_path / "live.h5md")
    a.start_trajectory(b, Snapshot(step=0, time=0.0, position=b.position, velocity=b.velocity,
                                   density=b.density, energy=b.energy, damage=b.damage))
    (tmp_path / "elsewhere").mkdir()
    shutil.copy(a.path, tmp_path / "elsewhere" / "live.h5md")
    assert Archive(tmp_path / "elsewhere" / "live.h5md").n_snapshots() == 0
    assert a.n_snapshots() == 1
