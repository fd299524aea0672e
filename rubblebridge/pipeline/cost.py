"""What a study will cost, from its run files alone (``rubblebridge study FILE --dry-run``).

Per member: particles N = V_shape (1 - phi_b) / V_site + the projectile's V_p / V_site (the
filler's site volume and expected porosity, :func:`rubblebridge.runfile.particle_estimate`,
the estimate ``validate`` checks against memory); steps
= t_end / dt with dt = C_cfl h / (c_L + v_imp) (the solver's Courant rule, c_L the material's
longitudinal wave speed; with ``stop_when_converged`` t_end is the cap, so this is an upper
bound); core-hours = N steps k / 3600 with k the cost of one particle step measured for
each solver backend (its ``particle_step_core_s``; lammps-rubble's, :data:`CORE_S_PER_PARTICLE_STEP`,
for one that declares none); disk = N (snapshots
+ 1) times the bytes an archive stores per particle and snapshot (:data:`BYTES_PER_PARTICLE_SNAPSHOT`).
The aggregation is counted in pebbles (REBOUND's cost grows with them), not in core-hours.
"""

from __future__ import annotations

from dataclasses import dataclass

from .. import runfile
from .sharing import plan_sharing, stage_hashes
from .study import Study

#: core-seconds per particle step of a solver that declares none (its ``particle_step_core_s``):
#: the quickstart's (lammps-rubble + kdtree, 6957 particles, 10400 steps: 9.19e5 particle steps/s
#: on 2 threads of this project's 2-core machine, 2026-12)
CORE_S_PER_PARTICLE_STEP = 2.0 / 9.19e5
#: the quickstart's archive: 32.6 MB for 36 snapshots of 6957 particles (trajectory + stages)
BYTES_PER_PARTICLE_SNAPSHOT = 130.0
#: the thesis's runs (MODEL.md §11), for the comparison the README makes
THESIS_RUN = {"particles": 7e5, "t_end_s": 30.0}


@dataclass(frozen=True)
class MemberCost:
    name: str
    n_pebbles: int
    particles: float
    steps: float
    core_hours: float
    disk_bytes: float


def member_cost(study: Study, m, shapes: dict | None = None) -> MemberCost:
    """The estimate of one member (see the module docstring); ``shapes`` caches the loaded shapes."""
    import json

    from ..shapes import load_shape

    cfg = runfile.parse(study.member_data(m), base_dir=study.base_dir)
    key = json.dumps(cfg.tables.get("shape", {}), sort_keys=True, default=str)
    shapes = {} if shapes is None else shapes
    if key not in shapes:
        shapes[key] = load_shape(cfg.options["shape"], cfg.base_dir)
    shape = shapes[key]
    fo, imp = cfg.options["fill"], cfg.options["impact"]
    est = runfile.particle_estimate(cfg.options, shape_volume=shape.volume)
    n = sum(est) if est is not None else float("nan")
    so = cfg.options["solver"]
    c = cfg.material.longitudinal_wave_speed
    dt = float(so.cfl) * float(fo.h) / (c + float(imp.speed))
    steps = min(float(so.t_end) / dt, float(so.max_steps))
    peb = cfg.options["pebbles"]
    k = _step_cost(cfg.backends.get("solver"))
    return MemberCost(m.name, int(peb.n), n, steps, n * steps * k / 3600.0,
                      n * (int(so.n_snapshots) + 1) * BYTES_PER_PARTICLE_SNAPSHOT)


def _step_cost(solver: str | None) -> float:
    """Core-seconds per particle step of a solver backend (its declared cost, else the default)."""
    from ..plugins import get_registry

    try:
        k = get_registry().get("solver", str(solver)).particle_step_core_s
    except Exception:  # noqa: BLE001 - an unavailable backend: the default estimate
        k = None
    return float(k) if k else CORE_S_PER_PARTICLE_STEP


def dry_run(study: Study) -> str:
    """The plan of a study as text: members, shared stages and estimated cost."""
    members = study.members()
    hashes = stage_hashes(study, members)
    groups = plan_sharing(study, members, hashes)
    shapes: dict = {}
    costs = [member_cost(study, m, shapes) for m in members]
    n_agg = len({h.get("aggregate") for h in hashes.values()})
    lines = [f"study {study.name}: {len(members)} members -> {study.output_dir}",
             f"  each: {study.options.ranks} MPI rank(s) x {study.options.threads} thread(s); last stage "
             f"{study.last_stage}; {n_agg} distinct aggregate(s)"]
    for g in groups:
        lines.append(f"  shared: stages up to {g.stage} run once for {len(g.members)} members "
                     f"({', '.join(members[i].name for i in g.members[:4])}{', ...' if len(g.members) > 4 else ''})")
    lines.append(f"  {'member':<44} {'pebbles':>7} {'particles':>10} {'steps':>9} {'core-h':>8} {'disk':>9}")
    for c in costs:
        lines.append(f"  {c.name:<44} {c.n_pebbles:>7d} {c.particles:>10.3g} {c.steps:>9.3g} {c.core_hours:>8.3g} "
                     f"{c.disk_bytes / 1e9:>7.3g} GB")
    tot_h = sum(c.core_hours for c in costs)
    tot_d = sum(c.disk_bytes for c in costs)
    lines.append(f"  total: {tot_h:.4g} core-hours, {tot_d / 1e9:.4g} GB (upper bounds: t_end is the cap; "
                 "the solver's measured cost per particle step)")
    lines.append(f"  thesis's runs for comparison: {THESIS_RUN['particles']:.0e} particles, "
                 f"{THESIS_RUN['t_end_s']:g} s simulated")
    return "\n".join(lines)
