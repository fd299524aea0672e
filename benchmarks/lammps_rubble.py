"""Speed of lammps-rubble (the compiled plugin) against its peers, measured in the same run.

Same porous body (lattice sphere, sites removed at random to 30 % porosity, h = dx) hit at
5 km/s by a 3 dx projectile, gravity off, a fixed number of steps:

* particle-steps/s of ``lammps-rubble`` vs ``lammps-smd`` (MACHDYN ULSPH, a simpler model)
  and the ``reference`` solver (fewer steps: it is slow);
* ``--ranks 2``: lammps-rubble under ``mpirun -np 2`` vs 1 rank (pass a larger ``--n``);
* ``--gravity``: the gravity share of the run wall time with kdtree gravity and the refresh
  policy, and the error of the applied (held + corrected) field against a fresh kdtree
  evaluation at the positions of every ``--sample``-th call (mass-weighted rms of
  |a - a_fresh| over that of |a_fresh|; a second run, as the sampling costs time), and the error the run
  measures itself at each full evaluation; ``--old`` also an earlier policy (no split,
  tolerance 1, 0.05 h / 2 h / 50 steps); ``--gravity-only`` skips the gravity-free run;
* ``--gravity --ranks R``: every-step kdtree gravity on 1 rank and under ``mpirun -np R``
  (each rank its own atoms): gravity seconds per rank, the speed-up of the gravity part and of
  the whole run.

    python benchmarks/lammps_rubble.py --n 100000 --steps 40
    python benchmarks/lammps_rubble.py --n 200000 --steps 20 --ranks 2
    python benchmarks/lammps_rubble.py --n 100000 --steps 900 --gravity --gravity-only
    python benchmarks/lammps_rubble.py --n 100000 --steps 10 --gravity --ranks 2 --skip-reference --skip-smd
    python benchmarks/lammps_rubble.py --n 100000 --steps 100 --split-cost 2

JIT/plugin build and LAMMPS start-up are outside the timed part (wall_run_s: the steps only).
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import rubblebridge
import rubblebridge.plugins
from rubblebridge.backends import StageContext
from rubblebridge.model import OLIVINE
from rubblebridge.verify import problems as P


def porous_body(n: int, porosity: float = 0.3, speed: float = 5000.0, seed: int = 1):
    radius = (n / (1 - porosity) / (4.0 / 3.0 * np.pi)) ** (1.0 / 3.0)
    xt = P.lattice_sphere(radius, 1.0)
    xt = xt[np.random.default_rng(seed).random(len(xt)) > porosity]
    xp = P.lattice_sphere(3.0, 1.0, (0.3, 0.0, radius + 4.0))
    pos = np.vstack([xt, xp])
    vel = np.zeros_like(pos)
    vel[len(xt):, 2] = -speed
    bid = np.r_[np.zeros(len(xt)), np.ones(len(xp))].astype(np.int8)
    return P.make_setup(pos, 1.0, OLIVINE, velocity=vel, body_id=bid, h=1.0)


def run(engine: str, setup, steps: int, gravity=None, **opts) -> dict:
    cls = rubblebridge.plugins.get_registry().get("solver", engine)
    o = {"t_end": 1.0, "n_snapshots": 1, "max_steps": steps, **opts}
    snaps: list = []
    with tempfile.TemporaryDirectory() as d:
        ctx = StageContext(workdir=Path(d), seed=0, resume=False, progress=False, log=logging.getLogger("bench"),
                           snapshot_sink=snaps.append)
        t0 = time.perf_counter()
        r = cls(cls.Options.from_mapping(o, where="solver")).run(setup, gravity, ctx)
        wall = time.perf_counter() - t0
    s = r.summary
    run_s = s.get("wall_run_s", s.get("wall_s", wall))
    nst = steps
    return {"engine": engine, "n": setup.body.n, "steps": nst, "wall_run_s": run_s,
            "particle_steps_per_s": setup.body.n * nst / run_s, "summary": s, "snaps": snaps}


_MPI = """
import json, sys
sys.path.insert(0, {here!r})
import rubblebridge
from lammps_rubble import porous_body, run
grav = rubblebridge.backend("gravity", "kdtree", t_ramp=0.0) if {gravity!r} else None
r = run("lammps-rubble", porous_body({n}), {steps}, gravity=grav, **{opts!r})
from mpi4py import MPI
if MPI.COMM_WORLD.Get_rank() == 0:
    s = r["summary"]
    print("RESULT", json.dumps({{"ranks": s["n_ranks"], "pss": r["particle_steps_per_s"], "wall_run_s": r["wall_run_s"],
                                "g_max": s.get("gravity_backend_s_rank_max"), "g_min": s.get("gravity_backend_s_rank_min"),
                                "threads": s.get("gravity_threads_per_rank")}}))
