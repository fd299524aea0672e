"""Strength, damage and tension problems on homogeneous uniaxial-strain loading paths.

Loading path (``collins_*``, ``ivanov_*``): a column of ``nx`` layers (periodic in y
and z) whose every particle starts with v_x = -eps_dot0 (x - x_c), the outer
``n_piston`` layers at each end held at that velocity. Each particle then keeps its
velocity (the stress is uniform, so no force acts inside), the column shortens as
x = x_c + (x0 - x_c)(1 - eps_dot0 t), and every interior particle follows the same
uniaxial-strain path: logarithmic strain eps(t) = -ln(1 - eps_dot0 t), no rotation.
The strain is measured from the positions (kinematics, not the engine's density).

Equivalent stress sigma_eq = sqrt(3/2 S:S): from ``Snapshot.deviatoric_stress`` when
the engine records it; otherwise from the path, sigma_eq = 2 G eps - 3 G eps_p (elastic
predictor minus the radial returns, exact for monotone uniaxial strain without a
damage-driven stress drop). Measured in the central layers (>= 4 layers from a
piston: the piston's own free-surface layers are 3 layers deep at h = 1.3 dx).

Tolerances (the same for every engine):

* Collins curves, 5 %: the derived sigma_eq amplifies a strain-rate error by
  2 G eps / Y <= 3.3 on this path; the plain SPH gradient at h = 1.3 dx is 0.65 %
  low (2.1 % in sigma_eq), and the curve is sampled after each snapshot's step
  (p moves by < 0.3 % per step). Constant yield (Y_i0 = 90 MPa) or mu_i = 0 is off
  by > 50 %.
* Ivanov damage, 0.02 absolute in D: D_expected = int d eps_p / eps_f(p) by the
  trapezoid rule over >= 40 snapshots of the engine's own eps_p(t), p(t) (rule
  error < 1e-3); a wrong B or p_c changes D by > 0.2.
* Tension of damaged material, 0.05 of the EOS impulse: the cohesion
  Y_d0 = 1 MPa transmits at most 2/3 Y_d0 across a plane (0.3 % of the EOS tension
  at the end of the path).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..model import OLIVINE, Material
from ..physics import damage as dmg
from ..physics import eos
from ..physics import strength as stren
from .base import Problem, Unsupported
from .setups import COLUMN_WIDTH, H_OVER_DX, centre_plane_momentum, column, layer_means, make_setup


class UniaxialStrainProblem(Problem):
    """Homogeneous uniaxial-strain compression (or extension) between two pistons."""

    nx, dx, n_piston, margin = 36, 1.0, 6, 4
    v_end = 150.0           # m/s, piston speed (eps_dot0 = 2 v_end / (nx dx))
    eps_target = 0.025      # final logarithmic strain
    n_snapshots = 25
    pre_mu = 0.0            # initial (hydrostatic) compression rho/rho0 - 1
    initial_damage = 0.0
    sign = 1.0              # 1 compression, -1 extension
    pistons = True

    def material(self) -> Material:
        return OLIVINE

    def setup(self, engine):
        mat = self.physics(self.material())
        pos, layer = column(self.nx, self.dx)
        self.layer = layer
        L, w = self.nx * self.dx, COLUMN_WIDTH * self.dx
        self.xc = 0.5 * L
        self.eps_dot0 = 2.0 * self.v_end / L
        vel = np.zeros_like(pos)
        vel[:, 0] = -self.sign * self.eps_dot0 * (pos[:, 0] - self.xc)
        fixed = ((layer < self.n_piston) | (layer >= self.nx - self.n_piston)) if self.pistons else None
        self.rho_init = self.material().rho0 * (1.0 + self.pre_mu)
        n = len(pos)
        s = make_setup(pos, self.dx, mat, velocity=vel, fixed=fixed, density=self.rho_init,
                       damage=np.full(n, float(self.initial_damage)), periodic=(False, True, True),
                       box=((-L, 0.0, 0.0), (2 * L, w, w)))
        stretch = np.exp(-self.sign * self.eps_target)
        t_end = abs(1.0 - stretch) / self.eps_dot0
        self.interior = (layer >= self.n_piston + self.margin) & (layer < self.nx - self.n_piston - self.margin)
        return s, {"t_end": t_end, "n_snapshots": self.n_snapshots}, None

    # -- measured path ------------------------------------------------------------------
    def strain(self, snap, setup) -> float:
        """Logarithmic compression strain of the interior from the layer positions."""
        x0 = layer_means(np.asarray(setup.body.position)[:, 0], self.layer, self.nx)
        x = layer_means(snap.position[:, 0], self.layer, self.nx)
        a, b = self.n_piston + self.margin, self.nx - self.n_piston - self.margin - 1
        return float(-np.log((x[b] - x[a]) / (x0[b] - x0[a])))

    def pressure(self, snap) -> float:
        sel = self.interior
        if snap.pressure is not None:
            return float(np.mean(snap.pressure[sel]))
        return float(np.mean(eos.pressure(snap.density[sel], snap.energy[sel], self.material())))

    def sigma_eq(self, snap, eps: float) -> tuple[float, str]:
        sel = self.interior
        if snap.deviatoric_stress is not None:
            return float(np.mean(stren.von_mises(snap.deviatoric_stress[sel]))), "S"
        if snap.plastic_strain is None:
            return float("nan"), "none"
        G = self.material().shear_modulus   # eps counts from the (hydrostatic) initial state: S = 0 there
        return float(2.0 * G * eps - 3.0 * G * np.mean(snap.plastic_strain[sel])), "eps_p"

    def path(self, snapshots, setup) -> dict[str, np.ndarray]:
        if snapshots[-1].deviatoric_stress is None and snapshots[-1].plastic_strain is None:
            raise Unsupported(f"{self.name}: the engine records neither deviatoric stress nor plastic strain "
                              "(no yield model to compare)")
        rows = []
        for s in snapshots:
            eps = self.strain(s, setup)
            seq, how = self.sigma_eq(s, eps)
            sel = self.interior
            eps_p = float(np.mean(s.plastic_strain[sel])) if s.plastic_strain is not None else np.nan
            rows.append((s.time, eps, self.pressure(s), seq, eps_p, float(np.mean(s.damage[sel]))))
        a = np.array(rows)
        self.stress_source = how if snapshots else "none"
        return {k: a[:, i] for i, k in enumerate(("t_s", "strain", "p_Pa", "sigma_eq_Pa", "eps_p", "D"))}


class CollinsProblem(UniaxialStrainProblem):
    """sigma_eq follows the Collins yield curve Y(p, D) along the path (yielding points:
    the elastic trial stress 2 G eps exceeds 1.2 Y)."""

    tol = 0.05

    def expected_yield(self, p, d):
        return stren.collins_yield(p, d, self.material())

    def evaluate(self, snapshots, result, setup):
        pa = self.path(snapshots, setup)
        y = self.expected_yield(pa["p_Pa"], pa["D"])
        G = self.material().shear_modulus
        yielding = (2.0 * G * pa["strain"] > 1.2 * y) & (pa["t_s"] > 0)
        self.artifacts = {"kind": "yield", **pa, "Y_expected_Pa": y, "yielding": yielding,
                          "stress_source": self.stress_source}
        if yielding.sum() < 3:
            return [self.record("sigma_eq_over_Y_max_dev", np.nan, 0.0, self.tol, scale=1.0,
                                note=f"{int(yielding.sum())} yielding snapshots")]
        ratio = pa["sigma_eq_Pa"][yielding] / y[yielding]
        k = int(np.nanargmax(np.abs(ratio - 1.0))) if np.isfinite(ratio).any() else 0
        worst = float(np.abs(ratio[k] - 1.0)) if np.isfinite(ratio).all() else np.nan
        p_at = pa["p_Pa"][yielding][k]
        return [self.record("sigma_eq_over_Y_max_dev", worst, 0.0, self.tol, scale=1.0,
                            note=f"{int(yielding.sum())} points, p {pa['p_Pa'][yielding].min():.3g}-"
                                 f"{pa['p_Pa'][yielding].max():.3g} Pa, worst at {p_at:.3g} Pa; "
                                 f"sigma_eq from {self.stress_source}")]


class CollinsIntactProblem(CollinsProblem):
    """Intact Lundborg branch: Collins strength with damage switched off (eps_fc = 1e30,
    so D stays 0); strain to 2.5 %, p to ~3 GPa, Y_i from 0.25 to 0.95 GPa."""

    name = "collins_intact_uniaxial"
    description = "uniaxial strain: sigma_eq = Y_i(p) (Lundborg), damage off"

    def material(self) -> Material:
        return dataclasses.replace(OLIVINE, name="olivine-no-damage", eps_fc=1e30)


class CollinsDamagedProblem(CollinsProblem):
    """Fully damaged material (D = 1 from the start): Y = Y_d = Y_d0 + mu_d p below
    ~1 GPa, Y = Y_i above (where Y_d > Y_i), Y_d capped at Y_d,lim."""

    name = "collins_damaged_uniaxial"
    description = "uniaxial strain, D = 1: sigma_eq = min-rule of Y_d(p), Y_i(p)"
    initial_damage = 1.0


class IvanovDamageProblem(UniaxialStrainProblem):
    """Ivanov damage along the path, pre-compressed (hydrostatic, p0 = 0.6 GPa > p_c) so
    that eps_f = B (p - p_c) is pressure dependent throughout: D(t) must equal
    min(1, int d eps_p / eps_f(p)) of the engine's own eps_p(t) and p(t)."""

    name = "ivanov_damage_uniaxial"
    description = "uniaxial strain from 0.6 GPa: D(t) = int d eps_p / max(eps_fc, B (p - p_c))"
    pre_mu = 0.0048
    eps_target = 0.03
    n_snapshots = 48
    tol = 0.02

    def evaluate(self, snapshots, result, setup):
        pa = self.path(snapshots, setup)
        mat = self.material()
        eps_f = dmg.failure_strain(pa["p_Pa"], mat)
        inc = np.diff(pa["eps_p"]) * 0.5 * (1.0 / eps_f[1:] + 1.0 / eps_f[:-1])
        d_exp = np.minimum(1.0, float(self.initial_damage) + np.r_[0.0, np.cumsum(inc)])
        self.artifacts = {"kind": "damage", **pa, "D_expected": d_exp}
        if not np.isfinite(pa["eps_p"]).all():
            return [self.record("damage_max_abs_error", np.nan, 0.0, self.tol, scale=1.0,
                                note="engine records no plastic strain")]
        sel = (d_exp > 0.02) & (d_exp < 0.98)
        if sel.sum() < 3:
            return [self.record("damage_max_abs_error", np.nan, 0.0, self.tol, scale=1.0,
                                note=f"only {int(sel.sum())} snapshots with 0.02 < D < 0.98")]
        err = np.abs(pa["D"][sel] - d_exp[sel])
        k = int(np.argmax(err))
        return [self.record("damage_max_abs_error", float(err[k]), 0.0, self.tol, scale=1.0,
                            note=f"{int(sel.sum())} snapshots; worst D = {pa['D'][sel][k]:.3f} vs "
                                 f"{d_exp[sel][k]:.3f} at p = {pa['p_Pa'][sel][k]:.3g} Pa")]


