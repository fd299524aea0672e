"""Studies (issue #24): study files, shared stages, cost, executors (local processes and a real
Dask LocalCluster), kill and resume, the dask-jobqueue job script, and the report."""

from __future__ import annotations

import fcntl
import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from rubblebridge.errors import InputError
from rubblebridge.pipeline.study import Study

ROOT = Path(__file__).resolve().parents[2]
THESIS = sorted((ROOT / "inputs" / "thesis").glob("*.toml"))
TINY = ROOT / "tests" / "data" / "tiny.toml"


def _base(**changes) -> dict:
    data = tomllib.loads(TINY.read_text())
    for dotted, v in changes.items():
        t, k = dotted.split(".")
        data.setdefault(t, {})[k] = v
    return data


# ------------------------------------------------------------------------------ members


def test_members_are_the_product_of_the_axes_in_order():
    data = _base()
    data["study"] = {"sets": {"a": {"pebbles.alpha": 1.95}, "b": {"pebbles.alpha": 4.0}},
                     "matrix": {"pebbles.r_min": [1.2, 1.5]},
                     "scatter": [{"direction": [1.0, 0.0, 0.0]}, {"lon_deg": 90.0, "lat_deg": 0.0}],
                     "series": {"vary": "impact.speed", "values": [1000.0, 2000.0]}, "seeds": [1, 2]}
    st = Study.from_dict(data, base_dir=ROOT / "tests" / "data")
    ms = st.members()
    assert len(ms) == 2 * 2 * 2 * 2 * 2
    assert ms[0].name == "00_a_r_min_1.2_p0_speed_1000_s1" and ms[-1].name == "31_b_r_min_1.5_p1_speed_2000_s2"
    m = ms[13]   # b? no: a, r_min 1.5, p1, speed 1000, seed 2 -> index 0*16 + 1*8 + 1*4 + 0*2 + 1 = 13
    assert m.labels == {"set": "a", "pebbles.r_min": 1.5, "point": 1, "impact.lon_deg": 90.0, "impact.lat_deg": 0.0,
                        "impact.speed": 1000.0, "seed": 2}
    d = st.member_data(m)
    assert d["pebbles"]["alpha"] == 1.95 and d["pebbles"]["r_min"] == 1.5 and d["impact"]["lon_deg"] == 90.0
    assert d["impact"]["speed"] == 1000.0 and d["seed"] == 2 and "study" not in d


def test_a_campaign_file_is_a_study_with_one_series_and_keeps_its_member_names():
    from rubblebridge.pipeline.campaign import Campaign

    data = _base()
    data["campaign"] = {"vary": "impact.speed", "values": [300.0, 1000.0, 2000.0], "processes": 2, "name": "c"}
    st = Study.from_dict(data, base_dir=ROOT / "tests" / "data")
    cp = Campaign.from_dict(data, base_dir=ROOT / "tests" / "data")
    assert [m.name for m in st.members()] == [m.name for m in cp.members()]
    assert [m.archive for m in st.members()] == [m.archive for m in cp.members()]
    assert st.options.processes == 2 and st.series.vary == "impact.speed"


@pytest.mark.parametrize("study, match", [
    ({"matrix": {"pebbles.alpha": []}}, r"study.matrix.\"pebbles.alpha\" = \[\]: must be a non-empty list"),
    ({"matrix": {"nodots": [1, 2]}}, r"study member 00_nodots_1: nodots: unknown top-level key"),
    ({"series": {"vary": "impact.speed", "values": [1.0]}}, r"study.values = \[1.0\]: need at least 2"),
    ({"scatter": [{"lon_deg": 0.0, "lat_deg": 0.0}]}, r"\[study\]: 1 member; a study needs at least 2"),
    ({"seeds": [1, 1]}, r"study.seeds = \[1, 1\]: must be distinct"),
    ({"seeds": [1, 2], "processes": 0}, r"study.processes = 0"),
    ({"seeds": [1, 2], "jobqueue": {"walltime": "forever"}}, r"study.jobqueue.walltime = 'forever': must be HH:MM:SS"),
    ({"seeds": [1, 2], "thesis": "exp9"}, r"study.thesis = 'exp9'"),
    ({"sets": {"a": {"impact.speed": -5.0}, "b": {}}}, r"study member 00_a: impact.speed = -5"),
])
def test_bad_study_tables_are_refused_naming_the_key(study, match):
    data = _base()
    data["study"] = study
    with pytest.raises(InputError, match=match):
        Study.from_dict(data, base_dir=ROOT / "tests" / "data")


