"""SWIFT and miluphcuda initial conditions: written from a run archive and a run file, read back
by each format's documented field names (and by swiftsimio / libconf, independent readers)."""

import io
import math
from pathlib import Path

import h5py
import libconf
import numpy as np
import pytest
import swiftsimio

from rubblebridge.archive import Archive
from rubblebridge.cli import main
from rubblebridge.exports.miluphcuda import draw_flaws, write_miluphcuda
from rubblebridge.exports.swift import KERNEL_GAMMA_CUBIC, write_swift
from rubblebridge.run import Run

TINY = Path(__file__).resolve().parents[1] / "data" / "tiny.toml"


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    out = tmp_path_factory.mktemp("ic") / "tiny.h5md"
    Run.from_toml(TINY, output=out, progress=False, overrides={"material.name": "olivine"}).execute(until="impact")
    return out


def test_swift_ics_read_back_equal(archive, tmp_path, capsys):
    out = tmp_path / "swift" / "tiny.hdf5"
    assert main(["export", "swift", str(archive), str(out)]) == 0
    assert capsys.readouterr().out.split() == [str(out), str(out.with_suffix(".yml"))]
    setup = Archive(archive).read_stage("impact")
    b = setup.body
    with h5py.File(out) as f:
        h, p = f["Header"].attrs, f["PartType0"]
        n = int(h["NumPart_Total"][0])
        assert n == b.n and list(h["NumPart_Total"][1:]) == [0] * 5 and int(h["NumFilesPerSnapshot"][0]) == 1
        assert int(h["Dimension"][0]) == 3 and int(h["Flag_Entropy_ICs"][0]) == 0
        box, shift = np.asarray(h["BoxSize"]), np.asarray(h["rubblebridge_shift_m"])
        x = p["Coordinates"][()]
        assert (x >= 0).all() and (x < box).all()                     # inside [0, BoxSize)
        np.testing.assert_allclose(x - shift, b.position, rtol=0, atol=1e-12 * box.max())
        np.testing.assert_array_equal(p["Velocities"][()], b.velocity)
        np.testing.assert_array_equal(p["Masses"][()], b.mass)
        np.testing.assert_array_equal(p["InternalEnergy"][()], b.energy)
        np.testing.assert_array_equal(p["Density"][()], b.density)
        np.testing.assert_allclose(p["SmoothingLength"][()] * KERNEL_GAMMA_CUBIC, 2 * b.h, rtol=1e-15)  # support 2h
        np.testing.assert_array_equal(p["ParticleIDs"][()], np.arange(1, b.n + 1))
        assert p["ParticleIDs"].dtype == np.uint64 and p["MaterialIDs"].dtype == np.int32
        np.testing.assert_array_equal(p["MaterialIDs"][()], np.full(b.n, 400))   # olivine -> ANEOS_forsterite
        assert f["Units"].attrs["Unit length in cgs (U_L)"][0] == 100.0
    d = swiftsimio.load(str(out))   # SWIFT's own Python reader, units included
    np.testing.assert_allclose(d.gas.coordinates.to("m").value - shift, b.position, atol=1e-12 * box.max())
    np.testing.assert_allclose(d.gas.velocities.to("m/s").value, b.velocity, rtol=1e-15)
    np.testing.assert_allclose(d.gas.internal_energy.to("J/kg").value, b.energy, rtol=1e-15, atol=0)
    np.testing.assert_array_equal(np.asarray(d.gas.material_ids), 400)
    yml = out.with_suffix(".yml").read_text()
    assert "planetary_use_ANEOS_forsterite: 1" in yml and "periodic: 0" in yml and "file_name: tiny.hdf5" in yml


def test_swift_material_ids_and_bad_input(archive, tmp_path, capsys):
    out = tmp_path / "b.hdf5"
    write_swift(archive, out, material_ids={"olivine": 103})
    with h5py.File(out) as f:
        assert set(f["PartType0/MaterialIDs"][()]) == {103}
    assert "planetary_use_Til_basalt: 1" in out.with_suffix(".yml").read_text()
    assert main(["export", "swift", str(archive), str(out), "--material-id", "olivine=7"]) == 2
    assert "not a SWIFT planetary material id" in capsys.readouterr().err
    assert main(["export", "swift", str(archive), str(out), "--material-id", "olivine"]) == 2
    assert "must be NAME=ID" in capsys.readouterr().err
    assert main(["export", "swift", str(archive), str(out), "--box-factor", "0.5"]) == 2
    assert "--box-factor = 0.5" in capsys.readouterr().err
    assert main(["export", "swift", str(tmp_path / "none.h5md"), str(out)]) == 2
    assert "no such run file or run archive" in capsys.readouterr().err


