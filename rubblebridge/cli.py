"""Command line: ``rubblebridge run|validate|backends|info|verify|crossval|analyse|campaign`` and
the commands plugins add (``rubblebridge_add_commands``: the LAMMPS plugin's ``export|import``).

Exit codes: 0 success; 2 bad input (missing or broken file, unknown key or
section, bad value, unknown backend) with a one-line message and no traceback;
1 runtime failure (message on one line; ``--debug`` shows the traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import logging
import os
import sys
from typing import Callable, Sequence

from .errors import InputError, RubbleBridgeError, Unsupported

log = logging.getLogger("rubblebridge")

#: commands implemented elsewhere: name -> (module, configure function, main function, help)
EXTERNAL_COMMANDS: dict[str, tuple[str, str, str, str]] = {
    "verify": ("rubblebridge.verify.cli", "configure", "main", "run the verification suite on an engine"),
    "crossval": ("rubblebridge.verify.crossval", "configure", "main",
                 "every verification problem and a small impact on every engine: report (Markdown, PNG, CSV)"),
    "analyse": ("rubblebridge.pipeline.cli", "configure_analyse", "main_analyse",
                "analyse an impact archive (fragments, M_lr, bound/unbound, figures)"),
    "campaign": ("rubblebridge.pipeline.cli", "configure_campaign", "main_campaign",
                 "run a Q*_D campaign over impactor radius or speed"),
    "study": ("rubblebridge.pipeline.cli", "configure_study", "main_study",
              "run a study (matrix, scatter, series, sets) locally or on Dask; --dry-run: plan and cost"),
    "report": ("rubblebridge.pipeline.cli", "configure_report", "main_report",
               "write a study's report (Markdown, PNG, CSV) with the thesis's numbers beside it"),
}


class _Parser(argparse.ArgumentParser):
    #: appended to an unknown-command error: the plugins that failed to load
    note = ""

    def error(self, message: str):  # usage errors are bad input: exit 2, one line
        if self.note and "invalid choice" in message:
            message = f"{message}; {self.note}"
        self.exit(2, _line("rubblebridge: error: ", message) + "\n")


def _overrides(args) -> dict:
    """``--set KEY=VALUE`` options as the ``overrides`` of ``Run.from_toml``."""
    from .runfile import parse_override

    return dict(parse_override(s) for s in (getattr(args, "set", None) or ()))


def _cmd_run(args) -> int:
    from .pipeline.run import Run
    from .runfile import STAGES

    run = Run.from_toml(args.file, output=args.output, overrides=_overrides(args), progress=not args.no_progress)
    if args.output:
        from .runfile import check_archive_path

        check_archive_path(args.output, "--output")
    until, cfg = args.until, run.config
    blocked = cfg.blocked(until)
    if blocked is not None:  # a table left out: run what can run, or say why not
        stage, why = blocked
        last = [s for s in cfg.stages if STAGES.index(s) < STAGES.index(stage)]
        if until is not None or not last:
            can = f"it can run {', '.join(last)} (--until {last[-1]})" if last else "it can run no stage"
            raise InputError(f"stage {stage}: {why}; {can}")
        log.info("stopping after %s: stage %s cannot run: %s", last[-1], stage, why)
        until = last[-1]
    summaries = run.execute(until=until, from_stage=getattr(args, "from"))
    from .mpi import mpi_comm

    comm = mpi_comm()
    if comm is None or comm.Get_rank() == 0:
        log.info("archive: %s", run.archive_path)
        print(report(summaries, run.archive_path))
    return 0


def report(summaries: dict, archive) -> str:
    """A short human report of a run."""
    lines = [f"rubblebridge run -> {archive}"]
    pick = {
        "aggregate": ("n_pebbles", "packing_fraction", "ke_over_pe", "max_overlap_rel"),
        "excise": ("volume_m3", "void_fraction", "contact_area_m2", "radius_scale"),
        "fill": ("n_particles", "bulk_porosity", "k"),
        "impact": ("q_J_per_kg", "q_erg_per_g", "n_particles", "n_steps", "t_end_s", "solver", "gravity"),
        "analysis": ("m_lr_fraction", "n_fragments", "fragment_slope", "unbound_mass_fraction"),
    }
    for stage, summary in summaries.items():
        keys = [k for k in pick.get(stage, ()) if k in summary]
        vals = ", ".join(f"{k} = {_fmt(summary[k])}" for k in keys)
        lines.append(f"  {stage:<9} {vals}  ({_fmt(summary.get('wall_time_s', float('nan')))} s)")
        for k, v in summary.items():
            if k.startswith("figure") and isinstance(v, str):
                lines.append(f"            {k}: {v}")
    return "\n".join(lines)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _cmd_validate(args) -> int:
    from . import runfile

    cfg = runfile.load(args.file, _overrides(args), static=False)
    runfile.check(cfg)
    from .pipeline.study import check_study

    check_study(cfg)
    if not cfg.stages:
        stage, why = next(iter(cfg.missing.items()))
        raise InputError(f"stage {stage}: {why}; this run file can run no stage")
    print(f"{args.file}: valid (seed {cfg.seed}; backends: "
          + ", ".join(f"{k}={v or 'none'}" for k, v in cfg.backends.items()) + ")")
    print(f"stages it can run: {', '.join(cfg.stages) or '(none)'}"
          + "".join(f"; not {s}: {why}" for s, why in cfg.missing.items()))
    return 0


def _cmd_backends(args) -> int:
    from .plugins import get_registry

    reg = get_registry()
    rows = [(i.role, i.name, "yes" if i.available else f"no ({i.why})", i.plugin) for i in reg.infos()]
    if args.json:
        print(json.dumps([{"role": r, "name": n, "available": a == "yes", "plugin": p} for r, n, a, p in rows]))
        return 0
    w = [max(len(str(r[i])) for r in rows + [("role", "name", "available", "plugin")]) for i in range(4)]
    print("  ".join(h.ljust(w[i]) for i, h in enumerate(("role", "name", "available", "plugin"))))
    for r in rows:
        print("  ".join(str(c).ljust(w[i]) for i, c in enumerate(r)))
    for name, why in reg.broken_plugins.items():
        print(f"plugin {name} failed to load: {why}")
    return 0


def _cmd_info(args) -> int:
    from pathlib import Path

    from .archive import Archive

    from .errors import show

    p = Path(args.archive)
    try:
        p.stat()
    except OSError as e:  # too long, no permission, ...: bad input, not a runtime failure
        name = args.archive if len(args.archive) <= 80 else show(args.archive)
        raise InputError(f"{name}: {'no such run archive' if e.errno == 2 else e.strerror}") from None
    if p.is_dir():
        raise InputError(f"{args.archive}: is a folder, not a run archive")
    if p.is_file() and not Archive(p).has_hdf5_signature():  # a damaged HDF5 file is exit 1, below
        raise InputError(f"{args.archive}: not an HDF5 file, so not a run archive")
    a = Archive(args.archive)
    if not a.exists:
        raise InputError(f"{args.archive}: no such run archive")
    if getattr(args, "check", False):  # every checksum, stage and snapshot; ArchiveError -> exit 1
        for line in a.verify():
            print(f"ok: {line}")
        print(f"{a.path}: archive verified")
        return 0
    summaries = a.summaries()
    if args.json:
        print(json.dumps({"archive": str(a.path), "stages": summaries}, indent=1, default=str))
        return 0
    prov = a.provenance()
    print(f"{a.path}  (rubblebridge {prov.get('rubblebridge_version')}, seed {prov.get('seed')}, "
          f"{a.n_snapshots()} snapshots)")
    for stage, s in summaries.items():
        print(f"[{stage}]{'' if s.get('complete', True) else '  (incomplete)'}")
        for k, v in s.items():
            if k != "complete":
                print(f"  {k} = {_fmt(v)}")
    return 0


def build_parser(registry=None) -> argparse.ArgumentParser:
    """The host's commands, then those plugins add (``registry``: default the process-wide one)."""
    from . import __version__
    from .runfile import STAGES

    p = _Parser(prog="rubblebridge", description="Rubble-pile asteroid simulants and impact simulations.")
    p.add_argument("--version", action="version", version=f"rubblebridge {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p.add_argument("-q", "--quiet", action="store_true", help="warnings only")
    p.add_argument("--debug", action="store_true", help="show tracebacks of runtime failures")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    r = sub.add_parser("run", help="run a simulation from a run file (resumes an interrupted run)")
    r.add_argument("file")
    r.add_argument("--output", "-o", help="archive path (default: [output].path or runs/<name>.h5md)")
    r.add_argument("--until", choices=STAGES, help="stop after this stage")
    r.add_argument("--from", choices=STAGES, help="recompute from this stage on")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="override a run-file value (TOML value, else a string), e.g. --set impact.speed=3e3; "
                        "repeatable")
    r.set_defaults(func=_cmd_run)

    v = sub.add_parser("validate", help="check a run file without running it")
    v.add_argument("file")
    v.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="override a run-file value, as for run; repeatable")
    v.set_defaults(func=_cmd_validate)

    b = sub.add_parser("backends", help="list the installed backends of every role")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_cmd_backends)

    i = sub.add_parser("info", help="summaries of a run archive")
    i.add_argument("archive")
    i.add_argument("--json", action="store_true", help='print {"stages": {"<stage>": {...}}}')
    i.add_argument("--check", action="store_true",
                   help="verify every checksum, stage and snapshot (exit 1 naming the first damaged dataset)")
    i.set_defaults(func=_cmd_info)

    for name, (module, conf, main, help_) in EXTERNAL_COMMANDS.items():
        sp = sub.add_parser(name, help=help_)
        sp.set_defaults(func=_external(module, conf, main, sp))
    from .errors import PluginError
    from .exports.cli import FORMATS
    from .plugins import get_registry

    registry = registry if registry is not None else get_registry()
    e = sub.add_parser("export", help="export a run or its body in another program's format: "
                       + ", ".join([*FORMATS, *registry.exports]))
    esub = e.add_subparsers(dest="format", metavar="FORMAT", parser_class=_Parser)
    esub.required = True
    for name, (conf, main, help_) in FORMATS.items():
        sp = esub.add_parser(name, help=help_, description=help_)
        conf(sp)
        sp.set_defaults(func=main)
    for cmd in registry.exports.values():
        if cmd.name in esub.choices:
            raise PluginError(f"plugin {cmd.plugin}: export format {cmd.name!r} is a rubblebridge format already")
        _add_plugin_command(esub, cmd)
    for cmd in registry.commands.values():
        if cmd.name in sub.choices:
            raise PluginError(f"plugin {cmd.plugin}: command {cmd.name!r} is a rubblebridge command already; "
                              "a plugin command needs another name")
        _add_plugin_command(sub, cmd)
    if registry.broken_plugins:
        p.note = "plugins that failed to load: " + ", ".join(f"{k} ({v})" for k, v in registry.broken_plugins.items())
        p.epilog = p.note
    return p