def test_validate_refuses_a_bad_study_table_in_one_line(tmp_path, capsys):
    from rubblebridge.cli import main

    text = TINY.read_text() + '\n[study]\nmatrix = { "impact.speed" = [1000.0, "fast"] }\n'
    p = tmp_path / "bad.toml"
    p.write_text(text.replace('path = ""', ""))
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert "study member 01_speed_fast: impact.speed" in err and "\n" not in err


# ------------------------------------------------------------------------------ shared stages


def test_a_material_strength_series_shares_every_stage_before_the_impact():
    """A change of material.Y_i0 reruns the impact only (the fill reads the grain density, not the
    strength); a change of material.rho0 rebuilds everything; impact.speed shares up to the fill."""
    from rubblebridge import runfile

    def hashes(**ov):
        return {s: runfile.parse(_base(**ov), base_dir=ROOT / "tests" / "data").stage_hash(s) for s in runfile.STAGES[:6]}

    h0, hy, hr, hv = hashes(), hashes(**{"material.Y_i0": 9e6}), hashes(**{"material.rho0": 3000.0}), \
        hashes(**{"impact.speed": 1000.0})
    pre = ("pebbles", "aggregate", "excise", "fill")
    assert all(h0[s] == hy[s] for s in pre) and h0["impact"] != hy["impact"]
    assert all(h0[s] != hr[s] for s in pre)
    assert all(h0[s] == hv[s] for s in pre) and h0["impact"] != hv["impact"]


def test_sharing_plan_nests_groups_and_never_shares_an_impact():
    from rubblebridge.pipeline.sharing import plan_sharing

    st = Study.load(ROOT / "inputs" / "thesis" / "exp3_qstar_full.toml")
    groups = plan_sharing(st)
    names = [m.name for m in st.members()]
    got = [(g.stage, [names[i][3] for i in g.members]) for g in groups]
    # sets a, c, d differ only in fill.body: one aggregate and excision for the 21; each set's fill for its 7
    assert got[0] == ("excise", list("a" * 7 + "c" * 7 + "d" * 7))
    assert sorted(g for g in got[1:]) == [("fill", list(c * 7)) for c in "abcd"]
    assert not plan_sharing(Study.load(ROOT / "inputs" / "thesis" / "exp1_matrix_laptop.toml"))   # 18 bodies


# ------------------------------------------------------------------------------ shipped thesis files


