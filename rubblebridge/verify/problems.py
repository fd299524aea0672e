"""The built-in verification problems, importable from one place (defined by job in
:mod:`.setups` (particle sets), :mod:`.waves`, :mod:`.shocks`, :mod:`.gravity`,
:mod:`.conservation`, :mod:`.porous` and :mod:`.strength`; registered in ``PROBLEMS``
in suite order by :mod:`.catalogue`).

Every problem is a 3-D particle set every engine can express: quasi-1-D columns
along x in a thin box periodic in y and z (waves, shocks), or small spheres in an
open domain. Smoothing length h = H_OVER_DX dx on a simple cubic lattice: at
h = dx the SPH gradient of a linear field on that lattice is 2.0 % too large
(wave speeds 2 % fast); at h = 1.3 dx it is 0.65 % small (see the ``kernel``
problem), so the wave and shock problems use h = 1.3 dx.
"""

from __future__ import annotations

from .conservation import ConservationProblem
from .gravity import ExactGravity, GravityCouplingProblem, LithostaticSphereProblem, exact_gravity
from .setups import COLUMN_WIDTH, H_OVER_DX, SHOCK_WIDTH, column, lattice_sphere, layer_means, make_setup
from .shocks import (GrueneisenReleaseProblem, PlanarShock1, PlanarShock2, PlanarShock5, PlanarShockProblem,
                     isentrope_release_velocity)
from .waves import ElasticWaveProblem, KernelProblem

__all__ = ["COLUMN_WIDTH", "H_OVER_DX", "SHOCK_WIDTH", "ConservationProblem", "ElasticWaveProblem",
           "ExactGravity", "GravityCouplingProblem", "GrueneisenReleaseProblem", "KernelProblem",
           "LithostaticSphereProblem", "PlanarShock1", "PlanarShock2", "PlanarShock5", "PlanarShockProblem",
           "column", "exact_gravity", "isentrope_release_velocity", "lattice_sphere", "layer_means", "make_setup"]
