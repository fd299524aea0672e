"""Workflows over many runs: studies (matrices, scatters, series, sets), their executors and reports.

A *study file* is a run file with a ``[study]`` table (:mod:`rubblebridge.pipeline.study`);
``rubblebridge study FILE`` plans its members (:mod:`~rubblebridge.pipeline.sharing` runs the
stages members share once), runs them on an executor (:mod:`~rubblebridge.pipeline.executors`:
local processes or Dask distributed), and writes a report
(:mod:`~rubblebridge.pipeline.report`) with the thesis's numbers beside ours
(:mod:`~rubblebridge.pipeline.thesis`). ``--dry-run`` prints the plan and its cost
(:mod:`~rubblebridge.pipeline.cost`).
"""
