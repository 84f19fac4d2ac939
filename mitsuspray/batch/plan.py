"""Planning a batch: tasks (case, time, models, sweep point), their output paths and the
fingerprints that decide whether a finished task is still valid."""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import inspect
import itertools
import json
import logging
import math
import numbers
import os
import re
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from mitsuspray import _files
from mitsuspray import analysis as _analysis
from mitsuspray import models as _models
from mitsuspray import pipeline as _pipeline
from mitsuspray._checks import MAX_SPP, check_count, check_seed
from mitsuspray._version import __version__
from mitsuspray.io import input_files, read_case
from mitsuspray.io.times import nearest_time_index
from mitsuspray.models.eq12 import Eq12Params
from mitsuspray.optics import cache as _cache
from mitsuspray.scene import with_overrides

__all__ = ["DEFAULT_TASK_FN", "LEADING_COLUMNS", "TRAILING_COLUMNS", "BatchError", "BatchTask",
           "RunConfig", "atomic_write_text", "atomic_write_json", "safe_name", "param_label", "input_fingerprint",
           "fn_name", "resolve_ref", "replace_field", "scene_for", "default_open_case", "plan_tasks",
           "pipeline_options", "check_pipeline_value", "check_pipeline_options"]

log = logging.getLogger(__name__)

#: The per-snapshot function used unless another is given.
DEFAULT_TASK_FN = "mitsuspray.pipeline:run_snapshot"
#: Leading columns of the results table, in this order (validate's results.csv, plus case).
LEADING_COLUMNS = ("case", "time_s", "model", "penetration_m", "cone_angle_deg", "seconds")
#: Trailing columns written by the batch.
TRAILING_COLUMNS = ("image", "error")

_SAFE = re.compile(r"[^A-Za-z0-9._+=-]+")


class BatchError(ValueError):
    """A batch that cannot be planned (bad case list, model name, sweep parameter...)."""


