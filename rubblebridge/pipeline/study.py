"""Study files: one run file, many members (MODEL.md §11; thesis Table 3.2).

A study file is a run file with a ``[study]`` table. Its members are the product of up to
five axes, each optional, in this order::

    [study]
    name = "exp1_matrix"            # default: the file's stem
    output_dir = "runs/exp1"         # default: runs/<name>, relative to the file
    thesis = "exp1"                  # the published experiment the report compares with
    seeds = [1, 2]                   # replicas: every member once per seed (the run file's `seed`)
    processes = 2                    # members at once (local executor; workers of the embedded Dask cluster)
    threads = 1                      # threads per member: the same on every executor
    ranks = 1                        # MPI ranks per member (mpirun -np), for a cluster
    [study.sets.a]                   # named sets: dotted run-file overrides
    "pebbles.alpha" = 1.95
    [study.matrix]                   # the product of these keys' values
    "pebbles.r_min" = [6.86, 13.72]
    [study.series]                   # a 1-D series (the Q*_D search)
    vary = "impact.speed"
    values = [1000.0, 3000.0]
    # scatter: impact points, each a table of impact keys
    scatter = [{lon_deg = 0.0, lat_deg = 0.0}, {lon_deg = 90.0, lat_deg = 0.0}]

A ``[campaign]`` file (vary, values, processes, name, output_dir, level) is read as a study
with one series, and its members keep the campaign's names and archives. Every member is a
complete run archived as ``<output_dir>/<member>.h5md``. Everything here is SI.
"""

from __future__ import annotations

import copy
import itertools
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..errors import InputError, show
from ..options import Options, opt

#: the published experiments a report can compare with (rubblebridge.pipeline.thesis)
THESIS_EXPERIMENTS = ("", "exp1", "exp2", "exp3", "steins")
_AXES = ("sets", "matrix", "scatter", "series")
_NAME_OK = re.compile(r"[^A-Za-z0-9._,+-]+")


@dataclass(frozen=True)
class StudyOptions(Options):
    """The scalar keys of the ``[study]`` table."""

    name: str = opt("", doc="study name (default: the file's stem)")
    output_dir: str = opt("", doc="folder of the member archives (default runs/<name>, relative to the file)")
    thesis: str = opt("", choices=THESIS_EXPERIMENTS, doc="published experiment the report compares with")
    size: str = opt("", choices=("", "laptop", "full"), doc="laptop (runs on 2 cores) or full (the thesis's "
                                                            "geometry, for a cluster); for the report")
    seeds: tuple[int, ...] = opt((), scale_free=True, doc="replicas: every member once per seed")
    processes: int = opt(1, ge=1, le=4096, doc="members run at once (local processes, or workers of the "
                                                "embedded Dask cluster)")
    threads: int = opt(1, ge=1, le=256, doc="threads per member (numba / OpenMP), the same on every executor")
    ranks: int = opt(1, ge=1, le=100_000, doc="MPI ranks per member (mpirun -np)")
    retries: int = opt(0, ge=0, le=10, doc="times Dask reruns a member that failed (it resumes its archive)")
    level: float = opt(0.5, gt=0.0, lt=1.0, doc="M_lr / M_target level defining Q*_D (series)")

    def validate(self) -> None:
        if any(c in self.name for c in "/\\\0"):
            raise InputError(f"study.name = {self.name!r}: must not contain path separators")
        for s in self.seeds:
            if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 2**63:
                raise InputError(f"study.seeds = {show(list(self.seeds))}: must be integers >= 0")
        if len(set(self.seeds)) != len(self.seeds):
            raise InputError(f"study.seeds = {list(self.seeds)}: must be distinct")


