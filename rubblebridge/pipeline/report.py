"""The report of a study (``rubblebridge report STUDY_DIR``, also written when a study ends):
``report.md`` with the thesis's numbers beside ours, ``members.csv`` and the figures that are
the analogues of the thesis's (PNG + CSV of the plotted values):

- a matrix (Experiment 1): M_lr against void fraction and against contact area, the Pearson
  and Spearman correlations with their p-values, and the void fraction and M_lr per R_max;
- a scatter (Experiment 2): M_lr per impact point, its mean, standard deviation and range per set;
- a series (Experiment 3, a Q*_D search): M_lr against Q per set with Q*_D and its bracket;
- sets alone (Steins): M_lr and the unbound mass per set.

Everything is read from ``study.json`` (the members' numbers, written as they finish).
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..exports.write import write_text
from .thesis import PUBLISHED


def _f(v: Any, fmt: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    return format(v, fmt) if isinstance(v, (int, float)) else str(v)


def _num(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and v is not None else math.nan


def _table(head: list[str], rows: list[list[Any]]) -> list[str]:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(_f(c) for c in r) + " |" for r in rows]
    return out + [""]


def _fig(out: Path, name: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.0))
    return fig, ax, out / f"{name}.png"


def _save(fig, path: Path, header: list[str], rows: list[list[Any]]) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    import matplotlib.pyplot as plt

    plt.close(fig)
    with open(path.with_suffix(".csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return path


def _group_key(row: dict, axes: dict, drop: str) -> str:
    """The set name (and matrix values) of a member, leaving out the axis ``drop``."""
    parts = [row["labels"].get("set", "")] if axes["sets"] else []
    parts += [f"{k.split('.')[-1]}={_f(row['labels'].get(k))}" for k in axes["matrix"] if k != drop]
    return ", ".join(p for p in parts if p) or "all"


def _correlation(x: list[float], y: list[float]) -> tuple[float, float, float, float]:
    """(Pearson r, its p, Spearman rho, its p); NaN with fewer than 3 finite pairs."""
    from scipy import stats

    xy = [(a, b) for a, b in zip(x, y) if math.isfinite(a) and math.isfinite(b)]
    if len(xy) < 3 or len({a for a, _ in xy}) < 2 or len({b for _, b in xy}) < 2:
        return (math.nan,) * 4
    a, b = np.array(xy).T
    p = stats.pearsonr(a, b)
    s = stats.spearmanr(a, b)
    return float(p.statistic), float(p.pvalue), float(s.statistic), float(s.pvalue)


def _matrix_section(rows: list[dict], axes: dict, out: Path, thesis: bool) -> tuple[list[str], list[Path]]:
    ok = [r for r in rows if r["status"] in ("ran", "skipped")]
    m = [_num(r.get("m_lr_fraction")) for r in ok]
    lines = ["## M_lr against void fraction and contact area (thesis Figs 3.9, 3.10)", ""]
    figs = []
    for col, label in (("void_fraction", "void fraction"), ("contact_area_m2", "contact area (m$^2$)")):
        x = [_num(r.get(col)) for r in ok]
        r_, pr, rho, ps = _correlation(x, m)
        lines.append(f"- {label.split(' (')[0]}: Pearson r = {_f(r_, '.3f')} (p = {_f(pr, '.2g')}), Spearman rho = "
                     f"{_f(rho, '.3f')} (p = {_f(ps, '.2g')}), {len(ok)} members")
        fig, ax, path = _fig(out, f"mlr_vs_{col.split('_m2')[0]}")
        rmax = "pebbles.r_max" if "pebbles.r_max" in axes["matrix"] else None
        groups = defaultdict(list)
        for r, xi, mi in zip(ok, x, m):
            groups[_f(r["labels"].get(rmax)) if rmax else "all"].append((xi, mi, r["labels"].get("pebbles.alpha")))
        for (g, pts), mk in zip(sorted(groups.items()), "osD^v"):
            ax.scatter([p[0] for p in pts], [p[1] for p in pts], marker=mk, label=f"R_max = {g} m" if rmax else g)
        ax.set_xlabel(label)
        ax.set_ylabel("M$_{lr}$ / M$_{target}$")
        ax.legend(fontsize=8)
        figs.append(_save(fig, path, [col, "m_lr_fraction", "member"],
                          [[xi, mi, r["name"]] for r, xi, mi in zip(ok, x, m)]))
    lines.append("")
    if "pebbles.r_max" in axes["matrix"]:
        per = defaultdict(list)
        for r in ok:
            per[r["labels"]["pebbles.r_max"]].append((_num(r.get("void_fraction")), _num(r.get("m_lr_fraction"))))
        lines += _table(["R_max (m)", "members", "mean void fraction", "mean M_lr / M_target"],
                        [[k, len(v), float(np.nanmean([a for a, _ in v])), float(np.nanmean([b for _, b in v]))]
                         for k, v in sorted(per.items())])
    if thesis:
        pub = PUBLISHED["exp1"]
        r_void = _correlation([_num(r.get("void_fraction")) for r in ok], m)[0]
        r_cont = _correlation([_num(r.get("contact_area_m2")) for r in ok], m)[0]
        lo, hi = (float(np.nanmin(m)), float(np.nanmax(m))) if ok else (math.nan, math.nan)
        lines += ["### Beside the thesis", ""]
        lines += _table(["quantity", "here", "thesis"],
                        [["M_lr / M_target range", f"{_f(lo, '.3f')} - {_f(hi, '.3f')}", pub["m_lr_range"][1]],
                         ["M_lr vs void fraction (Pearson r)", _f(r_void, ".3f"), pub["void_correlation"][1]],
                         ["M_lr vs contact area (Pearson r)", _f(r_cont, ".3f"), pub["contact_correlation"][1]],
                         ["R_max effect on void", "see the table above", pub["r_max_void"][1]],
                         ["R_min effect", "see members.csv", pub["r_min_random"][1]]])
    return lines, figs


def _scatter_section(rows: list[dict], axes: dict, out: Path, thesis: bool) -> tuple[list[str], list[Path]]:
    groups = defaultdict(list)
    for r in rows:
        if r["status"] in ("ran", "skipped"):
            groups[_group_key(r, axes, "")].append(r)
    lines = ["## M_lr against the impact point (thesis Fig 3.7)", ""]
    table = []
    fig, ax, path = _fig(out, "mlr_scatter")
    csv_rows = []
    for g, rs in sorted(groups.items()):
        m = np.array([_num(r.get("m_lr_fraction")) for r in rs])
        pts = [r["labels"].get("point") for r in rs]
        ax.plot(pts, m, "o-", label=g)
        csv_rows += [[g, p, mi, r["name"]] for p, mi, r in zip(pts, m, rs)]
        sd = float(np.nanstd(m, ddof=1)) if len(m) > 1 else math.nan
        table.append([g, len(m), float(np.nanmean(m)), sd, float(np.nanmax(m) - np.nanmin(m))])
    ax.set_xlabel("impact point")
    ax.set_ylabel("M$_{lr}$ / M$_{target}$")
    ax.legend(fontsize=8)
    figs = [_save(fig, path, ["group", "point", "m_lr_fraction", "member"], csv_rows)]
    lines += _table(["set", "points", "mean M_lr", "sd", "range (max - min)"], table)
    if thesis:
        pub = PUBLISHED["exp2"]
        lines += ["### Beside the thesis", ""]
        lines += _table(["set", "sd here", "range here", "thesis"],
                        [[t[0], t[3], t[4], f"{pub['scatter_range'][1]}; {pub['scatter_sd'][1]}"] for t in table])
    return lines, figs


def _series_section(rows: list[dict], axes: dict, out: Path, level: float, thesis: bool
                    ) -> tuple[list[str], list[Path]]:
    from ..analysis.qstar import q_star

    vary = axes["series"]["vary"]
    groups = defaultdict(list)
    for r in rows:
        groups[_group_key(r, axes, vary)].append(r)
    lines = ["## M_lr against Q, Q*_D (thesis Fig 3.8)", ""]
    fig, ax, path = _fig(out, "mlr_vs_q")
    table, csv_rows = [], []
    pub = PUBLISHED["exp3"]
    for g, rs in sorted(groups.items()):
        rs = [r for r in rs if r["status"] in ("ran", "skipped")]
        q = [_num(r.get("q_J_per_kg")) for r in rs]
        m = [_num(r.get("m_lr_fraction")) for r in rs]
        qs = q_star(q, m, level)
        order = np.argsort(q)
        ax.semilogx(np.array(q)[order] * 1e4, np.array(m)[order], "o-", label=g)
        csv_rows += [[g, qi, qi * 1e4, mi, r["name"]] for qi, mi, r in zip(q, m, rs)]
        key = f"qstar_{g.split(',')[0]}"
        table.append([g, len(rs), qs.q_star_J_per_kg * 1e4 if qs.q_star_J_per_kg is not None else None,
                      f"[{_f(_num(qs.q_lo_J_per_kg) * 1e4)}, {_f(_num(qs.q_hi_J_per_kg) * 1e4)}]",
                      qs.reason or "", (pub[key][0] if thesis and key in pub else None)])
    ax.axhline(level, color="0.5", lw=0.8, ls="--")
    ax.set_xlabel("Q (erg/g)")
    ax.set_ylabel("M$_{lr}$ / M$_{target}$")
    ax.legend(fontsize=8)
    figs = [_save(fig, path, ["group", "q_J_per_kg", "q_erg_per_g", "m_lr_fraction", "member"], csv_rows)]
    lines += _table(["set", "members", "Q*_D here (erg/g)", "bracket (erg/g)", "note", "thesis Q*_D (erg/g)"], table)
    if thesis:
        lines += [f"- thesis: {v[1]}: {_f(v[0])} erg/g" for k, v in pub.items() if k.startswith("jutzi")] + [""]
    return lines, figs


def _sets_section(rows: list[dict], thesis: str) -> list[str]:
    lines = ["## Outcome per member", ""]
    done = [r for r in rows if r["status"] in ("ran", "skipped")]
    lines += _table(["member", "Q (erg/g)", "M_lr / M_target", "unbound mass fraction", "void fraction",
                     "stopped", "at t (s)"],
                    [[r["name"], _num(r.get("q_erg_per_g")), _num(r.get("m_lr_fraction")),
                      _num(r.get("unbound_mass_fraction")), _num(r.get("void_fraction")), r.get("stop_reason") or "—",
                      _num(r.get("t_end_s"))] for r in done])
    capped = [r for r in done if r.get("stop_reason") not in ("converged", None)]
    if capped:
        lines += [f"{len(capped)} of {len(done)} members reached their end time before the stop rule saw a "
                  "converged outcome: their M_lr is the value at that time, an upper bound if damage still grows.",
                  ""]
    if thesis == "steins":
        lines += ["### Beside the thesis", ""] + [f"- {v[1]}" for v in PUBLISHED["steins"].values()] + [""]
    return lines


def write_report(study_dir: str | Path) -> Path:
    """Write ``report.md``, ``members.csv`` and the figures into ``STUDY_DIR/report``; returns report.md."""
    d = Path(study_dir)
    src = d / "study.json"
    if not src.is_file():
        raise InputError(f"{d}: no study.json (a study folder is written by 'rubblebridge study')")
    try:
        doc = json.loads(src.read_text())
        axes, rows = doc["study"], doc["members"]
    except (ValueError, KeyError, TypeError) as e:
        raise InputError(f"{src}: not a study summary ({type(e).__name__}: {e})") from None
    out = d / "report"
    out.mkdir(exist_ok=True)
    thesis = axes.get("thesis") or ""
    failed = [r for r in rows if r["status"] == "failed"]
    pending = [r for r in rows if r["status"] == "pending"]
    lines = [f"# Study {axes['name']}" + (f" ({axes['size']})" if axes.get("size") else ""), "",
             f"{len(rows)} members; {len(rows) - len(failed) - len(pending)} complete, {len(failed)} failed, "
             f"{len(pending)} pending; M_lr from `{axes.get('last_stage', 'analysis')}.m_lr_fraction`; "
             f"{axes.get('threads', 1)} thread(s) and {axes.get('ranks', 1)} rank(s) per member.", ""]
    figs: list[Path] = []
    if axes.get("matrix") and not axes.get("series"):
        sec, f = _matrix_section(rows, axes, out, thesis == "exp1")
        lines += sec
        figs += f
    if axes.get("scatter"):
        sec, f = _scatter_section(rows, axes, out, thesis == "exp2")
        lines += sec
        figs += f
    if axes.get("series"):
        sec, f = _series_section(rows, axes, out, float(axes.get("level", 0.5)), thesis == "exp3")
        lines += sec
        figs += f
    lines += _sets_section(rows, thesis)
    for r in failed:
        lines.append(f"- FAILED {r['name']}: {r['error']}")
    lines += [""] + [f"![{p.stem}]({p.name})" for p in figs]
    cols = ["name", "status"] + sorted({k for r in rows for k in r.get("labels", {})}) + \
        [k for k in ("m_lr_fraction", "q_J_per_kg", "q_erg_per_g", "void_fraction", "contact_area_m2", "n_contacts",
                     "radius_scale", "bulk_porosity", "n_pebbles", "n_particles", "unbound_mass_fraction",
                     "n_fragments", "t_end_s", "stop_reason", "impact_wall_s", "worker", "error")]
    with open(out / "members.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([r.get("labels", {}).get(c, r.get(c, "")) if c not in r else r.get(c) for c in cols])
    return write_text(out / "report.md", "\n".join(lines) + "\n")
