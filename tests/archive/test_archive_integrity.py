"""Damaged archives: one test per kind of damage. Each gives a clear error (exit 1, naming the
object) or a recomputation, never exit 0 with a wrong number.

One tiny run (reference solver, seeded, so a recomputation gives the same numbers bit for bit)
is made once; every test damages its own copy (a finished archive is one file).
"""

import logging
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from rubblebridge import cli
from rubblebridge.archive import Archive
from rubblebridge.errors import ArchiveError
from rubblebridge.run import Run

TINY = Path(__file__).resolve().parents[1] / "data" / "tiny.toml"


@pytest.fixture(scope="module")
def original(tmp_path_factory):
    out = tmp_path_factory.mktemp("integrity") / "tiny.h5md"
    summaries = Run.from_toml(TINY, output=out, progress=False).execute()
    return out, summaries


@pytest.fixture
def copy(original, tmp_path):
    out = tmp_path / "copy.h5md"
    shutil.copy(original[0], out)
    return out


def _cli(capsys, *argv):
    code = cli.main(list(argv))
    o = capsys.readouterr()
    return code, o.out, o.err


def _rerun(path, caplog):
    with caplog.at_level(logging.INFO, logger="rubblebridge"):
        return Run.from_toml(TINY, output=path, progress=False).execute()


def test_sound_archive_verifies(original, capsys):
    code, out, err = _cli(capsys, "info", "--check", str(original[0]))
    assert code == 0, err
    assert "ok: trajectory (3 snapshots)" in out and "archive verified" in out


def test_flipped_byte_in_a_summary_attribute(original, copy, capsys):
    m_lr = original[1]["analysis"]["m_lr_fraction"]
    raw = bytearray(copy.read_bytes())
    needle = np.float64(m_lr).tobytes()
    hits = [i for i in range(len(raw) - 7) if raw[i:i + 8] == needle]
    assert hits  # the value is stored as a little-endian float64 attribute
    for i in hits:
        raw[i + 6] ^= 0x10  # a high mantissa byte: M_lr changes by ~1e-2 relative
    copy.write_bytes(bytes(raw))
    with h5py.File(copy, "r") as f:  # the damage is real: read raw, the number is wrong
        flipped = float(f["stages/analysis/summary"].attrs["m_lr_fraction"])
    assert abs(flipped - m_lr) > 1e-4 * m_lr
    for argv in (("info", str(copy)), ("info", "--json", str(copy))):
        code, out, err = _cli(capsys, *argv)
        assert code == 1, (out, err)
        assert "/stages/analysis" in err and "checksum" in err
        assert f"{flipped:.4g}" not in out and repr(flipped) not in out


def test_doubled_positions(original, copy, capsys, caplog):
    with h5py.File(copy, "r+") as f:  # written through HDF5: its own Fletcher32 is rewritten, ours is not
        d = f["particles/trajectory/position/value"]
        d[-1] = 2.0 * d[-1]
    code, out, err = _cli(capsys, "analyse", "--no-figures", str(copy))
    assert code == 1, (out, err)
    assert "/particles/trajectory/position/value row 2" in err and "checksum" in err
    code, out, err = _cli(capsys, "info", "--check", str(copy))
    assert code == 1 and "position/value row" in err
    # run: the impact stage is damaged, so it is recomputed (not "up to date"), and the analysis with it
    s = _rerun(copy, caplog)
    assert "damaged" in caplog.text and "stage impact: up to date" not in caplog.text
    assert s["analysis"]["m_lr_fraction"] == original[1]["analysis"]["m_lr_fraction"]
    assert s["impact"]["wall_time_s"] != original[1]["impact"]["wall_time_s"]  # recomputed
    assert s["fill"]["wall_time_s"] == original[1]["fill"]["wall_time_s"]      # kept


