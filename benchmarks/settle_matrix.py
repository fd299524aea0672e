"""Benchmark: does the ``rebound`` aggregator settle, with default options, on every parameter
set of MODEL.md §11's sensitivity matrix (alpha {1.95, 2.5, 4} x R_min {6.86, 13.72, 20.58} m
x R_max {32.8, 82} m), scaled to a few hundred pebbles, and on alpha 4 / 3-9 m (issue 15)?

Scaling: with G, the grain density, the restitution and the friction fixed, the collapse of a
cloud is the same in units of R_max and t_ff (t_ff = sqrt(3 / (4 pi G rho f)) does not depend on
size), so a pile is set by alpha, R_min/R_max and N alone; the published radii are kept and
N = ``--n`` pebbles (default 300) stand for the pile. Reports per case t_settle/t_ff, the wall
time, the settle numbers (KE/|PE|, the resting-contact rattle floor, bulk speed) and the pile.

    NUMBA_NUM_THREADS=1 python benchmarks/settle_matrix.py [--n 300] [--seed 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

MATRIX = [(a, lo, hi) for a, lo, hi in itertools.product((1.95, 2.5, 4.0), (6.86, 13.72, 20.58), (32.8, 82.0))]
EXTRA = [(4.0, 3.0, 9.0)]  # the case of issue 15 that did not settle with the fixed KE/|PE| < 1e-4
KEYS = ("settled", "t_settle_t_ff", "ke_over_pe", "rattle_floor_over_pe", "ke_over_rattle_floor",
        "vmax_bulk_over_vesc", "n_escaped", "packing_fraction", "coordination_number", "n_steps", "wall_time_s")


def run_case(alpha: float, r_min: float, r_max: float, n: int, seed: int, workdir: Path, **options) -> dict:
    """One aggregation with the default options (plus ``options``); the summary numbers of KEYS."""
    import rubblebridge
    from rubblebridge.backends import StageContext
    from rubblebridge.errors import SolverError
    from rubblebridge.pebbles import PebbleOptions, sample_pebbles

    peb = sample_pebbles(PebbleOptions(n=n, alpha=alpha, r_min=r_min, r_max=r_max), 3214.0,
                         np.random.default_rng(seed))
    t0 = time.perf_counter()
    try:
        agg = rubblebridge.backend("aggregator", "rebound", **options).aggregate(
            peb, StageContext(workdir=workdir, seed=seed, progress=False))
    except SolverError as e:
        return {"alpha": alpha, "r_min": r_min, "r_max": r_max, "settled": 0, "error": str(e),
                "wall_time_s": time.perf_counter() - t0}
    out = {"alpha": alpha, "r_min": r_min, "r_max": r_max}
    out.update({k: agg.summary[k] for k in KEYS})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=300, help="pebbles per pile")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, help="write the rows here")
    ap.add_argument("--only", type=int, nargs="*", help="case indices (0-17 matrix, 18 = alpha 4 / 3-9 m)")
    a = ap.parse_args(argv)
    cases = MATRIX + EXTRA
    pick = range(len(cases)) if a.only is None else a.only
    rows = []
    print(f"{'#':>2} {'alpha':>5} {'R_min':>6} {'R_max':>5} {'settled':>7} {'t/t_ff':>7} {'KE/PE':>9} "
          f"{'KE/floor':>8} {'v/vesc':>7} {'phi':>5} {'wall s':>7}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for i in pick:
            alpha, lo, hi = cases[i]
            row = run_case(alpha, lo, hi, a.n, a.seed, Path(tmp) / f"case{i}")
            rows.append(row)
            if "error" in row:
                print(f"{i:>2} {alpha:>5} {lo:>6} {hi:>5} FAILED {row['wall_time_s']:7.1f}  {row['error']}",
                      flush=True)
                continue
            print(f"{i:>2} {alpha:>5} {lo:>6} {hi:>5} {row['settled']:>7} {row['t_settle_t_ff']:7.2f} "
                  f"{row['ke_over_pe']:9.3g} {row['ke_over_rattle_floor']:8.2f} {row['vmax_bulk_over_vesc']:7.3f} "
                  f"{row['packing_fraction']:5.3f} {row['wall_time_s']:7.1f}", flush=True)
    ok = [r for r in rows if r.get("settled") == 1]
    if ok:
        t = [r["t_settle_t_ff"] for r in ok]
        w = [r["wall_time_s"] for r in ok]
        print(f"settled {len(ok)}/{len(rows)}; t_settle/t_ff {min(t):.2f}-{max(t):.2f}; "
              f"wall {min(w):.1f}-{max(w):.1f} s (total {sum(w):.0f} s)")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0 if len(ok) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
