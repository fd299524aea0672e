"""Two run archives give the same outcome: every stage summary value equal (wall-clock timings
left out) and every snapshot's positions and damage bit-identical. Used to check that a refactor
changed no behaviour (issue #25: the quickstart before and after)::

    python benchmarks/same_outcome.py BEFORE.h5md AFTER.h5md
"""
import sys, json, numpy as np
from rubblebridge.archive import Archive
a, b = Archive(sys.argv[1]), Archive(sys.argv[2])
sa, sb = a.summaries(), b.summaries()
TIMING = {"gravity_backend_s", "gravity_backend_s_rank_max", "gravity_backend_s_rank_min", "gravity_callback_s",
          "gravity_near_s", "gravity_share_of_run", "particle_steps_per_s", "figures_dir"}
def strip(s):   # wall-clock timings (and the figures folder, which names the archive's folder) left out
    return {st: {k: v for k, v in d.items() if not (k.startswith("wall") or k in TIMING)} for st, d in s.items()}
ta, tb = strip(sa), strip(sb)
diff = {(st, k): (ta[st].get(k), tb.get(st, {}).get(k)) for st in ta for k in set(ta[st]) | set(tb.get(st, {})) if ta[st].get(k) != tb.get(st, {}).get(k)}
print("stages", list(sa) == list(sb), "keys compared", sum(len(d) for d in ta.values()), "differences", diff)
print("snapshots", a.n_snapshots(), b.n_snapshots())
same = all(np.array_equal(a.snapshot(k).position, b.snapshot(k).position) and np.array_equal(a.snapshot(k).damage, b.snapshot(k).damage) for k in range(a.n_snapshots()))
print("all snapshot positions and damage bit-identical:", same)
sys.exit(0 if same and not diff and list(sa) == list(sb) else 1)
excluded = sorted({k for st, d in sa.items() for k in d if k not in ta[st]})
print("excluded (timings):", excluded)