def test_dropped_last_snapshot(original, copy, capsys, caplog):
    with h5py.File(copy, "r+") as f:
        p = f["particles/trajectory"]
        for name in p:
            if isinstance(p[name], h5py.Group) and "value" in p[name]:
                for k in ("step", "time", "value"):
                    p[name][k].resize(p[name][k].shape[0] - 1, axis=0)
    assert Archive(copy).n_snapshots() == 2
    with pytest.raises(ArchiveError, match="holds 2 snapshots, the impact stage committed 3"):
        Archive(copy).snapshot(-1)
    code, out, err = _cli(capsys, "analyse", "--no-figures", str(copy))
    assert code == 1 and "committed 3" in err, (out, err)
    s = _rerun(copy, caplog)
    assert Archive(copy).n_snapshots() == 3
    assert s["impact"]["t_end_s"] == original[1]["impact"]["t_end_s"]
    assert s["analysis"]["m_lr_fraction"] == original[1]["analysis"]["m_lr_fraction"]


def test_particles_deleted(original, copy, capsys, caplog):
    with h5py.File(copy, "r+") as f:
        del f["particles"]
    assert "/particles/trajectory is missing" in Archive(copy).stage_problem("impact")
    assert Archive(copy).stage_status("impact")[0] is False
    code, out, err = _cli(capsys, "info", "--check", str(copy))
    assert code == 1 and "/particles/trajectory is missing" in err
    s = _rerun(copy, caplog)
    assert "stage impact: up to date" not in caplog.text and "stage analysis: up to date" not in caplog.text
    assert Archive(copy).n_snapshots() == 3
    assert s["analysis"]["m_lr_fraction"] == original[1]["analysis"]["m_lr_fraction"]


def test_extra_group_under_stages(original, copy, capsys, caplog):
    with h5py.File(copy, "r+") as f:
        g = f["stages"].create_group("bogus")
        g.create_dataset("x", data=np.arange(3))
    with caplog.at_level(logging.WARNING, logger="rubblebridge"):
        code, out, err = _cli(capsys, "info", str(copy))
    assert code == 0, err
    assert "ignoring unknown group(s) under /stages: bogus" in caplog.text
    assert f"m_lr_fraction = {original[1]['analysis']['m_lr_fraction']:.4g}" in out
    s = _rerun(copy, caplog)
    assert "stage analysis: up to date" in caplog.text
    assert s["analysis"]["wall_time_s"] == original[1]["analysis"]["wall_time_s"]  # nothing recomputed


def test_missing_dataset_and_stage_without_output(original, copy, capsys, caplog):
    with h5py.File(copy, "r+") as f:
        del f["stages/fill/output/position"]
    code, out, err = _cli(capsys, "info", "--check", str(copy))
    assert code == 1 and "/stages/fill/output/position is missing" in err
    s = _rerun(copy, caplog)
    assert "stage fill: the archive's copy is damaged" in caplog.text
    assert s["fill"]["n_particles"] == original[1]["fill"]["n_particles"]
    assert s["excise"]["wall_time_s"] == original[1]["excise"]["wall_time_s"]
    with h5py.File(copy, "r+") as f:  # a stage marked complete whose output is gone
        del f["stages/excise/output"]
    assert "/stages/excise/output is missing" in Archive(copy).stage_problem("excise")
    assert Archive(copy).stage_status("excise") == (False, Archive(copy).stage_status("excise", check=False)[1])
    with pytest.raises(ArchiveError, match="excise"):
        Archive(copy).read_stage("excise")


@pytest.mark.parametrize("fraction", [0.02, 0.5, 0.98])
def test_truncated_archive_is_exit_1(original, copy, capsys, fraction):
    size = copy.stat().st_size
    with open(copy, "rb+") as fh:
        fh.truncate(int(size * fraction))
    for argv in (("info", str(copy)), ("info", "--check", str(copy)), ("analyse", "--no-figures", str(copy))):
        code, out, err = _cli(capsys, *argv)
        assert code == 1, (argv, out, err)
        assert "truncated" in err or "damaged" in err
        assert "Traceback" not in err


def test_not_an_hdf5_file_is_bad_input(tmp_path, capsys):
    txt = tmp_path / "notes.h5md"
    txt.write_text("not an archive\n")
    code, out, err = _cli(capsys, "info", str(txt))
    assert code == 2 and "not an HDF5 file" in err


