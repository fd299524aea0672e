"""``rubblebridge crossval [--engines a,b,...] [--output DIR]``: every verification
problem on every available solver engine, plus one small impact, side by side.

The engines are the registry's available ``solver`` backends (or ``--engines``), so
an engine registered later is cross-validated without changes here. Each problem is
built afresh per engine (same particles, same analytic answer); a problem an engine
cannot express is a skip, shown as such (and flagged when the reference passes it).

The impact: a rubble-pile sphere (radius 7 m, dx = 1 m, h = dx, bulk porosity 0.30,
filled by the ``lattice`` filler, seed 3) hit vertically at 5 km/s by a monolithic
olivine sphere of radius 1 m (7 particles) at 3 km/s, no gravity, for 2 crossing
times R / C1. Compared: largest remnant M_lr / M_target (``rubblebridge.analysis``,
linked by geometry; and with damaged particles in no fragment), damaged mass (D >= 1),
penetration depth of the projectile, depth of full damage along the impact axis,
ejecta speeds (particles above the original surface moving away from the target),
and the energy budget (kinetic, internal, total).

Output in DIR: ``report.md`` (tables, where engines differ and by how much, which
physics each lacks), ``records.csv`` (every record of every engine), ``impact.csv``,
``ejecta_speeds.csv``, ``curves.csv`` (the plotted data) and the PNG figures
``waves.png``, ``hugoniot.png``, ``yield.png``, ``damage.png``, ``impact.png``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import logging
import math
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from .base import PROBLEMS, Record, Skipped, Unsupported, _load_problems, get_problem

log = logging.getLogger("rubblebridge.verify.crossval")

#: the physics each problem checks (for "which physics each engine lacks")
PHYSICS = {
    "kernel": "callable kernel (reference only)",
    "elastic_wave": "elastic wave speed (K + 4G/3)",
    "elastic_wave_h_dx": "elastic wave speed at h = dx",
    "planar_shock_1kms": "shock Hugoniot at 1 km/s",
    "planar_shock_2kms": "shock Hugoniot at 2 km/s",
    "planar_shock_5kms": "shock Hugoniot at 5 km/s (impact regime)",
    "lithostatic_sphere": "EOS pressure under self-gravity",
    "conservation": "momentum and energy conservation",
    "gravity_coupling": "applied self-gravity force",
    "grueneisen_release": "Grueneisen term off the Hugoniot",
    "porous_gradient_identity": "corrected kernel gradient at h = dx (porous body)",
    "collins_intact_uniaxial": "pressure-dependent intact strength (Lundborg)",
    "collins_damaged_uniaxial": "damaged strength (Coulomb, min rule)",
    "ivanov_damage_uniaxial": "Ivanov damage law eps_f(p)",
    "tension_damaged_no_tension": "no tension in damaged material (D = 1 => p >= 0)",
}


def available_engines() -> list[str]:
    from ..plugins import get_registry

    return [i.name for i in get_registry().infos() if i.role == "solver" and i.available]


# --------------------------------------------------------------------------- running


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


def run_problems(engine: str, names: list[str], workdir: Path, limit_s: float = 0.0) -> list[dict]:
    """Run ``names`` on ``engine``: one dict per problem (records, artifacts, wall_s); a
    problem past ``limit_s`` seconds (0 = none) is a failed record."""
    from ..errors import InputError

    out = []
    for name in names:
        prob = get_problem(name)
        wd = Path(workdir) / engine / name
        wd.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        try:
            with time_limit(limit_s):
                records: list = prob.run(engine, wd)
        except Unsupported as e:
            records = [Skipped(name, str(e))]
        except InputError as e:  # the engine refuses the problem's set-up: not expressible there
            records = [Skipped(name, f"InputError: {e}")]
        except Exception as e:  # an engine failure is a failed record
            log.exception("crossval %s on %s failed", name, engine)
            records = [Record(name, "run", math.nan, 0.0, math.inf, 0.0, False, f"{type(e).__name__}: {e}")]
        wall = time.perf_counter() - t0
        log.info("crossval %-28s on %-12s %6.1f s", name, engine, wall)
        out.append({"problem": name, "records": records, "artifacts": dict(prob.artifacts), "wall_s": wall})
    return out


def impact_setup():
    """The crossval impact: rubble-pile target and monolithic projectile (SI)."""
    from ..model import OLIVINE, Body, ImpactSetup
    from .porous import porous_sphere
    from .problems import lattice_sphere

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


# --------------------------------------------------------------------------- report


def _status(r) -> str:
    if r.skipped:
        return "SKIP"
    return "pass" if r.passed else "FAIL"


def problem_status(entry: dict) -> str:
    rs = entry["records"]
    if any(r.skipped for r in rs):
        return "SKIP"
    return "pass" if all(r.passed for r in rs) else "FAIL"


def write_csvs(results: dict, impacts: dict, out: Path) -> None:
    with open(out / "records.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["engine", "problem", "quantity", "value", "expected", "rel_error", "tolerance", "status",
                    "note", "wall_s"])
        for eng, entries in results.items():
            for en in entries:
                for r in en["records"]:
                    if r.skipped:
                        w.writerow([eng, r.problem, "-", "", "", "", "", "SKIP", r.reason, f"{en['wall_s']:.2f}"])
                    else:
                        w.writerow([eng, r.problem, r.quantity, r.value, r.expected, r.rel_error, r.tolerance,
                                    _status(r), r.note, f"{en['wall_s']:.2f}"])
    keys = ["wall_s", "n_particles", "m_lr_fraction", "m_lr_fraction_damage_split", "damaged_mass_fraction", "mean_damage", "penetration_depth_m",
            "damage_depth_m", "ejecta_mass_fraction", "e_kin_J_start", "e_kin_J_end", "e_int_J_start", "e_int_J_end",
            "e_tot_J_start", "e_tot_J_end", "energy_change_rel", "error"]
    with open(out / "impact.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["engine", "metric", "value"])
        for eng, d in impacts.items():
            for k in keys:
                if k in d:
                    w.writerow([eng, k, d[k]])
    edges = np.linspace(0.0, 6000.0, 25)
    with open(out / "ejecta_speeds.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["engine", "speed_lo_m_s", "speed_hi_m_s", "mass_kg"])
        for eng, d in impacts.items():
            if "ejecta_speeds_m_s" not in d:
                continue
            hist, _ = np.histogram(d["ejecta_speeds_m_s"], edges, weights=d["ejecta_masses_kg"])
            for a, b, hv in zip(edges[:-1], edges[1:], hist):
                w.writerow([eng, a, b, hv])
    with open(out / "curves.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["engine", "problem", "series", "x", "y"])
        for eng, entries in results.items():
            for en in entries:
                a = en["artifacts"]
                for xk, yk in (("t_s", "x_m"), ("profile_x_m", "profile_v_m_s"), ("p_Pa", "sigma_eq_Pa"),
                               ("p_Pa", "Y_expected_Pa"), ("t_s", "D"), ("t_s", "D_expected"), ("t_s", "P")):
                    xs, ys = a.get(xk), a.get(yk)
                    if xs is None or ys is None or np.ndim(xs) == 0:
                        continue
                    for xv, yv in zip(np.ravel(xs), np.ravel(ys)):
                        w.writerow([eng, en["problem"], f"{yk}({xk})", xv, yv])


def _legend(ax, size: int) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=size)


def _fig(out: Path, name: str, draw) -> str | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover
        return None
    fig = draw(plt)
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def write_figures(results: dict, impacts: dict, out: Path) -> list[str]:
    from ..model import OLIVINE
    from ..physics import hugoniot
    from ..physics import strength as stren

    engines = list(results)
    colours = {e: f"C{k}" for k, e in enumerate(engines)}
    made = []

    def art(eng, prob):
        for en in results[eng]:
            if en["problem"] == prob and not any(r.skipped for r in en["records"]):
                return en["artifacts"]
        return {}

    def waves(plt):
        fig, ax = plt.subplots(1, 3, figsize=(14, 4))
        for k, prob in enumerate(("elastic_wave", "elastic_wave_h_dx")):
            for e in engines:
                a = art(e, prob)
                if a.get("t_s") is not None and len(a["t_s"]):
                    ax[k].plot(a["t_s"] * 1e3, a["x_m"], "o-", color=colours[e], label=e)
                    c = a["c_expected"]
            ax[k].set(title=f"{prob}: pulse centroid", xlabel="t (ms)", ylabel="distance (m)")
            lim = ax[k].get_xlim()
            try:
                tt = np.linspace(max(lim[0], 0), lim[1], 10) / 1e3
                x_ref = [a for e in engines for a in [art(e, prob)] if a.get("t_s") is not None and len(a["t_s"])]
                if x_ref:
                    r0 = x_ref[0]
                    off = float(np.mean(r0["x_m"] - r0["c_expected"] * r0["t_s"]))
                    ax[k].plot(tt * 1e3, off + r0["c_expected"] * tt, "k--", label="c_L analytic")
            except Exception:  # pragma: no cover
                pass
            _legend(ax[k], 7)
        for e in engines:
            for prob, ls in (("planar_shock_1kms", "-"), ("planar_shock_2kms", "--"), ("planar_shock_5kms", ":")):
                a = art(e, prob)
                if a.get("profile_x_m") is not None:
                    ax[2].plot(a["profile_x_m"], a["profile_v_m_s"], ls, color=colours[e], label=f"{e} {prob[-5:]}")
        ax[2].set(title="shock profiles (final snapshot)", xlabel="x (m)", ylabel="v_x (m/s)")
        _legend(ax[2], 6)
        return fig

    def hug(plt):
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        up = np.linspace(0, 5500, 50)
        ax[0].plot(up, hugoniot.shock_speed(up, OLIVINE), "k-", label="Us = C1 + S1 up")
        ax[1].plot(up, hugoniot.shock_pressure(up, OLIVINE) / 1e9, "k-", label="rho0 Us up")
        for e in engines:
            for prob in ("planar_shock_1kms", "planar_shock_2kms", "planar_shock_5kms"):
                a = art(e, prob)
                if "up" in a:
                    ax[0].plot(a["up"], a["us"], "o", color=colours[e], label=e if prob.endswith("1kms") else None)
                    ax[1].plot(a["up"], a["p"] / 1e9, "o", color=colours[e], label=e if prob.endswith("1kms") else None)
        ax[0].set(xlabel="up (m/s)", ylabel="Us (m/s)", title="Hugoniot: shock speed")
        ax[1].set(xlabel="up (m/s)", ylabel="p (GPa)", title="Hugoniot: pressure")
        for a_ in ax:
            _legend(a_, 7)
        return fig

    def yld(plt):
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        p = np.linspace(0, 4e9, 100)
        intact = OLIVINE
        for k, (prob, d) in enumerate((("collins_intact_uniaxial", 0.0), ("collins_damaged_uniaxial", 1.0))):
            ax[k].plot(p / 1e9, stren.collins_yield(p, np.full_like(p, d), intact) / 1e6, "k-", label="Collins Y(p)")
            for e in engines:
                a = art(e, prob)
                if "p_Pa" in a:
                    ax[k].plot(a["p_Pa"] / 1e9, a["sigma_eq_Pa"] / 1e6, "o", ms=3, color=colours[e],
                               label=f"{e} ({a.get('stress_source')})")
            ax[k].set(title=prob, xlabel="p (GPa)", ylabel="sigma_eq (MPa)")
            _legend(ax[k], 7)
        return fig

    def dmg(plt):
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for e in engines:
            a = art(e, "ivanov_damage_uniaxial")
            if "D" in a:
                ax[0].plot(a["t_s"] * 1e3, a["D"], "-", color=colours[e], label=f"{e} D")
                ax[0].plot(a["t_s"] * 1e3, a["D_expected"], "--", color=colours[e], label=f"{e} Ivanov from eps_p, p")
                ax[1].plot(a["t_s"] * 1e3, a["eps_p"], "-", color=colours[e], label=e)
        ax[0].set(title="ivanov_damage_uniaxial: D(t)", xlabel="t (ms)", ylabel="D")
        ax[1].set(title="plastic strain", xlabel="t (ms)", ylabel="eps_p")
        for a_ in ax:
            _legend(a_, 7)
        return fig

    def imp(plt):
        ok = [e for e in engines if "map" in impacts.get(e, {})]
        n = max(len(ok), 1)
        fig, ax = plt.subplots(2, n + 1, figsize=(4 * (n + 1), 7), squeeze=False)
        for k, e in enumerate(ok):
            mp = impacts[e]["map"]
            sc = ax[0, k].scatter(mp["x"], mp["z"], c=mp["damage"], s=6, vmin=0, vmax=1, cmap="viridis")
            ax[0, k].set(title=f"{e}: damage (|y| < dx/2)", xlabel="x (m)", ylabel="z (m)", aspect="equal")
            fig.colorbar(sc, ax=ax[0, k], fraction=0.046)
            if mp["pressure"] is not None:
                sc = ax[1, k].scatter(mp["x"], mp["z"], c=mp["pressure"] / 1e9, s=6, cmap="coolwarm")
                ax[1, k].set(title=f"{e}: pressure (GPa)", xlabel="x (m)", ylabel="z (m)", aspect="equal")
                fig.colorbar(sc, ax=ax[1, k], fraction=0.046)
            else:
                ax[1, k].text(0.5, 0.5, f"{e}: no pressure in snapshots", ha="center", transform=ax[1, k].transAxes)
                ax[1, k].set_axis_off()
        edges = np.linspace(0, 6000, 25)
        for e in ok:
            d = impacts[e]
            ax[0, n].hist(d["ejecta_speeds_m_s"], edges, weights=d["ejecta_masses_kg"], histtype="step",
                          color=colours[e], label=e)
        ax[0, n].set(title="ejecta speed distribution", xlabel="speed (m/s)", ylabel="mass (kg)")
        _legend(ax[0, n], 7)
        width = 0.8 / n
        for k, e in enumerate(ok):
            d = impacts[e]
            vals = [d.get("e_kin_J_end", np.nan), d.get("e_int_J_end", np.nan), d.get("e_tot_J_end", np.nan)]
            e0 = d.get("e_tot_J_start", np.nan)
            ax[1, n].bar(np.arange(3) + k * width, np.array(vals) / e0, width, color=colours[e], label=e)
        ax[1, n].set_xticks(np.arange(3) + 0.4 - width / 2, ["kinetic", "internal", "total"])
        ax[1, n].set(title="energy at t_end / initial total")
        _legend(ax[1, n], 7)
        return fig

    for name, fn in (("waves.png", waves), ("hugoniot.png", hug), ("yield.png", yld), ("damage.png", dmg),
                     ("impact.png", imp)):
        try:
            f = _fig(out, name, fn)
            if f:
                made.append(f)
        except Exception:  # a figure must not end the report
            log.exception("crossval figure %s failed", name)
    return made


def _cell(entry: dict, ref_pass: bool | None) -> str:
    rs = entry["records"]
    if any(r.skipped for r in rs):
        reason = rs[0].reason.replace("|", "/")
        if len(reason) > 90:
            reason = reason[:87] + "..."
        flag = "**SKIP, reference passes**" if ref_pass else "SKIP"
        return f"{flag}: {reason}"
    parts = []
    for r in rs:
        v = "nan" if not math.isfinite(r.rel_error) else f"{r.rel_error:.3g}"
        parts.append(f"{'pass' if r.passed else '**FAIL**'} {v}/{r.tolerance:.2g}")
    return "; ".join(parts)


def write_markdown(results: dict, impacts: dict, figures: list[str], out: Path, wall: float) -> str:
    engines = list(results)
    names = [en["problem"] for en in next(iter(results.values()))] if results else []
    by = {e: {en["problem"]: en for en in results[e]} for e in engines}
    ref = "reference" if "reference" in by else None
    L = ["# rubblebridge cross-validation report", "",
         f"Engines: {', '.join(engines)}. Wall time {wall:.0f} s.", "",
         "Each cell: result, rel_error / tolerance for every record of the problem (same tolerance "
         "on every engine; see `rubblebridge.verify`). A skip is never a pass; "
         "**SKIP, reference passes** marks physics the engine cannot express that the reference verifies.", "",
         "| problem | " + " | ".join(engines) + " |", "|---|" + "---|" * len(engines)]
    for nm in names:
        rp = None
        if ref:
            rp = problem_status(by[ref][nm]) == "pass"
        L.append(f"| {nm} | " + " | ".join(_cell(by[e][nm], rp and e != ref) for e in engines) + " |")
    L += ["", "Wall time per problem (s):", "", "| problem | " + " | ".join(engines) + " |",
          "|---|" + "---|" * len(engines)]
    for nm in names:
        L.append(f"| {nm} | " + " | ".join(f"{by[e][nm]['wall_s']:.1f}" for e in engines) + " |")
    # where engines differ
    L += ["", "## Where the engines differ", "",
          "Quantities measured on two or more engines: value per engine and the spread "
          "(max - min) relative to the analytic answer (or to 1 for quantities whose answer is 0).", "",
          "| problem | quantity | expected | " + " | ".join(engines) + " | spread |",
          "|---|---|---|" + "---|" * (len(engines) + 1)]
    for nm in names:
        quants: dict[str, dict[str, Record]] = {}
        for e in engines:
            for r in by[e][nm]["records"]:
                if not r.skipped and r.quantity != "run":
                    quants.setdefault(r.quantity, {})[e] = r
        for q, per in quants.items():
            if len(per) < 2:
                continue
            vals = [per[e].value for e in per if math.isfinite(per[e].value)]
            exp = next(iter(per.values())).expected
            sc = abs(exp) if exp != 0 else 1.0
            spread = (max(vals) - min(vals)) / sc if len(vals) >= 2 else math.nan
            cells = [f"{per[e].value:.4g}" if e in per else "-" for e in engines]
            L.append(f"| {nm} | {q} | {exp:.4g} | " + " | ".join(cells) + f" | {spread:.3g} |")
    L += ["", "## Which physics each engine lacks (failed or skipped problems)", ""]
    for e in engines:
        lacks = []
        for nm in names:
            st = problem_status(by[e][nm])
            if st != "pass":
                lacks.append(f"{PHYSICS.get(nm, nm)} ({'skipped' if st == 'SKIP' else 'fails'}: `{nm}`)")
        L.append(f"- **{e}**: " + ("; ".join(lacks) if lacks else "nothing the suite checks"))
    # impact
    L += ["", "## Small impact (same simulant and impactor on every engine)", "",
          "Rubble-pile sphere R = 7 m (dx = 1 m, h = dx, porosity 0.30, `lattice` filler), olivine "
          "projectile r = 1 m (7 particles) at 3 km/s, vertical, no gravity, t_end = 2 R / C1. m_lr_fraction: "
          "fragments linked by geometry; m_lr_fraction_damage_split: D = 1 particles in no fragment. "
          "damage_depth: deepest "
          "fully damaged target particle on the impact axis below the original surface; penetration: "
          "projectile centre of mass below the surface; ejecta: above the surface, moving outward.", "",
          "| metric | " + " | ".join(engines) + " |", "|---|" + "---|" * len(engines)]
    metrics = ["n_particles", "wall_s", "m_lr_fraction", "m_lr_fraction_damage_split", "damaged_mass_fraction", "mean_damage", "penetration_depth_m",
               "damage_depth_m", "ejecta_mass_fraction", "energy_change_rel", "error"]
    for k in metrics:
        if not any(k in impacts.get(e, {}) for e in engines):
            continue
        cells = []
        for e in engines:
            v = impacts.get(e, {}).get(k, "-")
            cells.append(f"{v:.4g}" if isinstance(v, (float, int)) and not isinstance(v, bool) else str(v))
        L.append(f"| {k} | " + " | ".join(cells) + " |")
    if figures:
        L += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    L += ["", "Data: `records.csv`, `impact.csv`, `ejecta_speeds.csv`, `curves.csv`.", ""]
    text = "\n".join(L)
    (out / "report.md").write_text(text)
    return text


def crossval(engines: list[str] | None = None, output: "Path | str" = "crossval", problems: list[str] | None = None,
             impact: bool = True, limit_s: float = 240.0) -> dict:
    """Run and write the report; returns {"results", "impacts", "wall_s", "report"}.
    ``limit_s``: wall-clock limit per problem and engine (a hung engine fails that problem)."""
    _load_problems()
    from ..errors import InputError

    avail = available_engines()
    engines = list(engines) if engines else avail
    for e in engines:
        if e not in avail:
            raise InputError(f"crossval --engines: {e!r} is not an available solver engine; available: "
                             f"{', '.join(avail)}")
    names = list(problems) if problems else list(PROBLEMS)
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    work = out / "work"
    t0 = time.perf_counter()
    results = {e: run_problems(e, names, work, limit_s) for e in engines}
    impacts = {e: run_impact(e, work, limit_s) for e in engines} if impact else {}
    write_csvs(results, impacts, out)
    figs = write_figures(results, impacts, out)
    wall = time.perf_counter() - t0
    write_markdown(results, impacts, figs, out, wall)
    return {"results": results, "impacts": impacts, "wall_s": wall, "report": out / "report.md"}


# --------------------------------------------------------------------------- CLI


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--engines", default=None,
                        help="comma-separated solver engines (default: every available solver)")
    parser.add_argument("--output", "-o", default="crossval", help="report directory (default: ./crossval)")
    parser.add_argument("--problem", action="append", metavar="NAME", default=None,
                        help="run only this problem (repeatable; default: all)")
    parser.add_argument("--no-impact", action="store_true", help="skip the small impact")
    parser.add_argument("--limit", type=float, default=240.0, metavar="S",
                        help="wall-clock limit per problem and engine in seconds; a problem past it fails "
                             "(default 240, 0 = none)")


def main(args: argparse.Namespace) -> int:
    _load_problems()
    from ..errors import InputError

    if args.problem:
        bad = [p for p in args.problem if p not in PROBLEMS]
        if bad:
            raise InputError(f"crossval --problem {bad[0]!r}: unknown; choose from {', '.join(PROBLEMS)}")
    engines = [e.strip() for e in args.engines.split(",") if e.strip()] if args.engines else None
    if not (args.limit >= 0):
        raise InputError(f"crossval --limit = {args.limit}: must be >= 0 seconds")
    res = crossval(engines, args.output, args.problem, impact=not args.no_impact, limit_s=args.limit)
    print(f"crossval: {res['report']} ({res['wall_s']:.0f} s)")
    return 0
