"""Run files: TOML in, a validated :class:`RunConfig` out.

One module per job: :mod:`~rubblebridge.runfile.read` (TOML, overrides, value checks),
:mod:`~rubblebridge.runfile.schema` (sections, stages and what feeds each stage),
:mod:`~rubblebridge.runfile.config` (parsing into a :class:`RunConfig`, stage hashes),
:mod:`~rubblebridge.runfile.checks` (static checks: sizes, shapes, output paths) and
:mod:`~rubblebridge.runfile.docs` (the run-file reference generated from the option
declarations: ``python -m rubblebridge.runfile.docs --update docs/runfile.md``).
"""

from __future__ import annotations

from .config import *  # noqa: F401,F403 (the public names: parse, load, check, RunConfig, STAGES, ...)
from .config import _key_text, _load_options_class, _material  # noqa: F401 (used by the host's own modules)
