"""Standard figures: PNG plus the plotted data as CSV, side by side.

The folder is named after the archive: ``RUN.h5`` -> ``RUN_figures/``
(:func:`figures_dir`). Figures use matplotlib's Agg canvas directly (no
pyplot state), so they work headless and in worker processes.

* ``fragment_cdf``: N(>=m) of fragments (largest remnant excluded) with Poisson
  error bars and the fitted model itself (:func:`.distribution.model_n_ge`, the
  truncated power law over the fit range; its values at the data are in the CSV);
* ``speed_distribution``: mass per relative-speed bin, bound vs unbound (per
  fragment); per-particle speed vs initial distance from the impact point with
  the local escape speed (diagnostic); each fragment's speed relative to the
  bound aggregate vs its initial distance from the impact point, bound / unbound,
  with its mutual escape speed;
* ``slice_displacement`` / ``slice_damage`` / ``slice_pebble``: a slab through
  the impact point (final positions) coloured by displacement, damage, pebble id;
* ``mlr_vs_q`` (campaigns): M_lr / M_target vs Q with Q*_D and its bracket.
"""

from __future__ import annotations

import csv
import logging
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..model import Body, Snapshot
from .displacement import slice_mask
from .distribution import model_n_ge
from .qstar import QSTAR_NOTE, QStar

log = logging.getLogger("rubblebridge.analysis.figures")

_AXES = {"x": 0, "y": 1, "z": 2}


def figures_dir(archive: str | Path) -> Path:
    """``RUN.h5`` -> ``RUN_figures`` next to it."""
    p = Path(archive)
    return p.with_name(p.stem + "_figures")


def write_csv(path: Path, columns: Mapping[str, Sequence], header: Sequence[str] = ()) -> Path:
    """Columns of equal length to CSV; ``header`` lines are written first as '# ...' comments."""
    path = Path(path)
    names = list(columns)
    cols = [np.asarray(columns[k]) for k in names]
    n = len(cols[0]) if cols else 0
    with path.open("w", newline="") as fh:
        for line in header:
            fh.write(f"# {line}\n")
        w = csv.writer(fh)
        w.writerow(names)
        for i in range(n):
            w.writerow([_fmt(c[i]) for c in cols])
    return path


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (np.integer, np.bool_)):
        return str(v.item())
    return str(v)


def _figure(ncols: int = 1, size=(6.0, 4.5)):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size[0] * ncols, size[1]), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=120)
    return path


# --------------------------------------------------------------------------- single run


def cdf_model_columns(result) -> dict[str, np.ndarray]:
    """The fragment-CDF figure's data: mass_kg, n_greater_equal, poisson_err (sqrt N), in_fit (1/0),
    model_n_greater_equal (the fitted model at each mass; NaN outside the fit range or unfitted)."""
    c = result.curves["fragment_cdf"]
    s = result.slope
    m, N = c["mass_kg"], c["n_greater_equal"]
    in_fit = (m >= s.m_lo_kg * (1 - 1e-9)) & (m <= s.m_hi_kg * (1 + 1e-9))
    model = np.full(m.shape, np.nan)
    if math.isfinite(s.slope):
        model[in_fit] = model_n_ge(s, m[in_fit])
    return {"mass_kg": m, "n_greater_equal": N, "poisson_err": np.sqrt(N), "in_fit": in_fit.astype(int),
            "model_n_greater_equal": model}


