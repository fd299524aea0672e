"""lammps-smd (ULSPH, TLSPH) and lammps-peri with the real LAMMPS: conformance, gravity
coupling through fix external, error handling, export/import."""

from __future__ import annotations

import dataclasses
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rubblebridge
from rubblebridge.backends import GravityBackend, GravityOptions, StageContext
from rubblebridge.errors import InputError, SolverError

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))   # tests/: conformance
from conformance import SolverConformance, tiny_impact  # noqa: E402

pytest.importorskip("lammps")
pytest.importorskip("mpi4py")

BIN = Path(sys.prefix) / "bin"


def _run(name, setup, gravity=None, workdir=None, **opts):
    snaps = []
    ctx = StageContext(workdir=Path(workdir), progress=False, snapshot_sink=snaps.append)
    res = rubblebridge.backend("solver", name, **opts).run(setup, gravity, ctx)
    return snaps, res


# --------------------------------------------------------------------------- conformance
# the tiny impact's projectile starts 2 dx (= the kernel support 2h) above the target:
# 1 ms lets it reach the target at 2 km/s


class TestUlsphConformance(SolverConformance):
    backend_name = "lammps-smd"
    options = {"t_end": 1e-3, "n_snapshots": 2}


class TestTlsphConformance(SolverConformance):
    """Without the failure card: MACHDYN freezes eroded TLSPH particles (v = 0), which removes
    their momentum (1.4 % in this impact with failure on; see test_small_impact_physics)."""

    backend_name = "lammps-smd"
    options = {"t_end": 1.5e-3, "n_snapshots": 2, "pair_style": "tlsph", "failure": False}


class TestPeriConformance(SolverConformance):
    backend_name = "lammps-peri"
    options = {"t_end": 1e-3, "n_snapshots": 2}


class TestLpsConformance(SolverConformance):
    backend_name = "lammps-peri"
    options = {"t_end": 1e-3, "n_snapshots": 2, "pair_style": "lps"}


# --------------------------------------------------------------------------- small impacts


def damage_localised(field: np.ndarray, setup) -> bool:
    """The 10 % of target particles nearest the impact point carry a non-zero mean of
    ``field`` more than 5x that of the far half of the target."""
    tgt = setup.body.body_id == 0
    d = np.linalg.norm(setup.body.position - setup.impact_point, axis=1)
    near = tgt & (d <= np.quantile(d[tgt], 0.1))
    far = tgt & (d >= np.quantile(d[tgt], 0.5))
    return bool(field[near].mean() > 0 and field[near].mean() > 5 * field[far].mean())


def test_damage_localised_check_can_fail():
    """No damage, uniform damage and random noise fail the check; damage falling off with the
    distance from the impact point passes it."""
    setup = tiny_impact(n_side=10, speed=3000.0)
    n = len(setup.body.mass)
    d = np.linalg.norm(setup.body.position - setup.impact_point, axis=1)
    assert not damage_localised(np.zeros(n), setup)
    assert not damage_localised(np.full(n, 0.3), setup)
    assert not damage_localised(np.random.default_rng(0).uniform(0, 1, n), setup)
    assert damage_localised(np.exp(-d / (0.2 * d.max())), setup)


@pytest.mark.parametrize("name,opts", [("lammps-smd", {}), ("lammps-smd", {"pair_style": "tlsph", "failure": False}),
                                       ("lammps-peri", {})])
