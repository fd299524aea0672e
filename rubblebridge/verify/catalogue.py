"""The built-in problems, registered in suite order: the table the package loads.

The problem modules only define classes (they import :class:`~.base.Problem` from
:mod:`.base`); this module registers them, so :mod:`.base` never imports a problem
module. A problem defined elsewhere (a plugin, a test) is added with
:func:`~.base.register` and runs after these.
"""

from __future__ import annotations

from .base import register
from .conservation import ConservationProblem
from .fracture import GradyKippTensionProblem, PminTensionProblem, PrincipalTensionProblem
from .gravity import GravityCouplingProblem, LithostaticSphereProblem
from .porous import ElasticWaveHdxProblem, PorousGradientProblem
from .shocks import GrueneisenReleaseProblem, PlanarShock1, PlanarShock2, PlanarShock5
from .strength import CollinsDamagedProblem, CollinsIntactProblem, DamagedTensionProblem, IvanovDamageProblem
from .tension import IntactTensionProblem
from .waves import ElasticWaveProblem, KernelProblem

#: the built-in problems in the order ``run_suite`` runs them
BUILT_IN = (KernelProblem, ElasticWaveProblem, PlanarShock1, PlanarShock2, PlanarShock5,
            LithostaticSphereProblem, ConservationProblem, GravityCouplingProblem, GrueneisenReleaseProblem,
            PorousGradientProblem, ElasticWaveHdxProblem,
            CollinsIntactProblem, CollinsDamagedProblem, IvanovDamageProblem, DamagedTensionProblem,
            IntactTensionProblem, PminTensionProblem, PrincipalTensionProblem, GradyKippTensionProblem)

for _cls in BUILT_IN:
    register(_cls)
