"""The package's structure: layers, no cycles, small modules, one public surface, nothing cited from outside.

These checks read the source (and the import graph built by grimp, as
import-linter does); they fail with the offending module named.
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
import re
from pathlib import Path

import pytest

import startrack

PKG = Path(startrack.__file__).resolve().parent
REPO = PKG.parent
MODULES = sorted(p for p in PKG.rglob("*.py"))

#: third-party imports that may stay inside functions: heavy or optional, loaded only when used
LAZY_OK = {"matplotlib", "astropy", "dask", "distributed", "scipy", "tomllib", "tomli", "tqdm", "cv2", "hashlib",
           "warnings", "platformdirs", "concurrent", "multiprocessing", "signal", "socket", "pandas", "json"}

#: every name of ``startrack.__all__`` in release 0.1.0; each must keep working
PUBLIC_0_1 = [
    "__version__", "StartrackError", "ParameterError", "ShapeError", "CalibrationError", "FrameError",
    "CatalogError", "StudyError", "SolveError", "Flag", "PSF", "PixelGaussian", "Airy", "ImagePSF", "Table",
    "CENTROIDERS", "get_centroider", "register_centroider", "estimate_with_flags", "Detector", "render",
    "random_stars", "render_sky", "rerender", "read_bsc5", "mag_to_electrons", "Camera", "attitude_matrix",
    "radecroll_from_matrix", "read_frame", "write_frame", "to_tetra3_centroids", "from_tetra3_centroids",
    "process_frame", "process_frames", "run_demo", "Lut", "model_lut", "measured_lut", "blind_lut", "load_lut",
    "find_lut", "estimate_sigma", "read_real_frame", "solve_frame", "identify", "track", "wahba", "SolveResult",
    "calibrate_camera", "CameraCalibration", "crlb", "centroid_error", "optimum_sigma", "StudyConfig", "run_study",
    "load_study", "EstimatorSpec", "find_minima",
]

THEORY_0_1 = [
    "sampling_error", "truncation_error", "systematic_error", "systematic_error_slope", "f_cut", "sigma_sys",
    "systematic_error_pdf", "min_monotonic_sigma", "sigma_pix", "sigma_phot", "f_broad", "sigma_res",
    "centroid_error", "error_budget", "snr", "light_fraction", "detection_threshold", "fisher_matrix",
    "poisson_gaussian_information_ratio", "crlb", "optimum_sigma", "Optimum",
]


def _modname(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _all_modules():
    names = ["startrack"]
    for info in pkgutil.walk_packages(startrack.__path__, "startrack."):
        if not info.name.endswith("__main__"):  # importing it would run the command line
            names.append(info.name)
    return names


def test_import_contracts_hold():
    """import-linter: layers, no cycle between siblings at any depth, private modules kept private."""
    pytest.importorskip("importlinter")
    from importlinter.cli import lint_imports

    assert lint_imports(config_filename=str(REPO / "pyproject.toml"), no_cache=True) == 0


def test_no_import_cycle_between_modules():
    """No strongly connected component in the module import graph (imports inside functions count)."""
    grimp = pytest.importorskip("grimp")
    graph = grimp.build_graph("startrack")
    mods = sorted(m for m in graph.modules if m != "startrack")
    deps = {m: {d for d in graph.find_modules_directly_imported_by(m) if d in graph.modules and d != "startrack"}
            for m in mods}
    # Tarjan's strongly connected components, iteratively
    index, low, on_stack, stack, sccs, counter = {}, {}, set(), [], [], [0]
    for root in mods:
        if root in index:
            continue
        work = [(root, iter(sorted(deps[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            advanced = False
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(deps.get(w, ())))))
                    advanced = True
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    sccs.append(sorted(comp))
    assert sccs == []


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PKG)))
def test_module_is_small(path):
    n = len(path.read_text().splitlines())
    assert n <= 800, f"{path.relative_to(REPO)} has {n} lines (at most 800)"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PKG)))
def test_internal_imports_at_module_top(path):
    """startrack's own modules are imported at module top; only heavy third-party imports may be deferred."""
    tree = ast.parse(path.read_text())
    late = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for sub in ast.walk(node):
                if isinstance(sub, ast.ImportFrom):
                    root = "startrack" if sub.level else (sub.module or "").split(".")[0]
                elif isinstance(sub, ast.Import):
                    root = sub.names[0].name.split(".")[0]
                else:
                    continue
                if root not in LAZY_OK:
                    late.append(f"line {sub.lineno}: {ast.unparse(sub)}")
    assert late == []


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PKG)))
def test_no_private_names_imported_across_modules(path):
    tree = ast.parse(path.read_text())
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("startrack")):
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    bad.append(f"line {node.lineno}: {ast.unparse(node)}")
    assert bad == []