def test_small_impact_physics(tmp_path, name, opts):
    """~1000 particles at 3 km/s: snapshot times exact, momentum conserved, the target is
    pushed, damage appears, energy bookkeeping bounded."""
    setup = tiny_impact(n_side=10, speed=3000.0)
    snaps, res = _run(name, setup, workdir=tmp_path, t_end=2e-3, n_snapshots=4, **opts)
    assert [s.time for s in snaps] == pytest.approx([0, 5e-4, 1e-3, 1.5e-3, 2e-3], rel=1e-9, abs=1e-15)
    m = setup.body.mass
    p0 = (m[:, None] * snaps[0].velocity).sum(0)
    p1 = (m[:, None] * snaps[-1].velocity).sum(0)
    assert np.linalg.norm(p1 - p0) < 1e-9 * np.linalg.norm(p0)
    tgt = setup.body.body_id == 0
    assert (m[tgt, None] * snaps[-1].velocity[tgt]).sum(0)[2] < -0.05 * abs(p0[2])
    # damage (or plastic strain) starts where the projectile hit: the target particles nearest the
    # impact point carry far more of it than the far half of the target (fails for none or noise)
    early = snaps[1]   # 0.5 ms: the damage front has not crossed the target yet
    field = early.damage if opts.get("failure", True) else early.plastic_strain
    assert damage_localised(field, setup)
    ts = res.timeseries
    e0 = ts["e_tot_J"][0]
    assert ts["e_kin_J"][-1] < ts["e_kin_J"][0]
    if name == "lammps-smd":   # internal energy from MACHDYN: ULSPH total within 3 % (measured 0.3 %),
        tol = 0.1 if opts.get("pair_style") == "tlsph" else 0.03   # TLSPH loses 6.9 % here
        assert abs(ts["e_tot_J"][-1] - e0) < tol * e0
        assert np.all(np.isfinite(snaps[-1].density)) and snaps[-1].density.max() > setup.body.density.max()
    assert "LAMMPS" in res.log or "SMD" in res.log or "PERI" in res.log.upper()


def test_tlsph_failure_erodes_and_freezes(tmp_path):
    """TLSPH's max-plastic-strain failure: damage reaches 1, deleted particles (det F out of
    [0.2, 2], molecule -1) are reported eroded (MACHDYN drops them from the TLSPH sums; total
    momentum is then not conserved, documented in MAPPING.md)."""
    setup = tiny_impact(n_side=10, speed=3000.0)
    snaps, res = _run("lammps-smd", setup, workdir=tmp_path, t_end=2e-3, n_snapshots=2, pair_style="tlsph")
    last = snaps[-1]
    assert last.damage.max() == 1.0 and last.eroded.sum() > 0
    assert np.all(last.damage[last.eroded] == 1.0)
    assert res.summary["n_eroded"] == last.eroded.sum()


def test_mapping_warning_lists_approximations(tmp_path, caplog):
    with caplog.at_level(logging.WARNING):
        _run("lammps-smd", tiny_impact(n_side=4), workdir=tmp_path, t_end=1e-4, n_snapshots=1)
    text = caplog.text
    assert "material mapping approximations" in text
    assert "Collins strength" in text and "*EOS_TAIT" in text and "damage" in text


def test_tlsph_eos_shock_gamma_zero_by_default():
    from rubblebridge_lammps import materials
    from rubblebridge_lammps.options import LammpsSmdOptions

    from rubblebridge.model import OLIVINE

    m = materials.tlsph(OLIVINE, LammpsSmdOptions(pair_style="tlsph"))
    assert f"*EOS_SHOCK {OLIVINE.C1!r} {OLIVINE.S1!r} 0.0" in m.coeff
    up = materials.tlsph(OLIVINE, LammpsSmdOptions(pair_style="tlsph", eos_shock="upstream"))
    assert f"{OLIVINE.gamma!r} *STRENGTH" in up.coeff and any("sign" in n for n in up.notes)


def test_peri_critical_stretch_formulas():
    from rubblebridge_lammps import materials
    from rubblebridge_lammps.options import LammpsPeriOptions

    from rubblebridge.model import OLIVINE

    K, G, E, _ = materials.elastic_constants(OLIVINE)
    s0, _ = materials.peri_s0(OLIVINE, LammpsPeriOptions(), 3.0)
    assert s0 == pytest.approx(OLIVINE.Y_i0 / E)
    s0, _ = materials.peri_s0(OLIVINE, LammpsPeriOptions(fracture_energy=100.0), 3.0)
    assert s0 == pytest.approx(np.sqrt(5 * 100.0 / (9 * K * 3.0)))