def _add_plugin_command(sub, cmd) -> None:
    """Add a plugin's command; a ``configure`` that fails leaves a command that says so (exit 1)."""
    scratch = _Parser(prog=f"rubblebridge {cmd.name}", add_help=False)
    try:
        cmd.configure(scratch)
    except Exception as e:  # one broken plugin command must not break the others
        log.debug("plugin %s: command %s: configure failed: %s", cmd.plugin, cmd.name, e)
        sp = sub.add_parser(cmd.name, help=f"{cmd.help} (unavailable: its plugin failed)")
        sp.add_argument("rest", nargs=argparse.REMAINDER)
        err = (f"command {cmd.name!r} (plugin {cmd.plugin}) is not available: its configure failed "
               f"({type(e).__name__}: {e})")

        def fail(args):
            raise RubbleBridgeError(err)

        sp.set_defaults(func=fail)
        return
    sp = sub.add_parser(cmd.name, help=cmd.help, parents=[scratch], description=scratch.description,
                        epilog=scratch.epilog)
    sp.set_defaults(func=cmd.main)


def _external(module: str, conf: str, main: str, parser: argparse.ArgumentParser) -> Callable:
    """Configure an external command's parser lazily (its module may be heavy or missing)."""
    try:
        mod = importlib.import_module(module)
        getattr(mod, conf)(parser)
        fn = getattr(mod, main)
    except (ImportError, AttributeError) as e:
        parser.add_argument("rest", nargs=argparse.REMAINDER)
        err = f"command {parser.prog.split()[-1]!r} is not available in this installation ({e})"

        def fn(args):
            raise RubbleBridgeError(err)
    return fn


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args_list
    try:
        parser = build_parser()
        args = parser.parse_args(args_list)
        level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
        logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
        logging.captureWarnings(True)
        return int(args.func(args) or 0)
    except InputError as e:
        _say("rubblebridge: error: ", str(e))
        return 2
    except Unsupported as e:  # the chosen backend cannot express the run file: bad input for it
        _say("rubblebridge: error: not supported by the chosen backend: ", str(e))
        return 2
    except BrokenPipeError:  # the reader of our output went away (``| head``): not a failure of ours
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")   # no second error when Python flushes at exit
        return 0
    except KeyboardInterrupt:
        print("rubblebridge: interrupted (the archive keeps every completed write; run again to resume)",
              file=sys.stderr)
        return 130
    except RubbleBridgeError as e:
        if debug:
            raise
        _say("rubblebridge: failed: ", str(e))
        return 1
    except SystemExit:
        raise
    except Exception as e:  # a bug or an engine failure we did not type
        if debug:
            raise
        _say(f"rubblebridge: failed: {type(e).__name__}: ", str(e), " (run with --debug for the traceback)")
        return 1


def _line(prefix: str, message: str, suffix: str = "") -> str:
    """One line of at most MESSAGE_LIMIT characters, prefix and suffix included (the message's
    middle is cut)."""
    from .errors import MESSAGE_LIMIT, clip

    return prefix + clip(message, MESSAGE_LIMIT - len(prefix) - len(suffix)) + suffix


def _say(prefix: str, message: str, suffix: str = "") -> None:
    print(_line(prefix, message, suffix), file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
