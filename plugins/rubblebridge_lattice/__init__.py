"""``lattice`` filler: excised rubble pile -> SPH particles on a lattice (MODEL.md §6).

Lattice sites (simple cubic or hcp, spacing ``dx``) inside the shape are given to
the pebble with the smallest |x - X_i| / R_i <= 1 and kept with probability
1 - phi(r), phi(r) = k f(r) with a radial profile f. The scale k is calibrated
so that the realised bulk porosity 1 - N V_site / V_shape equals ``bulk_porosity``
(to one particle, reported; refused with the achievable range when out of reach).
Sites in no pebble are void. Reference bodies: ``monolith-random`` (sites of the
whole shape removed uniformly at random to the same porosity) and
``monolith-solid`` (no porosity). Contact zones (sites within h of a pebble
other than their own) get FLAG_CONTACT and optionally D = 1 or a lower density.

Python-only extra: ``LatticeFiller(opts, profile_fn=f)`` with a vectorised
f(r) >= 0 on r in [0, 1] (phi = k f) and ``profile = "custom"``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

import rubblebridge
from rubblebridge.backends import FillerBackend, FillerOptions, StageContext
from rubblebridge.errors import InputError
from rubblebridge.lattice import LATTICES, site_volume
from rubblebridge.options import opt

if TYPE_CHECKING:  # pragma: no cover
    from rubblebridge.model import Body, Excised, Material

log = logging.getLogger("rubblebridge.fill")

PROFILE_CHOICES = ("solid-inside", "solid-outside", "constant", "custom")
BODY_CHOICES = ("rubble", "monolith-random", "monolith-solid")
CONTACT_CHOICES = ("weld", "damage", "density")
#: StageContext.rng stream of the per-site uniform numbers
RNG_STREAM = 6


@dataclass(frozen=True)
class LatticeOptions(FillerOptions):
    """Options of the ``lattice`` filler (run-file table ``[fill]``). SI units. ``dx`` and
    ``h_factor`` (h = h_factor dx) come from :class:`~rubblebridge.backends.FillerOptions`."""

    dx: float = opt(gt=0.0, doc="lattice spacing (hcp: nearest-neighbour distance)", unit="m")
    lattice: str = opt("cubic", choices=LATTICES, doc="cubic (V_site = dx^3) or hcp (dx^3/sqrt 2)")
    profile: str = opt("solid-inside", choices=PROFILE_CHOICES,
                       doc="radial porosity profile phi(r) = k f(r) inside each pebble; "
                           "custom = profile_fn (Python API)")
    bulk_porosity: float = opt(0.30, ge=0.0, lt=1.0,
                               doc="requested bulk porosity 1 - N V_site / V_shape (ignored by monolith-solid)")
    body: str = opt("rubble", choices=BODY_CHOICES,
                    doc="rubble pile, or the reference monolith with random / no porosity")
    contact_zones: str = opt("weld", choices=CONTACT_CHOICES,
                             doc="sites within h of another pebble: flag only (weld), damage D = 1, "
                                 "or density and mass times contact_density_factor")
    contact_density_factor: float = opt(0.5, gt=0.0, le=1.0,
                                        doc="density (and mass) factor of contact particles "
                                            "when contact_zones = density", unit="1")
    calibration_tol: float = opt(0.002, gt=0.0, le=0.05,
                                 doc="largest allowed |realised - requested| bulk porosity", unit="1")

    def site_volume(self) -> float:
        """m^3 per site: dx^3 (cubic) or dx^3 / sqrt 2 (hcp)."""
        return site_volume(self.dx, self.lattice)

    def expected_porosity(self) -> float:
        """``bulk_porosity`` (0 for ``monolith-solid``, which ignores it)."""
        return 0.0 if self.body == "monolith-solid" else self.bulk_porosity


class LatticeFiller(FillerBackend):
    """Lattice filling with porosity-profile calibration (MODEL.md §6)."""

    name = "lattice"
    requires = ("numba", "scipy")
    default_priority = 10
    Options = LatticeOptions

    def __init__(self, options: LatticeOptions | None = None, *,
                 profile_fn: Callable[[Any], Any] | None = None, **kwargs: Any):
        super().__init__(options, **kwargs)
        if profile_fn is not None:
            from .profiles import checked_profile

            checked_profile(profile_fn)
            if self.options.profile not in ("custom", "solid-inside"):
                raise InputError(f"filler.profile = {self.options.profile!r}: a profile_fn needs "
                                 "profile = 'custom'")
            self.options = self.options.replace(profile="custom")
        elif self.options.profile == "custom":
            raise InputError("filler.profile = 'custom': needs a profile_fn f(r) "
                             "(Python API: LatticeFiller(opts, profile_fn=f))")
        self.profile_fn = profile_fn

    def fill(self, excised: "Excised", material: "Material", ctx: StageContext) -> "Body":
        from ._fill import fill_lattice

        return fill_lattice(excised, material, self.options, ctx.rng(RNG_STREAM),
                            profile_fn=self.profile_fn, log=ctx.log if ctx.log else log)


@rubblebridge.hookimpl
def rubblebridge_add_backends(register):
    register.add_filler(LatticeFiller)