@dataclass(frozen=True)
class JobqueueOptions(Options):
    """``[study.jobqueue]``: the batch jobs of ``--executor dask --cluster slurm|pbs`` (dask-jobqueue).
    Each job is one Dask worker running one member at a time with ``ranks`` MPI tasks."""

    queue: str = opt("", doc="partition (SLURM) or queue (PBS)")
    account: str = opt("", doc="account / project charged")
    walltime: str = opt("24:00:00", doc="wall time of each job, HH:MM:SS (a member must fit; it resumes if not)")
    memory: str = opt("16GB", doc="memory of each job, e.g. \"64GB\"")
    max_jobs: int = opt(16, ge=1, le=100_000, doc="jobs queued at once (members running at once)")
    python: str = opt("", doc="the interpreter on the compute nodes (default: this one)")
    prologue: tuple[str, ...] = opt((), doc="shell lines before the worker starts (module load ..., source ...)")
    directives: tuple[str, ...] = opt((), doc="extra #SBATCH / #PBS directives, e.g. \"--constraint=cpu\"")
    resource_spec: str = opt("", doc="PBS -l resources (default select=1:ncpus=R*T:mpiprocs=R:mem=MEMORY)")

    def validate(self) -> None:
        if not re.fullmatch(r"(\d+-)?\d{1,3}:\d{2}:\d{2}", self.walltime):
            raise InputError(f"study.jobqueue.walltime = {self.walltime!r}: must be HH:MM:SS (or D-HH:MM:SS)")
        if not re.fullmatch(r"\d+(\.\d+)?\s*[KMGT]i?B", self.memory):
            raise InputError(f"study.jobqueue.memory = {self.memory!r}: must be a size such as \"16GB\"")


@dataclass(frozen=True)
class Series:
    """A 1-D series: one member per value of a dotted key."""

    vary: str
    values: tuple[float, ...]


@dataclass(frozen=True)
class StudyMember:
    """One run of a study: its name, its labels (axis -> value), the overrides that make its run
    file from the study's base, and its archive."""

    index: int
    name: str
    labels: dict
    overrides: dict
    archive: Path


