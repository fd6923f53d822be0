"""The package as a user installs it: public surface, lazy imports, declared dependencies, every command."""
import ast
import importlib.metadata as md
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pytest

import ocmg_o3d

ROOT = Path(ocmg_o3d.__file__).resolve().parent
TESTS = Path(__file__).resolve().parent


def test_public_surface_is_explicit():
    for name in ocmg_o3d.__all__:
        assert hasattr(ocmg_o3d, name), name
    assert "refine_normals" in ocmg_o3d.__all__ and "initial_normals" in ocmg_o3d.__all__


def test_import_does_no_work():
    code = "import sys, ocmg_o3d; print(sorted(m for m in ('open3d', 'torch', 'matplotlib', 'dask', 'pye57', 'laspy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout
    assert out.strip() == "[]", f"importing ocmg_o3d imported {out.strip()}"


def _modules():
    return ["ocmg_o3d"] + [m.name for m in pkgutil.walk_packages([str(ROOT)], prefix="ocmg_o3d.")]


def test_layout_has_the_architecture_subpackages():
    for sub in ("net", "eval", "apps"):
        init = ROOT / sub / "__init__.py"
        assert init.is_file(), f"missing subpackage ocmg_o3d.{sub}"
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and 1 <= len(doc.strip().splitlines()) <= 3, f"ocmg_o3d.{sub} needs a short docstring; got {doc!r}"


@pytest.mark.parametrize("name", _modules())
def test_every_module_imports(name):
    # in a fresh interpreter, so that one module's imports cannot hide another's missing ones
    r = subprocess.run([sys.executable, "-c", f"import {name}"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"import {name} failed:\n{r.stderr[-2000:]}"


def _subcommands():
    from ocmg_o3d.cli import _parser

    p = _parser()
    sub = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction")
    return sorted(sub.choices)


def test_cli_lists_its_subcommands():
    subs = _subcommands()
    assert {"demo", "init", "refine", "reconstruct", "denoise", "bench", "train", "gallery"} <= set(subs), subs


@pytest.mark.parametrize("sub", _subcommands())
def test_every_subcommand_help_runs(sub):
    r = subprocess.run([sys.executable, "-m", "ocmg_o3d", sub, "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "usage: ocmg-o3d " + sub in r.stdout, f"exit {r.returncode}:\n{r.stderr[-2000:]}"


def _imported_top_names(files):
    names = {}
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
            if isinstance(node, ast.Import):
                tops = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                tops = [node.module.split(".")[0]]
            else:
                continue
            for t in tops:
                names.setdefault(t, f.name)
    return names


def _norm(dist: str) -> str:
    return re.sub(r"[-_.]+", "-", dist).lower()


def _requirements():
    """ocmg-o3d's requirement strings from its installed metadata (skips when it is not installed)."""
    try:
        return md.requires("ocmg-o3d") or []
    except md.PackageNotFoundError:
        pytest.skip("ocmg-o3d is not installed (pip install -e .); its declared dependencies cannot be read")


def _declared():
    """Distributions ocmg-o3d declares, from its installed metadata: {extra or '': {names}}."""
    out = {}
    for r in _requirements():
        name = _norm(re.match(r"[A-Za-z0-9_.\-]+", r).group(0))
        m = re.search(r"extra\s*==\s*['\"]([^'\"]+)['\"]", r)
        out.setdefault(m.group(1) if m else "", set()).add(name)
    return out


def _check_declared(files, allowed: set, what: str):
    providers = md.packages_distributions()
    local = {"ocmg_o3d", "conftest"} | {f.stem for f in files}
    missing = []
    for top, where in sorted(_imported_top_names(files).items()):
        if top in sys.stdlib_module_names or top in local:
            continue
        dists = {_norm(d) for d in providers.get(top, [])}
        if not dists:
            missing.append(f"{top} (imported in {where}; no installed distribution provides it)")
        elif not dists & allowed:
            missing.append(f"{top} (imported in {where}; from {sorted(dists)}, not declared)")
    assert not missing, f"{what} imports undeclared packages: " + "; ".join(missing)


def test_runtime_imports_are_declared_dependencies():
    decl = _declared()
    allowed = set().union(*(v for k, v in decl.items() if k != "test"))
    # optional extras are fine for lazily imported, optional features (laspy: .las/.laz files)
    _check_declared(sorted(ROOT.rglob("*.py")), allowed, "the package")
    assert {"safetensors", "torch", "open3d", "numpy", "scipy", "pymeshlab", "tqdm"} <= decl[""], decl[""]


def test_test_imports_are_declared_in_the_test_extra():
    decl = _declared()
    assert "test" in decl, f"no 'test' extra declared; extras: {sorted(k for k in decl if k)}"
    _check_declared(sorted(TESTS.glob("*.py")), set().union(*decl.values()), "the tests")


def test_every_declared_dependency_has_a_lower_bound():
    reqs = _requirements()
    assert reqs, "ocmg-o3d declares no dependencies"
    unbounded = [r for r in reqs if not re.search(r">=|==|~=", r.split(";")[0])]
    assert not unbounded, f"dependencies without a lower bound: {unbounded}"


def test_every_script_names_the_benchmarks_section_it_reproduces():
    repo = ROOT.parent
    scripts = sorted((repo / "scripts").glob("*.py"))
    if not scripts:
        pytest.skip("no scripts/ folder beside the package (installed without the repository)")
    bench = (repo / "BENCHMARKS.md").read_text()
    sections = set(re.findall(r"^## (\d+)\.", bench, flags=re.M))
    for f in scripts:
        first = (ast.get_docstring(ast.parse(f.read_text())) or "").splitlines()[0]
        m = re.match(r"BENCHMARKS\.md section (\d+)", first)
        assert m, f"{f.name}: first docstring line must say which BENCHMARKS.md section it reproduces; got {first!r}"
        assert m.group(1) in sections, f"{f.name} names section {m.group(1)}; BENCHMARKS.md has {sorted(sections)}"
        assert f.name in bench, f"{f.name} is not mentioned in BENCHMARKS.md"
