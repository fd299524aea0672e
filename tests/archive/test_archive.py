"""Run archive: generic round trip, H5MD layout read by MDAnalysis and h5py, atomic writes."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest

from rubblebridge.archive import POSITION_SCALE, Archive
from rubblebridge.errors import ArchiveError
from rubblebridge.model import OLIVINE, Aggregate, Body, ImpactSetup, Material, Snapshot


def _body(n=40, seed=0):
    rng = np.random.default_rng(seed)
    return Body.from_arrays(rng.uniform(-50, 50, (n, 3)), 5.0, 1.0, 3000.0, spacing=1.0,
                            pebble_id=rng.integers(-1, 5, n), body_id=(np.arange(n) >= n - 5).astype(np.int8),
                            energy=rng.uniform(0, 1, n))


def _snap(body, step, t, shift=0.0):
    return Snapshot(step=step, time=t, position=body.position + shift, velocity=body.velocity + shift,
                    density=body.density, energy=body.energy, damage=np.full(body.n, 0.1 * step % 1),
                    eroded=np.zeros(body.n, bool))


def test_dataclass_round_trip(tmp_path):
    a = Archive(tmp_path / "r.h5md")
    b = _body()
    mat = Material(name="soft", Y_i0=9e6)
    setup = ImpactSetup(body=b, materials=(OLIVINE, mat), impact_point=[0, 0, 50], impact_velocity=[0, 0, -5e3],
                        target_mass=1.0, projectile_mass=2.0, q_J_per_kg=3.5, periodic=(True, False, False),
                        box=((0, 0, 0), (1, 2, 3)), fixed_velocity=np.arange(b.n) < 3)
    agg = Aggregate(position=np.ones((3, 3)), velocity=np.zeros((3, 3)), radius=np.ones(3), mass=np.ones(3),
                    density=3000.0, summary={"packing_fraction": 0.6, "note": "x"},
                    profiles={"shell_r_m": np.arange(4.0)})
    a.write_stage("impact", setup, {"q_J_per_kg": 3.5, "solver": "reference"}, "h1")
    a.write_stage("aggregate", agg, agg.summary, "h0")
    s2 = a.read_stage("impact")
    assert s2.materials == (OLIVINE, mat)
    assert s2.periodic == (True, False, False) and s2.box == ((0, 0, 0), (1, 2, 3))
    for k in Body.ARRAYS:
        np.testing.assert_array_equal(getattr(s2.body, k), getattr(b, k))
        assert getattr(s2.body, k).dtype == getattr(b, k).dtype
    np.testing.assert_array_equal(s2.fixed_velocity, setup.fixed_velocity)
    agg2 = a.read_stage("aggregate")
    assert agg2.summary == agg.summary
    np.testing.assert_array_equal(agg2.profiles["shell_r_m"], np.arange(4.0))
    assert a.summaries()["impact"] == {"q_J_per_kg": 3.5, "solver": "reference", "complete": True}
    assert a.stage_status("impact") == (True, "h1")
    assert a.stage_status("fill") == (False, None)


def test_trajectory_h5md_and_mdanalysis(tmp_path):
    import MDAnalysis as mda

    a = Archive(tmp_path / "r.h5md")
    b = _body()
    a.start_trajectory(b, _snap(b, 0, 0.0))
    for k in range(1, 4):
        a.append_snapshot(_snap(b, 10 * k, 1e-3 * k, shift=float(k)))
    assert a.n_snapshots() == 4
    s = a.snapshot(2)
    assert s.step == 20 and s.time == pytest.approx(2e-3)
    np.testing.assert_allclose(s.position, b.position + 2, rtol=1e-15)
    # a resumed solver re-emitting step 20 truncates from it
    a.append_snapshot(_snap(b, 20, 2e-3, shift=7.0))
    assert a.n_snapshots() == 3
    np.testing.assert_allclose(a.snapshot(-1).position, b.position + 7, rtol=1e-15)
    with h5py.File(a.path, "r") as f:
        assert tuple(f["h5md"].attrs["version"]) == (1, 1)
        p = f["particles/trajectory"]
        assert p["position/value"].shape == (3, b.n, 3)
        assert p["position/value"].attrs["unit"] == "nm"
        assert p["velocity/value"].attrs["unit"] == "m s-1"
        np.testing.assert_array_equal(p["pebble_id"][()], b.pebble_id)
        assert p["density/value"].attrs["unit"] == "kg m-3"
    u = mda.Universe(str(a.path))
    assert u.atoms.n_atoms == b.n and len(u.trajectory) == 3
    u.trajectory[1]
    # MDAnalysis works in Angstrom: 1 m = 1e10 A
    np.testing.assert_allclose(u.atoms.positions, (b.position + 1) * 1e10, rtol=1e-6)
    np.testing.assert_allclose(u.trajectory.time, 1e-3 * 1e12, rtol=1e-9)  # ps


def test_missing_and_broken_archives(tmp_path):
    with pytest.raises(ArchiveError, match="no such run archive"):
        Archive(tmp_path / "none.h5md").read_stage("fill")
    bad = tmp_path / "bad.h5md"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(ArchiveError, match="not a readable HDF5"):
        Archive(bad).summaries()


def test_failed_transaction_leaves_previous_content(tmp_path):
    a = Archive(tmp_path / "r.h5md")
    a.write_stage("pebbles", None, {"n_pebbles": 3}, "h")
    with pytest.raises(RuntimeError):
        with a.transaction() as f:
            f.attrs["half"] = 1
            raise RuntimeError("boom")
    assert "half" not in a.provenance()
    assert a.summaries()["pebbles"]["n_pebbles"] == 3
    assert not (tmp_path / "r.h5md.tmp").exists()


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from rubblebridge.archive import Archive
    from rubblebridge.model import Body, Snapshot
    n = 200_000
    rng = np.random.default_rng(0)
    b = Body.from_arrays(rng.uniform(0, 1, (n, 3)), 1.0, 1.0, 1.0, spacing=1.0)
    a = Archive(sys.argv[1])
    s = lambda k: Snapshot(step=k, time=float(k), position=b.position + k, velocity=b.velocity,
                           density=b.density, energy=b.energy, damage=b.damage)
    a.start_trajectory(b, s(0))
    print("started", flush=True)
    k = 1
    while True:
        a.append_snapshot(s(k)); k += 1
""")


