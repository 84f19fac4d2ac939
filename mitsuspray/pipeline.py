"""The per-snapshot pipeline: one CFD snapshot -> every model's image -> the same analysis.

:func:`run_snapshot` is the single function that ``validate``, ``demo`` and ``batch`` call.
For one :class:`~mitsuspray.parcels.ParcelCloud` and one scene it

1. places the scene for the cloud (:func:`mitsuspray.scene.place`);
2. makes each model's image on the scene's camera -- or, for a model without image, its
   numbers (e.g. the raw-CFD 99 %-liquid-mass penetration);
3. analyses every image with the same rule (:func:`mitsuspray.analysis.analyse_image`);
4. compares each image with the registry's reference (the converged render) when it was run:
   normalised L2 error and SSIM (:func:`mitsuspray.analysis.image_errors`), and the
   penetration deviation;
5. with ``out_dir``, writes the images, the rows and every model's own outputs (its
   ``outputs`` hook).

Models
------
The models are those of the registry (:mod:`mitsuspray.models`): ``run_snapshot`` runs each
one's ``run`` function, analyses its image with the analysis the model declares
(:data:`ANALYSES`), and fills ``nrmse_abs`` for the models whose images are absolute radiance.
The built-in ones are listed in :mod:`mitsuspray.models`. The models share one
:class:`mitsuspray.models.SnapshotContext` per snapshot.

``seconds`` is the wall time of the model alone (image and its optics/grid), not of the
analysis; the image analysis time is in ``analysis_seconds``.
"""

from __future__ import annotations

import io
import math
import numbers
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from mitsuspray import analysis as _analysis
from mitsuspray import models as _models
from mitsuspray import scene as _scene
from mitsuspray._checks import MAX_SPP, check_count, check_seed
from mitsuspray._files import atomic_write_bytes, strict_json_text
from mitsuspray._llvm import DEFAULT_VARIANT, import_mitsuba
from mitsuspray.parcels import ParcelCloud

__all__ = ["PipelineError", "SnapshotResult",
           "run_snapshot", "ROW_COLUMNS", "ANALYSES", "blank_row",
           "snapshot_dir", "check_models"]

#: Columns of every row, in this order (results.csv).
ROW_COLUMNS = ("time_s", "model", "penetration_m", "cone_angle_deg", "seconds", "area_m2",
               "nrmse", "ssim", "nrmse_abs", "penetration_dev", "boundary_found", "flag",
               "analysis_seconds", "threshold", "threshold_rule", "spp", "n_parcels")


#: What a model without image may put in its row (the rest is the pipeline's).
NO_IMAGE_KEYS = frozenset({"penetration_m", "cone_angle_deg", "area_m2", "boundary_found", "flag", "threshold",
                           "threshold_rule", "spp"})


def _bad_output(spec, out, shape) -> str | None:
    """What is wrong with what ``spec.run`` returned (None when it is usable)."""
    if not spec.has_image:
        if not isinstance(out, dict):
            return f"returned {type(out).__name__}, not a dict of row values"
        extra = sorted(set(out) - NO_IMAGE_KEYS)
        if extra:
            return f"row keys {extra} are not its to set (allowed: {', '.join(sorted(NO_IMAGE_KEYS))})"
        for key, lo, hi in (("penetration_m", 0.0, math.inf), ("cone_angle_deg", 0.0, 180.0),
                            ("area_m2", 0.0, math.inf), ("threshold", 0.0, math.inf)):
            if key in out:
                v = out[key]
                if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (
                        math.isnan(v) or lo <= v <= hi):
                    return f"{key} = {v!r} is not a number in [{lo:g}, {hi:g}] (or NaN)"
        if "spp" in out and (isinstance(out["spp"], bool) or not isinstance(out["spp"], numbers.Integral)
                             or out["spp"] < 0):
            return f"spp = {out['spp']!r} is not an integer >= 0"
        return None
    if not (isinstance(out, tuple) and len(out) == 2):
        return f"returned {type(out).__name__}{'' if not isinstance(out, tuple) else f' of {len(out)}'}, " \
               "not (image, spp)"
    img, spp = out
    if not isinstance(img, np.ndarray) or img.dtype.kind not in "fiu":
        return f"image is {type(img).__name__}{'' if not isinstance(img, np.ndarray) else ' of ' + str(img.dtype)}, " \
               "not a real NumPy array"
    if img.ndim != 2 or (shape is not None and img.shape != tuple(shape)):
        return f"image shape {img.shape} does not match the scene's camera {shape} (rows, cols)"
    if not np.isfinite(img).all():
        return f"image holds {int((~np.isfinite(img)).sum())} non-finite pixel(s)"
    if (img < 0).any():
        return f"image holds {int((img < 0).sum())} negative pixel(s) (an image is light: >= 0)"
    if spp is not None and (isinstance(spp, bool) or not isinstance(spp, numbers.Integral) or spp < 0):
        return f"spp = {spp!r} is not None or an integer >= 0"
    return None


