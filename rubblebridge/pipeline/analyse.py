"""The ``analysis`` stage over a run archive (used by ``rubblebridge run`` and ``rubblebridge analyse``)."""

from __future__ import annotations

import dataclasses
import json
import logging
import time
import tomllib
from pathlib import Path
from typing import Any, Mapping

from ..archive import Archive
from ..constants import G_SI
from ..errors import ArchiveError, InputError
from ..model import ImpactSetup
from ..analysis.core import AnalysisOptions, AnalysisResult, analyse

log = logging.getLogger("rubblebridge.pipeline.analyse")


def analyse_archive(archive: Archive | str | Path, setup: ImpactSetup | None = None,
                    opts: AnalysisOptions | None = None, *, figures: bool = True, G: float = G_SI) -> AnalysisResult:
    """Analyse the last snapshot of an archive against the impact setup's initial body.

    setup: the impact stage output (read from the archive when None). Figures go to
    ``RUN_figures/`` next to the archive when ``figures`` and ``opts.figures``; their
    folder is recorded as ``summary["figures_dir"]``. A plotting failure is logged, not fatal.
    Does not write the stage (the caller does).
    """
    a = archive if isinstance(archive, Archive) else Archive(archive)
    opts = opts or AnalysisOptions()
    if setup is None:
        setup = a.read_stage("impact")
    if not isinstance(setup, ImpactSetup):
        raise ArchiveError(f"{a.path}: the impact stage output is a {type(setup).__name__}, not an ImpactSetup")
    if a.n_snapshots() == 0:
        raise ArchiveError(f"{a.path}: no snapshots to analyse (run the impact stage)")
    final = a.snapshot(-1)
    result = analyse(setup.body, final, opts, impact_point=setup.impact_point, q_J_per_kg=setup.q_J_per_kg, G=G)
    summary = dict(result.summary)
    if figures and opts.figures:
        from ..analysis.figures import figures_dir, write_figures

        out = figures_dir(a.path)
        try:
            paths = write_figures(result, setup.body, final, out)
            summary["figures_dir"] = str(out)
            summary["n_figures"] = sum(1 for p in paths if p.suffix == ".png")
        except Exception as e:  # figures must never lose a computed analysis
            log.warning("analysis figures failed: %s: %s", type(e).__name__, e)
    return dataclasses.replace(result, summary=summary)


def _run_file_data(a: Archive) -> dict:
    text = a.provenance().get("run_file") or ""
    if not text:
        return {}
    from ..runfile import apply_overrides

    try:
        overrides = json.loads(a.provenance().get("overrides") or "{}")
    except ValueError:
        overrides = {}
    for loads in (tomllib.loads, json.loads):
        try:
            return apply_overrides(dict(loads(text)), overrides)
        except Exception:
            continue
    log.warning("%s: the stored run file cannot be parsed; using default analysis options", a.path)
    return {}


def analyse_file(path: str | Path, overrides: Mapping[str, Any] | None = None, *, figures: bool = True
                 ) -> AnalysisResult:
    """``rubblebridge analyse RUN.h5``: analyse and write the ``analysis`` stage + summary.

    Options: the archive's stored ``[analysis]`` table with ``overrides`` on top. The
    stage is written with the run file's analysis hash, so a later ``rubblebridge run``
    of the same run file treats it as up to date (and recomputes it when options differ).
    """
    from .. import runfile

    a = Archive(path)
    if not a.exists:
        raise InputError(f"{path}: no such run archive")
    data = _run_file_data(a)
    table = dict(data.get("analysis", {}) or {})
    table.update(overrides or {})
    opts = AnalysisOptions.from_mapping(table, where="analysis")
    config_hash = ""
    if data:
        data = {**data, "analysis": table}
        try:
            cfg = runfile.parse(data, base_dir=a.path.parent, sections=("analysis",))
            config_hash = cfg.stage_hash("analysis")
        except InputError as e:
            log.warning("%s: stored run file no longer validates (%s); stage hash left empty", a.path, e)
    t0 = time.perf_counter()
    result = analyse_archive(a, None, opts, figures=figures)
    summary = {**result.summary, "wall_time_s": time.perf_counter() - t0}
    a.write_stage("analysis", result, summary, config_hash)
    return dataclasses.replace(result, summary=summary)


def analysis_stage(svc, resume: bool):
    """The ``analysis`` stage: the last snapshot against the impact set-up (a
    :class:`~rubblebridge.pipeline.services.StageServices` ``svc``)."""
    setup = svc.upstream("impact")
    result = analyse_archive(svc.archive, setup, svc.options("analysis"), figures=svc.figures_on)
    return result, dict(result.summary)
