"""The data model: frozen dataclasses that flow one way through the pipeline,

    PebbleSet -> Aggregate -> Excised (with a Shape) -> Body -> ImpactSetup
    -> Snapshot / SolverResult -> analysis -> HandOff -> Reaccumulation

All quantities SI. Arrays are validated at construction (shape, dtype,
finite values) and made read-only, so a stage cannot change its input.
One module per job: :mod:`~rubblebridge.model.simulant` (pebbles to body),
:mod:`~rubblebridge.model.impact` (set-up, snapshots, solver result),
:mod:`~rubblebridge.model.reaccumulation` (hand-off and outcome); the materials are
:mod:`rubblebridge.material`. Import from here: this is the public path, and the one the run
archive records for the stage outputs it stores.
"""

from __future__ import annotations

from .impact import ImpactSetup, Snapshot, SolverResult
from .reaccumulation import HandOff, Reaccumulation
from .simulant import (FLAG_CONTACT, FLAG_ERODED, GRAZING, INSIDE, MATERIALS, OLIVINE, OLIVINE_DEFAULT,  # noqa: F401
                       OLIVINE_THESIS, OUTSIDE, PROJECTILE, TARGET, Aggregate, Body, Excised, Material, PebbleSet)

# the archive stores a stage output by its class's module path: keep the public one (and the one
# archives written before this package was split recorded)
for _cls in (PebbleSet, Aggregate, Excised, Body, ImpactSetup, Snapshot, SolverResult):
    _cls.__module__ = __name__
for _cls in (HandOff, Reaccumulation):
    _cls.__module__ = "rubblebridge.reaccumulate"
del _cls

__all__ = ["PebbleSet", "Aggregate", "Excised", "Body", "ImpactSetup", "Snapshot", "SolverResult", "HandOff",
           "Reaccumulation", "Material", "MATERIALS", "OLIVINE", "OLIVINE_DEFAULT", "OLIVINE_THESIS",
           "FLAG_CONTACT", "FLAG_ERODED", "TARGET", "PROJECTILE", "OUTSIDE", "INSIDE", "GRAZING"]
