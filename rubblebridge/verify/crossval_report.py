"""crossval's report files: ``report.md`` (side-by-side tables, where the engines differ,
which physics each lacks) and the CSV files; see :mod:`rubblebridge.verify.crossval`."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from .base import Record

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
    keys = ["wall_s", "n_particles", "m_lr_fraction", "m_lr_fraction_damage_split", "damaged_mass_fraction",
            "mean_damage", "penetration_depth_m", "damage_depth_m", "ejecta_mass_fraction", "e_kin_J_start", "e_kin_J_end", "e_int_J_start", "e_int_J_end",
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


def write_markdown(results: dict, impacts: dict, figures: list[str], out: Path, wall: float,
                   reference: str | None = None, filler: str | None = None) -> str:
    """Write ``out/report.md`` and return its text. ``reference``: the engine the others are
    compared with (default: :func:`~.base.reference_engine`); ``filler``: the filler that
    built the impact target (default: :func:`~.porous.default_filler`)."""
    from ..errors import InputError
    from .base import reference_engine
    from .porous import default_filler

    engines = list(results)
    names = [en["problem"] for en in next(iter(results.values()))] if results else []
    by = {e: {en["problem"]: en for en in results[e]} for e in engines}
    if reference is None:
        try:
            reference = reference_engine()
        except InputError:  # no solver declares itself the reference: no reference column
            reference = None
    ref = reference if reference in by else None
    if filler is None:
        try:
            filler = default_filler()
        except Exception:  # the report still describes the impact
            filler = "default"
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
          f"Rubble-pile sphere R = 7 m (dx = 1 m, h = dx, porosity 0.30, `{filler}` filler), olivine "
          "projectile r = 1 m (7 particles) at 3 km/s, vertical, no gravity, t_end = 2 R / C1. m_lr_fraction: "
          "fragments linked by geometry; m_lr_fraction_damage_split: D = 1 particles in no fragment. "
          "damage_depth: deepest "
          "fully damaged target particle on the impact axis below the original surface; penetration: "
          "projectile centre of mass below the surface; ejecta: above the surface, moving outward.", "",
          "| metric | " + " | ".join(engines) + " |", "|---|" + "---|" * len(engines)]
    metrics = ["n_particles", "wall_s", "m_lr_fraction", "m_lr_fraction_damage_split", "damaged_mass_fraction",
               "mean_damage", "penetration_depth_m", "damage_depth_m", "ejecta_mass_fraction", "energy_change_rel",
               "error"]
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
