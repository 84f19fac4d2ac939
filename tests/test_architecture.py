"""The package's import graph, read from the source with :mod:`ast` (nothing is imported).

The layers (docs/architecture.md) from the bottom: each module may import its own layer and the
layers below, never one above, and the module graph has no loop.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "mitsuspray"

#: Layer of each top-level module or package of mitsuspray, bottom first.
LAYERS = [
    {"_version", "_checks", "_files", "_llvm", "_lazy", "_plugins", "_text", "_mie"},
    {"parcels", "synthetic"},
    {"io"},
    {"optics"},
    {"scene"},
    {"analysis"},
    {"instrument"},
    {"medium"},
    {"engine"},
    {"models"},
    {"pipeline"},
    {"report", "compare", "batch"},
    {"cli"},
]
LEVEL = {name: i for i, names in enumerate(LAYERS) for name in names}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, source: str | None = None) -> set[str]:
    """The mitsuspray modules ``path`` imports (absolute and relative), anywhere in the file."""
    tree = ast.parse(path.read_text() if source is None else source, filename=str(path))
    mod = _module_name(path)
    package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "mitsuspray")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "mitsuspray":
                continue
            for a in node.names:  # "from mitsuspray.x import y" may name a module y
                sub = f"{target}.{a.name}"
                out.add(sub if _exists(sub) else target)
    return out


def _exists(module: str) -> bool:
    rel = Path(*module.split("."))
    return (PKG.parent / rel).with_suffix(".py").is_file() or (PKG.parent / rel / "__init__.py").is_file()


def _graph() -> dict[str, set[str]]:
    return {_module_name(p): _imports(p) for p in sorted(PKG.rglob("*.py"))}


def _top(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "mitsuspray"


def test_every_top_level_module_has_a_layer():
    tops = {p.stem if p.is_file() else p.name for p in PKG.iterdir()
            if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").is_file()}
    tops |= {p.name.split(".")[0] for p in PKG.glob("_mie*.so")}
    assert tops - LEVEL.keys() == set()


def _upward(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, targets in graph.items():
        top = _top(mod)
        if top == "mitsuspray":  # the package's own __init__: only the version, and lazily
            continue
        for t in targets:
            tt = _top(t)
            if tt != "mitsuspray" and LEVEL[tt] > LEVEL[top]:
                bad.append(f"{mod} -> {t}")
    return bad


def test_imports_run_only_downward():
    assert _upward(_graph()) == []


def test_the_scene_is_plain_data():
    """scene/ imports only parcels, optics and the standard library (and its own modules)."""
    allowed = {"scene", "optics", "parcels", "_checks", "_text", "_version"}
    bad = [f"{mod} -> {t}" for mod, targets in _graph().items() if _top(mod) == "scene"
           for t in targets if _top(t) not in allowed]
    assert bad == []
    third_party = set()
    for p in (PKG / "scene").rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and not node.level else [])
            third_party.update(n.split(".")[0] for n in names if n)
    import sys
    assert {n for n in third_party - {"mitsuspray", "numpy"} if n not in sys.stdlib_module_names} == set()


def test_no_import_loop():
    graph = _graph()
    state: dict[str, int] = {}
    loops = []

    def visit(node, stack):
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            # a package imports its own submodules (registration); that is not a loop back up
            if nxt not in graph:
                continue
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):] + [nxt]
                if not _package_registration(cycle):
                    loops.append(" -> ".join(cycle))
            elif state.get(nxt) is None:
                visit(nxt, stack + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    assert loops == []


def _package_registration(cycle: list[str]) -> bool:
    """A package that imports its submodules while each submodule imports a sibling through the
    package (``mitsuspray.models`` -> ``.raw`` -> ``mitsuspray.models.registry``) is Python's
    normal package initialisation, not a loop between modules: every edge stays inside one
    package and the package's ``__init__`` is the only module that closes it."""
    pkgs = {m for m in cycle if (PKG.parent / Path(*m.split(".")) / "__init__.py").is_file()}
    return bool(pkgs) and all(any(m == p or m.startswith(p + ".") for p in pkgs) for m in cycle)


