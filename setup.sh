#!/usr/bin/env bash
# One-time set-up on a fresh machine (idempotent): a virtual environment in .venv
# with rubblebridge, its engines (LAMMPS with MPICH, REBOUND) and the test tools.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys; assert sys.version_info >= (3, 11)' 2>/dev/null; then
    echo "setup.sh: need Python >= 3.11 (set PYTHON=/path/to/python3.11)" >&2; exit 2
fi
if ! "$PY" -m venv --help >/dev/null 2>&1; then
    # Debian/Ubuntu split venv out of the interpreter
    if command -v apt-get >/dev/null 2>&1; then
        (apt-get update -qq && apt-get install -y -qq python3-venv) >/dev/null
    fi
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
if ! .venv/bin/python -c 'import rubblebridge, lammps, rebound, pytest' 2>/dev/null \
   || [ pyproject.toml -nt .venv/.rubblebridge-installed ]; then
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e ".[test]"
    touch .venv/.rubblebridge-installed
fi
# the compiled LAMMPS plugin of the default solver (lammps-rubble); cached, rebuilt when its
# sources or LAMMPS change. Without a C++ compiler the backend is unavailable (lammps-smd remains).
.venv/bin/python -m rubblebridge_lammps.build >/dev/null \
    || echo "setup.sh: the lammps-rubble plugin was not built (see above); solver.backend = 'lammps-smd' still works" >&2
