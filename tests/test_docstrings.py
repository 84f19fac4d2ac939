"""The public physics API keeps numpydoc docstrings (Parameters, Returns, Attributes).

A small numpydoc section parser written for this test (no Sphinx needed): a section is a
header line followed by a line of dashes; in Parameters / Returns / Attributes an entry is a
line at the section's base indent, ``name : type`` (``a, b : type`` documents several names;
a Returns entry may be a bare type) followed by its indented description.

Checked for every function and class in ``__all__`` of the physics modules (or, for a module
without ``__all__``, every public function and class defined in it):

* a one-line summary;
* a function that takes parameters has a Parameters section naming each of them, each with a
  type and a description;
* a function that returns a value has a Returns (or Yields) section whose entries have a
  description;
* a dataclass documents each public field under Attributes (or Parameters);
* a References entry of the form ``.. [n]`` is referred to as ``[n]_`` in the same docstring.

Separately, the code and its docstrings name no issue numbers, and the physics docstrings hold
no measured timings (those belong in validation/results/).
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import re
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PHYSICS_MODULES = [
    "mitsuspray.optics.mie",
    "mitsuspray.optics.materials",
    "mitsuspray.optics.index_law",
    "mitsuspray.models.raw",
    "mitsuspray.models.eq12",
    "mitsuspray.models.incoherent",
    "mitsuspray.models.projection",
    "mitsuspray.models.dbi",
    "mitsuspray.scene.sensor",
    "mitsuspray.models.neighbours",
    "mitsuspray.analysis.cfd",
    "mitsuspray.scene.backlight",
    "mitsuspray.engine.dbi",
    "mitsuspray.instrument.sensor",
    "mitsuspray.analysis",
    "mitsuspray.models.diffusion",
    "mitsuspray.medium",
    "mitsuspray.optics",
]

_ENTRY_SECTIONS = ("Parameters", "Other Parameters", "Returns", "Yields", "Attributes", "Raises")


def parse_sections(doc: str) -> dict[str, list[tuple[str, str, str]]]:
    """``{section: [(names, type, description)]}`` of a numpydoc docstring; other sections map
    to ``[("", "", text)]``."""
    lines = textwrap.dedent(doc or "").expandtabs().splitlines()
    # inspect.getdoc-style: the first line has no indent, the rest share one
    if len(lines) > 1:
        lines = [lines[0].strip()] + textwrap.dedent("\n".join(lines[1:])).splitlines()
    heads = [i for i in range(len(lines) - 1)
             if lines[i].strip() and set(lines[i + 1].strip()) == {"-"}
             and len(lines[i + 1].strip()) >= len(lines[i].strip()) - 1
             and not lines[i].startswith(" ")]
    out: dict[str, list[tuple[str, str, str]]] = {}
    for n, h in enumerate(heads):
        name = lines[h].strip()
        body = lines[h + 2:(heads[n + 1] if n + 1 < len(heads) else len(lines))]
        if name not in _ENTRY_SECTIONS:
            out[name] = [("", "", "\n".join(body))]
            continue
        entries: list[list[str]] = []
        for line in body:
            if line.strip() and not line.startswith(" "):
                head, sep, typ = line.partition(" : ")
                entries.append([head.strip(), typ.strip() if sep else "", ""])
            elif entries:
                entries[-1][2] += line.strip() + " "
        out[name] = [(a, b, c.strip()) for a, b, c in entries]
    return out


def _public_objects():
    seen = set()
    for modname in PHYSICS_MODULES:
        mod = importlib.import_module(modname)
        names = getattr(mod, "__all__", None)
        if names is None:
            names = [k for k, v in vars(mod).items() if not k.startswith("_")
                     and (inspect.isfunction(v) or inspect.isclass(v))
                     and getattr(v, "__module__", None) == mod.__name__]
        for name in names:
            obj = getattr(mod, name)
            if not (inspect.isfunction(obj) or inspect.isclass(obj)) or id(obj) in seen:
                continue
            if not getattr(obj, "__module__", "").startswith("mitsuspray"):
                continue
            seen.add(id(obj))
            yield pytest.param(obj, id=f"{obj.__module__}.{obj.__qualname__}")


def _returns_value(func) -> bool:
    try:
        src = textwrap.dedent(inspect.getsource(func))
    except (OSError, TypeError):
        return False
    tree = ast.parse(src).body[0]

    def walk(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef)):
                continue
            if isinstance(child, ast.Return) and child.value is not None and not (
                    isinstance(child.value, ast.Constant) and child.value.value is None):
                return True
            if isinstance(child, (ast.Yield, ast.YieldFrom)):
                return True
            if walk(child):
                return True
        return False

    return walk(tree)


def _documented(entries) -> set[str]:
    names = set()
    for head, _, _ in entries:
        for part in head.split(","):
            names.add(part.strip().lstrip("*"))
    return names


def _check_references(doc: str, where: str) -> list[str]:
    errors = []
    for label in re.findall(r"^\s*\.\. \[(\w+)\]", doc, re.M):
        if not re.search(rf"\[{label}\]_", doc) and not label.isalpha():
            errors.append(f"{where}: reference [{label}] is never cited as [{label}]_")
    return errors


def check_docstring(obj) -> list[str]:
    """Problems with ``obj``'s docstring (empty when it follows the rules above)."""
    where = f"{obj.__module__}.{obj.__qualname__}"
    doc = inspect.getdoc(obj) or ""
    if not doc.strip():
        return [f"{where}: no docstring"]
    errors = []
    summary = doc.strip().splitlines()[0]
    if len(summary) < 10:
        errors.append(f"{where}: summary line too short: {summary!r}")
    sec = parse_sections(doc)
    errors += _check_references(doc, where)
    if inspect.isclass(obj):
        if dataclasses.is_dataclass(obj):
            fields = [f.name for f in dataclasses.fields(obj) if not f.name.startswith("_")]
            have = _documented(sec.get("Attributes", []) + sec.get("Parameters", []))
            missing = [f for f in fields if f not in have]
            if missing:
                errors.append(f"{where}: dataclass fields not under Attributes: {missing}")
        return errors
    params = [p for p in inspect.signature(obj).parameters.values()
              if p.name not in ("self", "cls")]
    if params:
        entries = sec.get("Parameters", []) + sec.get("Other Parameters", [])
        if not entries:
            errors.append(f"{where}: takes parameters but has no Parameters section")
        have = _documented(entries)
        for p in params:
            name = p.name
            if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                continue
            if name not in have:
                errors.append(f"{where}: parameter {name!r} not documented")
        for head, typ, desc in entries:
            if not typ and not head.startswith("*"):  # numpydoc: **kwargs take no type
                errors.append(f"{where}: parameter {head!r} has no type")
            if not desc:
                errors.append(f"{where}: parameter {head!r} has no description")
    if _returns_value(obj):
        entries = sec.get("Returns", []) + sec.get("Yields", [])
        if not entries:
            errors.append(f"{where}: returns a value but has no Returns section")
        for head, typ, desc in entries:
            if not desc:
                errors.append(f"{where}: return {head!r} has no description")
    return errors


