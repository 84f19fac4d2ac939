"""The one lazy-import mechanism: heavy optional dependencies load on first use.

Why: ``import mitsuspray`` (and the CLI's ``--help``, scene checks, the readers) must stay fast
and must not need scipy, numba, matplotlib, pyarrow, dask or the image libraries, and Mitsuba
/ Dr.Jit may only be imported after :mod:`mitsuspray._llvm` has chosen libLLVM. A module
names such a dependency once, at its top::

    ndimage = _lazy.load("scipy.ndimage")      # imported at the first ndimage.<name>

and :func:`pyplot` gives matplotlib's pyplot on the Agg backend. Mitsuba and Dr.Jit come from
:func:`mitsuspray._llvm.import_mitsuba`. No other module imports inside a function (ruff's
PLC0415 is on for the package).
"""

from __future__ import annotations

import importlib
import types

__all__ = ["load", "pyplot"]


class _LazyModule(types.ModuleType):
    """A stand-in that imports the named module at its first attribute access."""

    def __init__(self, name: str):
        super().__init__(name)
        self.__dict__["_lazy_name"] = name
        self.__dict__["_lazy_module"] = None

    def _load(self):
        mod = self.__dict__["_lazy_module"]
        if mod is None:
            mod = importlib.import_module(self.__dict__["_lazy_name"])
            self.__dict__["_lazy_module"] = mod
        return mod

    def __getattr__(self, attr):
        return getattr(self._load(), attr)

    def __dir__(self):
        return dir(self._load())

    def __repr__(self) -> str:
        state = "loaded" if self.__dict__["_lazy_module"] is not None else "not loaded yet"
        return f"<lazy module {self.__dict__['_lazy_name']!r} ({state})>"


def load(name: str) -> types.ModuleType:
    """A module object for ``name`` that imports it at the first attribute access.

    Parameters
    ----------
    name : str
        Dotted module name (``"scipy.ndimage"``, ``"numba"``).

    Returns
    -------
    types.ModuleType
        The stand-in; ``load(name).f`` is ``importlib.import_module(name).f``. An
        ``ImportError`` comes at that first use, from the import itself.
    """
    return _LazyModule(name)


def pyplot():
    """matplotlib's ``pyplot`` on the non-interactive Agg backend (figures go to files only)."""
    matplotlib = importlib.import_module("matplotlib")
    matplotlib.use("Agg")
    return importlib.import_module("matplotlib.pyplot")
