"""lammps-peri: the energy of the bonds pair peri/pmb breaks (fix rubble/peri/bonds of the
compiled plugin) closes the energy budget of the ``conservation`` problem; without it, or
with only the energy stored in the bonds at the break, the budget fails."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("lammps")
pytest.importorskip("mpi4py")

from rubblebridge.verify import get_problem  # noqa: E402

BIN = Path(sys.prefix) / "bin"


def _solve(name: str, engine: str = "lammps-peri"):
    prob = get_problem(name)
    setup, overrides, gravity = prob.setup(engine)
    with tempfile.TemporaryDirectory() as d:
        snaps, res = prob.solve(engine, setup, overrides, gravity, Path(d))
    return prob, setup, snaps, res


def _plugin_or_skip():
    from rubblebridge_lammps.build import PluginBuildError, plugin_path

    try:
        plugin_path()
    except PluginBuildError as e:  # no compiler: the record says why (test_without_plugin_...)
        pytest.skip(str(e))


@pytest.fixture(scope="module")
def conservation_run():
    _plugin_or_skip()
    return _solve("conservation")


def _energy(prob, setup, snaps, res):
    return {r.quantity: r for r in prob.evaluate(snaps, res, setup)}["energy_change_rel"]


def test_broken_bond_energy_closes_the_budget(conservation_run):
    """KE + PE + E_broken is conserved to the problem's 3e-3 (measured 4.1e-4); bonds did break
    (measured 13265 bonds, E_broken 21 % of the initial energy; lattice micromodulus)."""
    prob, setup, snaps, res = conservation_run
    ts = res.timeseries
    e0 = ts["e_tot_J"][0]
    assert res.summary["n_bonds_broken"] == int(round(ts["n_bonds_broken"][-1]))
    assert ts["e_fracture_J"][-1] > 0.1 * e0      # the budget would miss > 10 % without it
    rec = _energy(prob, setup, snaps, res)
    assert rec.passed and rec.rel_error <= prob.tol_e, rec


def test_budget_fails_without_the_broken_bond_energy(conservation_run):
    """Broken on purpose: the energy of broken bonds left out (21 % lost), or only the energy
    stored in them at the break counted (2.0 %: their last force's half kick is missing)."""
    prob, setup, snaps, res = conservation_run
    ts = dict(res.timeseries)
    none = dict(ts)
    none.pop("e_fracture_J")
    rec = _energy(prob, setup, snaps, dataclasses.replace(res, timeseries=none))
    assert not rec.passed and rec.rel_error > 0.1, rec
    stored = dict(ts, e_fracture_J=ts["e_fracture_stored_J"])
    rec = _energy(prob, setup, snaps, dataclasses.replace(res, timeseries=stored))
    assert not rec.passed and rec.rel_error > 3 * prob.tol_e, rec


def test_bond_energy_is_the_pairs_expression():
    """The fix's per-bond energy is the pair's: summed over intact bonds it equals the pair
    energy LAMMPS tallies (no contacts, no breaks in the 1 m/s elastic wave) to round-off."""
    _plugin_or_skip()
    _, _, _, res = _solve("elastic_wave")
    ts = res.timeseries
    assert ts["n_bonds_broken"][-1] == 0 and ts["e_int_J"][-1] > 0
    assert np.abs(ts["e_bonds_J"] - ts["e_int_J"]).max() <= 1e-9 * ts["e_int_J"].max()


def test_without_plugin_the_record_fails_with_the_reason(monkeypatch):
    """No plugin (no compiler): lammps-peri still runs; the energy record fails and says the
    fracture energy is not counted (never a silent pass)."""
    from rubblebridge_lammps import build

    def no_build(*a, **k):
        raise build.PluginBuildError("no C++ compiler (set CXX or install g++) to build the LAMMPS plugin")

    monkeypatch.setattr(build, "plugin_path", no_build)
    prob, setup, snaps, res = _solve("conservation")
    assert "e_fracture_J" not in res.timeseries
    assert "no C++ compiler" in res.summary["e_fracture_uncounted"]
    rec = _energy(prob, setup, snaps, res)
    assert rec.passed is False and "fracture energy not counted" in rec.note


_MPI_SCRIPT = """
import json, tempfile
from pathlib import Path
from mpi4py import MPI
from rubblebridge.verify import get_problem
p = get_problem("conservation")
s, o, g = p.setup("lammps-peri")
snaps, res = p.solve("lammps-peri", s, {{**o, "micromodulus": "continuum"}}, g, Path(tempfile.mkdtemp()))
recs = {{r.quantity: r for r in p.evaluate(snaps, res, s)}}
if MPI.COMM_WORLD.Get_rank() == 0:
    Path({out!r}).write_text(json.dumps({{"e": list(res.timeseries["e_fracture_J"]),
        "n": res.summary["n_bonds_broken"], "ranks": res.summary["n_ranks"],
        "rel": recs["energy_change_rel"].rel_error}}))
"""


@pytest.mark.slow
def test_two_ranks_count_each_bond_once(tmp_path, conservation_run):
    """mpirun -np 2: the sum over ranks equals the serial tally (each bond once; measured
    equal to 1e-15) and the budget closes. Both runs use micromodulus = "continuum": with the
    lattice c the two runs agree to 2e-16 for four snapshots, then round-off in the order of
    the force sums flips 2 of 13265 threshold breaks in pair peri/pmb itself (not the tally),
    so the equality would test LAMMPS's dynamics, not the count."""
    import json

    prob = get_problem("conservation")
    setup, overrides, gravity = prob.setup("lammps-peri")
    with tempfile.TemporaryDirectory() as d:
        _, res = prob.solve("lammps-peri", setup, {**overrides, "micromodulus": "continuum"}, gravity, Path(d))
    out = tmp_path / "out.json"
    script = tmp_path / "run.py"
    script.write_text(_MPI_SCRIPT.format(out=str(out)))
    p = subprocess.run([str(BIN / "mpirun"), "-np", "2", sys.executable, str(script)], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    got = json.loads(out.read_text())
    assert got["ranks"] == 2 and got["n"] == res.summary["n_bonds_broken"]
    e1 = np.asarray(res.timeseries["e_fracture_J"])
    assert np.abs(np.asarray(got["e"]) - e1).max() <= 1e-9 * e1.max()
    assert got["rel"] <= 3e-3
