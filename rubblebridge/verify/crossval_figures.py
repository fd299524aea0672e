"""crossval's PNG figures: wave profiles, Hugoniot points, yield curves, damage histories
and the impact maps; see :mod:`rubblebridge.verify.crossval`."""

from __future__ import annotations

import logging
from functools import partial
from pathlib import Path

import numpy as np

log = logging.getLogger("rubblebridge.verify.crossval")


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


def _artifacts(results: dict, eng: str, prob: str) -> dict:
    """The artifacts of ``eng``'s run of ``prob``; {} when it was not run or a record was skipped."""
    for en in results[eng]:
        if en["problem"] == prob and not any(r.skipped for r in en["records"]):
            return en["artifacts"]
    return {}


def _draw_waves(results: dict, colours: dict, plt):
    """Pulse centroids of the elastic-wave problems against c_L; the planar-shock profiles."""
    engines = list(results)
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    for k, prob in enumerate(("elastic_wave", "elastic_wave_h_dx")):
        for e in engines:
            a = _artifacts(results, e, prob)
            if a.get("t_s") is not None and len(a["t_s"]):
                ax[k].plot(a["t_s"] * 1e3, a["x_m"], "o-", color=colours[e], label=e)
                c = a["c_expected"]  # noqa: F841 (unused, but a missing c_expected fails the figure)
        ax[k].set(title=f"{prob}: pulse centroid", xlabel="t (ms)", ylabel="distance (m)")
        lim = ax[k].get_xlim()
        try:
            tt = np.linspace(max(lim[0], 0), lim[1], 10) / 1e3
            x_ref = [a for e in engines for a in [_artifacts(results, e, prob)]
                     if a.get("t_s") is not None and len(a["t_s"])]
            if x_ref:
                r0 = x_ref[0]
                off = float(np.mean(r0["x_m"] - r0["c_expected"] * r0["t_s"]))
                ax[k].plot(tt * 1e3, off + r0["c_expected"] * tt, "k--", label="c_L analytic")
        except Exception:  # pragma: no cover
            pass
        _legend(ax[k], 7)
    for e in engines:
        for prob, ls in (("planar_shock_1kms", "-"), ("planar_shock_2kms", "--"), ("planar_shock_5kms", ":")):
            a = _artifacts(results, e, prob)
            if a.get("profile_x_m") is not None:
                ax[2].plot(a["profile_x_m"], a["profile_v_m_s"], ls, color=colours[e], label=f"{e} {prob[-5:]}")
    ax[2].set(title="shock profiles (final snapshot)", xlabel="x (m)", ylabel="v_x (m/s)")
    _legend(ax[2], 6)
    return fig


def _draw_hugoniot(results: dict, colours: dict, plt):
    """Planar-shock (up, Us) and (up, p) points against olivine's linear Us-up Hugoniot."""
    from ..model import OLIVINE
    from ..physics import hugoniot

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    up = np.linspace(0, 5500, 50)
    ax[0].plot(up, hugoniot.shock_speed(up, OLIVINE), "k-", label="Us = C1 + S1 up")
    ax[1].plot(up, hugoniot.shock_pressure(up, OLIVINE) / 1e9, "k-", label="rho0 Us up")
    for e in results:
        for prob in ("planar_shock_1kms", "planar_shock_2kms", "planar_shock_5kms"):
            a = _artifacts(results, e, prob)
            if "up" in a:
                ax[0].plot(a["up"], a["us"], "o", color=colours[e], label=e if prob.endswith("1kms") else None)
                ax[1].plot(a["up"], a["p"] / 1e9, "o", color=colours[e], label=e if prob.endswith("1kms") else None)
    ax[0].set(xlabel="up (m/s)", ylabel="Us (m/s)", title="Hugoniot: shock speed")
    ax[1].set(xlabel="up (m/s)", ylabel="p (GPa)", title="Hugoniot: pressure")
    for a_ in ax:
        _legend(a_, 7)
    return fig


def _draw_yield(results: dict, colours: dict, plt):
    """Uniaxial (p, sigma_eq) paths, intact and damaged, against the Collins yield curve."""
    from ..model import OLIVINE
    from ..physics import strength as stren

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    p = np.linspace(0, 4e9, 100)
    intact = OLIVINE
    for k, (prob, d) in enumerate((("collins_intact_uniaxial", 0.0), ("collins_damaged_uniaxial", 1.0))):
        ax[k].plot(p / 1e9, stren.collins_yield(p, np.full_like(p, d), intact) / 1e6, "k-", label="Collins Y(p)")
        for e in results:
            a = _artifacts(results, e, prob)
            if "p_Pa" in a:
                ax[k].plot(a["p_Pa"] / 1e9, a["sigma_eq_Pa"] / 1e6, "o", ms=3, color=colours[e],
                           label=f"{e} ({a.get('stress_source')})")
        ax[k].set(title=prob, xlabel="p (GPa)", ylabel="sigma_eq (MPa)")
        _legend(ax[k], 7)
    return fig


def _draw_damage(results: dict, colours: dict, plt):
    """Damage and plastic strain histories of ivanov_damage_uniaxial."""
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for e in results:
        a = _artifacts(results, e, "ivanov_damage_uniaxial")
        if "D" in a:
            ax[0].plot(a["t_s"] * 1e3, a["D"], "-", color=colours[e], label=f"{e} D")
            ax[0].plot(a["t_s"] * 1e3, a["D_expected"], "--", color=colours[e], label=f"{e} Ivanov from eps_p, p")
            ax[1].plot(a["t_s"] * 1e3, a["eps_p"], "-", color=colours[e], label=e)
    ax[0].set(title="ivanov_damage_uniaxial: D(t)", xlabel="t (ms)", ylabel="D")
    ax[1].set(title="plastic strain", xlabel="t (ms)", ylabel="eps_p")
    for a_ in ax:
        _legend(a_, 7)
    return fig


def _draw_impact(impacts: dict, colours: dict, plt):
    """Per engine (the keys of ``colours``) the damage and pressure maps of the small impact; ejecta
    speeds and final energies."""
    ok = [e for e in colours if "map" in impacts.get(e, {})]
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


def write_figures(results: dict, impacts: dict, out: Path) -> list[str]:
    """Write the PNG figures into ``out``; the names of those made (a failing figure is logged, not raised)."""
    colours = {e: f"C{k}" for k, e in enumerate(results)}
    made = []
    for name, draw, data in (("waves.png", _draw_waves, results), ("hugoniot.png", _draw_hugoniot, results),
                             ("yield.png", _draw_yield, results), ("damage.png", _draw_damage, results),
                             ("impact.png", _draw_impact, impacts)):
        try:
            f = _fig(out, name, partial(draw, data, colours))
            if f:
                made.append(f)
        except Exception:  # a figure must not end the report
            log.exception("crossval figure %s failed", name)
    return made
