"""Hook specifications: the reference documentation of the plugin interface.

A plugin is any module or object with functions marked ``@rubblebridge.hookimpl``
(only marked functions count). Plugins are found through the ``rubblebridge``
entry-point group, exactly like the default plugins in ``plugins/``::

    # pyproject.toml of a third-party package
    [project.entry-points.rubblebridge]
    mygrav = "mygrav_plugin"

    # mygrav_plugin.py
    import rubblebridge
    from rubblebridge.backends import GravityBackend, GravityOptions

    class MyGravity(GravityBackend):
        name = "mygrav"
        ...

    @rubblebridge.hookimpl
    def rubblebridge_add_backends(register):
        register.add_gravity(MyGravity)

Roles (see :mod:`rubblebridge.backends` for the base class of each; the backends the
shipped plugins register, for orientation only: ``rubblebridge backends`` lists what is
installed, and a table without ``backend =`` gets the available backend of its role with
the highest ``default_priority``, a class attribute the plugins declare):

============= ===================================================== =========================
role          does                                                   shipped backends
============= ===================================================== =========================
aggregator    pebbles -> settled gravitational aggregate             ``rebound``
filler        excised aggregate -> SPH particle body                 ``lattice``
solver        impact setup -> trajectory (snapshots in the archive)  ``lammps-rubble``,
                                                                     ``lammps-smd``,
                                                                     ``lammps-peri``,
                                                                     ``reference``
gravity       positions, masses -> accelerations, potentials (SI)    ``kdtree``, ``direct``
reaccumulator fragments + free particles after the impact, as        ``rebound``
              spheres -> gravitational re-accumulation (Q*_D)
============= ===================================================== =========================

A plugin may also add ``rubblebridge`` subcommands (:func:`rubblebridge_add_commands`).

Where the contract lives (everything a plugin author needs, SI units throughout):

* :mod:`rubblebridge.backends` — the role bases (``AggregatorBackend``, ``FillerBackend``,
  ``SolverBackend``, ``GravityBackend``, ``ReaccumulatorBackend``); the options bases a
  backend's ``Options`` must derive from (``FillerOptions``: ``dx``, ``h_factor``/``h``,
  ``site_volume()``, ``expected_porosity()``; ``SolverOptions``; ``GravityOptions``;
  ``ReaccumulatorOptions``; the registry refuses a class that does not, naming it);
  ``StageContext``; ``check_particles``; ``SolverBackend.verify_options``; ``Unsupported``
  (re-exported).
* :mod:`rubblebridge.model` — the frozen stage data: ``PebbleSet``, ``Aggregate``,
  ``Excised``, ``Material``, ``Body``, ``ImpactSetup``, ``Snapshot``, ``SolverResult``
  (``HandOff``/``Reaccumulation`` of the reaccumulator role: :mod:`rubblebridge.reaccumulate`).
* :mod:`rubblebridge.errors` — what a backend raises: ``InputError`` (bad input, exit 2),
  ``Unsupported`` (cannot express the request: a skip in ``verify``, exit 2 elsewhere),
  ``SolverError`` (an engine failed, exit 1); ``PluginError`` is what the host raises.
* :mod:`rubblebridge.options` — ``Options`` and ``opt`` (validated fields).
* :mod:`rubblebridge.testing` — the conformance test bases of each role.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping

import pluggy

if TYPE_CHECKING:  # pragma: no cover
    from .registers import BackendRegister, CommandRegister

hookspec = pluggy.HookspecMarker("rubblebridge")
hookimpl = pluggy.HookimplMarker("rubblebridge")


@hookspec
def rubblebridge_add_backends(register: "BackendRegister") -> None:
    """Register backend classes for the five roles.

    Call ``register.add_aggregator(cls)``, ``register.add_filler(cls)``,
    ``register.add_solver(cls)``, ``register.add_gravity(cls)`` or
    ``register.add_reaccumulator(cls)`` (or
    ``register.add(cls)``; the role is read from ``cls.role``). A class whose
    ``requires`` modules do not import is still registered and listed as
    unavailable, with the missing module, so users learn what to install.
    """


@hookspec
def rubblebridge_add_commands(commands: "CommandRegister") -> None:
    """Add subcommands to the ``rubblebridge`` command line.

    Call ``commands.add(name, configure, main, help="...")``: ``configure(parser)`` adds the
    command's arguments to its ``argparse`` parser (it runs whenever the command line is
    built, so keep it light and import engines inside ``main``); ``main(args) -> int``
    runs the command and returns its exit status. Raise
    :class:`~rubblebridge.errors.InputError` for bad input (exit 2, one line) and another
    :class:`~rubblebridge.errors.RubbleBridgeError` for a runtime failure (exit 1). A name
    already taken by a host command or another plugin is a
    :class:`~rubblebridge.errors.PluginError` naming both; a plugin whose hook or
    ``configure`` fails leaves its command reporting that, the other commands unaffected::

        @rubblebridge.hookimpl
        def rubblebridge_add_commands(commands):
            commands.add("export", configure_export, main_export, help="export a run as ...")
    """


@hookspec
def rubblebridge_stage_finished(stage: str, summary: Mapping[str, Any], archive: str) -> None:
    """Called after a pipeline stage has written its output to the archive.

    ``stage`` is one of ``pebbles``, ``aggregate``, ``excise``, ``fill``,
    ``impact``, ``analysis``, ``reaccumulate`` (only when on); ``summary`` the flat stage summary (units in the
    key names); ``archive`` the path of the run archive (HDF5).
    """
