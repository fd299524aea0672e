"""Sphinx configuration of the rubblebridge documentation site (Sphinx + MyST Markdown).

Build: ``.venv/bin/python -m sphinx -W --keep-going -b html docs docs/_build/html``
(``tests/test_docs.py`` runs the same with warnings as errors).
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "plugins"))

import rubblebridge  # noqa: E402

project = "rubblebridge"
author = "the rubblebridge developers"
release = version = rubblebridge.__version__
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax"]
source_suffix = {".md": "markdown"}
exclude_patterns = ["_build"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_default_options = {"members": True, "show-inheritance": True}
napoleon_google_docstring = False
napoleon_numpy_docstring = True
html_theme = "alabaster"
html_static_path = ["_static"]
html_title = f"rubblebridge {release}"
nitpicky = False
