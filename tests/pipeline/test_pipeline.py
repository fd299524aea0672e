"""The whole pipeline on a tiny run file: stages, archive, reuse, --from, resume, hooks, CLI."""

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import rubblebridge
from rubblebridge.archive import Archive
from rubblebridge.errors import InputError
from rubblebridge.run import Run

TINY = Path(__file__).resolve().parents[1] / "data" / "tiny.toml"


@pytest.fixture(scope="module")
def done_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pipe") / "tiny.h5md"
    run = Run.from_toml(TINY, output=out, progress=False)
    summaries = run.execute()
    return run, summaries


def test_all_stages_and_required_keys(done_run):
    run, s = done_run
    assert list(s) == ["pebbles", "aggregate", "excise", "fill", "impact", "analysis"]
    assert all(v["complete"] for v in s.values())
    for stage, key in [("aggregate", "packing_fraction"), ("aggregate", "ke_over_pe"),
                       ("aggregate", "max_overlap_rel"), ("excise", "volume_m3"), ("excise", "void_fraction"),
                       ("excise", "contact_area_m2"), ("fill", "n_particles"), ("fill", "bulk_porosity"),
                       ("impact", "q_J_per_kg"), ("impact", "q_erg_per_g"), ("analysis", "m_lr_fraction"),
                       ("analysis", "n_fragments"), ("analysis", "unbound_mass_fraction")]:
        assert key in s[stage], f"{stage}.{key}"
    assert s["impact"]["q_erg_per_g"] == pytest.approx(1e4 * s["impact"]["q_J_per_kg"])
    assert abs(s["fill"]["bulk_porosity"] - 0.40) <= 0.002
    # the analysed M_lr is the largest fragment of the archive's last snapshot, recomputed here
    from rubblebridge.analysis.fragments import eligible_mask, find_fragments, initial_bonds

    arc = Archive(run.archive_path)
    last = arc.snapshot(-1)
    body = run.load("impact").body
    dx, f = s["analysis"]["lattice_spacing_m"], s["analysis"]["link_length_factor"]
    bonds = initial_bonds(body.position, dx, group=body.body_id, link_length_factor=f)
    fid = find_fragments(last.position, dx, body.mass, eligible_mask(last.damage, last.eroded, body.n),
                         link_length_factor=f, bonds=bonds)
    m_lr = body.mass[fid == 0].sum() / body.mass[body.body_id == 0].sum()
    assert s["analysis"]["m_lr_fraction"] == pytest.approx(m_lr, rel=1e-12)
    assert s["analysis"]["time_s"] == pytest.approx(last.time, rel=1e-12)
    assert arc.n_snapshots() >= 2


def test_second_run_reuses_every_stage(done_run, tmp_path):
    run, s = done_run
    copy = tmp_path / "again.h5md"
    shutil.copy(run.archive_path, copy)
    t0 = time.perf_counter()
    s2 = Run.from_toml(TINY, output=copy, progress=False).execute()
    assert time.perf_counter() - t0 < 10
    for stage in s:
        assert s2[stage]["wall_time_s"] == s[stage]["wall_time_s"]  # not recomputed


def test_changed_input_recomputes_from_that_stage(done_run, tmp_path):
    run, s = done_run
    copy = tmp_path / "changed.h5md"
    shutil.copy(run.archive_path, copy)
    r2 = Run.from_toml(TINY, output=copy, overrides={"fill.bulk_porosity": 0.45}, progress=False)
    s2 = r2.execute(until="fill")
    assert s2["aggregate"]["wall_time_s"] == s["aggregate"]["wall_time_s"]
    assert abs(s2["fill"]["bulk_porosity"] - 0.45) <= 0.002
    assert "impact" not in s2  # later stages were invalidated


def test_from_stage_recomputes_and_same_seed_same_result(done_run, tmp_path):
    run, s = done_run
    copy = tmp_path / "from.h5md"
    shutil.copy(run.archive_path, copy)
    r2 = Run.from_toml(TINY, output=copy, progress=False)
    r2.execute(until="fill", from_stage="excise")
    a, b = Run.from_toml(TINY, output=run.archive_path).load("fill"), r2.load("fill")
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.pebble_id, b.pebble_id)


