"""Running a study: skip the complete members, run the shared stages once, hand the rest to an
executor, record each outcome in ``<output_dir>/study.json`` as it arrives, then write the report.

A member whose archive holds its last stage complete and up to date is skipped; any other
member's run resumes its own archive from where it stopped, so a killed study resumes where it
stopped (run the same command again). A failed member is recorded with its error and the others
go on; the command then exits 1.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from ..errors import InputError, RubbleBridgeError
from ..exports.write import write_text
from .executors import EXECUTORS, dask_client, run_dask, run_local, write_job
from .sharing import plan_sharing, seed_shared, stage_hashes
from .study import Study, StudyMember

log = logging.getLogger("rubblebridge.pipeline.runner")

#: per member, the numbers the study keeps from the stage summaries: (stage, key) -> column
COLUMNS: dict[str, tuple[str, str]] = {
    "n_pebbles": ("pebbles", "n_pebbles"),
    "void_fraction": ("excise", "void_fraction"),
    "contact_area_m2": ("excise", "contact_area_m2"),
    "n_contacts": ("excise", "n_contacts"),
    "radius_scale": ("excise", "radius_scale"),
    "bulk_porosity": ("fill", "bulk_porosity"),
    "n_particles": ("impact", "n_particles"),
    "q_J_per_kg": ("impact", "q_J_per_kg"),
    "t_end_s": ("impact", "t_end_s"),
    "stop_reason": ("impact", "stop_reason"),
    "impact_wall_s": ("impact", "wall_time_s"),
    "m_lr_fraction_analysis": ("analysis", "m_lr_fraction"),
    "n_fragments": ("analysis", "n_fragments"),
    "unbound_mass_fraction": ("analysis", "unbound_mass_fraction"),
}


@dataclass(frozen=True)
class MemberOutcome:
    """status: "ran", "skipped" (complete before) or "failed" (error says why)."""

    member: StudyMember
    status: str
    error: str
    worker: str
    wall_s: float
    values: dict


@dataclass(frozen=True)
class StudyResult:
    study: Study
    outcomes: tuple[MemberOutcome, ...]
    summary_path: Path
    report_path: Path | None

    @property
    def failed(self) -> tuple[MemberOutcome, ...]:
        return tuple(o for o in self.outcomes if o.status == "failed")


def member_values(summaries: Mapping[str, Any], last_stage: str) -> dict:
    """The study's columns of one member (NaN where a stage did not report)."""
    out: dict[str, Any] = {}
    for col, (stage, key) in COLUMNS.items():
        v = (summaries.get(stage) or {}).get(key)
        out[col] = v if v is not None else math.nan
    out["q_erg_per_g"] = out["q_J_per_kg"] * 1e4 if isinstance(out["q_J_per_kg"], (int, float)) else math.nan
    f = (summaries.get(last_stage) or {}).get("m_lr_fraction")
    out["m_lr_fraction"] = float(f) if f is not None else math.nan
    return out


def member_complete(study: Study, m: StudyMember, want: str | None) -> dict | None:
    """The member's summaries when its archive holds its last stage complete with hash ``want``."""
    from ..archive import Archive

    a = Archive(m.archive)
    if not a.exists or want is None:
        return None
    try:
        done, have = a.stage_status(study.last_stage)
        return a.summaries() if done and have == want else None
    except RubbleBridgeError as e:
        log.warning("study member %s: archive unreadable (%s); running it again", m.name, e)
        return None


