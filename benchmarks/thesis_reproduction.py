"""Reproduction study of the thesis's published outcomes (Deller 2015; MODEL.md §10-§11).

For one or more material *variants* (dotted run-file overrides, values read as TOML like
``--set``) it runs, on one geometry derived from ``inputs/study_body_30m.toml`` (the 30 m body that was the quickstart
until 2026-12-24; the results in benchmarks/results/thesis_reproduction/ were run on it):

1. Q*_S speed series (fixed projectile radius) on three bodies of the same excised pile: a
   solid monolith (``fill.body = "monolith-solid"``), a random-porosity monolith
   (``"monolith-random"``) and the rubble pile (``"rubble"``), both porous ones at 30 % bulk
   porosity. Thesis: 1.29e6 erg/g (sharp transition), 5.2e6, and 5.1e6 / 6.1e6 (smooth).
   Q*_S is where M_lr / M_target crosses 0.5, linearly interpolated in Q between the bracketing
   runs (:func:`rubblebridge.analysis.qstar.q_star`, as ``rubblebridge campaign``); a series
   that does not cross says so with the bound it gives.
2. The thesis's sensitivities at one reference impact on the rubble pile (default: the speed
   that gives Q = 2.2e6 erg/g, the thesis's standard R_imp 4 m at 5.5 km/s on R 164 m):
   Y_i0 / 10 (thesis: M_lr -14 %), mu_i = 0 (-3 %), porosity profile "solid-outside" against
   "solid-inside" (93.3 % vs 97.6 %).
3. ``report.md``, ``results.csv``, ``results.json`` and ``mlr_vs_q.png`` in ``--output``.

Every series is a campaign (:mod:`rubblebridge.pipeline.campaign`: its process pool, shared
archive and skip-if-complete): each member is a resumable run archive
``OUT/<variant>/<set>/<member>.h5md``; the members of a series share the stages up to the fill
through the series' ``_shared.h5md``, and the three sets of a variant share the pebbles ..
excise stages through ``OUT/<variant>/_body.h5md`` (copied in as the seed of each shared
archive). Rerunning the script skips completed members; the same seed gives the same result.
The material sensitivities (Y_i0, mu_i) change an input of the pebbles stage (it reads the material),
so they rebuild their body from the same seed; the report checks it came out identical. Each series
folder also holds the campaign's own ``campaign.json`` (for ``sensitivities/`` its Q* is meaningless:
those members differ in one key each, not in Q).

Override order (later wins): base file < geometry options < ``--set`` < variant < set / case <
member speed.

    python benchmarks/thesis_reproduction.py --output runs/thesis --processes 2 \\
        --variant thesis: --variant gk:material.tensile_failure=grady-kipp,material.weibull_m=9
    python benchmarks/thesis_reproduction.py --output /tmp/one --only sets --sets monolith-solid \\
        --speeds 500 --t-end 0.03          # one quickstart-size member (timing)

Run with ``NUMBA_NUM_THREADS`` / ``OMP_NUM_THREADS`` set to the cores you give each process.
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import logging
import math
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from rubblebridge import runfile
from rubblebridge.pipeline import campaign
from rubblebridge.pipeline.campaign import Campaign, CampaignOptions, Member, MemberResult, _is_complete
from rubblebridge.analysis.qstar import q_star
from rubblebridge.archive import Archive
from rubblebridge.errors import InputError
from rubblebridge.lattice import sites_in_ball
from rubblebridge.run import Run
from rubblebridge.runfile import apply_overrides, read_toml
from rubblebridge.runfile import parse_override

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_BASE = ROOT / "inputs" / "study_body_30m.toml"   # the quickstart before its resize
DEFAULT_SPEEDS = (150.0, 300.0, 500.0, 800.0, 1200.0, 2000.0)

log = logging.getLogger("thesis_reproduction")

# -- what the thesis published (MODEL.md §11) -----------------------------------------------------
THESIS = {
    "R_tar_m": 164.0, "R_imp_m": 4.0, "v_imp_m_s": 5500.0, "h_m": 2.54, "r_min_m": 6.86, "r_max_m": 32.8,
    "n_particles": 7e5, "bulk_porosity": 0.30, "t_end_s": 30.0, "q_standard_erg_per_g": 2.2e6,
    "void_fraction_qstar_sets": "0.055 and 0.045 (rubble sets), 0 (random porosity)",
}
#: set -> (its overrides, thesis Q*_D values in erg/g, what the thesis says of its transition)
SETS: dict[str, tuple[dict, tuple[float, ...], str]] = {
    "monolith-solid": ({"fill.body": "monolith-solid"}, (1.29e6,), "sharp transition"),
    "monolith-random": ({"fill.body": "monolith-random"}, (5.2e6,), "smooth"),
    "rubble": ({"fill.body": "rubble"}, (5.1e6, 6.1e6), "smooth (two pile sets)"),
}
#: sensitivity case -> (label, thesis statement, thesis change of M_lr in points (None: not given))
SENSITIVITIES: dict[str, tuple[str, str, float | None]] = {
    "base": ("reference impact on the rubble pile", "M_lr 97.6 % (the profile test's solid-inside run)", None),
    "Y_i0_div10": ("Y_i0 / 10", "M_lr -14 %", -14.0),
    "mu_i_0": ("mu_i = 0", "M_lr -3 %", -3.0),
    "solid_outside": ('fill.profile = "solid-outside"', "93.3 % vs 97.6 % (solid-inside): -4.3 points", -4.3),
}
LEVEL = 0.5
CSV_COLUMNS = ("study", "variant", "set", "case", "member", "speed_m_s", "q_J_per_kg", "q_erg_per_g",
               "m_lr_fraction", "status", "error", "wall_s", "target_mass_kg", "projectile_mass_kg",
               "n_particles", "n_projectile", "bulk_porosity", "void_fraction", "fill_k", "t_end_s",
               "stop_reason", "damaged_target_mass_fraction", "n_fragments", "archive")


# -- variants and geometry -------------------------------------------------------------------------
@dataclass(frozen=True)
class Variant:
    name: str
    overrides: dict
    spec: str


_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}")
#: a comma that starts the next KEY=VALUE (so list values such as [1, 0, 0] keep their commas)
_NEXT_KEY = re.compile(r",\s*(?=[A-Za-z_][A-Za-z0-9_-]*(?:\.[A-Za-z0-9_-]+)+\s*=)")


def parse_variant(text: str) -> Variant:
    """``NAME:KEY=VALUE,KEY=VALUE`` (``NAME:`` or ``NAME``: no overrides); VALUE as for ``--set``."""

    name, _, rest = str(text).partition(":")
    name = name.strip()
    if not _NAME.fullmatch(name) or name.startswith("_"):
        raise InputError(f"--variant {text!r}: NAME must be 1-64 characters of letters, digits, _ . + - "
                         "(it names a folder), e.g. --variant gk:material.weibull_m=9")
    overrides = dict(parse_override(p) for p in _NEXT_KEY.split(rest.strip()) if p.strip())
    return Variant(name, overrides, str(text))


def _power_law_mean_volume(alpha: float, r_min: float, r_max: float) -> float:
    """Mean pebble volume for dN/dR ~ R^-alpha on [r_min, r_max] (README: alpha is differential)."""
    r = np.geomspace(r_min, r_max, 4001)
    w = r ** -alpha
    return float(np.trapezoid(w * 4.0 / 3.0 * np.pi * r**3, r) / np.trapezoid(w, r))


def scale_pebbles(table: Mapping[str, Any], radius0: float, radius: float, dx: float, h: float | None = None
                  ) -> dict:
    """The base file's pebble table scaled from its sphere radius ``radius0`` to ``radius``: radii
    by radius / radius0, bounded by r_min >= 3 dx (and 3 h) and r_max <= R / 2 (r_max = R / 2 when the
    bounds leave no range), the count so that the pebbles' total volume over the shape's volume stays
    the base file's (the same pile-to-target size ratio)."""

    t = dict(table)
    s = radius / radius0
    alpha, r0_min, r0_max, n0 = float(t["alpha"]), float(t["r_min"]), float(t["r_max"]), int(t["n"])
    half = 0.5 * radius * (1 - 1e-9)  # strictly inside R / 2 (the pebble stage warns above it)
    r_min = max(3.0 * dx, 3.0 * (h or dx), r0_min * s)
    r_max = min(half, r0_max * s)
    if r_max <= r_min:
        r_max = half
    if r_max <= r_min * (1 + 1e-9):
        raise InputError(f"--radius {radius:g} with --dx {dx:g}: pebbles need 3 dx <= r_min < r_max <= R/2, "
                         f"i.e. R > 6 dx = {6 * dx:g} m")
    frac0 = n0 * _power_law_mean_volume(alpha, r0_min, r0_max) / radius0**3
    n = max(8, int(round(frac0 * radius**3 / _power_law_mean_volume(alpha, r_min, r_max))))
    t.update(n=n, r_min=float(r_min), r_max=float(r_max))
    return t


