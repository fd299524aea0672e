"""The optional ``reaccumulate`` stage (MODEL.md §10): the impact's end state handed to a
reaccumulator backend as spheres (:func:`rubblebridge.reaccumulate.handoff`), integrated under
self-gravity, summarised and plotted. SI units."""

from __future__ import annotations

import logging
from typing import Mapping

import numpy as np

from ..errors import InputError
from ..model import Reaccumulation
from ..reaccumulate import handoff, write_figures
from .services import StageServices

log = logging.getLogger("rubblebridge.reaccumulate")


def reaccumulate_stage(svc: StageServices, resume: bool) -> tuple[Reaccumulation, dict]:
    """The ``reaccumulate`` stage: hand-off of the impact's
    last snapshot (fragments as labelled by the analysis stage), the backend's integration,
    summary and figures."""
    setup = svc.upstream("impact")
    analysis = svc.upstream("analysis")
    if svc.archive.n_snapshots() == 0:
        raise InputError("reaccumulate: the archive holds no impact snapshot")
    final = svc.archive.snapshot(-1)
    backend = svc.backend("reaccumulate")
    o = backend.options
    aopts = svc.options("analysis")
    fid = None
    parts = getattr(analysis, "particles", None)
    if isinstance(parts, Mapping) and "fragment_id" in parts:
        fid = np.asarray(parts["fragment_id"], np.int64)
    ho = handoff(setup.body, final, fragment_id=fid, link_length_factor=getattr(aopts, "link_length_factor", None),
                 damage_threshold=getattr(aopts, "damage_threshold", 1.0),
                 damage_proxy=getattr(aopts, "damage_proxy", "damage"), density=o.density, G=o.G)
    log.info("reaccumulate: %d bodies (%d fragments, %d free particles) from the snapshot at t = %.4g s; "
             "t_ff = %.4g s", ho.n, int((ho.fragment_id >= 0).sum()), int((ho.fragment_id < 0).sum()), ho.time_s,
             ho.t_ff_s)
    res = backend.reaccumulate(ho, svc.context("reaccumulate", resume))
    summary = dict(res.summary)
    summary["backend"] = svc.config.backends["reaccumulate"]
    asum = getattr(analysis, "summary", {}) or {}
    if "m_lr_fraction" in asum:
        summary["m_lr_fraction_before"] = float(asum["m_lr_fraction"])
    if svc.figures_on:
        try:
            for p in write_figures(res, ho, svc.figures_dir):
                log.info("figure: %s", p)
        except Exception as e:  # figures must never lose a computed stage
            log.warning("figures for reaccumulate failed: %s: %s", type(e).__name__, e)
    return res, summary
