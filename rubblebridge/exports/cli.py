"""``rubblebridge export FORMAT ...``: the host's formats (plugins add theirs, e.g. ``lammps``,
through ``commands.add_export`` in ``rubblebridge_add_commands``)."""

from __future__ import annotations

import argparse
from typing import Callable


def _conf_xdmf(p: argparse.ArgumentParser) -> None:
    p.add_argument("archive", help="run archive (RUN.h5md) with an impact trajectory")
    p.add_argument("output", nargs="?", help="XDMF file to write (default: RUN.xdmf beside the archive)")


def _main_xdmf(args) -> int:
    from .xdmf import write_xdmf

    print(write_xdmf(args.archive, args.output))
    return 0


def _conf_ic(code: str) -> Callable[[argparse.ArgumentParser], None]:
    def conf(p: argparse.ArgumentParser) -> None:
        p.add_argument("source", help="run file (*.toml: its stages up to the fill are run or reused) or run archive")
        p.add_argument("output", help=f"{code} initial-condition file (HDF5) to write")
    return conf


def _conf_swift(p: argparse.ArgumentParser) -> None:
    _conf_ic("SWIFT")(p)
    p.add_argument("--box-factor", type=float, default=4.0,
                   help="box side / the bodies' largest extent (default 4; SWIFT removes particles leaving it)")
    p.add_argument("--kernel-gamma", type=float, default=1.825742,
                   help="SWIFT's kernel reach / h (default: cubic spline 1.825742)")
    p.add_argument("--material-id", action="append", default=[], metavar="NAME=ID",
                   help="SWIFT planetary material id of a rubblebridge material (default olivine=400, "
                        "ANEOS_forsterite); repeatable")


def _material_ids(items: list[str]) -> dict[str, int]:
    from ..errors import InputError

    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name or not value.strip().lstrip("-").isdigit():
            raise InputError(f"--material-id {item!r}: must be NAME=ID with an integer ID, e.g. olivine=400")
        out[name.strip()] = int(value)
    return out


def _main_swift(args) -> int:
    from .swift import write_swift

    for path in write_swift(args.source, args.output, box_factor=args.box_factor, kernel_gamma=args.kernel_gamma,
                            material_ids=_material_ids(args.material_id)):
        print(path)
    return 0


def _main_miluphcuda(args) -> int:
    from .miluphcuda import write_miluphcuda

    for path in write_miluphcuda(args.source, args.output):
        print(path)
    return 0


#: format -> (configure(parser), main(args) -> exit status, help)
FORMATS: dict[str, tuple[Callable, Callable, str]] = {
    "xdmf": (_conf_xdmf, _main_xdmf,
             "RUN.xdmf for ParaView / VisIt: every snapshot as a point set with its fields, pointing into the archive"),
    "swift": (_conf_swift, _main_swift,
              "target + projectile as SWIFT planetary-SPH initial conditions (HDF5, PartType0, MaterialIDs)"),
    "miluphcuda": (_conf_ic("miluphcuda"), _main_miluphcuda,
                   "target + projectile as miluphcuda initial conditions (HDF5) with a material.cfg template"),
}
