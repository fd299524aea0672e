"""Initial conditions for miluphcuda (``rubblebridge export miluphcuda SOURCE NAME.0000.h5``).

Layout (miluphcuda ``src/io.cu:read_particles_from_file``, HDF5 input with ``-X``; master
2026-07): every dataset at the root, SI (miluphcuda has no unit system; its material files and
``c_gravity`` are SI, ``material-config/CREATE-MATERIAL-CONFIG.md``). ``-f NAME.0000 -X`` reads
``NAME.0000.h5`` (the step is parsed from the extension; no plain-text ``NAME.0000`` may sit
beside it, or its lines are counted instead).

- always: ``x``, ``v`` (N, 3) m, m/s; ``m`` kg; ``material_type`` (int, 0..n-1, the
  ``ID`` of ``material.cfg``); ``time`` (1,) s;
- ``INTEGRATE_DENSITY``: ``rho`` kg/m^3; ``INTEGRATE_ENERGY``: ``e`` J/kg;
- ``READ_INITIAL_SML_FROM_PARTICLE_FILE`` / ``VARIABLE_SML``: ``sml`` and ``sml_initial`` m, the
  kernel's full reach (miluphcuda's cubic spline vanishes at r = sml, ``src/kernel.cu``), i.e.
  2 h of rubblebridge's cubic B-spline;
- ``FRAGMENTATION``: ``number_of_activated_flaws`` (int), ``DIM_root_of_damage_tensile``
  (D^(1/3)), ``maximum_number_of_flaws`` (int), ``activation_thresholds`` (N, max) padded with
  -1. Flaws as miluphcuda's own generator draws them (``test_cases/nakamura/input/weibullit.c``,
  Benz & Asphaug 1994): thresholds eps_j = ((j + 1) / (k V))^(1/m), j = 0, 1, ..., V the
  material's volume, each given to a random particle until every particle has one (about
  N ln N flaws), seeded by the material's ``flaw_seed``. rubblebridge's own engines draw a
  particle's flaws from a hash of its id instead: the distribution is the same, the particles
  that get the weakest flaws differ;
- ``SOLID``: ``deviatoric_stress`` (N, 9) zeros; ``PALPHA_POROSITY``: ``alpha_jutzi`` 1 (the
  pebbles' porosity is resolved as voids, the matrix is solid), ``p`` 0,
  ``DIM_root_of_damage_porjutzi`` 0.

``NAME.0000.cfg`` beside it is a libconfig ``material.cfg`` of the materials: rubblebridge's
Mie-Grueneisen EOS has no miluphcuda counterpart; the nearest, a Murnaghan EOS (type 1) with the
same bulk modulus and pressure derivative at zero pressure (K0 = rho0 C1^2, n = 4 S1 - 1), is
written; strength as ``COLLINS_PLASTICITY`` (cohesion Y_i0, friction_angle atan(mu_i), damaged
Y_d0 and atan(mu_d), yield_stress Y_M); Weibull k, m as miluphcuda's informative
``fragmentation`` keys. ``NAME.0000.txt`` lists the compile-time switches it needs.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from ..constants import G_SI
from ..errors import InputError
from ..model import ImpactSetup
from .source import load_setup
from .write import atomic_h5, write_text

_NAME = re.compile(r"^(.+)\.(\d{4})\.h5$")


def draw_flaws(volume_m3: float, n: int, k: float, m: float, seed: int) -> list[np.ndarray]:
    """Benz & Asphaug (1994) flaws for ``n`` particles of total volume ``volume_m3``: thresholds
    ((j + 1) / (k V))^(1/m) handed to random particles until each has one; per particle, ascending."""
    rng = np.random.default_rng(seed)
    owners: list[np.ndarray] = []
    have = np.zeros(n, dtype=bool)
    drawn = 0
    while not have.all():
        batch = rng.integers(0, n, size=max(1024, n))
        owners.append(batch)
        have[batch] = True
        drawn += batch.size
    owner = np.concatenate(owners)
    # cut at the draw that gave the last particle its first flaw
    first = np.full(n, owner.size, dtype=np.int64)
    np.minimum.at(first, owner, np.arange(owner.size))
    owner = owner[: int(first.max()) + 1]
    eps = ((np.arange(owner.size) + 1.0) / (k * volume_m3)) ** (1.0 / m)
    order = np.argsort(owner, kind="stable")
    split = np.cumsum(np.bincount(owner, minlength=n))[:-1]
    return np.split(eps[order], split)


def _f(x: float) -> str:
    """A libconfig float: always with a decimal point or an exponent (``3`` would be an integer)."""
    return repr(float(x))


def _cfg(setup: ImpactSetup, sml: float, maxnof: int) -> str:
    out = ["# miluphcuda material.cfg written by rubblebridge export miluphcuda (SI units).",
           "global = {", f"    c_gravity = {_f(G_SI)};", "};", "materials = ("]
    for i, mt in enumerate(setup.materials):
        k0 = mt.rho0 * mt.C1 ** 2
        out += ["{" if i == 0 else ",{", f"    ID = {i};", f'    name = "{mt.name}";', f"    sml = {_f(sml)};",
                "    interactions = 50;", "    artificial_viscosity = { alpha = 1.0; beta = 2.0; };",
                "    eos = {",
                "        # Murnaghan, the Mie-Grueneisen Hugoniot's K0 = rho0 C1^2 and K0' = 4 S1 - 1 at p = 0",
                "        type = 1;", f"        rho_0 = {_f(mt.rho0)};", f"        bulk_modulus = {_f(k0)};",
                f"        n = {_f(4.0 * mt.S1 - 1.0)};", "        rho_limit = 0.9;",
                f"        shear_modulus = {_f(mt.shear_modulus)};",
                "        # COLLINS_PLASTICITY: Lundborg intact, Coulomb damaged (rubblebridge strength = collins)",
                f"        cohesion = {_f(mt.Y_i0)};", f"        friction_angle = {_f(math.atan(mt.mu_i))};",
                f"        cohesion_damaged = {_f(mt.Y_d0)};", f"        friction_angle_damaged = {_f(math.atan(mt.mu_d))};",
                f"        yield_stress = {_f(mt.Y_M)};", "    };"]
        if mt.tensile_failure == "grady-kipp":
            out += ["    fragmentation = {   # informative: miluphcuda reads the flaws from the particle file",
                    f"        weibull_k = {_f(mt.weibull_k)};", f"        weibull_m = {_f(mt.weibull_m)};",
                    f"        # at most {maxnof} flaws per particle: compile with MAX_NUM_FLAWS >= {maxnof}", "    };"]
        out.append("}")
    out += [");", ""]
    return "\n".join(out)


def write_miluphcuda(source: str | os.PathLike, out: str | os.PathLike) -> list[Path]:
    """Write ``out`` (``NAME.NNNN.h5``), ``NAME.NNNN.cfg`` (material.cfg) and ``NAME.NNNN.txt``
    (how to run it) for ``source`` (run file or run archive). Returns the three paths."""
    out = Path(out)
    if not _NAME.match(out.name):
        raise InputError(f"{out.name}: a miluphcuda HDF5 input must be named NAME.NNNN.h5 (-f NAME.NNNN -X reads "
                         "NAME.NNNN.h5), e.g. impact.0000.h5")
    setup = load_setup(source)
    b = setup.body
    nof = np.zeros(b.n, dtype=np.int32)
    flaws: list[np.ndarray] = [np.empty(0)] * b.n
    for i, mt in enumerate(setup.materials):
        sel = np.flatnonzero(b.material_id == i)
        if mt.tensile_failure != "grady-kipp" or sel.size == 0:
            continue
        vol = float((b.mass[sel] / b.density[sel]).sum())
        for j, f in zip(sel, draw_flaws(vol, sel.size, mt.weibull_k, mt.weibull_m, int(mt.flaw_seed))):
            flaws[j] = f
            nof[j] = f.size
    maxnof = int(max(1, nof.max()))
    thr = np.full((b.n, maxnof), -1.0)
    for j in np.flatnonzero(nof):
        thr[j, : nof[j]] = flaws[j]
    sml = 2.0 * b.h
    with atomic_h5(out) as f:
        f["x"], f["v"], f["m"] = b.position, b.velocity, b.mass
        f["rho"], f["e"] = b.density, b.energy
        f["sml"], f["sml_initial"] = sml, sml
        f["material_type"] = b.material_id.astype(np.int32)
        f["time"] = np.zeros(1)
        f["number_of_activated_flaws"] = np.ceil(nof * b.damage).astype(np.int32)
        f["DIM_root_of_damage_tensile"] = np.cbrt(b.damage)
        f["maximum_number_of_flaws"] = np.int32(maxnof)
        f["activation_thresholds"] = thr
        f["deviatoric_stress"] = np.zeros((b.n, 9))
        f["alpha_jutzi"], f["p"] = np.ones(b.n), np.zeros(b.n)
        f["DIM_root_of_damage_porjutzi"] = np.zeros(b.n)
        f.attrs["rubblebridge_particle_id"] = "row i is rubblebridge particle i + 1 (target, then projectile)"
    stem = out.name[: -len(".h5")]
    cfg = write_text(out.with_name(stem + ".cfg"), _cfg(setup, float(np.median(sml)), maxnof))
    howto = "\n".join([
        f"miluphcuda initial conditions written by rubblebridge: {b.n} particles "
        f"({int((b.body_id == 0).sum())} target, {int((b.body_id == 1).sum())} projectile), SI units.",
        f"Run: miluphcuda -f {stem} -X -m {cfg.name} ...   (no plain-text file named {stem} beside it)",
        "Compile (include/parameter.h): DIM 3, SOLID 1, INTEGRATE_DENSITY 1, INTEGRATE_ENERGY 1,",
        f"  READ_INITIAL_SML_FROM_PARTICLE_FILE 1, COLLINS_PLASTICITY 1, FRAGMENTATION 1, MAX_NUM_FLAWS >= {maxnof};",
        "  PALPHA_POROSITY optional (alpha_jutzi = 1: no micro-porosity; the voids are resolved).",
        "EOS: Murnaghan stands in for rubblebridge's Mie-Grueneisen (same K0 and K0'); a Tillotson or ANEOS",
        "  olivine needs its own parameters in the cfg (eos.type 2 / 7).",
        "Not carried over: Ivanov shear damage (eps_fc, B, p_c), erosion (eps_ero), the corrected kernel gradient.",
        ""])
    note = write_text(out.with_name(stem + ".txt"), howto)
    return [out, cfg, note]