def _analyse_mie(image, frame, rule: dict):
    return _analysis.analyse_image(image, frame, **rule)


#: Image analyses by name (a model's ``analysis``): ``fn(image, frame, rule) ->
#: SprayMeasurement``, where ``rule`` holds run_snapshot's threshold, fraction, region,
#: cone_distance and smooth_px.
ANALYSES = {"mie": _analyse_mie}


class PipelineError(ValueError):
    """Bad arguments to the pipeline (unknown model, bad scene, ...)."""


@dataclass(eq=False)
class SnapshotResult:
    """Everything :func:`run_snapshot` produced for one snapshot.

    rows : one dict per model with :data:`ROW_COLUMNS` (SI units; NaN where undefined).
    images : model -> (rows, cols) float64 image (models without image have none).
    measurements : model -> :class:`mitsuspray.analysis.SprayMeasurement`.
    geometry : the placed scene (:class:`mitsuspray.scene.SceneGeometry`).
    metadata : the scene's name, the snapshot's source and what the models add (e.g. the
        renders' settings and timings).
    files : the files the models' ``outputs`` hooks wrote, by key.
    """

    time_s: float
    rows: list[dict]
    images: dict[str, np.ndarray] = field(default_factory=dict)
    measurements: dict = field(default_factory=dict)
    geometry: object = None
    metadata: dict = field(default_factory=dict)
    files: dict = field(default_factory=dict)

    def row(self, model: str) -> dict:
        for r in self.rows:
            if r["model"] == model:
                return r
        raise KeyError(f"model {model!r} was not run; have {[r['model'] for r in self.rows]}")

    def to_rows(self) -> list[dict]:
        return [dict(r) for r in self.rows]


def blank_row(time_s: float, model: str, n: int) -> dict:
    """A result row of ``model`` with every number NaN (filled in by the pipeline)."""
    nan = float("nan")
    row = {k: nan for k in ROW_COLUMNS}
    row.update(time_s=time_s, model=model, boundary_found=False, flag="", threshold_rule="",
               spp=0, n_parcels=n)
    return row


def check_models(models: Sequence[str]) -> tuple[str, ...]:
    """``models`` as a tuple, or a :class:`PipelineError` for a removed, unknown or repeated
    name or an empty list (what :func:`run_snapshot` refuses; callers check it before reading
    any input)."""
    models = tuple(models)
    removed = [m for m in models if m in _models.REMOVED_MODELS]
    if removed:
        raise PipelineError(f"model {removed[0]!r} was removed: {_models.REMOVED_MODELS[removed[0]]}")
    known = _models.names()
    unknown = [m for m in models if m not in known]
    if unknown:
        raise PipelineError(f"unknown model(s) {unknown}; choose from {known}")
    if len(set(models)) != len(models):
        raise PipelineError(f"models listed twice: {models}")
    if not models:
        raise PipelineError("no models given")
    return models