# --------------------------------------------------------------------------- gravity


def _grav_setup():
    from rubblebridge.verify.problems import lattice_sphere, make_setup

    from rubblebridge.model import OLIVINE

    pos = lattice_sphere(4.0, 1.0)
    vel = np.random.default_rng(3).normal(0, 0.01, pos.shape)
    return make_setup(pos, 1.0, OLIVINE, velocity=vel, h=1.0)


@pytest.mark.parametrize("name,opts", [("lammps-smd", {}), ("lammps-smd", {"pair_style": "tlsph"}),
                                       ("lammps-peri", {})])
def test_gravity_accelerations_equal_backend(tmp_path, name, opts):
    """What LAMMPS applied (recorded per snapshot) equals direct.compute() x ramp (1e-12)."""
    setup = _grav_setup()
    g = rubblebridge.backend("gravity", "direct", G=1e3, softening=0.01, t_ramp=3e-4)
    snaps, res = _run(name, setup, g, tmp_path, t_end=4e-4, n_snapshots=4, **opts)
    n = 0
    for s in snaps:
        ref, _ = g.compute(s.position, setup.body.mass)
        ref = ref * g.ramp(s.time)
        if np.abs(ref).max() == 0:
            continue
        assert np.abs(s.gravity_acceleration - ref).max() <= 1e-12 * np.abs(ref).max()
        n += 1
    assert n >= 3
    assert res.timeseries["e_grav_J"][-1] < 0
    assert res.summary["gravity_calls"] >= res.n_steps


def test_gravity_free_fall_inside(tmp_path):
    """A uniform sphere starts to fall in homologously: inside it (no pressure gradient yet)
    each particle's velocity change is a(x) t with a = the backend's acceleration, and the
    total momentum does not change."""
    setup = _grav_setup()
    g = rubblebridge.backend("gravity", "direct", G=1.0, softening=0.01, t_ramp=0.0)
    t = 1e-4
    snaps, res = _run("lammps-smd", setup, g, tmp_path, t_end=t, n_snapshots=1)
    m = setup.body.mass
    a0, _ = g.compute(setup.body.position, m)
    dv = snaps[-1].velocity - snaps[0].velocity
    r = np.linalg.norm(setup.body.position, axis=1)
    inner = (r > 1.0) & (r < 2.5)  # uniform compression inside: no pressure gradient yet
    rel = np.linalg.norm(dv[inner] - a0[inner] * t, axis=1) / np.linalg.norm(a0[inner] * t, axis=1)
    assert np.median(rel) < 0.02
    dp = (m[:, None] * dv).sum(0)
    assert np.linalg.norm(dp) < 1e-9 * np.sum(m * np.linalg.norm(dv, axis=1))


class _Exploding(GravityBackend):
    name = "exploding-test"
    Options = GravityOptions

    def compute(self, positions, masses):
        raise RuntimeError("boom in gravity")


def test_gravity_exception_becomes_solver_error(tmp_path):
    with pytest.raises(SolverError, match="gravity callback failed.*boom in gravity"):
        _run("lammps-smd", tiny_impact(n_side=4), _Exploding(), tmp_path, t_end=1e-4, n_snapshots=1)


# --------------------------------------------------------------------------- errors


def test_lammps_error_quotes_command(tmp_path):
    from rubblebridge_lammps.session import Session

    s = Session(tmp_path)
    try:
        with pytest.raises(SolverError, match=r"'pair_style no/such/style'.*ERROR"):
            s.cmd("pair_style no/such/style")
    finally:
        s.close()


