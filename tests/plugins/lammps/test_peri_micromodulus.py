"""lammps-peri: the lattice-calibrated PMB micromodulus (``micromodulus = "lattice"``).

On a lattice the PMB bond family is a discrete sum; the continuum c = 18 K / (pi delta^4)
gives the simple cubic lattice (delta = 3.015 dx) a uniaxial-strain modulus C11 of 0.854 x
1.8 K, and the elastic wave runs 7.9 % slow. The calibrated c makes C11 = 1.8 K = K + 4G/3
(PMB: Poisson 1/4). Checked here: the lattice sums against brute-force sums over lattice
blocks and against the strain energy LAMMPS itself evaluates; the wave speed against
the verification tolerance and against the lattice's own dispersion relation.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from rubblebridge.errors import InputError
from rubblebridge.lattice import LatticeGrid, row_spacings, site_volume
from rubblebridge.model import OLIVINE

from rubblebridge_lammps import materials
from rubblebridge_lammps.options import LammpsPeriOptions

HORIZON = 3.015
K = OLIVINE.bulk_modulus


def _block(lattice: str, n: int) -> np.ndarray:
    """Sites (m, dx = 1) of a lattice block with whole periods, lower corner at the origin."""
    g = LatticeGrid(lattice, 1.0, 0, 0, 0, n, 2 * (n // 2), 2 * (n // 2))
    return g.positions()


def _brute_family(lattice: str, horizon: float):
    """The central site's partners in a finite block, found by a k-d tree (not by the
    index enumeration of materials.pmb_bond_family), with LAMMPS's volume scale."""
    x = _block(lattice, 16)
    centre = x[np.argmin(np.linalg.norm(x - x.mean(0), axis=1))]
    tree = cKDTree(x)
    idx = [j for j in tree.query_ball_point(centre, horizon * (1 + 1e-9))
           if 0 < np.sum((x[j] - centre) ** 2) <= horizon ** 2]
    xi = x[idx] - centre
    r = np.linalg.norm(xi, axis=1)
    half = 0.5   # half_lc, lc = dx; the expression of pair_peri_pmb.cpp
    lam = np.where(np.abs(r - horizon) <= half, (-1.0 / (2 * half)) * r + (1.0 + (horizon - half) / (2 * half)), 1.0)
    return xi, r, lam


@pytest.mark.parametrize("lattice", ["cubic", "hcp"])
def test_lattice_sums_match_a_brute_force_sum(lattice):
    """S_M = (1/2) sum lam xi (xi_x/xi)^4 and the partner count from an independent search."""
    sums = materials.pmb_lattice_sums(lattice, HORIZON)
    xi, r, lam = _brute_family(lattice, HORIZON)
    assert sums.n_partners == r.size == {"cubic": 122, "hcp": 158}[lattice]
    assert sums.modulus == pytest.approx(0.5 * np.sum(lam * r * (xi[:, 0] / r) ** 4), rel=1e-12)
    assert sums.fracture == pytest.approx(0.25 * np.sum(lam * r * np.abs(xi[:, 0])), rel=1e-12)


