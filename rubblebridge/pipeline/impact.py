"""The impact stage: run the solver on the impact set-up with the archive as its snapshot
sink, resume an interrupted stage from the last
archived snapshot (one snapshot back when the solver holds no checkpoint of it), and stop early
on the host's convergence check (``solver.stop_when_converged``). SI units.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING, Any

from ..errors import ArchiveError, SolverError
from ..model import ImpactSetup, Snapshot
from ..mpi import mpi_comm

if TYPE_CHECKING:  # pragma: no cover
    from ..analysis.converge import ConvergenceMonitor
    from ..backends import SolverOptions
    from .services import StageServices

log = logging.getLogger("rubblebridge.run")


def impact_stage(svc: "StageServices", setup: ImpactSetup, resume: bool, rank: int = 0
                 ) -> tuple[ImpactSetup, dict[str, Any]]:
    """The impact stage: (setup, summary). All ranks run the solver on ``setup``; only rank 0
    writes the archive."""
    from ..projectile import impact_summary

    solver = svc.backend("solver")
    gravity = svc.backend("gravity")
    archive = svc.archive
    st: dict[str, Any] = {"started": False, "emitted": 0, "wall_before": 0.0, "t_part": 0.0}
    monitor = convergence_monitor(setup, solver.options)

    def sink(snap: Snapshot) -> None:
        if rank != 0:
            return
        st["emitted"] += 1
        # stored with the snapshot, so that a resumed stage counts the time of the killed part
        carry = {"wall_time_s": st["wall_before"] + time.perf_counter() - st["t_part"]}
        if not st["started"]:
            archive.start_trajectory(setup.body, snap, box=setup.box, periodic=setup.periodic,
                                         carry=carry)
            st["started"] = True
        else:
            archive.append_snapshot(snap, carry=carry)

    for attempt in (0, 1):
        last: Snapshot | None = None
        carried: dict[str, Any] = {}
        if resume and archive.n_snapshots() > 0:
            try:
                last = archive.snapshot(-1)
                carried = archive.snapshot_carry(-1)
            except ArchiveError as e:  # a damaged last snapshot: start the stage over
                log.warning("impact: cannot resume (%s); starting the impact stage over", e)
                last, resume = None, False
        if last is not None:
            log.info("impact: resuming from snapshot at t = %.4g s (step %d)", last.time, last.step)
            svc.wall_before["impact"] = float(carried.get("wall_time_s", 0.0))
        elif rank == 0:
            archive.write_stage("impact", setup, impact_summary(setup), svc.config.stage_hash("impact"),
                                    complete=False)
        st.update(started=last is not None, emitted=0, wall_before=svc.wall_before.get("impact", 0.0),
                  t_part=time.perf_counter())
        should_stop = None
        if monitor is not None:
            if last is not None and rank == 0:   # the history of the interrupted part (solvers
                monitor.reset()                   # ask after each snapshot but the initial one)
                for k in range(1, archive.n_snapshots()):
                    monitor(archive.snapshot(k))
            should_stop = monitor if rank == 0 else (lambda snap: None)
        ctx = svc.context("impact", resume and last is not None, snapshot_sink=sink, last_snapshot=last,
                       should_stop=should_stop)
        try:
            result = solver.run(setup, gravity, ctx)
            break
        except SolverError as e:
            # killed between writing a snapshot and the solver's checkpoint of it: the solver
            # holds the checkpoint of the snapshot before (serial runs; one step back, once)
            if attempt or last is None or st["emitted"] or mpi_comm() is not None:
                raise
            log.warning("impact: the solver cannot resume from the last snapshot (%s); dropping it and "
                        "resuming from the one before", e)
            archive.truncate_trajectory(archive.n_snapshots() - 1)
    if rank == 0:
        archive.write_timeseries(result.timeseries)
    summary = {**impact_summary(setup), **result.summary, "n_steps": result.n_steps,
               "t_end_s": result.final.time, "solver": svc.config.backends["solver"],
               "gravity": svc.config.backends["gravity"] or "none", "n_particles": setup.body.n}
    summary.setdefault("stop_reason", "t_end")
    if monitor is not None and rank == 0:
        summary.update(monitor.summary())
    return setup, summary


def convergence_monitor(setup: ImpactSetup, options: SolverOptions) -> "ConvergenceMonitor | None":
    """The host's convergence check for ``solver.stop_when_converged`` (else None); fragments
    linked with the default link length (1.2 dx: the impact stage's hash does not cover the
    [analysis] table)."""
    if not options.stop_when_converged:
        return None
    from ..analysis.converge import ConvergenceMonitor
    from ..analysis.fragments import DEFAULT_LINK_FACTOR

    return ConvergenceMonitor.for_setup(
        setup, options.converge_window, options.converge_tol, DEFAULT_LINK_FACTOR,
        damage_step=options.converge_damage_step,
        damage_tol=options.converge_damage_tol if options.converge_damage_tol > 0 else None,
        window_fraction=options.converge_window_fraction,
        horizon=options.converge_horizon if options.converge_horizon > 1 else None,
        neck_tol=options.converge_neck_tol if options.converge_neck_tol > 0 else None)
