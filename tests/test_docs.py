"""The documentation: every public module in the API reference, every guide page in its contents, every gallery
example runs (the full site is built by CI with ``sphinx-build -W``)."""

from __future__ import annotations

import ast
import importlib.util
import pkgutil
import re
import runpy
from pathlib import Path

import matplotlib
import pytest

import startrack

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
EXAMPLES = sorted((ROOT / "examples").glob("plot_*.py"))
#: top-level modules that are the command line, not the library's API
NOT_API = {"cli", "commands", "__main__"}


def public_modules() -> list:
    return sorted(f"startrack.{m.name}" for m in pkgutil.iter_modules(startrack.__path__)
                  if not m.name.startswith("_") and m.name not in NOT_API)


def api_listed() -> set:
    text = (DOCS / "api" / "index.rst").read_text()
    return set(re.findall(r"^\s+(startrack(?:\.\w+)*)\s*$", text, flags=re.M))


def test_every_public_module_is_in_the_api_reference():
    listed = api_listed()
    missing = [m for m in public_modules() if m not in listed]
    assert not missing, f"add {missing} to docs/api/index.rst"
    assert "startrack" in listed
    assert not [m for m in listed if m.split(".")[-1].startswith("_")]


def test_every_guide_page_is_in_the_guide_contents():
    index = (DOCS / "guide" / "index.rst").read_text()
    pages = sorted(p.stem for p in (DOCS / "guide").glob("*.rst") if p.stem != "index")
    assert pages and all(re.search(rf"^\s+{p}\s*$", index, flags=re.M) for p in pages), pages


def test_markdown_pages_join_the_contents_by_a_glob():
    index = (DOCS / "index.rst").read_text()
    assert ":glob:" in index and re.search(r"^\s+\*\s*$", index, flags=re.M)
    assert (DOCS / "reproduction.md").read_text().count("../REPRODUCTION.md") == 1
    assert list(DOCS.glob("*.md"))


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_has_a_title_and_runs(path, monkeypatch, tmp_path):
    doc = ast.get_docstring(ast.parse(path.read_text()))
    assert doc, f"{path.name}: a gallery example starts with a docstring"
    title, underline = doc.splitlines()[:2]
    assert title.strip() and set(underline.strip()) == {"="} and len(underline.strip()) >= len(title.strip())
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.chdir(path.parent)   # as sphinx-gallery runs them
    try:
        runpy.run_path(str(path), run_name="__main__")
        assert plt.get_fignums(), f"{path.name} draws no figure"
    finally:
        plt.close("all")


def _conf():
    spec = importlib.util.spec_from_file_location("startrack_docs_conf", DOCS / "conf.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_conf_escapes_absolute_values_outside_code_only():
    conf = _conf()
    lines = ["Wahba's loss: sum_i w_i |b_i - R r_i|^2 and ~|d| px, ``|x|`` and `|y|` stay,",
             "a | b stays, \\|e\\| stays", "", "Diagram::", "", "    |a|   |b|", "", ">>> abs(|x|)", "after |z|"]
    conf._process_docstring(None, "function", "f", None, {}, lines)
    assert lines[0] == "Wahba's loss: sum_i w_i \\|b_i - R r_i\\|^2 and ~\\|d\\| px, ``|x|`` and `|y|` stay,"
    assert lines[1] == "a | b stays, \\|e\\| stays"
    assert lines[5] == "    |a|   |b|" and lines[7] == ">>> abs(|x|)"
    assert lines[8] == "after \\|z\\|"
    assert conf.project == "startrack" and conf.html_theme == "pydata_sphinx_theme"
    assert "numpydoc" in conf.extensions and "sphinx_gallery.gen_gallery" in conf.extensions


def test_conf_lays_out_misaligned_docstring_tables_again():
    pytest.importorskip("docutils", reason="the [docs] extra is not installed")
    import docutils.core
    import docutils.utils

    conf = _conf()
    lines = ["Contents.", "", "==============  ==================  ======",
             "Trajectory      attitude |x| ok     ``a``",        # an escape widens this cell
             "frame_exposures one checked         ``b``",        # overflows into the gap
             "Sensor          x                  ``model``",     # one column out of line
             "==============  ==================  ======", "", "after"]
    conf._process_docstring(None, "module", "m", None, {}, lines)
    assert lines[2] == lines[6] == "=" * 15 + "  " + "=" * 17 + "  " + "=" * 9
    assert lines[3] == "Trajectory       attitude \\|x\\| ok  ``a``"
    assert lines[4] == "frame_exposures  one checked" + " " * 8 + "``b``"
    assert lines[-1] == "after"
    doc = docutils.core.publish_doctree("\n".join(lines), settings_overrides={"report_level": 5})
    levels = [m["level"] for m in doc.findall(docutils.nodes.system_message)]
    assert not [v for v in levels if v >= docutils.utils.Reporter.ERROR_LEVEL]
    table = lines[:]
    broken = ["=====  =====", "a b c", "=====  ====="]   # not splittable into its columns: left as it is
    conf._process_docstring(None, "module", "m", None, {}, broken)
    assert broken == ["=====  =====", "a b c", "=====  ====="] and table == lines
