"""The verification framework: engine-independent problems with analytic answers.

A :class:`Problem` builds an :class:`~rubblebridge.model.ImpactSetup` (plus
solver option overrides and an optional gravity backend) that every engine can
run, and turns the snapshots of the run into :class:`Record` s that compare a
measured value with the analytic one. Problems are defined once; the engine is
chosen by name (``rubblebridge.backend("solver", engine, ...)``).

An engine that cannot express a problem says so: the problem's ``setup`` or the
engine's ``run`` raises :class:`Unsupported` (reason in the message) and the
suite records a :class:`Skipped` entry: neither a pass nor a failure
(``passed`` is None; JSON ``"skipped": true, "passed": null``).

Option overrides returned by ``Problem.setup`` use the keys of
:class:`~rubblebridge.backends.SolverOptions` (``t_end``, ``n_snapshots``,
``cfl``, ``max_steps``) and these *verify keys*, which the ``reference``
engine understands natively:

* ``damping_time`` (s): velocity damping dv/dt -= v / damping_time for
  quasi-static relaxation; 0 = off (no built-in problem uses it at present);
* ``alpha``, ``beta``: Monaghan artificial viscosity coefficients.

Another engine maps them to its own options by overriding
:meth:`~rubblebridge.backends.SolverBackend.verify_options` (the default returns
the overrides unchanged), which returns the options to build that engine with
(it may raise :class:`Unsupported`).
"""

from __future__ import annotations

import abc
import dataclasses
import logging
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Iterable

from ..backends import GravityBackend, StageContext
from ..errors import Unsupported  # noqa: F401 (re-exported: a problem or engine raises it)

if TYPE_CHECKING:  # pragma: no cover
    from ..model import ImpactSetup, Material, Snapshot, SolverResult

log = logging.getLogger("rubblebridge.verify")


