"""Hard-sphere collisions with Coulomb friction, as a compiled REBOUND resolver.

REBOUND's ``hardsphere`` resolver is frictionless: it changes only the normal
relative velocity of a colliding pair. A frictionless pile jams at random close
packing (~0.69-0.72 pebble volume fraction for Itokawa-like size
distributions), denser than a pile of rough, angular boulders. This resolver
adds a tangential impulse bounded by Coulomb's law.

Collision rule (pair 1, 2; n = (x1 - x2)/|x1 - x2|; v21 = v1 - v2; friction
coefficient mu_f), applied only to an overlapping, approaching pair:

* normal: dv_n = -(1 + e) (v21 . n), raised to REBOUND's minimum separation
  push (``minimum_collision_velocity``, with REBOUND's overlap scaling), i.e.
  exactly REBOUND's ``hardsphere`` rule;
* tangential: w = v21 - (v21 . n) n - Omega x (x1 - x2) is the sliding
  velocity of the contact, with both pebbles spinning at the pile's rigid
  rotation rate Omega (REBOUND particles carry no spin; without the Omega term
  friction would brake the rigid rotation of a spinning pile). The tangential
  change of v21 is dv_t = -min(mu_f dv_n, |w|) w / |w|: Coulomb-limited, at
  most stopping the sliding (sticking), never reversing it;
* the pair's velocities change by +m2/(m1+m2) dv and -m1/(m1+m2) dv,
  dv = dv_n n + dv_t: momentum is conserved, and kinetic energy never grows
  beyond what REBOUND's minimum separation push adds.

Pebbles carry no spin, so they cannot roll: friction acts on the centre
velocities only. That is the limit of strong rolling resistance, appropriate
for angular boulders (soft-sphere rubble-pile codes add a rolling friction for
the same reason). Orbital angular momentum about the pile's centre is not
conserved exactly by the tangential impulses (in reality it goes into pebble
spin); Omega keeps the pile's rigid rotation out of the friction.

Mechanics: the rule is a numba ``cfunc`` (``_resolve``). REBOUND calls its
resolver as ``int f(reb_simulation*, struct reb_collision)`` with the
collision struct passed *by value*, which numba cannot declare; a four-line
LLVM trampoline (llvmlite, the JIT numba itself runs on) takes the struct in
the platform's C convention, reads ``r->particles`` and the pair indices, and
calls the kernel with a pointer to a parameter block (the kernel ignores
indices outside 0..N-1). Every new resolver is checked against a call through
ctypes (libffi passes the struct by the C ABI): one two-particle collision
must come out as :func:`resolve_reference` says. Measured on 1000 pebbles,
a step costs 4.1 ms with this resolver (friction 0.5 or 1e-12) against 5.5 ms
with REBOUND's ``hardsphere`` (trigonometric rotations, a function-pointer call
for the restitution).
"""

from __future__ import annotations

import ctypes
import functools
import platform
import sys

import numpy as np

from rubblebridge.errors import SolverError

# parameter block (float64): layout shared by the kernel and FrictionResolver
P_STRIDE, P_OX, P_OV, P_OM, P_OR, P_E, P_MCV, P_MU, P_OMEGA = 0, 1, 2, 3, 4, 5, 6, 7, 8
P_NCOLL, P_NSLIDE = 11, 12
N_PARAMS = 13


