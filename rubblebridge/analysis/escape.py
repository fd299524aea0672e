"""Bound and unbound material (MODEL.md §10), and binding energies.

Per fragment (:func:`bind_fragments`, the outcome): a fragment of mass m_f is
*bound* to the largest remnant (mass M, centre of mass X, velocity V) when its
centre-of-mass speed relative to V is below the mutual escape speed
``sqrt(2 G (M + m_f) / d)``, d = |x_f - X| (two-body energy < 0). Bound
fragments join the remnant, whose M, X, V are recomputed; repeat until the bound
set no longer changes. Each fragment is tested against the aggregate *without*
itself. d is floored at the remnant's volume-equivalent radius (the point-mass
formula diverges inside the remnant; the surface escape speed is a lower bound of
the escape speed from anywhere inside a uniform sphere, so the floor never calls
an unbound fragment bound).

Per particle (:func:`classify`, a diagnostic only: it counts the intact
remnant's elastic ringing as escaping): particle i is *unbound* when its speed relative to a reference velocity (the
largest remnant's centre-of-mass velocity) exceeds the local escape speed
``sqrt(2 |Phi_i|)``, with Phi_i the specific potential (J/kg) at i due to all
other particles, from a gravity backend (:func:`gravity_backend`: by default the gravity
role's default backend, the available one with the highest ``default_priority``; else an
available backend declaring ``exact = True``; else the host's exact direct sum
:func:`rubblebridge.physics.gravity.direct_sum`). SI units.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from ..constants import G_SI
from ..physics.gravity import HostDirectSum, exact_gravity

log = logging.getLogger("rubblebridge.analysis.escape")

ERG_PER_G_PER_J_PER_KG = 1e4  #: 1 J/kg = 1e4 erg/g


def binding_energy_J(mass: float, radius: float, G: float = G_SI) -> float:
    """Gravitational binding energy of a uniform sphere, (3/5) G M^2 / R (J); M kg, R m."""
    return 0.6 * G * mass * mass / radius


def specific_binding_energy_J_per_kg(mass: float, radius: float, G: float = G_SI) -> float:
    """(3/5) G M / R in J/kg (multiply by 1e4 for erg/g)."""
    return 0.6 * G * mass / radius


def specific_binding_energy_erg_per_g(mass: float, radius: float, G: float = G_SI) -> float:
    """(3/5) G M / R in erg/g."""
    return specific_binding_energy_J_per_kg(mass, radius, G) * ERG_PER_G_PER_J_PER_KG


#: ``gravity_backend`` name of the gravity role's default backend
DEFAULT = "default"


#: the host's exact direct sum (the escape diagnostic's gravity when no default or exact
#: gravity backend is available)
ExactDirectSum = HostDirectSum


def gravity_backend(name: str = DEFAULT, G: float = G_SI):
    """A configured gravity backend: ``name``, or for ``"default"`` the gravity role's default
    (the available backend with the highest ``default_priority``), else the first available one
    declaring ``exact = True``, else :class:`ExactDirectSum`. An unknown or unavailable ``name``
    raises BackendNotFound / BackendUnavailable."""
    from ..plugins import get_registry

    reg = get_registry()
    if name == DEFAULT:
        avail = [i for i in reg.infos("gravity") if i.available]
        name = reg.default("gravity")
        if name not in [i.name for i in avail]:
            exact = [i.name for i in avail if getattr(i.cls, "exact", False)]
            log.warning("no default gravity backend available; using the exact direct sum %s (O(N^2)) for "
                        "escape speeds", repr(exact[0]) if exact else "of the host")
            return exact_gravity(G=G)
    cls = reg.get("gravity", name)
    return cls(cls.Options.from_mapping({"G": G}, where="gravity"))


@dataclass(frozen=True)
class EscapeResult:
    """Per particle (N,): speed_rel_m_s, escape_speed_m_s, potential_J_per_kg, unbound (bool;
    False for excluded particles), included (bool); reference_velocity_m_s (3,)."""

    speed_rel_m_s: np.ndarray
    escape_speed_m_s: np.ndarray
    potential_J_per_kg: np.ndarray
    unbound: np.ndarray
    included: np.ndarray
    reference_velocity_m_s: np.ndarray


@dataclass(frozen=True)
class BindingResult:
    """Per fragment (K,): bound (bool; row ``remnant`` True), speed_rel_m_s and distance_m
    (relative to the final bound aggregate without the fragment itself), escape_speed_m_s
    (mutual, at that distance); aggregate_mass_kg, aggregate_com_m (3,), aggregate_velocity_m_s
    (3,) of the remnant with everything bound to it; iterations; converged (False: the bound
    set cycled or the iteration cap was hit)."""

    bound: np.ndarray
    speed_rel_m_s: np.ndarray
    escape_speed_m_s: np.ndarray
    distance_m: np.ndarray
    aggregate_mass_kg: float
    aggregate_com_m: np.ndarray
    aggregate_velocity_m_s: np.ndarray
    iterations: int
    converged: bool


def bind_fragments(mass: np.ndarray, com: np.ndarray, velocity: np.ndarray, *, remnant: int = 0,
                   radius_floor_m: float = 0.0, G: float = G_SI, max_iter: int = 100) -> BindingResult:
    """Iterative per-fragment binding to the remnant (module docstring). mass (K,) kg,
    com (K,3) m, velocity (K,3) m/s; radius_floor_m: smallest distance used in the escape speed."""
    m = np.asarray(mass, float).reshape(-1)
    x = np.asarray(com, float).reshape(-1, 3)
    v = np.asarray(velocity, float).reshape(-1, 3)
    k = m.size
    bound = np.zeros(k, bool)
    if k == 0:
        z = np.zeros(0)
        return BindingResult(bound, z, z, z, 0.0, np.zeros(3), np.zeros(3), 0, True)
    bound[remnant] = True
    seen = {bound.tobytes()}
    converged = False
    it = 0
    while it < max_iter:
        it += 1
        M = float(m[bound].sum())
        P = (m[bound, None] * x[bound]).sum(0)
        Q = (m[bound, None] * v[bound]).sum(0)
        # the aggregate without fragment j (only bound fragments are in it)
        Mj = M - np.where(bound, m, 0.0)
        safe = np.where(Mj > 0, Mj, 1.0)
        Xj = (P - np.where(bound[:, None], m[:, None] * x, 0.0)) / safe[:, None]
        Vj = (Q - np.where(bound[:, None], m[:, None] * v, 0.0)) / safe[:, None]
        d = np.linalg.norm(x - Xj, axis=1)
        s = np.linalg.norm(v - Vj, axis=1)
        vesc = np.sqrt(2.0 * G * (Mj + m) / np.maximum(d, max(radius_floor_m, 1e-300)))
        new = s < vesc
        new[remnant] = True
        if np.array_equal(new, bound):
            converged = True
            break
        key = new.tobytes()
        bound = new
        if key in seen:  # a cycle: stop at this set
            break
        seen.add(key)
    M = float(m[bound].sum())
    X = (m[bound, None] * x[bound]).sum(0) / M
    V = (m[bound, None] * v[bound]).sum(0) / M
    s, d, vesc = s.copy(), d.copy(), vesc.copy()
    s[remnant], d[remnant], vesc[remnant] = 0.0, 0.0, np.nan  # the remnant itself: not tested
    return BindingResult(bound, s, vesc, d, M, X, V, it, converged)


def classify(position: np.ndarray, velocity: np.ndarray, mass: np.ndarray, reference_velocity: np.ndarray,
             *, include: np.ndarray | None = None, gravity=None, potential: np.ndarray | None = None
             ) -> EscapeResult:
    """Bound/unbound per particle.

    include: particles taking part (default all; eroded ones should be left out);
    gravity: a GravityBackend (default :func:`gravity_backend`); potential: a
    precomputed specific potential (N,) J/kg instead of calling the backend.
    """
    x = np.asarray(position, float)
    v = np.asarray(velocity, float)
    m = np.asarray(mass, float)
    n = x.shape[0]
    inc = np.ones(n, bool) if include is None else np.asarray(include, bool)
    pot = np.zeros(n)
    if potential is not None:
        pot = np.asarray(potential, float).copy()
    elif inc.any():
        grav = gravity if gravity is not None else gravity_backend()
        _, p = grav.compute(x[inc], m[inc])
        pot[inc] = p
    vref = np.asarray(reference_velocity, float).reshape(3)
    speed = np.linalg.norm(v - vref, axis=1)
    vesc = np.sqrt(2.0 * np.abs(pot))
    unbound = inc & (speed > vesc)
    return EscapeResult(speed, vesc, pot, unbound, inc, vref)
