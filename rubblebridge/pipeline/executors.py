"""Where study members run: local processes, or Dask distributed (embedded LocalCluster, any
scheduler by address, or a dask-jobqueue SLURM / PBS cluster).

Every member runs as its own process, ``[mpirun -np RANKS] python -m rubblebridge.pipeline.member
SPEC.json`` (:mod:`rubblebridge.pipeline.member`), with ``threads`` numba / OpenMP threads, on
every executor: so a member gives the same result wherever it runs, a crash of one member does
not take its worker down, and on a cluster each member is one batch job running the LAMMPS engine
under mpirun. The executors only decide where that process starts; Dask does the queueing,
retries and the dashboard. A member process dies with the thread that started it (Linux
``PR_SET_PDEATHSIG``), so killing a study leaves no orphan writing an archive.
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from ..errors import InputError, RubbleBridgeError
from ..exports.write import write_text
from .study import Study, StudyMember

log = logging.getLogger("rubblebridge.pipeline.executors")

THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
EXECUTORS = ("local", "dask")
CLUSTERS = ("local", "slurm", "pbs")


class MemberFailed(RubbleBridgeError):
    """A member's process exited non-zero (the message has the end of its log)."""


@dataclass(frozen=True)
class MemberJob:
    """What a worker needs to run one member (plain data: it travels to Dask workers)."""

    name: str
    spec: str       # path of the member's spec (JSON)
    archive: str
    log: str        # the member process's stdout + stderr
    ranks: int
    threads: int


def write_job(study: Study, m: StudyMember) -> MemberJob:
    """The member's spec file (its run-file mapping, base folder, archive, name) and its job."""
    folder = study.output_dir / "members"
    folder.mkdir(parents=True, exist_ok=True)
    spec = folder / f"{m.name}.json"
    text = json.dumps({"data": study.member_data(m), "base_dir": str(Path(study.base_dir).resolve()),
                       "archive": str(m.archive.resolve()), "name": f"{study.name}_{m.name}"},
                      indent=1, default=str)
    write_text(spec, text)
    return MemberJob(m.name, str(spec.resolve()), str(m.archive.resolve()), str((folder / f"{m.name}.log").resolve()),
                     study.options.ranks, study.options.threads)


def member_command(job: MemberJob, python: str | None = None) -> list[str]:
    """The member's command line (mpirun from the interpreter's folder when ranks > 1)."""
    py = python or sys.executable
    cmd = [py, "-m", "rubblebridge.pipeline.member", job.spec]
    if job.ranks > 1:
        here = str(Path(py).parent)
        mpirun = shutil.which("mpirun", path=here + os.pathsep + os.environ.get("PATH", ""))
        if mpirun is None:
            raise MemberFailed(f"{job.name}: ranks = {job.ranks} needs mpirun (not found beside {py} or on PATH)")
        cmd = [mpirun, "-np", str(job.ranks)] + cmd
    return cmd


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except OSError:
        pass


def _where() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"local:{socket.gethostname()}:{os.getpid()}"


def _tail(path: str, n: int = 12) -> str:
    try:
        lines = Path(path).read_text(errors="replace").replace("\r", "\n").splitlines()
    except OSError:
        return ""
    return " | ".join(x.strip() for x in lines[-n:] if x.strip())[-1500:]


