"""The pipeline's scheduler: pebbles -> aggregate -> excise -> fill -> impact -> analysis
(-> reaccumulate).

:class:`Run` decides which stages to compute, hands each stage function
(:mod:`rubblebridge.pipeline.stages`) a :class:`~rubblebridge.pipeline.services.StageServices`
and writes what it returns. Each stage reads its inputs from the previous stage's output in the
run archive and writes its own output and summary there, so that an interrupted or changed run
restarts from the first stage whose inputs changed::

    run = Run.from_toml("inputs/quickstart.toml")
    summaries = run.execute(until="fill")     # {"pebbles": {...}, ..., "fill": {...}}
    body = run.load("fill")                   # the rubblebridge.model.Body

Everything is reproducible from ``seed``: stage ``k`` draws its random numbers
from ``numpy.random.default_rng([seed, k])``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import platform
import shutil
import subprocess
import time
from importlib import metadata
from pathlib import Path
from typing import Any, Mapping

from .. import runfile
from ..archive import Archive
from ..errors import ArchiveError, InputError
from ..model import ImpactSetup
from ..mpi import mpi_comm  # also imported from here by the CLI and verify
from .services import StageServices
from .stages import STAGE_FUNCTIONS, impact_setup

log = logging.getLogger("rubblebridge.run")
STAGES = runfile.STAGES
#: the host's own dependencies recorded in the provenance (each backend adds its ``requires``)
_PACKAGES = ("numpy", "scipy", "numba", "trimesh", "h5py", "MDAnalysis", "pluggy", "mpi4py", "matplotlib")


def _versions(backends: tuple[type, ...] = ()) -> dict[str, str]:
    """Versions of python, the host's packages and the distributions providing the modules the
    run's ``backends`` (classes) require."""
    out = {"python": platform.python_version()}
    names = list(_PACKAGES)
    if any(getattr(b, "requires", ()) for b in backends):
        dists = metadata.packages_distributions()
        for b in backends:
            for mod in getattr(b, "requires", ()):
                names += dists.get(mod.split(".")[0], [mod.split(".")[0]])
    for p in dict.fromkeys(names):
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            pass
    from ..version import __version__

    out["rubblebridge"] = __version__
    return out


def _git_revision(where: Path) -> str:
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=5)
        return r.stdout.strip() if r.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def _stage_index(stage: str | None, what: str) -> int | None:
    if stage is None:
        return None
    if stage not in STAGES:
        raise InputError(f"{what} = {stage!r}: must be one of {', '.join(STAGES)}")
    return STAGES.index(stage)