# ====================================================================== atomic files
def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` under a temporary name, fsync, then rename it into place."""
    _files.atomic_write_text(path, text, fsync=True)


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented standard JSON (NaN and infinities as ``null``) to ``path``
    atomically (see :func:`atomic_write_text`)."""
    atomic_write_text(path, _files.strict_json_text(obj, indent=1) + "\n")


# ====================================================================== tasks
@dataclasses.dataclass(frozen=True)
class BatchTask:
    """One unit of work: one model (or model group) on one snapshot at one sweep point.

    Attributes
    ----------
    case : label of the case (unique in the batch; the ``case`` column)
    case_path : absolute path of the case (or snapshot file)
    time_s : snapshot time, s (None: the single snapshot of a file)
    models : model names passed to the task function
    params : sweep point, tuple of (name, value); ``scene.<field path>`` entries changed the
        scene, the others are keyword arguments of the task function
    key : relative path stem of the task's outputs, e.g. ``spray/t0.001/eq12``
    fingerprint : hash of everything that determines the outputs
    """

    case: str
    case_path: str
    time_s: float | None
    models: tuple[str, ...]
    params: tuple[tuple[str, Any], ...] = ()
    key: str = ""
    fingerprint: str = ""

    @property
    def label(self) -> str:
        t = "-" if self.time_s is None else f"{self.time_s:g} s"
        extra = "".join(f" {k}={v}" for k, v in self.params)
        return f"{self.case} @ {t}: {'+'.join(self.models)}{extra}"


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """What every worker needs besides its task (sent with each task; small)."""

    out_dir: str
    scene: Any
    task_fn: Any  # callable or "module:attr"
    use_cache: bool
    cache_root: str | None
    render_threads: int | None
    open_case: Any  # callable or "module:attr"


def _time_label(time_s: float | None) -> str:
    return "snapshot" if time_s is None else f"t{time_s:.9g}"


def safe_name(text: str) -> str:
    """``text`` with every run of characters unsafe in a file name replaced by ``_``."""
    out = _SAFE.sub("_", str(text)).strip("._")
    return out or "_"


def param_label(params: Sequence[tuple[str, Any]]) -> str:
    """A file-name-safe label of a sweep point, e.g. ``thickness_mm=0.5`` (last part of each name)."""
    parts = []
    for name, value in params:
        short = name.split(".")[-1]
        v = f"{value:.6g}" if isinstance(value, float) else str(value)
        parts.append(f"{short}={v}")
    return safe_name(",".join(parts))[:120]


def _canonical_hash(obj: Any) -> str:
    try:
        text = json.dumps(_cache.canonical_value(obj, "fingerprint"), sort_keys=True)
    except _cache.CacheKeyError:
        text = repr(obj)
    return hashlib.sha256(text.encode()).hexdigest()


def input_fingerprint(path: str | os.PathLike, time_s: float | None) -> str:
    """Hash of the (relative path, content) of every file a snapshot may be read from.

    The files are those the path's reader declares (:func:`mitsuspray.io.input_files`): a
    file, plus the folder it sits in for index files (``.series``, ``.case``) that name
    others; an OpenFOAM case: the files of the time directory of ``time_s`` and of
    ``constant/`` (so a new time or a growing solver log keeps finished tasks); any other
    folder: every file below it.
    """
    base, files = input_files(path, time_s)
    h = hashlib.sha256()
    for q in files:
        h.update(f"{q.relative_to(base)}\0{_content_digest(q)}\n".encode())
    return h.hexdigest()


def _content_digest(path: Path) -> str:
    """SHA-256 of a file's bytes (read in 1 MiB blocks). Not its size and mtime: ``cp -p``,
    ``rsync -a`` and ``tar x`` keep both while changing the content."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def fn_name(fn: Any) -> str:
    """A stable name of a function (``module:qualname``, partials with their arguments) for
    fingerprints: the same for every process."""
    if isinstance(fn, str):
        return fn
    if hasattr(fn, "func") and hasattr(fn, "keywords"):  # functools.partial: stable, no address
        return f"{fn_name(fn.func)}{tuple(map(repr, fn.args))}{sorted(fn.keywords.items())!r}"
    return f"{getattr(fn, '__module__', '?')}:{getattr(fn, '__qualname__', repr(fn))}"


def resolve_ref(ref: Any) -> Callable:
    """A callable, or the object named by a ``"module:attr"`` string."""
    if callable(ref):
        return ref
    module, _, attr = str(ref).partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def replace_field(obj: Any, path: str, value: Any) -> Any:
    """A copy of the (frozen) dataclass tree ``obj`` with the field at dotted ``path`` set.

    ``replace_field(scene, "sheet.thickness_m", 1e-3)``; raises :class:`BatchError` naming
    the path and the fields that exist when it is wrong. The dataclasses' own validation
    (``__post_init__``) runs on the copies.
    """
    head, _, rest = path.partition(".")
    if not (dataclasses.is_dataclass(obj) and not isinstance(obj, type)):
        raise BatchError(f"sweep parameter {path!r}: {type(obj).__name__} has no fields to set")
    names = [f.name for f in dataclasses.fields(obj)]
    if head not in names:
        raise BatchError(f"sweep parameter {path!r}: {type(obj).__name__} has no field {head!r} "
                         f"(fields: {', '.join(names)})")
    new = replace_field(getattr(obj, head), rest, value) if rest else value
    try:
        return dataclasses.replace(obj, **{head: new})
    except (TypeError, ValueError) as exc:
        raise BatchError(f"sweep parameter {path!r} = {value!r}: {exc}") from exc


def _sweep_points(sweep: Mapping[str, Sequence[Any]] | None) -> list[tuple[tuple[str, Any], ...]]:
    if not sweep:
        return [()]
    names = list(sweep)
    values = []
    for name in names:
        vals = sweep[name]
        if isinstance(vals, (str, bytes)) or not isinstance(vals, Iterable):
            vals = [vals]
        vals = list(vals)
        if not vals:
            raise BatchError(f"sweep parameter {name!r} has no values")
        values.append(vals)
    return [tuple(zip(names, combo)) for combo in itertools.product(*values)]


def scene_for(base: Any, params: Sequence[tuple[str, Any]]) -> tuple[Any, dict[str, Any]]:
    """Apply ``scene.*`` sweep entries to the scene; return (scene, other keyword params).

    For a :class:`mitsuspray.scene.SceneSpec` the names are the scene file's dotted keys in
    the file's units (``scene.sheet.thickness_mm``), validated like the file
    (:func:`mitsuspray.scene.with_overrides`); for other dataclass trees they are field
    paths (:func:`replace_field`).
    """
    overrides = {name[len("scene."):]: value for name, value in params if name.startswith("scene.")}
    kwargs = {name: value for name, value in params if not name.startswith("scene.")}
    scene = base
    if overrides:
        if base is None:
            raise BatchError(f"sweep parameter(s) {', '.join('scene.' + k for k in overrides)}: "
                             "there is no scene to change")
        if isinstance(getattr(base, "raw", None), dict) and hasattr(base, "camera"):
            try:
                scene = with_overrides(base, overrides)
            except ValueError as exc:
                raise BatchError(f"sweep {overrides}: {exc}") from exc
        else:
            for path, value in overrides.items():
                scene = replace_field(scene, path, value)
    return scene, kwargs


def pipeline_options() -> frozenset[str]:
    """The keyword options of :func:`mitsuspray.pipeline.run_snapshot` a sweep may set (the
    snapshot, scene, models and output folder are the batch's own)."""
    return frozenset(inspect.signature(_pipeline.run_snapshot).parameters) - {"cloud", "scene", "models",
                                                                              "out_dir"}


def _real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _count(name: str):
    def check(value: Any) -> str | None:
        if not _real(value):
            return f"{name} must be an integer >= 1, got {value!r}"
        try:
            check_count(value, name, maximum=MAX_SPP)
        except ValueError as exc:
            return str(exc)
        return None
    return check


def _seed(value: Any) -> str | None:
    if not _real(value):
        return f"seed must be an integer in [0, 2**32), got {value!r}"
    try:
        check_seed(value, "seed")
    except ValueError as exc:
        return str(exc)
    return None


def _threshold(value: Any) -> str | None:
    if not (isinstance(value, str) or _real(value)):
        return f"threshold must be a rule name or an absolute intensity > 0, got {value!r}"
    try:
        _analysis.check_threshold(value)
    except ValueError as exc:
        return str(exc)
    return None


def _in_unit_interval(name: str):
    def check(value: Any) -> str | None:
        if not (_real(value) and 0.0 < value <= 1.0):
            return f"{name} must be in (0, 1], got {value!r}"
        return None
    return check


def _one_of(name: str, choices: tuple):
    def check(value: Any) -> str | None:
        if not (isinstance(value, str) and value in choices):
            return f"{name} must be one of {', '.join(map(repr, choices))}, got {value!r}"
        return None
    return check


def _smooth_px(value: Any) -> str | None:
    if not (_real(value) and value >= 0):
        return f"smooth_px must be a number >= 0, got {value!r}"
    return None


def _cone_distance(value: Any) -> str | None:
    if value == "half_penetration" or (_real(value) and value > 0):
        return None
    return f"cone_distance must be 'half_penetration' or a distance > 0 m, got {value!r}"


def _reference(value: Any) -> str | None:
    if value is None or (isinstance(value, str) and _models.is_registered(value)):
        return None
    return f"reference must be a model name (one of {', '.join(_models.names())}), got {value!r}"


def _save_images(value: Any) -> str | None:
    return None if isinstance(value, bool) else f"save_images must be true or false, got {value!r}"


def _eq12_params(value: Any) -> str | None:
    if value is None or isinstance(value, Eq12Params):
        return None
    return f"eq12_params must be a mitsuspray.models.eq12.Eq12Params, got {type(value).__name__} {value!r}"


#: What :func:`mitsuspray.pipeline.run_snapshot` accepts for each option, checked one value at a
#: time (threshold and fraction are checked together as well, by :func:`check_pipeline_options`).
_VALUE_CHECKS: dict[str, Callable[[Any], str | None]] = {
    "spp": _count("spp"), "quick_spp": _count("quick_spp"), "seed": _seed,
    "threshold": _threshold, "fraction": _in_unit_interval("fraction"),
    "mass_fraction": _in_unit_interval("mass_fraction"), "smooth_px": _smooth_px,
    "region": _one_of("region", ("largest", "all")), "cone_distance": _cone_distance,
    "on_error": _one_of("on_error", ("raise", "row")), "reference": _reference,
    "save_images": _save_images, "eq12_params": _eq12_params,
}


def check_pipeline_value(name: str, value: Any) -> None:
    """Refuse one sweep value of the pipeline option ``name`` that
    :func:`mitsuspray.pipeline.run_snapshot` would refuse (a :class:`BatchError` naming the
    option and the value), so that ``--sweep spp=0`` fails before any task runs, not on every
    worker. Names that are not options are refused too (``scene.<key>`` names are the scene's,
    checked by :func:`scene_for`)."""
    allowed = pipeline_options()
    if name not in allowed:
        raise BatchError(f"sweep parameter {name!r}: not an option of the pipeline "
                         f"(choose from {', '.join(sorted(allowed))}, or scene.<key>)")
    check = _VALUE_CHECKS.get(name)
    why = check(value) if check is not None else None
    if why is not None:
        raise BatchError(f"sweep {name}={value!r}: {why}")


def check_pipeline_options(kwargs: Mapping[str, Any]) -> None:
    """Refuse, before any task runs, a sweep point whose options
    :func:`mitsuspray.pipeline.run_snapshot` does not take or would refuse (each bad task used
    to fail on a worker, a traceback in errors.log per task)."""
    allowed = pipeline_options()
    bad = sorted(set(kwargs) - allowed)
    if bad:
        raise BatchError(f"sweep parameter(s) {', '.join(map(repr, bad))}: not an option of the pipeline "
                         f"(choose from {', '.join(sorted(allowed))}, or scene.<key>)")
    for name, value in kwargs.items():
        check_pipeline_value(name, value)
    try:
        _analysis.check_threshold(kwargs.get("threshold", _analysis.DEFAULT_RULE), kwargs.get("fraction"))
    except ValueError as exc:
        raise BatchError(f"sweep point {dict(kwargs)}: {exc}") from None


def _unique_labels(paths: Sequence[Path]) -> list[str]:
    labels: list[str] = []
    seen: dict[str, int] = {}
    for p in paths:
        base = safe_name(p.stem if p.is_file() else p.name)
        n = seen.get(base, 0) + 1
        seen[base] = n
        labels.append(base if n == 1 else f"{base}-{n}")
    return labels


def _select_times(times: Sequence[float], wanted: Sequence[float] | None, case: str) -> list[float]:
    if wanted is None:
        return list(times)
    picked = []
    arr = np.asarray(times, dtype=float)
    for t in wanted:
        if len(arr) == 0:
            break
        i = nearest_time_index(arr, t)
        if i is None:
            raise BatchError(f"case {case!r}: no snapshot at t = {t:g} s "
                             f"(have {', '.join(f'{x:g}' for x in arr)})")
        picked.append(float(arr[i]))
    return picked


def default_open_case(path: str):
    """The case opener used when none is given: :func:`mitsuspray.io.read_case`."""
    return read_case(path)


def plan_tasks(
    cases: Sequence[str | os.PathLike],
    *,
    models: Sequence[str] | None = None,
    scene: Any = None,
    sweep: Mapping[str, Sequence[Any]] | None = None,
    times: Sequence[float] | None = None,
    group_models: bool = False,
    task_fn: Any = DEFAULT_TASK_FN,
    open_case: Any = None,
    check_models: bool = True,
) -> tuple[list[BatchTask], list[dict[str, Any]]]:
    """The tasks of a batch, and the rows of cases that could not be opened.

    Each case is opened on the calling machine to list its snapshot times (reading the
    parcels waits for the worker). A path that is a single snapshot file rather than a case
    is a one-time case (:func:`mitsuspray.io.read_case`). With ``group_models`` all models of a
    snapshot are one task (one read, one optics table); otherwise one task per model.

    Returns ``(tasks, case_errors)``; a case that cannot be opened is one error row
    (``case``, ``error``), the others are planned.
    """
    if models is None:
        models = _models.names("batch")
    models = tuple(m.strip() for m in models if m and m.strip())
    if not models:
        raise BatchError("no models given (choose from " + ", ".join(_models.names()) + ")")
    if check_models:
        bad = [m for m in models if not _models.is_registered(m)]
        if bad:
            raise BatchError(f"unknown model(s) {', '.join(map(repr, bad))}; "
                             f"choose from {', '.join(_models.names())}")
    if len(set(models)) != len(models):
        raise BatchError(f"model list {models} names a model twice")
    if not cases:
        raise BatchError("no cases given")
    points = _sweep_points(sweep)
    for point in points:  # fail early, on the client, on a bad scene field or value
        _, kwargs = scene_for(scene, point)
        if task_fn == DEFAULT_TASK_FN:
            check_pipeline_options(kwargs)
    opener = resolve_ref(open_case) if open_case is not None else default_open_case
    paths = [Path(c).expanduser().resolve() for c in cases]
    labels = _unique_labels(paths)
    scene_hash = _canonical_hash(scene)
    groups = [models] if group_models else [(m,) for m in models]
    tasks: list[BatchTask] = []
    errors: list[dict[str, Any]] = []
    for path, label in zip(paths, labels):
        if not path.exists():
            errors.append({"case": label, "error": f"FileNotFoundError: {path}: no such case or file"})
            continue
        try:
            case = opener(str(path))
            case_times = _select_times(list(case.times), times, label)
            if not case_times:
                raise BatchError(f"{path}: the case holds no snapshots")
        except Exception as exc:  # one bad case must not stop the batch
            errors.append({"case": label, "error": f"{type(exc).__name__}: {exc}"})
            log.warning("case %s skipped: %s", path, exc)
            continue
        inputs: dict = {}
        for t, point, group in itertools.product(case_times, points, groups):
            if t not in inputs:
                inputs[t] = input_fingerprint(path, t)
            name = "+".join(group) + (f"__{param_label(point)}" if point else "")
            key = f"{label}/{_time_label(t)}/{safe_name(name)}"
            fp = hashlib.sha256(json.dumps({
                "case_path": str(path), "time_s": None if t is None else float(t).hex(),
                "models": group, "params": _canonical_hash(point), "scene": scene_hash,
                "task_fn": fn_name(task_fn), "mitsuspray": __version__,
                "open_case": fn_name(opener), "inputs": inputs[t],
            }, sort_keys=True).encode()).hexdigest()
            tasks.append(BatchTask(label, str(path), t, tuple(group), tuple(point), key, fp))
    return tasks, errors