def plot_fragment_cdf(result, outdir: Path) -> list[Path]:
    s = result.slope
    cols = cdf_model_columns(result)
    m, N, fit = cols["mass_kg"], cols["n_greater_equal"], cols["in_fit"].astype(bool)
    summ = result.summary
    fig = _figure()
    ax = fig.add_subplot()
    if m.size:
        ax.errorbar(m[fit], N[fit], yerr=np.sqrt(N[fit]), fmt="o", ms=3, lw=0.6, color="C0",
                    label=f"fragments in the fit ({s.n})")
        ax.errorbar(m[~fit], N[~fit], yerr=np.sqrt(N[~fit]), fmt="o", ms=3, lw=0.6, color="0.6", mfc="none",
                    label=f"not fitted (< {summ.get('fragment_fit_min_particles', '?')} particles: "
                          f"{summ.get('n_fragments_below_fit', '?')})")
        ax.set_xscale("log")
        ax.set_yscale("log")
    if math.isfinite(s.slope):
        lo = s.a_kg + (0.5 * s.quantum_kg if math.isfinite(s.quantum_kg) else 0.0)
        hi = min(s.c_kg - (0.5 * s.quantum_kg if math.isfinite(s.quantum_kg) else 0.0), s.m_hi_kg)
        mm = np.geomspace(max(lo, s.m_lo_kg), hi, 200)
        ax.plot(mm, model_n_ge(s, mm), "-", color="C1",
                label=f"fitted model: slope {s.slope:.3f} ± {s.slope_err:.3f} (stat.), "
                      f"estimator spread {s.slope_spread:.3f}")
    else:
        ax.text(0.05, 0.05, "no slope fit: " + s.reason, transform=ax.transAxes, fontsize=7, wrap=True)
    ax.set_xlabel("fragment mass m (kg)")
    ax.set_ylabel("N(≥ m)")
    ax.set_title(f"M_lr/M_target = {summ['m_lr_fraction']:.4f}, link {summ.get('link_length_factor', 1):.3g} dx",
                 fontsize=9)
    if m.size:
        ax.legend(fontsize=7)
    out = [_save(fig, outdir / "fragment_cdf.png")]
    out.append(write_csv(outdir / "fragment_cdf.csv", cols,
                         [f"fragment_slope = {s.slope!r} +- {s.slope_err!r} (N(>=m) ~ m^slope, truncated MLE; "
                          f"statistical 1 sigma)",
                          f"estimators: lsq line {s.slope_lsq!r}, lsq model {s.slope_lsq_model!r}, "
                          f"spread {s.slope_spread!r}",
                          f"fit range {s.m_lo_kg!r} .. {s.m_hi_kg!r} kg, n = {s.n}, above it {s.n_above}; "
                          f"truncation [{s.a_kg!r}, {s.c_kg!r}] kg, particle mass {s.quantum_kg!r} kg",
                          s.reason or "fit ok"]))
    out.append(write_csv(outdir / "fragments.csv", result.fragments.columns()))
    return out


