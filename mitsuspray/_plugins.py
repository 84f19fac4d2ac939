"""Plugin files: Python files that register readers (or models) when they are imported.

The environment variable ``MITSUSPRAY_PLUGINS`` lists plugin files, separated by
``os.pathsep`` (``:`` on Linux and macOS, ``;`` on Windows)::

    MITSUSPRAY_PLUGINS=/path/spr_reader.py:/path/my_model.py mitsuspray info run.spr

:func:`load_plugins` imports each listed file once per process; the registries call it
before they are first consulted (so a batch worker, which inherits the environment, loads
the same files). :func:`load_plugin_file` imports one file directly. A file that is
missing, is not a ``.py`` file or raises while it is imported is a :class:`PluginError`: one
line naming the file. A file is executed at most once: a failed one raises the same error
each time it is asked for again.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import sys
import threading
from pathlib import Path
from types import ModuleType

__all__ = ["ENV_VAR", "PluginError", "plugin_paths", "load_plugin_file", "load_plugins"]

#: The environment variable listing plugin files (``os.pathsep``-separated).
ENV_VAR = "MITSUSPRAY_PLUGINS"

_lock = threading.RLock()
#: Resolved path -> the module it gave, or the error it raised.
_loaded: dict[str, ModuleType | PluginError] = {}


class PluginError(ValueError):
    """A plugin file that cannot be loaded (one line naming the file and what went wrong)."""


def plugin_paths(value: str | None = None) -> list[Path]:
    """The files named by ``value`` (default: the environment variable :data:`ENV_VAR`),
    in order; empty entries are skipped."""
    if value is None:
        value = os.environ.get(ENV_VAR, "")
    return [Path(part).expanduser() for part in value.split(os.pathsep) if part.strip()]


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _module_name(path: Path) -> str:
    stem = re.sub(r"\W", "_", path.stem) or "plugin"
    return f"mitsuspray_plugin_{stem}_{hashlib.sha1(str(path).encode()).hexdigest()[:8]}"


def load_plugin_file(path: str | os.PathLike, origin: str = "plugin file") -> ModuleType:
    """Import the Python file ``path`` (once per process) and return its module.

    Whatever it registers when imported (``register_reader(...)``, a model spec) is
    available afterwards. Raises :class:`PluginError` naming the file when it is missing,
    is not a ``.py`` file or raises while it is imported.
    """
    if not isinstance(path, (str, os.PathLike)) or not str(path).strip():
        raise PluginError(f"{origin} {path!r}: not a file name")
    raw = Path(path).expanduser()
    key = str(raw.resolve())
    with _lock:
        done = _loaded.get(key)
        if isinstance(done, PluginError):
            raise done
        if done is not None:  # imported, or being imported (a file that asks the registry)
            return done
        try:
            return _import(raw, key, origin)
        except PluginError as exc:
            _loaded[key] = exc
            raise


def _import(raw: Path, key: str, origin: str) -> ModuleType:
    path = Path(key)
    if path.is_dir():
        raise PluginError(f"{origin} {raw}: is a folder, not a Python file")
    if not path.is_file():
        raise PluginError(f"{origin} {raw}: no such file")
    if path.suffix != ".py":
        raise PluginError(f"{origin} {raw}: not a Python (.py) file")
    name = _module_name(path)
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise PluginError(f"{origin} {raw}: cannot be imported")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses and pickle look a module up by name
    _loaded[key] = module
    try:
        spec.loader.exec_module(module)
    except (Exception, SystemExit) as exc:  # any error of a user's file (even sys.exit): one line naming it
        del sys.modules[name]
        raise PluginError(f"{origin} {raw}: {type(exc).__name__}: {_one_line(exc)}") from exc
    return module


#: The ``MITSUSPRAY_PLUGINS`` value whose files all loaded, and their modules: the registries
#: call :func:`load_plugins` on every look-up, which then costs one comparison.
_done: tuple[str, list[ModuleType]] | None = None


def load_plugins() -> list[ModuleType]:
    """Import every file listed in ``MITSUSPRAY_PLUGINS`` that is not imported yet (cheap
    when all are); return their modules, in the listed order."""
    global _done
    value = os.environ.get(ENV_VAR, "")
    done = _done
    if done is not None and done[0] == value:
        return list(done[1])
    modules = [load_plugin_file(p, origin=f"{ENV_VAR} file") for p in plugin_paths(value)]
    _done = (value, modules)
    return list(modules)
