"""The model registry: every image model (and every no-image number) declared once.

A model is a :class:`ModelSpec`: its name, the function that runs it on one snapshot, the
kind of its output (absolute radiance, a relative image, or no image), the image analysis its
image goes through, the default model sets it belongs to, whether it is the reference the
others are compared with, how reports show it (label, colour, marker, line, description), and
the optional hooks through which it adds its own outputs (files per snapshot, result metadata,
a table and section of the validation report, findings, its share of the large droplets'
signal). :mod:`mitsuspray.pipeline`, :mod:`mitsuspray.report`, :mod:`mitsuspray.compare`,
:mod:`mitsuspray.batch` and :mod:`mitsuspray.cli` iterate this registry and name no model, so
adding a model is one new module that ends with :func:`register` (each built-in model is one
module of :mod:`mitsuspray.models`, imported by the package; a module elsewhere is loaded by
:func:`mitsuspray.models.load_model_file` or the ``MITSUSPRAY_PLUGINS`` environment variable).

The registry lives in each Python process. A model registered in a script is seen by
``validate`` and by a batch on in-process workers (``distributed.Client(processes=False)``);
worker processes know it when it is in ``MITSUSPRAY_PLUGINS`` (read at import in every
process) or when they import the module that registers it (e.g. the module of a batch
``task_fn``); otherwise its tasks fail with "unknown model".

The run function
----------------
``run(cloud, geometry, ctx)`` gets the :class:`~mitsuspray.parcels.ParcelCloud`, the placed
scene (:class:`~mitsuspray.scene.SceneGeometry`, its spec in ``geometry.scene``) and the
snapshot's :class:`~mitsuspray.models.context.SnapshotContext` (the pipeline's options, the
optics table and voxel grid built once for all models, and a ``shared`` dict for state that
the models of one module share). It returns

* for an image model (kind :data:`ABSOLUTE` or :data:`RELATIVE`): ``(image, spp)``, a
  (rows, cols) array on the scene's camera and the samples per pixel used (None when the model
  does not sample);
* for a model without image (kind :data:`NO_IMAGE`): a dict of result-row fields
  (``penetration_m``, ``cone_angle_deg``, ``boundary_found``, ``threshold_rule``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Callable, Iterable

from mitsuspray import _plugins

__all__ = ["ABSOLUTE", "RELATIVE", "NO_IMAGE", "KINDS", "FAMILIES", "SETS", "ModelSpec", "ModelError", "ReportTable",
           "register", "unregister", "get", "names", "specs", "reference", "is_registered"]

#: Image in absolute radiance (W m^-2 sr^-1 per unit sheet irradiance): ``nrmse_abs`` is filled.
ABSOLUTE = "absolute"
#: Image proportional to the radiance only (compared after max-normalisation).
RELATIVE = "relative"
#: No image; the model gives its numbers directly (e.g. the raw-CFD mass penetration).
NO_IMAGE = "none"
#: The default sets a model may belong to (who runs it when no model list is given).
SETS = ("pipeline", "validate", "demo", "batch", "shortcut")
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,63}")
KINDS = (ABSOLUTE, RELATIVE, NO_IMAGE)
#: What a model is built from: the raw CFD numbers, a cheap image model, or a Mitsuba render
#: (``render`` models make the pipeline import Mitsuba before timing, and batch limit threads).
FAMILIES = ("cfd", "shortcut", "render")


class ModelError(ValueError):
    """A model that cannot be registered, or a name that is not registered."""


@dataclass(frozen=True)
class ReportTable:
    """A table a model adds to the validation report (e.g. DBI's liquid lengths).

    Attributes
    ----------
    file : the CSV's name in the report folder (``dbi.csv``).
    rows : ``rows(study) -> list[dict]`` for one snapshot; ``study`` is a
        :class:`mitsuspray.report.SnapshotStudy` (the cloud, the placed scene, the snapshot's
        result, the reference row, the analysis rule, the pipeline options).
    section : ``section(rows, files, notes) -> list[str]``: the report's Markdown lines from
        every snapshot's rows (``files``: the report's files by key; ``notes``: what
        ``validate`` said about the run, e.g. which back-light it used).
    figure : a per-snapshot file (in the snapshot folder) copied next to the report from the
        image time, or None.
    optional : a study ``validate`` runs only when asked (``sensitivity_study``).
    """

    file: str
    rows: Callable
    section: Callable | None = None
    figure: str | None = None
    optional: bool = False


@dataclass(frozen=True)
class ModelSpec:
    """One model, as every part of mitsuspray sees it.

    Attributes
    ----------
    name : the model's name in ``--models``, result rows and file names.
    run : ``run(cloud, geometry, ctx)`` (see the module docstring).
    kind : :data:`ABSOLUTE`, :data:`RELATIVE` or :data:`NO_IMAGE`.
    family : ``"cfd"``, ``"shortcut"`` or ``"render"`` (see :data:`FAMILIES`).
    analysis : the image analysis its image goes through (a key of
        :data:`mitsuspray.pipeline.ANALYSES`; ``"mie"``: threshold, boundary, penetration and cone
        angle of a scattered-light image). Images are compared with the reference only when both
        use the same analysis; None for :data:`NO_IMAGE`.
    sets : the default model lists the model is in: ``"pipeline"`` (``run_snapshot``'s
        default), ``"validate"``, ``"batch"``, ``"demo"``, ``"shortcut"`` (the fast ones).
    reference : the model the others are compared with (exactly one registered model).
    label : legend label.
    color, marker, linestyle : matplotlib style of its lines and points.
    description : what it computes (the report's model table).
    parcels : which parcels contribute (the report's model table).
    headline : drawn in the README headline figure.
    order : position in result rows and reports (lower first; ties in registration order).
    marks_images : a no-image model whose penetration is drawn as a line on the figures.
    ranked : compared with the reference and ranked (False: a number of another kind, e.g. a
        liquid length, listed apart).
    outputs : ``outputs(ctx, folder, save_images) -> dict[str, Path]``: files the model writes
        in a snapshot's folder (``run_snapshot(out_dir=...)``), or None.
    metadata : ``metadata(ctx) -> dict`` merged into the snapshot result's metadata, or None.
    findings : ``findings(summary, reference) -> list[str]``: sentences of the report's
        findings about this model (``summary``: every model's means), or None.
    signal_share : ``signal_share(cloud, geometry, large, ctx) -> float``: the share of the
        model's signal the large droplets (``large``, a bool per parcel) carry, or None.
    tables : :class:`ReportTable` s the model adds to the validation report.
    validate_scene : ``validate_scene(scene) -> (scene, note) | None``: the scene ``validate``
        runs this model on when it needs another one than the side-scatter scene (DBI without
        ``[backlight]``), with a sentence for the report; None: the scene as given. May raise
        :class:`mitsuspray.scene.SceneError` (``validate`` then skips the model and says why).
    """

    name: str
    run: Callable
    kind: str
    family: str
    label: str
    description: str
    analysis: str | None = "mie"
    sets: frozenset = frozenset()
    reference: bool = False
    color: str | None = None
    marker: str = ""
    linestyle: str = "-"
    parcels: str = "all"
    headline: bool = True
    order: float = 1000.0
    marks_images: bool = False
    ranked: bool = True
    outputs: Callable | None = None
    metadata: Callable | None = None
    findings: Callable | None = None
    signal_share: Callable | None = None
    tables: tuple = ()
    validate_scene: Callable | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.fullmatch(self.name):
            raise ModelError(f"model name {self.name!r}: 1-64 letters, digits or _ . + - (not first: "
                             "'.', '+', '-'); it names files and CSV rows")
        if not callable(self.run):
            raise ModelError(f"model {self.name!r}: run must be callable, got {type(self.run).__name__}")
        if self.kind not in KINDS:
            raise ModelError(f"model {self.name!r}: kind must be one of {KINDS}, got {self.kind!r}")
        if self.family not in FAMILIES:
            raise ModelError(f"model {self.name!r}: family must be one of {FAMILIES}, got {self.family!r}")
        if (self.kind == NO_IMAGE) != (self.analysis is None):
            raise ModelError(f"model {self.name!r}: a model has an image analysis exactly when it "
                             f"has an image (kind {self.kind!r}, analysis {self.analysis!r})")
        if isinstance(self.sets, str) or not all(isinstance(x, str) for x in self.sets):
            raise ModelError(f"model {self.name!r}: sets must be a set of set names, got {self.sets!r}")
        unknown = sorted(set(self.sets) - set(SETS))
        if unknown:
            raise ModelError(f"model {self.name!r}: unknown default set(s) {unknown}; choose from {', '.join(SETS)}")
        object.__setattr__(self, "sets", frozenset(self.sets))
        object.__setattr__(self, "tables", tuple(self.tables))
        for hook in ("outputs", "metadata", "findings", "signal_share", "validate_scene"):
            if getattr(self, hook) is not None and not callable(getattr(self, hook)):
                raise ModelError(f"model {self.name!r}: {hook} must be callable or None")
        if any(not isinstance(t, ReportTable) for t in self.tables):
            raise ModelError(f"model {self.name!r}: tables must be ReportTable objects")

    @property
    def has_image(self) -> bool:
        return self.kind != NO_IMAGE

    @property
    def uses_mitsuba(self) -> bool:
        return self.family == "render"

    @property
    def style(self) -> dict:
        """matplotlib keyword arguments of its line (color, ls, marker, label)."""
        return {"color": self.color, "ls": self.linestyle, "marker": self.marker, "label": self.label}


_REGISTRY: dict[str, ModelSpec] = {}


def register(spec: ModelSpec, *, replace: bool = False) -> ModelSpec:
    """Add ``spec`` to the registry (at its ``order``; among equal orders, last); returns it.

    Raises :class:`ModelError` when the name is taken (unless ``replace``) or when a second
    model claims to be the reference.
    """
    if not isinstance(spec, ModelSpec):
        raise ModelError(f"register: a ModelSpec is needed, got {type(spec).__name__}")
    if spec.name in _REGISTRY and not replace:
        raise ModelError(f"model {spec.name!r} is already registered")
    if spec.name in _REGISTRY and _REGISTRY[spec.name].reference and not spec.reference:
        raise ModelError(f"model {spec.name!r}: it is the reference every other model is compared with; "
                         "a replacement must be the reference too (reference=True)")
    if spec.reference:
        other = [s.name for s in _REGISTRY.values() if s.reference and s.name != spec.name]
        if other:
            raise ModelError(f"model {spec.name!r}: {other[0]!r} is already the reference")
    _REGISTRY[spec.name] = spec
    order = sorted(_REGISTRY.values(), key=lambda x: x.order)  # stable: ties keep registration order
    _REGISTRY.clear()
    _REGISTRY.update((x.name, x) for x in order)
    return spec


def unregister(name: str) -> ModelSpec:
    """Remove a model (e.g. one a test registered); returns its spec."""
    try:
        return _REGISTRY.pop(name)
    except KeyError:
        raise ModelError(f"model {name!r} is not registered") from None


def _registry() -> dict[str, ModelSpec]:
    """The registry, after the ``MITSUSPRAY_PLUGINS`` files (once per process; a bad file is a
    :class:`mitsuspray._plugins.PluginError` naming it)."""
    _plugins.load_plugins()
    return _REGISTRY


def is_registered(name: str) -> bool:
    return name in _registry()


def get(name: str) -> ModelSpec:
    """The spec of ``name``; :class:`ModelError` naming the known models otherwise."""
    _registry()
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ModelError(f"unknown model {name!r}; choose from {', '.join(_REGISTRY)}") from None


def specs(default_set: str | None = None) -> tuple[ModelSpec, ...]:
    """All registered models in registration order, or those in ``default_set``."""
    return tuple(s for s in _registry().values() if default_set is None or default_set in s.sets)


def names(default_set: str | None = None, *, kind: str | Iterable[str] | None = None,
          family: str | None = None) -> tuple[str, ...]:
    """Model names in registration order, filtered by default set, kind(s) and family."""
    kinds = None if kind is None else ({kind} if isinstance(kind, str) else set(kind))
    return tuple(s.name for s in specs(default_set)
                 if (kinds is None or s.kind in kinds) and (family is None or s.family == family))


def reference() -> str:
    """The name of the reference model (the converged render)."""
    for s in _registry().values():
        if s.reference:
            return s.name
    raise ModelError("no registered model is the reference")
