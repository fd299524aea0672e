"""lammps-smd snapshots carry the stress MACHDYN computed: pressure (Pa, compression > 0) and
deviatoric stress S (N, 3, 3) Pa, with the real LAMMPS (MAPPING.md "Stress in snapshots").

* A periodic block at rest compressed to rho = 1.01 rho0: p equals the ULSPH Tait EOS of the
  mapping, p = (K / n)((rho / rho0)^n - 1), K = rho0 C1^2, n = 4 S1 - 1, to rounding (the state
  does not change: uniform, periodic, at rest), S = 0; with the sign convention flipped the check
  fails. Without gradient correction ``compute smd/ulsph/stress`` (MACHDYN's own stress tensor)
  gives the same p to rounding; with it the compute holds sigma K (1.058 sigma here).
* Uniaxial-strain compression (the ``collins_intact_uniaxial`` column): interior S is
  uniaxial, S_yy = S_zz = -S_xx / 2 with S_xx < 0, von Mises sigma_eq <= Y = Y_i0 (MACHDYN's
  constant yield), and sigma_eq >= Y - 2 G eps_dot dt (MACHDYN's return leaves the deviator
  within one elastic increment below the cap: its ``LinearPlasticStrength`` returns the stress
  change, not a rate, so the return moves S by the fraction dt / 1 s and S stays at the last
  elastic trial below Y). Flipped sign fails.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import rubblebridge
from rubblebridge.backends import StageContext
from rubblebridge.model import OLIVINE
from rubblebridge.physics import strength as stren
from rubblebridge.verify.setups import column, make_setup
from rubblebridge.verify.strength import CollinsIntactProblem

pytest.importorskip("lammps")
pytest.importorskip("mpi4py")

from rubblebridge_lammps import engine, smd_stress  # noqa: E402

MU = 0.01   # rho = (1 + MU) rho0


def _tait(rho, mat=OLIVINE):
    K, n = mat.rho0 * mat.C1**2, 4.0 * mat.S1 - 1.0
    return K / n * ((rho / mat.rho0) ** n - 1.0)


def _run(setup, tmp_path, grab=None, **opts):
    snaps = []
    ctx = StageContext(workdir=Path(tmp_path), progress=False, snapshot_sink=snaps.append)
    res = rubblebridge.backend("solver", "lammps-smd", **opts).run(setup, None, ctx)
    return snaps, res


def _block():
    pos, _ = column(8, 1.0, 8)
    return make_setup(pos, 1.0, OLIVINE, density=OLIVINE.rho0 * (1 + MU), periodic=(True,) * 3,
                      box=((0.0, 0.0, 0.0), (8.0, 8.0, 8.0)))


def check_compressed_block(snaps) -> None:
    """p = Tait(rho) > 0 (rel 1e-12: rounding of the same expression) and |S| <= 1e-9 p."""
    for s in snaps:
        assert np.allclose(s.density, OLIVINE.rho0 * (1 + MU), rtol=1e-12, atol=0)
        expected = _tait(s.density)
        assert expected.min() > 1.2e9                       # 1.25 GPa at mu = 0.01
        assert np.abs(s.pressure - expected).max() <= 1e-12 * expected.max()
        assert np.abs(s.deviatoric_stress).max() <= 1e-9 * expected.max()


def check_uniaxial_compression(snaps, setup, problem, dt_max) -> None:
    """Interior deviator of the uniaxial-strain path: uniaxial shape, compressive along x, von Mises
    between Y - (one elastic increment) and Y; p > 0 and rising."""
    mat = problem.material()
    Y, G = mat.Y_i0, mat.shear_modulus
    inc = 2.0 * G * problem.eps_dot0 * dt_max * 1.06   # + 6 % plain-gradient normalisation of d
    sel = problem.interior
    late = [s for s in snaps if problem.strain(s, setup) * 2.0 * G > 2.0 * Y]   # well past yield
    assert len(late) >= 10
    p_prev = 0.0
    for s in late:
        S = s.deviatoric_stress[sel]
        sxx, syy, szz = S[:, 0, 0], S[:, 1, 1], S[:, 2, 2]
        assert sxx.max() < 0.0
        np.testing.assert_allclose(syy, -0.5 * sxx, rtol=1e-6)
        np.testing.assert_allclose(szz, -0.5 * sxx, rtol=1e-6)
        vm = stren.von_mises(S)
        assert vm.max() <= Y * (1 + 1e-9)
        assert vm.min() >= Y - inc
        p = float(np.mean(s.pressure[sel]))
        assert p > p_prev
        p_prev = p


def test_compressed_block_pressure_is_machdyn_tait(tmp_path):
    snaps, _ = _run(_block(), tmp_path / "a", t_end=2e-4, n_snapshots=2)
    assert len(snaps) == 3 and snaps[-1].step > 0
    check_compressed_block(snaps)


def test_compressed_block_check_fails_with_sign_flipped(tmp_path, monkeypatch):
    monkeypatch.setattr(smd_stress, "MACHDYN_TENSION_POSITIVE", False)
    snaps, _ = _run(_block(), tmp_path / "a", t_end=1e-4, n_snapshots=1)
    assert snaps[-1].pressure.max() < 0
    with pytest.raises(AssertionError):
        check_compressed_block(snaps)


def record_machdyn_stress(monkeypatch) -> list:
    """A list that receives, at every snapshot of lammps-smd, MACHDYN's stress tensor (compute
    smd/ulsph/stress, (n, 7)) by atom id (serial runs: every atom is local)."""
    raw = []
    orig = engine.Runner.snapshot

    def snapshot(self):
        r = np.empty((self.n, 7))
        r[self.s.atom("id").astype(np.int64) - 1] = self.s.compute_array(engine.script.STRESS_COMPUTE)
        raw.append(r)
        return orig(self)

    monkeypatch.setattr(engine.Runner, "snapshot", snapshot)
    return raw


@pytest.mark.parametrize("gc,ratio,rtol", [(False, 1.0, 1e-11), (True, 1.0580452736822, 1e-6)])
def test_compute_ulsph_stress_is_machdyn_stress(tmp_path, monkeypatch, gc, ratio, rtol):
    """MACHDYN's own stress tensor (compute smd/ulsph/stress, read here beside the snapshot): its
    -tr/3 equals the snapshot p to rounding without gradient correction; with it the compute holds
    sigma K, K = 1 / 0.945 I on this lattice (why the engine reads the EOS and the stored deviator)."""
    raw = record_machdyn_stress(monkeypatch)
    snaps, _ = _run(_block(), tmp_path / "a", t_end=1e-4, n_snapshots=1, gradient_correction=gc)
    for s, r in zip(snaps, raw):
        p_compute = -(r[:, 0] + r[:, 1] + r[:, 2]) / 3.0
        np.testing.assert_allclose(p_compute, ratio * s.pressure, rtol=rtol)


def _uniaxial(tmp_path, **extra):
    pr = CollinsIntactProblem()
    setup, opts, _ = pr.setup("lammps-smd")
    snaps, res = _run(setup, tmp_path, **opts, **extra)
    return pr, setup, snaps, float(np.max(res.timeseries["dt_s"]))


def test_uniaxial_strain_deviator_under_von_mises_cap(tmp_path):
    pr, setup, snaps, dt_max = _uniaxial(tmp_path / "a")
    check_uniaxial_compression(snaps, setup, pr, dt_max)
    # the flipped convention fails the same check
    flipped = [dataclasses.replace(s, pressure=-s.pressure, deviatoric_stress=-s.deviatoric_stress)
               for s in snaps]
    with pytest.raises(AssertionError):
        check_uniaxial_compression(flipped, setup, pr, dt_max)


def test_uniaxial_deviator_is_machdyn_stress_tensor(tmp_path, monkeypatch):
    """Without gradient correction the snapshot S equals the deviator of MACHDYN's stress tensor
    (compute smd/ulsph/stress) to rounding on the uniaxial path, and its p lags the snapshot's
    EOS p by at most one step's compression (the tensor is from the step's force evaluation,
    the density from after the step): |dp| <= K_eff eps_dot dt_max."""
    raw = record_machdyn_stress(monkeypatch)
    pr, setup, snaps, dt_max = _uniaxial(tmp_path / "a", gradient_correction=False)
    sel = pr.interior
    K_eff = OLIVINE.rho0 * OLIVINE.C1**2 * 1.5      # Tait dp/dmu at p = 3.2 GPa: K (rho/rho0)^(n-1) < 1.5 K
    for s, r in zip(snaps[1:], raw[1:]):
        p_c, S_c = smd_stress.machdyn_stress(r)
        scale = max(1.0, float(np.abs(s.deviatoric_stress[sel]).max()))
        assert np.abs(S_c[sel] - s.deviatoric_stress[sel]).max() <= 1e-9 * scale
        assert np.abs(p_c[sel] - s.pressure[sel]).max() <= K_eff * pr.eps_dot0 * dt_max


def test_tlsph_stress_from_compute(tmp_path, monkeypatch):
    """TLSPH (tiny impact; TLSPH runs no column problem, MAPPING.md): S is the traceless part of
    compute smd/tlsph/stress, and MACHDYN's own von Mises column equals sqrt(3/2 S:S) of the
    snapshot's S (catches a column mix-up); p = -tr(sigma)/3 of the compute."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))   # tests/: conformance
    from conformance import tiny_impact  # noqa: PLC0415

    raw = record_machdyn_stress(monkeypatch)
    snaps, _ = _run(tiny_impact(), tmp_path / "a", t_end=1e-3, n_snapshots=2, pair_style="tlsph", failure=False)
    s, r = snaps[-1], raw[-1]
    vm = stren.von_mises(s.deviatoric_stress)
    assert vm.max() > 1e6                                       # the impact loads the target
    np.testing.assert_allclose(vm, r[:, 6], rtol=1e-9, atol=1e-9 * vm.max())
    np.testing.assert_allclose(s.pressure, -(r[:, 0] + r[:, 1] + r[:, 2]) / 3.0, rtol=1e-12,
                               atol=1e-12 * np.abs(s.pressure).max())
    assert np.abs(np.trace(s.deviatoric_stress, axis1=1, axis2=2)).max() <= 1e-9 * vm.max()


