"""CLI glue: ``rubblebridge export lammps RUN_FILE OUTDIR`` (an export format) and
``rubblebridge import lammps DUMP... --output RUN.h5`` (added through the plugin's
``rubblebridge_add_commands`` hook: ``add_export`` and ``add``)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from rubblebridge.errors import InputError

log = logging.getLogger("rubblebridge.lammps.cli")


def configure_export(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_file", help="run file (TOML); its solver must be lammps-rubble, lammps-smd or lammps-peri")
    parser.add_argument("outdir", help="directory for impact.data, in.impact, body.npz, README.txt")
    parser.add_argument("--steps", type=int, default=None, help="run exactly N steps instead of until t_end")
    parser.add_argument("--dump-every", type=int, default=None, help="steps between dumps (default ~t_end/n_snapshots)")


def export_run_file(run_file: str | Path, outdir: str | Path, *, n_steps: int | None = None,
                    dump_every: int | None = None) -> list[Path]:
    """Build the run's ImpactSetup (stages up to fill/projectile) and export it."""
    from rubblebridge.run import Run

    from .export import export_lammps

    run = Run.from_toml(run_file)
    backend = run.config.backends.get("solver")
    if backend not in ("lammps-rubble", "lammps-smd", "lammps-peri"):
        raise InputError(f"solver.backend = {backend!r}: export lammps needs 'lammps-rubble', 'lammps-smd' or "
                         "'lammps-peri'")
    setup = run.build_impact_setup()
    solver_options = run.config.options["solver"]
    gravity_options = run.config.options.get("gravity") if run.config.backends.get("gravity") else None
    return export_lammps(setup, solver_options, gravity_options, outdir, n_steps=n_steps, dump_every=dump_every)


def main_export(args) -> int:
    if args.steps is not None and args.steps < 1:
        raise InputError(f"--steps = {args.steps}: must be >= 1")
    if args.dump_every is not None and args.dump_every < 1:
        raise InputError(f"--dump-every = {args.dump_every}: must be >= 1")
    files = export_run_file(args.run_file, args.outdir, n_steps=args.steps, dump_every=args.dump_every)
    for f in files:
        print(f)
    return 0


def configure_import(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("format", choices=["lammps"], help="dump format")
    parser.add_argument("dumps", nargs="+", help="LAMMPS dump files written by an exported script")
    parser.add_argument("--output", required=True, help="run archive (HDF5) to write")


def main_import(args) -> int:
    from .export import import_dumps

    snaps = import_dumps(args.dumps, args.output)
    log.info("imported %d snapshots into %s", len(snaps), args.output)
    print(f"{args.output}: {len(snaps)} snapshots")
    return 0
