"""Peak resident memory of a run against its length (issue 27: flat memory).

Runs the run file's impact (stop rule off) to each ``--t-end`` at the run file's snapshot
interval, each in a fresh process (``rubblebridge run``, all stages, fresh archive), and prints
the peak RSS of the process (``getrusage``), the snapshot count, the size of one snapshot and
the ratio to the shortest run. Memory must not grow with simulated time or the number of
snapshots: the target is a ratio below 1.3 between the longest and the shortest run.

    python benchmarks/memory.py [RUN_FILE=inputs/quickstart.toml] [--t-end 0.09,0.6] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, resource, sys
from rubblebridge.cli import main
code = main(sys.argv[2:])
print("PEAK_RSS_KIB " + json.dumps({"code": code, "maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def run_one(run_file: Path, t_end: float, dt_snap: float, out: Path) -> dict:
    n_snap = max(1, int(round(t_end / dt_snap)))
    cmd = [sys.executable, "-c", CHILD, "--", "-q", "run", str(run_file), "--output", str(out), "--no-progress",
           "--set", f"solver.t_end={t_end!r}", "--set", f"solver.n_snapshots={n_snap}",
           "--set", "solver.stop_when_converged=false"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("PEAK_RSS_KIB ")), None)
    if line is None or p.returncode != 0:
        raise SystemExit(f"run to {t_end} s failed (exit {p.returncode}):\n{p.stderr[-3000:]}")
    info = json.loads(line.split(" ", 1)[1])
    return {"t_end_s": t_end, "n_snapshots": n_snap, "peak_rss_mib": info["maxrss_kib"] / 1024.0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_file", nargs="?", default=str(ROOT / "inputs" / "quickstart.toml"))
    ap.add_argument("--t-end", default="0.09,0.6", help="comma-separated end times (s)")
    ap.add_argument("--out", default=None, help="folder for the archives (default: a temporary one)")
    args = ap.parse_args(argv)
    rf = Path(args.run_file)
    solver = tomllib.loads(rf.read_text())["solver"]
    dt_snap = float(solver["t_end"]) / int(solver.get("n_snapshots", 10))
    t_ends = sorted(float(x) for x in args.t_end.split(","))
    with tempfile.TemporaryDirectory(prefix="rb_mem_") as tmp:
        where = Path(args.out or tmp)
        where.mkdir(parents=True, exist_ok=True)
        rows = []
        for t in t_ends:
            r = run_one(rf, t, dt_snap, where / f"mem_{t:g}.h5md")
            from rubblebridge.archive import Archive

            a = Archive(where / f"mem_{t:g}.h5md")
            n = a.summaries()["impact"]["n_particles"]
            r["snapshot_mib"] = n * (3 * 8 * 2 + 8 * 6 + 3 * 8) / 2**20   # position, velocity, 6 scalars, g
            rows.append(r)
            print(f"t_end {t:g} s: {r['n_snapshots']} snapshots, peak RSS {r['peak_rss_mib']:.0f} MiB "
                  f"(one snapshot ~{r['snapshot_mib']:.2f} MiB)", flush=True)
    base = rows[0]["peak_rss_mib"]
    for r in rows:
        r["ratio_to_shortest"] = r["peak_rss_mib"] / base
    print(json.dumps(rows, indent=1))
    worst = max(r["ratio_to_shortest"] for r in rows)
    print(f"longest / shortest run peak RSS: {worst:.3f} (target < 1.3)")
    return 0 if worst < 1.3 and all(math.isfinite(r["peak_rss_mib"]) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