@dataclass(frozen=True)
class Study:
    """A parsed study file: the base run-file data (without [study]), options and axes."""

    data: dict
    options: StudyOptions
    base_dir: Path
    name: str
    output_dir: Path
    sets: dict = field(default_factory=dict)        # name -> {dotted: value}
    matrix: dict = field(default_factory=dict)      # dotted -> tuple of values
    scatter: tuple = ()                             # ({dotted: value}, ...)
    series: Series | None = None
    jobqueue: JobqueueOptions = field(default_factory=JobqueueOptions)
    campaign: bool = False                          # read from a [campaign] table

    # -- reading -----------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path, *, output_dir: str | Path | None = None, processes: int | None = None
             ) -> "Study":
        from ..runfile import read_toml

        p = Path(path)
        _, data = read_toml(p, what="study file")
        return cls.from_dict(data, base_dir=p.parent, default_name=p.stem, output_dir=output_dir,
                             processes=processes)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, base_dir: str | Path = ".", default_name: str = "study",
                  output_dir: str | Path | None = None, processes: int | None = None, check: bool = True
                  ) -> "Study":
        data = copy.deepcopy(dict(data))
        if "study" in data and "campaign" in data:
            raise InputError("[campaign] and [study]: give one (a [campaign] is a study with one series)")
        campaign = "campaign" in data
        table = data.pop("campaign" if campaign else "study", None)
        if table is None:
            raise InputError("[study]: missing; a study file is a run file with a [study] table "
                             "(sets, matrix, scatter, series, seeds)")
        where = "campaign" if campaign else "study"
        if not isinstance(table, Mapping):
            raise InputError(f"{where} = {show(table)}: must be a table ([{where}])")
        table = dict(table)
        if campaign:
            table = _campaign_table(table)
        if processes is not None:
            table["processes"] = processes
        axes = {k: table.pop(k) for k in _AXES if k in table}
        jq = table.pop("jobqueue", {})
        if not isinstance(jq, Mapping):
            raise InputError(f"study.jobqueue = {show(jq)}: must be a table ([study.jobqueue])")
        opts = StudyOptions.from_mapping(table, where=where)
        name = opts.name or data.get("name") or default_name
        base = Path(base_dir)
        out = Path(output_dir) if output_dir is not None else Path(opts.output_dir or f"runs/{name}")
        if not out.is_absolute() and output_dir is None:
            out = Path(os.path.normpath(base / out))   # "inputs/thesis/../../runs/x" -> "runs/x"
        st = cls(data, opts, base, str(name), out, sets=_sets(axes.get("sets")), matrix=_matrix(axes.get("matrix")),
                 scatter=_scatter(axes.get("scatter")), series=_series(axes.get("series"), where),
                 jobqueue=JobqueueOptions.from_mapping(jq, where="study.jobqueue"), campaign=campaign)
        if len(st.members()) < 2:
            raise InputError(f"[{where}]: {len(st.members())} member; a study needs at least 2 (give sets, "
                             "matrix, scatter, series or seeds)")
        if check:
            st.check_members()
        return st

    def check_members(self) -> None:
        """Validate every member's run file up front (an InputError names the member)."""
        from .. import runfile

        for m in self.members():
            try:
                runfile.parse(self.member_data(m), base_dir=self.base_dir)
            except InputError as e:
                raise InputError(f"study member {m.name}: {e}") from None

    # -- members -----------------------------------------------------------------------------
    def members(self) -> list[StudyMember]:
        """Every member, in the order sets x matrix x scatter x series x seeds."""
        sets = list(self.sets.items()) or [(None, {})]
        keys = list(self.matrix)
        combos = list(itertools.product(*(self.matrix[k] for k in keys))) if keys else [()]
        points = list(enumerate(self.scatter)) or [(None, {})]
        values = list(self.series.values) if self.series else [None]
        seeds = list(self.options.seeds) or [None]
        out = []
        for (sname, sov), combo, (ip, pov), value, seed in itertools.product(sets, combos, points, values, seeds):
            labels: dict[str, Any] = {}
            ov: dict[str, Any] = {}
            parts: list[str] = []
            if sname is not None:
                labels["set"] = sname
                ov.update(sov)
                parts.append(sname)
            for k, v in zip(keys, combo):
                labels[k] = v
                ov[k] = v
                parts.append(f"{k.split('.')[-1]}_{_text(v)}")
            if ip is not None:
                labels["point"] = ip
                labels.update(pov)
                ov.update(pov)
                parts.append(f"p{ip}")
            if value is not None:
                labels[self.series.vary] = value
                ov[self.series.vary] = value
                parts.append(f"{self.series.vary.split('.')[-1]}_{_text(value)}")
            if seed is not None:
                labels["seed"] = seed
                ov["seed"] = seed
                parts.append(f"s{seed}")
            i = len(out)
            name = _NAME_OK.sub("-", "_".join([f"{i:02d}"] + parts))
            out.append(StudyMember(i, name, labels, ov, self.output_dir / f"{name}.h5md"))
        return out

    def member_data(self, m: StudyMember) -> dict:
        """The member's run-file mapping (the base with its overrides; name = <study>_<member>)."""
        from ..runfile import apply_overrides

        d = apply_overrides(copy.deepcopy(self.data), m.overrides)
        d["name"] = f"{self.name}_{m.name}"
        return d

    def reaccumulates(self) -> bool:
        """True when the members run the ``reaccumulate`` stage (M_lr after re-accumulation, Q*_D)."""
        t = self.data.get("reaccumulate")
        return isinstance(t, Mapping) and bool(t.get("enabled", True))

    @property
    def last_stage(self) -> str:
        return "reaccumulate" if self.reaccumulates() else "analysis"

    def describe(self) -> dict:
        """The axes as JSON-able data (written into study.json, read by the report)."""
        return {"name": self.name, "thesis": self.options.thesis, "size": self.options.size,
                "sets": self.sets, "matrix": {k: list(v) for k, v in self.matrix.items()},
                "scatter": [dict(p) for p in self.scatter],
                "series": ({"vary": self.series.vary, "values": list(self.series.values)} if self.series else None),
                "seeds": list(self.options.seeds), "level": self.options.level, "last_stage": self.last_stage,
                "threads": self.options.threads, "ranks": self.options.ranks}


def check_study(cfg) -> None:
    """The ``[study]`` or ``[campaign]`` table of a parsed run file (a
    :class:`rubblebridge.runfile.RunConfig`), as ``rubblebridge validate`` checks it."""
    if "study" in cfg.tables or "campaign" in cfg.tables:
        Study.from_dict({**cfg.tables, "seed": cfg.seed, "name": cfg.name}, base_dir=cfg.base_dir,
                        default_name=cfg.name)


