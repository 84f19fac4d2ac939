"""The one lazy-import mechanism: heavy optional dependencies load on first use.

Why (the reason, stated once for the package): ``import mitsuspray`` -- and the CLI's
``--help``, the scene checks and the snapshot readers -- must stay fast and must not need
scipy, numba, matplotlib, pyarrow, dask/distributed, tqdm, scikit-image or the image-file
libraries (imageio, tifffile, Pillow, OpenEXR); and Mitsuba / Dr.Jit may be imported only
after :func:`mitsuspray._llvm.configure` has chosen a libLLVM they can use. So no module of
the package imports inside a function (ruff's PLC0415 is on for the package, and
tests/test_architecture.py checks it); a module that needs such a dependency names it once,
at its top::

    ndimage = _lazy.load("scipy.ndimage")   # imported at the first ndimage.<name>
    plt = _lazy.pyplot()                    # matplotlib.pyplot, on the Agg backend
    from mitsuspray._llvm import drjit as dr  # load("drjit", before=configure)

``from scipy.ndimage import gaussian_filter`` in a function becomes ``ndimage.gaussian_filter``
at the call. ``before`` (a callable run once ahead of the first real import) is how Dr.Jit and
Mitsuba wait for :func:`mitsuspray._llvm.configure`; :func:`mitsuspray._llvm.import_mitsuba`
also sets the variant. Each attribute access looks the module up in :data:`sys.modules`
(importing it the first time), as an ``import`` statement would: ``sys.modules[name] = None``
makes the next use raise ImportError, and the ImportError of a missing dependency comes at
that first use (a caller that turns every exception of a library call into its own error takes
the attribute before its ``try``). Mitsuspray's own modules and the standard library are
imported at the top, not through this -- except a module that is itself code for a heavy
dependency (``engine._field_kernels``, numba kernels compiled at its import), loaded as that
dependency would be.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import Callable

__all__ = ["load", "pyplot", "resolve"]


class _LazyModule(types.ModuleType):
    """A stand-in that imports the named module at its first attribute access."""

    def __init__(self, name: str, before: Callable[[], object] | None = None):
        super().__init__(name)
        self.__dict__["_lazy_name"] = name
        self.__dict__["_lazy_before"] = before

    def _load(self) -> types.ModuleType:
        d = self.__dict__
        mod = sys.modules.get(d["_lazy_name"])
        # a module another thread is still importing sits in sys.modules half-initialised: let
        # importlib wait for it, as an import statement does
        initializing = mod is not None and getattr(getattr(mod, "__spec__", None), "_initializing", False)
        if mod is None or initializing or d["_lazy_before"] is not None:
            before = d["_lazy_before"]
            if before is not None:  # once, before the first real import
                before()
                d["_lazy_before"] = None
            # as an import statement: a module already in sys.modules is taken from there, and
            # sys.modules[name] = None raises ImportError
            mod = importlib.import_module(d["_lazy_name"])
        return mod

    def __getattr__(self, attr):
        return getattr(self._load(), attr)

    def __dir__(self):
        return dir(self._load())

    def __repr__(self) -> str:
        state = "loaded" if sys.modules.get(self.__dict__["_lazy_name"]) is not None else "not loaded yet"
        return f"<lazy module {self.__dict__['_lazy_name']!r} ({state})>"


def load(name: str, before: Callable[[], object] | None = None) -> types.ModuleType:
    """A module object for ``name`` that imports it at the first attribute access.

    Parameters
    ----------
    name : str
        Dotted module name (``"scipy.ndimage"``, ``"numba"``, ``"pyarrow.parquet"``).
    before : callable, optional
        Called once with no argument just before the first real import (and before the first
        attribute access even when the module is already imported), e.g.
        :func:`mitsuspray._llvm.configure` ahead of Dr.Jit. Its exceptions propagate, and it
        runs again at the next access if it raised.

    Returns
    -------
    types.ModuleType
        The stand-in; ``load(name).f`` is ``importlib.import_module(name).f``. An
        ``ImportError`` comes at that first use, from the import itself.
    """
    return _LazyModule(name, before)


def resolve(module: types.ModuleType) -> types.ModuleType:
    """The real module behind a stand-in of :func:`load` (imported now); any other module as is."""
    if isinstance(module, _LazyModule):
        return module._load()
    return module


def _agg_backend() -> None:
    importlib.import_module("matplotlib").use("Agg")


_PYPLOT = _LazyModule("matplotlib.pyplot", _agg_backend)


def pyplot() -> types.ModuleType:
    """matplotlib's ``pyplot`` on the non-interactive Agg backend (figures go to files only).

    A stand-in of :func:`load`: matplotlib is imported, and the backend set to Agg, at the first
    ``plt.<name>``, so ``plt = _lazy.pyplot()`` may stand at the top of a module.
    """
    return _PYPLOT
