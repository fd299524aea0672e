"""``rebound`` aggregator: self-gravitating collapse of a pebble cloud with
hard-sphere collisions in REBOUND (MODEL.md §4).

The pebbles start at random, non-overlapping positions in a sphere whose volume
is ``sum(V_pebble) / filling_factor``, with their own velocities (PebbleSet).
REBOUND integrates them (leapfrog, tree collision search, hard-sphere
collisions with a constant coefficient of restitution and Coulomb friction,
:mod:`rubblebridge_rebound.collide`), with self-gravity from the ``kdtree``
gravity backend (or REBOUND's own Barnes-Hut tree).
SI units throughout (``sim.G`` = G in m^3 kg^-1 s^-2). Time unit of the
options: the cloud's free-fall time t_ff = sqrt(R_cloud^3 / (G M)).

See :mod:`rubblebridge_rebound.engine` for the algorithm (time step, settle
criterion at the pile's own resting-contact rattle floor, overlap handling,
escapers, checkpoints) and :mod:`rubblebridge_rebound.state` for the loop state
that checkpoints itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import rubblebridge
from rubblebridge.backends import G_SI, AggregatorBackend
from rubblebridge.errors import InputError
from rubblebridge.options import Options, opt


@dataclass(frozen=True)
class ReboundOptions(Options):
    """Options of the ``rebound`` aggregator (times in cloud free-fall times t_ff)."""

    G: float = opt(G_SI, gt=0.0, doc="gravitational constant", unit="m^3 kg^-1 s^-2")
    filling_factor: float = opt(0.08, gt=0.0, le=0.35,
                                doc="pebble volume / initial cloud volume (loose cloud)", unit="1")
    restitution: float = opt(0.4, ge=0.0, le=1.0, doc="normal coefficient of restitution", unit="1")
    friction: float = opt(0.5, ge=0.0, le=2.0,
                          doc="Coulomb friction coefficient of pebble contacts: tangential impulse <= "
                              "friction * normal impulse, pebbles do not roll (angular boulders); "
                              "0: REBOUND's frictionless hardsphere (piles jam at random close packing)",
                          unit="1")
    softening: float = opt(0.0, ge=0.0, doc="REBOUND Plummer softening length b: F ~ 1/(r^2+b^2)", unit="m")
    gravity: Literal["kdtree", "rebound"] = opt(
        "kdtree", choices=("kdtree", "rebound"),
        doc="self-gravity: the kdtree backend (quadrupole, through REBOUND's additional_forces) or "
            "REBOUND's own monopole tree (opening_angle)")
    theta: float = opt(0.6, gt=0.0, le=2.0, doc="opening parameter of the kdtree gravity (gravity = \"kdtree\")",
                       unit="1")
    opening_angle: float = opt(0.5, gt=0.0, le=1.5, doc="Barnes-Hut opening angle of REBOUND's gravity tree "
                               "(gravity = \"rebound\")", unit="rad")
    dt_factor: float = opt(0.1, gt=0.0, le=0.5,
                           doc="dt = dt_factor * r_min / v_ref (v_ref: escape speed of the pile or "
                               "twice the fastest initial pebble), at most 0.01 t_ff", unit="1")
    segment: float = opt(0.02, gt=0.0, le=1.0,
                         doc="interval between settle checks and overlap projections", unit="t_ff")
    project_overlaps: bool = opt(False, doc="after every segment, push pebble pairs that sank deeper than "
                                           "project_above into each other apart (REBOUND issue #865)")
    separation_rate: float = opt(0.02, ge=0.0, le=10.0, doc="REBOUND minimum_collision_velocity in units of 1/dt: "
                                               "colliding pairs separate at least at rate * overlap / dt", unit="1")
    project_above: float = opt(0.05, gt=0.0, le=1.0, doc="overlap / r_min that triggers the in-run push-apart", unit="1")
    ke_over_pe_max: float | None = opt(None, gt=0.0, le=1.0,
                                       doc="settled: internal kinetic energy / |potential energy| below this; "
                                           "None: below rattle_factor x the pile's resting-contact rattle floor",
                                       unit="1")
    rattle_factor: float = opt(5.0, gt=1.0,
                               doc="settled: internal kinetic energy below this multiple of the rattle floor "
                                   "sum 0.5 m (a dt)^2 of hard spheres resting in contact, a = |g| + load / m "
                                   "(measured each segment from the pile's own gravity; settled piles sit at "
                                   "1.5-3 x)", unit="1")
    plateau_drop: float = opt(0.2, gt=0.0, lt=1.0,
                              doc="settled: the kinetic energy no longer falls: its median over the second half "
                                  "of the settle window is at least (1 - plateau_drop) x that of the first half",
                              unit="1")
    stall_window: float = opt(5.0, ge=0.0,
                              doc="fail early when no segment was quiet for this long while neither the kinetic "
                                  "energy nor the bulk speed falls any more (a pile that will not settle); 0: never",
                              unit="t_ff")
    vmax_over_vesc_max: float = opt(0.05, gt=0.0, le=10.0,
                                    doc="settled: no pebble moved (relative to the rigid motion of the pile) "
                                        "faster than this fraction of the escape speed over a segment", unit="1")
    moving_mass_max: float = opt(1e-4, ge=0.0, lt=0.1,
                                 doc="settled: the pebbles moving faster than vmax_over_vesc_max hold at most "
                                     "this mass fraction (small rattlers caged in the voids of large pebbles); "
                                     "0: no pebble at all", unit="1")
    settle_window: float = opt(0.5, gt=0.0, doc="settled: the kinetic energy and speed conditions hold this long "
                                                "in a row, with no decay of the kinetic energy", unit="t_ff")
    t_max: float = opt(30.0, gt=0.0, doc="give up after this simulated time", unit="t_ff")
    allow_unsettled: bool = opt(False, doc="return the aggregate at t_max instead of failing")
    overlap_tolerance: float = opt(1e-3, gt=0.0, lt=0.5,
                                   doc="clean-up target: largest overlap / r_min", unit="1")
    cleanup_max_iter: int = opt(5000, ge=1, doc="maximum push-apart sweeps of the clean-up")
    contact_gap: float = opt(0.01, ge=0.0, le=1.0, doc="surface gap / r_min below which two pebbles touch "
                                               "(coordination number, main cluster)", unit="1")
    escape_radius: float = opt(2.0, gt=1.0, doc="unbound pebbles beyond this many cloud radii from the "
                                                "centre of mass are taken out of the integration", unit="R_cloud")
    box_factor: float = opt(20.0, gt=2.0, doc="REBOUND root box side / cloud radius (open boundary)",
                            unit="R_cloud")
    checkpoint_interval: float = opt(1.0, gt=0.0, doc="REBOUND checkpoint written every", unit="t_ff")
    n_shells: int = opt(25, ge=2, doc="shells of the radial profiles")

    def validate(self) -> None:
        if self.escape_radius * 2.0 >= self.box_factor:
            raise InputError(f"aggregator.box_factor = {self.box_factor}: must exceed 2 * escape_radius "
                             f"= {2 * self.escape_radius}")
        if self.checkpoint_interval < self.segment:
            raise InputError(f"aggregator.checkpoint_interval = {self.checkpoint_interval}: must be >= "
                             f"segment = {self.segment}")
        if self.settle_window >= self.t_max:
            raise InputError(f"aggregator.settle_window = {self.settle_window}: must be < t_max = {self.t_max}")
        if 0.0 < self.stall_window < self.settle_window:
            raise InputError(f"aggregator.stall_window = {self.stall_window}: must be 0 or >= settle_window "
                             f"= {self.settle_window}")


class ReboundAggregator(AggregatorBackend):
    """Gravitational collapse + hard-sphere collisions in REBOUND until settled."""

    name = "rebound"
    requires = ("rebound", "numba")
    default_priority = 10
    Options = ReboundOptions

    def aggregate(self, pebbles, ctx):
        from .engine import run_aggregation

        return run_aggregation(pebbles, self.options, ctx)


@rubblebridge.hookimpl
def rubblebridge_add_backends(register):
    register.add_aggregator(ReboundAggregator)
    from .reaccumulate import ReboundReaccumulator  # the reaccumulate stage (MODEL.md §10)

    register.add_reaccumulator(ReboundReaccumulator)
