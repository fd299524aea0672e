"""``rubblebridge crossval [--engines a,b,...] [--output DIR]``: every verification
problem on every available solver engine, plus one small impact, side by side.

The engines are the registry's available ``solver`` backends (or ``--engines``), so
an engine registered later is cross-validated without changes here. Each problem is
built afresh per engine (same particles, same analytic answer); a problem an engine
cannot express is a skip, shown as such (and flagged when the reference engine, the
solver declaring ``reference_engine = True``, passes it).

The impact: a rubble-pile sphere (radius 7 m, dx = 1 m, h = dx, bulk porosity 0.30,
filled by the filler role's default (``lattice`` among the shipped plugins), seed 3) hit
vertically by a monolithic olivine sphere of radius 1 m (7 particles) at 3 km/s, no
gravity, for 2 crossing times R / C1. Compared: largest remnant M_lr / M_target (``rubblebridge.analysis``,
linked by geometry; and with damaged particles in no fragment), damaged mass (D >= 1),
penetration depth of the projectile, depth of full damage along the impact axis,
ejecta speeds (particles above the original surface moving away from the target),
and the energy budget (kinetic, internal, total).

Output in DIR: ``report.md`` (tables, where engines differ and by how much, which
physics each lacks), ``records.csv`` (every record of every engine), ``impact.csv``,
``ejecta_speeds.csv``, ``curves.csv`` (the plotted data) and the PNG figures
``waves.png``, ``hugoniot.png``, ``yield.png``, ``damage.png``, ``impact.png``.

The work is split by job: this module runs the problems and holds the CLI;
:mod:`.crossval_impact` the impact (and the per-problem time limit),
:mod:`.crossval_report` the Markdown and CSV files, :mod:`.crossval_figures` the PNGs.
All their public names are importable from here.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from pathlib import Path

from .base import PROBLEMS, Record, Skipped, Unsupported, get_problem
from .crossval_figures import write_figures
from .crossval_impact import TimeLimit, impact_metrics, impact_setup, run_impact, time_limit
from .crossval_report import PHYSICS, problem_status, write_csvs, write_markdown

__all__ = ["PHYSICS", "TimeLimit", "available_engines", "configure", "crossval", "impact_metrics", "impact_setup",
           "main", "problem_status", "run_impact", "run_problems", "time_limit", "write_csvs", "write_figures",
           "write_markdown"]

log = logging.getLogger("rubblebridge.verify.crossval")


def available_engines() -> list[str]:
    from ..plugins import get_registry

    return [i.name for i in get_registry().infos() if i.role == "solver" and i.available]


# --------------------------------------------------------------------------- running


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


def crossval(engines: list[str] | None = None, output: "Path | str" = "crossval", problems: list[str] | None = None,
             impact: bool = True, limit_s: float = 240.0) -> dict:
    """Run and write the report; returns {"results", "impacts", "wall_s", "report"}.
    ``limit_s``: wall-clock limit per problem and engine (a hung engine fails that problem)."""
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