class DamagedTensionProblem(UniaxialStrainProblem):
    """Fully damaged material carries no tension (MODEL §7: D = 1 => p >= 0). A free
    column of D = 1 olivine (no pistons) is stretched, v_x = eps_dot0 (x - x_c): the
    momentum of the right half must stay constant (no tensile force across the centre
    plane) until the free-surface signals arrive. Compared: the tensile impulse
    transmitted, (P(0) - P(t)) / A, as a fraction of the impulse the EOS tension
    K eps(t) would transmit. A material that carries tension gives ~1."""

    name = "tension_damaged_no_tension"
    description = "D = 1 material in uniaxial extension transmits no tension (p >= 0)"
    initial_damage = 1.0
    sign = -1.0
    pistons = False
    eps_target = 0.004
    nx, v_end, n_snapshots = 40, 100.0, 10
    tol = 0.05

    def setup(self, engine):
        s, o, g = super().setup(engine)
        # the release from the free ends (c_L) must not reach the centre plane
        c = self.material().longitudinal_wave_speed
        o["t_end"] = min(o["t_end"], 0.8 * (0.5 * self.nx * self.dx - 2.0 * H_OVER_DX * self.dx) / c)
        return s, o, g

    def evaluate(self, snapshots, result, setup):
        ts, P, area = centre_plane_momentum(snapshots, setup, self.layer, self.nx, self.dx)
        K = self.material().bulk_modulus
        # EOS tension impulse: int_0^t K eps(t') dt', eps = ln(1 + eps_dot0 t')
        tt = np.linspace(0.0, ts[-1], 2001)
        imp_eos = np.trapezoid(K * np.log1p(self.eps_dot0 * tt), tt)
        transmitted = (P[0] - P[-1]) / area
        self.artifacts = {"kind": "tension", "t_s": ts, "P": P, "area": area, "eos_impulse": imp_eos}
        return [self.record("tensile_impulse_over_eos", transmitted / imp_eos, 0.0, self.tol, scale=1.0,
                            note=f"EOS impulse {imp_eos:.3g} Pa s over {ts[-1]:.3g} s")]
