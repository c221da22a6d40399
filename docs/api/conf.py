"""Sphinx configuration of the API documentation (``sphinx-build -W docs/api docs/api/_build``)."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("APPLE_ENVS_CACHE", str(ROOT / "docs" / "api" / "_build" / ".cache"))  # never the user's

import apple_envs  # noqa: E402

project = "sb3-apple"
author = "The sb3-apple developers"
release = version = apple_envs.__version__
extensions = ["sphinx.ext.autodoc", "sphinx.ext.viewcode", "myst_parser"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build"]
html_theme = "sphinx_rtd_theme"  # SB3's
autodoc_member_order = "bysource"
autoclass_content = "both"  # the class docstring, then its constructor's arguments
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "description"
autodoc_inherit_docstrings = False  # SB3's own docstrings of the base classes are not ours to check
# The markdown pages link to files of the repository that are not pages of this site (notes, code).
suppress_warnings = ["myst.xref_missing", "myst.header"]
nitpicky = False
