"""The restart state of a LAMMPS run (both runners, :mod:`.engine` and :mod:`.rubble`): the
input files of a fresh run or the state of the newest restart when resuming, and the state
(``restart_state.json``: rubblebridge's counters and observables, the restart file it belongs
to) written after each ``write_restart``. The state is written to a temporary name and renamed
(the commit point); only the newest restart file is kept."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rubblebridge.model import ImpactSetup

from . import _mpi, script

RESTART_STATE = "restart_state.json"


def restart_name(step: int) -> str:
    """The file name of the restart written at ``step``."""
    return f"restart.{step}.lammps"


def prepare_files(setup: ImpactSetup, layout: script.Layout, workdir: Path, resume: bool,
                  box_padding: float) -> tuple[dict[str, Any] | None, Path, Path]:
    """(restart state or None, data file, rank 0's workdir) for a run in ``workdir``: the state of
    the newest restart when resuming and its file exists, else the data file written (rank 0).
    Ranks may have been handed different workdirs (e.g. per-process temp dirs): LAMMPS must read
    rank 0's files, so rank 0's paths and restart state are used everywhere (collective)."""
    workdir.mkdir(parents=True, exist_ok=True)
    state = None
    p = workdir / RESTART_STATE
    if resume and p.exists():
        state = json.loads(p.read_text())
        if not (workdir / state["file"]).exists():
            state = None
    data = workdir / "impact.data"
    rank, size = _mpi.rank_size()
    if rank == 0 and state is None:
        script.write_data(setup, layout, data, box_padding)
    c = _mpi.comm()
    if c is not None and size > 1:
        return c.bcast(state, root=0), Path(c.bcast(str(data), root=0)), Path(c.bcast(str(workdir), root=0))
    return state, data, workdir


def save_state(workdir: Path, rank0_workdir: Path, name: str, st: dict) -> None:
    """Rank 0, after ``write_restart`` of the file ``name``: the state ``st`` (JSON), then the
    older restart files go."""
    tmp = workdir / (RESTART_STATE + ".tmp")
    tmp.write_text(json.dumps(st))
    tmp.replace(workdir / RESTART_STATE)
    for old in rank0_workdir.glob("restart.*.lammps"):  # keep the newest only
        if old.name != name:
            old.unlink(missing_ok=True)


def remove_restarts(workdir: Path, rank0_workdir: Path) -> None:
    """Rank 0, at the end of a run: every restart file and the state."""
    for old in rank0_workdir.glob("restart.*.lammps"):
        old.unlink(missing_ok=True)
    (workdir / RESTART_STATE).unlink(missing_ok=True)