def test_the_layer_check_sees_a_violation():
    """The checker itself: upward imports written into a scene module's source (absolute, relative
    and inside a function) are each found."""
    path = PKG / "scene" / "sensor.py"
    src = path.read_text()
    graph = _graph()
    assert _upward({"mitsuspray.scene.sensor": graph["mitsuspray.scene.sensor"]}) == []
    for line in ("from mitsuspray.instrument import frames", "from ..engine import driver",
                 "def f():\n    import mitsuspray.cli.render\n"):
        found = _upward({"mitsuspray.scene.sensor": _imports(path, src + "\n" + line + "\n")})
        assert len(found) == 1, line



# ---- imports at the top; heavy dependencies through mitsuspray._lazy -----------------------

#: Files allowed an import statement inside a function (the lazy mechanism itself, if it needs
#: one: today it imports through importlib, so none).
FUNCTION_IMPORT_ALLOWED: set[str] = set()


def _function_level_imports(source: str, filename: str = "<source>") -> list[str]:
    """``line: statement`` of every ``import`` / ``from ... import`` inside a function or method
    body (at any depth: nested functions, classes or blocks inside a function)."""
    found = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            if in_function and isinstance(child, (ast.Import, ast.ImportFrom)):
                found.append(f"{child.lineno}: {ast.unparse(child)}")
            visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    visit(ast.parse(source, filename=filename), False)
    return found


def test_no_import_inside_a_function():
    """Every module imports at its top; a heavy optional dependency is a module-level
    ``_lazy.load(...)`` stand-in (mitsuspray/_lazy.py says why)."""
    bad = []
    for p in sorted(PKG.rglob("*.py")):
        rel = str(p.relative_to(PKG))
        if rel in FUNCTION_IMPORT_ALLOWED:
            continue
        bad += [f"{rel}:{hit}" for hit in _function_level_imports(p.read_text(), str(p))]
    assert bad == []


def test_the_function_import_check_sees_one():
    """The checker itself: a function-level import (plain, from-, in a method, nested in a block
    or an inner function) is found; module-level ones (also under ``try`` / ``if``) are not."""
    top = ("import os\ntry:\n    import numpy\nexcept ImportError:\n    numpy = None\n"
           "if os.name:\n    from math import pi\n")
    assert _function_level_imports(top) == []
    for src in ("def f():\n    import scipy.ndimage\n",
                "def f():\n    from scipy import ndimage\n",
                "class A:\n    def m(self):\n        from mitsuspray import scene\n",
                "def f(x):\n    if x:\n        try:\n            import numba\n"
                "        except ImportError:\n            pass\n",
                "def f():\n    def g():\n        import drjit as dr\n    return g\n",
                "async def f():\n    import tqdm\n"):
        assert len(_function_level_imports(top + src)) == 1, src
    real = (PKG / "io" / "images.py").read_text()
    assert len(_function_level_imports(real + "\ndef _late():\n    import OpenEXR\n")) == 1


# ---- startup stays light (a fresh interpreter each: sys.modules of one import) -------------

#: Top-level modules that ``import mitsuspray`` and the CLI's ``--help`` must not load.
HEAVY = ("matplotlib", "scipy", "numba", "mitsuba", "drjit", "dask", "distributed", "pyarrow",
         "skimage", "tqdm", "imageio", "tifffile", "OpenEXR", "PIL")


def _modules_after(code: str) -> tuple[set[str], str]:
    import json
    import subprocess
    import sys

    probe = code + "\nimport json as _j, sys as _s\nprint(_j.dumps(sorted(_s.modules)))\n"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120,
                          cwd=PKG.parent)
    assert proc.returncode == 0, proc.stderr
    *text, last = proc.stdout.strip().splitlines()
    return {m.split(".")[0] for m in json.loads(last)}, "\n".join(text)


def test_import_mitsuspray_scene_io_loads_no_heavy_dependency():
    mods, _ = _modules_after("import mitsuspray, mitsuspray.scene, mitsuspray.io")
    assert "mitsuspray" in mods
    assert sorted(mods & set(HEAVY)) == []


