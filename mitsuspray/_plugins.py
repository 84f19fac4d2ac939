"""Plugin files: Python files outside the package that register models or readers.

``MITSUSPRAY_PLUGINS`` names them (paths separated by ``os.pathsep``, ``:`` on Linux); each is
imported once per process, by :func:`load_plugins`, which the registries call when they are
imported (so worker processes of a batch load them too). A file registers what it adds, e.g.
``mitsuspray.models.register(ModelSpec(...))``. A missing file or one that fails to import is
a :class:`PluginError` naming it.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from pathlib import Path

__all__ = ["ENV_VAR", "PluginError", "load_plugin_file", "load_plugins"]

#: The environment variable listing plugin files.
ENV_VAR = "MITSUSPRAY_PLUGINS"
_LOADED: dict[str, object] = {}
_LOADING: set[str] = set()


class PluginError(ImportError):
    """A plugin file that cannot be loaded (names the file)."""


def load_plugin_file(path):
    """Import the Python file ``path`` once per process; returns its module.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.py`` file.

    Returns
    -------
    types.ModuleType
        The module (the same object on a second call with the same file).

    Raises
    ------
    PluginError
        The file does not exist, is not a ``.py`` file, or raised while it was imported.
    """
    p = Path(path).expanduser()
    if not p.is_file() or p.suffix != ".py":
        raise PluginError(f"plugin {p}: not a Python (.py) file")
    key = str(p.resolve())
    if key in _LOADED or key in _LOADING:
        return _LOADED.get(key)
    name = f"mitsuspray_plugin_{p.stem}_{hashlib.sha1(key.encode()).hexdigest()[:8]}"
    spec = importlib.util.spec_from_file_location(name, p)
    module = importlib.util.module_from_spec(spec)
    _LOADING.add(key)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        sys.modules.pop(name, None)
        raise PluginError(f"plugin {p}: {type(exc).__name__}: {exc}") from exc
    finally:
        _LOADING.discard(key)
    _LOADED[key] = module
    return module


def load_plugins(value: str | None = None) -> list:
    """Load every file named in ``MITSUSPRAY_PLUGINS`` (or ``value``); returns their modules."""
    value = os.environ.get(ENV_VAR, "") if value is None else value
    return [load_plugin_file(part) for part in value.split(os.pathsep) if part.strip()]
