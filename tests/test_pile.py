"""Host pile diagnostics (rubblebridge.pile): the settle rule on measured-like series, the rattle
floor, the escaper test, internal motion."""

from __future__ import annotations

import numpy as np
import pytest

from rubblebridge.pile import SettleMonitor, SettleRule, internal_motion, leaving, rattle_energy

G = 6.674e-11


def _feed(rule, ke, floor, vb):
    mon = SettleMonitor()
    for i, (k, f, v) in enumerate(zip(ke, floor, vb)):
        if mon.update(rule, k, f, v):
            return i, "settled"
        if mon.stalled(rule):
            return i, "stalled"
    return None, "no"


RULE = SettleRule(window=20, vmax=0.05, floor_factor=10.0, plateau_drop=0.2, stall=100)


def test_plateau_settles_after_a_full_window():
    """A KE plateau at 5x the floor with the pebbles still: settled once the window is full."""
    n = 60
    ke = np.full(n, 5e-5) * (1 + 0.05 * np.sin(np.arange(n)))
    assert _feed(RULE, ke, np.full(n, 1e-5), np.full(n, 0.01)) == (19, "settled")


def test_decay_below_the_limit_is_not_a_plateau():
    """KE below 10x floor but still falling by a factor 2 per 10 segments: no plateau, so not settled
    until the decay has stopped (the same series with the plateau test off settles at once)."""
    n = 120
    ke = np.where(np.arange(n) < 60, 9e-5 * 0.5 ** (np.arange(n) / 10), 9e-5 * 0.5**6)
    i, what = _feed(RULE, ke, np.full(n, 1e-5), np.full(n, 0.01))
    assert what == "settled" and i >= 60 + 10  # needs the flat part in the second half of the window
    loose = SettleRule(window=20, vmax=0.05, floor_factor=10.0, plateau_drop=0.99, stall=100)
    assert _feed(loose, ke, np.full(n, 1e-5), np.full(n, 0.01)) == (19, "settled")


def test_one_moving_pebble_restarts_the_window():
    n = 60
    vb = np.full(n, 0.01)
    vb[15] = 0.2
    assert _feed(RULE, np.full(n, 5e-5), np.full(n, 1e-5), vb) == (35, "settled")


def test_fixed_ke_limit_overrides_the_floor():
    rule = SettleRule(window=5, vmax=0.05, floor_factor=10.0, ke_max=1e-4)
    assert not rule.quiet(1.1e-4, 1e-3, 0.0) and rule.quiet(0.9e-4, 1e-9, 0.0)


def test_stall_when_loud_and_flat():
    """KE flat at 100x the floor (never quiet): stalled after exactly `stall` segments; a KE or a
    bulk speed that is still falling is not a stall."""
    n = 300
    assert _feed(RULE, np.full(n, 1e-3), np.full(n, 1e-5), np.full(n, 0.01)) == (99, "stalled")
    falling = 1e-3 * 0.5 ** (np.arange(n) / 20)
    assert _feed(RULE, falling, np.full(n, 1e-9), np.full(n, 0.01)) == (None, "no")
    # KE at its floor but pebbles still creeping, ever slower (0.2 -> 0.055 v_esc): no stall
    creep = 0.2 * 0.5 ** (np.arange(110) / 60)
    assert _feed(RULE, np.full(110, 3e-5), np.full(110, 1e-5), creep) == (None, "no")
    assert _feed(RULE, np.full(n, 3e-5), np.full(n, 1e-5), np.full(n, 0.2)) == (99, "stalled")


def test_monitor_reset():
    mon = SettleMonitor()
    for _ in range(5):
        mon.update(RULE, 1e-5, 1e-5, 0.0)
    assert mon.quiet == 5
    mon.reset()
    assert (mon.quiet, mon.loud, mon.ke, mon.vb) == (0, 0, [], [])


def test_rattle_energy():
    """sum 0.5 m (|a| dt)^2: a 2 kg pebble at |a| = 3 m/s^2 (4 s steps) gives 0.5*2*144 = 144 J."""
    acc = np.array([[0.0, 3.0, 0.0], [0.0, 0.0, 0.0]])
    assert rattle_energy(np.array([2.0, 5.0]), acc, 4.0) == pytest.approx(144.0, rel=1e-15)


def test_rattle_energy_adds_the_lithostatic_load():
    """Three pebbles on a line about their centre of mass (r = 1 m): B at 3 m (m 2 kg, |g| 4), A at
    2 m (3 kg, |g| 5), C at the centre (1 kg, g 0). Pressure under A: m_B |g_B| / (4 pi 3^2); under C
    that plus m_A |g_A| / (4 pi 2^2); the load adds P pi r^2 / m to |g|."""
    x = np.array([[2.0, 0, 0], [-3.0, 0, 0], [0.0, 0, 0]])
    m = np.array([3.0, 2.0, 1.0])
    acc = np.array([[-5.0, 0, 0], [4.0, 0, 0], [0.0, 0, 0]])
    pa = 2 * 4 / (4 * np.pi * 9)
    pc = pa + 3 * 5 / (4 * np.pi * 4)
    a = np.array([5 + pa * np.pi / 3, 4.0, pc * np.pi / 1])
    assert rattle_energy(m, acc, 0.5, x, np.ones(3)) == pytest.approx(0.5 * np.sum(m * a**2) * 0.25, rel=1e-14)


def test_internal_motion_removes_rigid_rotation():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(50, 3))
    m = rng.uniform(1, 2, 50)
    w = np.array([0.1, -0.2, 0.3])
    v = np.cross(w, x) + [1.0, 2.0, 3.0]
    com, vcom, vint, omega = internal_motion(x, v, m)
    np.testing.assert_allclose(omega, w, rtol=1e-12)
    np.testing.assert_allclose(vint, 0, atol=1e-12)
    np.testing.assert_allclose(vcom, [1.0, 2.0, 3.0] + np.cross(w, com), rtol=1e-12)


def test_leaving_uses_the_apocentre():
    """Point mass mu; at r = 10 a pebble moving out at v: unbound for v^2 > 2 mu / r; bound on a
    radial orbit it turns at r_a = -mu / e (e: specific energy) and leaves when r_a > the box half side."""
    mu = 100.0
    dx = np.array([[10.0, 0, 0]] * 4)
    v_esc = np.sqrt(2 * mu / 10.0)
    dv = np.array([[1.01 * v_esc, 0, 0], [0.9 * v_esc, 0, 0], [-1.5 * v_esc, 0, 0], [0.5 * v_esc, 0, 0]])
    e = 0.5 * (0.9 * v_esc) ** 2 - mu / 10.0
    r_apo = -mu / e  # 2a of the degenerate (radial) ellipse
    out = leaving(dx, dv, mu, far=5.0, box_half=r_apo * 0.99)
    assert out.tolist() == [True, True, False, False]
    assert leaving(dx, dv, mu, far=5.0, box_half=r_apo * 1.01).tolist() == [True, False, False, False]
    assert not leaving(dx, dv, mu, far=20.0, box_half=1.0).any()  # nobody is far out
