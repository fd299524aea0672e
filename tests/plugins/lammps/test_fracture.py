"""Tensile failure variants (rubblebridge.physics.fracture, Material.tensile_failure): the flaw
statistics, the principal stress, both engines on one discretisation, and the verification
problems failing when their physics is broken on purpose."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rubblebridge.errors import InputError
from rubblebridge.model import OLIVINE, Material
from rubblebridge.physics import fracture as frac
from rubblebridge.verify import problems as P
from rubblebridge.verify.fracture import GradyKippTensionProblem, PminTensionProblem, PrincipalTensionProblem

GK = dataclasses.replace(OLIVINE, tensile_failure="grady-kipp")


def test_flaw_uniforms_are_uniform_and_depend_on_id_and_seed():
    u = frac.flaw_uniform(np.arange(1, 200001), 1)
    assert 0.0 < u.min() and u.max() < 1.0
    # Kolmogorov-Smirnov distance of 2e5 uniforms: 1.36 / sqrt(n) at 5 %
    d = np.abs(np.sort(u) - (np.arange(1, u.size + 1) - 0.5) / u.size).max()
    assert d < 1.36 / math.sqrt(u.size)
    assert not np.array_equal(u, frac.flaw_uniform(np.arange(1, 200001), 2))
    assert frac.flaw_uniform(np.array([7]), 1)[0] == u[6]   # a function of the id alone


def test_weibull_flaws_count_and_size_dependence():
    """Flaws with eps_min < eps among N particles of grain volume V: N (1 - exp(-k V eps^m));
    the weakest of a body of volume V_b scales as (k V_b)^(-1/m) (Gumbel mean Gamma(1+1/m))."""
    n, v = 400000, 1.0
    eps_min = frac.weakest_flaw_strain(np.arange(1, n + 1), np.full(n, v), GK)
    k, m = GK.weibull_k, GK.weibull_m
    for eps in (0.5e-4, 1e-4, 1.3e-4):
        expect = n * -np.expm1(-k * v * eps**m)
        assert abs((eps_min < eps).sum() - expect) < 4 * math.sqrt(expect) + 1
    # weakest flaw of 1000 bodies of 400 particles vs the Poisson process of the whole body
    bodies = eps_min.reshape(1000, 400).min(axis=1)
    theory = math.gamma(1 + 1 / m) * (k * 400 * v) ** (-1 / m)
    assert bodies.mean() == pytest.approx(theory, rel=0.01)
    # broken on purpose: m = 8 gives another mean
    assert abs(theory / (math.gamma(1 + 1 / 8) * (k * 400 * v) ** (-1 / 8)) - 1) > 0.1


def test_active_flaws_and_growth_law():
    eps_min, v, n_tot = np.array([1e-4]), np.array([1.0]), frac.flaws_total(1000)
    assert n_tot == pytest.approx(math.log(1000))
    assert frac.active_flaws(np.array([0.99e-4]), eps_min, v, GK, n_tot)[0] == 0.0
    assert frac.active_flaws(np.array([1e-4]), eps_min, v, GK, n_tot)[0] == 1.0
    assert frac.active_flaws(np.array([1e-2]), eps_min, v, GK, n_tot)[0] == n_tot
    # one step of growth from D = 0.001 in deep tension: cbrt(D) grows by c_g dt / h
    S = np.zeros((1, 3, 3))
    d = frac.tensile_damage(np.array([1e-3]), np.array([-2e8]), S, 1e-6, np.array([1.0]), eps_min, v, 1.0, GK)
    assert np.cbrt(d[0]) - 0.1 == pytest.approx(0.4 * GK.longitudinal_wave_speed * 1e-6, rel=1e-9)
    # no growth in compression
    d = frac.tensile_damage(np.array([1e-3]), np.array([2e8]), S, 1e-6, np.array([1.0]), eps_min, v, 1.0, GK)
    assert d[0] == 1e-3


def test_max_principal_matches_eigvalsh():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(2000, 3, 3)) * 1e7
    S = 0.5 * (A + np.swapaxes(A, 1, 2))
    p = rng.normal(size=2000) * 1e7
    ref = np.linalg.eigvalsh(S)[:, -1] - p
    assert np.allclose(frac.max_principal(S, p), ref, rtol=0, atol=1e-8 * np.abs(S).max())
    diag = np.zeros((1, 3, 3))
    diag[0] = np.diag([3e6, -1e6, -2e6])
    assert frac.max_principal(diag, np.array([1e6]))[0] == pytest.approx(2e6)
    assert frac.max_principal(np.zeros((1, 3, 3)), np.array([-5e6]))[0] == 5e6


def test_tension_factor():
    p = np.array([-1e7, -1e7, 1e7])
    d = np.array([0.25, 1.0, 0.5])
    assert np.array_equal(frac.tension_factor(p, d, GK), [-0.75e7, 0.0, 1e7])
    assert np.array_equal(frac.tension_factor(p, d, OLIVINE), [-1e7, 0.0, 1e7])


@pytest.mark.parametrize("bad", [{"tensile_failure": "weibull"}, {"weibull_m": 0.5}, {"crack_speed": 2.0},
                                 {"tensile_strength": -1.0}, {"flaw_seed": 1.5},
                                 {"tensile_failure": "pmin", "strength": "hydro"}])
def test_bad_tensile_options_are_refused_with_the_key(bad):
    key = next(iter(bad))
    with pytest.raises(InputError, match=f"material.{key}"):
        Material(**bad)


# ----------------------------------------------------------------------------- engines

pytest.importorskip("lammps")

from test_lammps_rubble import TOL, rel_diffs, run  # noqa: E402


def extension_column(mat: Material, eps_dot: float = 0.5):
    """A free column stretched at eps_dot (1/s): tension from the first step (~5e-5 s each);
    the strain after 20 steps (4.6e-4) is just below the model's own spall strain (4.7e-4), so
    the thresholds below are crossed within the 20 steps and twice the threshold is not."""
    pos, layer = P.column(40, 1.0)
    vel = np.zeros_like(pos)
    vel[:, 0] = eps_dot * (pos[:, 0] - 20.0)
    L, w = 40.0, P.COLUMN_WIDTH * 1.0
    return P.make_setup(pos, 1.0, mat, velocity=vel, periodic=(False, True, True),
                        box=((-L, 0.0, 0.0), (2 * L, w, w)))


VARIANTS = {"pmin": dict(tensile_failure="pmin", tensile_strength=30e6),
            "principal": dict(tensile_failure="principal", tensile_strength=30e6),
            "grady-kipp": dict(tensile_failure="grady-kipp", weibull_k=5e31)}
STEPS = {"t_end": 1.0, "n_snapshots": 1, "max_steps": 20}


@pytest.mark.parametrize("name", list(VARIANTS))
def test_engines_agree_on_tensile_failure(tmp_path, name):
    setup = extension_column(dataclasses.replace(OLIVINE, **VARIANTS[name]))
    a, _ = run("reference", setup, STEPS, tmp_path)
    b, _ = run("lammps-rubble", setup, STEPS, tmp_path)
    assert a[-1].step == b[-1].step == 20
    d = rel_diffs(a[-1], b[-1], np.array([80.0, P.COLUMN_WIDTH, P.COLUMN_WIDTH]))
    assert max(d.values()) <= TOL, d
    dmg = np.asarray(a[-1].damage)
    assert dmg.max() > 0.0 and (dmg > 0).sum() > 50    # not vacuous: the criterion has acted
    # broken on purpose in the plugin only: another threshold / other flaws
    broken = {"pmin": {"tensile_strength": 60e6}, "principal": {"tensile_strength": 60e6},
              "grady-kipp": {"flaw_seed": 2.0}}[name]
    wrong = dataclasses.replace(setup, materials=(dataclasses.replace(setup.materials[0], **broken),))
    c, _ = run("lammps-rubble", wrong, STEPS, tmp_path, tag="broken")
    assert np.abs(np.asarray(c[-1].damage) - dmg).max() > 0.1


@pytest.mark.parametrize("engine", ["reference", "lammps-rubble"])
@pytest.mark.parametrize("cls,broken,failing", [
    (PminTensionProblem, {"tensile_strength": 39e6}, "spall_impulse"),
    (PrincipalTensionProblem, {"tensile_strength": 39e6}, "spall_impulse"),
    (GradyKippTensionProblem, {"crack_speed": 0.8}, "crack_growth_rate"),
    (GradyKippTensionProblem, {"weibull_k": 4e38}, "first_activation_time")])
def test_tensile_verification_passes_and_fails_when_broken(tmp_path, engine, cls, broken, failing):
    good = {r.quantity: r for r in cls().run(engine, tmp_path / "good")}
    assert all(r.passed for r in good.values()), good
    bad = {r.quantity: r for r in cls(modify=broken).run(engine, tmp_path / "bad")}
    assert not bad[failing].passed, bad[failing]


def test_other_lammps_engines_say_they_do_not_model_tensile_failure():
    """MACHDYN and PERI have no Grady-Kipp: their mapping notes say so (logged at run start);
    the model as written gets no such note."""
    import rubblebridge.plugins
    from rubblebridge.model import MATERIALS
    from rubblebridge_lammps import materials as M

    reg = rubblebridge.plugins.get_registry()
    o_ul = reg.get("solver", "lammps-smd").Options()
    o_pe = reg.get("solver", "lammps-peri").Options()
    for mat, expect in ((MATERIALS["olivine"], True), (MATERIALS["olivine-thesis"], False)):
        for mapped in (M.ulsph(mat, o_ul), M.tlsph(mat, o_ul), M.peri(mat, o_pe, 1.0, "cubic")):
            assert any("tensile_failure = grady-kipp not modelled" in n for n in mapped.notes) == expect