def plot_speed_distribution(result, outdir: Path) -> list[Path]:
    if "speed_hist" not in result.curves:
        return []
    hst, svd = result.curves["speed_hist"], result.curves["speed_vs_distance"]
    fsp = result.curves.get("fragment_speeds")
    fig = _figure(3)
    ax1, ax2, ax3 = fig.subplots(1, 3)
    ctr = 0.5 * (hst["speed_lo_m_s"] + hst["speed_hi_m_s"])
    width = hst["speed_hi_m_s"] - hst["speed_lo_m_s"]
    ax1.bar(ctr, hst["bound_mass_kg"], width=width, alpha=0.6, label="bound (per fragment)")
    ax1.bar(ctr, hst["unbound_mass_kg"], width=width, alpha=0.6, label="unbound (per fragment)")
    if (hst["bound_mass_kg"] > 0).any() or (hst["unbound_mass_kg"] > 0).any():
        ax1.set_yscale("log")
    ax1.set_xlabel("particle speed relative to the largest remnant (m/s)")
    ax1.set_ylabel("mass per bin (kg)")
    ax1.set_title(f"unbound mass fraction {result.summary['unbound_mass_fraction']:.4g} (per fragment)", fontsize=9)
    ax1.legend(fontsize=8)
    r = 0.5 * (svd["distance_lo_m"] + svd["distance_hi_m"])
    has = svd["n_particles"] > 0
    ax2.plot(r[has], svd["mean_speed_m_s"][has], "o-", ms=3, label="mass-weighted mean speed")
    ax2.plot(r[has], svd["max_speed_m_s"][has], "^-", ms=3, label="max speed")
    if "mean_escape_speed_m_s" in svd:
        ax2.plot(r[has], svd["mean_escape_speed_m_s"][has], "--", label="local escape speed (per particle)")
    ax2.set_xlabel("initial distance from the impact point (m)")
    ax2.set_ylabel("particle speed (m/s)")
    if (svd["max_speed_m_s"][has] > 0).any():
        ax2.set_yscale("log")
    ax2.legend(fontsize=8)
    out = []
    if fsp is not None and fsp["mass_kg"].size > 1:
        b = fsp["bound"][1:] > 0.5
        r0, sp, ve, mk = (fsp[k][1:] for k in ("initial_distance_from_impact_m", "speed_rel_m_s",
                                                "escape_speed_m_s", "mass_kg"))
        size = 4 + 40 * (mk / mk.max()) ** 0.5
        ax3.scatter(r0[b], sp[b], s=size[b], c="C0", label="bound", linewidths=0)
        ax3.scatter(r0[~b], sp[~b], s=size[~b], c="C1", label="unbound", alpha=0.5, linewidths=0)
        ax3.scatter(r0, ve, s=2, c="k", marker="_", label="mutual escape speed")
        if (sp > 0).any():
            ax3.set_yscale("log")
        ax3.legend(fontsize=8)
        out.append(write_csv(outdir / "fragment_speeds.csv", fsp))
    ax3.set_xlabel("fragment's initial distance from the impact point (m)")
    ax3.set_ylabel("speed relative to the bound aggregate (m/s)")
    ax3.set_title("fragments and free particles (largest remnant excluded)", fontsize=9)
    return [_save(fig, outdir / "speed_distribution.png"), write_csv(outdir / "speed_histogram.csv", hst),
            write_csv(outdir / "speed_vs_distance.csv", svd)] + out


def plot_slices(result, initial: Body, final: Snapshot, outdir: Path) -> list[Path]:
    opts = result.options
    axis = _AXES[opts.slice_axis if opts else "y"]
    hw = (opts.slice_half_width if opts else 1.0) * float(np.median(initial.h))
    alive = ~(final.eroded if final.eroded is not None else np.zeros(initial.n, bool))
    sel = alive & slice_mask(final.position, result.impact_point_m, axis, hw)
    a, b = [k for k in range(3) if k != axis]
    xa, xb = final.position[sel, a], final.position[sel, b]
    disp = result.particles["displacement_m"][sel]
    dmg = final.damage[sel]
    peb = initial.pebble_id[sel]
    names = "xyz"
    out = []
    for key, val, cmap, label in (("displacement", disp, "viridis", "displacement (m)"),
                                  ("damage", dmg, "magma", "damage D"),
                                  ("pebble", peb, "tab20", "pebble id mod 20 (grey: none)")):
        fig = _figure(1, (6.0, 5.5))
        ax = fig.add_subplot()
        ms = max(0.5, min(20.0, 2e4 / max(sel.sum(), 1)))
        if key == "pebble":  # 20 discrete colours cycling over the ids; grey = in no pebble
            vals = np.where(val < 0, np.nan, val % 20)
            sc = ax.scatter(xa, xb, c=vals, s=ms, cmap=cmap, vmin=-0.5, vmax=19.5, linewidths=0)
        else:
            sc = ax.scatter(xa, xb, c=val, s=ms, cmap=cmap, linewidths=0)
        if key == "pebble":
            ax.scatter(xa[val < 0], xb[val < 0], c="0.6", s=ms, linewidths=0)
        fig.colorbar(sc, ax=ax, label=label)
        ax.plot(result.impact_point_m[a], result.impact_point_m[b], "r+", ms=12)
        ax.set_aspect("equal")
        ax.set_xlabel(f"{names[a]} (m)")
        ax.set_ylabel(f"{names[b]} (m)")
        ax.set_title(f"slice |{names[axis]} - {result.impact_point_m[axis]:.3g}| <= {hw:.3g} m, "
                     f"t = {final.time:.3g} s", fontsize=9)
        out.append(_save(fig, outdir / f"slice_{key}.png"))
    out.append(write_csv(outdir / "slice.csv", {f"{names[a]}_m": xa, f"{names[b]}_m": xb, "displacement_m": disp,
                                                "damage": dmg, "pebble_id": peb,
                                                "fragment_id": result.particles["fragment_id"][sel],
                                                "band_id": result.particles["band_id"][sel]}))
    return out


