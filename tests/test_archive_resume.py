"""Continuity across a resume: observables keep every row, counters count the whole run,
wall times include the interrupted part, and work folders go away after success."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import rubblebridge
from rubblebridge.archive import Archive
from rubblebridge.backends import StageContext
from rubblebridge.run import Run
from rubblebridge.testing import tiny_impact

TINY = Path(__file__).parent / "data" / "tiny.toml"


class _Stop(KeyboardInterrupt):
    """Raised to interrupt a run at a chosen snapshot (as Ctrl-C would)."""


def test_reference_run_interrupted_in_impact_keeps_observables_and_wall_time(tmp_path, monkeypatch):
    out = tmp_path / "r.h5md"
    full = Run.from_toml(TINY, output=out, progress=False).execute()
    obs_full = Archive(out).timeseries()
    assert not (tmp_path / "r.work").exists()  # removed after success
    # recompute the impact, interrupted when the last snapshot is about to be appended
    real = Archive.append_snapshot
    calls = {"n": 0}

    def append(self, snap, carry=None):
        calls["n"] += 1
        if calls["n"] == 2:
            raise _Stop()
        return real(self, snap, carry=carry)

    monkeypatch.setattr(Archive, "append_snapshot", append)
    with pytest.raises(_Stop):
        Run.from_toml(TINY, output=out, progress=False).execute(from_stage="impact")
    monkeypatch.setattr(Archive, "append_snapshot", real)
    a = Archive(out)
    assert a.n_snapshots() == 2 and not a.stage_status("impact")[0]
    carried = a.snapshot_carry(-1)["wall_time_s"]
    assert carried > 0
    assert (tmp_path / "r.work" / "impact").is_dir()  # the checkpoints it resumes from
    resumed = Run.from_toml(TINY, output=out, progress=False).execute()
    obs = Archive(out).timeseries()
    assert set(obs) == set(obs_full)
    np.testing.assert_array_equal(obs["time_s"], obs_full["time_s"])  # every row, before and after the resume
    for k in obs_full:
        np.testing.assert_allclose(obs[k], obs_full[k], rtol=1e-9, atol=1e-12 * np.abs(obs_full[k]).max(), err_msg=k)
    assert resumed["impact"]["wall_time_s"] > carried  # the killed part is counted
    assert resumed["impact"]["n_steps"] == full["impact"]["n_steps"]
    assert resumed["impact"]["n_neighbour_builds"] == full["impact"]["n_neighbour_builds"]
    assert resumed["impact"]["wall_s"] > 0
    assert Archive(out).n_snapshots() == 3
    assert not (tmp_path / "r.work").exists()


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
