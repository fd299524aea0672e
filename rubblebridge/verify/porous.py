"""Production settings: h = dx on a porous lattice body from the real filler (the filler
role's default, ``lattice`` among the shipped plugins), and the wave speed at h = dx.

``porous_gradient_identity``: a rubble-pile sphere (radius 10 dx, 150 overlapping
pebbles of radius 2-5 dx, "solid inside" profile, bulk porosity 0.30, seed 3) filled
by the default filler at h = dx. The body gets the linear velocity field
v = -eps_dot (x - x_c) e_x. The material is a kinematic probe: von Mises plastic with
a yield stress of 1 mPa (S returns to ~0 every step, so the plastic-strain increment is
the whole elastic trial, d eps_p = (2/3) |d_xx| dt for an exact strain rate, to
Y / (2 G eps) = 2.5e-7 with G = 1 MPa), a bulk modulus so small (C1 = 1 m/s) and no
artificial viscosity (alpha = beta = 0), so that no force changes the velocity field
(stresses <= 10 Pa, velocity change < 1e-6 of eps_dot h). The plastic
strain of each particle therefore measures its strain-rate operator on a linear
field: eps_p / ((2/3) eps) = 1 where sum_j V_j (x_j - x_i) (x) grad W_ij = I (the
corrected gradient reproduces a linear field exactly), ~0.8 at the median and ~0.6
in pebble rims with the plain gradient (MODEL §8). Compared: the median ratio over
particles farther than 2 h from the body surface; tolerance 2 % (exact for the
corrected gradient; the tolerance covers the near-singular fallback particles the
median ignores).

``elastic_wave_h_dx``: the ``elastic_wave`` problem at h = dx (full lattice): the
plain lattice gradient is 2.0 % large there (``kernel``), the tolerance is 3 %.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from ..model import OLIVINE, ImpactSetup, Material
from .base import Problem, Unsupported
from .waves import ElasticWaveProblem


def default_filler() -> str:
    """The filler role's default backend: the available one with the highest
    ``default_priority`` (:meth:`rubblebridge.plugins.Registry.default`)."""
    from ..plugins import get_registry

    name = get_registry().default("filler")
    if name is None:
        raise Unsupported("no filler backend declares a default_priority: no default filler for the porous body")
    return name


def porous_sphere(radius: float = 10.0, dx: float = 1.0, porosity: float = 0.30, seed: int = 3,
                  n_pebbles: int = 150, material: Material = OLIVINE):
    """A rubble-pile sphere (m) filled at h = dx by the default filler (:func:`default_filler`;
    the ``lattice`` filler among the shipped plugins, which the options below are for): a Body."""
    import rubblebridge
    from ..backends import StageContext
    from ..model import GRAZING, INSIDE, Excised
    from ..shapes import Shape

    rng = np.random.default_rng(seed)
    c = rng.uniform(-radius, radius, (8 * n_pebbles, 3))
    c = c[np.linalg.norm(c, axis=1) < radius][:n_pebbles]
    r = rng.uniform(0.2 * radius, 0.5 * radius, len(c))
    d = np.linalg.norm(c, axis=1)
    status = np.where(d + r <= radius, INSIDE, GRAZING).astype(np.int8)
    ex = Excised(shape=Shape.sphere(radius), position=c, radius=r, status=status,
                 inside_volume=4.0 / 3.0 * np.pi * r**3, equivalent_radius=r,
                 pebble_id=np.arange(len(r), dtype=np.int32))
    filler = rubblebridge.backend("filler", default_filler(), dx=dx, h_factor=1.0, bulk_porosity=porosity,
                                  profile="solid-inside")
    import tempfile

    with tempfile.TemporaryDirectory(prefix="rb-verify-fill-") as tmp:
        ctx = StageContext(workdir=tmp, seed=seed, progress=False, log=logging.getLogger("rubblebridge.verify"))
        return filler.fill(ex, material, ctx)


class PorousGradientProblem(Problem):
    __doc__ = __doc__
    name = "porous_gradient_identity"
    description = "h = dx, porous filler body: strain rate of a linear field (gradient identity)"
    radius, dx, porosity = 10.0, 1.0, 0.30
    eps_dot, eps_target = 1.0, 2e-3
    tol = 0.02

    def material(self) -> Material:
        return dataclasses.replace(OLIVINE, name="kinematic-probe", eos="linear", strength="linear-plastic",
                                   yield_stress=1e-3, C1=1.0, shear_modulus=1e6)

    def setup(self, engine):
        mat = self.physics(self.material())
        body = porous_sphere(self.radius, self.dx, self.porosity, material=mat)
        x = np.asarray(body.position)
        self.centre = x.mean(0)
        vel = np.zeros_like(x)
        vel[:, 0] = -self.eps_dot * (x[:, 0] - self.centre[0])
        body = body.replace(velocity=vel)
        self.n = body.n
        self.realised_porosity = 1.0 - body.n * self.dx**3 / (4.0 / 3.0 * np.pi * self.radius**3)
        s = ImpactSetup(body=body, materials=(mat,), impact_point=np.zeros(3), impact_velocity=np.zeros(3),
                        target_mass=float(body.total_mass), projectile_mass=0.0, q_J_per_kg=0.0)
        t_end = (1.0 - np.exp(-self.eps_target)) / self.eps_dot
        return s, {"t_end": t_end, "n_snapshots": 4, "alpha": 0.0, "beta": 0.0}, None

    def evaluate(self, snapshots, result, setup):
        last = snapshots[-1]
        x0 = np.asarray(setup.body.position)
        r = np.linalg.norm(x0 - self.centre, axis=1)
        inner = r < self.radius - 2.0 * self.dx
        eps = -np.log(1.0 - self.eps_dot * last.time)
        if last.plastic_strain is None:
            raise Unsupported(f"{self.name}: the engine records no plastic strain (the strain-rate probe)")
        ratio = last.plastic_strain[inner] / (2.0 / 3.0 * eps)
        self.artifacts = {"kind": "porous", "ratio": ratio, "porosity": self.realised_porosity}
        q10, q50 = np.percentile(ratio, [10, 50])
        return [self.record("strain_rate_ratio_median", float(q50), 1.0, self.tol,
                            note=f"{int(inner.sum())} of {self.n} particles, porosity "
                                 f"{self.realised_porosity:.3f}, 10th percentile {q10:.3f}")]


class ElasticWaveHdxProblem(ElasticWaveProblem):
    """The elastic wave at the production smoothing length h = dx (full lattice)."""

    name = "elastic_wave_h_dx"
    description = "longitudinal wave speed at h = dx (production smoothing length)"
    h_over_dx = 1.0
    tol = 0.03
