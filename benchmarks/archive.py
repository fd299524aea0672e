"""Archive write cost per snapshot: the last snapshot of a run must cost what the first did.

    .venv/bin/python benchmarks/archive.py [--n 200000] [--snapshots 100] [--dir DIR]

Writes a trajectory of ``--snapshots`` snapshots of ``--n`` particles (position, velocity,
density, energy, damage, pressure, plastic strain, eroded: 12 float64 columns, the fields a
MACHDYN/reference run stores) through :class:`rubblebridge.archive.Archive`, times every
``append_snapshot`` and the final packing into the main file (the impact stage's completion),
then reads the last snapshot back. Prints first/last/median write times and their ratio, and an
interleaved A/B (one more snapshot into the full archive vs into one holding a single snapshot,
alternately, so that a shared machine's changing load cancels): the ratio of their medians is
the growth of the write cost with what is stored.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from rubblebridge.archive import Archive
from rubblebridge.model import Body, Snapshot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200_000, help="particles")
    ap.add_argument("--snapshots", type=int, default=100, help="snapshots after the first")
    ap.add_argument("--dir", default=None, help="where to write (default: a temporary folder)")
    ap.add_argument("--ab", type=int, default=30, help="interleaved A/B repetitions (1 vs --snapshots stored)")
    a = ap.parse_args()
    root = Path(a.dir or tempfile.mkdtemp(prefix="rb_archive_bench_"))
    root.mkdir(parents=True, exist_ok=True)
    path = root / "bench.h5md"
    for p in (path, Path(str(path) + ".snapshots")):
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
    rng = np.random.default_rng(0)
    n = a.n
    body = Body.from_arrays(rng.uniform(-100, 100, (n, 3)), 1.0, 1.0, 2500.0, spacing=1.0)

    def snap(k: int) -> Snapshot:
        return Snapshot(step=10 * k, time=1e-4 * k, position=body.position + 1e-3 * k, velocity=body.velocity + k,
                        density=body.density, energy=body.energy + k, damage=np.full(n, min(1.0, 0.01 * k)),
                        pressure=np.full(n, 1e5 * k), plastic_strain=np.full(n, 1e-3 * k),
                        eroded=np.zeros(n, bool))

    arc = Archive(path)
    t0 = time.perf_counter()
    arc.start_trajectory(body, snap(0))
    t_start = time.perf_counter() - t0
    times = []
    for k in range(1, a.snapshots + 1):
        s = snap(k)
        t0 = time.perf_counter()
        arc.append_snapshot(s)
        times.append(time.perf_counter() - t0)
    # interleaved A/B (cancels the drift of a shared machine's load): one more snapshot into this
    # archive (101 stored) and into an archive holding 1, each taken back after timing
    small = Archive(root / "small.h5md")
    small.start_trajectory(body, snap(0))
    big_t, small_t = [], []
    for rep in range(a.ab):
        for arc_, n_keep, out in ((arc, a.snapshots + 1, big_t), (small, 1, small_t)):
            s = snap(a.snapshots + 1 + rep)
            t0 = time.perf_counter()
            arc_.append_snapshot(s)
            out.append(time.perf_counter() - t0)
            arc_.truncate_trajectory(n_keep)
    t0 = time.perf_counter()
    arc.pack_trajectory()
    t_pack = time.perf_counter() - t0
    t0 = time.perf_counter()
    last = arc.snapshot(-1)
    t_read = time.perf_counter() - t0
    assert last.step == 10 * a.snapshots and arc.n_snapshots() == a.snapshots + 1
    t0 = time.perf_counter()
    checked = arc.verify()  # every checksum: what `info --check` and a rerun's stage check read
    t_verify = time.perf_counter() - t0
    mb = 12 * 8 * n / 1e6
    t = np.array(times)
    print(f"archive benchmark: {n} particles x {a.snapshots + 1} snapshots ({mb:.1f} MB per snapshot) in {root}")
    print(f"  start_trajectory (static fields + snapshot 0): {t_start:.3f} s")
    print(f"  append_snapshot: first {t[0]:.3f} s, last {t[-1]:.3f} s, median {np.median(t):.3f} s, "
          f"max {t.max():.3f} s, mean of last 10 / first 10 = {t[-10:].mean() / t[:10].mean():.2f}")
    print(f"  last / first = {t[-1] / t[0]:.2f}  (criterion <= 1.5); trend of the append time: "
          f"{np.polyfit(np.arange(len(t)), t, 1)[0] * 1e3:+.3f} ms per stored snapshot (on a shared machine "
          "both follow the load; the interleaved A/B below does not)")
    print(f"  interleaved A/B, {a.ab} pairs: append with {a.snapshots + 1} stored {np.median(big_t):.3f} s, with 1 "
          f"stored {np.median(small_t):.3f} s (medians): ratio {np.median(big_t) / np.median(small_t):.2f}")
    print(f"  pack_trajectory (once, at the end of the impact stage): {t_pack:.2f} s "
          f"({mb * (a.snapshots + 1) / t_pack:.0f} MB/s)")
    print(f"  read + verify the last snapshot: {t_read:.3f} s")
    print(f"  verify everything ({checked[-1]}): {t_verify:.2f} s")
    print(f"  main file {path.stat().st_size / 1e6:.0f} MB")
    if a.dir is None:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
