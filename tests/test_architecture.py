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