def write_figures(result, initial: Body, final: Snapshot, outdir: str | Path) -> list[Path]:
    """All single-run figures and their CSVs into ``outdir`` (created); returns the paths."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    paths = plot_fragment_cdf(result, outdir)
    paths += plot_speed_distribution(result, outdir)
    paths += plot_slices(result, initial, final, outdir)
    log.info("wrote %d figure files to %s", len(paths), outdir)
    return paths


# --------------------------------------------------------------------------- campaign


def plot_mlr_vs_q(q_J_per_kg: Sequence[float], m_lr_fraction: Sequence[float], qs: QStar, outdir: str | Path,
                  name: str = "mlr_vs_q", labels: Sequence[str] | None = None) -> list[Path]:
    """M_lr / M_target vs Q (erg/g, log axis) with every Q*_D crossing and its bracket marked."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    q = np.asarray(q_J_per_kg, float)
    f = np.asarray(m_lr_fraction, float)
    order = np.argsort(q, kind="stable")
    fig = _figure()
    ax = fig.add_subplot()
    qo, fo = q[order], f[order]
    ax.plot(qo * 1e4, fo, "o", color="C0", label="runs")
    if qo.size > 1:  # the linear interpolant in Q (curved on a log axis), as used for Q*_D
        t = np.linspace(0.0, 1.0, 50)
        xs = np.concatenate([a + t * (b - a) for a, b in zip(qo[:-1], qo[1:])])
        ys = np.concatenate([a + t * (b - a) for a, b in zip(fo[:-1], fo[1:])])
        ax.plot(xs * 1e4, ys, "-", color="C0", lw=1)
    ax.axhline(qs.level, color="0.5", lw=0.8, ls=":")
    for i, c in enumerate(qs.crossings):
        ax.axvspan(c.q_lo_J_per_kg * 1e4, c.q_hi_J_per_kg * 1e4, color="C1", alpha=0.15,
                   label="bracket" if i == 0 else None)
        ax.axvline(c.q_J_per_kg * 1e4, color="C1", ls="--",
                   label=f"Q* = {c.q_erg_per_g:.3g} erg/g" if i < 3 else None)
    if np.all(q > 0):
        ax.set_xscale("log")
    ax.set_xlabel("Q (erg/g)")
    ax.set_ylabel("M_lr / M_target")
    ax.set_ylim(0, 1.05)
    kind = getattr(qs, "kind", "Q*_S")
    ax.set_title(("Q*_D (after re-accumulation)" if kind == "Q*_D" else "Q*_D (no re-accumulation: strictly Q*_S)")
                 if qs.crossings else
                 "no crossing: " + qs.reason[:60], fontsize=9)
    ax.legend(fontsize=8)
    cols = {"q_J_per_kg": q[order], "q_erg_per_g": q[order] * 1e4, "m_lr_fraction": f[order]}
    if labels is not None:
        cols = {"member": np.asarray(labels, object)[order], **cols}
    header = [getattr(qs, "note", QSTAR_NOTE)]
    for c in qs.crossings:
        header.append(f"crossing: Q* = {c.q_J_per_kg!r} J/kg ({c.q_erg_per_g:.6g} erg/g), bracket "
                      f"[{c.q_lo_J_per_kg!r}, {c.q_hi_J_per_kg!r}] J/kg")
    if qs.reason:
        header.append(qs.reason)
    return [_save(fig, outdir / f"{name}.png"), write_csv(outdir / f"{name}.csv", cols, header)]