@pytest.mark.parametrize("path", THESIS, ids=lambda p: p.name)
def test_every_thesis_file_validates_and_dry_runs(path, capsys):
    from rubblebridge.cli import main

    assert main(["validate", str(path)]) == 0
    assert main(["study", str(path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "core-hours" in out and ("laptop" in path.name) != ("full" in path.name)
    st = Study.load(path)
    assert st.options.size in path.name and st.options.thesis


def test_thesis_files_come_in_laptop_and_full_pairs():
    stems = {p.stem.rsplit("_", 1)[0] for p in THESIS}
    assert stems == {"exp1_matrix", "exp2_location", "exp3_qstar", "steins"}
    for s in stems:
        assert (ROOT / "inputs" / "thesis" / f"{s}_laptop.toml").exists()
        assert (ROOT / "inputs" / "thesis" / f"{s}_full.toml").exists()


def test_dry_run_cost_counts_particles_and_steps_from_the_run_file():
    """The particle count of the full Experiment 1 is V (1 - phi) / dx^3 + the projectile's: a 164 m
    sphere at 30 % porosity and dx = 2.54 m; steps t_end / (C h / (c_L + v))."""
    from rubblebridge.pipeline.cost import member_cost

    st = Study.load(ROOT / "inputs" / "thesis" / "exp1_matrix_full.toml")
    c = member_cost(st, st.members()[0])
    n = (4 / 3 * math.pi * 164.0**3 * 0.7 + 4 / 3 * math.pi * 4.0**3) / 2.54**3
    assert c.particles == pytest.approx(n, rel=1e-12)
    from rubblebridge import runfile

    cfg = runfile.parse(st.member_data(st.members()[0]), base_dir=st.base_dir)
    dt = 0.3 * 2.54 / (cfg.material.longitudinal_wave_speed + 5500.0)
    assert c.steps == pytest.approx(30.0 / dt, rel=1e-12)


# ------------------------------------------------------------------------------ jobqueue


def test_slurm_and_pbs_job_scripts_of_a_full_study():
    """The script dask-jobqueue would submit per worker: one member of 64 MPI tasks, the study's
    wall time, memory and prologue, one member per worker (resource member=1). No SLURM needed."""
    from rubblebridge.pipeline.executors import job_script

    st = Study.load(ROOT / "inputs" / "thesis" / "exp1_matrix_full.toml")
    s = job_script(st, "slurm")
    lines = s.splitlines()
    assert lines[0].startswith("#!") and "#SBATCH --ntasks=64" in lines and "#SBATCH --cpus-per-task=1" in lines
    assert "#SBATCH -t 48:00:00" in lines and "#SBATCH -n 1" not in lines
    assert any(x.startswith("#SBATCH --mem=") for x in lines) and "source .venv/bin/activate" in lines
    assert "distributed.cli.dask_worker" in s and "--resources member=1" in s
    p = job_script(st, "pbs")
    assert "#PBS -l select=1:ncpus=64:mpiprocs=64:mem=64GB" in p and "#PBS -l walltime=48:00:00" in p


def test_a_member_command_runs_mpirun_with_the_ranks():
    from rubblebridge.pipeline.executors import MemberJob, member_command

    job = MemberJob("m", "/x/m.json", "/x/m.h5md", "/x/m.log", ranks=4, threads=2)
    cmd = member_command(job)
    assert Path(cmd[0]).name == "mpirun" and cmd[1:3] == ["-np", "4"]
    assert cmd[3:] == [sys.executable, "-m", "rubblebridge.pipeline.member", "/x/m.json"]
    assert member_command(MemberJob("m", "/x/m.json", "/x/m.h5md", "/x/m.log", 1, 1))[0] == sys.executable


def test_a_member_held_by_another_process_exits_busy(tmp_path):
    from rubblebridge.pipeline.member import BUSY

    archive = tmp_path / "m.h5md"
    spec = tmp_path / "m.json"
    spec.write_text(json.dumps({"data": _base(), "base_dir": str(ROOT / "tests" / "data"), "archive": str(archive),
                                "name": "m"}))
    (tmp_path / "members").mkdir()
    with open(tmp_path / "members" / "m.lock", "a+") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        r = subprocess.run([sys.executable, "-m", "rubblebridge.pipeline.member", str(spec)], capture_output=True,
                           text=True, timeout=120)
    assert r.returncode == BUSY and "another process runs this member" in r.stderr
    assert not archive.exists()


# ------------------------------------------------------------------------------ running studies


def _study_file(tmp_path: Path, name: str, **study) -> Path:
    data = _base(**{"solver.t_end": 6e-4, "solver.n_snapshots": 3, "aggregate.allow_unsettled": True})
    lines = []
    for k, v in data.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {json.dumps(v)}")
    for t, tab in data.items():
        if isinstance(tab, dict):
            lines.append(f"[{t}]")
            lines += [f"{k} = {json.dumps(v)}" for k, v in tab.items() if k != "path"]
    lines.append("[study]")
    lines += [f"{k} = {v}" for k, v in study.items()]
    p = tmp_path / f"{name}.toml"
    p.write_text("\n".join(lines).replace('name = "tiny"', f'name = "{name}"') + "\n")
    return p


_SCATTER = ('[{direction = [1.0, 0.0, 0.0]}, {direction = [0.0, 1.0, 0.0]}, {direction = [0.0, 0.0, 1.0]}, '
            '{direction = [-1.0, 0.0, 0.0]}]')


def _results(folder: Path) -> dict:
    """{member: (its stage summaries without wall-clock timings, its final positions)} of a study
    folder (benchmarks/same_outcome.py decides what a timing is); the ``resumed`` flag is left out
    (a member the kill interrupted says so, and nothing else may differ)."""
    import numpy as np

    from benchmark_module import load_benchmark
    from rubblebridge.archive import Archive

    same = load_benchmark("same_outcome")
    doc = json.loads((folder / "study.json").read_text())
    out = {}
    for m in doc["members"]:
        a = Archive(m["archive"])
        s = {st: {k: v for k, v in d.items() if k != "resumed"} for st, d in same.outcome(a.summaries()).items()}
        out[m["name"]] = (json.dumps(s, sort_keys=True, default=str), np.asarray(a.snapshot(-1).position).tobytes())
    return out


@pytest.mark.slow
def test_dask_local_cluster_spreads_members_and_a_killed_study_resumes_to_the_same_results(tmp_path):
    """A real distributed LocalCluster with 2 workers runs 4 members (both workers used); the same
    study on the local executor, and on a running scheduler given by address, gives bit-identical
    member results; and a dask study killed (its whole process group, SIGKILL) after its first
    member resumes to the same results."""
    from rubblebridge.cli import main
    from rubblebridge.pipeline.runner import run_study

    path = _study_file(tmp_path, "spread", processes=2, threads=1, scatter=_SCATTER)
    st = Study.load(path, output_dir=tmp_path / "dask")
    res = run_study(st, executor="dask", progress=False)
    assert not res.failed and len(res.outcomes) == 4
    workers = {o.worker for o in res.outcomes}
    assert len(workers) == 2 and all(w.startswith("tcp://") for w in workers)
    assert (tmp_path / "dask" / "report" / "report.md").exists()
    ref = _results(tmp_path / "dask")

    assert main(["study", str(path), "-o", str(tmp_path / "local"), "--no-progress"]) == 0
    assert _results(tmp_path / "local") == ref

    # any running scheduler, by address (its workers have no "member" resource: none is asked)
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=":0") as lc:
        assert main(["study", str(path), "-o", str(tmp_path / "remote"), "--executor", "dask", "--scheduler",
                     lc.scheduler_address, "--no-progress"]) == 0
    doc = json.loads((tmp_path / "remote" / "study.json").read_text())
    assert doc["scheduler"].startswith("tcp://") and {m["status"] for m in doc["members"]} == {"ran"}
    assert _results(tmp_path / "remote") == ref

    killed = tmp_path / "killed"
    _kill_after_first_member(path, killed, total=4)
    assert main(["study", str(path), "--executor", "dask", "-o", str(killed), "--no-progress"]) == 0
    doc = json.loads((killed / "study.json").read_text())
    assert {m["status"] for m in doc["members"]} == {"ran", "skipped"}
    assert _results(killed) == ref


def _kill_after_first_member(path: Path, out: Path, total: int, timeout: float = 300.0) -> None:
    """Start ``rubblebridge study PATH --executor dask`` and SIGKILL its whole process group once a
    member has finished; check that some but not all members were done and no orphan holds a member."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "rubblebridge", "study", str(path), "--executor", "dask", "-o",
                             str(out), "--no-progress"], start_new_session=True, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.time()
    try:
        while time.time() - t0 < timeout:
            s = out / "study.json"
            if s.exists() and '"status": "ran"' in s.read_text():
                break
            assert proc.poll() is None, "the study ended before it could be killed"
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    doc = json.loads((out / "study.json").read_text())
    assert 1 <= sum(m["status"] == "ran" for m in doc["members"]) < total
    time.sleep(1.0)
    for lock in (out / "members").glob("*.lock"):     # no orphan still holds a member
        with open(lock, "a+") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)


@pytest.mark.very_slow
def test_the_thesis_location_study_killed_on_dask_resumes_to_the_local_results(tmp_path):
    """Issue #24's acceptance run on the shipped file (12 members, ~15 min on 2 cores each way; not in
    CI, where the 4-member study above checks the same): exp2_location_laptop on an embedded
    LocalCluster, killed after its first member and resumed, against --executor local."""
    from rubblebridge.cli import main

    path = ROOT / "inputs" / "thesis" / "exp2_location_laptop.toml"
    _kill_after_first_member(path, tmp_path / "dask", total=12, timeout=1800)
    assert main(["study", str(path), "--executor", "dask", "-o", str(tmp_path / "dask"), "--no-progress"]) == 0
    assert main(["study", str(path), "-o", str(tmp_path / "local"), "--no-progress"]) == 0
    a, b = _results(tmp_path / "dask"), _results(tmp_path / "local")
    assert a.keys() == b.keys() and len(a) == 12
    assert a == b


@pytest.mark.slow
def test_a_failed_member_is_reported_and_the_others_finish(tmp_path, capsys):
    """Sets b and c ask for a target void fraction above the clean packing's (radii would have to
    shrink: a runtime failure of the stages they share, run once); set a runs to the end; the
    study exits 1, study.json and the report name the error of each failed member."""
    from rubblebridge.cli import main

    sets = ('{a = {"impact.speed" = 1000.0}, b = {"excise.target_void_fraction" = 0.9}, '
            'c = {"excise.target_void_fraction" = 0.9, "impact.speed" = 2000.0}}')
    path = _study_file(tmp_path, "fails", processes=2, sets=sets)
    assert main(["study", str(path), "-o", str(tmp_path / "out"), "--no-progress"]) == 1
    doc = json.loads((tmp_path / "out" / "study.json").read_text())
    status = {m["name"]: (m["status"], m["error"]) for m in doc["members"]}
    assert status["00_a"] == ("ran", "")
    for m in ("01_b", "02_c"):
        assert status[m][0] == "failed" and "shared stages up to fill" in status[m][1]
        assert "target_void_fraction = 0.9" in status[m][1]
        assert f"FAILED {m}" in (tmp_path / "out" / "report" / "report.md").read_text()
    assert "FAILED" in capsys.readouterr().out
    # every member failing in its shared stages: reported, and no executor is started for nothing
    only_bad = _study_file(tmp_path, "allfail", processes=2, sets=sets.replace(
        'a = {"impact.speed" = 1000.0}, ', ''))
    assert main(["study", str(only_bad), "-o", str(tmp_path / "all"), "--executor", "dask", "--no-progress"]) == 1
    doc = json.loads((tmp_path / "all" / "study.json").read_text())
    assert [m["status"] for m in doc["members"]] == ["failed", "failed"]


# ------------------------------------------------------------------------------ report


def _write_study_json(folder: Path, axes: dict, rows: list[dict]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    base = {"name": "synthetic", "thesis": "", "size": "", "sets": {}, "matrix": {}, "scatter": [], "series": None,
            "seeds": [], "level": 0.5, "last_stage": "analysis", "threads": 1, "ranks": 1}
    (folder / "study.json").write_text(json.dumps({"study": {**base, **axes}, "members": rows}))


def test_report_of_a_matrix_gives_the_sign_and_strength_of_the_correlations(tmp_path):
    """Known answers: M_lr = 1 - 2 void exactly (Pearson r = -1), contact area unrelated in sign
    (r = +1 by construction: area = 1e4 (1 - void))."""
    from rubblebridge.pipeline.report import write_report

    rows = []
    for i, (a, rmax, void) in enumerate([(1.95, 7.0, 0.05), (1.95, 10.0, 0.09), (4.0, 7.0, 0.07), (4.0, 10.0, 0.12)]):
        rows.append({"name": f"{i:02d}", "status": "ran", "labels": {"pebbles.alpha": a, "pebbles.r_max": rmax},
                     "m_lr_fraction": 1 - 2 * void, "void_fraction": void, "contact_area_m2": 1e4 * (1 - void),
                     "q_J_per_kg": 220.0, "q_erg_per_g": 2.2e6, "error": ""})
    _write_study_json(tmp_path, {"thesis": "exp1", "matrix": {"pebbles.alpha": [1.95, 4.0], "pebbles.r_max": [7, 10]}},
                      rows)
    text = write_report(tmp_path).read_text()
    assert "void fraction: Pearson r = -1.000" in text and "contact area: Pearson r = 1.000" in text
    assert "| 7 | 2 | 0.06 | 0.88 |" in text and "| 10 | 2 | 0.105 | 0.79 |" in text
    assert "more void, smaller M_lr" in text
    for f in ("mlr_vs_void_fraction.png", "mlr_vs_contact_area.png", "mlr_vs_void_fraction.csv", "members.csv"):
        assert (tmp_path / "report" / f).exists()


def test_report_of_a_scatter_and_of_a_series(tmp_path):
    from rubblebridge.pipeline.report import write_report

    rows = [{"name": f"{i:02d}", "status": "ran", "labels": {"set": "a", "point": i}, "m_lr_fraction": m, "error": ""}
            for i, m in enumerate([0.90, 0.92, 0.94, 0.96])]
    _write_study_json(tmp_path / "s", {"thesis": "exp2", "sets": {"a": {}}, "scatter": [{}] * 4}, rows)
    text = write_report(tmp_path / "s").read_text()
    sd = float(__import__("numpy").std([0.90, 0.92, 0.94, 0.96], ddof=1))
    assert f"| a | 4 | 0.93 | {sd:.4g} | 0.06 |" in text and "<= 4 %" in text
    # series: M_lr = 1 - q / 1000 -> Q*_D = 500 J/kg = 5e6 erg/g (linear interpolation is exact)
    qs = [90.0, 490.0, 1210.0, 2250.0]
    rows = [{"name": f"{i:02d}", "status": "ran", "labels": {"set": "d", "impact.speed": float(i)}, "q_J_per_kg": q,
             "m_lr_fraction": 1 - q / 1000.0, "error": ""} for i, q in enumerate(qs)]
    rows[1] = {**rows[1], "m_lr_fraction": 1 - 490.0 / 1000.0}
    _write_study_json(tmp_path / "q", {"thesis": "exp3", "sets": {"d": {}},
                                       "series": {"vary": "impact.speed", "values": [0, 1, 2, 3]}}, rows)
    text = write_report(tmp_path / "q").read_text()
    row = next(x for x in text.splitlines() if x.startswith("| d |"))
    assert "| 5e+06 |" in row and "1.29e+06" in row and "[4.9e+06, 1.21e+07]" in row


def test_report_refuses_a_folder_without_a_study(tmp_path):
    from rubblebridge.cli import main

    assert main(["report", str(tmp_path)]) == 2