def test_lammps_error_in_run_setup_becomes_solver_error(tmp_path):
    """Particles squeezed into a tiny periodic box: LAMMPS fails; SolverError names the command."""
    s = dataclasses.replace(tiny_impact(n_side=4), periodic=(True, True, True), box=((0, 0, 0), (1.0, 1.0, 1.0)))
    with pytest.raises(SolverError, match=r"LAMMPS command failed: '.*': ERROR"):
        _run("lammps-smd", s, workdir=tmp_path, t_end=1e-4, n_snapshots=1)


def test_one_dimensional_setup_unsupported(tmp_path):
    from rubblebridge.verify.base import Unsupported

    s = dataclasses.replace(tiny_impact(n_side=3), dimension=1)
    with pytest.raises(Unsupported, match="3-D"):
        _run("lammps-smd", s, workdir=tmp_path)


def test_bad_options_refused():
    with pytest.raises(InputError, match="pair_style"):
        rubblebridge.backend("solver", "lammps-smd", pair_style="sph")
    with pytest.raises(InputError, match="q2"):
        rubblebridge.backend("solver", "lammps-smd", q2=1.0)
    with pytest.raises(InputError, match="horizon"):
        rubblebridge.backend("solver", "lammps-peri", horizon=0.5)


def test_resume_from_restart(tmp_path):
    setup = tiny_impact()
    a, _ = _run("lammps-smd", setup, workdir=tmp_path, t_end=1e-3, n_snapshots=2)
    assert list(tmp_path.glob("restart.*.lammps"))
    b = []
    ctx = StageContext(workdir=tmp_path, resume=True, progress=False, snapshot_sink=b.append)
    rubblebridge.backend("solver", "lammps-smd", t_end=2e-3, n_snapshots=4).run(setup, None, ctx)
    assert [s.time for s in b] == pytest.approx([1.5e-3, 2e-3])
    assert b[0].step > a[-1].step


# --------------------------------------------------------------------------- export