@pytest.mark.parametrize("lattice", ["cubic", "hcp"])
def test_fracture_sum_is_the_energy_of_the_bonds_across_a_plane(lattice):
    """G0 = c s0^2 V dx^2 S_G: the bonds crossing a plane x = const (counted pair by pair in a
    block, (1/2) c lam s0^2 xi V^2 each, per unit area) hold that energy at stretch s0."""
    sums = materials.pmb_lattice_sums(lattice, HORIZON)
    V = site_volume(1.0, lattice)
    x = _block(lattice, 20)
    _, sy, sz = row_spacings(1.0, lattice)
    ly, lz = 6 * sy, 6 * sz                 # whole periods of the lattice in y and z
    y0, z0 = x[:, 1].mean() - 0.5 * ly, x[:, 2].mean() - 0.5 * lz
    xp = np.floor(x[:, 0].mean()) + 0.25      # between site planes (x = multiples of dx / 2)
    win = (x[:, 1] >= y0 - 1e-9) & (x[:, 1] < y0 + ly - 1e-9) & (x[:, 2] >= z0 - 1e-9) & \
          (x[:, 2] < z0 + lz - 1e-9) & (x[:, 0] < xp) & (x[:, 0] > xp - HORIZON - 1)
    tree = cKDTree(x)
    e = 0.0
    for i in np.flatnonzero(win):
        for j in tree.query_ball_point(x[i], HORIZON * (1 + 1e-9)):
            r = np.linalg.norm(x[j] - x[i])
            if x[j, 0] > xp and r <= HORIZON:
                lam = HORIZON + 0.5 - r if abs(r - HORIZON) <= 0.5 else 1.0
                e += 0.5 * lam * r * V * V     # per c s0^2
    assert e / (ly * lz) == pytest.approx(V * sums.fracture, rel=1e-9)


def _lammps_c11(lattice: str, c: float) -> float:
    """C11 (Pa) of a periodic lattice block as LAMMPS peri/pmb evaluates it: strain energy
    density of a homogeneous uniaxial strain +-eps along x, (W(+) + W(-)) / eps^2."""
    pytest.importorskip("lammps")
    from rubblebridge_lammps._mpi import lammps_module

    lammps = lammps_module()
    ni, nj, nk = (9, 9, 9) if lattice == "cubic" else (9, 10, 10)
    g = LatticeGrid(lattice, 1.0, 0, 0, 0, ni, nj, nk)
    x = g.positions()
    sx, sy, sz = row_spacings(1.0, lattice)
    L = np.array([ni * sx, nj * sy, nk * sz])
    lo = -0.25 * np.array([sx, sy, sz])
    V = site_volume(1.0, lattice)
    eps = 1e-5
    with tempfile.TemporaryDirectory() as d:
        data = Path(d) / "lattice.data"
        lines = ["PMB lattice", "", f"{len(x)} atoms", "1 atom types", ""]
        lines += [f"{float(lo[a])!r} {float(lo[a] + L[a])!r} {n}lo {n}hi" for a, n in enumerate("xyz")]
        lines += ["", "Atoms # peri", ""]
        lines += [f"{i + 1} 1 {V!r} {OLIVINE.rho0!r} " + " ".join(repr(float(v)) for v in p) for i, p in enumerate(x)]
        data.write_text("\n".join(lines) + "\n")
        lmp = lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        try:
            for cmd in ["units si", "dimension 3", "boundary p p p", "atom_style peri", "atom_modify map array",
                        "lattice sc 1.0", f"read_data {data}", "neighbor 0.6 bin", "pair_style peri/pmb",
                        f"pair_coeff 1 1 {c!r} {HORIZON!r} 1.0 0.0", "thermo_style custom step pe",
                        "thermo_modify norm no", "run 0"]:
                lmp.command(cmd)
            w = []
            for f in (1 + eps, 1 / (1 + eps) * (1 - eps)):   # +eps, then from +eps to -eps
                lmp.command(f"change_box all x scale {f!r} remap")
                lmp.command("run 0")
                w.append(lmp.get_thermo("pe") / len(x))     # energy density (PERI tallies densities)
        finally:
            lmp.close()
    return (w[0] + w[1]) / eps ** 2


@pytest.mark.parametrize("lattice", ["cubic", "hcp"])
def test_lammps_c11_is_1p8_K_with_the_lattice_micromodulus(lattice):
    """The calibrated c gives LAMMPS's own strain energy C11 = 1.8 K; the continuum c misses it
    (sc 0.854, hcp 0.852: the check fails for the old micromodulus)."""
    lat = materials.pmb_micromodulus(OLIVINE, LammpsPeriOptions(), 1.0, lattice)[0]
    cont = materials.pmb_micromodulus(OLIVINE, LammpsPeriOptions(micromodulus="continuum"), 1.0, lattice)[0]
    # tolerance: the cubic term of the bond energy is cancelled by +-eps; the rest is O(eps^2)
    assert _lammps_c11(lattice, lat) == pytest.approx(1.8 * K, rel=1e-6)
    ratio = _lammps_c11(lattice, cont) / (1.8 * K)
    assert ratio == pytest.approx({"cubic": 0.85401, "hcp": 0.85230}[lattice], abs=1e-4)