def test_damaged_live_snapshot_file(tmp_path):
    """A live (unfinished) trajectory: a flipped byte in a snapshot file is caught on read."""
    from rubblebridge.model import Body, Snapshot

    rng = np.random.default_rng(1)
    b = Body.from_arrays(rng.uniform(-5, 5, (50, 3)), 1.0, 1.0, 1000.0, spacing=1.0)
    a = Archive(tmp_path / "live.h5md")
    for k in range(3):
        s = Snapshot(step=k, time=0.1 * k, position=b.position + k, velocity=b.velocity, density=b.density,
                     energy=b.energy, damage=b.damage)
        a.start_trajectory(b, s) if k == 0 else a.append_snapshot(s)
    f1 = a.snapshot_dir / "s1.h5"
    raw = bytearray(f1.read_bytes())
    needle = np.float64(b.position[7, 1] * 1e9 + 1e9).tobytes()  # position stored in nm
    i = bytes(raw).index(needle)
    raw[i + 5] ^= 0x01
    f1.write_bytes(bytes(raw))
    a.snapshot(0), a.snapshot(2)  # the others are fine
    with pytest.raises(ArchiveError, match="s1.h5"):
        a.snapshot(1)
    with pytest.raises(ArchiveError, match="s1.h5"):
        a.verify()


def test_from_over_a_damaged_stage_is_exit_1(original, copy, capsys):
    with h5py.File(copy, "r+") as f:
        del f["stages/excise/output"]
    with pytest.raises(ArchiveError, match="stage 'excise' is damaged"):
        Run.from_toml(TINY, output=copy, progress=False).execute(from_stage="impact")
    code, out, err = _cli(capsys, "run", str(TINY), "-o", str(copy), "--from", "impact", "--no-progress")
    assert code == 1 and "run without --from to recompute it" in err


def test_flipped_provenance_is_rewritten_by_run(original, copy, caplog):
    text = TINY.read_text()
    with h5py.File(copy, "r+") as f:  # the stored run file changed outside rubblebridge
        f.attrs["run_file"] = text.replace("seed = 7", "seed = 8")
    with pytest.raises(ArchiveError, match="attribute checksum mismatch"):
        Archive(copy).provenance()
    s = _rerun(copy, caplog)
    assert "writing the provenance again" in caplog.text
    assert Archive(copy).provenance()["run_file"] == text
    assert s["analysis"]["wall_time_s"] == original[1]["analysis"]["wall_time_s"]  # the stages were sound


def test_reference_run_interrupted_in_impact_keeps_observables_and_wall_time(original, copy, monkeypatch):
    """Interrupted while the impact stage writes its last snapshot, then run again: every
    observables row is kept, the counters and wall time count the whole stage, and the work
    folder (there after the interruption) is gone after success."""
    out, full = copy, original[1]
    obs_full = Archive(original[0]).timeseries()
    assert not original[0].with_suffix(".work").exists()  # removed after success
    real = Archive.append_snapshot
    calls = {"n": 0}

    def append(self, snap, carry=None):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(self, snap, carry=carry)

    monkeypatch.setattr(Archive, "append_snapshot", append)
    with pytest.raises(KeyboardInterrupt):
        Run.from_toml(TINY, output=out, progress=False).execute(from_stage="impact")
    monkeypatch.setattr(Archive, "append_snapshot", real)
    a = Archive(out)
    assert a.n_snapshots() == 2 and not a.stage_status("impact")[0]
    carried = a.snapshot_carry(-1)["wall_time_s"]
    assert carried > 0
    assert (out.with_suffix(".work") / "impact").is_dir()  # the checkpoints it resumes from
    resumed = Run.from_toml(TINY, output=out, progress=False).execute()
    obs = Archive(out).timeseries()
    assert set(obs) == set(obs_full)
    np.testing.assert_array_equal(obs["time_s"], obs_full["time_s"])  # every row, before and after the resume
    for k in obs_full:
        np.testing.assert_allclose(obs[k], obs_full[k], rtol=1e-9, atol=1e-12 * np.abs(obs_full[k]).max(), err_msg=k)
    assert resumed["impact"]["wall_time_s"] > carried  # the interrupted part is counted
    assert resumed["impact"]["n_steps"] == full["impact"]["n_steps"]
    assert resumed["impact"]["n_neighbour_builds"] == full["impact"]["n_neighbour_builds"]
    assert Archive(out).n_snapshots() == 3
    assert not out.with_suffix(".work").exists()