def test_no_public_name_shadowed_by_a_submodule():
    """A package never exports a function or class with the name of one of its submodules."""
    clashes = []
    for name in _all_modules():
        mod = importlib.import_module(name)
        if not hasattr(mod, "__path__"):
            continue
        subs = {info.name for info in pkgutil.iter_modules(mod.__path__)}
        exported = set(getattr(mod, "__all__", ())) | set(getattr(mod, "_LAZY", {}))
        clashes += [f"{name}.{s}" for s in sorted(subs & exported)]
    assert clashes == []


def test_every_module_declares_all_and_it_resolves():
    missing, unresolved = [], []
    for name in _all_modules():
        mod = importlib.import_module(name)
        names = getattr(mod, "__all__", None)
        if names is None:
            missing.append(name)
            continue
        unresolved += [f"{name}.{n}" for n in names if not hasattr(mod, n)]
    assert missing == [] and unresolved == []


@pytest.mark.parametrize("name", PUBLIC_0_1)
def test_public_name_of_0_1_still_works(name):
    value = getattr(startrack, name)
    assert name in startrack.__all__
    assert not isinstance(value, type(startrack)), f"startrack.{name} is a module"


def test_theory_and_centroid_surface_kept():
    from startrack import centroid, theory

    assert set(THEORY_0_1) <= set(theory.__all__)
    for n in THEORY_0_1:
        assert callable(getattr(theory, n))
    for n in ("CENTROIDERS", "get_centroider", "register_centroider", "estimate_with_flags"):
        assert n in centroid.__all__


def test_render_stays_a_function_after_the_submodules_load():
    """Loading every submodule must not replace a public function on the package by a module."""
    for name in _all_modules():
        importlib.import_module(name)
    for n in PUBLIC_0_1:
        assert not isinstance(getattr(startrack, n), type(startrack)), n
    assert callable(startrack.render) and callable(startrack.track) and callable(startrack.identify)


def test_one_version_string():
    from startrack._version import __version__

    assert startrack.__version__ == __version__
    hits = [p for p in MODULES if re.search(r"__version__\s*=", p.read_text()) and p.name != "_version.py"]
    assert hits == []
    assert 'version = "' not in (REPO / "pyproject.toml").read_text().split("[project.optional-dependencies]")[0]


OUTSIDE = re.compile(r"NOTES\.md|shared/paper|(?<![\w.])notes/|\.\./shared/(?!data/real)|shared/data/real/SOURCES")


def _text_files():
    files = [p for p in PKG.rglob("*") if p.suffix in (".py", ".md", ".json", ".toml", ".txt")]
    files += [REPO / "README.md", REPO / "REPRODUCTION.md", REPO / "pyproject.toml"]
    files += sorted((REPO / "docs").rglob("*.md")) + sorted((REPO / "docs").rglob("*.py"))
    files += sorted((REPO / "docs").rglob("*.rst")) + sorted((REPO / "scripts").glob("*.py"))
    return [p for p in files if p.is_file()]


def test_nothing_cites_files_outside_the_repository():
    """Paper notes, conventions and benchmarks are cited inside the repository (docs/), never outside it."""
    hits = []
    for p in _text_files():
        for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            if OUTSIDE.search(line):
                hits.append(f"{p.relative_to(REPO)}:{i}: {line.strip()[:100]}")
    assert hits == []


def test_package_code_never_reaches_outside_the_repository():
    hits = [str(p.relative_to(REPO)) for p in MODULES if "shared/" in p.read_text()]
    assert hits == []


def test_paper_notes_cited_by_the_code_exist():
    notes = (REPO / "docs" / "paper_notes.md").read_text()
    cited = set()
    for p in MODULES:
        cited |= {int(n) for n in re.findall(r"[Ee]rratum (\d+)", p.read_text())}
    for n in sorted(cited):
        assert re.search(rf"^#+ Erratum {n}\b", notes, re.M), f"erratum {n} is cited but not in docs/paper_notes.md"


def test_no_work_log_in_the_product():
    assert not (REPO / "notes").exists()
