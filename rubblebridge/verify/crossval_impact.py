"""crossval's small impact (the same rubble-pile target and projectile on every engine) and
the per-problem wall-clock limit; see :mod:`rubblebridge.verify.crossval`."""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("rubblebridge.verify.crossval")


class TimeLimit(Exception):
    """A problem ran past crossval's per-problem wall-clock limit."""


@contextlib.contextmanager
def time_limit(seconds: float):
    """Raise :class:`TimeLimit` in the main thread after ``seconds`` (0 = no limit; Unix).
    The engines' run loops are Python, so the alarm interrupts an engine that hangs."""
    use = seconds > 0 and hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
    if not use:
        yield
        return

    def handler(signum, frame):
        raise TimeLimit(f"ran past the per-problem limit of {seconds:g} s")

    old = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def impact_setup():
    """The crossval impact: rubble-pile target and monolithic projectile (SI)."""
    from ..model import OLIVINE, Body, ImpactSetup
    from .porous import porous_sphere
    from .setups import lattice_sphere

    R, dx, r_imp, v = 7.0, 1.0, 1.0, 3000.0
    tgt = porous_sphere(R, dx, 0.30, seed=3, n_pebbles=80, material=OLIVINE)
    xp = lattice_sphere(r_imp, dx, (0.0, 0.0, R + r_imp + 1.0 * dx))
    m = OLIVINE.rho0 * dx**3
    proj = Body.from_arrays(xp, m, dx, OLIVINE.rho0, spacing=dx, velocity=np.tile([0.0, 0.0, -v], (len(xp), 1)),
                            body_id=np.ones(len(xp), np.int8))
    body = Body.concatenate(tgt.replace(body_id=np.zeros(tgt.n, np.int8)), proj)
    mt, mp = float(tgt.total_mass), float(proj.total_mass)
    return ImpactSetup(body=body, materials=(OLIVINE,), impact_point=np.array([0.0, 0.0, R]),
                       impact_velocity=np.array([0.0, 0.0, -v]), target_mass=mt, projectile_mass=mp,
                       q_J_per_kg=0.5 * mp * v * v / mt), R


def run_impact(engine: str, workdir: Path, limit_s: float = 0.0) -> dict:
    from ..backends import StageContext
    from ..model import OLIVINE
    from .base import make_solver

    setup, R = impact_setup()
    t_end = 2.0 * R / OLIVINE.C1
    wd = Path(workdir) / engine / "impact"
    wd.mkdir(parents=True, exist_ok=True)
    snaps: list = []
    t0 = time.perf_counter()
    try:
        solver = make_solver(engine, "impact", {"t_end": t_end, "n_snapshots": 4})
        ctx = StageContext(workdir=wd, seed=0, progress=False, log=logging.getLogger("rubblebridge.verify.impact"),
                           snapshot_sink=snaps.append)
        with time_limit(limit_s):
            result = solver.run(setup, None, ctx)
    except Exception as e:
        log.exception("crossval impact on %s failed", engine)
        return {"error": f"{type(e).__name__}: {e}", "wall_s": time.perf_counter() - t0}
    wall = time.perf_counter() - t0
    return {"wall_s": wall, **impact_metrics(setup, R, snaps, result)}


def impact_metrics(setup, R: float, snaps: list, result) -> dict:
    b = setup.body
    m = np.asarray(b.mass)
    tgt = np.asarray(b.body_id) == 0
    x0 = np.asarray(b.position)
    fin = snaps[-1]
    eroded = fin.eroded if fin.eroded is not None else np.zeros(b.n, bool)
    out: dict[str, Any] = {}
    try:
        from ..analysis.core import AnalysisOptions, analyse

        res = analyse(b, fin, AnalysisOptions(figures=False, gravity_backend="none", damage_proxy="geometry"))
        out["m_lr_fraction"] = float(res.summary.get("m_lr_fraction", math.nan))
        res_d = analyse(b, fin, AnalysisOptions(figures=False, gravity_backend="none"))
        out["m_lr_fraction_damage_split"] = float(res_d.summary.get("m_lr_fraction", math.nan))
    except Exception as e:  # analysis is another engineer's; a failure there must not end the report
        out["m_lr_fraction"] = math.nan
        out["m_lr_note"] = f"{type(e).__name__}: {e}"
    mt = float(m[tgt].sum())
    out["damaged_mass_fraction"] = float(m[tgt & (fin.damage >= 1.0)].sum()) / mt
    out["mean_damage"] = float(np.sum(m[tgt] * fin.damage[tgt]) / mt)
    proj = ~tgt & ~eroded
    out["penetration_depth_m"] = float(R - np.sum(m[proj] * fin.position[proj, 2]) / m[proj].sum()) \
        if proj.any() else math.nan
    axis = tgt & (np.hypot(x0[:, 0], x0[:, 1]) < 1.5 * b.spacing) & (fin.damage >= 1.0)
    out["damage_depth_m"] = float(R - x0[axis, 2].min()) if axis.any() else 0.0
    # ejecta: above the original surface, moving away from the target centre
    x, v = fin.position, fin.velocity
    rr = np.linalg.norm(x, axis=1)
    vr = np.einsum("ij,ij->i", x, v) / np.maximum(rr, 1e-300)
    ej = (rr > R + 0.5 * b.spacing) & (vr > 0) & ~eroded
    speed = np.linalg.norm(v, axis=1)
    out["ejecta_mass_fraction"] = float(m[ej].sum()) / mt
    out["ejecta_speeds_m_s"] = speed[ej]
    out["ejecta_masses_kg"] = m[ej]
    ts = result.timeseries or {}
    for k in ("e_kin_J", "e_int_J", "e_tot_J"):
        if k in ts and len(ts[k]):
            out[f"{k}_start"] = float(ts[k][0])
            out[f"{k}_end"] = float(ts[k][-1])
    if "e_tot_J" in ts and len(ts["e_tot_J"]):
        e = np.asarray(ts["e_tot_J"]) + np.asarray(ts.get("e_fracture_J", 0.0))
        out["energy_change_rel"] = float((e[-1] - e[0]) / abs(e[0]))
    # a slice |y| < dx for the maps
    sl = np.abs(x0[:, 1]) < 0.5 * b.spacing
    out["map"] = {"x": x[sl, 0], "z": x[sl, 2], "damage": fin.damage[sl],
                  "pressure": fin.pressure[sl] if fin.pressure is not None else None}
    out["n_particles"] = int(b.n)
    return out