def reference_speed(data: Mapping[str, Any], q_erg_per_g: float) -> float:
    """Speed (m/s) that gives Q = ``q_erg_per_g`` on ``data``'s sphere at its bulk porosity, with the
    projectile cut from the same lattice as the impact stage cuts it (its particle count exactly;
    the target at the requested porosity, which the fill calibrates to +- 0.002)."""

    fill, imp = data["fill"], data["impact"]
    dx, lattice = float(fill["dx"]), str(fill.get("lattice", "cubic"))
    v_site = dx**3 if lattice == "cubic" else dx**3 / math.sqrt(2.0)
    n_p = len(sites_in_ball(float(imp["radius"]), dx, lattice))
    phi = float(fill.get("bulk_porosity", 0.3)) if fill.get("body", "rubble") != "monolith-solid" else 0.0
    ratio = n_p * v_site / ((1.0 - phi) * 4.0 / 3.0 * math.pi * float(data["shape"]["radius"]) ** 3)
    return math.sqrt(2.0 * q_erg_per_g * 1e-4 / ratio)


def build_base(args) -> tuple[dict, Path, dict]:
    """(run-file mapping of the study geometry, its base folder, meta) from the base file and the
    geometry options, ``--set`` applied last."""

    base = Path(args.base)
    _, data = read_toml(base)
    shape = data.get("shape", {})
    if shape.get("kind", "sphere") != "sphere" or "radius" not in shape:
        raise InputError(f"--base {base}: [shape] must be a sphere with a radius (the study scales it)")
    radius0 = float(shape["radius"])
    radius = float(args.radius if args.radius is not None else radius0)
    dx = float(args.dx if args.dx is not None else data["fill"]["dx"])
    r_imp = float(args.impactor_radius if args.impactor_radius is not None else data["impact"]["radius"])
    geo: dict[str, Any] = {"shape.radius": radius, "fill.dx": dx, "impact.radius": r_imp,
                           "fill.bulk_porosity": 0.30, "solver.backend": args.solver}
    if args.t_end is not None:
        geo["solver.t_end"] = float(args.t_end)
    data = apply_overrides(data, geo)
    data["pebbles"] = scale_pebbles(data["pebbles"], radius0, radius, dx,
                                    dx * float(data["fill"].get("h_factor", 1.0)))
    if not args.gravity:
        data["gravity"] = {"backend": "none"}
    if not args.member_figures:
        data.setdefault("output", {})["figures"] = False
    sets = dict(parse_override(s) for s in args.set)
    data = apply_overrides(data, sets)
    data.pop("campaign", None)
    meta = {"base_file": str(base), "radius_m": radius, "dx_m": dx, "h_factor": float(data["fill"].get("h_factor", 1.0)),
            "impactor_radius_m": r_imp, "pebbles": {k: data["pebbles"][k] for k in ("n", "alpha", "r_min", "r_max")},
            "target_void_fraction": data.get("excise", {}).get("target_void_fraction"),
            "bulk_porosity": float(data["fill"].get("bulk_porosity", 0.3)),
            "profile": data["fill"].get("profile", "solid-inside"), "lattice": data["fill"].get("lattice", "cubic"),
            "solver": data["solver"].get("backend"), "t_end_s": data["solver"].get("t_end"),
            "stop_when_converged": bool(data["solver"].get("stop_when_converged", False)),
            "converge_window": data["solver"].get("converge_window"),
            "gravity": data.get("gravity", {}).get("backend", "kdtree"), "seed": data.get("seed", 0),
            "extra_overrides": sets, "angle_deg": float(data["impact"].get("angle_deg", 0.0))}
    return data, base.parent, meta


# -- series on the campaign machinery --------------------------------------------------------------
@dataclass(frozen=True)
class SeriesOptions(CampaignOptions):
    """CampaignOptions that allow a single member (its Q*_S is then 'not bracketed')."""

    def validate(self) -> None:
        if "." not in self.vary:
            raise InputError(f"vary = {self.vary!r}: must be a dotted run-file key")


