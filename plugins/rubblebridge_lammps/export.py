"""Standalone LAMMPS input (no Python needed) and import of its dumps into a run archive.

``export_lammps`` writes, into ``outdir``:

* ``impact.data`` — the same data file the Python-API run reads,
* ``in.impact``   — the same setup commands the Python-API run issues (from
  :mod:`.script`), then dumps and ``run``; ``lmp -in in.impact`` and
  ``mpirun -np N lmp -in in.impact`` run it,
  (``import_dumps`` parses its dumps in float64 itself: MDAnalysis' reader keeps
  float32 coordinates, too coarse for comparing with the Python-API run),
* ``body.npz``    — the static per-particle fields (mass, h, body/pebble/material id, flags)
  that :func:`import_dumps` needs to rebuild the archive,
* ``impact_setup.h5md`` — the ImpactSetup as an archive 'impact' stage (copied into the imported
  archive so that ``rubblebridge analyse`` works on it),
* ``README.txt``.

Gravity: the standalone script has **no self-gravity**. LAMMPS has no native
tree gravity for MACHDYN/PERI particles (``fix gravity`` is a uniform field,
which is not self-gravity), so a run file's gravity section is dropped with a
warning; run through ``rubblebridge run`` (Python API, ``fix external``) for
self-gravity, also under ``mpirun``.

Time: MACHDYN's thermo ``time`` is wrong under ``fix smd/adjust_dt``; the script
writes the elapsed time (the fix's scalar) per dump step into ``times.txt`` and
stops at t_end with ``fix halt`` on that variable.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Iterable

import numpy as np

from rubblebridge.errors import InputError
from rubblebridge.model import Body, ImpactSetup, Snapshot

from . import script
from .options import LammpsPeriOptions, LammpsRubbleOptions, LammpsSmdOptions

log = logging.getLogger("rubblebridge.lammps.export")

DUMP_NAME = "dump.impact.lammpstrj"
TIMES_NAME = "times.txt"
SETUP_NAME = "impact_setup.h5md"


def _impact_summary(setup: ImpactSetup) -> dict:
    try:
        from rubblebridge.projectile import impact_summary  # noqa: PLC0415

        return dict(impact_summary(setup))
    except Exception:  # pragma: no cover - older host
        return {"n_particles": setup.body.n, "q_J_per_kg": setup.q_J_per_kg}


def _write_setup(setup: ImpactSetup, path: Path) -> None:
    """The ImpactSetup as the 'impact' stage of a small archive (import copies it over)."""
    from rubblebridge.archive import Archive  # noqa: PLC0415

    if path.exists():
        path.unlink()
    Archive(path).write_stage("impact", setup, _impact_summary(setup), "lammps-export")


def _engine_of(options) -> str:
    if isinstance(options, LammpsRubbleOptions):
        return "rubble"
    if isinstance(options, LammpsSmdOptions):
        return "smd"
    if isinstance(options, LammpsPeriOptions):
        return "peri"
    raise InputError(f"solver options {type(options).__name__}: export needs the options of lammps-rubble, "
                     "lammps-smd or lammps-peri")


def _dump_every(setup: ImpactSetup, layout: script.Layout, options) -> int:
    """Steps between dumps so that about n_snapshots dumps cover t_end (estimated dt)."""
    t_snap = options.t_end / options.n_snapshots
    if layout.engine == "peri":
        dt = script.peri_dt(setup, layout, options)
    else:  # MACHDYN CFL step 2 r / c_L times the safety factor (r = h)
        c = max(m.longitudinal_wave_speed for m in setup.materials)
        dt = script.smd_dt_factor(setup, options) * 2.0 * float(setup.body.h.min()) / c
    return max(1, int(round(t_snap / dt)))


#: per-atom columns of the lammps-rubble dumps (fix rubble/sph state, 1-based)
RUBBLE_COLS = ("rho", "e", "eps_p", "damage", "eroded")


def rubble_export_commands(setup: ImpactSetup, options, *, data_name: str = "impact.data",
                           n_steps: int | None = None) -> tuple[list[str], script.Layout]:
    """lammps-rubble: the plugin lands exactly on every snapshot time (fix_modify tstop; the run
    stops there), where the script appends a frame to the dump and the time to times.txt."""
    from . import rubble_script as rs  # noqa: PLC0415

    layout = rs.make_layout(setup, options)
    c = rs.setup_commands(setup, layout, options, data_name, f"./{rs.PLUGIN_NAME}")
    c.append(rs.fix_command(setup, options))
    fcols = " ".join(f"f_{rs.FIX}[{rs.COL[k] + 1}]" for k in RUBBLE_COLS)
    cols = f"id type mass x y z vx vy vz {fcols}"
    first = f"write_dump all custom {DUMP_NAME} {cols} modify sort id format float %.17g"
    dump = f"{first} append yes"
    c += [f"variable rbt equal f_{rs.FIX}[1]",
          "thermo_style custom step dt v_rbt", "thermo_modify lost ignore norm no flush yes", "thermo 100",
          "run 0 post no", first, f"print \"${{rbt}}\" file {TIMES_NAME} screen no"]
    if n_steps is not None:
        c += [f"run {int(n_steps)} pre no post no", dump, f"print \"${{rbt}}\" append {TIMES_NAME} screen no"]
    else:
        t_snap = options.t_end / options.n_snapshots
        for k in range(1, options.n_snapshots + 1):
            c += [f"fix_modify {rs.FIX} tstop {script._f(k * t_snap)}",
                  f"run {options.max_steps} pre no post no", dump,
                  f"print \"${{rbt}}\" append {TIMES_NAME} screen no"]
    c.append(f"write_dump all custom final.lammpstrj {cols} modify sort id format float %.17g")
    return c, layout


def export_commands(setup: ImpactSetup, options, *, data_name: str = "impact.data", n_steps: int | None = None,
                    dump_every: int | None = None) -> tuple[list[str], script.Layout]:
    engine = _engine_of(options)
    if engine == "rubble":
        return rubble_export_commands(setup, options, data_name=data_name, n_steps=n_steps)
    layout = script.make_layout(setup, engine, options)
    c = script.setup_commands(setup, layout, options, data_name)
    before, after = script.peri_separation_commands(setup, layout)
    c += before + after
    every = dump_every or _dump_every(setup, layout, options)
    if engine == "smd":
        c += [f"variable rbt equal f_{script.DT_FIX}",
              "compute rbe all smd/internal/energy",
              "compute rbeps all smd/plastic/strain",
              "compute rbdamage all smd/damage"]
        cols = "id type mol mass radius x y z vx vy vz c_rbrho c_rbe c_rbeps c_rbdamage"
        if layout.pair == "tlsph":   # Cauchy stress (ULSPH's is not reachable from a script: MAPPING.md)
            cols += " " + " ".join(f"c_{script.STRESS_COMPUTE}[{k}]" for k in range(1, 7))
    else:
        dt = script.peri_dt(setup, layout, options)
        c += [f"variable rbt equal step*{script._f(dt)}"]
        cols = "id type mass x y z vx vy vz c_rbdam"
    c += ["run 0 post no",
          f"fix rbtimes all print {every} \"${{rbt}}\" file {TIMES_NAME} screen no title \"# elapsed time (s)\"",
          f"dump rbdump all custom {every} {DUMP_NAME} {cols}",
          "dump_modify rbdump sort id format float %.17g",
          "thermo_style custom step dt v_rbt ke pe",
          f"thermo {every}"]
    if n_steps is not None:
        c.append(f"run {int(n_steps)}")
    else:
        c += [f"fix rbhalt all halt 1 v_rbt >= {script._f(options.t_end)} error continue",
              f"run {options.max_steps}"]
    c.append(f"write_dump all custom final.lammpstrj {cols} modify sort id format float %.17g")
    return c, layout


def export_lammps(setup: ImpactSetup, solver_options, gravity_options, outdir, *, n_steps: int | None = None,
                  dump_every: int | None = None) -> list[Path]:
    """Write data file, input script, body.npz and README.txt into ``outdir``; return their paths.

    ``n_steps``: run exactly that many steps (else until t_end). ``gravity_options``:
    the run's gravity options or None; the standalone script has no self-gravity
    (warned). SI units throughout (``units si``)."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    if any(setup.body.energy != 0):
        raise InputError("export: the setup has non-zero initial internal energies; the standalone data file "
                         "cannot carry them (MACHDYN reads esph = 0); run through the Python API instead")
    if _engine_of(solver_options) == "rubble" and (np.any(setup.body.damage != 0) or np.any(setup.body.flags & 2)):
        raise InputError("export: the setup has initial damage or eroded particles (contact_zones = 'damage'); "
                         "the standalone data file cannot carry them; run through the Python API instead")
    cmds, layout = export_commands(setup, solver_options, n_steps=n_steps, dump_every=dump_every)
    extra: list[Path] = []
    if layout.pair == "rubble":
        extra = _copy_plugin(out)
    data = script.write_data(setup, layout, out / "impact.data", solver_options.box_padding)
    header = [f"# rubblebridge standalone LAMMPS input ({layout.engine}/{layout.pair}); SI units",
              "# run: lmp -in in.impact   or   mpirun -np N lmp -in in.impact",
              "# self-gravity: none (see README.txt)"]
    for note in layout.notes:
        header.append(f"# approximation: {note}")
    inp = out / "in.impact"
    inp.write_text("\n".join(header + cmds) + "\n")
    b = setup.body
    npz = out / "body.npz"
    np.savez(npz, mass=b.mass, h=b.h, density=b.density, body_id=b.body_id, pebble_id=b.pebble_id,
             material_id=b.material_id, flags=b.flags, spacing=b.spacing, position=b.position,
             velocity=b.velocity, energy=b.energy)
    setup_h5 = out / SETUP_NAME
    _write_setup(setup, setup_h5)
    grav = "none"
    if gravity_options is not None:
        log.warning("export: the standalone LAMMPS script has no self-gravity; the run's gravity (%s) is "
                    "dropped (run 'rubblebridge run' for fix external tree gravity)", type(gravity_options).__name__)
        grav = f"none (the run file asks for {type(gravity_options).__name__}; dropped)"
    readme = out / "README.txt"
    plugin_note = ("\nPlugin: rubble.so (built for this machine's LAMMPS; in.impact loads it with 'plugin load');\n"
                   "        src/ + build.sh rebuild it against another LAMMPS.\n") if layout.pair == "rubble" else ""
    readme.write_text(f"""rubblebridge standalone LAMMPS run ({layout.engine}/{layout.pair})

Files: impact.data (atoms, SI units), in.impact (input script), body.npz (static
fields for 'rubblebridge import lammps').
{plugin_note}
Run:   lmp -in in.impact
       mpirun -np 4 lmp -in in.impact

Output: {DUMP_NAME} ({_dump_text(setup, layout, solver_options, dump_every)}),
        {TIMES_NAME} (elapsed simulated time of each dump, s), final.lammpstrj, log.lammps.
        MACHDYN's thermo 'time' is wrong under fix smd/adjust_dt; use {TIMES_NAME} / v_rbt.
Import: rubblebridge import lammps {DUMP_NAME} --output run.h5md

Self-gravity: {grav}. LAMMPS has no native self-gravity for these particles; the
Python-API run ('rubblebridge run', also under mpirun) couples the tree gravity
through fix external. Material approximations: see the '# approximation' lines
at the top of in.impact and MAPPING.md in the rubblebridge_lammps plugin.
""")
    return [data, inp, npz, setup_h5, readme, *extra]


