"""Q*_D campaigns: one run file, one impact parameter varied, one run per value.

A campaign file is a run file with an extra table::

    [campaign]
    vary = "impact.radius"        # or "impact.speed" (any dotted run-file key works)
    values = [1.0, 1.5, 2.0, 3.0] # SI (m, or m/s)
    processes = 2                 # runs in parallel (separate processes)
    name = "qstar_small"          # default: the file's stem
    output_dir = "runs/qstar_small"  # default: runs/<name>, relative to the file

Each member is a complete run archived as ``<output_dir>/<member>.h5md``; a
member whose archive already holds a complete, up-to-date analysis stage is
skipped (resumable). The stages the members share (pebbles .. fill when an
``impact.*`` key varies) run once, in ``<output_dir>/_shared.h5md``, whose copy
seeds each new member archive. Then Q*_D is interpolated where M_lr / M_target crosses
``level`` (0.5), written to ``<output_dir>/campaign.json`` and plotted in
``<output_dir>/<name>_figures/mlr_vs_q.{png,csv}``. With the ``reaccumulate`` stage on
(a ``[reaccumulate]`` table) M_lr is ``reaccumulate.m_lr_fraction`` and the value is
Q*_D proper; Q*_S from the same members' ``analysis.m_lr_fraction`` is reported beside
it (``qstar_s``). Without re-accumulation the value is strictly Q*_S. Every output
says which (``kind``, ``m_lr_source``, ``note``).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import copy
import json
import logging
import math
import multiprocessing
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from ..analysis.qstar import QStar, q_star
from ..errors import InputError, RubbleBridgeError
from ..exports.write import write_text
from ..options import Options, opt
from .executors import THREAD_VARS
from .runner import json_safe
from .sharing import copy_atomic

log = logging.getLogger("rubblebridge.pipeline.campaign")


@dataclass(frozen=True)
class CampaignOptions(Options):
    """The ``[campaign]`` table."""

    vary: str = opt("impact.radius", doc="dotted run-file key varied between members "
                                          "(impact.radius m or impact.speed m/s)")
    values: tuple[float, ...] = opt((), scale_free=True,   # each member is checked as its varied key
                                    doc="one member per value (SI units of the varied key)")
    processes: int = opt(1, ge=1, le=256, doc="members run at once, each in its own process")
    name: str = opt("", doc="campaign name (default: the campaign file's stem)")
    output_dir: str = opt("", doc="folder of the member archives (default runs/<name>, relative to the file)")
    level: float = opt(0.5, gt=0.0, lt=1.0, doc="M_lr / M_target level defining Q*_D")

    def validate(self) -> None:
        if "." not in self.vary or any(not p for p in self.vary.split(".")):
            raise InputError(f"vary = {self.vary!r}: must be a dotted run-file key such as 'impact.radius'")
        if len(self.values) < 2:
            raise InputError(f"values = {list(self.values)}: need at least 2 values (4 or more to bracket Q*_D)")
        if len(set(self.values)) != len(self.values):
            raise InputError(f"values = {list(self.values)}: must be distinct")
        if any(c in self.name for c in "/\\\0"):
            raise InputError(f"name = {self.name!r}: must not contain path separators")


@dataclass(frozen=True)
class Member:
    """One run of a campaign: index, value of the varied key, name, archive path."""

    index: int
    value: float
    name: str
    archive: Path


@dataclass(frozen=True)
class MemberResult:
    """member; q_J_per_kg and m_lr_fraction (NaN when it failed); skipped: already complete;
    error: message when it failed ('' otherwise); summaries: {stage: summary}."""

    member: Member
    q_J_per_kg: float
    m_lr_fraction: float
    skipped: bool
    error: str
    summaries: dict


@dataclass(frozen=True)
class CampaignResult:
    name: str
    vary: str
    members: tuple[MemberResult, ...]
    qstar: QStar
    figures: tuple[Path, ...]
    summary_path: Path
    #: with re-accumulation: Q*_S from the same members' analysis M_lr (None otherwise)
    qstar_s: QStar | None = None

    @property
    def failed(self) -> tuple[MemberResult, ...]:
        return tuple(m for m in self.members if m.error)


@dataclass(frozen=True)
class Campaign:
    """A parsed campaign file: the run-file data without [campaign], its options and folder."""

    data: dict
    options: CampaignOptions
    base_dir: Path
    name: str
    output_dir: Path

    @classmethod
    def load(cls, path: str | Path, *, output_dir: str | Path | None = None, processes: int | None = None
             ) -> "Campaign":
        from ..runfile import read_toml

        p = Path(path)
        _, data = read_toml(p, what="campaign file")
        return cls.from_dict(data, base_dir=p.parent, default_name=p.stem, output_dir=output_dir,
                             processes=processes)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, base_dir: str | Path = ".", default_name: str = "campaign",
                  output_dir: str | Path | None = None, processes: int | None = None) -> "Campaign":
        data = copy.deepcopy(dict(data))
        table = data.pop("campaign", None)
        if table is None:
            raise InputError("[campaign]: missing; a campaign file is a run file with a [campaign] table "
                             "(vary, values, processes)")
        if not isinstance(table, Mapping):
            raise InputError(f"campaign = {table!r}: must be a table ([campaign])")
        table = dict(table)
        if processes is not None:
            table["processes"] = processes
        opts = CampaignOptions.from_mapping(table, where="campaign")
        name = opts.name or data.get("name") or default_name
        base = Path(base_dir)
        out = Path(output_dir) if output_dir is not None else Path(opts.output_dir or f"runs/{name}")
        if not out.is_absolute() and output_dir is None:
            out = base / out
        # validate every member's run file up front (clear errors before any run)
        from .. import runfile

        for v in opts.values:
            try:
                runfile.parse(_member_data(data, opts.vary, v, f"{name}_check"), base_dir=base)
            except InputError as e:
                raise InputError(f"campaign member {opts.vary} = {v!r}: {e}") from None
        return cls(data, opts, base, name, out)

    def members(self) -> list[Member]:
        key = self.options.vary.split(".")[-1]
        return [Member(i, float(v), f"{i:02d}_{key}_{v:g}", self.output_dir / f"{i:02d}_{key}_{v:g}.h5md")
                for i, v in enumerate(self.options.values)]

    def member_data(self, m: Member) -> dict:
        return _member_data(self.data, self.options.vary, m.value, f"{self.name}_{m.name}")

    def reaccumulates(self) -> bool:
        """True when the members run the ``reaccumulate`` stage (Q*_D), False for Q*_S."""
        t = self.data.get("reaccumulate")
        return isinstance(t, Mapping) and bool(t.get("enabled", True))

    @property
    def kind(self) -> str:
        return "Q*_D" if self.reaccumulates() else "Q*_S"

    @property
    def last_stage(self) -> str:
        return "reaccumulate" if self.reaccumulates() else "analysis"


def check_campaign(cfg) -> None:
    """The ``[campaign]`` table of a parsed run file (a :class:`rubblebridge.runfile.RunConfig`), as
    ``rubblebridge validate`` checks it: its options and every member's run file (InputError naming
    the member); nothing when the run file has no such table."""
    if "campaign" in cfg.tables:
        Campaign.from_dict({**cfg.tables, "seed": cfg.seed, "name": cfg.name}, base_dir=cfg.base_dir,
                           default_name=cfg.name)


def _member_data(data: Mapping[str, Any], vary: str, value: float, name: str) -> dict:
    from .. import runfile

    d = runfile.apply_overrides(copy.deepcopy(dict(data)), {vary: value})
    d["name"] = name
    return d


def _is_complete(cp: Campaign, m: Member) -> dict | None:
    """The member's summaries when its archive has a complete, up-to-date last stage
    (``reaccumulate`` when on, else ``analysis``)."""
    from .. import runfile
    from ..archive import Archive

    a = Archive(m.archive)
    if not a.exists:
        return None
    try:
        done, have = a.stage_status(cp.last_stage)
        if not done:
            return None
        want = runfile.parse(cp.member_data(m), base_dir=cp.base_dir).stage_hash(cp.last_stage)
        return a.summaries() if have == want else None
    except RubbleBridgeError as e:
        log.warning("campaign member %s: archive unreadable (%s); running it again", m.name, e)
        return None


def shared_until(vary: str) -> str | None:
    """The last pipeline stage whose inputs do not include the varied key (None: the first does)."""
    from .. import runfile

    table = vary.split(".")[0]
    last = None
    for stage in runfile.STAGES:
        keys = runfile.STAGE_INPUTS[stage]
        if any(k == table or k == vary or k.startswith(table + ".") and vary.startswith(k) for k in keys):
            return last
        last = stage
    return last


def _seed_shared_stages(cp: Campaign, todo: list[Member], progress: bool) -> None:
    """Run the stages every member shares (e.g. pebbles .. fill for ``impact.*``) once, in
    ``<output_dir>/_shared.h5md``, and copy that archive to each member that has none yet."""
    upto = shared_until(cp.options.vary)
    fresh = [m for m in todo if not m.archive.exists()]
    if upto is None or not fresh:
        return
    shared = cp.output_dir / "_shared.h5md"
    log.info("campaign %s: running the shared stages (up to %s) once in %s", cp.name, upto, shared)
    from .run import Run

    Run.from_dict(cp.member_data(fresh[0]), base_dir=cp.base_dir, output=shared, name=f"{cp.name}_shared",
                  progress=progress).execute(until=upto)
    for m in fresh:
        copy_atomic(shared, m.archive)


@contextlib.contextmanager
def _thread_env(threads: int):
    """Thread counts for the spawned workers (they inherit the environment): cores / processes each."""
    old = {k: os.environ.get(k) for k in THREAD_VARS}
    os.environ.update({k: str(threads) for k in THREAD_VARS})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _init_worker(threads: int) -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("rubblebridge").info("campaign worker: %d threads", threads)


def run_member(data: dict, base_dir: str, archive: str, name: str, progress: bool) -> dict:
    """Run one member to the end (module-level so worker processes can import it)."""
    from .run import Run

    Path(archive).parent.mkdir(parents=True, exist_ok=True)
    run = Run.from_dict(data, base_dir=base_dir, output=archive, name=name, progress=progress)
    return run.execute()


def _stage_summaries(out: Mapping[str, Any]) -> dict:
    """Run.execute() returns {stage: summary}; accept {"stages": {...}} too."""
    return dict(out.get("stages", out)) if isinstance(out, Mapping) else {}


def _pick(summaries: Mapping[str, Any], stage: str = "analysis") -> tuple[float, float]:
    """(Q J/kg, M_lr / M_target) of a member; M_lr from ``stage``'s summary (``analysis``:
    the shattered largest remnant, Q*_S; ``reaccumulate``: after re-accumulation, Q*_D)."""
    an = summaries.get("analysis", {}) or {}
    imp = summaries.get("impact", {}) or {}
    q = an.get("q_J_per_kg", imp.get("q_J_per_kg"))
    f = (summaries.get(stage, {}) or {}).get("m_lr_fraction")
    return (float(q) if q is not None else math.nan, float(f) if f is not None else math.nan)


def run_campaign(cp: Campaign, *, progress: bool = False, figures: bool = True) -> CampaignResult:
    """Run (or resume) every member, then Q*_D with its bracket, figure and campaign.json."""
    cp.output_dir.mkdir(parents=True, exist_ok=True)
    members = cp.members()
    done: dict[int, MemberResult] = {}
    todo: list[Member] = []
    for m in members:
        s = _is_complete(cp, m)
        if s is not None:
            q, f = _pick(s, cp.last_stage)
            done[m.index] = MemberResult(m, q, f, True, "", s)
            log.info("campaign member %s: complete in %s, skipped", m.name, m.archive)
        else:
            todo.append(m)
    if len(todo) > 1:
        _seed_shared_stages(cp, todo, progress)
    nproc = min(cp.options.processes, max(len(todo), 1))
    log.info("campaign %s: %d members (%d to run, %d processes)", cp.name, len(members), len(todo), nproc)

    def record(m: Member, out: Any = None, err: BaseException | None = None) -> None:
        if err is not None:
            msg = f"{type(err).__name__}: {' '.join(str(err).split())}"
            log.error("campaign member %s failed: %s", m.name, msg)
            done[m.index] = MemberResult(m, math.nan, math.nan, False, msg, {})
            return
        s = _stage_summaries(out)
        q, f = _pick(s, cp.last_stage)
        done[m.index] = MemberResult(m, q, f, False, "", s)
        log.info("campaign member %s: Q = %.4g J/kg, M_lr/M_target = %.4f (%s)", m.name, q, f, cp.last_stage)

    args = [(cp.member_data(m), str(cp.base_dir), str(m.archive), f"{cp.name}_{m.name}") for m in todo]
    if nproc <= 1:
        for m, a in zip(todo, args):
            try:
                record(m, run_member(*a, progress))
            except Exception as e:  # one failed member must not lose the others
                record(m, err=e)
    else:
        threads = max(1, (os.cpu_count() or 1) // nproc)
        with _thread_env(threads), cf.ProcessPoolExecutor(
                max_workers=nproc, mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker, initargs=(threads,)) as ex:
            futs = {ex.submit(run_member, *a, False): m for m, a in zip(todo, args)}
            for fut in cf.as_completed(futs):
                m = futs[fut]
                try:
                    record(m, fut.result())
                except Exception as e:
                    record(m, err=e)
    results = tuple(done[m.index] for m in members)
    qs = q_star([r.q_J_per_kg for r in results], [r.m_lr_fraction for r in results], cp.options.level,
                kind=cp.kind)
    # with re-accumulation, Q*_S of the same members (their analysis M_lr) beside Q*_D
    m_sph = [_pick(r.summaries, "analysis")[1] for r in results]
    qs_s = q_star([r.q_J_per_kg for r in results], m_sph, cp.options.level) if cp.reaccumulates() else None
    paths: list[Path] = []
    if figures:
        from ..analysis.figures import plot_mlr_vs_q

        ok = [r for r in results if not r.error and math.isfinite(r.q_J_per_kg) and math.isfinite(r.m_lr_fraction)]
        try:
            paths = plot_mlr_vs_q([r.q_J_per_kg for r in ok], [r.m_lr_fraction for r in ok], qs,
                                  cp.output_dir / f"{cp.name}_figures", labels=[r.member.name for r in ok])
        except Exception as e:
            log.warning("campaign figure failed: %s: %s", type(e).__name__, e)
    summary = {
        "campaign": cp.name, "vary": cp.options.vary, "kind": qs.kind, "note": qs.note,
        "m_lr_source": f"{cp.last_stage}.m_lr_fraction",
        "qstar": json_safe(qs.summary()),
        "qstar_s": json_safe(qs_s.summary()) if qs_s is not None else None,
        "crossings": [json_safe({"q_J_per_kg": c.q_J_per_kg, "q_erg_per_g": c.q_erg_per_g,
                                  "q_log_interp_J_per_kg": c.q_log_J_per_kg,
                                  "bracket_J_per_kg": [c.q_lo_J_per_kg, c.q_hi_J_per_kg],
                                  "m_lr_fraction_bracket": [c.m_lo, c.m_hi], "direction": c.direction})
                      for c in qs.crossings],
        "members": [json_safe({"name": r.member.name, "value": r.member.value, "archive": str(r.member.archive),
                                "q_J_per_kg": r.q_J_per_kg, "q_erg_per_g": r.q_J_per_kg * 1e4,
                                "m_lr_fraction": r.m_lr_fraction, "m_lr_fraction_analysis": ms,
                                "skipped": r.skipped, "error": r.error,
                                "analysis": r.summaries.get("analysis", {}),
                                **({"reaccumulate": r.summaries.get("reaccumulate", {})} if cp.reaccumulates()
                                   else {})}) for r, ms in zip(results, m_sph)],
        "figures": [str(p) for p in paths],
    }
    spath = cp.output_dir / "campaign.json"
    write_text(spath, json.dumps(summary, indent=1, default=str))
    return CampaignResult(cp.name, cp.options.vary, results, qs, tuple(paths), spath, qs_s)


def report(res: CampaignResult) -> str:
    """Short human report of a campaign."""
    qs = res.qstar
    lines = [f"campaign {res.name}: {len(res.members)} members varying {res.vary} -> {res.summary_path}",
             f"  {qs.kind} from " + ("reaccumulate.m_lr_fraction (after re-accumulation)" if qs.kind == "Q*_D"
                                     else "analysis.m_lr_fraction (no re-accumulation)")]
    for r in res.members:
        state = "skipped (complete)" if r.skipped else (f"FAILED: {r.error}" if r.error else "ran")
        lines.append(f"  {r.member.name:<22} Q = {r.q_J_per_kg:.4g} J/kg ({r.q_J_per_kg * 1e4:.4g} erg/g)  "
                     f"M_lr/M_target = {r.m_lr_fraction:.4f}  [{state}]")
    if qs.crossings:
        for c in qs.crossings:
            lines.append(f"  {qs.kind} = {c.q_J_per_kg:.4g} J/kg ({c.q_erg_per_g:.4g} erg/g), bracket "
                         f"[{c.q_lo_J_per_kg:.4g}, {c.q_hi_J_per_kg:.4g}] J/kg "
                         f"(interpolated in log Q: {c.q_log_J_per_kg:.4g} J/kg)")
        if len(qs.crossings) > 1:
            lines.append(f"  M_lr/M_target is not monotone in Q: {len(qs.crossings)} crossings")
    else:
        lines.append(f"  {qs.kind}: not bracketed: {qs.reason}")
    s = res.qstar_s
    if s is not None:
        lines.append(f"  Q*_S (same members, analysis M_lr) = {s.q_star_J_per_kg:.4g} J/kg, bracket "
                     f"[{s.q_lo_J_per_kg:.4g}, {s.q_hi_J_per_kg:.4g}] J/kg" + (f" ({s.reason})" if s.reason else ""))
    lines.append("  " + qs.note)
    for p in res.figures:
        lines.append(f"  figure: {p}")
    return "\n".join(lines)