@dataclass(frozen=True)
class Series(Campaign):
    """A campaign whose members are named override sets on one run-file mapping (a speed series:
    {"impact.speed": v} each; the sensitivities: one changed key each). ``options.vary`` only decides
    which stages the members share (:func:`rubblebridge.pipeline.campaign.shared_until`)."""

    specs: tuple = ()

    def members(self) -> list[Member]:
        return [Member(i, float(i), name, self.output_dir / f"{name}.h5md") for i, (name, _) in enumerate(self.specs)]

    def member_data(self, m: Member) -> dict:
        d = apply_overrides(copy.deepcopy(self.data), self.specs[m.index][1])
        d["name"] = f"{self.name}_{m.name}"
        return d


def make_series(data: dict, base_dir: Path, name: str, output_dir: Path, specs: Sequence[tuple[str, dict]],
                vary: str, processes: int):
    """A :class:`Series` campaign; every member's run file validated (InputError naming the member)."""
    opts = SeriesOptions(vary=vary, values=tuple(float(i) for i in range(len(specs))), processes=processes,
                         name=name, output_dir=str(output_dir), level=LEVEL)
    cp = Series(copy.deepcopy(data), opts, Path(base_dir), name, Path(output_dir), tuple(specs))
    for m in cp.members():
        try:
            runfile.parse(cp.member_data(m), base_dir=base_dir)
        except InputError as e:
            raise InputError(f"{name} member {m.name}: {e}") from None
    return cp


class _Progress(logging.Handler):
    """One line per finished member, from the campaign logger's records (in the parent process, as
    the campaign's pool hands results back); the wall time of the member's own stages (impact +
    analysis) from its archive."""

    def __init__(self, label: str, output_dir: Path, t0: float, stream=None):
        super().__init__(logging.INFO)
        self.label, self.output_dir, self.t0, self.stream = label, output_dir, t0, stream or sys.stdout

    def emit(self, record: logging.LogRecord) -> None:
        msg, args = record.msg, record.args or ()
        if not isinstance(msg, str) or not msg.startswith("campaign member %s") or not args:
            return
        name = str(args[0])
        if "failed" in msg:
            state = f"FAILED: {args[1] if len(args) > 1 else ''}"
        elif "skipped" in msg:
            state = "complete, skipped"
        elif "Q = " in msg:
            state = f"Q = {float(args[1]) * 1e4:.4g} erg/g, M_lr/M_target = {float(args[2]):.4f}"
            wall = _member_wall(self.output_dir / f"{name}.h5md")
            state += f", wall {wall:.1f} s" if math.isfinite(wall) else ""
        else:
            return
        print(f"[{time.perf_counter() - self.t0:8.1f} s] {self.label}/{name}: {state}", file=self.stream, flush=True)


def _member_wall(archive: Path) -> float:
    try:
        s = Archive(archive).summaries()
        return float(sum((s.get(k, {}) or {}).get("wall_time_s", 0.0) for k in ("impact", "analysis")))
    except Exception:  # a progress line must never stop the study
        return math.nan


def _ensure_seed(cp, seed_archive: Path | None) -> None:
    """Copy ``seed_archive`` (stages the series shares with others) to the series' ``_shared.h5md``
    when the series will build that archive (>= 2 members to run) and has none yet; the campaign's
    own shared run then reuses what is up to date in it."""

    shared = cp.output_dir / "_shared.h5md"
    if seed_archive is None or not seed_archive.exists() or shared.exists():
        return
    if sum(_is_complete(cp, m) is None for m in cp.members()) < 2:
        return
    cp.output_dir.mkdir(parents=True, exist_ok=True)
    tmp = shared.with_name(shared.name + ".tmp")
    shutil.copyfile(seed_archive, tmp)
    os.replace(tmp, shared)


def _pending(cp) -> int:
    return sum(_is_complete(cp, m) is None for m in cp.members())


def _row(study: str, variant: str, set_name: str, case: str, r) -> dict:
    """One CSV/JSON row of a campaign MemberResult."""
    s = r.summaries or {}
    imp, an, fill, ex = (s.get(k, {}) or {} for k in ("impact", "analysis", "fill", "excise"))
    g = lambda d, k: d.get(k, math.nan)  # noqa: E731
    wall = sum(float(d.get("wall_time_s", 0.0)) for d in (imp, an)) if (imp or an) else math.nan
    return {"study": study, "variant": variant, "set": set_name, "case": case, "member": r.member.name,
            "speed_m_s": float(g(imp, "speed_m_s")), "q_J_per_kg": float(r.q_J_per_kg),
            "q_erg_per_g": float(r.q_J_per_kg) * 1e4, "m_lr_fraction": float(r.m_lr_fraction),
            "status": "skipped" if r.skipped else ("failed" if r.error else "ran"), "error": r.error,
            "wall_s": wall, "target_mass_kg": float(g(imp, "target_mass_kg")),
            "projectile_mass_kg": float(g(imp, "projectile_mass_kg")), "n_particles": g(fill, "n_particles"),
            "n_projectile": g(imp, "n_projectile"), "bulk_porosity": float(g(fill, "bulk_porosity")),
            "void_fraction": float(g(ex, "void_fraction")), "fill_k": float(g(fill, "k")),
            "t_end_s": float(g(imp, "t_end_s")), "stop_reason": imp.get("stop_reason", ""),
            "damaged_target_mass_fraction": float(g(an, "damaged_target_mass_fraction")),
            "n_fragments": g(an, "n_fragments"), "archive": str(r.member.archive)}


def _failed_rows(cp, study, variant, set_name, cases, err: BaseException) -> list[dict]:
    msg = f"{type(err).__name__}: {' '.join(str(err).split())}"
    return [_row(study, variant, set_name, c, MemberResult(m, math.nan, math.nan, False, msg, {}))
            for m, c in zip(cp.members(), cases)]


def _run_series(cp, label: str, t0: float, study: str, variant: str, set_name: str, cases: Sequence[str]
                ) -> list[dict]:
    n = len(cp.members())
    print(f"== {label}: {n} members, {_pending(cp)} to run ({cp.output_dir})", flush=True)
    h = _Progress(label, cp.output_dir, t0)
    clog = logging.getLogger("rubblebridge.pipeline.campaign")
    old = clog.level
    clog.addHandler(h)
    clog.setLevel(logging.INFO)
    try:
        res = campaign.run_campaign(cp, progress=False, figures=False)
    except Exception as e:  # the shared stages failed: every member of this series fails, the others go on
        print(f"[{time.perf_counter() - t0:8.1f} s] {label}: FAILED before its members: {type(e).__name__}: {e}",
              flush=True)
        return _failed_rows(cp, study, variant, set_name, cases, e)
    finally:
        clog.removeHandler(h)
        clog.setLevel(old)
    return [_row(study, variant, set_name, c, r) for r, c in zip(res.members, cases)]


