"""``tension_intact_spall``: intact material in uniaxial extension (MODEL.md §7-8).

What MODEL §7 says intact material does in tension: the EOS carries tension (p = rho0 C1^2 mu
for mu < 0, plus the Grueneisen term); the intact (Lundborg) yield stress falls with tension
and is 0 below p = -Y_i0 (Y_M - Y_i0) / (mu_i Y_M) = -105.8 MPa; plastic flow damages it with
eps_f = eps_fc (p < p_c), so D reaches 1 after eps_p = eps_fc = 1e-4 of flow; at D = 1 the
material carries no tension (p >= 0) and keeps the cohesion Y_d0 (2/3 Y_d0 across a plane).
There is no other tensile failure criterion: the uniaxial-strain "spall strength" of the model
is emergent (80 MPa peak, failure at a strain of 4.7e-4 for olivine).

Set-up: a free column of intact olivine (``nx`` layers, periodic in y and z), every particle
starting with v_x = eps_dot0 (x - x_c). Until the release from the free ends reaches the
centre plane the interior stays homogeneous: stretch 1 + eps_dot0 t, uniaxial strain, no
rotation, no artificial viscosity (particles recede). The momentum of the right half then
changes only by the force across the centre plane: the transmitted tensile impulse
J(t) = (P(0) - P(t)) / A = int sigma_xx dt (from masses and velocities: what the engine did,
not what it reports).

Expected: sigma_xx(t) = -p + (2/3) s of one material point on that path (log strain
eps = ln(1 + eps_dot0 t)), integrated in 20000 steps (converged to 1e-4 in J): elastic
predictor ds = 2 G d eps, radial return onto Y(p, D) (Collins), d eps_p = return / (3 G),
dD = d eps_p / eps_f(p) (Ivanov), the damage-driven stress drop adding no plastic strain (the
convention of the reference solver and the plugin), de = (-p + (2/3) s) d eps / rho,
p = p_H(mu) + Gamma rho (e - e_H), p >= 0 at D = 1. J_expected by the trapezoid rule.

Compared: J at the end (the whole spall impulse: failure comes at 0.6 t_end) and the largest
deviation of J(t_k) over the snapshots, both relative to J_expected(t_end). Tolerance (the
same for every engine): the step at which D reaches 1 is resolved to one Courant step
dt = 0.3 h / c_L (MODEL §8), so J is uncertain by sigma_f dt (sigma_f the stress before
failure), plus 0.65 % for the plain kernel-gradient normalisation of the momentum equation at
h = 1.3 dx (``kernel``): tol = sigma_f dt / J + 0.0065 = 0.034 here. Broken on purpose:
mu_i = 0 (strength not lowered by tension) gives J 2.6 x, eps_fc doubled 1.4 x, no damage
(eps_fc = 1e30) never fails.
"""

from __future__ import annotations

import numpy as np

from ..model import OLIVINE, Material
from ..physics import damage as dmg
from ..physics import eos
from ..physics import strength as stren
from .base import Problem
from .setups import COLUMN_WIDTH, H_OVER_DX, centre_plane_momentum, column, make_setup


def uniaxial_extension_path(mat: Material, eps_dot0: float, t_end: float, n: int = 20000) -> dict[str, np.ndarray]:
    """One material point of ``mat`` (intact, at rest, rho0, e = 0) stretched uniaxially with
    stretch 1 + eps_dot0 t (1/s) to ``t_end`` (s) in ``n`` steps: arrays t (s), eps (log
    strain), p (Pa), s (signed von Mises stress, Pa), D, eps_p, sigma_xx (tension > 0, Pa).
    The deterministic tensile failure criteria (``pmin``, ``principal``) act after the
    return, as in the engines; ``grady-kipp`` (per-particle flaws) is not applied here."""
    G, rho0 = mat.shear_modulus, mat.rho0
    t = np.linspace(0.0, t_end, n + 1)
    s = e = d = eps_p = 0.0
    rows = np.empty((n + 1, 6))

    def pres(rho: float, e_: float, d_: float) -> float:
        p_ = float(eos.pressure(rho, e_, mat))
        return max(p_, 0.0) if d_ >= 1.0 else p_

    for k in range(n + 1):
        stretch = 1.0 + eps_dot0 * t[k]
        rho = rho0 / stretch
        p = pres(rho, e, d)
        rows[k] = (np.log(stretch), p, s, d, eps_p, -p + 2.0 / 3.0 * s)
        if k == n:
            break
        stretch1 = 1.0 + eps_dot0 * t[k + 1]
        de = np.log(stretch1 / stretch)
        e += (-p + 2.0 / 3.0 * s) * de / rho
        p1 = pres(rho0 / stretch1, e, d)
        trial = s + 2.0 * G * de
        y = float(stren.collins_yield(p1, d, mat))
        if trial > y:
            deps = (trial - y) / (3.0 * G)
            eps_p += deps
            d = min(1.0, d + deps / float(dmg.failure_strain(p1, mat)))
            s = min(trial, float(stren.collins_yield(p1, d, mat)))
        else:
            s = trial
        if d < 1.0 and mat.tensile_failure in ("pmin", "principal"):
            # tensile failure after the return (as the engines): EOS pressure, S = diag(2/3, -1/3, -1/3) s
            p_eos = float(eos.pressure(rho0 / stretch1, e, mat))
            s1 = max(-p_eos + 2.0 / 3.0 * s, -p_eos - s / 3.0)
            if (p_eos < -mat.tensile_strength) if mat.tensile_failure == "pmin" else (s1 > mat.tensile_strength):
                d = 1.0
                s = min(s, float(stren.collins_yield(p1, d, mat)))
    return {"t_s": t, **{k: rows[:, i] for i, k in enumerate(("eps", "p_Pa", "s_Pa", "D", "eps_p", "sigma_xx_Pa"))}}


