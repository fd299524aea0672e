"""Options of the LAMMPS solver backends (SI units)."""

from __future__ import annotations

from dataclasses import dataclass

from rubblebridge.backends import SolverOptions
from rubblebridge.errors import InputError
from rubblebridge.options import opt


@dataclass(frozen=True)
class LammpsCommonOptions(SolverOptions):
    """Options shared by ``lammps-smd`` and ``lammps-peri``."""

    gravity_every: int = opt(1, ge=1, doc="call the gravity backend every N steps (fix external Ncall); "
                                          "forces are held in between")
    neighbor_skin: float = opt(0.6, gt=0.0, le=2.0, doc="neighbour skin as a fraction of the lattice spacing dx "
                                                     "(>= 2 x the per-step displacement 0.3 h |v|/c at |v| ~ c)")
    restart_every: int = opt(0, ge=0, doc="write a LAMMPS restart file into the workdir every N snapshots "
                                          "(0 = at every snapshot); used on resume")
    chunk_steps: int = opt(1000, ge=1, doc="most steps of one LAMMPS 'run' between Python checks")
    box_padding: float = opt(4.0, ge=0.0, doc="initial box padding around the particles, in units of max h "
                                              "(open axes shrink-wrap with this minimum)")


@dataclass(frozen=True)
class LammpsSmdOptions(LammpsCommonOptions):
    """``lammps-smd``: MACHDYN (Smooth Mach Dynamics) SPH.

    ``pair_style`` ulsph (updated Lagrangian, default) or tlsph (total
    Lagrangian, with strength and failure). The time step is set by
    ``fix smd/adjust_dt`` with safety factor ``adjust_dt`` (default
    (cfl/2) c_L / (c_L + max|v0|): MACHDYN's CFL step is 2 r / c with r = h
    and has no |v| term).
    """

    pair_style: str = opt("ulsph", choices=("ulsph", "tlsph"), doc="MACHDYN pair style")
    q1: float = opt(1.0, ge=0.0, doc="linear artificial viscosity coefficient (Monaghan alpha)")
    q2: float = opt(0.0, ge=0.0, doc="quadratic artificial viscosity coefficient (TLSPH only)")
    hourglass: float = opt(10.0, ge=0.0, doc="hourglass control amplitude")
    heat_capacity: float = opt(800.0, gt=0.0, doc="specific heat (unused by the mapped models)", unit="J kg^-1 K^-1")
    adjust_dt: float | None = opt(None, gt=0.0, le=1.0, doc="fix smd/adjust_dt safety factor (default "
                                                            "(cfl/2) c_L / (c_L + max|v0|), see MAPPING.md)")
    ulsph_eos: str = opt("auto", choices=("auto", "linear", "tait"),
                         doc="ULSPH EOS: linear p = K mu, or Tait with exponent 4 S1 - 1 (matches the Hugoniot "
                             "slope); auto = Tait for Mie-Grueneisen materials, linear for linear ones")
    density: str = opt("continuity", choices=("continuity", "summation"), doc="ULSPH density update")
    gradient_correction: bool = opt(True, doc="ULSPH first-order kernel gradient correction (needed for the elastic wave speed: 0.8 % vs 6 % error)")
    yield_stress: float | None = opt(None, gt=0.0, doc="von Mises yield stress of the linear-plastic model "
                                                        "(default: the material's Y_i0 for Collins)", unit="Pa")
    failure_plastic_strain: float | None = opt(None, gt=0.0,
                                               doc="TLSPH *FAILURE_MAX_PLASTIC_STRAIN threshold (default: "
                                                   "Ivanov eps_f at p = 0, i.e. max(eps_fc, -B p_c) = eps_fc); "
                                                   "also the ULSPH damage proxy scale")
    failure: bool = opt(True, doc="TLSPH: add *FAILURE_MAX_PLASTIC_STRAIN for Collins materials")
    eos_shock: str = opt("hugoniot", choices=("hugoniot", "upstream", "linear"),
                         doc="TLSPH EOS for Mie-Grueneisen materials: 'hugoniot' = *EOS_SHOCK with Gamma = 0 "
                             "(p = p_H(rho), exact on the principal Hugoniot; works around the upstream sign "
                             "error), 'upstream' = *EOS_SHOCK with the material's Gamma (defective, see "
                             "MAPPING.md), 'linear' = *EOS_LINEAR")
    contact_scale: float = opt(1.0, gt=0.0, doc="TLSPH: smd/hertz contact radius scale between bodies")

    def validate(self) -> None:
        if self.pair_style == "ulsph" and self.q2 != 0.0:
            raise InputError(f"solver.q2 = {self.q2}: ULSPH has no quadratic viscosity; must be 0 with "
                             "pair_style = 'ulsph'")