def test_damaged_middle_snapshot_is_recomputed_by_run(original, copy, caplog):
    """Only an earlier snapshot changed (not the one the analysis reads): run still checks every
    row of the trajectory, so the impact stage is not "up to date"."""
    with h5py.File(copy, "r+") as f:
        d = f["particles/trajectory/velocity/value"]
        d[1] = 1.001 * d[1]
    assert "velocity/value row 1" in Archive(copy).stage_problem("impact")
    Archive(copy).snapshot(-1)  # the last one is intact
    s = _rerun(copy, caplog)
    assert "stage impact: up to date" not in caplog.text
    assert s["analysis"]["m_lr_fraction"] == original[1]["analysis"]["m_lr_fraction"]
    assert Archive(copy).stage_problem("impact") is None


def test_killed_between_snapshot_and_checkpoint_resumes_one_snapshot_back(original, copy, monkeypatch, caplog):
    """The archive holds a snapshot the solver has no checkpoint of (killed in between): the
    resume steps back to the snapshot before and gives the uninterrupted answer."""
    from rubblebridge_reference import _solver

    real = _solver.ReferenceRun.checkpoint
    calls = {"n": 0}

    def checkpoint(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3:  # step 0, snapshot 1, then the last snapshot (already in the archive)
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(_solver.ReferenceRun, "checkpoint", checkpoint)
    with pytest.raises(KeyboardInterrupt):
        Run.from_toml(TINY, output=copy, progress=False).execute(from_stage="impact")
    monkeypatch.setattr(_solver.ReferenceRun, "checkpoint", real)
    assert Archive(copy).n_snapshots() == 3 and not Archive(copy).stage_status("impact")[0]
    s = _rerun(copy, caplog)
    assert "resuming from the one before" in caplog.text
    for stage, key in (("analysis", "m_lr_fraction"), ("analysis", "n_fragments"), ("impact", "n_steps"),
                       ("impact", "energy_drift_rel")):
        assert s[stage][key] == original[1][stage][key], key
    np.testing.assert_array_equal(Archive(copy).timeseries()["e_tot_J"], Archive(original[0]).timeseries()["e_tot_J"])


@pytest.mark.parametrize("tamper, says", [
    (lambda f: f.__delitem__("stages"), "stage group(s) /stages/pebbles, /stages/aggregate"),
    (lambda f: f["stages"].__delitem__("excise"), "stage group(s) /stages/excise deleted"),
    (lambda f: f["stages"].__delitem__("analysis"), "stage group(s) /stages/analysis deleted"),
    (lambda f: f["stages"].create_group("reaccumulate"), "stage group(s) /stages/reaccumulate added"),
])
def test_deleted_or_added_stage_groups_are_detected_and_recomputed(original, copy, capsys, caplog, tamper, says):
    with h5py.File(copy, "r+") as f:   # h5py leaves every remaining checksum intact
        tamper(f)
    code, out, err = _cli(capsys, "info", "--check", str(copy))
    assert code == 1 and says in err and "archive verified" not in out, err
    s = _rerun(copy, caplog)
    gone = [st for st in ("pebbles", "aggregate", "excise", "analysis") if st in says]
    for st in gone:
        assert f"stage {st}: running" in caplog.text, st
    assert s["analysis"]["m_lr_fraction"] == original[1]["analysis"]["m_lr_fraction"]
    code, out, err = _cli(capsys, "info", "--check", str(copy))
    assert code == 0 and "archive verified" in out, err   # the run rewrote the record


def test_structure_check_fails_on_a_changed_record(original, copy, capsys):
    """The record itself is covered by the root checksum: editing it is a checksum mismatch."""
    with h5py.File(copy, "r+") as f:
        f.attrs["__stages__"] = '["pebbles"]'
    code, out, err = _cli(capsys, "info", "--check", str(copy))
    assert code == 1 and "checksum mismatch" in err
