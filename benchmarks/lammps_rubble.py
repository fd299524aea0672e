"""Speed of lammps-rubble (the compiled plugin) against its peers, measured in the same run.

Same porous body (lattice sphere, sites removed at random to 30 % porosity, h = dx) hit at
5 km/s by a 3 dx projectile, gravity off, a fixed number of steps:

* particle-steps/s of ``lammps-rubble`` vs ``lammps-smd`` (MACHDYN ULSPH, a simpler model)
  and the ``reference`` solver (fewer steps: it is slow);
* ``--ranks 2``: lammps-rubble under ``mpirun -np 2`` vs 1 rank (pass a larger ``--n``);
* ``--gravity``: the gravity share of the run wall time with kdtree gravity and the refresh
  policy, and the error of the held field against a fresh evaluation.

    python benchmarks/lammps_rubble.py --n 100000 --steps 40
    python benchmarks/lammps_rubble.py --n 200000 --steps 20 --ranks 2
    python benchmarks/lammps_rubble.py --n 100000 --steps 100 --gravity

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
from lammps_rubble import porous_body, run
r = run("lammps-rubble", porous_body({n}), {steps})
from mpi4py import MPI
if MPI.COMM_WORLD.Get_rank() == 0:
    print("RESULT", json.dumps({{"ranks": r["summary"]["n_ranks"], "pss": r["particle_steps_per_s"],
                                "wall_run_s": r["wall_run_s"]}}))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--ref-steps", type=int, default=3)
    ap.add_argument("--ranks", type=int, default=0, help="also run lammps-rubble under mpirun -np RANKS")
    ap.add_argument("--gravity", action="store_true", help="gravity share with the refresh policy")
    ap.add_argument("--skip-reference", action="store_true")
    ap.add_argument("--skip-smd", action="store_true")
    a = ap.parse_args(argv)
    setup = porous_body(a.n)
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
    if a.ranks > 1:
        here = str(Path(__file__).parent)
        code = _MPI.format(here=here, n=a.n, steps=a.steps)
        p = subprocess.run([str(Path(sys.prefix) / "bin" / "mpirun"), "-np", str(a.ranks), sys.executable, "-c", code],
                           capture_output=True, text=True)
        line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")]
        if p.returncode != 0 or not line:
            print(p.stdout[-2000:], p.stderr[-2000:])
            return 1
        r2 = json.loads(line[0][6:])
        print(f"lammps-rubble on {r2['ranks']} ranks {r2['pss']:.3g} particle-steps/s -> speed-up "
              f"{r2['pss'] / rub['particle_steps_per_s']:.2f}")
    if a.gravity:
        grav = rubblebridge.backend("gravity", "kdtree", t_ramp=0.0)
        rg = run("lammps-rubble", setup, a.steps, gravity=grav)
        s = rg["summary"]
        fin = rg["snaps"][-1]
        exact, _ = rubblebridge.backend("gravity", "kdtree", theta=0.3, t_ramp=0.0).compute(fin.position,
                                                                                            setup.body.mass)
        fresh, _ = grav.compute(fin.position, setup.body.mass)
        amax = np.abs(exact).max()
        stale = np.linalg.norm(fin.gravity_acceleration - fresh, axis=1) / amax
        mass = setup.body.mass
        rms = np.sqrt(np.sum(mass * stale**2) / mass.sum())
        err_tree = np.abs(fresh - exact).max() / amax
        print(f"gravity (kdtree, {s.get('gravity_refreshes')} evaluations in {s.get('gravity_calls')} calls): "
              f"share of run {s.get('gravity_share_of_run', 0):.3f}; held field vs a fresh evaluation at the end, "
              f"in units of max |a|: max {stale.max():.2e}, mass-weighted rms {rms:.2e}, 99th percentile "
              f"{np.percentile(stale, 99):.2e} (the tree itself vs theta 0.3: {err_tree:.2e})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
