"""Kernel and elastic-wave problems: ``kernel`` (normalisation, partition of unity and
gradient identity of the cubic B-spline) and ``elastic_wave`` (longitudinal wave speed)."""


from __future__ import annotations

import dataclasses

import numpy as np

from ..model import OLIVINE, Material
from ..physics import kernel as kern
from .base import Problem, Record, Unsupported, is_reference_engine
from .setups import COLUMN_WIDTH, H_OVER_DX, column, layer_means, make_setup


class KernelProblem(Problem):
    """Cubic B-spline: normalisation by quadrature (1/2/3-D), and on lattices the
    partition of unity sum_j V_j W_ij = 1 and the gradient identity
    sum_j V_j (x_j - x_i) (x) grad_i W_ij = I (h = dx in 1-D, h = 2 dx in 3-D)."""

    name = "kernel"
    description = "kernel normalisation and gradient (quadrature and lattice sums)"
    tol = 1e-3

    def setup(self, engine):  # pragma: no cover - run() is overridden
        raise Unsupported("kernel needs no solver run")

    def evaluate(self, snapshots, result, setup):  # pragma: no cover
        return []

    def run(self, engine, workdir):
        if not is_reference_engine(engine):
            raise Unsupported(f"kernel checks rubblebridge.physics.kernel, the reference engine's kernel; "
                              f"engine {engine!r} uses its own kernel internally, which cannot be called")
        return self.records()

    def records(self) -> list[Record]:
        out = []
        h = 1.0
        r = np.linspace(0.0, 2.0 * h, 200001)
        for dim, shell in ((1, lambda r: 2.0 * np.ones_like(r)), (2, lambda r: 2 * np.pi * r),
                           (3, lambda r: 4 * np.pi * r**2)):
            integral = np.trapezoid(kern.w(r, h, dim) * shell(r), r)
            out.append(self.record(f"normalisation_{dim}d_quadrature", integral, 1.0, self.tol))
        # 1-D lattice, h = dx
        g = np.arange(-4, 5).astype(float)
        out.append(self.record("partition_of_unity_1d_h=dx", kern.w(np.abs(g), 1.0, 1).sum(), 1.0, self.tol))
        grad1 = np.sum(g * kern.grad_w(-g[:, None], 1.0, 1)[:, 0])
        out.append(self.record("gradient_identity_1d_h=dx", grad1, 1.0, self.tol))
        # 3-D simple cubic lattice, h = 2 dx
        g3 = np.arange(-5, 6).astype(float)
        X = np.stack(np.meshgrid(g3, g3, g3, indexing="ij"), -1).reshape(-1, 3)
        hh = 2.0
        out.append(self.record("partition_of_unity_3d_h=2dx", kern.w(np.linalg.norm(X, axis=1), hh).sum(),
                               1.0, self.tol))
        M = np.einsum("pa,pb->ab", X, kern.grad_w(-X, hh))
        out.append(self.record("gradient_identity_3d_h=2dx_max", 1.0 + np.abs(M - np.eye(3)).max(), 1.0, self.tol))
        gsum = np.abs(kern.grad_w(-X + np.array([0.3, 0.1, -0.2]), hh).sum(0)).max()
        # grad of a constant field at an off-lattice point: sum_j V_j grad W = grad(1) = 0, scale 1/h
        out.append(self.record("gradient_of_constant_3d_off_lattice", gsum, 0.0, self.tol, scale=1.0 / hh))
        return out


# --------------------------------------------------------------------------- elastic wave


class ElasticWaveProblem(Problem):
    """Small velocity pulse in a fully periodic column of linear-elastic olivine
    (linear EOS): each half travels at c_L = sqrt((K + 4G/3)/rho0) (uniaxial strain)."""

    name = "elastic_wave"
    description = "1-D longitudinal wave speed vs sqrt((K + 4G/3)/rho)"
    nx, dx, amplitude, sigma_dx = 160, 1.0, 1.0, 8.0
    travel = 0.3  # fraction of the column length each pulse travels
    tol = 0.02
    width, h_over_dx = COLUMN_WIDTH, H_OVER_DX

    def material(self) -> Material:
        return dataclasses.replace(OLIVINE, name="olivine-linear-elastic", eos="linear", strength="elastic")

    def setup(self, engine):
        mat = self.physics(self.material())
        pos, layer = column(self.nx, self.dx, self.width)
        self.layer = layer
        L = self.nx * self.dx
        self.x0 = 0.5 * L
        vel = np.zeros_like(pos)
        vel[:, 0] = self.amplitude * np.exp(-0.5 * ((pos[:, 0] - self.x0) / (self.sigma_dx * self.dx)) ** 2)
        w = self.width * self.dx
        s = make_setup(pos, self.dx, mat, velocity=vel, periodic=(True, True, True),
                       box=((0.0, 0.0, 0.0), (L, w, w)), h=self.h_over_dx * self.dx)
        self.c_expected = self.material().longitudinal_wave_speed
        t_end = self.travel * L / self.c_expected
        return s, {"t_end": t_end, "n_snapshots": 12}, None

    def evaluate(self, snapshots, result, setup):
        L = self.nx * self.dx
        ts, xs = [], []
        for snap in snapshots:
            x = snap.position[:, 0]
            d = np.mod(x - self.x0 + 0.5 * L, L) - 0.5 * L   # signed distance from the start, periodic
            vx = snap.velocity[:, 0]
            right = d > 0
            wgt = np.clip(vx[right], 0.0, None) ** 2
            if snap.time < 3.0 * self.sigma_dx * self.dx / self.c_expected or wgt.sum() == 0:
                continue
            ts.append(snap.time)
            xs.append(np.sum(wgt * d[right]) / wgt.sum())
        self.artifacts = {"kind": "wave", "t_s": np.array(ts), "x_m": np.array(xs), "c_expected": self.c_expected,
                          "profile_x_m": None}
        if snapshots:
            last = snapshots[-1]
            self.artifacts.update(profile_x_m=layer_means(last.position[:, 0], self.layer, self.nx),
                                  profile_v_m_s=layer_means(last.velocity[:, 0], self.layer, self.nx),
                                  profile_t_s=last.time)
        if len(ts) < 3:
            return [self.record("wave_speed_m_s", np.nan, self.c_expected, self.tol, note="too few snapshots")]
        c = np.polyfit(ts, xs, 1)[0]
        return [self.record("wave_speed_m_s", c, self.c_expected, self.tol)]
