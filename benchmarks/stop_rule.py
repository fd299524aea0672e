"""The impact stop rule against the outcome it claims (MODEL.md §10 "When to analyse").

Runs a run file's impact with the stop rule off, to ``--factor`` (default 5) times the time at
which the rule (``rubblebridge.analysis.converge``, with the run file's ``solver.converge_*``
options) would have stopped it, or to ``--t-max`` (default 20 x the run file's t_end), at the
run file's snapshot interval (``--dt-snap`` to change it). The rule watches the run while it
goes, as it would in a run, and then is replayed offline on the recorded snapshots, together
with the rule as it was before (``LEGACY``: outcome unchanged over converge_window crossings)
and any ``--variant``. For each rule it prints where it stops, M_lr there and at factor x that
time (the nearest snapshot), and their relative difference; it writes a CSV of every snapshot
(t, damaged fraction, M_lr, resolved fragments, the remnant's internal speed, and per rule the
window, the damage growth, the gap the internal speed would open by the horizon, the criteria
that failed) and a PNG of M_lr(t) with the stops marked.

The measure is the monitor's own: the same fragment linking (link factor 1.2 lattice spacings,
bridging bonds), damaged = D >= 1 or eroded, fragments of >= 10 particles.

    python benchmarks/stop_rule.py inputs/quickstart.toml [--set KEY=VALUE ...] [--factor 5]
        [--t-max S] [--dt-snap S] [--out DIR] [--replay] [--variant NAME:KEY=VALUE,KEY=VALUE]

``--replay`` reads the archive of an earlier call (same run file, --set and --out) instead of
running; ``--variant`` keys are ConvergenceMonitor fields (window_fraction, damage_tol, neck_tol,
damage_step, horizon, tol, window_crossings; ``none`` switches a criterion off).

The measured table (six runs of 15-20 m targets: where each rule stops, M_lr there and at 5 x)
is in the module docstring of rubblebridge.analysis.converge. Run on the quickstart, raise the
cap and coarsen the snapshots (its split comes at 0.35 s; 23,500 particles take ~2.7 MB a
snapshot): ``--t-max 3 --dt-snap 0.01`` (~20 s of wall time per 10 ms on one thread).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import logging
import math
import sys
from pathlib import Path

import numpy as np

from rubblebridge.pipeline import impact as impact_stage
from rubblebridge.analysis.converge import LEGACY, ConvergenceMonitor, crossing_time
from rubblebridge.run import Run
from rubblebridge.runfile import parse_override

log = logging.getLogger("stop_rule")


class Recorder:
    """The run's own monitor, watched: never stops the run before ``factor`` x the time at
    which the monitor first said converged."""

    def __init__(self, monitor: ConvergenceMonitor, factor: float):
        self.monitor, self.factor = monitor, factor
        self.t_stop: float | None = None
        self.history = monitor.history

    def reset(self) -> None:
        self.monitor.reset()
        self.t_stop = None

    def __call__(self, snap):
        why = self.monitor(snap)
        if snap is None:
            return None
        t = float(snap.time)
        if why is not None and self.t_stop is None:
            self.t_stop = t
            log.info("stop rule: would stop at t = %.4g s; running on to %.4g s", t, self.factor * t)
        if self.t_stop is not None and t >= self.factor * self.t_stop * (1 - 1e-9):
            return "converged"
        return None

    def summary(self) -> dict:
        out = self.monitor.summary()
        if self.t_stop is not None:
            out["stop_rule_would_stop_s"] = self.t_stop
        return out


def rule_kwargs(opts) -> dict:
    """The monitor's criteria from SolverOptions, as impact_stage.convergence_monitor builds them."""
    return dict(window_crossings=opts.converge_window, tol=opts.converge_tol,
                damage_step=opts.converge_damage_step,
                damage_tol=opts.converge_damage_tol if opts.converge_damage_tol > 0 else None,
                window_fraction=opts.converge_window_fraction,
                horizon=opts.converge_horizon if opts.converge_horizon > 1 else None,
                neck_tol=opts.converge_neck_tol if opts.converge_neck_tol > 0 else None)


def parse_variant(text: str, base: dict) -> tuple[str, dict]:
    name, _, body = text.partition(":")
    kw = dict(base)
    for item in filter(None, body.split(",")):
        k, _, v = item.partition("=")
        v = v.strip()
        kw[k.strip()] = None if v.lower() == "none" else v if k.strip() in ("speed_measure", "speed_stat") else float(v)
    return name, kw