class IntactTensionProblem(Problem):
    """Intact olivine (the full model) in free uniaxial extension: the tensile impulse the
    centre plane transmits follows the model's spall path (see the module docstring)."""

    name = "tension_intact_spall"
    description = "intact material in uniaxial extension: tensile impulse vs the model's spall path"
    nx, dx = 80, 1.0
    n_snapshots = 40
    fail_at = 0.6          # failure at this fraction of t_end
    cfl = 0.3              # MODEL §8 Courant number (the resolution of the failure step)
    grad_norm = 0.0065     # plain kernel-gradient normalisation error at h = 1.3 dx (``kernel``)
    failure_steps = 1      # Courant steps of uncertainty in the failure time (see ``fracture``)

    def material(self) -> Material:
        return OLIVINE

    def setup(self, engine):
        mat_table = self.material()
        pos, layer = column(self.nx, self.dx)
        self.layer = layer
        L, w = self.nx * self.dx, COLUMN_WIDTH * self.dx
        self.xc = 0.5 * L
        cL = mat_table.longitudinal_wave_speed
        h = H_OVER_DX * self.dx
        # the release from the free ends (c_L, from 2 h inside) must not reach the centre plane
        self.t_end = 0.8 * (0.5 * L - 2.0 * h) / cL
        probe = uniaxial_extension_path(mat_table, 1.0, 1e-3, 4000)   # failure strain (rate independent)
        eps_f = float(probe["eps"][np.argmax(probe["D"] >= 1.0)])
        self.eps_dot0 = np.expm1(eps_f) / (self.fail_at * self.t_end)
        vel = np.zeros_like(pos)
        vel[:, 0] = self.eps_dot0 * (pos[:, 0] - self.xc)
        s = make_setup(pos, self.dx, self.physics(mat_table), velocity=vel, periodic=(False, True, True),
                       box=((-L, 0.0, 0.0), (2 * L, w, w)))
        self.dt_courant = self.cfl * h / cL
        return s, {"t_end": self.t_end, "n_snapshots": self.n_snapshots}, None

    def expected(self) -> dict[str, np.ndarray]:
        pa = uniaxial_extension_path(self.material(), self.eps_dot0, self.t_end)
        sig = pa["sigma_xx_Pa"]
        pa["J_Pa_s"] = np.r_[0.0, np.cumsum(0.5 * (sig[1:] + sig[:-1]) * np.diff(pa["t_s"]))]
        return pa

    def evaluate(self, snapshots, result, setup):
        ts, P, area = centre_plane_momentum(snapshots, setup, self.layer, self.nx, self.dx)
        J = (P[0] - P) / area
        ex = self.expected()
        J_exp = np.interp(ts, ex["t_s"], ex["J_Pa_s"])
        J_end = float(ex["J_Pa_s"][-1])
        k_f = int(np.argmax(ex["D"] >= 1.0))
        sigma_f = float(ex["sigma_xx_Pa"][max(k_f - 1, 0)])
        tol = self.failure_steps * sigma_f * self.dt_courant / J_end + self.grad_norm
        self.artifacts = {"kind": "tension_intact", "t_s": ts, "J_Pa_s": J, "J_expected_Pa_s": J_exp,
                          "path": ex}
        dev = np.abs(J - J_exp) / J_end
        k = int(np.argmax(dev))
        note = (f"J_expected {J_end:.4g} Pa s (peak sigma_xx {ex['sigma_xx_Pa'].max():.3g} Pa, failure at strain "
                f"{ex['eps'][k_f]:.3g}, t = {ex['t_s'][k_f]:.3g} s of {self.t_end:.3g} s); tol = "
                f"{self.failure_steps} sigma_f dt / J + {self.grad_norm} = {tol:.3g}")
        return [self.record("spall_impulse", float(J[-1]), J_end, tol, note=note),
                self.record("impulse_path_max_dev", float(dev[k]), 0.0, tol, scale=1.0,
                            note=f"worst at t = {ts[k]:.3g} s: J = {J[k]:.4g} vs {J_exp[k]:.4g} Pa s")]