# ------------------------------------------------------------------------------ axis parsing


def _text(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return ",".join(_text(x) for x in v)
    return str(v)


def _check_key(key: Any, where: str) -> str:
    from ..runfile.read import _DOTTED

    if not isinstance(key, str) or not _DOTTED.fullmatch(key) or key.split(".")[0] in ("study", "campaign"):
        raise InputError(f"{where}: key {show(key)} must be a dotted run-file key such as \"impact.speed\"")
    return key


def _sets(raw: Any) -> dict:
    if raw is None:
        return {}
    if not isinstance(raw, Mapping) or not raw:
        raise InputError(f"study.sets = {show(raw)}: must be a table of named sets ([study.sets.a] ...)")
    out = {}
    for name, ov in raw.items():
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,39}", str(name)):
            raise InputError(f"study.sets.{show(name)}: a set name is 1-40 letters, digits, _ . + -")
        if not isinstance(ov, Mapping):
            raise InputError(f"study.sets.{name} = {show(ov)}: must be a table of dotted run-file keys")
        out[str(name)] = {_check_key(k, f"study.sets.{name}"): v for k, v in ov.items()}
    return out


def _matrix(raw: Any) -> dict:
    if raw is None:
        return {}
    if not isinstance(raw, Mapping) or not raw:
        raise InputError(f"study.matrix = {show(raw)}: must be a table of dotted keys, each a list of values")
    out = {}
    for k, v in raw.items():
        _check_key(k, "study.matrix")
        if not isinstance(v, (list, tuple)) or not v:
            raise InputError(f"study.matrix.\"{k}\" = {show(v)}: must be a non-empty list of values")
        if len({repr(x) for x in v}) != len(v):
            raise InputError(f"study.matrix.\"{k}\" = {show(v)}: values must be distinct")
        out[k] = tuple(v)
    return out


def _scatter(raw: Any) -> tuple:
    if raw is None:
        return ()
    if not isinstance(raw, (list, tuple)) or not raw:
        raise InputError(f"study.scatter = {show(raw)}: must be a list of impact points, each a table of impact "
                         "keys ({lon_deg = 0.0, lat_deg = 0.0} or {direction = [1, 0, 0]})")
    out = []
    for i, p in enumerate(raw):
        if not isinstance(p, Mapping) or not p:
            raise InputError(f"study.scatter[{i}] = {show(p)}: must be a table of impact keys")
        out.append({_check_key(k if "." in str(k) else f"impact.{k}", f"study.scatter[{i}]"): v for k, v in p.items()})
    return tuple(out)


def _series(raw: Any, where: str) -> Series | None:
    if raw is None:
        return None
    if not isinstance(raw, Mapping):
        raise InputError(f"{where}.series = {show(raw)}: must be a table (vary, values)")
    raw = dict(raw)
    extra = sorted(set(raw) - {"vary", "values"})
    if extra:
        raise InputError(f"{where}.series.{extra[0]}: unknown key; a series has vary and values")
    vary = _check_key(raw.get("vary"), f"{where}.vary")
    values = raw.get("values")
    if not isinstance(values, (list, tuple)) or len(values) < 2:
        raise InputError(f"{where}.values = {show(values)}: need at least 2 values (4 or more to bracket Q*_D)")
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in values):
        raise InputError(f"{where}.values = {show(values)}: must be finite numbers (SI units of {vary})")
    if len(set(values)) != len(values):
        raise InputError(f"{where}.values = {show(values)}: must be distinct")
    return Series(vary, tuple(float(v) for v in values))


def _campaign_table(table: dict) -> dict:
    """A [campaign] table (vary, values, processes, name, output_dir, level) as a study table."""
    known = {"vary", "values", "processes", "name", "output_dir", "level"}
    extra = sorted(set(table) - known)
    if extra:
        raise InputError(f"campaign.{extra[0]}: unknown key; valid keys are: {', '.join(sorted(known))}")
    out = {k: table[k] for k in ("processes", "name", "output_dir", "level") if k in table}
    out["series"] = {"vary": table.get("vary", "impact.radius"), "values": table.get("values", ())}
    out["thesis"] = ""
    return out
