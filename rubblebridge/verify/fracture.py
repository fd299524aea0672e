"""Tensile failure criteria (``Material.tensile_failure``, :mod:`rubblebridge.physics.fracture`)
on the free column in uniaxial extension of ``tension_intact_spall``.

* ``tension_pmin_spall`` / ``tension_principal_spall``: olivine with the hydro tensile limit
  (p < -T) or principal-stress failure (sigma_1 > T) at T = 30 MPa, below the model's
  emergent spall strength (80 MPa): the transmitted tensile impulse follows the material-point
  path with the criterion (:func:`~.tension.uniaxial_extension_path`), with the tolerance of
  ``tension_intact_spall`` but two Courant steps of failure time (a sudden failure is
  resolved to one step, and the leapfrog's rates of the step in which a particle fails were
  evaluated on its predicted, unfailed state: measured lag 1.2 steps on both engines, which
  agree to round-off). Broken on purpose: T doubled in the engine changes the impulse
  by ~2x; ``none`` fails later at 80 MPa.
* ``tension_grady_kipp``: olivine with Weibull flaws (BA99 basalt k = 4e35 m^-3, m = 9) and
  no plastic damage (eps_fc = 1e30, so D moves by the crack-growth law alone). Two records:
  (1) the largest growth rate of D^(1/3) between snapshots over the central layers equals
  c_g / h = crack_speed c_L / h (a particle growing through a whole interval, to round-off:
  tol 1e-6); (2) the first damage among the central layers appears in the snapshot interval
  after the material-point path's sigma_1 / E reaches the weakest flaw among them (flaws from
  the host's function of the particle ids): tol half an interval plus one Courant step.
  Broken on purpose: crack_speed doubled fails (1); weibull_k x 1000 (activation 0.46 x
  earlier) fails (2).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..model import OLIVINE, Material
from ..physics import fracture as frac
from .tension import IntactTensionProblem, uniaxial_extension_path


class PminTensionProblem(IntactTensionProblem):
    """Hydro tensile limit: the column fails where p < -T (T = 30 MPa)."""

    name = "tension_pmin_spall"
    description = "hydro tensile limit p_min = -30 MPa in uniaxial extension: tensile impulse vs the path"
    failure_steps = 2

    def material(self) -> Material:
        return dataclasses.replace(OLIVINE, name="olivine-pmin", tensile_failure="pmin", tensile_strength=30e6)


class PrincipalTensionProblem(IntactTensionProblem):
    """Principal-stress failure: the column fails where sigma_1 > T (T = 30 MPa)."""

    name = "tension_principal_spall"
    description = "principal-stress failure at 30 MPa in uniaxial extension: tensile impulse vs the path"
    failure_steps = 2

    def material(self) -> Material:
        return dataclasses.replace(OLIVINE, name="olivine-principal", tensile_failure="principal",
                                   tensile_strength=30e6)


class GradyKippTensionProblem(IntactTensionProblem):
    """Weibull flaw activation and crack growth in the extending column (module docstring)."""

    name = "tension_grady_kipp"
    description = "Grady-Kipp flaws in uniaxial extension: crack growth rate c_g/h and first activation"
    activate_at = 0.4       # the weakest central flaw activates at this fraction of t_end
    central = 0.1           # central layers: |x - x_c| < central L (homogeneous until t_end)

    def material(self) -> Material:
        return dataclasses.replace(OLIVINE, name="olivine-grady-kipp", tensile_failure="grady-kipp", eps_fc=1e30)

    def setup(self, engine):
        s, o, g = super().setup(engine)
        mat = self.material()
        x = np.asarray(s.body.position)[:, 0]
        self.sel = np.flatnonzero(np.abs(x - self.xc) < self.central * self.nx * self.dx)
        vol = np.asarray(s.body.mass)[self.sel] / mat.rho0
        self.eps_weakest = float(frac.weakest_flaw_strain(self.sel + 1, vol, mat).min())
        # the strain rate at which the path's sigma_1 / E reaches the weakest flaw at activate_at t_end
        probe = self.elastic_path(1.0, 1e-3)
        k = int(np.argmax(probe["eps1"] >= self.eps_weakest))
        self.eps_dot0 = float(probe["t_s"][k]) / (self.activate_at * self.t_end)
        vel = np.zeros_like(np.asarray(s.body.position))
        vel[:, 0] = self.eps_dot0 * (x - self.xc)
        return dataclasses.replace(s, body=dataclasses.replace(s.body, velocity=vel)), o, g

    def elastic_path(self, eps_dot0: float, t_end: float) -> dict[str, np.ndarray]:
        """The intact path (no tensile failure) with its sigma_1 / E."""
        mat = dataclasses.replace(self.material(), tensile_failure="none")
        pa = uniaxial_extension_path(mat, eps_dot0, t_end, 4000)
        s1 = np.maximum(-pa["p_Pa"] + 2.0 / 3.0 * pa["s_Pa"], -pa["p_Pa"] - pa["s_Pa"] / 3.0)
        pa["eps1"] = s1 / frac.young_modulus(mat)
        return pa

    def evaluate(self, snapshots, result, setup):
        mat = self.material()
        ts = np.array([s.time for s in snapshots])
        D = np.array([np.asarray(s.damage)[self.sel] for s in snapshots])
        h = float(np.asarray(setup.body.h)[self.sel].max())
        rate_exp = mat.crack_speed * mat.longitudinal_wave_speed / h
        rates = np.diff(np.cbrt(D), axis=0) / np.diff(ts)[:, None]
        rate = float(rates.max())
        path = self.elastic_path(self.eps_dot0, self.t_end)
        t_a = float(path["t_s"][int(np.argmax(path["eps1"] >= self.eps_weakest))])
        hit = np.flatnonzero(D.max(axis=1) > 0.0)
        t_first = float(ts[hit[0]]) if hit.size else float("inf")
        interval = float(np.diff(ts).max())
        tol_t = 0.5 * interval + self.dt_courant
        self.artifacts = {"kind": "grady_kipp", "t_s": ts, "D_max": D.max(axis=1), "D_mean": D.mean(axis=1)}
        return [self.record("crack_growth_rate", rate, rate_exp, 1e-6,
                            note=f"max d D^(1/3)/dt over {self.sel.size} central particles; c_g/h = "
                                 f"{mat.crack_speed} c_L / h = {rate_exp:.5g} 1/s"),
                self.record("first_activation_time", t_first, t_a + 0.5 * interval, tol_t / self.t_end, scale=self.t_end,
                            note=f"weakest central flaw eps {self.eps_weakest:.4g} reached at t = {t_a:.4g} s; "
                                 f"first D > 0 in the snapshot at {t_first:.4g} s (interval {interval:.3g} s)")]
