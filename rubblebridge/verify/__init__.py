"""``rubblebridge verify``: engine-independent verification problems with analytic answers.

API (see :mod:`rubblebridge.verify.base`)::

    from rubblebridge.verify import run_suite, run_problem, PROBLEMS, Record, Skipped, Unsupported
    records = run_suite("reference")                 # all problems
    records = run_problem("planar_shock_1kms", "lammps-smd")
    reference_engine()                               # the solver declaring reference_engine = True
"""

from .base import (PROBLEMS, Problem, Record, Skipped, Unsupported, all_passed, get_problem, make_solver,
                   reference_engine, register, run_problem, run_suite)
from . import catalogue  # noqa: E402,F401  (registers the built-in problems in suite order)

__all__ = ["PROBLEMS", "Problem", "Record", "Skipped", "Unsupported", "all_passed", "get_problem",
           "make_solver", "reference_engine", "register", "run_problem", "run_suite"]
