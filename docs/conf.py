"""Sphinx configuration of the startrack documentation.

Build (from the repository root, after ``pip install -e ".[docs]"``)::

    sphinx-build -W -b html docs docs/_build/html

The gallery (``examples/plot_*.py``) runs during the build and renders its own
figures; ``-D sphinx_gallery_conf.plot_gallery=0`` skips running it.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # figures of the gallery and of the plot directive, no display

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(DOCS))  # gallery_figures: the scraper of pyplot-free figures
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import startrack  # noqa: E402

project = "startrack"
author = "the startrack authors"
copyright = "the startrack authors, BSD-3-Clause"
release = startrack.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "sphinx_gallery.gen_gallery",
    "matplotlib.sphinxext.plot_directive",
    "myst_parser",
]

# The Markdown pages of docs/ (benchmarks, validation, paper notes, ...) and
# REPRODUCTION.md are read as they are, by MyST, so that they stay readable on
# the repository's web view and are not kept twice.
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
root_doc = "index"
templates_path = ["_templates"]
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "auto_examples/*.ipynb", "auto_examples/*.py",
                    "auto_examples/*.zip", "auto_examples/*.json", "sg_execution_times.rst"]
# Links in the Markdown pages to files outside the documentation (scripts/,
# tests/, data files) are meant for the repository view; MyST cannot resolve
# them as documents.
suppress_warnings = ["myst.xref_missing", "myst.xref_ambiguous"]

# -- API reference -------------------------------------------------------------
autosummary_generate = True
autosummary_ignore_module_all = False   # a module's public names are its __all__
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "none"              # types are in the numpydoc Parameters sections
numpydoc_show_class_members = False     # members are documented by autodoc below each class
numpydoc_class_members_toctree = False
# numpydoc's validation (GL08, SA01, ...) is not run: many internal helpers
# have short one-line docstrings on purpose. Formatting errors that would
# break the rendering still show up as Sphinx warnings (and fail -W).
numpydoc_validation_checks: set = set()

# -- gallery -----------------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "ignore_pattern": r"__init__\.py",
    "abort_on_example_error": True,
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "matplotlib_animations": False,
    "image_scrapers": ("gallery_figures.scrape", "matplotlib"),  # pyplot-free figures first, while pyplot ones are open
    "reset_modules": ("matplotlib",),
    "show_memory": False,
    "write_computation_times": False,
}

# -- plot directive (the pixel-grid picture of the user guide) -------------------
plot_include_source = False
plot_html_show_source_link = False
plot_html_show_formats = False
plot_formats = [("png", 110)]

# -- HTML --------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"startrack {release}"
html_theme_options = {
    "navigation_depth": 2,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": [],
}
html_static_path: list = []
html_show_sourcelink = False


# -- docstrings ----------------------------------------------------------------------
# Docstrings write absolute values and norms as in the paper, |x| or |b - R r|^2;
# reStructuredText would read |...| as a substitution reference (a warning, an
# error under -W). Outside inline code, literal blocks and directives, such
# pairs are escaped before autodoc renders a docstring. The docstrings in the
# code stay as they are.
_CODE = re.compile(r"(``.*?``|`[^`]*`)")
_BARS = re.compile(r"(?<!\\)\|(?=[^\s|])([^|\n]*?[^\s|\\])\|")


def _escape_bars(line: str) -> str:
    if line.lstrip().startswith((">>>", "...")):
        return line
    parts = _CODE.split(line)
    return "".join(p if i % 2 else _BARS.sub(r"\\|\1\\|", p) for i, p in enumerate(parts))


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


# Module docstrings list their contents in simple tables; a cell one character
# too wide or one column out of line breaks such a table ("Malformed table").
# Each row is split into its cells (at runs of two or more spaces, else at the
# border's columns) and the table is laid out again with the widths it needs;
# a table whose rows do not split into its columns is left as it is.
_BORDER = re.compile(r"^(\s*)=+(?: +=+)+\s*$")


def _cells(line: str, border: str, ncol: int) -> list:
    """The cells of a table row: split at runs of 2+ spaces, else at the border's column starts moved back to the
    start of the word they fall in."""
    cells = re.split(r"\s{2,}", line.strip())
    if len(cells) == ncol:
        return cells
    cuts = [m.start() for m in re.finditer(r"=+", border)][1:]
    fixed = []
    for c in cuts:
        while 0 < c < len(line) and line[c - 1] != " " and line[c] != " ":
            c -= 1
        fixed.append(c)
    bounds = [0, *fixed, len(line)]
    return [line[a:b].strip() for a, b in zip(bounds, bounds[1:])]


def _relayout_table(rows: list, n_borders: list, indent: str):
    """The lines of a simple table from its rows (lists of cells); borders after the rows in `n_borders`."""
    ncol = len(rows[0]) if rows else 0
    widths = [max(len(r[j]) for r in rows) for j in range(ncol)]
    border = indent + "  ".join("=" * w for w in widths)
    out = [border]
    for k, r in enumerate(rows):
        out.append((indent + "  ".join(c.ljust(w) for c, w in zip(r, widths))).rstrip())
        if k + 1 in n_borders:
            out.append(border)
    return out


def _fix_tables(lines: list) -> list:
    out, i = [], 0
    while i < len(lines):
        m = _BORDER.match(lines[i])
        if not m:
            out.append(lines[i])
            i += 1
            continue
        ncol, indent = len(lines[i].split()), m.group(1)
        rows, after, j, end = [], [], i + 1, None
        while j < len(lines):
            if _BORDER.match(lines[j]) and len(lines[j].split()) == ncol:
                after.append(len(rows))
                if j + 1 == len(lines) or not lines[j + 1].strip():
                    end = j
                    break
            elif not lines[j].strip():
                break
            else:
                rows.append(_cells(lines[j], lines[i], ncol))
            j += 1
        if (end is None or not rows or any(len(r) != ncol or not r[0] for r in rows)
                or not all(any(r[k] for r in rows) for k in range(ncol))):
            out.append(lines[i])
            i += 1
            continue
        out.extend(_relayout_table(rows, after, indent))
        i = end + 1
    return out


def _process_docstring(app, what, name, obj, options, lines):
    out, block = [], None  # block: the indent of the line that opened a literal block or a directive
    for line in lines:
        if block is not None and line.strip() and _indent(line) <= block:
            block = None
        if block is None:
            out.append(_escape_bars(line))
            stripped = line.strip()
            if stripped.endswith("::") or (stripped.startswith(".. ") and "::" in stripped):
                block = _indent(line)
        else:
            out.append(line)
    lines[:] = _fix_tables(out)  # after the escapes, which widen their cells


def setup(app):
    app.connect("autodoc-process-docstring", _process_docstring)
