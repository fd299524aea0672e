"""``reference`` SPH solver: the published material model in plain numpy (MODEL.md §7-8).

Readable ground truth for the engines: cubic B-spline kernel (support 2h,
cKDTree neighbour lists with a skin), continuity density, symmetrised momentum
and energy equations, Libersky-Petschek strain rate, Jaumann stress rate,
Monaghan artificial viscosity, Mie-Grueneisen / linear EOS, Collins / elastic /
linear-plastic / hydro strength, Ivanov damage, erosion, self-gravity from any
gravity backend. 1-D and 3-D, periodic boxes, fixed-velocity particles.
Units SI. No numba: every equation is a numpy expression over particle pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import rubblebridge
from rubblebridge.backends import SolverBackend, SolverOptions
from rubblebridge.options import opt


@dataclass(frozen=True)
class ReferenceOptions(SolverOptions):
    """Options of the ``reference`` solver (plus t_end, n_snapshots, cfl, max_steps)."""

    alpha: float = opt(1.0, ge=0.0, le=10.0, doc="Monaghan artificial viscosity alpha (linear term)")
    beta: float = opt(2.0, ge=0.0, le=20.0, doc="Monaghan artificial viscosity beta (quadratic term)")
    av_eta: float = opt(0.1, gt=0.0, le=1.0, doc="eta/h in the AV denominator r^2 + (eta h)^2")
    gradient_correction: bool = opt(True, doc="corrected velocity gradient L M^-1 (MODEL.md §8); plain "
                                              "gradient where M is near-singular")
    integrator: str = opt("leapfrog", choices=("leapfrog", "rk2"),
                          doc="leapfrog: kick-drift-kick with predicted velocities (one force "
                              "evaluation per step); rk2: midpoint predictor-corrector (two)")
    neighbour_skin: float = opt(0.2, ge=0.0, doc="neighbour-list skin as a fraction of the largest h; "
                                                  "the list is rebuilt when a particle moved skin/2")
    rebuild_every: int = opt(0, ge=0, doc="also rebuild the neighbour list every N steps (0 = only on motion)")
    dt_force: float = opt(0.25, ge=0.0, doc="acceleration criterion dt <= k sqrt(h/|a|) (0 = off)")
    dt_min: float = opt(0.0, ge=0.0, doc="raise SolverError when the time step falls below this", unit="s")
    energy_blowup: float = opt(0.5, gt=0.0, doc="raise SolverError when |E_tot - E_ext - E_0| exceeds this "
                                                 "fraction of the initial energy scale")
    damping_time: float = opt(0.0, ge=0.0, doc="velocity damping dv/dt -= v/tau for quasi-static relaxation "
                                                "(0 = off; the work removed is reported as e_ext_J)", unit="s")
    erosion: bool = opt(True, doc="remove particles whose geometric strain exceeds the material's eps_ero")
    stop_speed: float = opt(1e-6, ge=0.0, doc="stop early when every particle is slower than this and the "
                                               "accelerations cannot change that before t_end (0 = never)",
                            unit="m/s")
    checkpoint_every: int = opt(1, ge=0, doc="write a resume checkpoint at every k-th snapshot (0 = never)")


class ReferenceSolver(SolverBackend):
    """Pure-numpy SPH solid mechanics (see :mod:`rubblebridge_reference._solver`)."""

    name = "reference"
    requires = ("scipy",)
    Options = ReferenceOptions
    #: the host's material model in plain numpy: the engine the others are verified against
    reference_engine = True
    #: lammps-rubble's cost times 7.5e5 / 4.5e4 particle steps/s (benchmarks/lammps_rubble.py, docs/benchmarks.md)
    particle_step_core_s = 2.0 / 9.19e5 * 7.5e5 / 4.5e4

    def run(self, setup, gravity, ctx):
        from ._solver import ReferenceRun

        return ReferenceRun(setup, gravity, ctx, self.options).run()


@rubblebridge.hookimpl
def rubblebridge_add_backends(register):
    register.add_solver(ReferenceSolver)