@pytest.mark.parametrize("obj", list(_public_objects()))
def test_public_physics_docstring(obj):
    errors = check_docstring(obj)
    assert not errors, "\n".join(errors)


# -------------------------------------------------------------- the parser and checker themselves
def _sample(a, b=1.0):
    """Add two lengths.

    Parameters
    ----------
    a : float
        First length. [m]
    b : float, default 1.0
        Second length. [m]

    Returns
    -------
    float
        The sum. [m]

    References
    ----------
    .. [1] A. Author, "A title", 2000; cited here as [1]_.
    """
    return a + b


def _missing_b(a, b=1.0):
    """Add two lengths, but forget one.

    Parameters
    ----------
    a : float
        First length. [m]
    """
    return a + b


def _no_returns(a):
    """Double a length, and say nothing of the result.

    Parameters
    ----------
    a : float
        A length. [m]
    """
    return 2 * a


def _uncited(a):
    """Double a length.

    Parameters
    ----------
    a : float
        A length. [m]

    Returns
    -------
    float
        Twice ``a``. [m]

    References
    ----------
    .. [1] A. Author, "A title", 2000.
    """
    return 2 * a


@dataclasses.dataclass
class _Fields:
    """Two fields, one of them undocumented.

    Attributes
    ----------
    x_m : float
        A length. [m]
    """

    x_m: float
    t_s: float


