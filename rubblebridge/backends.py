"""Base classes of the five backend roles.

A backend class declares

* ``role`` — one of :data:`ROLES` (set by the role base class),
* ``name`` — the name users write in a run file (``backend = "kdtree"``),
* ``requires`` — modules it needs to import (optional dependencies); while one
  is missing the backend is listed as unavailable with that module,
* ``Options`` — a frozen :class:`~rubblebridge.options.Options` dataclass that
  rejects unknown keys, deriving from the options base of its role
  (:class:`GravityOptions`, :class:`FillerOptions`, :class:`SolverOptions`,
  :class:`ReaccumulatorOptions`; aggregators: :class:`~rubblebridge.options.Options`),
  whose fields the host relies on; the registry refuses a class that breaks this,
* ``default_priority`` — optional: a backend that declares an int may be the default of
  its role; a run-file table without ``backend =`` gets the available backend of the role
  with the highest priority (None, the default: only when named).

It is built with ``cls(options)``; :func:`rubblebridge.backend` does that from
keyword arguments. Units are SI at every interface.
"""

from __future__ import annotations

import abc
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, ClassVar

import numpy as np

from .constants import G_SI  # noqa: F401 (re-exported for plugins: m^3 kg^-1 s^-2)
from .errors import InputError, Unsupported  # noqa: F401 (Unsupported: what a solver raises)
from .options import Options, opt

if TYPE_CHECKING:  # pragma: no cover
    from .model import (Aggregate, Body, Excised, HandOff, ImpactSetup, Material, PebbleSet, Reaccumulation, Snapshot,
                        SolverResult)

ROLES = ("aggregator", "filler", "solver", "gravity", "reaccumulator")


class Backend(abc.ABC):
    role: ClassVar[str]
    name: ClassVar[str]
    requires: ClassVar[tuple[str, ...]] = ()
    Options: ClassVar[type[Options]] = Options
    #: rank among the role's defaults (highest available wins); None: never a default
    default_priority: ClassVar[int | None] = None

    def __init__(self, options: Options | None = None, **kwargs: Any):
        if options is None:
            options = self.Options.from_mapping(kwargs, where=self.role)
        elif kwargs:
            raise TypeError("pass either an Options instance or keyword options, not both")
        if not isinstance(options, self.Options):
            raise InputError(f"{self.role} backend {self.name!r} needs {self.Options.__name__}, "
                             f"got {type(options).__name__}")
        self.options = options

    def __repr__(self) -> str:
        return f"<{self.role} backend {self.name!r} {self.options}>"


# --------------------------------------------------------------------------- context


@dataclass
class StageContext:
    """What a long-running stage gets besides its inputs (its fields, in order):

    * ``workdir`` — a directory beside the archive where the stage may keep checkpoint
      files (REBOUND SimulationArchive, LAMMPS restart files); it survives a crash.
    * ``seed`` — the run's seed for this stage; :meth:`rng` draws from it.
    * ``resume`` — True when an interrupted run is being resumed (look in ``workdir``).
    * ``progress`` — show a progress bar.
    * ``log`` — the logger to use (``logging``, never print).
    * ``snapshot_sink`` — solvers call it with each :class:`~rubblebridge.model.Snapshot`
      at their output cadence; the host appends it to the archive atomically.
    * ``last_snapshot`` — on resume, the last snapshot in the archive (else None).
    * ``should_stop`` — solvers call it after each snapshot they emit (on rank 0 with the
      snapshot, elsewhere with None; share rank 0's answer); a reason string (e.g.
      ``"converged"``) ends the run there (``stop_reason`` in the summary), None goes on.
    """

    workdir: Path
    seed: int = 0
    resume: bool = False
    progress: bool = True
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("rubblebridge"))
    snapshot_sink: Callable[["Snapshot"], None] | None = None
    last_snapshot: "Snapshot | None" = None
    should_stop: "Callable[[Snapshot | None], str | None] | None" = None

    def rng(self, stream: int = 0) -> np.random.Generator:
        """A reproducible generator for this stage (same seed, same numbers)."""
        return np.random.default_rng([self.seed, stream])


# --------------------------------------------------------------------------- gravity


