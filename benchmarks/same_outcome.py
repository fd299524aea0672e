"""Two run archives give the same outcome: every stage summary value equal (wall-clock timings
left out) and every snapshot's positions and damage bit-identical. Used to check that a refactor
changed no behaviour (issue #25: the quickstart before and after) and that a study's members do
not depend on the executor (issue #24)::

    python benchmarks/same_outcome.py BEFORE.h5md AFTER.h5md
"""

from __future__ import annotations

import sys

import numpy as np

from rubblebridge.archive import Archive

#: summary keys that are wall-clock measurements (or name the archive's folder), besides wall*
TIMING = {"gravity_backend_s", "gravity_backend_s_rank_max", "gravity_backend_s_rank_min", "gravity_callback_s",
          "gravity_near_s", "gravity_share_of_run", "particle_steps_per_s", "figures_dir"}


def outcome(summaries: dict) -> dict:
    """The stage summaries without their wall-clock timings."""
    return {st: {k: v for k, v in d.items() if not (k.startswith("wall") or k in TIMING)}
            for st, d in summaries.items()}


def compare(a: Archive, b: Archive) -> tuple[dict, bool]:
    """(differing summary values {(stage, key): (a, b)}, all snapshots bit-identical)."""
    ta, tb = outcome(a.summaries()), outcome(b.summaries())
    diff = {(st, k): (ta.get(st, {}).get(k), tb.get(st, {}).get(k))
            for st in set(ta) | set(tb) for k in set(ta.get(st, {})) | set(tb.get(st, {}))
            if ta.get(st, {}).get(k) != tb.get(st, {}).get(k)}
    same = a.n_snapshots() == b.n_snapshots() and all(
        np.array_equal(a.snapshot(k).position, b.snapshot(k).position)
        and np.array_equal(a.snapshot(k).damage, b.snapshot(k).damage) for k in range(a.n_snapshots()))
    return diff, same


def main(argv: list[str]) -> int:
    a, b = Archive(argv[0]), Archive(argv[1])
    diff, same = compare(a, b)
    print("stages", list(a.summaries()) == list(b.summaries()), "keys compared",
          sum(len(d) for d in outcome(a.summaries()).values()), "differences", diff)
    print("snapshots", a.n_snapshots(), b.n_snapshots())
    print("all snapshot positions and damage bit-identical:", same)
    return 0 if same and not diff else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