@dataclass(frozen=True)
class Record:
    """One checked quantity. rel_error = |value - expected| / scale (scale =
    |expected| unless the problem states another, e.g. for conserved
    quantities whose expected change is 0); passed = rel_error <= tolerance."""

    problem: str
    quantity: str
    value: float
    expected: float
    rel_error: float
    tolerance: float
    passed: bool
    note: str = ""

    @classmethod
    def compare(cls, problem: str, quantity: str, value: float, expected: float, tolerance: float,
                scale: float | None = None, note: str = "") -> "Record":
        value, expected = float(value), float(expected)
        s = abs(expected) if scale is None else abs(float(scale))
        if not math.isfinite(value):
            rel = math.inf
        elif s == 0.0:
            rel = 0.0 if value == expected else math.inf
        else:
            rel = abs(value - expected) / s
        return cls(problem, quantity, value, expected, rel, float(tolerance), bool(rel <= tolerance), note)

    @property
    def skipped(self) -> bool:
        return False

    def to_dict(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return x if math.isfinite(x) else None

        d = {"problem": self.problem, "quantity": self.quantity, "value": num(self.value),
             "expected": num(self.expected), "rel_error": num(self.rel_error),
             "tolerance": self.tolerance, "passed": self.passed, "skipped": False}
        if self.note:
            d["note"] = self.note
        return d


@dataclass(frozen=True)
class Skipped:
    """A problem the engine cannot express: neither passed nor failed (``passed`` is
    None, JSON ``"skipped": true, "passed": null``); it never counts as a pass."""

    problem: str
    reason: str

    passed: ClassVar[None] = None
    skipped: ClassVar[bool] = True
    quantity: ClassVar[str] = "-"

    def to_dict(self) -> dict[str, Any]:
        return {"problem": self.problem, "skipped": True, "reason": self.reason, "passed": None}


class Problem(abc.ABC):
    """A verification problem with an analytic answer.

    Subclasses set ``name`` and implement :meth:`setup` and :meth:`evaluate`.
    A problem that needs no solver run (``kernel``) overrides :meth:`run`.
    Instances may keep state between ``setup`` and ``evaluate`` (e.g. the
    gravity backend they built).
    """

    name: ClassVar[str]
    #: one line for the table / docs
    description: ClassVar[str] = ""
    #: long runs (the test-suite marks these slow)
    slow: ClassVar[bool] = False

    def __init__(self, *, modify: "Callable[[Material], Material] | dict | None" = None,
                 options: dict | None = None):
        """``modify`` changes the material the engine runs with (a dict of Material
        fields or a function Material -> Material) while the analytic answer keeps the
        table's material: the way to break the physics on purpose. ``options`` are
        extra solver options (engine keys, e.g. ``gradient_correction``) merged over
        the problem's overrides."""
        self.modify = modify
        self.extra_options = dict(options or {})
        #: data for plots and tables (filled by ``evaluate``; see rubblebridge.verify.crossval)
        self.artifacts: dict[str, Any] = {}

    def physics(self, mat: "Material") -> "Material":
        """The material the engine runs with: ``mat`` unless ``modify`` breaks it."""
        if self.modify is None:
            return mat
        if callable(self.modify):
            return self.modify(mat)
        return dataclasses.replace(mat, name=f"{mat.name}-modified", **self.modify)

    @abc.abstractmethod
    def setup(self, engine: str) -> "tuple[ImpactSetup, dict, GravityBackend | None]":
        """(setup, solver option overrides, gravity backend or None) for ``engine``."""

    @abc.abstractmethod
    def evaluate(self, snapshots: "list[Snapshot]", result: "SolverResult", setup: "ImpactSetup") -> list[Record]:
        """Compare the run with the analytic answer."""

    def run(self, engine: str, workdir: Path) -> list[Record]:
        """Set up, run ``engine`` on it and evaluate (override for solver-free problems)."""
        setup, overrides, gravity = self.setup(engine)
        snapshots, result = self.solve(engine, setup, overrides, gravity, workdir)
        return self.evaluate(snapshots, result, setup)

    def solve(self, engine: str, setup: "ImpactSetup", overrides: dict, gravity, workdir: Path):
        """Run ``engine`` on ``setup`` with ``overrides`` (plus ``extra_options``):
        (snapshots, SolverResult)."""
        solver = make_solver(engine, self.name, {**overrides, **self.extra_options})
        snapshots: list = []
        Path(workdir).mkdir(parents=True, exist_ok=True)
        ctx = StageContext(workdir=Path(workdir), seed=0, resume=False, progress=False,
                           log=logging.getLogger(f"rubblebridge.verify.{self.name}"),
                           snapshot_sink=snapshots.append)
        result = solver.run(setup, gravity, ctx)
        return snapshots, result

    def record(self, quantity: str, value: float, expected: float, tolerance: float,
               scale: float | None = None, note: str = "") -> Record:
        return Record.compare(self.name, quantity, value, expected, tolerance, scale, note)


#: problem name -> class, in suite order (filled by :func:`register`: the built-in problems
#: by :mod:`rubblebridge.verify.catalogue`, which the package imports, so they are here
#: whenever this module is; this module imports no problem module)
PROBLEMS: dict[str, type[Problem]] = {}


def register(cls: type[Problem]) -> type[Problem]:
    """Add a problem class to :data:`PROBLEMS` (usable as a class decorator)."""
    PROBLEMS[cls.name] = cls
    return cls


def reference_engines() -> list[str]:
    """Names of the registered solver backends that declare themselves the reference
    (class attribute ``reference_engine = True``, see
    :class:`~rubblebridge.backends.SolverBackend`), available ones first, then by name."""
    from ..plugins import get_registry

    infos = [i for i in get_registry().infos("solver") if getattr(i.cls, "reference_engine", False)]
    return [i.name for i in sorted(infos, key=lambda i: (not i.available, i.name))]


def reference_engine() -> str:
    """The reference engine: the solver that ``rubblebridge verify`` runs by default and that
    ``crossval`` compares the others with (the first of :func:`reference_engines`)."""
    from ..errors import InputError

    names = reference_engines()
    if not names:
        from ..plugins import get_registry

        raise InputError("verify --engine: not given, and no solver backend declares reference_engine = True; "
                         f"name one of the solvers: {', '.join(get_registry().names('solver')) or '(none)'}")
    return names[0]


def is_reference_engine(engine: str) -> bool:
    """True when ``engine`` is a registered solver that declares ``reference_engine = True``."""
    return engine in reference_engines()


def get_problem(problem: "Problem | str") -> Problem:
    if isinstance(problem, Problem):
        return problem
    from ..errors import InputError

    if problem not in PROBLEMS:
        raise InputError(f"verify.problem = {problem!r}: unknown; choose from {', '.join(PROBLEMS)}")
    return PROBLEMS[problem]()


def make_solver(engine: str, problem: str, overrides: dict):
    """The engine's solver built with the problem's overrides, translated by its
    :meth:`~rubblebridge.backends.SolverBackend.verify_options`."""
    from ..plugins import get_registry

    cls = get_registry().get("solver", engine)
    options = dict(cls.verify_options(problem, dict(overrides)))
    return cls(cls.Options.from_mapping(options, where="solver"))


def run_problem(problem: "Problem | str", engine: str, workdir: "Path | str | None" = None) -> list[Record]:
    """Run one problem on ``engine``; raises :class:`Unsupported` if it cannot be expressed."""
    prob = get_problem(problem)
    if workdir is None:
        with tempfile.TemporaryDirectory(prefix=f"rb-verify-{prob.name}-") as tmp:
            return prob.run(engine, Path(tmp))
    wd = Path(workdir) / prob.name
    wd.mkdir(parents=True, exist_ok=True)
    return prob.run(engine, wd)


def run_suite(engine: str, problems: "Iterable[str] | None" = None,
              workdir: "Path | str | None" = None) -> "list[Record | Skipped]":
    """Run ``problems`` (default: all registered) on ``engine``.

    Unsupported problems become :class:`Skipped`; any other error (SolverError,
    an engine bug) becomes a failed record (quantity ``"run"``) carrying the
    message, so one problem cannot hide the others. InputError propagates.
    """
    from ..errors import InputError

    names = list(PROBLEMS) if problems is None else list(problems)
    out: list[Record | Skipped] = []
    for name in names:
        prob = get_problem(name)
        log.info("verify %s on %s", name, engine)
        try:
            out.extend(run_problem(prob, engine, workdir))
        except Unsupported as e:
            out.append(Skipped(name, str(e)))
        except InputError:
            raise
        except Exception as e:  # an engine failure is a failed record, not the end of the suite
            log.exception("verify %s on %s failed", name, engine)
            out.append(Record(name, "run", math.nan, 0.0, math.inf, 0.0, False, f"{type(e).__name__}: {e}"))
    return out


def all_passed(records: "Iterable[Record | Skipped]") -> bool:
    """True when no non-skipped record failed (skips neither pass nor fail)."""
    return all(r.passed for r in records if not r.skipped)


def counts(records: "Iterable[Record | Skipped]") -> tuple[int, int, int]:
    """(passed, failed, skipped) records."""
    rs = list(records)
    n_skip = sum(1 for r in rs if r.skipped)
    n_fail = sum(1 for r in rs if not r.skipped and not r.passed)
    return len(rs) - n_skip - n_fail, n_fail, n_skip