@dataclass(frozen=True)
class GravityOptions(Options):
    """Options every gravity backend understands.

    Softened pair force F_ij = G m_i m_j x_ij / (|x_ij|^2 + softening)^(3/2)
    (Plummer form; ``softening`` = zeta in m^2).
    """

    G: float = opt(G_SI, gt=0.0, doc="gravitational constant", unit="m^3 kg^-1 s^-2")
    softening: float = opt(1e-9, ge=0.0, doc="Plummer softening zeta (m^2)", unit="m^2")
    t_ramp: float = opt(1e-3, ge=0.0, doc="gravity ramp time; factor min(1, t/t_ramp)", unit="s")


class GravityBackend(Backend):
    """Self-gravity: ``compute(positions, masses) -> (accelerations, potentials)``.

    positions (N,3) m, masses (N,) kg; returns accelerations (N,3) m s^-2 and
    specific potentials (N,) J/kg (potential of each particle due to all others).
    """

    role = "gravity"
    Options = GravityOptions
    #: True when compute() is the exact softened pairwise sum (no approximation), equal to
    #: :func:`rubblebridge.physics.gravity.direct_sum` to round-off; the verification
    #: problems run their engines with such a backend (``rubblebridge.verify.gravity``)
    exact: ClassVar[bool] = False

    @abc.abstractmethod
    def compute(self, positions: np.ndarray, masses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fresh evaluation (no state kept between calls)."""

    def compute_on(self, positions: np.ndarray, masses: np.ndarray, targets: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """Fresh field of all particles on the subset ``targets`` (k,) int indices:
        accelerations (k, 3) m s^-2 and potentials (k,) J/kg in the order of ``targets``.
        Default: the full :meth:`compute`, sliced. A backend that overrides this must give
        each target the same bits as the full evaluation (so a field split over MPI ranks
        does not depend on the number of ranks)."""
        tg = check_targets(targets, np.shape(positions)[0])
        acc, pot = self.compute(positions, masses)
        return acc[tg], pot[tg]

    def evaluate(self, positions: np.ndarray, masses: np.ndarray, t: float | None = None,
                 targets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per-step evaluation for time integration: may reuse state between calls
        (tree reuse) and applies the ramp factor min(1, t / t_ramp) when t is given.
        With ``targets`` only those particles' rows (as :meth:`compute_on`)."""
        if targets is None:
            acc, pot = self.compute(positions, masses)
        else:
            acc, pot = self.compute_on(positions, masses, targets)
        f = self.ramp(t)
        if f != 1.0:
            acc = acc * f
            pot = pot * f
        return acc, pot

    def ramp(self, t: float | None) -> float:
        if t is None or self.options.t_ramp <= 0.0:
            return 1.0
        return float(min(1.0, max(0.0, t / self.options.t_ramp)))

    def reset(self) -> None:
        """Forget any state kept by :meth:`evaluate`."""


def check_particles(positions: Any, masses: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate (N,3) positions and (N,) masses at an API boundary."""
    x = np.ascontiguousarray(positions, dtype=np.float64)
    m = np.ascontiguousarray(masses, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise InputError(f"positions: shape {x.shape}: must be (N, 3)")
    if m.shape != (x.shape[0],):
        raise InputError(f"masses: shape {m.shape}: must be ({x.shape[0]},) to match positions")
    if not np.all(np.isfinite(x)):
        raise InputError("positions: contain NaN or inf")
    if not np.all(np.isfinite(m)) or np.any(m < 0):
        raise InputError("masses: must be finite and >= 0")
    return x, m


def check_targets(targets: Any, n: int) -> np.ndarray:
    """Validate target indices (k,) into n particles at an API boundary; returns int64."""
    tg = np.asarray(targets)
    if tg.ndim != 1 or (tg.size and not np.issubdtype(tg.dtype, np.integer)):
        raise InputError(f"targets: shape {tg.shape}, dtype {tg.dtype}: must be (k,) integer indices")
    tg = tg.astype(np.int64, copy=False)
    if tg.size and (tg.min() < 0 or tg.max() >= n):
        raise InputError(f"targets: indices in [{tg.min()}, {tg.max()}]: must lie in [0, {n - 1}]")
    return tg


# --------------------------------------------------------------------------- aggregator


class AggregatorBackend(Backend):
    """Pebbles -> settled aggregate (self-gravity + hard-sphere collisions)."""

    role = "aggregator"

    @abc.abstractmethod
    def aggregate(self, pebbles: "PebbleSet", ctx: StageContext) -> "Aggregate":
        ...


# --------------------------------------------------------------------------- filler


@dataclass(frozen=True, kw_only=True)
class FillerOptions(Options):
    """Options every filler backend understands: the resolution the host relies on.

    The host reads ``dx`` (pebble resolution check, particle-count estimate, smallest
    projectile), :attr:`h` (the excision's default contact gap), :meth:`site_volume` and
    :meth:`expected_porosity` (particle-count estimate before a run). A filler's bodies
    should have ``Body.spacing == dx`` and ``Body.h == h``. Keyword-only, so a subclass
    may add required fields.
    """

    dx: float = opt(gt=0.0, doc="particle spacing", unit="m")
    h_factor: float = opt(1.0, gt=0.0, le=4.0, doc="smoothing length h = h_factor * dx", unit="1")

    @property
    def h(self) -> float:
        """Smoothing length h = h_factor * dx, m."""
        return self.h_factor * self.dx

    def site_volume(self) -> float:
        """Volume of one particle site of a fully dense fill, m^3 (default dx^3)."""
        return self.dx**3

    def expected_porosity(self) -> float:
        """Fraction of the shape's volume the fill is expected to leave empty (for particle
        counts estimated before a run); default 0."""
        return 0.0


class FillerBackend(Backend):
    """Excised aggregate -> SPH particle body of the target."""

    role = "filler"
    Options = FillerOptions

    @abc.abstractmethod
    def fill(self, excised: "Excised", material: "Material", ctx: StageContext) -> "Body":
        ...


# --------------------------------------------------------------------------- solver


@dataclass(frozen=True)
class SolverOptions(Options):
    """Options every solver backend understands."""

    t_end: float = opt(1e-3, gt=0.0, doc="simulated time to stop at (with stop_when_converged: the cap)",
                       unit="s")
    n_snapshots: int = opt(10, ge=1, doc="snapshots written to the archive (plus the initial state)")
    cfl: float = opt(0.3, gt=0.0, le=1.0, doc="Courant number C_cfl in dt = C h / (c + |v|)")
    max_steps: int = opt(1_000_000, ge=1, doc="hard limit on time steps")
    stop_when_converged: bool = opt(False, doc="stop before t_end once the outcome has converged: damaged mass, "
                                               "largest remnant and fragment set unchanged, damage field frozen "
                                               "and largest remnant rigid over the window "
                                               "(rubblebridge.analysis.converge)")
    converge_window: float = opt(1.0, gt=0.0, le=1000.0, doc="shortest convergence window in sound-crossing "
                                                              "times R_equiv / C1 of the target")
    converge_tol: float = opt(0.01, gt=0.0, lt=1.0, doc="largest change of the damaged mass fraction (absolute) "
                                                        "and of M_lr (relative) over the window")
    converge_window_fraction: float = opt(0.25, ge=0.0, lt=1.0,
                                          doc="the window is at least this fraction of the elapsed time "
                                              "(0: converge_window alone; measured: t/8 misses creeping damage)")
    converge_damage_step: float = opt(1e-3, gt=0.0, le=1.0, doc="growth of D over the window that counts "
                                                                  "a particle as still being damaged")
    converge_damage_tol: float = opt(1e-3, ge=0.0, lt=1.0,
                                     doc="largest target mass fraction still being damaged over the window "
                                         "(0: no damage-field criterion)")
    converge_horizon: float = opt(5.0, ge=1.0, le=1000.0,
                                  doc="rigid-remnant criterion: the largest remnant's internal speed (beyond "
                                      "its rigid-body motion; the speed exceeded by converge_tol of its mass) "
                                      "must not open the link slack (link factor - 1) dx before horizon x t "
                                      "(1: off)")
    converge_neck_tol: float = opt(0.01, ge=0.0, lt=1.0,
                                   doc="thinnest-bridge criterion: no particle of the largest remnant with "
                                       "0 < D < 1 may alone hold more than this target mass fraction (0: off)")


class SolverBackend(Backend):
    """Impact setup -> trajectory. Writes snapshots through ``ctx.snapshot_sink``.

    ``gravity`` is a configured :class:`GravityBackend` or None (no self-gravity).
    On resume ``ctx.last_snapshot`` holds the last snapshot in the archive.
    """

    role = "solver"
    Options = SolverOptions
    #: True for the engine that implements the host's material model (rubblebridge.physics)
    #: directly: ``rubblebridge verify`` runs it by default and ``crossval`` compares the
    #: other engines with it (``rubblebridge.verify.reference_engine``)
    reference_engine: ClassVar[bool] = False
    #: measured cost of one particle step in core-seconds (with k-D tree gravity), for the cost a
    #: ``rubblebridge study --dry-run`` estimates; None: unmeasured (the host's default is used)
    particle_step_core_s: ClassVar[float | None] = None

    @abc.abstractmethod
    def run(self, setup: "ImpactSetup", gravity: GravityBackend | None, ctx: StageContext) -> "SolverResult":
        ...

    @classmethod
    def verify_options(cls, problem: str, overrides: dict) -> dict:
        """The options (a mapping for ``cls.Options.from_mapping``) to build this solver with
        for verification problem ``problem`` (``rubblebridge verify``).

        ``overrides`` holds the problem's keys: those of :class:`SolverOptions` and the verify
        keys ``damping_time`` (s), ``alpha``, ``beta`` (:mod:`rubblebridge.verify.base`). An
        engine may override this to rename them to its own options, drop what it need not
        set, add its own, or raise :class:`~rubblebridge.errors.Unsupported` when it cannot
        express the problem (recorded as a skip). Default: the overrides unchanged (a copy).
        """
        return dict(overrides)


# --------------------------------------------------------------------------- reaccumulator


@dataclass(frozen=True)
class ReaccumulatorOptions(Options):
    """Options every re-accumulation backend understands (the ``[reaccumulate]`` table)."""

    enabled: bool = opt(True, doc="run the reaccumulate stage (a [reaccumulate] table switches it on; "
                                  "false keeps the table but skips the stage)")
    t_ff_multiple: float = opt(10.0, gt=0.0, doc="simulated time in free-fall times of the target, "
                                                 "t_ff = sqrt(R^3 / (G M)) (R: its volume-equivalent radius)",
                               unit="t_ff")
    density: float = opt(0.0, ge=0.0, doc="density giving each sphere its volume-equivalent radius "
                                          "r = (3 m / (4 pi rho))^(1/3); 0: the SPH particles' own density "
                                          "(the material's, sum of m/rho per fragment)", unit="kg/m^3")
    G: float = opt(G_SI, gt=0.0, doc="gravitational constant", unit="m^3 kg^-1 s^-2")


class ReaccumulatorBackend(Backend):
    """End state of an impact as spheres (a :class:`~rubblebridge.model.HandOff`) ->
    their gravitational re-accumulation (a :class:`~rubblebridge.model.Reaccumulation`)."""

    role = "reaccumulator"
    Options = ReaccumulatorOptions

    @abc.abstractmethod
    def reaccumulate(self, handoff: "HandOff", ctx: StageContext) -> "Reaccumulation":
        ...


# --------------------------------------------------------------------------- contract check

#: the base class of each role
ROLE_BASES: dict[str, type[Backend]] = {"aggregator": AggregatorBackend, "filler": FillerBackend,
                                        "solver": SolverBackend, "gravity": GravityBackend,
                                        "reaccumulator": ReaccumulatorBackend}


def contract_problem(cls: type) -> str | None:
    """Why backend class ``cls`` breaks its role's contract (None when it keeps it): it must
    derive from its role's base and its ``Options`` from that base's options class (the
    fields the host reads, e.g. :class:`FillerOptions` ``dx``, ``h_factor``)."""
    base = ROLE_BASES.get(getattr(cls, "role", None))
    if base is None:
        return None  # the registry reports an unknown role itself
    if not (isinstance(cls, type) and issubclass(cls, base)):
        return f"{getattr(cls, '__name__', cls)!r} does not derive from rubblebridge.backends.{base.__name__}"
    opts, need = getattr(cls, "Options", None), base.Options
    if not (isinstance(opts, type) and issubclass(opts, need)):
        name = getattr(opts, "__qualname__", repr(opts))
        return (f"{cls.__name__}.Options = {name} does not derive from rubblebridge.backends.{need.__name__} "
                f"(the {base.role} options the host relies on)" if need is not Options else
                f"{cls.__name__}.Options = {name} is not a rubblebridge.options.Options dataclass")
    return None