def test_checker_accepts_a_complete_docstring():
    assert check_docstring(_sample) == []
    sec = parse_sections(inspect.getdoc(_sample))
    assert [e[0] for e in sec["Parameters"]] == ["a", "b"]
    assert sec["Parameters"][1][1] == "float, default 1.0"
    assert sec["Returns"] == [("float", "", "The sum. [m]")]


@pytest.mark.parametrize("func, message", [
    (_missing_b, "parameter 'b' not documented"),
    (_no_returns, "no Returns section"),
    (_uncited, "never cited"),
    (_Fields, "['t_s']"),
])
def test_checker_rejects_incomplete_docstrings(func, message):
    errors = check_docstring(func)
    assert any(message in e for e in errors), errors


# ------------------------------------------------------------------ issue numbers and timings
_CODE_DIRS = ("mitsuspray", "tests", "validation", "scripts", "src")
_ISSUE = re.compile(r"\b[Ii]ssues? ?#?\d+|\(issue|\bitem \d+ of")


def _code_files():
    for d in _CODE_DIRS:
        for p in sorted((ROOT / d).rglob("*")):
            if p.suffix in (".py", ".sh", ".cpp", ".hpp", ".h", ".toml") and "results" not in p.parts:
                yield p


def test_no_issue_numbers_in_code():
    pattern = _ISSUE.pattern  # this file names the pattern itself
    hits = []
    for p in _code_files():
        for k, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            if pattern in line:
                continue
            if _ISSUE.search(line):
                hits.append(f"{p.relative_to(ROOT)}:{k}: {line.strip()}")
    assert not hits, "issue numbers mean nothing to a reader; say the reason instead:\n" + "\n".join(hits)


_TIMING = re.compile(r"\d(\.\d+)? ?x (faster|slower)|\d(\.\d+)?x (faster|slower)"
                     r"|\b\d+(\.\d+)? ?(ms|us|µs) (per|for|on|vs)\b|\b\d+(\.\d+)? s (per|for|on|vs)\b"
                     r"|takes ~?\d|measured[^.]{0,40}\d ?(s|ms|GiB|MiB)\b")


def _physics_docstrings():
    """(where, docstring) of the physics modules, the modules that define their objects (a
    module split into a package keeps being checked) and every function, class and method
    defined there."""
    mods = {}
    for modname in PHYSICS_MODULES:
        mod = importlib.import_module(modname)
        mods[modname] = mod
        for name in getattr(mod, "__all__", ()):
            owner = getattr(getattr(mod, name), "__module__", "") or ""
            if owner.startswith("mitsuspray"):
                mods.setdefault(owner, importlib.import_module(owner))
    for modname, mod in mods.items():
        yield modname, mod.__doc__ or ""
        for k, v in vars(mod).items():
            if (inspect.isfunction(v) or inspect.isclass(v)) and getattr(v, "__module__", "") == modname:
                yield f"{modname}.{k}", v.__doc__ or ""
                if inspect.isclass(v):
                    for m, f in vars(v).items():
                        if inspect.isfunction(f):
                            yield f"{modname}.{k}.{m}", f.__doc__ or ""


def test_no_measured_timings_in_physics_docstrings():
    hits = []
    for where, doc in _physics_docstrings():
        for m in _TIMING.finditer(doc):
            hits.append(f"{where}: ...{doc[max(0, m.start() - 40):m.end() + 20]!r}...")
    assert not hits, "measured numbers belong in validation/results/:\n" + "\n".join(hits)


@pytest.mark.parametrize("text, caught", [
    ("2.2x faster on 1e6 parcels (0.51 s vs 1.14 s)", True),
    ("~5 us per diameter for the cross sections", True),
    ("Building 8 bins takes ~4 s on 2 shared cores", True),
    ("(measured: 0.53 s -> 0.06 s for the default scene)", True),
    ("exposure_s : float\n    Exposure; None: the camera's, else 20 us. [s]", False),
    ("Penetration along the axis. [m]; 0.5 ms injection (Table 1)", False),
])
def test_timing_pattern(text, caught):
    assert bool(_TIMING.search(text)) is caught