def test_miluphcuda_ics_read_back_equal(archive, tmp_path):
    out = tmp_path / "m" / "impact.0000.h5"
    paths = write_miluphcuda(archive, out)
    assert [p.name for p in paths] == ["impact.0000.h5", "impact.0000.cfg", "impact.0000.txt"]
    setup = Archive(archive).read_stage("impact")
    b, mat = setup.body, setup.materials[0]
    with h5py.File(out) as f:
        for name, want in [("x", b.position), ("v", b.velocity), ("m", b.mass), ("rho", b.density), ("e", b.energy),
                           ("sml", 2 * b.h), ("material_type", b.material_id)]:
            np.testing.assert_array_equal(f[name][()], want, err_msg=name)
        assert f["time"].shape == (1,) and f["deviatoric_stress"].shape == (b.n, 9)
        nof = f["activation_thresholds"][()]
        maxnof = int(f["maximum_number_of_flaws"][()])
        assert nof.shape == (b.n, maxnof)
        counts = (nof > 0).sum(axis=1)
        assert counts.min() >= 1                                    # every particle has a flaw
        # thresholds first, then -1 padding (miluphcuda counts the leading positive run)
        assert all((row[c:] == -1).all() and (row[:c] > 0).all() for row, c in zip(nof, counts))
        # the Benz & Asphaug set: the j-th weakest flaw of the body is ((j + 1) / (k V))^(1/m)
        eps = np.sort(nof[nof > 0])
        vol = float((b.mass / b.density).sum())
        np.testing.assert_allclose(eps, ((np.arange(eps.size) + 1) / (mat.weibull_k * vol)) ** (1 / mat.weibull_m),
                                   rtol=1e-12)
        assert b.n * math.log(b.n) / 2 < eps.size < 2 * b.n * math.log(b.n)   # ~ N ln N (coupon collector)
    cfg = libconf.load(io.open(out.with_suffix(".cfg"), encoding="utf-8"))   # an independent libconfig reader
    m0 = cfg["materials"][0]
    assert m0["ID"] == 0 and m0["name"] == "olivine" and m0["eos"]["type"] == 1
    assert m0["eos"]["bulk_modulus"] == pytest.approx(mat.rho0 * mat.C1 ** 2, rel=1e-15)
    assert m0["eos"]["friction_angle"] == pytest.approx(math.atan(mat.mu_i), rel=1e-15)
    assert all(isinstance(m0["eos"][k], float) for k in ("rho_0", "bulk_modulus", "n", "shear_modulus", "cohesion",
                                                          "yield_stress")) and isinstance(m0["sml"], float)
    assert f"MAX_NUM_FLAWS >= {maxnof}" in out.with_suffix(".txt").read_text()


def test_miluphcuda_from_a_run_file_and_bad_names(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)   # the run file's stages go to runs/tiny.h5md here
    out = tmp_path / "rf.0000.h5"
    assert main(["-q", "export", "miluphcuda", str(TINY), str(out), ]) == 0
    with h5py.File(out) as f:
        assert f["x"].shape[1] == 3 and set(f["material_type"][()]) == {0}
    assert main(["export", "miluphcuda", str(TINY), str(tmp_path / "rf.h5")]) == 2
    assert "must be named NAME.NNNN.h5" in capsys.readouterr().err


def test_flaw_draw_is_seeded_and_covers_every_particle():
    a = draw_flaws(10.0, 500, 4e35, 9.0, seed=3)
    b = draw_flaws(10.0, 500, 4e35, 9.0, seed=3)
    c = draw_flaws(10.0, 500, 4e35, 9.0, seed=4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))
    assert min(len(x) for x in a) >= 1