def test_sigkill_during_write_leaves_readable_archive(tmp_path):
    path = tmp_path / "kill.h5md"
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    for delay in (0.35, 0.8, 1.3):
        p = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "started"
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        a = Archive(path)
        n = a.n_snapshots()
        assert n >= 1
        last = a.snapshot(-1)  # fully readable, consistent with its step
        assert last.step == n - 1
        np.testing.assert_allclose(last.position - a.snapshot(0).position, last.step, rtol=0, atol=1e-9)
        path.unlink()


def test_packed_trajectory_is_one_file_read_by_mdanalysis(tmp_path):
    """Completing the impact stage packs the snapshot files into the main file: one file, the
    same numbers, still H5MD for MDAnalysis, and a copy of it stands on its own."""
    import shutil

    import MDAnalysis as mda

    a = Archive(tmp_path / "r.h5md")
    b = _body()
    a.start_trajectory(b, _snap(b, 0, 0.0))
    for k in range(1, 4):
        a.append_snapshot(_snap(b, 10 * k, 1e-3 * k, shift=float(k)))
    live = [a.snapshot(i) for i in range(4)]
    a.write_stage("impact", {"setup": "not needed here"}, {"t_end_s": 3e-3}, "h", complete=True)
    assert not a.snapshot_dir.exists()
    (tmp_path / "moved").mkdir()
    c = Archive(shutil.copy(a.path, tmp_path / "moved" / "r.h5md"))
    assert c.n_snapshots() == 4
    for i, s in enumerate(live):
        t = c.snapshot(i)
        assert (t.step, t.time) == (s.step, s.time)
        np.testing.assert_array_equal(t.position, s.position)
        np.testing.assert_array_equal(t.damage, s.damage)
    with h5py.File(c.path, "r") as f:
        d = f["particles/trajectory/position/value"]
        assert d.shape == (4, b.n, 3) and not d.is_virtual and d.fletcher32
    u = mda.Universe(str(c.path))
    assert len(u.trajectory) == 4
    u.trajectory[3]
    np.testing.assert_allclose(u.atoms.positions, (b.position + 3) * 1e10, rtol=1e-6)
    assert c.verify()[-1].startswith("trajectory (4 snapshots)")