def test_detect_lattice():
    assert materials.detect_lattice(_block("cubic", 8), 1.0) == "cubic"
    assert materials.detect_lattice(_block("hcp", 8), 1.0) == "hcp"
    assert materials.detect_lattice(_block("cubic", 8) * 1.3, 1.0) is None      # spacing not dx
    rng = np.random.default_rng(1)
    assert materials.detect_lattice(rng.uniform(0, 8, (512, 3)), 1.0) is None   # no lattice


def test_micromodulus_option():
    with pytest.raises(InputError, match=r"micromodulus = 'exact'.*\['lattice', 'continuum'\]"):
        LammpsPeriOptions(micromodulus="exact")
    o = LammpsPeriOptions()
    assert o.micromodulus == "lattice"
    # unknown lattice: the continuum value, and the note says so
    c, sums, how = materials.pmb_micromodulus(OLIVINE, o, 1.0, None)
    assert sums is None and c == pytest.approx(18 * K / (math.pi * HORIZON ** 4)) and "neither" in how


def test_fracture_energy_route_sums_the_same_bond_family():
    """s0 from G0 with the lattice c: c s0^2 V dx^2 S_G = G0 exactly; the continuum s0 with the
    lattice c would give a G0 0.75 % high (sc)."""
    G0, dx = 100.0, 1.0
    o = LammpsPeriOptions(fracture_energy=G0)
    m = materials.peri(OLIVINE, o, dx, "cubic", 1.0)
    c, _, s0, _ = (float(v) for v in m.coeff.split())
    S = materials.pmb_lattice_sums("cubic", HORIZON)
    assert c * s0 ** 2 * S.fracture == pytest.approx(G0, rel=1e-12)
    s0_cont = math.sqrt(5 * G0 / (9 * K * HORIZON))
    assert c * s0_cont ** 2 * S.fracture / G0 == pytest.approx(1.0075, abs=2e-4)


def _wave(micromodulus: str):
    from rubblebridge.verify import get_problem

    prob = get_problem("elastic_wave")
    setup, overrides, gravity = prob.setup("lammps-peri")
    with tempfile.TemporaryDirectory() as d:
        snaps, res = prob.solve("lammps-peri", setup, {**overrides, "micromodulus": micromodulus}, gravity, Path(d))
    return prob, prob.evaluate(snaps, res, setup)[0]


def _dispersion_speed(sigma: float) -> float:
    """Group velocity / c_L of the discrete PMB chain (sc, x axis) averaged over the energy
    spectrum exp(-k^2 sigma^2) of the Gaussian pulse (sigma in dx):
    rho w^2 = sum_j c lam V (xi_x^2 / xi^3)(1 - cos k xi_x)."""
    xi, lam = materials.pmb_bond_family("cubic", HORIZON)
    r = np.linalg.norm(xi, axis=1)
    k = np.linspace(1e-4, 6.0 / sigma, 4000)
    w = np.sqrt((lam * xi[:, 0] ** 2 / r ** 3 * (1 - np.cos(np.outer(k, xi[:, 0])))).sum(1)
                / materials.pmb_lattice_sums("cubic", HORIZON).modulus)
    wt = np.exp(-(k * sigma) ** 2)
    return float(np.sum(np.gradient(w, k) * wt) / np.sum(wt))


