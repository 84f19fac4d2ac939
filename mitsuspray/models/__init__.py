"""The image models, each one module that registers itself (:mod:`mitsuspray.models.registry`).

Importing this package imports every module of it, and each model module ends with
:func:`register` of its :class:`ModelSpec` (the registry sorts them by ``order``):

=================== ================================================================
:mod:`.raw`         ``raw_mass99`` (raw-CFD 99 %-mass penetration), ``raw`` (mass image)
:mod:`.eq12`        ``eq12`` (the paper's eq. 12), ``eq12_n`` (incoherent count scaling)
:mod:`.incoherent`  ``incoherent`` (single scattering, absolute)
:mod:`.diffusion`   ``incoherent_fwd`` (forward lobe in the beam), ``incoherent_ms`` (+ P1)
:mod:`.render`      ``render`` (the reference), ``render_ss``, ``render_quick``,
                    ``render_unbiased``
:mod:`.dbi`         ``dbi`` (DBI liquid length), ``raw_plv`` (raw-CFD PLV liquid length)
=================== ================================================================

To add a model, write a module that registers a :class:`ModelSpec` and either put it in this
package, load it with :func:`load_model_file`, or name it in the ``MITSUSPRAY_PLUGINS``
environment variable; pipeline, validate, batch, compare, the report and the CLI then know it::

    from mitsuspray import models

    models.register(models.ModelSpec("raw_blur", run, models.RELATIVE, "shortcut",
                                     "raw, blurred", "the raw image blurred by 1.5 px",
                                     sets={"validate"}, color="tab:olive", marker="x"))
"""

from __future__ import annotations

import importlib
import pkgutil

from mitsuspray._plugins import load_plugin_file
from mitsuspray.models.context import SnapshotContext
from mitsuspray.models.registry import (ABSOLUTE, FAMILIES, KINDS, NO_IMAGE, RELATIVE, ModelError, ModelSpec,
                                        ReportTable, get, is_registered, names, reference, register, specs,
                                        unregister)

#: Modules of this package that hold no model (the machinery and what models share).
_NOT_MODELS = frozenset({"registry", "context", "sets", "projection", "neighbours"})
#: The model modules of this package, imported (and so registered) here.
BUILTIN_MODULES = tuple(m.name for m in pkgutil.iter_modules(__path__)
                        if m.name not in _NOT_MODELS and not m.name.startswith("_"))
for _name in BUILTIN_MODULES:
    importlib.import_module(f"{__name__}.{_name}")
del _name

from mitsuspray.models.render import REMOVED_MODELS, SS_OVERRIDES  # noqa: E402  (after the models registered)


def load_model_file(path):
    """Import a model module from a file (it registers its models); returns the module.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.py`` file that ends by calling :func:`register`.

    Raises
    ------
    mitsuspray._plugins.PluginError
        The file is missing or not Python, or importing it failed (one line naming the file).
    """
    return load_plugin_file(path)


__all__ = ["ABSOLUTE", "RELATIVE", "NO_IMAGE", "KINDS", "FAMILIES", "ModelSpec", "ModelError", "ReportTable",
           "SnapshotContext", "register", "unregister", "get", "names", "specs", "reference", "is_registered",
           "SS_OVERRIDES", "REMOVED_MODELS", "BUILTIN_MODULES", "load_model_file"]