class Run:
    """One simulation described by a validated run file."""

    def __init__(self, config: runfile.RunConfig, output: str | Path | None = None, progress: bool = True):
        self.config = config
        self.archive = Archive(config.archive_path(output))
        self.progress = progress
        self._cache: dict[str, Any] = {}
        #: what the stages may use of this run (they never reach into it)
        self.services = StageServices(config, self.archive, progress, upstream=self._ensure)

    # -- construction ----------------------------------------------------------
    @classmethod
    def from_toml(cls, path: str | Path, output: str | Path | None = None,
                  overrides: Mapping[str, Any] | None = None, progress: bool = True) -> "Run":
        return cls(runfile.load(path, overrides), output=output, progress=progress)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base_dir: str | Path = ".", output: str | Path | None = None,
                  name: str = "run", progress: bool = True) -> "Run":
        # the text stored for provenance is the mapping as JSON
        cfg = runfile.parse(data, base_dir=base_dir, text=json.dumps(data, default=str, indent=1), name=name)
        return cls(cfg, output=output, progress=progress)

    @property
    def archive_path(self) -> Path:
        return self.archive.path

    @property
    def workdir(self) -> Path:
        return self.services.workdir

    # -- running ---------------------------------------------------------------
    def execute(self, until: str | None = None, from_stage: str | None = None) -> dict[str, dict]:
        """Run the stages up to ``until`` (inclusive); with ``from_stage`` recompute
        from that stage even when the archive has it. Returns the stage summaries.

        Under ``mpirun -np N`` (N > 1) rank 0 runs every stage and owns the archive;
        the other ranks join only the solver of the impact stage (it is collective)."""
        i_until = _stage_index(until, "--until")
        i_from = _stage_index(from_stage, "--from")
        last = len(STAGES) - 1 if i_until is None else i_until
        if i_from is not None and i_from > last:
            raise InputError(f"--from {from_stage} comes after --until {until}")
        comm = mpi_comm()
        if comm is None:
            self._prepare(i_from)
            for stage in STAGES[: last + 1]:
                self._ensure(stage)
            return self.archive.summaries()
        return self._execute_mpi(comm, last, i_from)

    def _prepare(self, i_from: int | None) -> None:
        if self.archive.exists:
            self.archive.repair_structure()   # stage groups deleted or added outside rubblebridge
        self._write_provenance()
        if i_from is not None:
            for s in STAGES[:i_from]:
                problem = self.archive.stage_problem(s)
                if problem is not None:  # damage is a runtime failure (exit 1), not bad input
                    raise ArchiveError(f"--from {STAGES[i_from]}: stage {s!r} is damaged ({problem}); "
                                       "run without --from to recompute it")
                done, h = self.archive.stage_status(s, check=False)
                if not done or h != self.config.stage_hash(s):
                    raise InputError(f"--from {STAGES[i_from]}: stage {s!r} is missing or out of date in "
                                     f"{self.archive.path}; run without --from first")
            self.archive.invalidate_from(STAGES[i_from])

    def _execute_mpi(self, comm, last: int, i_from: int | None) -> dict[str, dict]:
        rank, i_impact = comm.Get_rank(), STAGES.index("impact")

        def collective(fn):
            """Run fn on rank 0; every rank raises what rank 0 raised."""
            err = None
            if rank == 0:
                try:
                    out = fn()
                except Exception as e:  # re-raised on every rank below
                    err = e
            err = comm.bcast(err, root=0)
            if err is not None:
                raise err
            return comm.bcast(out if rank == 0 else None, root=0)

        def stages(first: int, stop: int) -> None:
            for s in STAGES[first:stop + 1]:
                self._ensure(s)

        def prepare() -> None:
            self._prepare(i_from)
            stages(0, min(last, i_impact - 1))

        collective(prepare)
        if last >= i_impact:
            state = collective(lambda: self._begin("impact"))
            if state is not None:  # to compute: every rank builds the setup and runs the solver
                resume, t0 = state
                err = None
                try:
                    out, summary = STAGE_FUNCTIONS["impact"](self.services, resume, rank=rank)
                except Exception as e:
                    err = e
                errs = comm.allgather(err)
                first = next((e for e in errs if e is not None), None)
                if first is not None:
                    raise first
                collective(lambda: self._finish("impact", out, summary, t0))
            if last > i_impact:
                collective(lambda: stages(i_impact + 1, last))
        return collective(self.archive.summaries)

    def _begin(self, stage: str) -> tuple[bool, float] | None:
        """None when the archive holds ``stage`` up to date; else (resume, start time)
        after marking the stage as started."""
        want = self.config.stage_hash(stage)
        problem = self.archive.stage_problem(stage)
        if problem is not None:  # damaged: never "up to date"; recompute it and every later stage
            log.warning("stage %s: the archive's copy is damaged (%s); recomputing it and every later stage",
                        stage, problem)
            self.archive.invalidate_from(stage)
        done, have = self.archive.stage_status(stage, check=False)
        if done and have == want:
            log.info("stage %s: up to date in %s", stage, self.archive.path)
            return None
        resume = (have == want)  # present, same inputs, not complete: interrupted
        if have is not None and have != want:
            log.info("stage %s: inputs changed, recomputing it and every later stage", stage)
            self.archive.invalidate_from(stage)
        if not resume:
            shutil.rmtree(self.workdir / stage, ignore_errors=True)  # stale checkpoints
            # mark the stage as started, so that a killed run resumes it from its checkpoints
            self.archive.write_stage(stage, None, {}, want, complete=False)
        log.info("stage %s: %s", stage, "resuming" if resume else "running")
        return resume, time.perf_counter()

    def _finish(self, stage: str, out: Any, summary: Mapping[str, Any], t0: float) -> None:
        # wall_time_s counts the whole stage: an interrupted part carried in the archive (impact) is added
        summary = {**summary, "wall_time_s": self.services.wall_before.pop(stage, 0.0) + time.perf_counter() - t0}
        self.archive.write_stage(stage, out, summary, self.config.stage_hash(stage))
        shutil.rmtree(self.workdir / stage, ignore_errors=True)  # its checkpoints are no longer needed
        with contextlib.suppress(OSError):
            self.workdir.rmdir()  # only when empty
        self._cache[stage] = out
        if stage in ("impact", "analysis"):
            self._write_xdmf()
        self._hook(stage, summary)
        log.info("stage %s: done in %.1f s", stage, summary["wall_time_s"])

    def _write_xdmf(self) -> None:
        """RUN.xdmf beside the archive (ParaView / VisIt); a failure is a warning, not a lost run."""
        from ..exports.xdmf import write_xdmf

        try:
            log.info("xdmf: %s", write_xdmf(self.archive.path))
        except Exception as e:  # noqa: BLE001 - the archive is complete; `rubblebridge export xdmf` retries
            log.warning("xdmf: not written (%s: %s); `rubblebridge export xdmf %s` writes it",
                        type(e).__name__, e, self.archive.path)

    def _ensure(self, stage: str) -> Any:
        """Output of ``stage``: from the archive when up to date, else computed."""
        if stage in self._cache:
            return self._cache[stage]
        if not self.stage_on(stage):
            return None  # an optional stage switched off: nothing computed, nothing written
        state = self._begin(stage)
        if state is None:
            out = self.archive.read_stage(stage)
        else:
            resume, t0 = state
            out, summary = STAGE_FUNCTIONS[stage](self.services, resume)
            self._finish(stage, out, summary, t0)
        self._cache[stage] = out
        return out

    def stage_on(self, stage: str) -> bool:
        """False for an optional stage the run file does not switch on (``reaccumulate``
        without a ``[reaccumulate]`` table, or with ``enabled = false``)."""
        if stage not in runfile.OPTIONAL_STAGE_SECTIONS:
            return True
        if self.config.backends.get(stage) is None:
            return False
        return bool(getattr(self.config.options.get(stage), "enabled", True))

    def load(self, stage: str) -> Any:
        """The output dataclass of a stage (computing it if needed)."""
        _stage_index(stage, "stage")
        if not self.stage_on(stage):
            raise InputError(f"stage {stage!r} is off: add a [{stage}] table (enabled = true) to the run file")
        return self._ensure(stage)

    def build_impact_setup(self) -> ImpactSetup:
        """Target + projectile as the impact stage would hand them to the solver."""
        return impact_setup(self.services)

    # -- helpers ----------------------------------------------------------------
    def _write_provenance(self) -> None:
        overrides = json.dumps(self.config.overrides, sort_keys=True, default=str)
        if self.archive.exists:
            try:
                prov = self.archive.provenance()
            except ArchiveError as e:  # damaged provenance attributes: written again below
                if not self.archive.has_hdf5_signature():
                    raise
                log.warning("%s; writing the provenance again", e)
                prov = {}
            if prov.get("run_file") == self.config.text and prov.get("overrides", "{}") == overrides:
                return
        self.archive.write_provenance(run_file=self.config.text, overrides=overrides, seed=self.config.seed,
                                      name=self.config.name,
                                      run_file_path=str(self.config.path or ""),
                                      package_versions=_versions(self._backend_classes()),
                                      git_revision=_git_revision(Path(__file__).parent))

    def _backend_classes(self) -> tuple[type, ...]:
        """The classes of the backends the run file names (None: gravity "none", stage off)."""
        from ..plugins import get_registry

        reg = get_registry()
        return tuple(reg.get(runfile.BACKEND_SECTIONS[s], n) for s, n in self.config.backends.items()
                     if n is not None and n in reg.names(runfile.BACKEND_SECTIONS[s]))

    def _hook(self, stage: str, summary: Mapping[str, Any]) -> None:
        from ..plugins import get_registry

        get_registry().pm.hook.rubblebridge_stage_finished(stage=stage, summary=dict(summary),
                                                           archive=str(self.archive.path))