def test_export_tlsph_dumps_carry_the_stress(tmp_path):
    """lmp -in in.impact (TLSPH) dumps compute smd/tlsph/stress; the imported snapshot's p and S
    equal the Python-API run's after 200 steps (the positions agree to 1e-9 there)."""
    import subprocess
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))   # tests/: conformance
    from conformance import tiny_impact  # noqa: PLC0415
    from rubblebridge_lammps.export import export_lammps, read_dumps  # noqa: PLC0415

    setup = tiny_impact()
    solver = rubblebridge.backend("solver", "lammps-smd", t_end=1.0, n_snapshots=1, max_steps=200,
                                  pair_style="tlsph")
    api = solver.run(setup, None, StageContext(workdir=tmp_path / "api", progress=False))
    out = tmp_path / "export"
    export_lammps(setup, solver.options, None, out, n_steps=200, dump_every=100)
    p = subprocess.run([str(Path(sys.prefix) / "bin" / "lmp"), "-in", "in.impact", "-screen", "none"], cwd=out,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    last = read_dumps([out / "dump.impact.lammpstrj"])[-1]
    assert last.step == api.final.step == 200
    ps = np.abs(api.final.pressure).max()
    assert ps > 1e6
    np.testing.assert_allclose(last.pressure, api.final.pressure, rtol=0, atol=1e-6 * ps)
    np.testing.assert_allclose(last.deviatoric_stress, api.final.deviatoric_stress, rtol=0, atol=1e-6 * ps)
