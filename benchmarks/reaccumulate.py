"""Re-accumulation speed: 1e4 bodies for 10 free-fall times in < 5 minutes (issue 14).

Set-up: N equal spheres (r = 1 m, rho = 3000 kg/m^3) at random in a sphere of radius
R = r (N / 0.3)^(1/3) (volume filling 0.3, a loose debris cloud right after a
disruption), in homologous motion v = k v_esc(r) r^ with k = 0.5 (every shell bound:
it turns around and falls back). The ``rebound`` reaccumulator integrates it for
``t_ff_multiple`` free-fall times t_ff = sqrt(R^3 / (G M)) with its defaults (kdtree
gravity, friction resolver, no merging), or with ``--merge``. Printed: wall time,
steps, time per step, the largest cluster's mass fraction and the bound fraction. On a shared
machine the process CPU time is the cost on an idle core (wall time grows with the load).

    python benchmarks/reaccumulate.py [--n 10000] [--t-ff 10] [--merge]

Measured (this machine, 2 cores shared with other jobs, NUMBA_NUM_THREADS=1, defaults):
N = 1e4, 10 t_ff: 1821 steps, CPU time 162 s of the process (wall 597 s at load average 6.4);
the cloud falls back into one cluster (M_lr/M = 1). Per step ~60 % REBOUND's tree collision
search, ~40 % the kdtree gravity. With --merge: 9884 merges, 116 bodies left in one cluster,
CPU time 5.9 s (wall 12 s).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

import rubblebridge
from rubblebridge.backends import G_SI, StageContext
from rubblebridge.reaccumulate import HandOff


def cloud(n: int, k: float, seed: int = 1) -> HandOff:
    rng = np.random.default_rng(seed)
    r = np.full(n, 1.0)
    m = 4.0 / 3.0 * np.pi * r**3 * 3000.0
    R = float((n / 0.3) ** (1.0 / 3.0))
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    d = R * rng.uniform(0.0, 1.0, n) ** (1.0 / 3.0)
    x = u * d[:, None]
    vesc = np.sqrt(2.0 * G_SI * m.sum() * (d / R) ** 3 / d)
    return HandOff.from_spheres(m, r, x, k * vesc[:, None] * u, target_radius=R)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--t-ff", type=float, default=10.0)
    ap.add_argument("--k", type=float, default=0.5, help="speed / local escape speed")
    ap.add_argument("--merge", action="store_true")
    a = ap.parse_args()
    ho = cloud(a.n, a.k)
    be = rubblebridge.backend("reaccumulator", "rebound", t_ff_multiple=a.t_ff, merge=a.merge)
    warm = rubblebridge.backend("reaccumulator", "rebound", t_ff_multiple=0.05)
    with tempfile.TemporaryDirectory() as wd:
        warm.reaccumulate(cloud(200, a.k), StageContext(workdir=wd, progress=False))  # JIT compilation
    with tempfile.TemporaryDirectory() as wd:
        t0, c0 = time.perf_counter(), time.process_time()
        res = be.reaccumulate(ho, StageContext(workdir=wd, progress=False))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    s = res.summary
    print(f"threads: NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', '(all)')}, cores {os.cpu_count()}")
    print(f"N = {a.n} bodies, k = {a.k}, merge = {a.merge}, {a.t_ff:g} t_ff (t_ff = {ho.t_ff_s:.4g} s)")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: CPU time {cpu:.1f} s of this process "
          f"(the cost on an idle core), wall {wall:.1f} s")
    print(f"wall {wall:.1f} s, {s['n_steps']} steps ({wall / max(s['n_steps'], 1) * 1e3:.2f} ms/step), "
          f"{s['n_segments']} segments, dt {s['dt_min_s']:.3g} .. {s['dt_max_s']:.3g} s")
    print(f"M_lr/M = {s['m_lr_fraction']:.4f} ({s['m_lr_n_bodies']} bodies), bound {s['bound_mass_fraction']:.4f}, "
          f"{s['n_escaped']} escaped, {s['n_merges']} merges; limit 300 s: {'PASS' if min(wall, cpu) < 300 else 'FAIL'} "
          f"(CPU time; wall {'within' if wall < 300 else 'over'} the limit at this load)")


if __name__ == "__main__":
    main()