def _copy_plugin(out: Path) -> list[Path]:
    """The built plugin (rubble.so, for this machine) and its sources with build.sh (to build it
    on another machine against that machine's LAMMPS)."""
    import shutil  # noqa: PLC0415

    from . import build  # noqa: PLC0415
    from .rubble_script import PLUGIN_NAME  # noqa: PLC0415

    so = out / PLUGIN_NAME
    shutil.copy2(build.plugin_path(), so)
    src = out / "src"
    src.mkdir(exist_ok=True)
    for p in build.sources():
        shutil.copy2(p, src / p.name)
    sh = out / "build.sh"
    sh.write_text("#!/bin/sh\n# rebuild rubble.so against another LAMMPS (headers of that build, its mpi.h)\n"
                  "# usage: LAMMPS_INC=/path/to/lammps/src MPI_INC=/path/to/mpi/include "
                  "LAMMPS_VERSION='22 Jul 2025' sh build.sh\n"
                  "set -e\ncd \"$(dirname \"$0\")\"\n"
                  "${CXX:-g++} " + " ".join(build.FLAGS) + " -DRB_LAMMPS_VERSION=\"\\\"$LAMMPS_VERSION\\\"\" "
                  "-I\"$LAMMPS_INC\" -I\"$MPI_INC\" src/*.cpp -o rubble.so\n")
    sh.chmod(0o755)
    return [so, src, sh]