def test_from_needs_earlier_stages(tmp_path):
    with pytest.raises(InputError, match="missing or out of date"):
        Run.from_toml(TINY, output=tmp_path / "x.h5md", progress=False).execute(from_stage="fill")


def test_stage_finished_hook(tmp_path):
    seen = []

    class Watcher:
        @rubblebridge.hookimpl
        def rubblebridge_stage_finished(self, stage, summary, archive):
            seen.append((stage, summary.get("n_pebbles"), archive))

    from rubblebridge import plugins

    plugins.get_registry().pm.register(Watcher())
    try:
        Run.from_toml(TINY, output=tmp_path / "h.h5md", progress=False).execute(until="pebbles")
    finally:
        plugins.reset_registry()
    assert seen and seen[0][0] == "pebbles" and seen[0][1] == 80


def test_info_json(done_run):
    run, s = done_run
    res = subprocess.run([sys.executable, "-m", "rubblebridge", "info", str(run.archive_path), "--json"],
                         capture_output=True, text=True, check=True)
    data = json.loads(res.stdout)
    assert data["stages"]["fill"]["n_particles"] == s["fill"]["n_particles"]
    assert "analysis" in data["stages"]


def test_killed_run_resumes(tmp_path):
    """SIGKILL `rubblebridge run` mid-way; the archive stays readable and a rerun completes."""
    out = tmp_path / "killed.h5md"
    cmd = [sys.executable, "-m", "rubblebridge", "run", str(TINY), "--output", str(out), "--no-progress"]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    # wait until at least one stage is in the archive, then kill
    t0 = time.time()
    while time.time() - t0 < 120:
        if out.exists():
            try:
                if Archive(out).summaries():
                    break
            except Exception:
                pass
        time.sleep(0.05)
    time.sleep(0.3)
    p.send_signal(signal.SIGKILL)
    p.wait()
    before = Archive(out).summaries()  # readable after the kill
    assert before
    res = subprocess.run(cmd, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    after = Archive(out).summaries()
    assert all(v["complete"] for v in after.values()) and "analysis" in after
    for stage, summ in before.items():
        if summ["complete"]:
            assert after[stage]["wall_time_s"] == summ["wall_time_s"]  # kept, not recomputed


@pytest.mark.slow
def test_mpirun_two_ranks_lammps_with_gravity(tmp_path):
    """`mpirun -np 2 python -m rubblebridge run`: rank 0 owns the archive, LAMMPS runs on 2 ranks
    with tree gravity gathered across ranks."""
    text = TINY.read_text().replace('backend = "reference"', 'backend = "lammps-smd"')
    text = text.replace('[gravity]\nbackend = "none"', '[gravity]\nbackend = "kdtree"')
    rf = tmp_path / "tiny_mpi.toml"
    rf.write_text(text)
    mpirun = Path(sys.executable).with_name("mpirun")
    out = tmp_path / "mpi.h5md"
    res = subprocess.run([str(mpirun), "-np", "2", sys.executable, "-m", "rubblebridge", "run", str(rf),
                          "--output", str(out), "--no-progress"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    s = Archive(out).summaries()
    assert s["impact"]["n_ranks"] == 2 and s["impact"]["gravity"] == "kdtree"
    assert res.stdout.count("rubblebridge run ->") == 1  # one report, from rank 0
    # the same run on one rank: the outcome agrees (2 ranks only sum in another order)
    out1 = tmp_path / "serial.h5md"
    res1 = subprocess.run([sys.executable, "-m", "rubblebridge", "run", str(rf), "--output", str(out1),
                           "--no-progress"], capture_output=True, text=True, timeout=600)
    assert res1.returncode == 0, res1.stderr[-3000:]
    s1 = Archive(out1).summaries()
    assert s["analysis"]["complete"]
    assert s["analysis"]["m_lr_fraction"] == pytest.approx(s1["analysis"]["m_lr_fraction"], rel=0.01)