def run_snapshot(cloud: ParcelCloud, scene=None, models: Sequence[str] | None = None, out_dir=None, *,
                 threshold: str | float = _analysis.DEFAULT_RULE, fraction: float | None = None,
                 region: str = "largest", cone_distance="half_penetration",
                 smooth_px: float = _analysis.DEFAULT_SMOOTH_PX,
                 eq12_params=None, quick_spp: int | None = None,
                 spp: int | None = None, seed: int | None = None, mass_fraction: float = 0.99,
                 reference: str | None = None, save_images: bool = True,
                 on_error: str = "raise") -> SnapshotResult:
    """Run ``models`` on one snapshot and analyse every image the same way.

    Parameters
    ----------
    cloud : the snapshot.
    scene : SceneSpec, path of a scene TOML, or None for the paper's scene.
    models : registered model names (:mod:`mitsuspray.models`), run in the order given;
        duplicates rejected. Default: the registry's ``"pipeline"`` set (``models.names("pipeline")``,
        renders included); the ``"shortcut"`` set is the fast subset.
    out_dir : if given, writes ``<out_dir>/t<time_us>us/<model>.npy`` images (``save_images``)
        and ``rows.json``, atomically.
    threshold, fraction, region, cone_distance, smooth_px : the image analysis rule, identical
        for all models (see :func:`mitsuspray.analysis.analyse_image`); ``smooth_px`` (default
        :data:`mitsuspray.analysis.DEFAULT_SMOOTH_PX`, pixels of Gaussian sigma) stands in for
        the experiment's 20-injection average on a single, sparse CFD realisation.
    eq12_params : :class:`mitsuspray.models.eq12.Eq12Params` (the paper's free parameters).
    quick_spp, spp, seed : render sample counts (default: the scene's ``render.quick_spp`` and
        ``integrator.spp``) and seed (default the scene's; the quick render uses seed + 1 so its
        noise is independent of the reference's). ``spp`` also replaces the DBI render's
        ``[backlight] spp`` (its metadata's ``settings.spp_from`` says which it used).
    mass_fraction : liquid-mass fraction of the raw-CFD penetration (0.99, the paper's).
    reference : the model the others are compared with (default: the registry's reference);
        errors are NaN when it was not run or found no boundary.
    on_error : ``"raise"`` (default) or ``"row"``: a model that raises a ``ValueError`` (e.g.
        the render refusing an all-dark image) gets a row with NaN numbers and the message in
        ``flag`` ("error: ...") and the other models still run.

    Returns
    -------
    SnapshotResult; ``rows`` has :data:`ROW_COLUMNS`.  ``penetration_dev`` is
    (penetration - reference penetration) / reference penetration; ``nrmse``/``ssim`` compare
    max-normalised images (shortcuts are proportional models), ``nrmse_abs`` compares absolute
    radiance (filled for the models of kind ``absolute`` only).
    """
    if not isinstance(cloud, ParcelCloud):
        raise PipelineError(f"run_snapshot: cloud must be a ParcelCloud, got {type(cloud).__name__}")
    models = check_models(_models.names("pipeline") if models is None else models)
    if on_error not in ("raise", "row"):
        raise PipelineError(f"on_error must be 'raise' or 'row', got {on_error!r}")
    # checked here, not per model: with on_error="row" a bad count would only reach a flag
    spp, quick_spp = check_count(spp, "spp", maximum=MAX_SPP), check_count(quick_spp, "quick_spp", maximum=MAX_SPP)
    seed = check_seed(seed, "seed")
    _analysis.check_threshold(threshold, fraction)
    reference = _models.reference() if reference is None else reference
    specs = [_models.get(m) for m in models]
    missing = sorted({s.analysis for s in specs if s.has_image and s.analysis not in ANALYSES})
    if missing:
        raise PipelineError(f"image analysis {missing} of model(s) "
                            f"{[s.name for s in specs if s.analysis in missing]} is not one of {sorted(ANALYSES)}")
    sc = _scene.as_scene(scene)
    geometry = _scene.place(sc, cloud)
    frame = _analysis.ImageFrame.from_geometry(geometry)
    rule = {"threshold": threshold, "fraction": fraction, "region": region,
            "cone_distance": cone_distance, "smooth_px": smooth_px}
    ctx = _models.SnapshotContext(eq12_params=eq12_params, quick_spp=quick_spp, full_spp=spp, seed=seed,
                                  mass_fraction=mass_fraction)
    t_s = float(cloud.time)
    rows: list[dict] = []
    images: dict[str, np.ndarray] = {}
    meas: dict = {}
    if any(s.uses_mitsuba for s in specs):
        # Import Mitsuba/Dr.Jit before any timing (once per process; not part of a render's cost).
        import_mitsuba(DEFAULT_VARIANT)
    for spec in specs:
        row = blank_row(t_s, spec.name, len(cloud))
        t0 = time.perf_counter()
        ctx.used_prep = False
        had_prep = ctx.grid is not None
        try:
            try:
                out = spec.run(cloud, geometry, ctx)
            except ValueError:
                raise
            except Exception as exc:  # a model's bug or a plugin's: one error naming the model
                raise _models.ModelError(f"model {spec.name!r} failed: {type(exc).__name__}: {exc}") from exc
            why = _bad_output(spec, out, frame.image_shape)
            if why is not None:
                raise _models.ModelError(f"model {spec.name!r}: {why}")
        except ValueError as exc:
            if on_error == "raise":
                raise
            row["flag"] = f"error: {type(exc).__name__}: {exc}"
            row["seconds"] = time.perf_counter() - t0
            rows.append(row)
            continue
        row["seconds"] = time.perf_counter() - t0
        if ctx.used_prep and had_prep:  # shared optics/grid built by an earlier model
            row["seconds"] += ctx.prep_seconds
        if not spec.has_image:
            row.update(out)
            rows.append(row)
            continue
        img, used_spp = out
        img = np.asarray(img, dtype=np.float64)
        row["spp"] = used_spp or 0
        t1 = time.perf_counter()
        m = ANALYSES[spec.analysis](img, frame, rule)
        row["analysis_seconds"] = time.perf_counter() - t1
        row.update(m.as_row())
        images[spec.name] = img
        meas[spec.name] = m
        rows.append(row)

    ref_img = images.get(reference)
    ref_m = meas.get(reference)
    ref_analysis = _models.get(reference).analysis if _models.is_registered(reference) else None
    for row in rows:
        model = row["model"]
        if ref_m is not None and ref_m.found and np.isfinite(ref_m.penetration_m) and ref_m.penetration_m > 0:
            row["penetration_dev"] = (row["penetration_m"] - ref_m.penetration_m) / ref_m.penetration_m
        spec = _models.get(model)
        if ref_img is not None and model in images and float(ref_img.max()) > 0 \
                and spec.analysis == ref_analysis:
            errs = _analysis.image_errors(images[model], ref_img)
            row["nrmse"], row["ssim"] = errs["nrmse"], errs["ssim"]
            if spec.kind == _models.ABSOLUTE:
                nb = float(np.linalg.norm(ref_img))
                row["nrmse_abs"] = float(np.linalg.norm(images[model] - ref_img) / nb)
    metadata = {"scene": sc.name, "source": cloud.source}
    for spec in specs:
        if spec.metadata is not None:
            metadata.update(spec.metadata(ctx))
    result = SnapshotResult(time_s=t_s, rows=rows, images=images, measurements=meas, geometry=geometry,
                            metadata=metadata)
    if out_dir is not None:
        _write_snapshot(result, Path(out_dir), save_images)
        folder = snapshot_dir(Path(out_dir), t_s)
        for spec in specs:  # each model's own files (e.g. DBI's tau image and figure)
            if spec.outputs is not None:
                result.files.update(spec.outputs(ctx, folder, save_images))
    return result


def _atomic_save_npy(path: Path, arr: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, np.asarray(arr, dtype=np.float64), allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def snapshot_dir(out_dir: Path, time_s: float) -> Path:
    """``<out_dir>/t<time in us>us``: the folder of one snapshot's images and rows."""
    return Path(out_dir) / f"t{time_s * 1e6:08.1f}us"


def _write_snapshot(result: SnapshotResult, out_dir: Path, save_images: bool) -> None:
    d = snapshot_dir(out_dir, result.time_s)
    if save_images:
        for model, img in result.images.items():
            _atomic_save_npy(d / f"{model}.npy", img)
    # standard JSON: a NaN (no reference, no boundary) is written as null
    text = strict_json_text({"time_s": result.time_s, "rows": result.rows,
                             "metadata": result.metadata}, indent=1)
    atomic_write_bytes(d / "rows.json", text.encode())