# --------------------------------------------------------------------------- import


def _read_times(path: Path) -> np.ndarray | None:
    if not path.exists():
        return None
    vals = [float(line.split()[0]) for line in path.read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    return np.asarray(vals)


def iter_dump_frames(path: Path):
    """(step, column names, float64 table sorted by id) per frame of a LAMMPS custom dump.

    Parsed here in float64: MDAnalysis' LAMMPSDUMP reader keeps coordinates in
    float32, which loses the 1e-9 agreement with the Python-API run."""
    with open(path) as fh:
        while True:
            line = fh.readline()
            if not line:
                return
            if not line.startswith("ITEM: TIMESTEP"):
                continue
            step = int(fh.readline().split()[0])
            fh.readline()
            n = int(fh.readline().split()[0])
            fh.readline()
            for _ in range(3):
                fh.readline()
            cols = fh.readline().split()[2:]
            rows = [fh.readline() for _ in range(n)]
            tab = np.loadtxt(rows, dtype=np.float64, ndmin=2) if n else np.zeros((0, len(cols)))
            if "id" in cols:
                tab = tab[np.argsort(tab[:, cols.index("id")])]
            yield step, cols, tab


def read_dumps(dump_paths: Iterable[str | Path]) -> list[Snapshot]:
    """LAMMPS custom dumps written by the exported script -> Snapshots (SI, ordered by atom id)."""
    snaps: list[Snapshot] = []
    for p in dump_paths:
        p = Path(p)
        times = _read_times(p.parent / TIMES_NAME)
        for k, (step, cols, tab) in enumerate(iter_dump_frames(p)):
            d = {c: tab[:, i] for i, c in enumerate(cols)}
            n = tab.shape[0]
            x = np.stack([d["x"], d["y"], d["z"]], 1)
            v = np.stack([d["vx"], d["vy"], d["vz"]], 1) if "vx" in d else np.zeros_like(x)
            t = float(times[k]) if times is not None and k < len(times) else float("nan")
            rb = [f"f_rbsph[{i}]" for i in _rubble_col_numbers()]
            if rb[0] in d:          # lammps-rubble
                rho, e, eps, dam, ero = (d[c] for c in rb)
                snaps.append(Snapshot(step=step, time=t, position=x, velocity=v, density=rho, energy=e,
                                      damage=dam, plastic_strain=eps, eroded=ero > 0))
            elif "c_rbrho" in d:    # MACHDYN
                mass = d.get("mass", np.ones(n))
                energy = d.get("c_rbe", np.zeros(n)) / np.where(mass > 0, mass, 1.0)
                eroded = d.get("mol", np.ones(n)) < 0
                sig = [f"c_{script.STRESS_COMPUTE}[{k}]" for k in range(1, 7)]
                p = dev = None
                if sig[0] in d:       # TLSPH: MACHDYN's Cauchy stress -> host p, S
                    from .smd_stress import machdyn_stress  # noqa: PLC0415

                    p, dev = machdyn_stress(np.stack([d[c] for c in sig], 1))
                snaps.append(Snapshot(step=step, time=t, position=x, velocity=v, density=d["c_rbrho"],
                                      energy=energy, damage=np.clip(d.get("c_rbdamage", np.zeros(n)), 0, 1),
                                      pressure=p, plastic_strain=d.get("c_rbeps"), eroded=eroded,
                                      deviatoric_stress=dev))
            else:                   # PERI: the mass column holds the density
                snaps.append(Snapshot(step=step, time=t, position=x, velocity=v,
                                      density=d.get("mass", np.zeros(n)), energy=np.zeros(n),
                                      damage=np.clip(d.get("c_rbdam", np.zeros(n)), 0, 1),
                                      eroded=np.zeros(n, bool)))
    return snaps


def _dump_text(setup: ImpactSetup, layout: script.Layout, options, dump_every: int | None) -> str:
    if layout.pair == "rubble":
        return f"a frame at each of the {options.n_snapshots} snapshot times, landed on exactly"
    return f"every {_dump_every(setup, layout, options) if dump_every is None else dump_every} steps"


def _rubble_col_numbers() -> list[int]:
    from .rubble_script import COL  # noqa: PLC0415

    return [COL[k] + 1 for k in RUBBLE_COLS]


def _body_for(dump_dir: Path, first: Snapshot) -> Body:
    npz = dump_dir / "body.npz"
    if npz.exists():
        z = np.load(npz)
        return Body(position=z["position"], velocity=z["velocity"], mass=z["mass"], h=z["h"],
                    density=z["density"], energy=z["energy"], material_id=z["material_id"],
                    pebble_id=z["pebble_id"], body_id=z["body_id"], damage=np.zeros(len(z["mass"])),
                    flags=z["flags"], spacing=float(z["spacing"]))
    raise InputError(f"import: {npz} not found; it is written by 'rubblebridge export lammps' beside the dumps")


def write_archive(snaps: list[Snapshot], body: Body, output_h5: str | Path,
                  setup: ImpactSetup | None = None) -> Path:
    """Write snapshots (and the impact stage, when the setup is known) into a run archive."""
    from rubblebridge.archive import Archive  # noqa: PLC0415

    arc = Archive(output_h5)
    if setup is not None:
        arc.write_stage("impact", setup, _impact_summary(setup), "lammps-import")
        arc.start_trajectory(body, snaps[0], box=setup.box, periodic=setup.periodic)
    else:
        arc.start_trajectory(body, snaps[0])
    for s in snaps[1:]:
        arc.append_snapshot(s)
    m = body.mass
    series = {"time_s": np.array([s.time for s in snaps]),
              "e_kin_J": np.array([0.5 * np.sum(m * np.einsum("ij,ij->i", s.velocity, s.velocity)) for s in snaps])}
    for k, c in enumerate("xyz"):
        series[f"momentum_{c}_kg_m_s"] = np.array([(m * s.velocity[:, k]).sum() for s in snaps])
    arc.write_timeseries(series)
    return Path(output_h5)


def import_dumps(dump_paths: Iterable[str | Path], output_h5: str | Path) -> list[Snapshot]:
    """Dumps of an exported run -> run archive at ``output_h5``; returns the snapshots."""
    paths = [Path(p) for p in dump_paths]
    if not paths:
        raise InputError("import: no dump files given")
    for p in paths:
        if not p.exists():
            raise InputError(f"import: dump file {p} does not exist")
    snaps = read_dumps(paths)
    if not snaps:
        raise InputError(f"import: no frames in {', '.join(map(str, paths))}")
    body = _body_for(paths[0].parent, snaps[0])
    if body.n != snaps[0].position.shape[0]:
        raise InputError(f"import: body.npz has {body.n} particles, the dump {snaps[0].position.shape[0]}")
    setup = None
    sp = paths[0].parent / SETUP_NAME
    if sp.exists():
        from rubblebridge.archive import Archive  # noqa: PLC0415

        setup = Archive(sp).read_stage("impact")
    out = Path(output_h5)
    if out.exists():
        out.unlink()
    write_archive(snaps, body, out, setup)
    return snaps


__all__ = ["export_lammps", "export_commands", "import_dumps", "read_dumps", "write_archive"]
