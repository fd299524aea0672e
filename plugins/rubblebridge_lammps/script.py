"""ImpactSetup -> LAMMPS data file + input commands, shared by the Python-API run and the export.

Atom types: type = 1 + body_id * n_materials + material_id (target types first,
then projectile types). Molecule ids (MACHDYN): ULSPH molecule = pebble_id + 2
(so pebble -1, "no pebble", is molecule 1; ULSPH ignores molecules); TLSPH
molecule = body_id + 1, because TLSPH only couples particles of the same
molecule: pebbles of the target weld (MODEL.md §8) and the bodies meet through
``smd/hertz`` contact. Kernel radius r = h (MACHDYN's support r_i + r_j = 2h),
contact radius = dx / 2. PERI: volume and density columns (PERI keeps the
density in ``rmass`` and integrates force densities).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rubblebridge.errors import InputError
from rubblebridge.model import ImpactSetup

from . import materials as mat

GRAVITY_FIX = "rbgrav"
DT_FIX = "dtfix"
#: per-atom Cauchy stress of MACHDYN (compute smd/ulsph/stress or smd/tlsph/stress): xx yy zz xy xz yz,
#: von Mises; Pa, tension positive (sigma = -p I + S)
STRESS_COMPUTE = "rbstress"


@dataclass(frozen=True)
class Layout:
    engine: str            # "smd" or "peri"
    pair: str              # "ulsph", "tlsph", "pmb", "lps"
    types: np.ndarray      # (N,) 1-based LAMMPS type
    molecule: np.ndarray   # (N,) SMD molecule id (unused for PERI)
    ntypes: int
    type_material: tuple[int, ...]
    dx: float
    h_max: float
    notes: tuple[str, ...]
    coeffs: tuple[str, ...]  # pair_coeff lines (without the "pair_coeff" word)

    @property
    def n(self) -> int:
        return int(self.types.shape[0])


def check_setup(setup: ImpactSetup) -> None:
    if setup.dimension != 3:
        raise InputError(f"ImpactSetup.dimension = {setup.dimension}: the LAMMPS backends run 3-D problems only")
    if setup.body.n < 2:
        raise InputError("ImpactSetup.body: needs at least 2 particles")


def check_periodic_width(setup: ImpactSetup, engine: str, options) -> None:
    """PERI bond families need a periodic box wider than two horizons (plus skin)."""
    if engine != "peri" or setup.box is None:
        return
    from rubblebridge.errors import Unsupported

    dx = setup.body.spacing
    need = 2.0 * (options.horizon + options.neighbor_skin) * dx
    for a in range(3):
        L = setup.box[1][a] - setup.box[0][a]
        if setup.periodic[a] and L < need:
            raise Unsupported(f"periodic axis {'xyz'[a]} is {L:g} m wide: PERI needs > 2 (horizon + skin) = "
                              f"{need:g} m (horizon = {options.horizon} dx)")


def make_layout(setup: ImpactSetup, engine: str, options) -> Layout:
    check_setup(setup)
    check_periodic_width(setup, engine, options)
    b = setup.body
    nmat = len(setup.materials)
    types = 1 + b.body_id.astype(np.int64) * nmat + b.material_id.astype(np.int64)
    ntypes = 2 * nmat
    type_material = tuple(t % nmat for t in range(ntypes))
    pair = options.pair_style
    if engine == "smd":
        molecule = (b.body_id.astype(np.int64) + 1) if pair == "tlsph" else (b.pebble_id.astype(np.int64) + 2)
    else:
        molecule = np.ones(b.n, np.int64)
    notes: list[str] = []
    coeffs: list[str] = []
    mapped = {}
    lattice = volume = None
    if engine == "peri" and pair == "pmb" and options.micromodulus == "lattice":
        lattice = mat.detect_lattice(b.position, b.spacing)   # the PMB bond family's lattice sums
        volume = float(np.median(b.volume))                     # vfrac of the partners
    for k, m in enumerate(setup.materials):
        if engine == "smd":
            mapped[k] = mat.ulsph(m, options) if pair == "ulsph" else mat.tlsph(m, options)
        else:
            mapped[k] = mat.peri(m, options, b.spacing, lattice, volume)
        for nt in mapped[k].notes:
            if nt not in notes:
                notes.append(nt)
    if engine == "smd":
        for t in range(1, ntypes + 1):
            c = mapped[type_material[t - 1]].coeff
            coeffs.append(f"{t} {t} smd/tlsph {c}" if pair == "tlsph" else f"{t} {t} {c}")
        if pair == "ulsph":
            for i in range(1, ntypes + 1):
                for j in range(i + 1, ntypes + 1):
                    coeffs.append(f"{i} {j} *CROSS")
        else:
            for i in range(1, ntypes + 1):
                for j in range(i, ntypes + 1):
                    ki, kj = type_material[i - 1], type_material[j - 1]
                    stiff = 0.5 * min(mat.elastic_constants(setup.materials[ki])[2],
                                      mat.elastic_constants(setup.materials[kj])[2])
                    coeffs.append(f"{i} {j} smd/hertz {stiff!r}")
            notes.append("TLSPH: target and projectile (different molecules) interact only through smd/hertz "
                         "contact with stiffness E/2")
    else:
        for i in range(1, ntypes + 1):
            for j in range(i, ntypes + 1):
                coeffs.append(f"{i} {j} {mapped[type_material[min(i, j) - 1]].coeff}")
        if nmat > 1:
            notes.append("PERI: bonds between different materials use the coefficients of the lower type")
    return Layout(engine=engine, pair=pair, types=types, molecule=molecule, ntypes=ntypes,
                  type_material=type_material, dx=float(b.spacing), h_max=float(b.h.max()),
                  notes=tuple(notes), coeffs=tuple(coeffs))


def box_bounds(setup: ImpactSetup, layout: Layout, padding: float) -> tuple[np.ndarray, np.ndarray]:
    x = setup.body.position
    pad = padding * layout.h_max + layout.dx
    lo, hi = x.min(0) - pad, x.max(0) + pad
    if setup.box is not None:
        blo, bhi = np.asarray(setup.box[0], float), np.asarray(setup.box[1], float)
        for a in range(3):
            if setup.periodic[a]:
                lo[a], hi[a] = blo[a], bhi[a]
            else:
                lo[a], hi[a] = min(lo[a], blo[a]), max(hi[a], bhi[a])
    return lo, hi


def _f(v: float) -> str:
    return repr(float(v))


def write_data(setup: ImpactSetup, layout: Layout, path: Path, padding: float) -> Path:
    """Write the LAMMPS data file (atom_style smd or peri) with velocities. Positions full precision."""
    b = setup.body
    lo, hi = box_bounds(setup, layout, padding)
    lines = [f"rubblebridge ImpactSetup ({layout.engine}/{layout.pair}), SI units", "",
             f"{b.n} atoms", f"{layout.ntypes} atom types", ""]
    for a, nm in enumerate("xyz"):
        lines.append(f"{_f(lo[a])} {_f(hi[a])} {nm}lo {nm}hi")
    lines += ["", f"Atoms # {layout.engine}", ""]
    x, vol = b.position, b.volume
    if layout.engine == "smd":
        cr = 0.5 * layout.dx
        for i in range(b.n):
            xi = x[i]
            p = f"{_f(xi[0])} {_f(xi[1])} {_f(xi[2])}"
            lines.append(f"{i + 1} {layout.types[i]} {layout.molecule[i]} {_f(vol[i])} {_f(b.mass[i])} "
                         f"{_f(b.h[i])} {_f(cr)} {p} {p}")
    else:
        for i in range(b.n):
            xi = x[i]
            lines.append(f"{i + 1} {layout.types[i]} {_f(vol[i])} {_f(b.density[i])} "
                         f"{_f(xi[0])} {_f(xi[1])} {_f(xi[2])}")
    lines += ["", "Velocities", ""]
    v = b.velocity
    for i in range(b.n):
        lines.append(f"{i + 1} {_f(v[i, 0])} {_f(v[i, 1])} {_f(v[i, 2])}")
    path = Path(path)
    path.write_text("\n".join(lines) + "\n")
    return path


def _ranges(ids: np.ndarray) -> str:
    """'1:5 9 12:14' for sorted 1-based ids (LAMMPS group id syntax)."""
    ids = np.unique(ids)
    out = []
    start = prev = int(ids[0])
    for i in ids[1:]:
        i = int(i)
        if i == prev + 1:
            prev = i
            continue
        out.append(f"{start}:{prev}" if prev > start else f"{start}")
        start = prev = i
    out.append(f"{start}:{prev}" if prev > start else f"{start}")
    return " ".join(out)


def fixed_velocity_groups(setup: ImpactSetup) -> list[tuple[str, np.ndarray, str]]:
    """(group name, ids, 'group ...' command) for each distinct held velocity."""
    fv = setup.fixed_velocity
    if fv is None or not fv.any():
        return []
    idx = np.flatnonzero(fv)
    vel = setup.body.velocity[idx]
    uniq, inv = np.unique(vel, axis=0, return_inverse=True)
    out = []
    for k in range(len(uniq)):
        ids = idx[np.asarray(inv).ravel() == k] + 1
        out.append((f"rbfix{k}", uniq[k], f"group rbfix{k} id {_ranges(ids)}"))
    return out


def setup_commands(setup: ImpactSetup, layout: Layout, options, data_path: str | None, *,
                   restart_path: str | None = None) -> list[str]:
    """Every command up to (not including) the gravity fix, outputs and 'run'."""
    bnd = " ".join("p" if p else "m" for p in setup.periodic)
    skin = options.neighbor_skin * layout.dx
    c = ["units si", "dimension 3", f"boundary {bnd}"]
    if layout.engine == "smd":
        c += ["atom_style smd", "atom_modify map array", "comm_modify vel yes", "newton off"]
    else:
        c += ["atom_style peri", "atom_modify map array", f"lattice sc {_f(layout.dx)}"]
    c += [f"neighbor {_f(skin)} bin", "neigh_modify every 1 delay 0 check yes"]
    if restart_path is not None:
        c.append(f"read_restart {restart_path}")
    else:
        c.append(f"read_data {data_path}")
    groups = fixed_velocity_groups(setup)
    c += [g[2] for g in groups]
    if groups:
        c.append("group rbheld union " + " ".join(g[0] for g in groups))
        c.append("group rbmobile subtract all rbheld")
    mobile = "rbmobile" if groups else "all"
    nt = layout.ntypes
    nmat = nt // 2
    c.append("group rbtarget type " + " ".join(str(t) for t in range(1, nmat + 1)))
    c.append("group rbprojectile type " + " ".join(str(t) for t in range(nmat + 1, nt + 1)))
    if layout.engine == "smd":
        if layout.pair == "ulsph":
            dens = "*DENSITY_CONTINUITY" if options.density == "continuity" else "*DENSITY_SUMMATION"
            gc = "*GRADIENT_CORRECTION" if options.gradient_correction else "*NO_GRADIENT_CORRECTION"
            c.append(f"pair_style smd/ulsph {dens} *VELOCITY_GRADIENT {gc}")
        else:
            c.append("group tlsph type " + " ".join(str(t) for t in range(1, nt + 1)))
            c.append(f"pair_style hybrid/overlay smd/tlsph smd/hertz {_f(options.contact_scale)}")
        c += [f"pair_coeff {s}" for s in layout.coeffs]
        integ = "smd/integrate_ulsph" if layout.pair == "ulsph" else "smd/integrate_tlsph"
        # held particles are integrated too: smd/setvel fixes v (and zeroes f), the integrator moves x
        grp = "tlsph" if layout.pair == "tlsph" else "all"
        c.append(f"fix rbinteg {grp} {integ}")
        for name, v, _ in groups:
            c.append(f"fix rbset_{name} {name} smd/setvel {_f(v[0])} {_f(v[1])} {_f(v[2])}")
        c.append(f"fix {DT_FIX} all smd/adjust_dt {_f(smd_dt_factor(setup, options))}")
        c.append("compute rbrho all smd/rho")
        c.append(f"compute {STRESS_COMPUTE} all smd/{layout.pair}/stress")
        if layout.pair == "tlsph":
            c.append("compute rbstrain all smd/tlsph/strain")
    else:
        c.append(f"pair_style peri/{layout.pair}")
        c += [f"pair_coeff {s}" for s in layout.coeffs]
        c.append(f"fix rbinteg {mobile} nve")
        for name, v, _ in groups:
            c.append(f"fix rbmove_{name} {name} move linear {_f(v[0])} {_f(v[1])} {_f(v[2])}")
        c.append(f"timestep {_f(peri_dt(setup, layout, options))}")
        c.append("compute rbdam all damage/atom")
    c += ["thermo_style custom step dt ke pe", "thermo_modify lost ignore norm no flush yes"]
    return c


def peri_separation_commands(setup: ImpactSetup, layout: Layout) -> tuple[list[str], list[str]]:
    """Commands that keep PERI from bonding target to projectile: the projectile is moved
    out of the horizon while the bond family is built (run 0), then moved back."""
    if layout.engine != "peri" or not (setup.body.body_id == 1).any():
        return [], []
    v = np.asarray(setup.impact_velocity, float)
    d = -v / np.linalg.norm(v) if np.linalg.norm(v) > 0 else np.array([0.0, 0.0, 1.0])
    ext = np.ptp(setup.body.position, axis=0).max()
    shift = d * (ext + 10.0 * layout.dx)
    before = [f"displace_atoms rbprojectile move {_f(shift[0])} {_f(shift[1])} {_f(shift[2])}", "run 0 post no"]
    after = [f"displace_atoms rbprojectile move {_f(-shift[0])} {_f(-shift[1])} {_f(-shift[2])}"]
    return before, after


def smd_dt_factor(setup: ImpactSetup, options) -> float:
    """fix smd/adjust_dt safety factor. MACHDYN's step is 2 r / c_p (no |v| term); the model's
    Courant step C h / (c + |v|) (MODEL.md §8) is met with factor (C / 2) c_L / (c_L + max|v0|)
    (c_L the largest longitudinal wave speed, v0 the initial velocities) unless adjust_dt is given."""
    if options.adjust_dt is not None:
        return float(options.adjust_dt)
    cL = max(m.longitudinal_wave_speed for m in setup.materials)
    vmax = float(np.linalg.norm(setup.body.velocity, axis=1).max())
    return 0.5 * options.cfl * cL / (cL + vmax)


def peri_dt(setup: ImpactSetup, layout: Layout, options) -> float:
    """dt = cfl * dx / (c_L + max |v|) for PERI (fixed step), shortened so that the
    snapshot interval t_end / n_snapshots is a whole number of steps."""
    cL = max(m.longitudinal_wave_speed for m in setup.materials)
    vmax = float(np.linalg.norm(setup.body.velocity, axis=1).max())
    dt0 = options.cfl * layout.dx / (cL + vmax)
    t_snap = options.t_end / options.n_snapshots
    return t_snap / math.ceil(t_snap / dt0 * (1 - 1e-12))