"""


def mpirun(ranks: int, n: int, steps: int, gravity: bool = False, **opts) -> dict | None:
    here = str(Path(__file__).parent)
    code = _MPI.format(here=here, n=n, steps=steps, gravity=gravity, opts=opts)
    p = subprocess.run([str(Path(sys.prefix) / "bin" / "mpirun"), "-np", str(ranks), sys.executable, "-c", code],
                       capture_output=True, text=True)
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")]
    if p.returncode != 0 or not line:
        print(p.stdout[-2000:], p.stderr[-2000:])
        return None
    return json.loads(line[0][6:])


def sampled_errors(setup, steps: int, every: int, **opts) -> tuple[np.ndarray, dict]:
    """lammps-rubble with kdtree gravity; at every ``every``-th held call the relative error
    (held_gravity.field_error) of the applied field against a new kdtree evaluation at that call's positions."""
    from rubblebridge_lammps import held_gravity as R

    fresh_g = rubblebridge.backend("gravity", "kdtree", t_ramp=0.0)
    errs: list[float] = []
    orig = R.RefreshingGravity.__call__
    count = [0]

    def call(self, *a):
        orig(self, *a)
        count[0] += 1
        if self.acc_all is not None and self.since > 0 and count[0] % every == 0:
            ex, _ = fresh_g.compute(self.x_last, self.M)
            errs.append(R.field_error(self.applied(), ex, self.x_last, self.M, self.G))

    R.RefreshingGravity.__call__ = call
    try:
        r = run("lammps-rubble", setup, steps, gravity=rubblebridge.backend("gravity", "kdtree", t_ramp=0.0), **opts)
    finally:
        R.RefreshingGravity.__call__ = orig
    return np.array(errs), r["summary"]