def plan(base: dict, base_dir: Path, meta: dict, variants: Sequence[Variant], args) -> list[dict]:
    """Every series to run: [{"variant", "set", "study", "cp", "cases", "seed_from"}], all validated."""

    out = Path(args.output)
    jobs: list[dict] = []
    for var in variants:
        vdata = apply_overrides(copy.deepcopy(base), var.overrides)
        vdata = similarity_flaws(vdata, base_dir, meta, var.name, args.physical_radius)
        vdir = out / var.name
        body = vdir / "_body.h5md"
        if args.only in (None, "sets"):
            for set_name in args.sets:
                sdata = apply_overrides(vdata, SETS[set_name][0])
                specs = [(f"{i:02d}_speed_{v:g}", {"impact.speed": float(v)}) for i, v in enumerate(args.speeds)]
                cp = make_series(sdata, base_dir, f"{var.name}_{set_name}", vdir / set_name, specs, "impact.speed",
                                 args.processes)
                jobs.append({"variant": var.name, "set": set_name, "study": "series", "cp": cp,
                             "cases": [""] * len(specs), "seed_from": [body], "body": body, "vdata": sdata})
        if args.only in (None, "sensitivities"):
            sdata = apply_overrides(vdata, {**SETS["rubble"][0], "impact.speed": float(meta["reference_speed_m_s"])})
            y_i0 = float(runfile.parse(sdata, base_dir=base_dir).material.Y_i0)
            specs = [("base", {}), ("Y_i0_div10", {"material.Y_i0": y_i0 / 10.0}), ("mu_i_0", {"material.mu_i": 0.0})]
            if sdata["fill"].get("profile", "solid-inside") != "solid-outside":
                specs.append(("solid_outside", {"fill.profile": "solid-outside"}))
            cp = make_series(sdata, base_dir, f"{var.name}_sensitivities", vdir / "sensitivities", specs,
                             "fill.profile", args.processes)
            jobs.append({"variant": var.name, "set": "rubble", "study": "sensitivity", "cp": cp,
                         "cases": [s[0] for s in specs], "seed_from": [vdir / "rubble" / "_shared.h5md", body],
                         "body": body, "vdata": sdata, "y_i0_Pa": y_i0})
    return jobs


def similarity_flaws(vdata: dict, base_dir: Path, meta: dict, variant: str, physical_radius: float | None) -> dict:
    """The variant's run-file mapping standing for a body of ``physical_radius`` (m) at the same
    particle count. Without gravity the SPH problem is scale-free (lengths and times scale with R,
    speeds and stresses do not; crack growth d D^(1/3)/dt = c_g / h scales with them) except for the
    flaw density of a Grady-Kipp material: a particle of the physical body holds (R_phys / R)^3 times
    the grain volume, so weibull_k is multiplied by that factor (noted in ``meta``)."""
    if not physical_radius:
        return vdata
    mat = runfile.parse(vdata, base_dir=base_dir).material
    if mat.tensile_failure != "grady-kipp":
        return vdata
    f = (float(physical_radius) / float(meta["radius_m"])) ** 3
    meta.setdefault("similarity", {})[variant] = {"physical_radius_m": float(physical_radius), "k_factor": f,
                                                  "weibull_k_physical": mat.weibull_k,
                                                  "weibull_k_run": mat.weibull_k * f}
    return apply_overrides(vdata, {"material.weibull_k": mat.weibull_k * f})


def run_study(args, variants: Sequence[Variant]) -> dict:
    t0 = time.perf_counter()
    base, base_dir, meta = build_base(args)
    rubble = copy.deepcopy(base)
    rubble["fill"]["body"] = "rubble"
    meta["reference_q_erg_per_g"] = float(args.ref_q)
    meta["reference_speed_m_s"] = float(args.ref_speed) if args.ref_speed else reference_speed(rubble, args.ref_q)
    meta["speeds_m_s"] = [float(v) for v in args.speeds]
    jobs = plan(base, base_dir, meta, variants, args)  # validates every member before anything runs
    rows: list[dict] = []
    bodies_done: set[Path] = set()
    for job in jobs:
        cp, label = job["cp"], f"{job['variant']}/{job['set'] if job['study'] == 'series' else 'sensitivities'}"
        if _pending(cp) >= 2 and job["body"] not in bodies_done:
            # the stages every set of this variant shares (pebbles .. excise), once per variant
            job["body"].parent.mkdir(parents=True, exist_ok=True)
            try:
                Run.from_dict(job["vdata"], base_dir=base_dir, output=job["body"], name=f"{job['variant']}_body",
                              progress=False).execute(until="excise")
                bodies_done.add(job["body"])
            except Exception as e:  # the campaign's own shared run will report it again, per series
                log.warning("%s: shared pebbles .. excise failed: %s: %s", job["variant"], type(e).__name__, e)
        _ensure_seed(cp, next((p for p in job["seed_from"] if p.exists()), None))
        rows += _run_series(cp, label, t0, job["study"], job["variant"], job["set"], job["cases"])
    meta["wall_s"] = time.perf_counter() - t0
    meta["y_i0_Pa"] = {j["variant"]: j["y_i0_Pa"] for j in jobs if "y_i0_Pa" in j}
    return summarise(rows, variants, meta)


# -- results: pure functions of the member rows (tested on synthetic rows) -------------------------
def _qstar_entry(rows: Sequence[dict], thesis: Sequence[float]) -> dict:
    q = [r["q_J_per_kg"] for r in rows]
    m = [r["m_lr_fraction"] for r in rows]
    qs = q_star(q, m, LEVEL, kind="Q*_S")  # failed members (NaN) are left out there
    e = {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in qs.summary().items()}
    e["bracketed"] = bool(qs.crossings)
    e["monotone"] = len(qs.crossings) <= 1
    e["crossings"] = [{"q_J_per_kg": c.q_J_per_kg, "q_erg_per_g": c.q_erg_per_g,
                       "bracket_J_per_kg": [c.q_lo_J_per_kg, c.q_hi_J_per_kg],
                       "bracket_erg_per_g": [c.q_lo_J_per_kg * 1e4, c.q_hi_J_per_kg * 1e4],
                       "m_lr_fraction_bracket": [c.m_lo, c.m_hi], "direction": c.direction,
                       "q_log_interp_J_per_kg": c.q_log_J_per_kg} for c in qs.crossings]
    # not bracketed: the bound the series gives (Q*_S > largest Q, or < smallest Q)
    if qs.crossings:
        e["bound"] = ""
        e["ratio_to_thesis"] = [qs.q_star_erg_per_g / t for t in thesis]
    elif math.isfinite(qs.q_lo_J_per_kg):
        e["bound"] = ">"
        e["bound_erg_per_g"] = qs.q_lo_J_per_kg * 1e4
        e["ratio_to_thesis"] = [qs.q_lo_J_per_kg * 1e4 / t for t in thesis]
    elif math.isfinite(qs.q_hi_J_per_kg):
        e["bound"] = "<"
        e["bound_erg_per_g"] = qs.q_hi_J_per_kg * 1e4
        e["ratio_to_thesis"] = [qs.q_hi_J_per_kg * 1e4 / t for t in thesis]
    else:
        e["bound"] = "?"
        e["ratio_to_thesis"] = [None for _ in thesis]
    e["thesis_q_star_erg_per_g"] = list(thesis)
    e["reason"] = qs.reason
    return e


