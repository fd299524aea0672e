"""What a stage may use of its run: the :class:`StageServices` the scheduler
(:class:`rubblebridge.pipeline.run.Run`) hands to every stage function.

A stage is a function ``stage(services, resume) -> (output, summary)`` (see
:mod:`rubblebridge.pipeline.stages`); it reads the run file's options, earlier stages' outputs
and the archive through this object, never through the scheduler, so data flows one way:
run file -> options -> stage -> output + summary -> archive. SI units.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .. import runfile
from ..archive import Archive
from ..backends import StageContext
from ..options import Options

log = logging.getLogger("rubblebridge.run")


@dataclass
class StageServices:
    """config: the validated run file; archive: the run's archive; progress: show progress bars;
    upstream(stage): the output of an earlier stage (read from the archive when up to date, else
    computed first); wall_before: wall time (s) of a stage's interrupted part, by stage, that the
    scheduler adds to the stage's ``wall_time_s`` (the impact stage sets it when it resumes)."""

    config: runfile.RunConfig
    archive: Archive
    progress: bool
    upstream: Callable[[str], Any]
    wall_before: dict[str, float] = field(default_factory=dict)

    @property
    def workdir(self) -> Path:
        """Checkpoints and scratch files of the stages: ``RUN.work/<stage>``."""
        return self.archive.path.with_suffix(".work")

    def options(self, section: str) -> Options:
        """The validated options of a run-file table (defaults when the table is absent)."""
        opts = self.config.options
        if section not in opts:
            cls = runfile._load_options_class(section)
            opts[section] = cls.from_mapping(self.config.tables.get(section, {}), where=section)
        return opts[section]

    def backend(self, section: str):
        """The backend a backend table names, built from its options (None: gravity "none")."""
        from ..plugins import get_registry

        name = self.config.backends[section]
        if name is None:
            return None
        cls = get_registry().get(runfile.BACKEND_SECTIONS[section], name)
        return cls(self.config.options[section])

    def context(self, stage: str, resume: bool, **kw: Any) -> StageContext:
        """A backend's :class:`~rubblebridge.backends.StageContext` for ``stage`` (its work folder,
        seed, resume flag, progress and logger)."""
        wd = self.workdir / stage
        wd.mkdir(parents=True, exist_ok=True)
        return StageContext(workdir=wd, seed=self.config.seed * 1000 + runfile.STAGES.index(stage), resume=resume,
                            progress=self.progress, log=logging.getLogger(f"rubblebridge.{stage}"), **kw)

    def rng(self, stage: str) -> np.random.Generator:
        """The stage's random numbers: ``default_rng([seed, k])`` for the k-th stage."""
        return np.random.default_rng([self.config.seed, runfile.STAGES.index(stage)])

    @property
    def figures_on(self) -> bool:
        return bool(self.config.options["output"].figures)

    @property
    def figures_dir(self) -> Path:
        return self.archive.path.with_name(self.archive.path.stem + "_figures")

    def figures(self, kind: str, *objs: Any, **options: Any) -> None:
        """Stage figures beside the archive; a plotting failure is logged, never fatal."""
        try:
            from .. import figures

            for p in figures.stage_figures(kind, self.figures_dir, *objs, **options):
                log.info("figure: %s", p)
        except Exception as e:  # figures must never lose a computed stage
            log.warning("figures for %s failed: %s: %s", kind, type(e).__name__, e)

    @property
    def h(self) -> float:
        """The fill's smoothing length h (m; FillerOptions.h), 0 without [fill] options."""
        fill = self.config.options.get("fill")
        return float(fill.h) if fill is not None else 0.0