def test_append_does_not_rewrite_the_main_file(tmp_path):
    """The cost of a snapshot cannot grow with the trajectory: appending leaves the main file
    untouched (same inode, size, mtime) and writes one file of the same size per snapshot."""
    a = Archive(tmp_path / "r.h5md")
    b = _body(n=500)
    a.start_trajectory(b, _snap(b, 0, 0.0))
    st = a.path.stat()
    for k in range(1, 6):
        a.append_snapshot(_snap(b, k, 1e-3 * k, shift=float(k)))
    st2 = a.path.stat()
    assert (st2.st_ino, st2.st_size, st2.st_mtime_ns) == (st.st_ino, st.st_size, st.st_mtime_ns)
    sizes = {(a.snapshot_dir / f"s{k}.h5").stat().st_size for k in range(1, 6)}
    assert len(sizes) == 1
    assert a.n_snapshots() == 6


PACKER = textwrap.dedent("""
    import sys, numpy as np
    from rubblebridge.archive import Archive
    from rubblebridge.model import Body, Snapshot
    n = 100_000
    b = Body.from_arrays(np.random.default_rng(0).uniform(0, 1, (n, 3)), 1.0, 1.0, 1.0, spacing=1.0)
    a = Archive(sys.argv[1])
    s = lambda k: Snapshot(step=k, time=float(k), position=b.position + k, velocity=b.velocity,
                           density=b.density, energy=b.energy, damage=b.damage)
    a.start_trajectory(b, s(0))
    for k in range(1, 6):
        a.append_snapshot(s(k))
    print("packing", flush=True)
    a.pack_trajectory()
    print("packed", flush=True)
""")


def test_sigkill_while_packing_leaves_every_snapshot(tmp_path):
    path = tmp_path / "pack.h5md"
    script = tmp_path / "packer.py"
    script.write_text(PACKER)
    layouts = []
    for delay in (0.05, 0.3):
        p = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE, text=True)
        assert p.stdout.readline().strip() == "packing"
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        a = Archive(path)
        layouts.append(a.snapshot_dir.exists())
        assert a.n_snapshots() == 6  # live or packed, never partly
        assert a.snapshot(-1).step == 5
        a.pack_trajectory()  # finishing the job later works
        assert a.n_snapshots() == 6 and not a.snapshot_dir.exists()
        np.testing.assert_allclose(a.snapshot(-1).position - a.snapshot(0).position, 5.0, atol=1e-9)
        path.unlink()
    assert any(layouts)  # at least one kill landed before the packed file was committed


def test_importer_order_packs_and_commits_at_the_time_series(tmp_path):
    """An importer writes the impact stage first, then the snapshots, then the time series:
    that last write packs and commits the trajectory, so a dropped snapshot is detected."""
    a = Archive(tmp_path / "imp.h5md")
    b = _body()
    a.write_stage("impact", {"setup": "x"}, {"solver": "lammps-import"}, "lammps-import")
    a.start_trajectory(b, _snap(b, 0, 0.0))
    for k in (1, 2):
        a.append_snapshot(_snap(b, k, 1e-3 * k))
    assert a.snapshot_dir.exists()
    a.write_timeseries({"time_s": np.array([0.0, 1e-3, 2e-3]), "e_kin_J": np.ones(3)})
    assert not a.snapshot_dir.exists() and a.n_snapshots() == 3
    assert a.stage_problem("impact") is None
    with h5py.File(a.path, "r+") as f:
        for k in ("step", "time", "value"):
            f["particles/trajectory/position"][k].resize(2, axis=0)
    assert "committed 3" in a.stage_problem("impact")