def test_cli_help_loads_no_heavy_dependency():
    code = ("import runpy, sys\nsys.argv = ['mitsuspray', '--help']\ntry:\n"
            "    runpy.run_module('mitsuspray.cli', run_name='__main__')\nexcept SystemExit:\n    pass")
    mods, out = _modules_after(code)
    assert "usage: mitsuspray" in out
    assert sorted(mods & set(HEAVY)) == []


# ---- the lazy mechanism itself ------------------------------------------------------------

def test_lazy_load_imports_at_first_use_after_before(monkeypatch):
    import sys
    import types

    from mitsuspray import _lazy

    calls = []
    fake = types.ModuleType("mitsuspray_lazy_probe")
    fake.value = 42

    def before():
        calls.append(len(calls))
        monkeypatch.setitem(sys.modules, "mitsuspray_lazy_probe", fake)  # "the import"

    mod = _lazy.load("mitsuspray_lazy_probe", before=before)
    assert calls == [] and "not loaded yet" in repr(mod)
    assert mod.value == 42 and mod.value == 42
    assert calls == [0]  # once
    assert _lazy.resolve(mod) is fake and _lazy.resolve(fake) is fake
    monkeypatch.setitem(sys.modules, "mitsuspray_lazy_probe", None)  # as for an import statement
    with pytest.raises(ImportError):
        mod.value
    with pytest.raises(ModuleNotFoundError):
        _lazy.load("mitsuspray_no_such_module_anywhere").anything


# ---- model names live in their own module -------------------------------------------------

#: String constants equal to a model name that are not that model: (file, string, why).
NOT_A_MODEL_NAME = {
    ("scene/parse.py", "render"): "the scene's [render] section",
    ("scene/spec.py", "render"): "the scene's [render] section",
    ("cli/__init__.py", "render"): "the 'render' command",
    ("cli/render.py", "render"): "the 'render' command",
    ("cli/options.py", "render"): "the scene's [render] section",
    ("models/registry.py", "render"): "the 'render' family",
    ("io/vtk.py", "raw"): "VTK's raw (unencoded) appended data",
    ("batch/plan.py", "raw"): "a scene object's .raw (the parsed TOML tree)",
    ("engine/driver.py", "render"): "the progress bar's label and the timing key",
    ("engine/inputs.py", "render"): "the error names the operation, a render",
    ("engine/dbi.py", "dbi"): "the sidecar's image kind",
}


def _model_names() -> set[str]:
    from mitsuspray import models

    return set(models.names())


@pytest.mark.parametrize("where", ["pipeline.py", "report", "compare", "batch", "cli", "engine",
                                   "analysis", "scene", "io", "medium", "optics", "instrument"])
def test_no_model_name_outside_its_module(where):
    names = _model_names()
    assert {"raw", "eq12", "render", "dbi"} <= names  # the check has names to look for
    paths = [PKG / where] if where.endswith(".py") else sorted((PKG / where).rglob("*.py"))
    hits = []
    for p in paths:
        rel = str(p.relative_to(PKG))
        tree = ast.parse(p.read_text())
        docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                      if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef))
                      and n.body and isinstance(n.body[0], ast.Expr)
                      and isinstance(n.body[0].value, ast.Constant)}
        for n in ast.walk(tree):
            if (isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value in names
                    and id(n) not in docstrings and (rel, n.value) not in NOT_A_MODEL_NAME):
                hits.append(f"{rel}:{n.lineno} {n.value!r}")
    assert hits == []


def test_a_long_file_says_why_it_is_one_file():
    """A module past ~500 lines states, in its docstring, why it is not split."""
    long = {}
    for p in sorted(PKG.rglob("*.py")):
        text = p.read_text()
        if text.count("\n") > 500:
            long[str(p.relative_to(PKG))] = "One file:" in (ast.get_docstring(ast.parse(text)) or "")
    assert long  # the check sees the long files
    assert [p for p, ok in long.items() if not ok] == []
