"""The REBOUND simulation both stages run (the aggregator, :mod:`.engine`, and the
reaccumulator, :mod:`.reaccumulate`): its set-up, a fresh build, a reload from a binary
snapshot and reading the particles back (imported lazily: it imports rebound and numba).

Set-up (:func:`configure`, again after every load: REBOUND does not store function pointers):
leapfrog with a fixed ``dt``; self-gravity from the ``kdtree`` backend through
``additional_forces`` (:class:`TreeGravityForce`, ``sim.gravity = "none"``) or REBOUND's own
tree; ``collision = "tree"``, ``boundary = "open"``, Plummer softening; collisions resolved by
the run's compiled resolver (:class:`.collide.FrictionResolver`) or, without one, by REBOUND's
frictionless ``hardsphere`` with a constant coefficient of restitution (a numba ``cfunc``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rubblebridge.errors import SolverError


@dataclass(frozen=True)
class Settings:
    """What :func:`configure` sets on a simulation (SI)."""

    G: float
    gravity: str                    # "kdtree" (the backend, additional_forces) or REBOUND's own tree
    softening: float                # REBOUND's Plummer softening length b (the kdtree's zeta = b^2)
    theta: float                    # opening parameter of the kdtree gravity
    opening_angle: float | None     # REBOUND's tree opening angle (None: left at REBOUND's default)
    restitution: float | None = None      # REBOUND's hardsphere with this e when there is no resolver
    separation_rate: float | None = None  # minimum_collision_velocity = separation_rate / dt (None: unset)


@functools.lru_cache(maxsize=16)
def _restitution_cfunc(e: float):
    """A C function pointer ``double f(reb_simulation*, double v)`` returning e."""
    import numba
    from numba import types

    e = float(e)

    @numba.cfunc(types.float64(types.voidptr, types.float64))
    def cor(sim, v):  # pragma: no cover - runs inside REBOUND
        return e

    return cor


class TreeGravityForce:
    """REBOUND ``additional_forces`` callback: the self-gravity of all particles
    from the ``kdtree`` gravity backend (quadrupole k-D tree, numba), used with
    ``sim.gravity = "none"``. REBOUND's softening length b maps to the backend's
    Plummer softening zeta = b^2 (the same force law). The accelerations are
    assigned (nothing else acts on the pebbles). Exceptions cannot cross
    REBOUND's C loop: the first one is kept in ``error`` (accelerations are
    then zero) and re-raised by :meth:`check` after ``sim.steps``."""

    def __init__(self, G: float, softening: float, theta: float):
        import rubblebridge

        from .collide import particle_columns

        self.backend = rubblebridge.backend("gravity", "kdtree", G=G, softening=softening**2, theta=theta,
                                            reuse=False)
        self.columns = particle_columns()
        self.error: BaseException | None = None

    def __call__(self, simp) -> None:
        import ctypes

        try:
            sim = simp.contents
            n = int(sim.N)
            c = self.columns
            buf = np.ctypeslib.as_array(ctypes.cast(sim._particles, ctypes.POINTER(ctypes.c_double)),
                                        shape=(n * c["stride"],)).reshape(n, c["stride"])
            acc = buf[:, c["ax"]:c["ax"] + 3]
            if self.error is None:
                acc[:] = self.backend.compute(buf[:, c["x"]:c["x"] + 3], buf[:, c["m"]])[0]
            else:
                acc[:] = 0.0
        except BaseException as exc:  # noqa: BLE001 - re-raised by check()
            if self.error is None:
                self.error = exc

    def check(self) -> None:
        """Re-raise what the callback caught: an interrupt as itself (Ctrl-C lands in the
        callback, the Python code that runs most), anything else as a SolverError."""
        err = self.error
        if err is None:
            return
        if isinstance(err, (KeyboardInterrupt, SystemExit)):
            raise err
        raise SolverError(f"aggregation gravity (kdtree) failed inside REBOUND: {err!r}") from err


def configure(sim, cfg: Settings, dt: float, resolver) -> TreeGravityForce | None:
    """Modules and function pointers (needed again after loading a binary).
    Returns the kdtree gravity callback (None with REBOUND's own gravity); the
    caller keeps it alive as long as the simulation. ``resolver``: the run's
    FrictionResolver (one per run, installed on every simulation it builds or
    loads), or None for REBOUND's frictionless hardsphere (``cfg.restitution``)."""
    import rebound

    sim.G = cfg.G
    sim.integrator = "leapfrog"
    sim.dt = dt
    if cfg.gravity == "kdtree":
        sim.gravity = "none"
        force = TreeGravityForce(cfg.G, cfg.softening, cfg.theta)
        sim.additional_forces = force
    else:
        force = None
        sim.gravity = "tree"
    # plain fields of the C struct from here on (no setter reads another): their order is free
    if cfg.opening_angle is not None:
        sim.opening_angle2 = cfg.opening_angle**2
    sim.softening = cfg.softening
    sim.collision = "tree"
    sim.boundary = "open"
    sim.exact_finish_time = 0
    if cfg.separation_rate is not None:
        sim.minimum_collision_velocity = cfg.separation_rate / dt
    if resolver is not None:
        resolver.install(sim)
    else:
        sim.collision_resolve = "hardsphere"
        cf = _restitution_cfunc(cfg.restitution)
        fp = rebound.simulation.CORFF(cf.address)
        sim._corfp = fp  # keep the ctypes object alive with the simulation
        sim._coefficient_of_restitution = fp
    return force


def build(cfg: Settings, dt, box, x, v, m, r, t, rand_seed, resolver):
    """A fresh simulation of the spheres (m, r, x, v) at time t in an open root box of side
    ``box``; returns (sim, gravity callback or None). ``rand_seed``: REBOUND's seed (it
    shuffles the collisions it finds each step; left unset it comes from the clock, and two
    runs differ)."""
    import rebound

    sim = rebound.Simulation()
    sim.rand_seed = int(rand_seed)
    sim.root_size = box
    sim.N_root_x = sim.N_root_y = sim.N_root_z = 1
    force = configure(sim, cfg, dt, resolver)
    for i in range(len(m)):
        sim.add(m=float(m[i]), r=float(r[i]), x=float(x[i, 0]), y=float(x[i, 1]), z=float(x[i, 2]),
                vx=float(v[i, 0]), vy=float(v[i, 1]), vz=float(v[i, 2]))
    sim.t = t
    return sim, force


def load(path: Path, cfg: Settings, dt, resolver):
    """The simulation saved in ``path`` (REBOUND binary), configured again: (sim, callback)."""
    import warnings

    import rebound

    with warnings.catch_warnings():  # "reset function pointers": done right below
        warnings.simplefilter("ignore", RuntimeWarning)
        sim = rebound.Simulation(str(path))
    return sim, configure(sim, cfg, dt, resolver)


def read(sim, n):
    """Positions and velocities (n, 3) of the simulation's particles (copies)."""
    x = np.zeros((n, 3))
    v = np.zeros((n, 3))
    sim.serialize_particle_data(xyz=x, vxvyvz=v)
    return x, v


def accelerations(sim, n: int, columns: dict) -> np.ndarray:
    """The accelerations (n,3) m/s^2 REBOUND computed in its last step (a copy)."""
    import ctypes

    buf = np.ctypeslib.as_array(ctypes.cast(sim._particles, ctypes.POINTER(ctypes.c_double)),
                                shape=(n * columns["stride"],)).reshape(n, columns["stride"])
    return np.array(buf[:, columns["ax"]:columns["ax"] + 3])