def summarise(rows: Sequence[dict], variants: Sequence[Variant], meta: dict) -> dict:
    """Results of the study from its member rows: per variant and set the members and Q*_S with its
    bracket, thesis value and ratio; the sensitivities with the change of M_lr in points."""
    out = {"meta": dict(meta), "variants": []}
    for var in variants:
        vrows = [r for r in rows if r["variant"] == var.name]
        series = {}
        for set_name, (_, thesis, shape) in SETS.items():
            srows = [r for r in vrows if r["study"] == "series" and r["set"] == set_name]
            if not srows:
                continue
            series[set_name] = {"members": sorted(srows, key=lambda r: (r["speed_m_s"], r["member"])),
                                "qstar": _qstar_entry(srows, thesis), "thesis_transition": shape}
        sens = {r["case"]: r for r in vrows if r["study"] == "sensitivity"}
        cases = []
        base = sens.get("base")
        for case, (label, thesis_text, thesis_pts) in SENSITIVITIES.items():
            r = sens.get(case)
            if r is None:
                continue
            d = math.nan
            if base is not None and case != "base":
                d = 100.0 * (r["m_lr_fraction"] - base["m_lr_fraction"])
            same_pile = (base is not None and case != "base" and r["void_fraction"] == base["void_fraction"])
            same_body = same_pile and r["n_particles"] == base["n_particles"] and r["fill_k"] == base["fill_k"]
            cases.append({"case": case, "label": label, "m_lr_fraction": r["m_lr_fraction"],
                          "q_erg_per_g": r["q_erg_per_g"], "delta_points": d, "thesis": thesis_text,
                          "thesis_delta_points": thesis_pts, "status": r["status"], "error": r["error"],
                          "same_excised_pile_as_base": same_pile if case != "base" else None,
                          "same_body_as_base": same_body if case != "base" else None,
                          "member": r["member"], "archive": r["archive"]})
        out["variants"].append({"name": var.name, "overrides": var.overrides, "spec": var.spec, "series": series,
                                "sensitivities": cases})
    out["rows"] = list(rows)
    out["n_failed"] = sum(1 for r in rows if r["status"] == "failed")
    return out