@dataclass(frozen=True)
class LammpsPeriOptions(LammpsCommonOptions):
    """``lammps-peri``: bond-based (PMB) or state-based (LPS) peridynamics.

    Horizon delta = ``horizon`` * dx. Critical stretch s0: ``s0`` if given;
    else from ``fracture_energy`` G0 (PMB s0 = sqrt(5 G0 / (9 K delta)), LPS
    s0 = sqrt(G0 / ((3 G + (3/4)^4 (K - 5 G / 3)) delta))); else the
    strength estimate s0 = Y_i0 / E. The step is dt = cfl * dx / c_L
    (c_L = longitudinal wave speed) and fixed. PMB micromodulus c: ``micromodulus``
    (see MAPPING.md); with "lattice" the G0 route sums the same bond family.
    """

    pair_style: str = opt("pmb", choices=("pmb", "lps"), doc="PERI pair style")
    micromodulus: str = opt("lattice", choices=("lattice", "continuum"),
                            doc="PMB micromodulus c: 'lattice' = c such that the discrete bond family of the "
                                "particles' lattice (simple cubic or hcp, detected from the positions) has the "
                                "uniaxial-strain modulus C11 = 1.8 K of continuum PMB, so the longitudinal wave "
                                "speed is right (continuum c if neither lattice is found); 'continuum' = "
                                "18 K / (pi delta^4) (sc, delta = 3.015 dx: C11 0.854 of 1.8 K, c_L 7.6 % low)")
    horizon: float = opt(3.015, gt=1.0, le=6.0, doc="horizon delta in units of the lattice spacing dx")
    s0: float | None = opt(None, gt=0.0, doc="critical stretch (overrides the derived value)")
    fracture_energy: float | None = opt(None, gt=0.0, doc="fracture energy G0 for s0", unit="J m^-2")
    alpha: float = opt(0.25, ge=0.0, doc="PERI alpha: s0 = s00 - alpha * s_min")


@dataclass(frozen=True)
class LammpsRubbleOptions(LammpsCommonOptions):
    """``lammps-rubble``: the full material model (MODEL.md §7) as a compiled LAMMPS plugin.

    The options mirror the ``reference`` solver's, so that both engines run one
    discretisation; ``gravity_refresh`` / ``gravity_refresh_steps`` set when the
    self-gravity field is re-evaluated.
    """

    alpha: float = opt(1.0, ge=0.0, le=10.0, doc="Monaghan artificial viscosity alpha (linear term)")
    beta: float = opt(2.0, ge=0.0, le=20.0, doc="Monaghan artificial viscosity beta (quadratic term)")
    av_eta: float = opt(0.1, gt=0.0, le=1.0, doc="eta/h in the AV denominator r^2 + (eta h)^2")
    gradient_correction: bool = opt(True, doc="corrected velocity gradient L M^-1 (MODEL.md §8); plain "
                                              "gradient where M is near-singular")
    dt_force: float = opt(0.25, ge=0.0, doc="acceleration criterion dt <= k sqrt(h/|a|) (0 = off)")
    erosion: bool = opt(True, doc="remove particles whose geometric strain exceeds the material's eps_ero")
    far_field: float = opt(10.0, ge=0.0, le=1e4,
                           doc="isolated, unbound particles farther than this many volume-equivalent target "
                               "radii from the centre of mass leave LAMMPS at a snapshot and fly on "
                               "ballistically (far_field.py: the box, its bins and the memory stop growing "
                               "with the fastest ejecta); 0 = keep every particle in LAMMPS",
                           unit="R_target")
    gravity_tolerance: float = opt(1e-3, gt=0.0, le=1.0,
                                   doc="held self-gravity: target mass-weighted rms error of the applied field "
                                       "(relative to the body's surface gravity G M / R^2); the intervals between "
                                       "evaluations aim the measured error at 0.75 of this, partial re-evaluations "
                                       "start when the estimate exceeds 0.7 of it (held_gravity.py)",
                                   unit="1")
    gravity_near: float = opt(2.0, ge=0.0, le=2.0,
                              doc="self-gravity split radius rc (in h_min, <= 2: inside the neighbour list): the "
                                  "pair terms within rc (smoothly cut from rc/2) are evaluated by the pair style "
                                  "at every step, the long-range rest is held; 0 = the whole field held",
                              unit="h")
    gravity_refresh: float = opt(1.0, gt=0.0, le=10.0,
                                 doc="... or when the mass-weighted rms displacement (relative to the centre of "
                                     "mass) since the last evaluation exceeds this many h",
                                 unit="h")
    gravity_refresh_max: float = opt(10.0, gt=0.0, le=100.0,
                                     doc="... or when any particle moved more than this many h", unit="h")
    gravity_refresh_steps: int = opt(500, ge=1, doc="re-evaluate self-gravity at least every N steps (1: every step)")
