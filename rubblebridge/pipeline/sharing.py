"""The stages members of a study share, run once.

Two members share a stage when their run files give it the same stage hash
(:meth:`rubblebridge.runfile.RunConfig.stage_hash`: the keys the stage and every earlier one
read), so a stage is shared exactly when its inputs are: the 18 aggregates of a pebble-set
matrix are built once each, the impact points of a scatter share one body, and a material
series (``material.Y_i0``) reruns the impact only, because the pebbles and the fill read the
grain density and not the strength (``rubblebridge.runfile.schema.STAGE_INPUTS``).

Each group of members agreeing on a stage runs it once in
``<output_dir>/_shared/<stage>_<hash>.h5md`` (groups nest: a deeper group starts from a copy of
the enclosing shallower one); the deepest group of a member seeds its archive when it has none
yet, and the member's own run then finds those stages up to date.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from .. import runfile
from .study import Study, StudyMember

log = logging.getLogger("rubblebridge.pipeline.sharing")


@dataclass(frozen=True)
class SharedGroup:
    """Members sharing every stage up to ``stage`` (their hashes agree), run once in ``archive``."""

    stage: str
    hash: str
    members: tuple[int, ...]
    archive: Path


def stage_hashes(study: Study, members: list[StudyMember]) -> dict[int, dict[str, str]]:
    """{member index: {stage: hash}} for the stages each member runs."""
    out = {}
    for m in members:
        cfg = runfile.parse(study.member_data(m), base_dir=study.base_dir)
        out[m.index] = {s: cfg.stage_hash(s) for s in cfg.stages}
    return out


def plan_sharing(study: Study, members: list[StudyMember] | None = None,
                 hashes: dict[int, dict[str, str]] | None = None) -> list[SharedGroup]:
    """The shared groups of a study, shallowest stage first: a group for every stage before the
    impact whose hash two or more members agree on, unless a deeper stage groups exactly the same
    members (that one covers it). Groups nest: Experiment 3's sets share one aggregate and each
    set's series shares its fill (never the impact: two members with the same impact are one run)."""
    members = study.members() if members is None else members
    hashes = stage_hashes(study, members) if hashes is None else hashes
    pre = runfile.STAGES[:runfile.STAGES.index("impact")]
    found: dict[tuple[str, str], list[int]] = defaultdict(list)
    for m in members:
        for s in pre:
            v = hashes[m.index].get(s)
            if v is not None:
                found[(s, v)].append(m.index)
    groups = {k: tuple(v) for k, v in found.items() if len(v) > 1}
    keep = []
    for (s, v), ix in groups.items():
        deeper = [k for k, jx in groups.items() if jx == ix and pre.index(k[0]) > pre.index(s)]
        if not deeper:
            keep.append(((s, v), ix))
    shared = study.output_dir / "_shared"
    keep.sort(key=lambda kv: (pre.index(kv[0][0]), kv[1][0]))
    return [SharedGroup(s, v, ix, shared / f"{s}_{v}.h5md") for (s, v), ix in keep]


def copy_atomic(src: Path, dst: Path) -> None:
    """Copy ``src`` to ``dst`` through a temporary name (a reader never sees half a file)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def seed_shared(study: Study, members: list[StudyMember], groups: list[SharedGroup], *, progress: bool = False
                ) -> dict[int, str]:
    """Run each group that a member without an archive needs, once, up to its stage (seeded from
    the deepest enclosing group already run), then copy the deepest group of every such member to
    its archive (atomically). Returns {member index: error} for the members of a group that failed
    (the others go on)."""
    from .run import Run

    by_index = {m.index: m for m in members}
    fresh = {i for i, m in by_index.items() if not m.archive.exists()}
    used: list[SharedGroup] = []
    failed: dict[int, str] = {}
    for g in groups:                      # shallowest first
        if not fresh.intersection(g.members) or failed.keys() & set(g.members):
            continue
        parent = next((p for p in reversed(used) if set(g.members) <= set(p.members)), None)
        if parent is not None and not g.archive.exists():
            copy_atomic(parent.archive, g.archive)
        log.info("study %s: stages up to %s shared by %d members, run once in %s", study.name, g.stage,
                 len(g.members), g.archive)
        first = by_index.get(g.members[0]) or study.members()[g.members[0]]
        try:
            Run.from_dict(study.member_data(first), base_dir=study.base_dir, output=g.archive,
                          name=f"{study.name}_shared_{g.stage}_{g.hash}", progress=progress).execute(until=g.stage)
        except Exception as e:  # noqa: BLE001 - its members fail with this error; the others go on
            msg = " ".join(f"shared stages up to {g.stage} ({g.archive.name}): {type(e).__name__}: {e}".split())
            log.error("study %s: %s", study.name, msg)
            failed.update({i: msg for i in g.members if i in fresh})
            continue
        used.append(g)
    for i in sorted(fresh - failed.keys()):
        deepest = next((g for g in reversed(used) if i in g.members), None)
        if deepest is not None:
            copy_atomic(deepest.archive, by_index[i].archive)
    return failed