def run_study(study: Study, *, executor: str = "local", scheduler: str | None = None, cluster: str = "local",
              progress: bool = True, report: bool = True) -> StudyResult:
    """Run (or resume) every member of ``study`` on ``executor`` ("local" or "dask")."""
    if executor not in EXECUTORS:
        raise InputError(f"--executor {executor!r}: must be one of {', '.join(EXECUTORS)}")
    study.output_dir.mkdir(parents=True, exist_ok=True)
    members = study.members()
    hashes = stage_hashes(study, members)
    outcomes: dict[int, MemberOutcome] = {}
    todo: list[StudyMember] = []
    for m in members:
        s = member_complete(study, m, hashes[m.index].get(study.last_stage))
        if s is None:
            todo.append(m)
        else:
            outcomes[m.index] = MemberOutcome(m, "skipped", "", "", 0.0, member_values(s, study.last_stage))
    log.info("study %s: %d members, %d complete, %d to run on %s", study.name, len(members),
             len(members) - len(todo), len(todo), executor)
    groups = plan_sharing(study, members, hashes)
    meta = {"executor": executor, "scheduler": scheduler or "", "cluster": cluster,
            "shared": [{"stage": g.stage, "hash": g.hash, "members": [members[i].name for i in g.members],
                        "archive": str(g.archive)} for g in groups]}
    summary_path = study.output_dir / "study.json"
    _write_summary(summary_path, study, members, outcomes, meta)
    if todo:
        for i, msg in seed_shared(study, todo, groups, progress=progress).items():
            outcomes[i] = MemberOutcome(members[i], "failed", msg, "", 0.0, {})
        todo = [m for m in todo if m.index not in outcomes]
        job_list = [write_job(study, m) for m in todo]
        jobs = {j.name: m for j, m in zip(job_list, todo)}
        bar = _bar(len(members), len(members) - len(todo), study.name, progress)
        client = None
        try:
            if not job_list:          # every member left failed in a shared stage: no executor to start
                stream = iter(())
            elif executor == "dask":
                client, resources = dask_client(study, scheduler, cluster)
                stream = run_dask(job_list, client, resources, study.options.retries)
            else:
                stream = run_local(job_list, study.options.processes)
            for job, res, err in stream:
                m = jobs[job.name]
                if err is not None:
                    msg = " ".join(f"{type(err).__name__}: {err}".split())
                    log.error("study member %s failed: %s", m.name, msg)
                    outcomes[m.index] = MemberOutcome(m, "failed", msg, "", 0.0, {})
                else:
                    v = member_values(res["summaries"], study.last_stage)
                    outcomes[m.index] = MemberOutcome(m, "ran", "", res["worker"], res["wall_s"], v)
                    log.info("study member %s: M_lr/M_target = %.4f (on %s, %.0f s)", m.name,
                             v["m_lr_fraction"], res["worker"], res["wall_s"])
                _write_summary(summary_path, study, members, outcomes, meta)
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
            if client is not None:
                cl = getattr(client, "cluster", None)
                client.close()
                if cl is not None:
                    cl.close()
    _write_summary(summary_path, study, members, outcomes, meta)
    rpath = None
    if report:
        from .report import write_report

        try:
            rpath = write_report(study.output_dir)
        except Exception as e:  # noqa: BLE001 - the members are safe; `rubblebridge report` retries
            log.warning("study report failed (%s: %s); `rubblebridge report %s` retries", type(e).__name__, e,
                        study.output_dir)
    return StudyResult(study, tuple(outcomes[m.index] for m in members if m.index in outcomes), summary_path, rpath)


def _bar(total: int, done: int, name: str, on: bool):
    if not on:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=done, desc=f"study {name}", unit="member", dynamic_ncols=True)


def json_safe(obj: Any) -> Any:
    """``obj`` with non-finite floats as None (JSON has no NaN) and keys as strings."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def _write_summary(path: Path, study: Study, members: list[StudyMember], outcomes: dict[int, MemberOutcome],
                   meta: dict) -> None:
    rows = []
    for m in members:
        o = outcomes.get(m.index)
        rows.append({"index": m.index, "name": m.name, "labels": m.labels, "archive": str(m.archive),
                     "status": o.status if o else "pending", "error": o.error if o else "",
                     "worker": o.worker if o else "", "wall_s": o.wall_s if o else None,
                     **(o.values if o else {})})
    doc = {"study": study.describe(), **meta, "updated": time.strftime("%Y-%m-%dT%H:%M:%S"), "members": rows}
    write_text(path, json.dumps(json_safe(doc), indent=1, default=str))
