"""One study member as its own process: ``python -m rubblebridge.pipeline.member SPEC.json``.

The spec (written by :mod:`rubblebridge.pipeline.executors`) holds the member's run-file
mapping, its base folder, archive and name. The process runs (or resumes) the member's archive
to the end and exits 0; under ``mpirun -np N`` every rank joins the impact stage. While it runs it
holds an exclusive lock on ``members/<archive stem>.lock`` beside the archive (released by the kernel when the process dies), so
a second process started on the same member (a resumed study while an orphan still runs) stops
with exit 3 instead of writing the same archive.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import sys
from pathlib import Path
from typing import Iterator

from ..errors import RubbleBridgeError

#: exit status of a member whose archive another process holds
BUSY = 3


class MemberBusy(RubbleBridgeError):
    """Another process runs this member's archive."""


@contextlib.contextmanager
def member_lock(archive: Path) -> Iterator[None]:
    """Exclusive lock on ``members/<archive stem>.lock`` for this process (MemberBusy if another holds it)."""
    path = archive.parent / "members" / f"{archive.stem}.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise MemberBusy(f"{archive}: another process runs this member (lock {path})") from None
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def run_spec(spec: dict) -> dict:
    """Run the member described by ``spec`` to the end; its stage summaries."""
    from ..mpi import mpi_comm
    from .run import Run

    archive = Path(spec["archive"])
    archive.parent.mkdir(parents=True, exist_ok=True)
    run = Run.from_dict(spec["data"], base_dir=spec["base_dir"], output=archive, name=spec["name"],
                        progress=bool(spec.get("progress", False)))
    comm = mpi_comm()
    if comm is None:
        with member_lock(archive):
            return run.execute()
    with contextlib.ExitStack() as stack:
        busy = None
        if comm.Get_rank() == 0:
            try:
                stack.enter_context(member_lock(archive))
            except MemberBusy as e:
                busy = e
        busy = comm.bcast(busy, root=0)   # every rank stops, none waits in a collective
        if busy is not None:
            raise busy
        return run.execute()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    spec = json.loads(Path(argv[0]).read_text())
    try:
        run_spec(spec)
    except MemberBusy as e:
        print(f"rubblebridge member: {e}", file=sys.stderr)
        return BUSY
    return 0


if __name__ == "__main__":
    sys.exit(main())
