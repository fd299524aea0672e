"""Self-gravity problems: ``lithostatic_sphere`` (hydrostatic pressure of a
self-gravitating sphere) and ``gravity_coupling`` (the force an engine applied equals an
independent direct sum).

The engines get an exact gravity backend (:func:`exact_gravity`): a registered one that
declares ``exact = True`` (compiled, fast), else :class:`ExactGravity`, the host's numpy
direct sum (:func:`rubblebridge.physics.gravity.direct_sum`); both give the same numbers.
``gravity_coupling`` checks the engine against the host's direct sum in either case.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..model import OLIVINE, ImpactSetup, Material, Snapshot
from ..physics import eos
from ..physics.gravity import HostDirectSum, exact_gravity
from .base import Problem
from .setups import lattice_sphere, make_setup


#: the host's exact direct sum as a backend (the name the verification suite has used)
ExactGravity = HostDirectSum


class LithostaticSphereProblem(Problem):
    """A self-gravitating fluid sphere (olivine density, linear EOS, no strength)
    starting at rest settles into hydrostatic equilibrium
    p(r) = (2/3) pi G rho^2 (R^2 - r^2), R = (3 N dx^3 / (4 pi))^(1/3).

    No velocity damping: gravity is switched on slowly through the gravity
    backend's ramp (t_ramp = 6 sound-crossing times R/C1, every engine honours
    it), so the sphere follows the equilibrium adiabatically; the residual
    breathing oscillation (~1 %) is averaged over the snapshots after 10
    crossings. Compared as the mean pressure in three interior shells
    r/R < 0.3, 0.3-0.5, 0.5-0.7."""

    name = "lithostatic_sphere"
    description = "self-gravitating sphere at rest relaxes to p = (2/3) pi G rho^2 (R^2 - r^2)"
    radius_dx, dx = 7.0, 100.0
    ramp_crossings, average_after, crossings, n_snapshots = 6.0, 10.0, 14.0, 28
    shells = ((0.0, 0.3), (0.3, 0.5), (0.5, 0.7))
    tol = 0.10

    def material(self) -> Material:
        return dataclasses.replace(OLIVINE, name="olivine-fluid", eos="linear", strength="hydro")

    def setup(self, engine):
        mat = self.physics(self.material())
        pos = lattice_sphere(self.radius_dx * self.dx, self.dx)
        s = make_setup(pos, self.dx, mat)
        self.R = (3.0 * pos.shape[0] / (4.0 * np.pi)) ** (1.0 / 3.0) * self.dx
        self.cross = self.R / mat.C1
        self.gravity = exact_gravity(softening=(0.01 * self.dx) ** 2, t_ramp=self.ramp_crossings * self.cross)
        self.G = self.gravity.options.G
        return s, {"t_end": self.crossings * self.cross, "n_snapshots": self.n_snapshots}, self.gravity

    def shell_pressures(self, snap: Snapshot, setup: ImpactSetup) -> tuple[np.ndarray, np.ndarray]:
        """(measured, analytic) mean pressure per shell of one snapshot, Pa."""
        rho = self.material().rho0
        m = np.asarray(setup.body.mass)
        x = snap.position - (m[:, None] * snap.position).sum(0) / m.sum()
        r = np.linalg.norm(x, axis=1)
        p = snap.pressure if snap.pressure is not None else eos.pressure(snap.density, snap.energy,
                                                                            setup.materials[0])
        p_an = 2.0 / 3.0 * np.pi * self.G * rho**2 * (self.R**2 - r**2)
        sel = [(r >= a * self.R) & (r < b * self.R) for a, b in self.shells]
        return np.array([p[s].mean() for s in sel]), np.array([p_an[s].mean() for s in sel])

    def evaluate(self, snapshots, result, setup):
        late = [s for s in snapshots if s.time >= self.average_after * self.cross * (1 - 1e-9)]
        if len(late) < 3:
            return [self.record("pressure_interior_Pa", np.nan, 1.0, self.tol,
                                note=f"only {len(late)} snapshots after {self.average_after} crossings")]
        pairs = [self.shell_pressures(s, setup) for s in late]
        meas = np.mean([a for a, _ in pairs], axis=0)
        expd = np.mean([b for _, b in pairs], axis=0)
        self.artifacts = {"kind": "shells", "shells": self.shells, "p": meas, "p_expected": expd}
        return [self.record(f"pressure_r/R_{a:.1f}-{b:.1f}_Pa", meas[k], expd[k], self.tol,
                            note=f"mean of {len(late)} snapshots")
                for k, (a, b) in enumerate(self.shells)]


class GravityCouplingProblem(Problem):
    """The self-gravity force the engine *applied* equals an independent direct sum.

    A cloud of isolated particles (separation 4 dx, kernel support 2 h = 2 dx and a
    PERI horizon of 3 dx do not reach a neighbour, so no other force acts) starts at
    rest under full-strength gravity (no ramp). The applied acceleration is read from
    the motion, (v(t) - v(0)) / t from the engine's snapshots, and compared with the
    host's exact direct sum (:class:`ExactGravity`) at the initial positions. Over the
    run (a few time steps) the particles move ~1e-18 of their separation, so the
    acceleration is constant to that order; float64 round-off of the velocity sums is
    ~1e-13: the tolerance 1e-9 leaves room for an engine's time bookkeeping and nothing else (a
    force applied on a fraction of the steps, a stale or mis-scaled force, or one not
    applied at all fails). The acceleration an engine reports in
    ``Snapshot.gravity_acceleration`` is compared as well when present (same tolerance);
    it must be what the engine applied (for LAMMPS: f/m of the fix external force read
    back from LAMMPS, not the callback's own array).
    """

    name = "gravity_coupling"
    description = "force the engine applied (from the motion) equals a direct sum"
    radius_sep, separation, dx = 4.0, 10.0, 2.5
    tol = 1e-9

    def setup(self, engine):
        pos = lattice_sphere(self.radius_sep * self.separation, self.separation)
        s = make_setup(pos, self.dx, self.physics(OLIVINE), h=self.dx)
        t_end = 8 * 0.3 * self.dx / OLIVINE.longitudinal_wave_speed
        self.gravity = exact_gravity(softening=(0.1 * self.dx) ** 2, t_ramp=0.0)
        #: the independent answer: the host's direct sum with the same G and softening
        self.exact = ExactGravity(G=self.gravity.options.G, softening=self.gravity.options.softening, t_ramp=0.0)
        return s, {"t_end": t_end, "n_snapshots": 2}, self.gravity

    def evaluate(self, snapshots, result, setup):
        m = np.asarray(setup.body.mass)
        s0 = snapshots[0]
        ref, _ = self.exact.compute(np.asarray(setup.body.position), m)
        scale = float(np.abs(ref).max())
        worst, n = 0.0, 0
        for snap in snapshots[1:]:
            if snap.time <= 0:
                continue
            acc = (snap.velocity - s0.velocity) / (snap.time - s0.time)
            worst = max(worst, float(np.abs(acc - ref).max()) / scale)
            n += 1
        out = [self.record("applied_acceleration_rel_error", worst if n else np.nan, 0.0, self.tol, scale=1.0,
                           note=f"{n} snapshots, a = dv/dt")]
        rep = [s for s in snapshots if s.gravity_acceleration is not None]
        if rep:
            w = max(float(np.abs(s.gravity_acceleration - self.exact.compute(s.position, m)[0]).max()) / scale
                    for s in rep)
            out.append(self.record("reported_acceleration_rel_error", w, 0.0, self.tol, scale=1.0,
                                   note=f"{len(rep)} snapshots"))
        self.artifacts = {"kind": "gravity", "a_ref": np.linalg.norm(ref, axis=1),
                          "a_meas": np.linalg.norm((snapshots[-1].velocity - s0.velocity)
                                                   / max(snapshots[-1].time - s0.time, 1e-300), axis=1)}
        return out