def run_member(job: MemberJob) -> dict:
    """Run one member's process to the end (the function every executor calls, on any worker).
    Returns {"summaries", "worker", "wall_s"}; MemberFailed when the process fails."""
    from ..archive import Archive

    env = {**os.environ, **{k: str(job.threads) for k in THREAD_VARS}}
    t0 = time.perf_counter()
    Path(job.log).parent.mkdir(parents=True, exist_ok=True)
    with open(job.log, "ab") as out:
        out.write(f"--- {time.strftime('%Y-%m-%dT%H:%M:%S')} on {_where()}\n".encode())
        out.flush()
        proc = subprocess.Popen(member_command(job), stdout=out, stderr=subprocess.STDOUT, env=env,
                                preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
        try:
            rc = proc.wait()
        except BaseException:
            proc.kill()
            raise
    if rc != 0:
        raise MemberFailed(f"member {job.name}: exit status {rc}; log {job.log}: {_tail(job.log)}")
    return {"summaries": Archive(job.archive).summaries(), "worker": _where(), "wall_s": time.perf_counter() - t0}


# ------------------------------------------------------------------------------ executors


def run_local(jobs: list[MemberJob], processes: int) -> Iterator[tuple[MemberJob, dict | None, BaseException | None]]:
    """Members ``processes`` at a time on this machine; yields (job, result, error) as they end."""
    with cf.ThreadPoolExecutor(max_workers=max(1, processes), thread_name_prefix="member") as ex:
        futs = {ex.submit(run_member, j): j for j in jobs}
        for fut in cf.as_completed(futs):
            try:
                yield futs[fut], fut.result(), None
            except Exception as e:   # one failed member must not stop the others
                yield futs[fut], None, e


def dask_client(study: Study, scheduler: str | None = None, cluster: str = "local"):
    """(client, resources) for a study: a scheduler by address, a dask-jobqueue cluster
    (``[study.jobqueue]``), or an embedded LocalCluster with ``processes`` workers. ``resources``
    is what each member asks for (one member per worker on clusters we start)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:   # pragma: no cover - a dependency of rubblebridge
        raise InputError(f"--executor dask needs dask distributed ({e})") from None
    for name in ("distributed", "dask_jobqueue"):   # the scheduler's chatter; our own log says what runs where
        if logging.getLogger(name).getEffectiveLevel() < logging.WARNING:
            logging.getLogger(name).setLevel(logging.WARNING)
    if scheduler:
        return Client(scheduler), None
    if cluster in ("slurm", "pbs"):
        jq = jobqueue_cluster(study, cluster)
        jq.adapt(minimum_jobs=0, maximum_jobs=study.jobqueue.max_jobs)
        return Client(jq), {"member": 1}
    lc = LocalCluster(n_workers=study.options.processes, threads_per_worker=1, processes=True,
                      resources={"member": 1}, dashboard_address=":0", silence_logs=logging.WARNING)
    return Client(lc), {"member": 1}


def run_dask(jobs: list[MemberJob], client, resources: dict | None, retries: int
             ) -> Iterator[tuple[MemberJob, dict | None, BaseException | None]]:
    """Members submitted to a Dask client; yields (job, result, error) as they end."""
    from distributed import as_completed

    log.info("dask: %d members on %s (dashboard %s)", len(jobs), client.scheduler.address if client.scheduler
             else "?", client.dashboard_link)
    futs = {client.submit(run_member, j, key=f"member-{j.name}-{abs(hash(j.spec)) % 10**8}", pure=False,
                          retries=retries, resources=resources): j for j in jobs}
    for fut in as_completed(list(futs)):
        try:
            yield futs[fut], fut.result(), None
        except Exception as e:
            yield futs[fut], None, e


def jobqueue_cluster(study: Study, system: str):
    """The dask-jobqueue cluster of a study: one batch job per worker, one member per worker at a
    time, each job holding ``ranks`` MPI tasks of ``threads`` cores (``[study.jobqueue]``)."""
    from dask_jobqueue import PBSCluster, SLURMCluster

    jq, o = study.jobqueue, study.options
    logs = study.output_dir / "members" / "jobs"
    common = dict(cores=o.ranks * o.threads, processes=1, memory=jq.memory, walltime=jq.walltime,
                  queue=jq.queue or None, account=jq.account or None, job_name=f"rb-{study.name}"[:60],
                  worker_extra_args=["--resources", "member=1"], log_directory=str(logs),
                  python=jq.python or sys.executable, job_script_prologue=list(jq.prologue))
    if system == "slurm":
        return SLURMCluster(job_directives_skip=["-n 1", "--cpus-per-task"],
                            job_extra_directives=[f"--ntasks={o.ranks}", f"--cpus-per-task={o.threads}",
                                                  *jq.directives], **common)
    if system == "pbs":
        return PBSCluster(resource_spec=jq.resource_spec or f"select=1:ncpus={o.ranks * o.threads}:"
                                                          f"mpiprocs={o.ranks}:mem={jq.memory.replace(' ', '')}",
                          job_extra_directives=list(jq.directives), **common)
    raise InputError(f"--cluster {system!r}: must be one of {', '.join(CLUSTERS)}")


def job_script(study: Study, system: str) -> str:
    """The batch script the study would submit for each worker (nothing is submitted)."""
    c = jobqueue_cluster(study, system)
    try:
        return c.job_script()
    finally:
        c.close()
