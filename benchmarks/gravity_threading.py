"""numba threading layers for the kdtree gravity, measured in one run per layer (a fresh
interpreter each: numba picks its layer once per process).

Each layer: a 1e5-particle porous body, kdtree with tree reuse, 5 evaluations each of the full
field, of 5000 targets and of 100 targets, positions jittered by 1 mm between calls; prints the
median times (over rounds, interleaved) and the ratio of each layer to ``workqueue``.
rubblebridge leaves numba's default (``omp`` where available): measured 2026-12-15 on the 2-core
machine, 2 rounds, omp took 0.49-0.64x the time of workqueue outside LAMMPS and 0.78x (backend)
inside a lammps-rubble run; single runs vary by up to 2x on these machines, so compare medians.

    python benchmarks/gravity_threading.py [--n 100000] [--layers workqueue omp] [--rounds 3] [--in-lammps 120]

``--in-lammps STEPS`` adds, per layer, a lammps-rubble run of the same body hit at 5 km/s with
the held kdtree field: the backend and callback seconds per gravity call.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

_CODE = r"""
import json, sys, time
import numpy as np
sys.path.insert(0, {here!r})
import rubblebridge, numba
from lammps_rubble import porous_body
s = porous_body({n})
x = np.asarray(s.body.position).copy(); m = np.asarray(s.body.mass)
kd = rubblebridge.backend("gravity", "kdtree", t_ramp=0.0)
kd.evaluate(x, m); kd.evaluate(x, m, targets=np.arange(50))   # JIT and first build: not timed
rng = np.random.default_rng(0)
out = {{"layer": numba.threading_layer()}}
for label, tg in (("full", None), ("5000 targets", np.arange(5000)), ("100 targets", np.arange(100))):
    ts = []
    for _ in range(5):
        x += rng.normal(0, 1e-3, x.shape)
        t = time.perf_counter(); kd.evaluate(x, m, targets=tg); ts.append(time.perf_counter() - t)
    out[label] = float(np.median(ts))
if {steps}:   # inside a LAMMPS run: lammps-rubble with the held kdtree field
    from lammps_rubble import run
    s = run("lammps-rubble", s, {steps}, gravity=rubblebridge.backend("gravity", "kdtree", t_ramp=0.0))["summary"]
    out["in LAMMPS: backend"] = s["gravity_backend_s"] / s["gravity_calls"]
    out["in LAMMPS: callback"] = s["gravity_callback_s"] / s["gravity_calls"]
print("RESULT", json.dumps(out))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--layers", nargs="+", default=["workqueue", "omp"])
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (the VM's noise is large)")
    ap.add_argument("--in-lammps", type=int, default=0, metavar="STEPS",
                    help="also a lammps-rubble run of STEPS steps with kdtree gravity: seconds per gravity call")
    a = ap.parse_args(argv)
    here = os.path.dirname(os.path.abspath(__file__))
    runs: dict[str, list[dict]] = {}
    for layer in [la for _ in range(a.rounds) for la in a.layers]:
        env = {**os.environ, "NUMBA_THREADING_LAYER": layer}
        p = subprocess.run([sys.executable, "-c", _CODE.format(here=here, n=a.n, steps=a.in_lammps)], capture_output=True, text=True,
                           env=env)
        line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")]
        if p.returncode != 0 or not line:
            print(f"{layer}: failed\n{p.stderr[-1500:]}")
            continue
        runs.setdefault(layer, []).append(json.loads(line[0][6:]))
    res = {la: {"layer": rs[0]["layer"], **{k: float(sorted(r[k] for r in rs)[len(rs) // 2]) for k in rs[0]
                                             if k != "layer"}} for la, rs in runs.items()}
    for la, rs in runs.items():
        print(f"{la}: every round (ms): " + "; ".join(", ".join(f"{1e3 * r[k]:.1f}" for k in r if k != "layer")
                                                     for r in rs))
    base = res.get("workqueue")
    for layer, r in res.items():
        cells = ", ".join(f"{k} {1e3 * v:.1f} ms" + (f" ({v / base[k]:.2f}x workqueue)" if base else "")
                          for k, v in r.items() if k != "layer")
        print(f"{layer} (numba says {r['layer']}): {cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