def _g(x: Any, fmt: str = ".3g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    return format(x, fmt)


def compromises(meta: dict, rows: Sequence[dict]) -> list[tuple[str, str, str, str]]:
    """(quantity, thesis, here, expected effect) rows of the report header."""
    R, dx, ri = meta["radius_m"], meta["dx_m"], meta["impactor_radius_m"]
    h = dx * meta.get("h_factor", 1.0)
    peb = meta["pebbles"]
    n_here = sorted(int(r["n_particles"]) for r in rows if r["set"] == "rubble" and _finite(r["n_particles"]))
    n_txt = f"{n_here[len(n_here) // 2]:,} (rubble fill)" if n_here else \
        f"~{0.7 * 4 / 3 * math.pi * (R / dx) ** 3:,.0f} (estimate)"
    speeds = meta.get("speeds_m_s") or []
    m_tar = 0.7 * 3214.0 * 4 / 3 * math.pi * R**3
    e_bind = 0.6 * 6.674e-11 * m_tar / R * 1e4  # erg/g
    e_bind_t = 0.6 * 6.674e-11 * 0.7 * 3214.0 * 4 / 3 * math.pi * THESIS["R_tar_m"] ** 2 * 1e4
    t_end = meta.get("t_end_s")
    conv = (f"stop when converged ({meta.get('converge_window')} sound crossings), cap {t_end} s"
            if meta.get("stop_when_converged") else f"fixed {t_end} s")
    crossings_here = (t_end or math.nan) / (R / 6220.0)
    qs = [r["q_erg_per_g"] for r in rows if _finite(r["q_erg_per_g"])]
    q_txt = f"{min(qs):.2g}-{max(qs):.2g}" if qs else "1e5-1e8"
    return [
        ("target radius", "164 m", f"{R:g} m",
         "the material model as written has no size or rate dependence and gravity is off, so the "
         "continuum problem is scale-free: R alone should not move Q*. A size-dependent variant (Grady-Kipp "
         f"flaws) is stronger at {R:g} m than at 164 m: strength-regime Q* ~ R^-(0.3..0.6) gives "
         f"{(164 / R) ** 0.3:.1f}-{(164 / R) ** 0.6:.1f}x the 164 m value"),
        ("resolution", "h 2.54 m, R/h 65, ~7e5 particles", f"dx = h = {h:g} m, R/dx {R / dx:.0f}, {n_txt}",
         "coarser: damage bands and cracks are smeared over more mass; the quickstart's M_lr at 30 ms was 0.73 "
         "at dx 1.5 m and 0.79 at dx 1.0 m (not converged in resolution), i.e. coarse runs come out weaker, "
         "not stronger"),
        ("pebbles", "6.86-32.8 m (0.04-0.2 R, 2.7-12.9 h), alpha 1.95-4",
         f"{peb['r_min']:.3g}-{peb['r_max']:.3g} m ({peb['r_min'] / R:.2f}-{peb['r_max'] / R:.2f} R, "
         f"{peb['r_min'] / dx:.1f}-{peb['r_max'] / dx:.1f} dx), alpha {peb['alpha']:g}, {peb['n']} pebbles "
         "(scaled with R: r_min >= 3 dx, r_max <= R/2)",
         "fewer, relatively larger pebbles: fewer contact surfaces per target radius; touching pebbles weld "
         "in both codes, so the effect on strength should be second order"),
        ("pile void fraction", THESIS["void_fraction_qstar_sets"],
         f"{meta.get('target_void_fraction')} (excise.target_void_fraction)",
         "the thesis finds more void -> smaller M_lr: a larger void fraction here should make the rubble pile "
         "weaker than the thesis's Q* sets, not stronger (set --set excise.target_void_fraction=0.05 to match)"),
        ("projectile", "R_imp 4 m (1.6 h), 5.5 km/s, R_imp/R_tar 0.024",
         f"R_imp {ri:g} m ({ri / dx:.1f} dx), {_g(min(speeds) if speeds else None, '.4g')}-"
         f"{_g(max(speeds) if speeds else None, '.4g')} m/s, R_imp/R_tar {ri / R:.3f}",
         "both projectiles span only ~2 smoothing lengths. Q = 1/2 M_imp v^2 / M_tar is reached here with a "
         f"{(ri / R) / (4 / 164):.1f}x larger relative projectile at ~{5500 / max(meta.get('reference_speed_m_s', 1), 1):.0f}x "
         "lower speed: far below hypervelocity (C1 = 6.2 km/s), lower peak pressure, more momentum per unit "
         "energy. Point-source scaling (Housen & Holsapple 1990) has Q* ~ U^(2-3 mu), mu 0.4-0.55, so at "
         "0.5-1 km/s Q* should come out ~2-5x *lower* than at 5.5 km/s for the same material"),
        ("reference impact (sensitivities)", "R_imp 4 m at 5.5 km/s on 164 m: Q ~ 2.2e6 erg/g",
         f"{meta.get('reference_speed_m_s', math.nan):.4g} m/s (Q target {meta.get('reference_q_erg_per_g', math.nan):.3g} "
         "erg/g on the rubble pile; the realised Q is in the table)", "same Q, lower speed (see projectile)"),
        ("run time", "30 s (~1100 sound crossings R/C1)", f"{conv} (cap = {crossings_here:.0f} crossings)",
         "slow splits can come after a convergence stop (MODEL.md §10: the quickstart split at 0.35 s after "
         "'converging' at 0.09 s): M_lr here is an upper bound of the late-time value, i.e. biased strong"),
        ("self-gravity", "on (k-D tree)", meta.get("gravity", "none"),
         f"negligible in the SPH phase: binding energy (3/5) G M / R ~ {e_bind:.2g} erg/g at {R:g} m "
         f"({e_bind_t:.2g} erg/g at 164 m) against Q = {q_txt} erg/g"),
        ("outcome measure", "M_lr at the end of the SPH run (no re-accumulation)",
         "analysis.m_lr_fraction (fragments of D < 1, link 1.2 dx), no re-accumulation",
         "both are Q*_S in the strict sense; the thesis calls its values Q*_D"),
        ("impact geometry", "(head-on standard impact; location scatter of M_lr <= 4 %)",
         f"angle {meta.get('angle_deg', 0):g} deg, one impact point", "one run per point: +-2 % scatter"),
    ]


def _finite(x: Any) -> bool:
    try:
        return math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def _qstar_cells(e: dict) -> tuple[str, str, str]:
    """(Q*_S erg/g, bracket erg/g, ratio to thesis) cells."""
    if e["bracketed"]:
        c = e["crossings"][0]
        q = f"{e['q_star_erg_per_g']:.3g}" + ("" if e["monotone"] else f" (first of {len(e['crossings'])} crossings: "
                                              + ", ".join(f"{x['q_erg_per_g']:.3g}" for x in e["crossings"]) + ")")
        br = f"[{c['bracket_erg_per_g'][0]:.3g}, {c['bracket_erg_per_g'][1]:.3g}] (M_lr {c['m_lr_fraction_bracket'][0]:.3f} -> {c['m_lr_fraction_bracket'][1]:.3f})"
        ratio = " / ".join(_g(x, ".2f") for x in e["ratio_to_thesis"])
        return q, br, ratio
    if e["bound"] in (">", "<"):
        b = f"{e['bound']} {e['bound_erg_per_g']:.3g}"
        return f"**not bracketed**: {b}", "—", " / ".join(f"{e['bound']} {_g(x, '.2f')}" for x in e["ratio_to_thesis"])
    return "**not bracketed**", "—", "—"


def write_report(results: dict, outdir: Path) -> Path:
    meta = results["meta"]
    rows = results["rows"]
    L: list[str] = ["# Thesis reproduction study (Deller 2015; MODEL.md §10-§11)", ""]
    L.append(f"Generated {time.strftime('%Y-%m-%d %H:%M:%S')} by `benchmarks/thesis_reproduction.py`"
             + (f" (git {meta['git']})" if meta.get("git") else "") + (f"; wall {meta['wall_s']:.0f} s" if "wall_s" in meta else "")
             + ".")
    if meta.get("command"):
        L += ["", "```", meta["command"], "```"]
    L += ["", f"Base file `{meta.get('base_file')}`; solver `{meta.get('solver')}`, gravity `{meta.get('gravity')}`, "
          f"seed {meta.get('seed')}; bulk porosity {meta.get('bulk_porosity')} (monolith-random, rubble), profile "
          f"`{meta.get('profile')}`, lattice {meta.get('lattice')}."
          + (f" Extra overrides (all members): `{json.dumps(meta['extra_overrides'])}`." if meta.get("extra_overrides") else ""),
          "", "## Geometry: compromises against the thesis and their expected effect", "",
          "| | thesis | here | expected effect |", "|---|---|---|---|"]
    L += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in compromises(meta, rows)]
    for name, sim in (meta.get("similarity") or {}).items():
        L += ["", f"Similarity (variant `{name}`): the runs stand for a body of R = {sim['physical_radius_m']:g} m at the "
              f"same particle count. Without gravity the problem is scale-free but for the flaw density, so "
              f"`weibull_k` = {sim['weibull_k_physical']:.3g} m^-3 (the material's) x (R_phys / R)^3 = "
              f"{sim['k_factor']:.4g} -> {sim['weibull_k_run']:.3g} m^-3 in the runs; Q, M_lr and speeds are the "
              f"physical body's, lengths and times scale by R_phys / R."]
    L += ["", "Self-gravity is off by default (`--gravity` turns it on): at this size it is negligible against the "
          "specific energies of interest. Q*_S = Q where M_lr / M_target crosses 0.5, linear interpolation in Q "
          "between the bracketing runs (`rubblebridge.analysis.qstar.q_star`, as `rubblebridge campaign`); a "
          "series that does not cross gives only a bound. Ratios are here / thesis (rubble: against 5.1e6 / 6.1e6)."]
    L += ["", "## Q*_S summary", ""]
    if any(v["series"] for v in results["variants"]):
        L += ["| variant | set | Q*_S (erg/g) | bracket (erg/g) | thesis (erg/g) | ratio | thesis transition | members |",
              "|---|---|---|---|---|---|---|---|"]
    else:
        L += ["Not run (`--only sensitivities`)."]
    for v in results["variants"]:
        for set_name, s in v["series"].items():
            q, br, ratio = _qstar_cells(s["qstar"])
            th = " / ".join(f"{t:.3g}" for t in s["qstar"]["thesis_q_star_erg_per_g"])
            nf = sum(1 for r in s["members"] if r["status"] == "failed")
            L.append(f"| {v['name']} | {set_name} | {q} | {br} | {th} | {ratio} | {s['thesis_transition']} | "
                     f"{len(s['members'])}{f' ({nf} failed)' if nf else ''} |")
    for v in results["variants"]:
        L += ["", f"## Variant `{v['name']}`", "",
              "Overrides: " + (f"`{json.dumps(v['overrides'])}`" if v["overrides"] else "none (the model as configured)")]
        for set_name, s in v["series"].items():
            e = s["qstar"]
            L += ["", f"### {v['name']} / {set_name}", "",
                  "| member | v (m/s) | Q (J/kg) | Q (erg/g) | M_lr / M_target | damaged target mass | t_end (s) | "
                  "stop | status | wall (s) |", "|---|---|---|---|---|---|---|---|---|---|"]
            for r in s["members"]:
                st = r["status"] + (f": {r['error'][:120]}" if r["error"] else "")
                L.append(f"| {r['member']} | {_g(r['speed_m_s'], '.4g')} | {_g(r['q_J_per_kg'], '.4g')} | "
                         f"{_g(r['q_erg_per_g'], '.4g')} | {_g(r['m_lr_fraction'], '.4f')} | "
                         f"{_g(r['damaged_target_mass_fraction'], '.3f')} | {_g(r['t_end_s'], '.3g')} | "
                         f"{r['stop_reason'] or '—'} | {st} | {_g(r['wall_s'], '.1f')} |")
            q, br, ratio = _qstar_cells(e)
            th = " / ".join(f"{t:.3g}" for t in e["thesis_q_star_erg_per_g"])
            if e["bracketed"]:
                L += ["", f"Q*_S = {q} erg/g, bracket {br}; thesis {th} erg/g; ratio {ratio}."]
            else:
                L += ["", f"Q*_S **not bracketed**: {e['reason'] or 'no usable runs'}; thesis {th} erg/g"
                      + (f"; ratio {ratio}." if e["bound"] in (">", "<") else ".")]
            if e["bracketed"] and not e["monotone"]:
                L.append(f"M_lr is not monotone in Q: {len(e['crossings'])} crossings of 0.5.")
    L += ["", "## Sensitivities at the reference impact (rubble pile)", ""]
    y = meta.get("y_i0_Pa") or {}
    if not any(v["sensitivities"] for v in results["variants"]):
        L += ["Not run (`--only sets`)."]
    else:
        L += [f"Reference speed {meta.get('reference_speed_m_s', math.nan):.4g} m/s (aimed at Q = "
              f"{meta.get('reference_q_erg_per_g', math.nan):.3g} erg/g; the thesis's standard impact had M_lr ~ "
              "0.9-0.98). Change = 100 (M_lr - M_lr,base), in points of M_lr / M_target; the thesis gives its changes "
              "in %, which at M_lr ~ 1 are the same to within ~1 point."
              + (" Y_i0 of the base (per variant): " + ", ".join(f"`{k}` {val / 1e6:.4g} MPa" for k, val in y.items())
                 + "." if y else ""),
              "", "| variant | case | Q (erg/g) | M_lr / M_target | change (points) | thesis | same body as base | status |",
              "|---|---|---|---|---|---|---|---|"]
    for v in results["variants"]:
        for c in v["sensitivities"]:
            same = {None: "—", True: "yes", False: "no"}[c["same_body_as_base"]]
            if c["case"] == "solid_outside":
                same = {None: "—", True: "pile yes", False: "pile no"}[c["same_excised_pile_as_base"]]
            st = c["status"] + (f": {c['error'][:120]}" if c["error"] else "")
            L.append(f"| {v['name']} | {c['label']} | {_g(c['q_erg_per_g'], '.4g')} | {_g(c['m_lr_fraction'], '.4f')} | "
                     f"{_g(c['delta_points'], '+.1f')} | {c['thesis']} | {same} | {st} |")
    nf = results.get("n_failed", 0)
    L += ["", "## Notes", "",
          "- M_lr is `analysis.m_lr_fraction` (largest fragment of particles with D < 1 over the target mass) at the "
          "end of the impact stage; Q from the impact stage (`q_J_per_kg`, the lattice-sampled masses).",
          "- `same body as base`: identical excised pile (void fraction) and fill (particle count, profile k): the "
          "material variants change the pebbles stage's inputs (it reads the material), so their body is rebuilt "
          "from the same seed and should be identical.",
          "- Member archives: `<output>/<variant>/<set>/<member>.h5md` (`rubblebridge info`, `rubblebridge analyse`); "
          "`results.csv` holds every member, `results.json` the same plus the Q*_S crossings.",
          f"- Failed members: {nf}." if nf else "- No member failed."]
    p = outdir / "report.md"
    p.write_text("\n".join(L) + "\n")
    return p


