"""The pipeline's stages as functions ``stage(services, resume) -> (output, summary)``:
pebbles -> aggregate -> excise -> fill here, then impact (:mod:`.impact`), analysis
(:mod:`.analyse`) and the optional re-accumulation (:mod:`.reaccumulation`). Each reads what it
needs through :class:`~rubblebridge.pipeline.services.StageServices` and returns its frozen
output and a flat summary; the scheduler (:class:`rubblebridge.pipeline.run.Run`) writes both
to the archive. :data:`STAGE_FUNCTIONS` maps every stage of ``runfile.STAGES`` to its function.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from ..model import Body, ImpactSetup
from .analyse import analysis_stage
from .impact import impact_stage
from .reaccumulation import reaccumulate_stage
from .services import StageServices


def pebbles_stage(svc: StageServices, resume: bool):
    from ..pebbles import sample_pebbles

    opts = svc.options("pebbles")
    density = getattr(opts, "density", None) or svc.config.material.rho0
    peb = sample_pebbles(opts, density, svc.rng("pebbles"))
    r = peb.radius
    summary = {"n_pebbles": peb.n, "r_min_m": float(r.min()), "r_max_m": float(r.max()),
               "r_median_m": float(np.median(r)), "total_mass_kg": float(peb.mass.sum()),
               "total_volume_m3": float((4 / 3 * np.pi * r**3).sum())}
    return peb, summary


def aggregate_stage(svc: StageServices, resume: bool):
    peb = svc.upstream("pebbles")
    agg = svc.backend("aggregate").aggregate(peb, svc.context("aggregate", resume))
    if svc.figures_on:
        svc.figures("aggregate", agg)
    return agg, dict(agg.summary)


def excise_stage(svc: StageServices, resume: bool):
    from ..excise import excise
    from ..pebbles import check_resolution
    from ..shapes import load_shape

    agg = svc.upstream("aggregate")
    shape = load_shape(svc.options("shape"), svc.config.base_dir)
    check_resolution(svc.options("pebbles"), h=svc.h or None, target_radius=shape.equivalent_radius)
    ex = excise(agg, shape, svc.options("excise"), h=svc.h, rng=svc.rng("excise"))
    if svc.figures_on:
        peb = svc.options("pebbles")
        svc.figures("excise", ex, alpha=peb.alpha, r_min=peb.r_min, r_max=peb.r_max)
    return ex, dict(ex.summary)


def fill_stage(svc: StageServices, resume: bool):
    ex = svc.upstream("excise")
    body = svc.backend("fill").fill(ex, svc.config.material, svc.context("fill", resume))
    if svc.figures_on:
        svc.figures("body", body, ex)
    return body, dict(body.summary)


def impact_setup(svc: StageServices) -> ImpactSetup:
    """Target + projectile as the impact stage hands them to the solver."""
    from ..projectile import make_impact

    body: Body = svc.upstream("fill")
    ex = svc.upstream("excise")
    return make_impact(body, ex.shape, svc.config.material, svc.options("impact"))


#: stage name -> its function ``(services, resume) -> (output, summary)``, for every stage of
#: ``runfile.STAGES`` (the impact stage also takes the MPI ``rank``)
STAGE_FUNCTIONS: dict[str, Callable[..., tuple[Any, dict]]] = {
    "pebbles": pebbles_stage,
    "aggregate": aggregate_stage,
    "excise": excise_stage,
    "fill": fill_stage,
    "impact": lambda svc, resume, rank=0: impact_stage(svc, impact_setup(svc), resume, rank),
    "analysis": analysis_stage,
    "reaccumulate": reaccumulate_stage,
}
