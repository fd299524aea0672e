"""Build (once) and locate the compiled LAMMPS plugin ``rubble.so`` (pair + fix ``rubble/sph``).

The sources live in ``src/`` beside this module. The shared object is compiled against the
headers the ``lammps`` wheel ships (``site-packages/lammps/include/lammps``) and the MPICH
``mpi.h`` of the environment (``<prefix>/include``), with the compile line of
``shared/LAMMPS_PLUGIN.md``; it is loaded into a running LAMMPS with ``plugin load`` (no link
against ``liblammps``).

Cache: ``$RUBBLEBRIDGE_CACHE`` (default ``~/.cache/rubblebridge``)
``/lammps-plugin/<key>/rubble.so``, the key a hash of the sources, the LAMMPS version and
the flags, so an edited source or another LAMMPS builds anew. Concurrent first
runs take an exclusive file lock; the object is compiled to a temporary name and renamed, so
no process ever loads a half-written file. Each use stamps its entry's time; after a build
only the ``KEEP`` most recently used entries stay (older source versions are removed; a
process that has one loaded keeps its mapping).

``python -m rubblebridge_lammps.build`` builds it (``setup.sh`` does) and prints the path.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
from functools import lru_cache
from importlib import metadata
from pathlib import Path

from rubblebridge.errors import RubbleBridgeError

SRC = Path(__file__).parent / "src"
NAME = "rubble.so"
FLAGS = ("-O3", "-fPIC", "-shared", "-std=c++17", "-DLAMMPS_SMALLBIG")
KEEP = 4  # cache entries (source versions) kept after a build
_MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")


class PluginBuildError(RubbleBridgeError):
    """The plugin cannot be built here (no compiler, no headers, or the compiler failed)."""


def sources() -> list[Path]:
    return sorted(p for p in SRC.iterdir() if p.suffix in (".cpp", ".h"))


def compiler() -> str | None:
    """The C++ compiler: $CXX, else g++ / c++ / clang++ on PATH (None when there is none)."""
    for c in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def lammps_version() -> str:
    """The wheel's version as LAMMPS spells it ("22 Jul 2025" for 2025.7.22)."""
    v = metadata.version("lammps")
    parts = v.split(".")
    try:
        y, mth, d = int(parts[0]), int(parts[1]), int(parts[2])
        return f"{d} {_MONTHS[mth - 1]} {y}"
    except (ValueError, IndexError):
        return v


def include_dirs() -> list[Path]:
    """LAMMPS headers of the wheel and the directory holding mpi.h."""
    purelib = Path(sysconfig.get_paths()["purelib"])
    out = []
    lmp = purelib / "lammps" / "include" / "lammps"
    out.append(lmp)
    for d in (Path(sys.prefix) / "include", Path(sys.base_prefix) / "include"):
        if (d / "mpi.h").exists():
            out.append(d)
            break
    return out


def unavailable_reason() -> str | None:
    """Why the plugin cannot be built here, or None when it can (or is built already)."""
    if cached_path().exists():
        return None
    if compiler() is None:
        return "no C++ compiler (set CXX or install g++) to build the LAMMPS plugin"
    return None


def _key() -> str:
    h = hashlib.sha256()
    for p in sources():
        h.update(p.name.encode())
        h.update(p.read_bytes())
    h.update(metadata.version("lammps").encode())
    h.update(" ".join(FLAGS).encode())
    return h.hexdigest()[:16]


def cache_root() -> Path:
    return Path(os.environ.get("RUBBLEBRIDGE_CACHE", Path.home() / ".cache" / "rubblebridge")) / "lammps-plugin"


@lru_cache(maxsize=None)
def cached_path() -> Path:
    """Where the plugin for these sources and this LAMMPS lives (may not exist yet)."""
    return cache_root() / _key() / NAME


def compile_to(target: Path, cxx: str | None = None) -> Path:
    """Compile the plugin to ``target`` (atomically: temporary name, then rename)."""
    cxx = cxx or compiler()
    if cxx is None:
        raise PluginBuildError("no C++ compiler (set CXX or install g++) to build the LAMMPS plugin")
    inc = include_dirs()
    if not (inc[0] / "pair.h").exists():
        raise PluginBuildError(f"LAMMPS headers not found in {inc[0]} (the lammps wheel ships them)")
    if len(inc) < 2:
        raise PluginBuildError("mpi.h not found in the environment's include folder (pip install mpich)")
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    cmd = [cxx, *FLAGS, f'-DRB_LAMMPS_VERSION="{lammps_version()}"', *(f"-I{d}" for d in inc),
           *(str(p) for p in sources() if p.suffix == ".cpp"), "-o", str(tmp)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        tmp.unlink(missing_ok=True)
        raise PluginBuildError(f"building the LAMMPS plugin failed ({' '.join(cmd[:3])} ...):\n{r.stderr[-4000:]}")
    os.replace(tmp, target)
    return target


def _stamp(path: Path) -> None:
    try:
        os.utime(path.parent)       # the entry's last use
    except OSError:                 # a read-only cache still works
        pass


def prune(keep: int = KEEP) -> list[Path]:
    """Remove all but the ``keep`` most recently used cache entries; entries being built
    (their lock held) are left alone. Returns the removed folders."""
    root = cache_root()
    try:
        entries = sorted((d for d in root.iterdir() if d.is_dir()), key=lambda d: d.stat().st_mtime, reverse=True)
    except OSError:
        return []
    removed = []
    for d in entries[keep:]:
        try:
            with open(d / ".lock", "a") as lock:
                try:
                    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    continue                # someone is building it
                shutil.rmtree(d, ignore_errors=True)
                removed.append(d)
        except OSError:
            continue
    return removed


def plugin_path(build: bool = True) -> Path:
    """Path of the built plugin, compiling it first when it is missing or stale."""
    path = cached_path()
    if path.exists():
        _stamp(path)
        return path
    if not build:
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.parent / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)      # another process may be building the same key
        try:
            if not path.exists():
                compile_to(path)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    _stamp(path)
    prune()
    return path


def main() -> int:
    try:
        print(plugin_path())
    except PluginBuildError as e:
        print(f"rubblebridge_lammps.build: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