def write_csv(results: dict, outdir: Path) -> Path:
    p = outdir / "results.csv"
    with p.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in results["rows"]:
            w.writerow({k: (repr(float(v)) if isinstance(v, float) else v) for k, v in r.items()})
    return p


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (np.floating, np.integer)):
        return _json_safe(obj.item())
    if isinstance(obj, Mapping):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def write_json(results: dict, outdir: Path) -> Path:
    p = outdir / "results.json"
    tmp = p.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_json_safe({"thesis": THESIS, "thesis_q_star_erg_per_g":
                                          {k: list(v[1]) for k, v in SETS.items()}, **results}), indent=1, default=str))
    os.replace(tmp, p)
    return p


def plot(results: dict, outdir: Path) -> Path:
    """M_lr / M_target vs Q (erg/g, log x): one panel per variant, one colour per set, the thesis
    Q*_D values as dashed vertical lines of the set's colour, Q*_S crossings as crosses on 0.5."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    variants = [v for v in results["variants"] if v["series"]] or results["variants"][:1]
    n = max(1, len(variants))
    fig = Figure(figsize=(6.0 * n, 4.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(1, n, i + 1) for i in range(n)]
    colours = {"monolith-solid": "C0", "monolith-random": "C2", "rubble": "C3"}
    for ax, v in zip(axes, variants):
        allq = []
        for set_name, s in v["series"].items():
            c = colours.get(set_name, "k")
            pts = sorted((r["q_erg_per_g"], r["m_lr_fraction"]) for r in s["members"]
                         if _finite(r["q_erg_per_g"]) and _finite(r["m_lr_fraction"]))
            if pts:
                x, y = (np.array(v) for v in zip(*pts))
                allq += list(x)
                ax.plot(x, y, "o", color=c, ms=4, label=set_name)
                if x.size > 1:  # the interpolant Q*_S uses: linear in Q (curved on the log axis)
                    t = np.linspace(0.0, 1.0, 60)
                    ax.plot(np.concatenate([a + t * (b - a) for a, b in zip(x[:-1], x[1:])]),
                            np.concatenate([a + t * (b - a) for a, b in zip(y[:-1], y[1:])]), "-", color=c, lw=1)
            for j, t in enumerate(s["qstar"]["thesis_q_star_erg_per_g"]):
                ax.axvline(t, color=c, ls="--", lw=1, alpha=0.8, label=f"thesis {set_name}" if j == 0 else None)
            for cr in s["qstar"]["crossings"]:
                ax.plot([cr["q_erg_per_g"]], [LEVEL], "x", color=c, ms=9, mew=2)
        ax.axhline(LEVEL, color="0.4", lw=0.8, ls=":")
        qref = [c["q_erg_per_g"] for c in v["sensitivities"] if c["case"] == "base" and _finite(c["q_erg_per_g"])]
        if qref:
            ax.axvline(qref[0], color="0.6", lw=0.8, ls="-.", label="sensitivity reference Q")
        if not allq or min(allq) > 0:
            ax.set_xscale("log")
        ax.set_xlabel("Q (erg/g)")
        ax.set_ylabel("M_lr / M_target")
        ax.set_ylim(0, 1.05)
        ov = json.dumps(v["overrides"]) if v["overrides"] else "as configured"
        ax.set_title(f"{v['name']}: {ov[:70]}", fontsize=9)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="lower left")
    p = outdir / "mlr_vs_q.png"
    fig.savefig(p, dpi=120)
    return p


def write_outputs(results: dict, outdir: str | Path) -> list[Path]:
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    paths = [write_report(results, outdir), write_csv(results, outdir), write_json(results, outdir)]
    try:
        paths.append(plot(results, outdir))
    except Exception as e:  # a figure must never lose the tables
        log.warning("figure failed: %s: %s", type(e).__name__, e)
    return paths


# -- command line ------------------------------------------------------------------------------------
def _floats(text: str) -> list[float]:
    try:
        vals = [float(x) for x in text.replace(" ", "").split(",") if x]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a comma-separated list of numbers") from None
    if not vals or any(not (v > 0 and math.isfinite(v)) for v in vals) or len(set(vals)) != len(vals):
        raise argparse.ArgumentTypeError(f"{text!r}: distinct positive numbers")
    return vals


def _sets(text: str) -> list[str]:
    vals = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in vals if x not in SETS]
    if not vals or bad:
        raise argparse.ArgumentTypeError(f"{text!r}: a comma-separated subset of {', '.join(SETS)}")
    return vals


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--output", default="runs/thesis_reproduction", help="folder of the archives and the report")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                    help="a material variant (repeatable); default one variant 'default' without overrides")
    ap.add_argument("--base", default=str(DEFAULT_BASE), help="base run file (a sphere; default inputs/study_body_30m.toml)")
    ap.add_argument("--radius", type=float, help="target radius (m; default the base's, 30)")
    ap.add_argument("--dx", type=float, help="lattice spacing (m; default the base's, 1.5)")
    ap.add_argument("--impactor-radius", type=float, help="projectile radius (m; default the base's, 3)")
    ap.add_argument("--speeds", type=_floats, default=list(DEFAULT_SPEEDS), help="speed series, m/s (comma list)")
    ap.add_argument("--sets", type=_sets, default=list(SETS), help=f"bodies of the Q*_S series (default {','.join(SETS)})")
    ap.add_argument("--t-end", type=float, help="solver.t_end (s; with the base's stop_when_converged: the cap)")
    ap.add_argument("--gravity", action=argparse.BooleanOptionalAction, default=False,
                    help="self-gravity (the base's [gravity]); default off: negligible at this size")
    ap.add_argument("--solver", default="lammps-rubble", help="solver backend (default lammps-rubble)")
    ap.add_argument("--physical-radius", type=float, default=None,
                    help="radius (m) of the body the run stands for by similarity (e.g. 164, the thesis's): "
                         "Grady-Kipp variants run with weibull_k x (R_phys / R)^3 (see similarity_flaws)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override for every member")
    ap.add_argument("--only", choices=("sets", "sensitivities"), help="run only the Q*_S series or the sensitivities")
    ap.add_argument("--ref-speed", type=float, help="speed of the sensitivities' reference impact (m/s)")
    ap.add_argument("--ref-q", type=float, default=THESIS["q_standard_erg_per_g"],
                    help="else the speed giving this Q on the rubble pile (erg/g; default 2.2e6)")
    ap.add_argument("--processes", type=int, default=1, help="members of a series run at once (campaign pool)")
    ap.add_argument("--member-figures", action="store_true", help="write each member's standard figures")
    ap.add_argument("--debug", action="store_true", help="tracebacks and INFO logging")
    return ap


def _git() -> str:
    try:
        r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return (r.stdout.strip() + ("+dirty" if dirty else "")) if r.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    level = logging.INFO if args.debug else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    for h in logging.getLogger().handlers:  # the campaign logger is lowered to INFO for the progress lines
        h.setLevel(level)
    try:
        if args.processes < 1:
            raise InputError(f"--processes {args.processes}: must be >= 1")
        variants = [parse_variant(v) for v in (args.variant or ["default:"])]
        names = [v.name for v in variants]
        if len(set(names)) != len(names):
            raise InputError(f"--variant: names must be distinct, got {names}")
        results = run_study(args, variants)
    except InputError as e:
        if args.debug:
            raise
        print(f"error: {' '.join(str(e).split())[:300]}", file=sys.stderr)
        return 2
    results["meta"]["command"] = " ".join([Path(sys.argv[0]).name if argv is None else "thesis_reproduction.py",
                                           *(sys.argv[1:] if argv is None else argv)])
    results["meta"]["git"] = _git()
    paths = write_outputs(results, args.output)
    for v in results["variants"]:
        for set_name, s in v["series"].items():
            e = s["qstar"]
            q, br, ratio = _qstar_cells(e)
            if e["bracketed"]:
                print(f"{v['name']}/{set_name}: Q*_S = {q} erg/g, bracket {br}, ratio to thesis {ratio}")
            else:
                print(f"{v['name']}/{set_name}: Q*_S not bracketed: {e['reason'] or 'no usable runs'}")
        for c in v["sensitivities"]:
            print(f"{v['name']}/sensitivity {c['label']}: M_lr = {_g(c['m_lr_fraction'], '.4f')}, "
                  f"change {_g(c['delta_points'], '+.1f')} points (thesis {c['thesis']})")
    for p in paths:
        print(f"wrote {p}")
    return 1 if results.get("n_failed") else 0


if __name__ == "__main__":
    sys.exit(main())