OLD_POLICY = {"gravity_near": 0.0, "gravity_tolerance": 1.0, "gravity_refresh": 0.05, "gravity_refresh_max": 2.0,
              "gravity_refresh_steps": 50}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--ref-steps", type=int, default=3)
    ap.add_argument("--ranks", type=int, default=0, help="also run lammps-rubble under mpirun -np RANKS")
    ap.add_argument("--gravity", action="store_true", help="gravity share with the refresh policy")
    ap.add_argument("--sample", type=int, default=3, help="--gravity: error at every SAMPLE-th call (0: not sampled)")
    ap.add_argument("--old", action="store_true", help="--gravity: also the last session's policy")
    ap.add_argument("--skip-reference", action="store_true")
    ap.add_argument("--skip-smd", action="store_true")
    ap.add_argument("--gravity-only", action="store_true", help="--gravity: skip the gravity-free run")
    ap.add_argument("--split-cost", type=int, default=0, metavar="ROUNDS",
                    help="the pair style's short-range gravity: wall time outside the callback per step with "
                         "the split (gravity_near 2) and without (0), ROUNDS interleaved rounds of --steps")
    a = ap.parse_args(argv)
    setup = porous_body(a.n)
    if a.split_cost:
        out: dict[float, list[float]] = {2.0: [], 0.0: []}
        for _ in range(a.split_cost):
            for near in (2.0, 0.0):
                r = run("lammps-rubble", setup, a.steps, gravity=rubblebridge.backend("gravity", "kdtree", t_ramp=0.0),
                        gravity_near=near)
                sm = r["summary"]
                out[near].append((sm["wall_run_s"] - sm["gravity_callback_s"]) / a.steps)
        on, off = (float(np.median(out[k])) for k in (2.0, 0.0))
        print(f"wall outside the gravity callback per step: split {1e3 * on:.1f} ms {[round(1e3 * v, 1) for v in out[2.0]]}, "
              f"no split {1e3 * off:.1f} ms {[round(1e3 * v, 1) for v in out[0.0]]}: the pair's short-range gravity "
              f"costs {on / off - 1:+.3f} of the step")
        return 0
    if a.gravity_only:
        a.skip_smd = a.skip_reference = True
    else:
        print(f"porous body: {setup.body.n} particles, 5 km/s, h = dx, gravity off")
        rub = run("lammps-rubble", setup, a.steps)
        print(f"lammps-rubble   {rub['particle_steps_per_s']:.3g} particle-steps/s ({a.steps} steps, "
              f"{rub['wall_run_s']:.1f} s)")
    if not a.skip_smd:
        smd = run("lammps-smd", setup, a.steps)
        print(f"lammps-smd      {smd['particle_steps_per_s']:.3g} particle-steps/s  -> ratio rubble/smd "
              f"{rub['particle_steps_per_s'] / smd['particle_steps_per_s']:.2f}")
    if not a.skip_reference:
        ref = run("reference", setup, a.ref_steps)
        print(f"reference       {ref['particle_steps_per_s']:.3g} particle-steps/s ({a.ref_steps} steps) -> "
              f"ratio rubble/reference {rub['particle_steps_per_s'] / ref['particle_steps_per_s']:.1f}")
    if a.ranks > 1 and not a.gravity:
        r2 = mpirun(a.ranks, a.n, a.steps)
        if r2 is None:
            return 1
        print(f"lammps-rubble on {r2['ranks']} ranks {r2['pss']:.3g} particle-steps/s -> speed-up "
              f"{r2['pss'] / rub['particle_steps_per_s']:.2f}")
    if a.gravity and a.ranks > 1:   # every-step gravity: 1 rank, R ranks, 1 rank, R ranks (interleaved)
        every = {"gravity_refresh_steps": 1}
        res = {1: [], a.ranks: []}
        for _ in range(2):
            for r in (1, a.ranks):
                out = mpirun(r, a.n, a.steps, gravity=True, **every)
                if out is None:
                    return 1
                res[r].append(out)
                print(f"  {r} rank(s): wall_run {out['wall_run_s']:.2f} s, gravity backend per rank "
                      f"{out['g_min']:.2f}-{out['g_max']:.2f} s, {out['threads']} thread(s) per rank")
        g1 = min(o["g_max"] for o in res[1])
        gR = min(o["g_max"] for o in res[a.ranks])
        w1 = min(o["wall_run_s"] for o in res[1])
        wR = min(o["wall_run_s"] for o in res[a.ranks])
        print(f"every-step kdtree gravity, {a.steps} steps: gravity part speed-up {g1 / gR:.2f} "
              f"({g1:.2f} s -> {gR:.2f} s on the slowest rank), whole run {w1 / wR:.2f}")
    elif a.gravity:
        grav = rubblebridge.backend("gravity", "kdtree", t_ramp=0.0)
        rg = run("lammps-rubble", setup, a.steps, gravity=grav)
        s = rg["summary"]
        print(f"gravity (kdtree, default policy): {s['gravity_refreshes']} full and {s['gravity_partial_refreshes']} "
              f"partial evaluations ({s['gravity_partial_particles']} particles) in {s['gravity_calls']} calls "
              f"[{s['gravity_refresh_reasons']}]; share of run {s['gravity_share_of_run']:.3f} (backend "
              f"{s['gravity_backend_s']:.1f} s, held passes {s['gravity_near_s']:.1f} s, callback "
              f"{s['gravity_callback_s']:.1f} s of {s['wall_run_s']:.1f} s); error measured at the "
              f"{s['gravity_error_checks']} full evaluations: mean {s['gravity_error_mean']:.2e}, "
              f"max {s['gravity_error_max']:.2e}")
        for name, opts in ((("default", {}),) + ((("old", OLD_POLICY),) if a.old else ())) * (a.sample > 0):
            errs, ss = sampled_errors(setup, a.steps, a.sample, **opts)
            print(f"  {name} policy: applied-field error (held_gravity.field_error: mass-weighted rms, of G M / R^2) at {len(errs)} sampled calls: "
                  f"mean {errs.mean():.2e}, max {errs.max():.2e}; {ss['gravity_refreshes']} full evaluations; "
                  f"measured by the run at its full evaluations: max {ss['gravity_error_max']:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