@pytest.mark.slow
def test_elastic_wave_passes_with_lattice_and_fails_with_continuum():
    """elastic_wave (tol 2 %): lattice c passes and runs at the lattice's dispersive group
    speed (0.37 % below c_L for the 8 dx pulse; to 0.1 %, the centroid fit of 12 snapshots);
    the continuum c fails (7.9 % slow)."""
    pytest.importorskip("lammps")
    prob, rec = _wave("lattice")
    assert rec.passed, rec
    assert rec.value / rec.expected == pytest.approx(_dispersion_speed(prob.sigma_dx), abs=1e-3)
    _, rec_c = _wave("continuum")
    assert not rec_c.passed
    assert rec_c.value / rec_c.expected == pytest.approx(
        math.sqrt(0.85401) * _dispersion_speed(prob.sigma_dx), abs=1e-3)


def _filler_body(lattice: str):
    """A porous rubble pile (40 pebbles, R = 6 m) from the real ``lattice`` filler."""
    import logging

    import rubblebridge
    from rubblebridge.backends import StageContext
    from rubblebridge.model import GRAZING, INSIDE, Excised
    from rubblebridge.shapes import Shape

    R, rng = 6.0, np.random.default_rng(3)
    c = rng.uniform(-R, R, (400, 3))
    c = c[np.linalg.norm(c, axis=1) < R][:40]
    r = rng.uniform(0.2 * R, 0.5 * R, len(c))
    status = np.where(np.linalg.norm(c, axis=1) + r <= R, INSIDE, GRAZING).astype(np.int8)
    ex = Excised(shape=Shape.sphere(R), position=c, radius=r, status=status, inside_volume=4 / 3 * np.pi * r ** 3,
                 equivalent_radius=r, pebble_id=np.arange(len(r), dtype=np.int32))
    f = rubblebridge.backend("filler", "lattice", dx=1.0, h_factor=1.0, bulk_porosity=0.3, profile="solid-inside",
                             lattice=lattice)
    with tempfile.TemporaryDirectory() as d:
        return f.fill(ex, OLIVINE, StageContext(workdir=d, seed=3, progress=False, log=logging.getLogger("t")))


@pytest.mark.parametrize("lattice", ["cubic", "hcp"])
def test_layout_calibrates_for_the_fillers_lattice(lattice):
    """make_layout finds the filler's lattice in a porous body and writes the calibrated c
    (partner volume = the particles' volume, V_site of that lattice)."""
    import dataclasses

    from rubblebridge_lammps import script

    from rubblebridge.verify.setups import make_setup

    body = _filler_body(lattice)
    setup = dataclasses.replace(make_setup(np.asarray(body.position), 1.0, OLIVINE), body=body)
    o = LammpsPeriOptions(t_end=1e-4, n_snapshots=1)
    lay = script.make_layout(setup, "peri", o)
    c = float(lay.coeffs[0].split()[2])
    sums = materials.pmb_lattice_sums(lattice, HORIZON)
    assert c * site_volume(1.0, lattice) * sums.modulus == pytest.approx(1.8 * K, rel=1e-12)


def test_export_carries_the_calibrated_c(tmp_path):
    """`rubblebridge export lammps` (export_lammps) writes the same pair_coeff c as the run."""
    pytest.importorskip("lammps")
    import rubblebridge
    from conformance import tiny_impact
    from rubblebridge_lammps import script
    from rubblebridge_lammps.export import export_lammps

    setup = tiny_impact()
    solver = rubblebridge.backend("solver", "lammps-peri", t_end=1e-4, n_snapshots=1)
    export_lammps(setup, solver.options, None, tmp_path, n_steps=1)
    lines = [ln.split() for ln in (tmp_path / "in.impact").read_text().splitlines() if ln.startswith("pair_coeff")]
    c_run = materials.pmb_micromodulus(OLIVINE, solver.options, setup.body.spacing, "cubic", 1.0)[0]
    assert lines and {float(f[3]) for f in lines} == {c_run}
    assert [" ".join(f[1:]) for f in lines] == list(script.make_layout(setup, "peri", solver.options).coeffs)