def _export_and_run(tmp_path, name, opts, np_=1):
    from rubblebridge_lammps.export import export_lammps, import_dumps

    setup = tiny_impact()
    solver = rubblebridge.backend("solver", name, t_end=1.0, n_snapshots=1, max_steps=200, **opts)
    snaps = []
    api = solver.run(setup, None, StageContext(workdir=tmp_path / "api", progress=False,
                                               snapshot_sink=snaps.append))
    out = tmp_path / "export"
    files = export_lammps(setup, solver.options, None, out, n_steps=200, dump_every=100)
    assert {f.name for f in files} == {"impact.data", "in.impact", "body.npz", "impact_setup.h5md", "README.txt"}
    cmd = [str(BIN / "lmp"), "-in", "in.impact", "-screen", "none"]
    if np_ > 1:
        cmd = [str(BIN / "mpirun"), "-np", str(np_)] + cmd
    p = subprocess.run(cmd, cwd=out, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    imported = import_dumps([out / "dump.impact.lammpstrj"], out / "run.h5")
    return api, imported, out


@pytest.mark.parametrize("name,opts", [("lammps-smd", {}), ("lammps-smd", {"pair_style": "tlsph"}),
                                       ("lammps-peri", {})])
def test_export_script_reproduces_api_run(tmp_path, name, opts):
    """lmp -in in.impact (no Python) gives the Python-API positions after 200 steps to 1e-9."""
    api, imported, out = _export_and_run(tmp_path, name, opts)
    last = imported[-1]
    assert last.step == api.final.step == 200
    scale = np.abs(api.final.position).max()
    assert np.abs(last.position - api.final.position).max() <= 1e-9 * scale
    assert last.time == pytest.approx(api.final.time, rel=1e-12)
    assert "self-gravity: none" in (out / "in.impact").read_text()
    from rubblebridge.archive import Archive

    arc = Archive(out / "run.h5")
    assert arc.n_snapshots() == len(imported) == 3
    np.testing.assert_allclose(arc.snapshot(-1).position, last.position, rtol=0, atol=1e-9 * scale)


def test_export_mpirun_two_ranks_peri(tmp_path):
    """mpirun -np 2 lmp -in: PERI positions agree with the serial API run to 1e-9; (MACHDYN
    ULSPH differs at 1e-4 after 200 impact steps: the sums run in a different order on 2
    ranks and the plastic impact amplifies round-off; see the slow test below)."""
    api, imported, _ = _export_and_run(tmp_path, "lammps-peri", {}, np_=2)
    scale = np.abs(api.final.position).max()
    assert np.abs(imported[-1].position - api.final.position).max() <= 1e-9 * scale


def test_export_refuses_non_lammps_options(tmp_path):
    from rubblebridge_lammps.export import export_lammps

    from rubblebridge.backends import SolverOptions

    with pytest.raises(InputError, match="lammps-smd or lammps-peri"):
        export_lammps(tiny_impact(n_side=3), SolverOptions(), None, tmp_path)


def test_import_missing_dump(tmp_path):
    from rubblebridge_lammps.export import import_dumps

    with pytest.raises(InputError, match="does not exist"):
        import_dumps([tmp_path / "nope.lammpstrj"], tmp_path / "x.h5")


# --------------------------------------------------------------------------- MPI (slow)

_MPI_SCRIPT = r"""
import sys, numpy as np
sys.path.insert(0, {tests!r})
from mpi4py import MPI
import rubblebridge
from rubblebridge.backends import StageContext
from pathlib import Path
from conformance import tiny_impact
setup = tiny_impact()
# G = 1: gravity ~ 1e5 m/s^2; far stronger pulls break PERI bonds differently on 1 and 2 ranks
# (bond breaking is a threshold that amplifies the round-off of the reordered sums)
g = rubblebridge.backend("gravity", "direct", G=1.0, softening=0.01, t_ramp=0.0)
snaps = []
ctx = StageContext(workdir=Path({wd!r}), progress=False, snapshot_sink=snaps.append)
r = rubblebridge.backend("solver", {engine!r}, t_end=5e-4, n_snapshots=2).run(setup, g, ctx)
if MPI.COMM_WORLD.Get_rank() == 0:
    worst = 0.0
    for s in snaps:
        a, _ = g.compute(s.position, setup.body.mass)
        worst = max(worst, np.abs(s.gravity_acceleration - a).max() / np.abs(a).max())
    np.save({out!r}, np.r_[worst, r.summary["n_ranks"], len(snaps), s.position.ravel()])
"""


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["lammps-smd", "lammps-peri"])
def test_mpirun_two_ranks_gravity(tmp_path, engine):
    """mpirun -np 2 python: gravity gathered across ranks equals direct (1e-12); the trajectory
    agrees with the serial one (1e-4 relative; see below why not bitwise)."""
    tests = str(Path(__file__).resolve().parents[2])
    res = {}
    for np_ in (1, 2):
        script = tmp_path / f"run{np_}.py"
        out = tmp_path / f"out{np_}.npy"
        script.write_text(_MPI_SCRIPT.format(tests=tests, wd=str(tmp_path / f"w{np_}"), out=str(out), engine=engine))
        cmd = [sys.executable, str(script)]
        if np_ > 1:
            cmd = [str(BIN / "mpirun"), "-np", str(np_)] + cmd
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
        res[np_] = np.load(out)
    assert res[2][1] == 2 and res[2][2] == 3
    assert res[1][0] <= 1e-12 and res[2][0] <= 1e-12
    x1, x2 = res[1][3:], res[2][3:]
    # not bitwise: 2 ranks sum in another order and the yield / bond-breaking thresholds of an
    # impact amplify round-off (measured 5e-6 relative for ULSPH, 1e-22 m for PERI without breaking)
    assert np.abs(x1 - x2).max() <= 1e-4 * np.abs(x1).max()


