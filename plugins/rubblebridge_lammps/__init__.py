"""LAMMPS solver backends, run through the LAMMPS Python API: ``lammps-rubble`` (the
published material model of MODEL.md §7-8 as a compiled LAMMPS plugin, ``src/``; the default
solver), ``lammps-smd`` (MACHDYN SPH: ULSPH default, TLSPH, for comparison) and
``lammps-peri`` (peridynamics: PMB default, LPS).

Self-gravity from any gravity backend through ``fix external pf/callback``
(gathered across MPI ranks). The material mapping and its approximations are in
MAPPING.md. This module imports fast: LAMMPS is loaded inside ``run``.
"""

from __future__ import annotations

import rubblebridge
from rubblebridge.backends import SolverBackend
from rubblebridge.errors import Unsupported

from .options import LammpsPeriOptions, LammpsRubbleOptions, LammpsSmdOptions


def _unsupported(setup):
    """Raise Unsupported for what LAMMPS cannot express."""
    if setup.dimension != 3:
        raise Unsupported(f"dimension = {setup.dimension}: the LAMMPS backends run 3-D problems only")


class _LammpsSolver(SolverBackend):
    requires = ("mpi4py", "lammps")
    engine = ""

    def run(self, setup, gravity, ctx):
        """Run the impact; snapshots go to ``ctx.snapshot_sink`` (rank 0). SI units."""
        _unsupported(setup)
        from .engine import Runner

        return Runner(self.engine, self.options, setup, gravity, ctx).run()


def _verify_common(problem: str, overrides: dict) -> dict:
    o = dict(overrides)
    if o.pop("damping_time", 0.0):
        raise Unsupported(f"{problem}: velocity damping (damping_time) is not available in the LAMMPS backends")
    return o


class LammpsSmd(_LammpsSolver):
    """MACHDYN SPH (``smd/ulsph`` default, ``smd/tlsph``) with fix smd/adjust_dt time stepping."""

    name = "lammps-smd"
    engine = "smd"
    #: lammps-rubble's cost times 7.5e5 / 4.4e5 particle steps/s (benchmarks/lammps_rubble.py, docs/benchmarks.md)
    particle_step_core_s = 2.0 / 9.19e5 * 7.5 / 4.4
    default_priority = 10  # the default while lammps-rubble is unavailable
    Options = LammpsSmdOptions

    @classmethod
    def verify_options(cls, problem: str, overrides: dict) -> dict:
        """Verify keys -> options of the default engine (ULSPH). TLSPH *EOS_SHOCK results are
        in MAPPING.md (TLSPH does not run the piston column)."""
        o = _verify_common(problem, overrides)
        alpha = o.pop("alpha", None)
        o.pop("beta", None)   # ULSPH has no quadratic term
        if alpha is not None:
            o["q1"] = alpha
        return o


class LammpsPeri(_LammpsSolver):
    """PERI peridynamics (``peri/pmb`` default, ``peri/lps``), fixed time step."""

    name = "lammps-peri"
    engine = "peri"
    Options = LammpsPeriOptions

    @classmethod
    def verify_options(cls, problem: str, overrides: dict) -> dict:
        o = _verify_common(problem, overrides)
        o.pop("alpha", None)
        o.pop("beta", None)
        if problem.startswith("planar_shock"):
            raise Unsupported(f"{problem}: PERI has no EOS: its linear bond solid cannot follow the Hugoniot "
                              "Us = C1 + S1 up (a front would run at its c_L) and it reports no pressure")
        if problem == "lithostatic_sphere":
            raise Unsupported(f"{problem}: the problem's material is a fluid (no shear strength); PMB is an elastic "
                              "solid with Poisson ratio 1/4 and reports no pressure")
        return o


class LammpsRubble(_LammpsSolver):
    """The full material model (Mie-Grueneisen, Collins, Ivanov, erosion, corrected gradient) as a
    compiled LAMMPS plugin (pair + fix ``rubble/sph``); one discretisation with ``reference``."""

    name = "lammps-rubble"
    #: the quickstart (6957 particles, kdtree gravity): 9.19e5 particle steps/s on 2 threads (2026-12-24)
    particle_step_core_s = 2.0 / 9.19e5
    engine = "rubble"
    default_priority = 20  # the default solver (above lammps-smd)
    Options = LammpsRubbleOptions

    @classmethod
    def unavailable_reason(cls) -> str | None:
        """The plugin is built on first use: without a C++ compiler (and no build cached) the
        backend is unavailable; lammps-smd is the fallback."""
        from .build import unavailable_reason

        why = unavailable_reason()
        return None if why is None else f"{why}; fall back to solver.backend = 'lammps-smd'"

    def run(self, setup, gravity, ctx):
        """Run the impact (builds the plugin on first use); snapshots go to ``ctx.snapshot_sink``."""
        _unsupported(setup)
        from rubblebridge.errors import InputError

        from .build import PluginBuildError, plugin_path
        from .rubble import RubbleRunner

        try:
            path = plugin_path()
        except PluginBuildError as e:
            raise InputError(f"solver.backend = 'lammps-rubble': {e}; fall back to "
                             "solver.backend = 'lammps-smd'") from None
        return RubbleRunner(self.options, setup, gravity, ctx, path).run()

    @classmethod
    def verify_options(cls, problem: str, overrides: dict) -> dict:
        """The verify keys are this engine's own options (alpha, beta); no velocity damping."""
        return _verify_common(problem, overrides)


@rubblebridge.hookimpl
def rubblebridge_add_backends(register):
    register.add_solver(LammpsRubble)
    register.add_solver(LammpsSmd)
    register.add_solver(LammpsPeri)


@rubblebridge.hookimpl
def rubblebridge_add_commands(commands):
    from . import cli

    commands.add_export("lammps", cli.configure_export, cli.main_export,
                        help="a run file as a LAMMPS data file + input script (runs without Python)")
    commands.add("import", cli.configure_import, cli.main_import, help="turn LAMMPS dumps into a run archive")
