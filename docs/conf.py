"""Sphinx configuration of the backlash-mpc documentation site (``make docs``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))

import backlash_mpc  # noqa: E402

project = "backlash-mpc"
author = "the backlash-mpc authors"
copyright = "the backlash-mpc authors"  # noqa: A001
release = backlash_mpc.__version__
version = release

# BACKLASH_MPC_DOCS_QUICK=1 (`make docs QUICK=1`, what CI runs) shortens the tutorials' runs.
QUICK = os.environ.get("BACKLASH_MPC_DOCS_QUICK", "0") == "1"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
    "sphinxarg.ext",
    "matplotlib.sphinxext.plot_directive",
    "results_pages",
    "local_inventories",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
# The result directories hold what the commands write (report.md, summary.md next to their
# JSON and figures); the site renders its own pages from that data instead.
exclude_patterns = [
    "_build",
    "_generated/**",
    "README.md",
    "tutorials/README.txt",
    "results/**",
    "cycle-map/**",
    "study/**",
    "stiction-study/**",
    "stiction-true-study/**",
    "wear-study/**",
    "valve-state-study/**",
    "bench/**",
    "cases/**",
    "hybrid/**",
    "auto_tutorials/*.ipynb",
    "auto_tutorials/*.py",
    "auto_tutorials/*.zip",
    "auto_tutorials/*.md5",
    "auto_tutorials/*.json",
]

# -- cross-references: warnings are errors (-W), and every reference to our own names must
# resolve (nitpicky); names of other projects resolve through intersphinx where they can.
nitpicky = True
nitpick_ignore_regex = [
    # anything that is not ours (numpydoc turns every type word into a reference)
    (r"py:.*", r"(?!backlash_mpc\b).*"),
]
default_role = "code"
suppress_warnings = ["misc.highlighting_failure"]  # a JSON example with "..." in it

intersphinx_mapping = {
    "python": ("https://docs.python.org/3/", None),
    "numpy": ("https://numpy.org/doc/stable/", None),
    "scipy": ("https://docs.scipy.org/doc/scipy/", None),
    "control": ("https://python-control.readthedocs.io/en/latest/", None),
    "pandas": ("https://pandas.pydata.org/docs/", None),
    "matplotlib": ("https://matplotlib.org/stable/", None),
}
intersphinx_timeout = 5

# -- API reference
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True}
templates_path = ["_templates"]
autodoc_typehints = "none"
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = True
numpydoc_xref_ignore = {"of", "or", "shape", "optional", "default", "array_like", "callable", "and", "None"}
numpydoc_validation_checks: set[str] = set()

# -- Markdown pages
myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

# -- the tutorials: run when the site is built, their figures kept in the pages
sphinx_gallery_conf = {
    "examples_dirs": "tutorials",
    "gallery_dirs": "auto_tutorials",
    # t*_ scripts are executed; the live-loop tutorial needs a plant server and is shown
    "filename_pattern": r"/t\d+_(?!live)",
    "ignore_pattern": r"__init__\.py",
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "abort_on_example_error": True,
    "plot_gallery": "True",
    "matplotlib_animations": False,
    "image_scrapers": ("matplotlib",),
    "reset_modules": ("matplotlib",),
    "show_memory": False,
    "show_signature": False,
}

# -- figures of code on the pages (Getting started)
plot_html_show_source_link = False
plot_html_show_formats = False
plot_formats = [("png", 100)]
plot_rcparams = {"figure.figsize": (9, 6)}

# -- HTML
html_theme = "pydata_sphinx_theme"
html_title = f"backlash-mpc {release}"
html_static_path: list[str] = []
html_theme_options = {
    "navigation_depth": 2,
    "show_toc_level": 2,
    "navbar_align": "left",
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
html_sidebars = {"index": [], "getting-started": []}
html_show_sourcelink = False
