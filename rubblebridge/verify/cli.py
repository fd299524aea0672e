"""``rubblebridge verify [--engine NAME] [--json] [--problem NAME ...] [--workdir DIR]``.

The default engine is the reference engine: the solver backend that declares
``reference_engine = True`` (:func:`~rubblebridge.verify.base.reference_engine`).

Prints a table of records (or a JSON list with ``--json``: a skip is
``{"problem", "skipped": true, "passed": null, "reason"}``); the summary line
counts passed, failed and skipped records. Exit status 0 when no non-skipped
record failed, 1 otherwise; a skip is never counted as a pass.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Sequence

from .base import PROBLEMS, Record, Skipped, all_passed, counts, is_reference_engine, reference_engine, run_suite


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--engine", default=None,
                        help="solver backend to verify (default: the reference engine, the solver that "
                             "declares reference_engine = True)")
    parser.add_argument("--json", action="store_true", help="print a JSON list of records")
    parser.add_argument("--problem", action="append", metavar="NAME", choices=list(PROBLEMS),
                        help=f"run only this problem (repeatable): {', '.join(PROBLEMS)}")
    parser.add_argument("--workdir", default=None, help="keep each problem's working files here")


def format_table(records: Sequence[Record | Skipped], engine: str | None = None) -> str:
    """The records as a table; ``engine`` (default: the reference engine) flags skips
    of problems the reference engine runs."""
    head = f"{'problem':<26} {'quantity':<38} {'value':>13} {'expected':>13} {'rel_error':>10} {'tol':>8}  result"
    lines = [head, "-" * len(head)]
    for r in records:
        if isinstance(r, Skipped):
            # every problem runs on the reference engine (tests/verify/test_verify.py): a skip elsewhere
            # is physics this engine cannot express, not a pass
            also = " (the reference engine runs this problem)" if engine and not is_reference_engine(engine) else ""
            lines.append(f"{r.problem:<26} {'-':<38} {'':>13} {'':>13} {'':>10} {'':>8}  SKIP{also}: {r.reason}")
            continue
        res = "pass" if r.passed else "FAIL"
        if r.note and not r.passed:
            res += f" ({r.note})"
        lines.append(f"{r.problem:<26} {r.quantity:<38} {r.value:>13.6g} {r.expected:>13.6g} "
                     f"{r.rel_error:>10.3g} {r.tolerance:>8.2g}  {res}")
    n_pass, n_fail, n_skip = counts(records)
    lines.append(f"{n_pass} passed, {n_fail} failed, {n_skip} skipped")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    engine = args.engine or reference_engine()
    records = run_suite(engine, args.problem, args.workdir)
    from ..mpi import mpi_comm  # noqa: PLC0415

    comm = mpi_comm()
    if comm is not None and comm.Get_rank() != 0:   # under mpirun every rank runs; rank 0 reports
        return 0 if all_passed(records) else 1
    if args.json:
        json.dump([r.to_dict() for r in records], sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_table(records, engine) + "\n")
        sys.stdout.write(f"engine {engine}: {time.perf_counter() - t0:.1f} s\n")
    return 0 if all_passed(records) else 1


if __name__ == "__main__":  # python -m rubblebridge.verify.cli
    p = argparse.ArgumentParser(prog="rubblebridge verify")
    configure(p)
    raise SystemExit(main(p.parse_args()))