def replay(setup, snaps, rules: dict[str, dict]) -> dict[str, dict]:
    """Each rule fed the snapshots in order: its first stop and its per-snapshot checks."""
    out = {}
    for name, kw in rules.items():
        kw = dict(kw)
        mon = ConvergenceMonitor.for_setup(setup, kw.pop("window_crossings"), kw.pop("tol"), **kw)
        checks, stop = [], None
        for s in snaps:
            why = mon(s)
            checks.append(dict(mon.last_check))
            if why is not None and stop is None:
                stop = (len(checks) - 1, mon.converged_at_s)
        out[name] = {"checks": checks, "stop": stop, "history": list(mon.history), "kw": kw}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runfile")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--factor", type=float, default=5.0)
    ap.add_argument("--t-max", type=float, default=None, help="s; default 20 x the run file's t_end")
    ap.add_argument("--dt-snap", type=float, default=None, help="s; default the run file's t_end / n_snapshots")
    ap.add_argument("--out", default="runs/stop_rule")
    ap.add_argument("--archive", default=None, help="archive path (default: DIR/<name>[_<hash of --set>].h5md)")
    ap.add_argument("--replay", action="store_true", help="replay the archive of an earlier call")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    sets = dict(parse_override(s) for s in a.set)
    base = Run.from_toml(a.runfile, overrides=sets or None)
    opts = base.config.options["solver"]
    dt_snap = a.dt_snap or opts.t_end / opts.n_snapshots
    t_max = a.t_max or 20.0 * opts.t_end
    n_snap = max(1, int(round(t_max / dt_snap)))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = hashlib.sha1(json.dumps(sets, sort_keys=True, default=str).encode()).hexdigest()[:8] if sets else ""
    stem = base.config.name + (f"_{tag}" if tag else "")
    archive = Path(a.archive) if a.archive else out / f"{stem}.h5md"
    rec_sets = {**sets, "solver.stop_when_converged": True, "solver.t_end": n_snap * dt_snap,
                "solver.n_snapshots": n_snap}
    run = Run.from_toml(a.runfile, output=archive, overrides=rec_sets, progress=False)
    if not a.replay:
        made = impact_stage.convergence_monitor
        impact_stage.convergence_monitor = lambda setup, o, **kw: Recorder(made(setup, o, **kw), a.factor)
        try:
            summ = run.execute(until="impact")["impact"]
        finally:
            impact_stage.convergence_monitor = made
        print(f"recorded to t = {summ['t_end_s']:.4g} s in {summ.get('wall_time_s', float('nan')):.0f} s "
              f"({summ['n_particles']} particles, {summ['n_steps']} steps)")
    setup = run.build_impact_setup()
    snaps = [run.archive.snapshot(k) for k in range(1, run.archive.n_snapshots())]
    rule = rule_kwargs(opts)
    rules = {"legacy": {**rule, **LEGACY}, "rule": rule}
    for v in a.variant:
        name, kw = parse_variant(v, rule)
        rules[name] = kw
    res = replay(setup, snaps, rules)
    hist = res["rule"]["history"]
    t = np.array([h[0] for h in hist])
    mlr = np.array([h[2] for h in hist])
    print(f"crossing R_equiv/C1 = {crossing_time(setup) * 1e3:.3g} ms, snapshots every {dt_snap * 1e3:.3g} ms, "
          f"recorded to {t[-1]:.4g} s")
    print(f"{'rule':<12} {'stops at s':>10} {'since s':>8} {'M_lr':>7} {'at x' + format(a.factor, 'g'):>8} "
          f"{'M_lr there':>10} {'diff %':>7}")
    for name, r in res.items():
        if r["stop"] is None:
            print(f"{name:<12} {'no stop':>10}   (recorded to {t[-1]:.4g} s, M_lr {mlr[-1]:.4f}, "
                  f"blocked by {r['checks'][-1].get('blocked_by', '')})")
            continue
        k, since = r["stop"]
        tl = a.factor * t[k]
        if tl > t[-1] * (1 + 1e-9):
            j, note = len(t) - 1, " (end of record, before x factor)"
        else:
            j, note = int(np.argmin(np.abs(t - tl))), ""
        diff = 100.0 * (mlr[j] / mlr[k] - 1.0) if mlr[k] > 0 else math.nan
        print(f"{name:<12} {t[k]:>10.4g} {since:>8.4g} {mlr[k]:>7.4f} {t[j]:>8.4g} {mlr[j]:>10.4f} "
              f"{diff:>+7.2f}{note}")
    csv_path = out / (archive.stem + ".csv")
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        cols = ["window_used_s", "damage_growth_fraction", "internal_speed_m_s", "separation_m", "blocked_by"]
        w.writerow(["t_s", "damaged_fraction", "m_lr_fraction", "n_fragments", "remnant_speed_m_s"]
                   + [f"{n}:{c}" for n in res for c in cols] + [f"{n}:stopped" for n in res])
        for i, h in enumerate(hist):
            row = list(h)
            for n in res:
                c = res[n]["checks"][i]
                row += [c.get(x, "") for x in cols]
            row += [int(res[n]["stop"] is not None and i >= res[n]["stop"][0]) for n in res]
            w.writerow(row)
    print(f"CSV: {csv_path}")
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4))
        ax.plot(t, mlr, "k.-", lw=1, ms=3, label="M_lr / M_target")
        ax.plot(t, [h[1] for h in hist], "-", color="0.6", lw=1, label="damaged fraction")
        for (name, r), col in zip(res.items(), ["tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple"]):
            if r["stop"] is not None:
                ts = t[r["stop"][0]]
                ax.axvline(ts, color=col, ls="-", lw=1, label=f"{name} stops {ts:.3g} s")
                ax.axvline(min(a.factor * ts, t[-1]), color=col, ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_xlabel("t (s)")
        ax.set_ylim(0, 1)
        ax.set_title(f"{base.config.name}: stop rule (dotted: x{a.factor:g})", fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        png = out / (archive.stem + ".png")
        fig.savefig(png, dpi=120)
        print(f"PNG: {png}")
    except Exception as e:  # a plotting failure is no reason to lose the numbers
        print(f"no PNG: {e}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
