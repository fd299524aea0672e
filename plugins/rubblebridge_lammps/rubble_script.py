"""``lammps-rubble``'s LAMMPS commands and the layout of fix ``rubble/sph`` (the compiled
plugin of ``src/``): atom types, the commands up to the pair style, the fix line, and the
columns of the fix's per-atom state and global vector. Used by the runner (:mod:`.rubble`),
the held self-gravity (:mod:`.held_gravity`) and the standalone export (:mod:`.export`)."""

from __future__ import annotations

import numpy as np

from rubblebridge.model import ImpactSetup, Material

from . import script

#: id of fix rubble/sph
FIX = "rbsph"
#: file name of the plugin in an export folder
PLUGIN_NAME = "rubble.so"
#: columns of the fix's per-atom state (src/rubble_state.h, same order)
COLUMNS = ("rho", "e", "sxx", "syy", "szz", "sxy", "sxz", "syz", "eps_p", "damage", "eps_geo", "eroded",
           "held", "drho", "de", "dsxx", "dsyy", "dszz", "dsxy", "dsxz", "dsyz", "geo_rate", "c", "p",
           "vpx", "vpy", "vpz", "rho_p", "e_p", "spxx", "spyy", "spzz", "spxy", "spxz", "spyz",
           "fpx", "fpy", "fpz", "vfx", "vfy", "vfz", "geo_old", "fallback", "gnx", "gny", "gnz", "gnphi")
COL = {k: i for i, k in enumerate(COLUMNS)}
#: first column of the pair style's short-range gravity (gnx gny gnz gnphi)
GN = COL["gnx"]
#: the fix's global vector
VEC_TIME, VEC_DT, VEC_EEXT, VEC_FALLBACK, VEC_ERODED, VEC_DTRAW = range(6)
#: Frobenius condition number ||M|| ||M^-1|| above which the gradient correction falls back
KAPPA_MAX = 100.0
_EOS = {"mie-gruneisen": "mie-gruneisen", "linear": "linear"}


def _material_coeff(m: Material) -> str:
    vals = (m.rho0, m.gamma, m.C1, m.S1, m.shear_modulus, m.Y_i0, m.mu_i, m.Y_M, m.Y_d0, m.mu_d, m.Y_d_lim,
            m.eps_fc, m.B, m.p_c, m.eps_ero, m.yield_stress)
    tens = (m.tensile_strength, m.weibull_k, m.weibull_m, m.crack_speed, m.flaw_seed)
    return (f"{_EOS[m.eos]} {m.strength} " + " ".join(repr(float(v)) for v in vals)
            + f" {m.tensile_failure} " + " ".join(repr(float(v)) for v in tens))


def make_layout(setup: ImpactSetup, options) -> script.Layout:
    """Atom types as the other LAMMPS backends (1 + body_id * n_materials + material_id)."""
    script.check_setup(setup)
    b = setup.body
    nmat = len(setup.materials)
    types = 1 + b.body_id.astype(np.int64) * nmat + b.material_id.astype(np.int64)
    ntypes = 2 * nmat
    type_material = tuple(t % nmat for t in range(ntypes))
    coeffs = tuple(f"{t} {t} {_material_coeff(setup.materials[type_material[t - 1]])}"
                   for t in range(1, ntypes + 1))
    return script.Layout(engine="smd", pair="rubble", types=types, molecule=b.pebble_id.astype(np.int64) + 2,
                         ntypes=ntypes, type_material=type_material, dx=float(b.spacing),
                         h_max=float(b.h.max()), notes=(), coeffs=coeffs)


def setup_commands(setup: ImpactSetup, layout: script.Layout, options, data_path: str | None,
                   plugin: str, *, restart_path: str | None = None,
                   gravity_split: tuple[float, float, float] | None = None) -> list[str]:
    """Commands up to the pair style (the gravity fix and fix rubble/sph come after).
    ``gravity_split`` = (G, zeta, rc): the pair style also evaluates the short-range self-gravity."""
    bnd = " ".join("p" if p else "m" for p in setup.periodic)
    skin = options.neighbor_skin * layout.dx
    c = ["units si", "dimension 3", f"boundary {bnd}", "atom_style smd", "atom_modify map array",
         "newton off", f"neighbor {script._f(skin)} bin", "neigh_modify every 1 delay 0 check yes",
         f"plugin load {plugin}"]
    c.append(f"read_restart {restart_path}" if restart_path is not None else f"read_data {data_path}")
    groups = script.fixed_velocity_groups(setup)
    c += [g[2] for g in groups]
    if groups:
        c.append("group rbheld union " + " ".join(g[0] for g in groups))
    nt = layout.ntypes
    c.append("group rbtarget type " + " ".join(str(t) for t in range(1, nt // 2 + 1)))
    c.append("group rbprojectile type " + " ".join(str(t) for t in range(nt // 2 + 1, nt + 1)))
    corr = 1 if options.gradient_correction else 0
    c.append(f"pair_style rubble/sph {script._f(options.alpha)} {script._f(options.beta)} "
             f"{script._f(options.av_eta)} {corr} {script._f(KAPPA_MAX)}"
             + ("" if gravity_split is None else " gravity " + " ".join(script._f(v) for v in gravity_split)))
    c += [f"pair_coeff {s}" for s in layout.coeffs]
    return c


def fix_command(setup: ImpactSetup, options) -> str:
    held = " held rbheld" if script.fixed_velocity_groups(setup) else ""
    return (f"fix {FIX} all rubble/sph cfl {script._f(options.cfl)} dt_force {script._f(options.dt_force)} "
            f"erosion {1 if options.erosion else 0}{held}")


