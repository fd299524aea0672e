"""SIGKILL sweep: kill `rubblebridge run FILE` at random moments, resume it, and compare with an
uninterrupted run (archive readable, resume succeeds, every summary key but wall times identical,
the last snapshot's positions, velocities, densities and damage bit-identical).

    python benchmarks/kill_sweep.py [TRIALS=20] [SEED=0] [RUN_FILE=inputs/quickstart.toml] [WORKDIR]

A fifth of the kills land at a random time in the first 8 s (the stages before the impact),
the others after snapshot k of the impact (k random) plus a random delay. Measured on the
quickstart (lammps-rubble + kdtree), 20 trials: 0 unreadable, 0 resume failures, 0 summaries
and 0 final states differing (18 kills inside the impact).
"""
import json, random, shutil, signal, subprocess, sys, time
from pathlib import Path
import numpy as np
from rubblebridge.archive import Archive
import tempfile
QS = sys.argv[3] if len(sys.argv) > 3 else str(Path(__file__).resolve().parents[1] / "inputs" / "quickstart.toml")
root = Path(sys.argv[4]) if len(sys.argv) > 4 else Path(tempfile.mkdtemp(prefix="rb_kill_sweep_"))
shutil.rmtree(root, ignore_errors=True); root.mkdir(parents=True)
PY = sys.executable
def cmd(out, *extra):
    return [PY, "-m", "rubblebridge", "-q", "run", QS, "--output", str(out), "--no-progress", *extra]
t0 = time.time(); ref = root / "ref.h5md"
subprocess.run(cmd(ref), check=True, capture_output=True); t_full = time.time() - t0
R = Archive(ref).summaries(); A = Archive(ref); Rlast = A.snapshot(-1); R_obs = A.timeseries()
SKIP = ("wall", "_s_per", "gravity_callback_s", "gravity_backend_s", "gravity_near_s", "gravity_share", "figures_dir",
        "particle_steps_per_s",
        "resumed", "complete")
def comparable(s):
    return {f"{st}.{k}": v for st, d in s.items() for k, v in d.items() if not any(x in k for x in SKIP)}
Rc = comparable(R)
rng = random.Random(int(sys.argv[2]) if len(sys.argv) > 2 else 0)
rows = []
for i in range(int(sys.argv[1]) if len(sys.argv) > 1 else 20):
    out = root / f"k{i}.h5md"
    p = subprocess.Popen(cmd(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t_start = time.time()
    if rng.random() < 0.2:          # somewhere in the stages before the impact (or early impact)
        time.sleep(rng.uniform(0.5, 8.0))
    else:                           # inside the impact: after snapshot k, at a random moment of the interval
        k = rng.randint(1, 15)
        snapdir = out.with_name(out.name + ".snapshots")
        while p.poll() is None and (not snapdir.exists() or len(list(snapdir.glob("s*.h5"))) < k):
            time.sleep(0.05)
        time.sleep(rng.uniform(0.0, 2.5))
    delay = time.time() - t_start
    p.send_signal(signal.SIGKILL); p.wait()
    readable, stage = True, None
    try:
        if out.exists():
            s = Archive(out).summaries()
            stage = next((k for k, v in s.items() if not v["complete"]), "none")
    except Exception as e:
        readable = False; stage = f"{type(e).__name__}: {e}"
    r = subprocess.run(cmd(out), capture_output=True, text=True)
    ok = r.returncode == 0
    S = comparable(Archive(out).summaries()) if ok else {}
    diff = {k: (S.get(k), v) for k, v in Rc.items() if S.get(k) != v}
    same_state = False
    if ok:
        L = Archive(out).snapshot(-1)
        same_state = all(np.array_equal(getattr(L, k), getattr(Rlast, k)) for k in ("position", "velocity", "density", "damage"))
    rows.append(dict(trial=i, kill_at_s=round(delay, 1), readable=readable, interrupted_stage=stage, resume_rc=r.returncode,
                     identical_summary=not diff, diff=dict(list(diff.items())[:6]), final_state_identical=same_state,
                     err=r.stderr[-300:] if not ok else ""))
    print(json.dumps(rows[-1], default=str), flush=True)
print(f"t_full {t_full:.1f} s")
print("trials", len(rows), "unreadable:", sum(not r["readable"] for r in rows), "resume failures:", sum(r["resume_rc"] != 0 for r in rows),
      "summaries differing:", sum(not r["identical_summary"] for r in rows), "final states differing:",
      sum(not r["final_state_identical"] for r in rows), "kills in impact:", sum(r["interrupted_stage"] == "impact" for r in rows))
