"""Initial conditions for SWIFT's planetary SPH (``rubblebridge export swift SOURCE OUT.hdf5``).

Layout (SWIFT documentation ``doc/RTD/source/InitialConditions/index.rst``; read by
``src/single_io.c:read_ic_single`` and ``src/hydro/Planetary/hydro_io.h:hydro_read_particles``,
SWIFT master 2026-07): one HDF5 file, GADGET-2 type 3.

- ``/Header`` attributes: ``BoxSize`` (3 doubles), ``NumPart_Total`` / ``NumPart_ThisFile`` (6,
  all particles are type 0), ``NumPart_Total_HighWord`` (6 zeros), ``MassTable`` (6 zeros),
  ``Flag_Entropy_ICs`` 0 (internal energies are given), ``NumFilesPerSnapshot`` 1,
  ``Dimension`` 3, ``Time`` 0; and ``rubblebridge_shift_m`` (ignored by SWIFT): the shift added to
  every position to bring the bodies inside [0, BoxSize).
- ``/Units``: the file is in SI (``Unit length in cgs (U_L)`` 100, ``U_M`` 1000, ``U_t`` 1,
  ``U_I`` 1, ``U_T`` 1); SWIFT converts to its internal units.
- ``/PartType0``: ``Coordinates`` (N, 3) m, ``Velocities`` (N, 3) m/s, ``Masses`` kg,
  ``SmoothingLength`` m, ``InternalEnergy`` J/kg, ``Density`` kg/m^3, ``ParticleIDs``
  (uint64, 1..N: the body's particle order, target then projectile), ``MaterialIDs`` (int32), each
  with SWIFT's snapshot unit attributes (``U_L exponent``, ...; ignored when SWIFT reads ICs,
  read by ``swiftsimio``).

SWIFT's ``SmoothingLength`` h has its kernel reach ``kernel_gamma h`` (cubic spline 1.825742,
``src/kernel_hydro.h``); rubblebridge's cubic B-spline reaches 2 h, so the same kernel support
is written: h_SWIFT = 2 h / 1.825742 (``--kernel-gamma`` for another SWIFT kernel).

Materials: SWIFT has no Mie-Grueneisen EOS and, in master, no strength or damage (those live on
the unreleased ``planetary_mix_strength`` branch); olivine maps to ``ANEOS_forsterite`` (400), the
Mg end-member of olivine, by default (``--material-id NAME=ID`` to choose another, e.g. a custom
Tillotson 190-199). ``OUT.yml`` beside the file lists what SWIFT must be given.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from ..errors import InputError
from .source import load_setup
from .write import atomic_h5, body_extent, write_text

KERNEL_GAMMA_CUBIC = 1.825742   # SWIFT src/kernel_hydro.h, cubic spline, 3-D
#: rubblebridge material name -> SWIFT planetary material id (equation_of_state.h)
DEFAULT_MATERIAL_IDS = {"olivine": 400, "olivine-thesis": 400}
SWIFT_MATERIAL_NAMES = {0: "idg_def", 100: "Til_iron", 101: "Til_granite", 102: "Til_water", 103: "Til_basalt",
                        104: "Til_ice", 200: "HM80_HHe", 201: "HM80_ice", 202: "HM80_rock", 300: "SESAME_iron",
                        301: "SESAME_basalt", 302: "SESAME_water", 303: "SS08_water", 400: "ANEOS_forsterite",
                        401: "ANEOS_iron", 402: "ANEOS_Fe85Si15",
                        **{190 + i: f"Til_custom_{i}" for i in range(10)}, **{900 + i: f"custom_{i}" for i in range(10)}}
#: dataset -> exponents of (mass, length, time) of its SI unit
_DIMENSIONS = {"Coordinates": (0, 1, 0), "Velocities": (0, 1, -1), "Masses": (1, 0, 0), "SmoothingLength": (0, 1, 0),
               "InternalEnergy": (0, 2, -2), "Density": (1, -3, 0), "ParticleIDs": (0, 0, 0), "MaterialIDs": (0, 0, 0)}
SI_UNITS_CGS = {"Unit length in cgs (U_L)": 100.0, "Unit mass in cgs (U_M)": 1000.0,
                "Unit time in cgs (U_t)": 1.0, "Unit current in cgs (U_I)": 1.0, "Unit temperature in cgs (U_T)": 1.0}


def write_swift(source: str | os.PathLike, out: str | os.PathLike, *, box_factor: float = 4.0,
                kernel_gamma: float = KERNEL_GAMMA_CUBIC, material_ids: dict[str, int] | None = None) -> list[Path]:
    """Write ``out`` (HDF5 ICs) and ``out`` with suffix ``.yml`` (what SWIFT must be given) for
    ``source`` (run file or run archive). ``box_factor``: box side / the bodies' largest extent
    (particles leaving a non-periodic SWIFT box are removed). Returns both paths."""
    if not (1.0 < box_factor <= 1e3):
        raise InputError(f"--box-factor = {box_factor!r}: must be in (1, 1000]")
    if not (1.0 <= kernel_gamma <= 3.0):
        raise InputError(f"--kernel-gamma = {kernel_gamma!r}: must be in [1, 3]")
    setup = load_setup(source)
    b = setup.body
    ids = {**DEFAULT_MATERIAL_IDS, **(material_ids or {})}
    mat_ids = np.empty(len(setup.materials), dtype=np.int32)
    for i, m in enumerate(setup.materials):
        if m.name not in ids:
            raise InputError(f"material {m.name!r} has no SWIFT material id; give --material-id {m.name}=ID "
                             f"(SWIFT equation_of_state.h: e.g. 400 ANEOS_forsterite, 103 Til_basalt)")
        if ids[m.name] not in SWIFT_MATERIAL_NAMES:
            raise InputError(f"--material-id {m.name}={ids[m.name]}: not a SWIFT planetary material id "
                             f"(one of {sorted(SWIFT_MATERIAL_NAMES)})")
        mat_ids[i] = ids[m.name]
    centre, extent = body_extent(b.position)
    box = float(box_factor * extent)
    shift = 0.5 * box - centre
    out = Path(out)
    with atomic_h5(out) as f:
        h = f.create_group("Header")
        n6 = np.array([b.n, 0, 0, 0, 0, 0], dtype=np.uint64)
        h.attrs.update({"BoxSize": np.full(3, box), "NumPart_Total": n6, "NumPart_ThisFile": n6,
                        "NumPart_Total_HighWord": np.zeros(6, np.uint64), "MassTable": np.zeros(6),
                        # (1,) and (6,) arrays as SWIFT's own writer stores them (swiftsimio reads them so)
                        "Flag_Entropy_ICs": np.zeros(6, np.int32), "NumFilesPerSnapshot": np.array([1], np.int32),
                        "Dimension": np.array([3], np.int32), "Time": np.array([0.0]), "rubblebridge_shift_m": shift})
        u = f.create_group("Units")
        u.attrs.update({k: np.array([v], dtype=np.float64) for k, v in SI_UNITS_CGS.items()})   # (1,) as SWIFT writes them
        p = f.create_group("PartType0")
        p["Coordinates"] = b.position + shift
        p["Velocities"] = b.velocity
        p["Masses"] = b.mass
        p["SmoothingLength"] = 2.0 * b.h / kernel_gamma
        p["InternalEnergy"] = b.energy
        p["Density"] = b.density
        p["ParticleIDs"] = np.arange(1, b.n + 1, dtype=np.uint64)
        p["MaterialIDs"] = mat_ids[b.material_id]
        for name, (m_, l_, t_) in _DIMENSIONS.items():   # SWIFT's snapshot unit attributes (it ignores them on read)
            p[name].attrs.update({"U_M exponent": [float(m_)], "U_L exponent": [float(l_)], "U_t exponent": [float(t_)],
                                  "U_I exponent": [0.0], "U_T exponent": [0.0], "a-scale exponent": [0.0],
                                  "h-scale exponent": [0.0],
                                  "Conversion factor to CGS (not including cosmological corrections)":
                                      [1000.0 ** m_ * 100.0 ** l_],
                                  "Conversion factor to physical CGS (including cosmological corrections)":
                                      [1000.0 ** m_ * 100.0 ** l_]})
    used = sorted({int(i) for i in mat_ids})
    lines = ["# SWIFT parameters for these initial conditions (written by rubblebridge export swift).",
             "# Configure SWIFT with --with-hydro=planetary --with-equation-of-state=planetary.",
             "InitialConditions:", f"  file_name: {out.name}", "  periodic: 0   # particles leaving the box are removed",
             "InternalUnitSystem:   # SI, as the file (/Units); any other system works, SWIFT converts",
             "  UnitMass_in_cgs: 1000.0", "  UnitLength_in_cgs: 100.0", "  UnitVelocity_in_cgs: 100.0",
             "  UnitCurrent_in_cgs: 1.0", "  UnitTemp_in_cgs: 1.0", "EoS:"]
    for i in used:
        name = SWIFT_MATERIAL_NAMES[i]
        lines.append(f"  planetary_use_{name}: 1")
        if i >= 300 and not name.startswith("Til_custom"):
            lines.append(f"  planetary_{name}_table_file: ./equation_of_state/planetary_{name}.txt   # SWIFT's table")
        if name.startswith("Til_custom"):
            lines.append(f"  planetary_{name}_param_file: ./{name}.txt   # Tillotson parameters (SI)")
    lines += ["# Not carried over (SWIFT master has no Mie-Grueneisen EOS, strength or damage):",
              "# rubblebridge materials " + ", ".join(f"{m.name} -> {SWIFT_MATERIAL_NAMES[int(mat_ids[i])]} "
                                                       f"({int(mat_ids[i])})" for i, m in enumerate(setup.materials)),
              "# the strength (Collins), Ivanov / Grady-Kipp damage of the rubblebridge run; SWIFT's",
              "# planetary_mix_strength branch adds strength with its own material yml files.",
              f"# SmoothingLength = 2 h / {kernel_gamma} (same kernel support as rubblebridge's cubic spline).", ""]
    note = write_text(out.with_suffix(".yml"), "\n".join(lines))
    return [out, note]