def test_cli_import_writes_analysable_archive(tmp_path):
    from rubblebridge.archive import Archive
    from rubblebridge.cli import main

    _, imported, out = _export_and_run(tmp_path, "lammps-smd", {})
    h5 = tmp_path / "imported.h5"
    assert main(["import", "lammps", str(out / "dump.impact.lammpstrj"), "--output", str(h5)]) == 0
    arc = Archive(h5)
    assert arc.n_snapshots() == len(imported)
    setup = arc.read_stage("impact")
    assert setup.body.n == imported[0].position.shape[0]


_RUN_FILE = """
seed = 7
name = "lammps_export_test"
[pebbles]
n = 40
alpha = 2.5
r_min = 1.5
r_max = 3.0
[aggregate]
backend = "rebound"
allow_unsettled = true
[shape]
kind = "sphere"
radius = 5.0
[excise]
[fill]
backend = "lattice"
dx = 0.7
bulk_porosity = 0.40
[impact]
radius = 0.7
speed = 3000.0
[solver]
backend = "lammps-smd"
t_end = 1e-3
n_snapshots = 2
[gravity]
backend = "kdtree"
[analysis]
"""


@pytest.mark.slow
def test_cli_export_run_file_runs_with_mpirun(tmp_path):
    """rubblebridge export lammps RUN_FILE OUT, then mpirun -np 2 lmp -in in.impact, then import."""
    from rubblebridge.cli import main

    rf = tmp_path / "run.toml"
    rf.write_text(_RUN_FILE)
    out = tmp_path / "out"
    assert main(["export", "lammps", str(rf), str(out)]) == 0
    assert "self-gravity: none" in (out / "README.txt").read_text().lower() or \
        "Self-gravity: none" in (out / "README.txt").read_text()
    p = subprocess.run([str(BIN / "mpirun"), "-np", "2", str(BIN / "lmp"), "-in", "in.impact", "-screen", "none"],
                       cwd=out, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:]
    assert main(["import", "lammps", str(out / "dump.impact.lammpstrj"), "--output", str(tmp_path / "r.h5")]) == 0


_MPI_EXPORT_SCRIPT = r"""
import sys, numpy as np
sys.path.insert(0, {tests!r})
from mpi4py import MPI
import rubblebridge
from rubblebridge.backends import StageContext
from pathlib import Path
from conformance import tiny_impact
from rubblebridge_lammps.export import export_lammps
setup = tiny_impact()
solver = rubblebridge.backend("solver", "lammps-smd", t_end=1.0, n_snapshots=1, max_steps=200)
r = solver.run(setup, None, StageContext(workdir=Path({wd!r}), progress=False))
if MPI.COMM_WORLD.Get_rank() == 0:
    np.save({out!r}, r.final.position)
    export_lammps(setup, solver.options, None, {exp!r}, n_steps=200, dump_every=100)
"""


@pytest.mark.slow
def test_export_mpirun_matches_mpirun_api(tmp_path):
    """mpirun -np 2 lmp -in in.impact equals the Python-API run on 2 ranks bitwise (ULSPH impact,
    200 steps); against a serial run it differs by round-off amplified by yielding (~1e-4)."""
    from rubblebridge_lammps.export import read_dumps

    script = tmp_path / "api.py"
    exp = tmp_path / "export"
    script.write_text(_MPI_EXPORT_SCRIPT.format(tests=str(Path(__file__).resolve().parents[2]), wd=str(tmp_path / "w"),
                                                out=str(tmp_path / "api.npy"), exp=str(exp)))
    p = subprocess.run([str(BIN / "mpirun"), "-np", "2", sys.executable, str(script)], capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    p = subprocess.run([str(BIN / "mpirun"), "-np", "2", str(BIN / "lmp"), "-in", "in.impact", "-screen", "none"],
                       cwd=exp, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:]
    x_api = np.load(tmp_path / "api.npy")
    last = read_dumps([exp / "dump.impact.lammpstrj"])[-1]
    assert last.step == 200
    assert np.abs(last.position - x_api).max() <= 1e-9 * np.abs(x_api).max()