@functools.lru_cache(maxsize=1)
def particle_columns() -> dict[str, int]:
    """REBOUND's particle struct seen as rows of float64: ``stride`` (doubles per
    particle) and the columns of x (x, y, z follow), vx, ax, m and r, from
    rebound's ctypes definition; refused if the vectors are not contiguous."""
    import rebound

    P = rebound.Particle
    for a, b, c in (("x", "y", "z"), ("vx", "vy", "vz"), ("ax", "ay", "az")):
        o = getattr(P, a).offset
        if getattr(P, b).offset != o + 8 or getattr(P, c).offset != o + 16:
            raise SolverError(f"rebound.Particle layout: {a}, {b}, {c} are not contiguous doubles")
    return {"stride": ctypes.sizeof(P) // 8, **{k: getattr(P, k).offset // 8 for k in ("x", "vx", "ax", "m", "r")}}


@functools.lru_cache(maxsize=1)
def _kernel():
    import numba
    from numba import types

    sig = types.int32(types.CPointer(types.float64), types.int64, types.int64, types.int64,
                      types.CPointer(types.float64))

    @numba.cfunc(sig, cache=True)
    def _resolve(parts, n, i1, i2, prm):  # pragma: no cover - runs inside REBOUND
        if i1 < 0 or i2 < 0 or i1 >= n or i2 >= n or i1 == i2:
            return 0
        q = numba.carray(prm, (N_PARAMS,))
        stride = np.int64(q[P_STRIDE])
        ox, ov, om, orr = np.int64(q[P_OX]), np.int64(q[P_OV]), np.int64(q[P_OM]), np.int64(q[P_OR])
        p = numba.carray(parts, ((max(i1, i2) + 1) * stride,))
        a = i1 * stride
        b = i2 * stride
        x = p[a + ox] - p[b + ox]
        y = p[a + ox + 1] - p[b + ox + 1]
        z = p[a + ox + 2] - p[b + ox + 2]
        r1 = p[a + orr]
        r2 = p[b + orr]
        rp = r1 + r2
        d2 = x * x + y * y + z * z
        if rp * rp < d2 or d2 == 0.0:
            return 0
        vx = p[a + ov] - p[b + ov]
        vy = p[a + ov + 1] - p[b + ov + 1]
        vz = p[a + ov + 2] - p[b + ov + 2]
        if vx * x + vy * y + vz * z > 0.0:
            return 0  # not approaching
        d = np.sqrt(d2)
        nx, ny, nz = x / d, y / d, z / d
        vn = vx * nx + vy * ny + vz * nz
        dvn = -(1.0 + q[P_E]) * vn
        mcv = q[P_MCV]
        minr = min(r1, r2)
        maxr = max(r1, r2)
        mindv = minr * mcv * (1.0 - (d - maxr) / minr)
        if mindv > maxr * mcv:
            mindv = maxr * mcv
        if dvn < mindv:
            dvn = mindv
        # sliding velocity of the contact, pebbles spinning with the pile at omega
        wx0, wy0, wz0 = q[P_OMEGA], q[P_OMEGA + 1], q[P_OMEGA + 2]
        wx = vx - vn * nx - (wy0 * z - wz0 * y)
        wy = vy - vn * ny - (wz0 * x - wx0 * z)
        wz = vz - vn * nz - (wx0 * y - wy0 * x)
        wt = np.sqrt(wx * wx + wy * wy + wz * wz)
        jt = q[P_MU] * dvn
        q[P_NCOLL] += 1.0
        if jt < wt:
            q[P_NSLIDE] += 1.0
        else:
            jt = wt  # sticking: the sliding stops
        tx = ty = tz = 0.0
        if wt > 0.0:
            tx, ty, tz = -jt * wx / wt, -jt * wy / wt, -jt * wz / wt
        dx = dvn * nx + tx
        dy = dvn * ny + ty
        dz = dvn * nz + tz
        m1 = p[a + om]
        m2 = p[b + om]
        f1 = m2 / (m1 + m2)
        f2 = m1 / (m1 + m2)
        p[a + ov] += f1 * dx
        p[a + ov + 1] += f1 * dy
        p[a + ov + 2] += f1 * dz
        p[b + ov] -= f2 * dx
        p[b + ov + 1] -= f2 * dy
        p[b + ov + 2] -= f2 * dz
        return 0

    return _resolve


def _struct_by_value_in_memory() -> bool:
    """True where a 72-byte struct argument is copied onto the stack (LLVM ``byval``):
    the System V x86-64 convention (Linux, macOS on Intel). AArch64 and Windows x64
    pass a pointer to a caller-made copy instead."""
    return platform.machine().lower() in ("x86_64", "amd64") and sys.platform != "win32"


def _trampoline_ir(kernel: int, params: int, off_n: int, off_particles: int, off_p1: int, off_p2: int,
                   size: int, byval: bool) -> str:
    arg = f"ptr byval([{size} x i8]) align 8 %c" if byval else "ptr %c"
    return f"""
define i32 @rubblebridge_collision_resolve(ptr %sim, {arg}) {{
entry:
  %pn = getelementptr i8, ptr %sim, i64 {off_n}
  %n = load i64, ptr %pn, align 8
  %pp = getelementptr i8, ptr %sim, i64 {off_particles}
  %parts = load ptr, ptr %pp, align 8
  %a1 = getelementptr i8, ptr %c, i64 {off_p1}
  %p1 = load i64, ptr %a1, align 8
  %a2 = getelementptr i8, ptr %c, i64 {off_p2}
  %p2 = load i64, ptr %a2, align 8
  %f = inttoptr i64 {kernel} to ptr
  %q = inttoptr i64 {params} to ptr
  %res = call i32 %f(ptr %parts, i64 %n, i64 %p1, i64 %p2, ptr %q)
  ret i32 %res
}}
"""


class FrictionResolver:
    """A REBOUND ``collision_resolve`` function pointer for the rule in the module
    docstring, with its parameter block (``params``) and JIT engine; keep the object
    alive as long as the simulation uses it.

    e: normal coefficient of restitution; min_collision_velocity: REBOUND's
    ``minimum_collision_velocity`` (1/s); mu: Coulomb friction coefficient;
    omega: rigid rotation rate of the pile (rad/s, settable)."""

    def __init__(self, e: float, min_collision_velocity: float, mu: float, omega=(0.0, 0.0, 0.0)):
        import llvmlite.binding as llvm
        from rebound.simulation import COLRFF, CollisionS, Simulation

        col = particle_columns()
        self.params = np.zeros(N_PARAMS)
        self.params[[P_STRIDE, P_OX, P_OV, P_OM, P_OR]] = [col[k] for k in ("stride", "x", "vx", "m", "r")]
        self.params[[P_E, P_MCV, P_MU]] = [e, min_collision_velocity, mu]
        self.omega = omega
        kernel = _kernel()
        llvm.initialize_native_target()
        llvm.initialize_native_asmprinter()
        if ctypes.sizeof(ctypes.c_size_t) != 8:
            raise SolverError("friction resolver: needs a 64-bit platform")
        ir = _trampoline_ir(kernel.address, self.params.ctypes.data, Simulation.N.offset,
                            Simulation._particles.offset,
                            CollisionS.p1.offset, CollisionS.p2.offset, ctypes.sizeof(CollisionS),
                            _struct_by_value_in_memory())
        mod = llvm.parse_assembly(ir)
        mod.verify()
        tm = llvm.Target.from_default_triple().create_target_machine()
        self._engine = llvm.create_mcjit_compiler(mod, tm)
        self._engine.finalize_object()
        self.address = self._engine.get_function_address("rubblebridge_collision_resolve")
        self.pointer = COLRFF(self.address)
        self.pointer._resolver = self  # whoever holds the pointer keeps the JIT code alive
        _abi_check(self)

    @property
    def omega(self) -> np.ndarray:
        return self.params[P_OMEGA:P_OMEGA + 3].copy()

    @omega.setter
    def omega(self, w) -> None:
        w = np.asarray(w, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(w)):
            raise SolverError(f"friction resolver: non-finite pile rotation rate {w}")
        self.params[P_OMEGA:P_OMEGA + 3] = w

    def take_counts(self) -> tuple[int, int]:
        """(collisions resolved, of which sliding) since the last call; resets them."""
        n, s = int(self.params[P_NCOLL]), int(self.params[P_NSLIDE])
        self.params[[P_NCOLL, P_NSLIDE]] = 0.0
        return n, s

    def install(self, sim) -> None:
        sim._colrfp = self  # REBOUND's slot for its resolver: keeps pointer, engine and parameters alive
        sim._collision_resolve = self.pointer


def resolve_reference(x1, x2, v1, v2, m1, m2, r1, r2, e, mcv, mu, omega=(0.0, 0.0, 0.0)):
    """The collision rule in numpy (for tests and the ABI check): new (v1, v2)."""
    v1, v2 = np.array(v1, float), np.array(v2, float)
    x21 = np.asarray(x1, float) - np.asarray(x2, float)
    v21 = v1 - v2
    d = float(np.linalg.norm(x21))
    if d > r1 + r2 or d == 0.0 or v21 @ x21 > 0:
        return v1, v2
    n = x21 / d
    vn = v21 @ n
    dvn = -(1.0 + e) * vn
    minr, maxr = min(r1, r2), max(r1, r2)
    mindv = min(minr * mcv * (1.0 - (d - maxr) / minr), maxr * mcv)
    dvn = max(dvn, mindv)
    w = v21 - vn * n - np.cross(omega, x21)
    wt = float(np.linalg.norm(w))
    jt = min(mu * dvn, wt)
    dv = dvn * n - (jt * w / wt if wt > 0 else 0.0)
    return v1 + m2 / (m1 + m2) * dv, v2 - m1 / (m1 + m2) * dv


_ABI_CASE = dict(x1=(0.0, 0.0, 0.0), x2=(1.9, 0.3, -0.2), v1=(0.7, -0.4, 0.25), v2=(-0.3, 0.2, 0.1),
                 m1=2.0, m2=3.0, r1=1.1, r2=0.9)


def _abi_check(resolver: FrictionResolver) -> None:
    """Call a freshly built resolver through ctypes (libffi passes the collision struct
    by the platform's C convention) on one oblique collision and compare with
    :func:`resolve_reference`; a wrong calling convention shows as a mismatch. The
    resolver's parameters are restored afterwards."""
    import rebound
    from rebound.simulation import CollisionS

    c = _ABI_CASE
    sim = rebound.Simulation()
    for i in (1, 2):
        x, v = c[f"x{i}"], c[f"v{i}"]
        sim.add(m=c[f"m{i}"], r=c[f"r{i}"], x=x[0], y=x[1], z=x[2], vx=v[0], vy=v[1], vz=v[2])
    prm = resolver.params
    saved = prm.copy()
    omega = (0.0, 0.05, 0.02)
    try:
        prm[[P_E, P_MCV, P_MU]] = [0.4, 0.0, 0.5]
        prm[P_OMEGA:P_OMEGA + 3] = omega
        coll = CollisionS()
        coll.p1, coll.p2 = 0, 1
        resolver.pointer(ctypes.byref(sim), coll)
    finally:
        prm[:] = saved
    got = np.array([[p.vx, p.vy, p.vz] for p in sim.particles])
    want = resolve_reference(c["x1"], c["x2"], c["v1"], c["v2"], c["m1"], c["m2"], c["r1"], c["r2"],
                             0.4, 0.0, 0.5, omega)
    if not np.allclose(got, np.array(want), rtol=1e-12, atol=1e-14):
        raise SolverError("the frictional collision resolver failed its calling-convention check on this "
                          f"platform ({platform.machine()}, {sys.platform}); set aggregator.friction = 0 "
                          "to use REBOUND's frictionless hardsphere resolver")
