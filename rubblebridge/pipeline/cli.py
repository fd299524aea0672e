"""The pipeline's commands (wired by rubblebridge.cli): ``rubblebridge analyse RUN.h5``, ``campaign FILE``,
``study FILE`` and ``report STUDY_DIR``."""

from __future__ import annotations

import argparse
import json
import logging

from ..errors import InputError
from .executors import CLUSTERS, EXECUTORS

log = logging.getLogger("rubblebridge.pipeline.cli")

_ANALYSE_KEYS = ("m_lr_fraction", "m_lr_kg", "n_fragments", "fragment_slope", "fragment_slope_err",
                 "unbound_mass_fraction", "bound_mass_fraction", "q_J_per_kg", "q_erg_per_g", "n_bands",
                 "band_longest_m", "displacement_max_m", "notes", "figures_dir")


def _set(text: str) -> tuple[str, object]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--set {text!r}: must be KEY=VALUE (e.g. link_length_factor=1.5)")
    k, v = text.split("=", 1)
    try:
        value = json.loads(v)
    except json.JSONDecodeError:
        value = v
    return k.strip(), value


def configure_analyse(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("archive", help="run archive (RUN.h5) with an impact stage")
    parser.add_argument("--set", dest="overrides", action="append", type=_set, default=[], metavar="KEY=VALUE",
                        help="override an [analysis] option, e.g. --set link_length_factor=1.5 "
                             "--set gravity_backend='\"direct\"' (values are JSON, else strings)")
    parser.add_argument("--no-figures", action="store_true", help="do not write the figures")
    parser.add_argument("--json", action="store_true", help="print the analysis summary as JSON")


def main_analyse(args: argparse.Namespace) -> int:
    from .analyse import analyse_file

    overrides = dict(args.overrides)
    res = analyse_file(args.archive, overrides, figures=not args.no_figures)
    s = res.summary
    if args.json:
        print(json.dumps({"archive": str(args.archive), "analysis": s}, indent=1, default=str))
        return 0
    print(f"analysis of {args.archive}:")
    for k in _ANALYSE_KEYS:
        if k in s:
            v = s[k]
            print(f"  {k} = {v:.6g}" if isinstance(v, float) else f"  {k} = {v}")
    return 0


def configure_campaign(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="campaign file: a run file with a [campaign] table (vary, values, processes)")
    parser.add_argument("--processes", "-j", type=int, help="members run at once (overrides [campaign].processes)")
    parser.add_argument("--output-dir", "-o", help="folder of the member archives (default runs/<name>)")
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--progress", action="store_true", help="progress bars (serial campaigns only)")


def main_campaign(args: argparse.Namespace) -> int:
    from .campaign import Campaign, report, run_campaign

    if args.processes is not None and args.processes < 1:
        raise InputError(f"--processes = {args.processes}: must be >= 1")
    cp = Campaign.load(args.file, output_dir=args.output_dir, processes=args.processes)
    res = run_campaign(cp, progress=args.progress, figures=not args.no_figures)
    print(report(res))
    return 1 if res.failed else 0


def configure_study(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="study file: a run file with a [study] table (or a [campaign] table)")
    parser.add_argument("--executor", choices=EXECUTORS, default="local",
                        help="local: processes on this machine (default); dask: Dask distributed")
    parser.add_argument("--scheduler", help="with --executor dask: address of a running scheduler "
                                            "(tcp://host:8786); default: an embedded LocalCluster")
    parser.add_argument("--cluster", choices=CLUSTERS, default="local",
                        help="with --executor dask and no --scheduler: local (embedded LocalCluster), or slurm / "
                             "pbs (dask-jobqueue, one batch job per member, [study.jobqueue])")
    parser.add_argument("--dry-run", action="store_true", help="list the members, shared stages and estimated "
                                                               "cost; run nothing")
    parser.add_argument("--job-script", action="store_true", help="print the batch script --cluster slurm|pbs "
                                                                  "would submit; run nothing")
    parser.add_argument("--processes", "-j", type=int, help="members at once (overrides [study].processes)")
    parser.add_argument("--output-dir", "-o", help="folder of the member archives (default runs/<name>)")
    parser.add_argument("--no-progress", action="store_true")


def main_study(args: argparse.Namespace) -> int:
    from .study import Study

    if args.processes is not None and args.processes < 1:
        raise InputError(f"--processes = {args.processes}: must be >= 1")
    if (args.scheduler or args.cluster != "local") and args.executor != "dask":
        raise InputError("--scheduler / --cluster: need --executor dask")
    study = Study.load(args.file, output_dir=args.output_dir, processes=args.processes)
    if args.job_script:
        from .executors import job_script

        if args.cluster == "local":
            raise InputError("--job-script: give --cluster slurm or --cluster pbs")
        print(job_script(study, args.cluster))
        return 0
    if args.dry_run:
        from .cost import dry_run

        print(dry_run(study))
        return 0
    from .runner import run_study

    res = run_study(study, executor=args.executor, scheduler=args.scheduler, cluster=args.cluster,
                    progress=not args.no_progress)
    print(f"study {study.name}: {len(res.outcomes)} members -> {res.summary_path}")
    for o in res.outcomes:
        state = f"FAILED: {o.error}" if o.status == "failed" else o.status
        print(f"  {o.member.name:<44} M_lr/M_target = {o.values.get('m_lr_fraction', float('nan')):.4f}  [{state}]"
              + (f" on {o.worker}" if o.worker else ""))
    if res.report_path is not None:
        print(f"  report: {res.report_path}")
    return 1 if res.failed else 0


def configure_report(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("study_dir", help="a study's output folder (holding study.json)")


def main_report(args: argparse.Namespace) -> int:
    from .report import write_report

    logging.getLogger("matplotlib").setLevel(logging.WARNING)
    print(write_report(args.study_dir))
    return 0
