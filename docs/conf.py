"""Sphinx configuration: the Markdown pages (MyST) and the API reference (autodoc)."""
project = "torchhoi"
author = "the torchhoi developers"
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax"]
source_suffix = {".md": "markdown"}
myst_enable_extensions = ["dollarmath"]
exclude_patterns = ["_build"]
html_static_path = ["_static"]
autodoc_member_order = "bysource"
autodoc_typehints = "none"
nitpicky = False
