"""The validation run: every model on every snapshot of a case, then the tables, figures and
report of :mod:`mitsuspray.report`."""

from __future__ import annotations

import contextlib
import os
import shutil
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from .. import analysis as _analysis
from .. import models as _models
from .. import pipeline as _pipeline
from .. import scene as _scene
from .._checks import check_count, check_output_dir, check_seed
from .._files import atomic_write_bytes, remove_dead_temporaries
from ..io import read_case
from ..io.times import nearest_time_index
from .diagnostics import eq12_sensitivity, region_ratios, size_shares
from .figures import figure_headline, figure_images, figure_pareto, figure_penetration
from .markdown import dbi_table_row, summarise, write_csv, write_markdown

__all__ = ["VALIDATE_MODELS", "VALIDATE_BACKLIGHT", "ValidationError", "ValidationReport", "validate"]


#: validate's default models (a snapshot of the registry's ``"validate"`` set: the pipeline's
#: models -- ``render`` = multiple scattering, the reference; ``render_ss`` = single scattering --
#: the diagnostic ``eq12_n`` and the ECN liquid lengths ``dbi`` / ``raw_plv``; validate reads the
#: registry when it runs).
VALIDATE_MODELS = _models.names("validate")


#: The back-light ``validate`` gives the ``dbi`` row when the scene has no ``[backlight]``
#: (scene keys, file units; chosen, not from a publication): a 300 mm Lambertian diffuser
#: 500 mm behind the spray on the camera axis (collection half-angle 16.7 deg; it fills the
#: lens cone of every pixel of the paper scene for either camera projection), 32 paths per
#: pixel. A scene's own ``[backlight]`` replaces it; the report states which was used.
VALIDATE_BACKLIGHT = {"backlight.source_diameter_mm": 300.0, "backlight.source_distance_mm": 500.0,
                      "backlight.spp": 32}


class ValidationError(ValueError):
    """A case or option the validation cannot run on (names it)."""


@dataclass
class ValidationReport:
    out_dir: Path
    rows: list[dict]
    regions: list[dict]
    summary: dict
    files: dict = field(default_factory=dict)
    seconds: float = 0.0
    #: model -> (snapshots it failed on, snapshots it ran on, the first error message)
    failed: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- validate
def _open_case(case):
    if hasattr(case, "times") and hasattr(case, "snapshot"):
        return case
    return read_case(case)


#: Files ``validate`` writes at the top of its output folder, and its snapshot folders.
OUTPUT_FILES = ("report.md", "results.csv", "regions.csv", "eq12_sensitivity.csv", "dbi.csv",
                "dbi.png", "penetration.png", "images.png", "headline.png", "pareto.png")
SNAPSHOT_FOLDERS = ("snapshots", "snapshots_dbi")


def clear_previous_outputs(out: Path) -> list[Path]:
    """Remove what an earlier ``validate`` wrote into ``out`` (:data:`OUTPUT_FILES` and the
    ``t<time>us`` folders under :data:`SNAPSHOT_FOLDERS`), so that a rerun with other models or
    times leaves no file of the old one beside the new; anything else in ``out`` is kept.
    Returns the paths removed."""
    gone = []
    for name in OUTPUT_FILES:
        p = out / name
        if p.is_file():
            p.unlink()
            gone.append(p)
    for name in SNAPSHOT_FOLDERS:
        d = out / name
        if not d.is_dir():
            continue
        for sub in d.glob("t*us"):
            if sub.is_dir():
                shutil.rmtree(sub)
                gone.append(sub)
        if not any(d.iterdir()):
            d.rmdir()
    return gone


def failed_models(rows: Sequence[dict]) -> dict[str, tuple[int, int, str]]:
    """model -> (snapshots whose row is an error, snapshots run, the first error) for every
    model with an error row (``flag`` "error: ..."); empty snapshots do not count as runs."""
    out: dict[str, list] = {}
    for r in rows:
        flag = str(r.get("flag") or "")
        if flag.startswith("empty snapshot"):
            continue
        entry = out.setdefault(r["model"], [0, 0, ""])
        entry[1] += 1
        if flag.startswith("error:"):
            entry[0] += 1
            entry[2] = entry[2] or " ".join(f"t = {float(r['time_s']):g} s: {flag.removeprefix('error:')}".split())
    return {m: tuple(v) for m, v in out.items() if v[0]}


def _stage_folder(out: Path) -> Path:
    """A hidden folder in ``out`` for a run's files until the run has succeeded (named as
    :func:`mitsuspray._files.temporary_name` names it, so that a killed run's is cleaned)."""
    return out / f".validate.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp"


def _install(stage: Path, out: Path) -> None:
    """Replace an earlier run's outputs in ``out`` by the staged ones (renames only)."""
    clear_previous_outputs(out)
    for p in sorted(stage.iterdir()):
        if p.name in SNAPSHOT_FOLDERS and p.is_dir():
            (out / p.name).mkdir(exist_ok=True)  # may hold the user's own files
            for sub in sorted(p.iterdir()):
                os.replace(sub, out / p.name / sub.name)
        else:
            os.replace(p, out / p.name)
    shutil.rmtree(stage)


def validate(case, out_dir, scene=None, models: Sequence[str] | None = None, *, times=None,
             image_time: float | None = None, spp: int | None = None, quick_spp: int | None = None,
             seed: int | None = None, progress: bool = False, command: str = "mitsuspray validate",
             sensitivity_study: bool = True, **pipeline_kw) -> ValidationReport:
    """Run every model on every snapshot of ``case`` and write the report in ``out_dir``.

    Parameters
    ----------
    case : a case path (anything :func:`mitsuspray.io.read_case` opens) or a Case object.
    scene : SceneSpec, scene TOML path, or None (the paper's scene).
    models : registered model names (default: the registry's ``"validate"`` set: the
        pipeline's, the diagnostic ``eq12_n`` and the DBI/raw-PLV liquid lengths ``dbi`` and
        ``raw_plv``; ``dbi`` uses the scene's ``[backlight]`` or, without one,
        :data:`VALIDATE_BACKLIGHT` on the same camera; its numbers at both ECN thresholds go
        to ``dbi.csv`` and the report's DBI table).
    times : only these snapshot times, s (default: all).
    image_time : the time shown in ``images.png`` / ``headline.png`` (default: the latest).
    spp, quick_spp, seed : render settings (default: the scene's).
    sensitivity_study : also run eq. 12 with each free parameter moved off its default
        (:func:`eq12_sensitivity`; needs the render) -> ``eq12_sensitivity.csv``.
    pipeline_kw : passed to :func:`mitsuspray.pipeline.run_snapshot` (threshold, fraction, ...).

    The run writes into a hidden folder in ``out_dir`` and replaces an earlier run's files
    there only when it has succeeded: a run that raises (or is killed) leaves them as they
    were. A run in which every model failed on every snapshot is a :class:`ValidationError`
    (naming the models and the first error); the report's ``failed`` lists the models that
    failed on some snapshot.
    """
    t_start = time.perf_counter()
    final = check_output_dir(out_dir, "out_dir")
    spp, quick_spp = check_count(spp, "spp"), check_count(quick_spp, "quick_spp")
    seed = check_seed(seed, "seed")
    _analysis.check_threshold(pipeline_kw.get("threshold", _analysis.DEFAULT_RULE),
                              pipeline_kw.get("fraction"))
    c = _open_case(case)
    all_times = list(c.times)
    if not all_times:
        raise ValidationError(f"{getattr(c, 'path', case)}: the case has no snapshots")
    if times is not None:
        want = [float(t) for t in times]
        sel = []
        for t in want:
            j = nearest_time_index(all_times, t)
            if j is None:
                raise ValidationError(f"{getattr(c, 'path', case)}: no snapshot at t = {t:g} s "
                                      f"(have {', '.join(f'{x:g}' for x in all_times)})")
            sel.append(all_times[j])
        all_times = sel
    sc = _scene.as_scene(scene)
    models = _models.names("validate") if models is None else tuple(models)
    dbi_scene, dbi_note = None, "the scene's own [backlight]"
    if "dbi" in models and sc.backlight is None:
        # the side-scatter scene stays as it is (its sheet checks, its lens); the DBI row
        # renders the same snapshot, camera and optics with the default back-light added
        try:
            dbi_scene = _scene.with_overrides(sc, VALIDATE_BACKLIGHT)
            dbi_note = ("validate's default back-light (the scene has no [backlight]): "
                        + ", ".join(f"{k.split('.')[1]} = {v:g}" for k, v in VALIDATE_BACKLIGHT.items()))
        except _scene.SceneError as exc:
            print(f"validate: dbi skipped: the default back-light does not fit this scene ({exc})")
            models = tuple(m for m in models if m != "dbi")
    side_models = tuple(m for m in models if not (dbi_scene is not None and m == "dbi"))
    final.mkdir(parents=True, exist_ok=True)
    remove_dead_temporaries(final)  # the staging folders of killed runs
    out = _stage_folder(final)
    out.mkdir()
    try:
        rep = _validate_into(out, c, case, sc, models, side_models, dbi_scene, dbi_note, all_times,
                             image_time, spp, quick_spp, seed, progress, command, sensitivity_study,
                             pipeline_kw, t_start)
        failed = failed_models(rep.rows)
        if failed and all(failed.get(m, (0, 1))[0] == failed.get(m, (0, 1))[1] for m in models):
            m0 = next(iter(failed))
            raise ValidationError(f"every model failed ({', '.join(failed)}); {m0} at {failed[m0][2]}; "
                                  f"{final} is left as it was")
        _install(out, final)
    except BaseException:
        with contextlib.suppress(OSError):
            shutil.rmtree(out)
        raise
    rep.failed = failed
    rep.out_dir = final
    rep.files = {k: final / Path(v).relative_to(out) if Path(v).is_relative_to(out) else v
                 for k, v in rep.files.items()}
    return rep


def _validate_into(out, c, case, sc, models, side_models, dbi_scene, dbi_note, all_times,
                   image_time, spp, quick_spp, seed, progress, command, sensitivity_study,
                   pipeline_kw, t_start) -> ValidationReport:
    reference = _models.reference()
    img_t = all_times[-1] if image_time is None else min(all_times, key=lambda t: abs(t - image_time))
    rows, regions, sens, dbi_rows = [], [], [], []
    keep_result = None
    keep_cloud = None
    it = all_times
    if progress:
        try:
            from tqdm import tqdm  # noqa: PLC0415  (heavy optional dependency)

            it = tqdm(all_times, desc="validate", unit="snapshot")
        except ImportError:
            pass
    for t in it:
        cloud = c.snapshot(t)
        if len(cloud) == 0:
            for m in models:
                r = _pipeline.blank_row(float(t), m, 0)
                r["flag"] = "empty snapshot (no parcels)"
                rows.append(r)
            continue
        res = _pipeline.run_snapshot(cloud, sc, side_models, out_dir=out / "snapshots", spp=spp,
                                     quick_spp=quick_spp, seed=seed, on_error="row", **pipeline_kw)
        snap_rows = list(res.rows)
        ref_row = next((r for r in res.rows if r["model"] == reference), None)
        dbi_meta = res.metadata.get("dbi")
        if dbi_scene is not None:
            dres = _pipeline.run_snapshot(cloud, dbi_scene, ("dbi",), out_dir=out / "snapshots_dbi",
                                          spp=spp, seed=seed, on_error="row", **pipeline_kw)
            drow = dres.rows[0]
            if ref_row is not None and ref_row.get("boundary_found") and ref_row["penetration_m"] > 0:
                drow["penetration_dev"] = (drow["penetration_m"] - ref_row["penetration_m"]) / ref_row["penetration_m"]
            snap_rows.append(drow)
            dbi_meta = dres.metadata.get("dbi")
        order = {m: i for i, m in enumerate(models)}
        rows.extend(sorted(snap_rows, key=lambda r: order.get(r["model"], len(order))))
        if dbi_meta is not None:
            dbi_rows.append(dbi_table_row(res.time_s, dbi_meta, ref_row))
        if sensitivity_study and ref_row is not None and ref_row["boundary_found"]:
            akw = {k: pipeline_kw[k] for k in ("threshold", "fraction", "region", "cone_distance", "smooth_px")
                   if k in pipeline_kw}
            akw.setdefault("smooth_px", _analysis.DEFAULT_SMOOTH_PX)  # run_snapshot's default
            sens.extend(eq12_sensitivity(cloud, res.geometry, ref_row["penetration_m"], akw,
                                         pipeline_kw.get("eq12_params")))
        ref = res.images.get(reference)
        frame = _analysis.ImageFrame.from_geometry(res.geometry)
        for m, img in res.images.items():
            if ref is None or m == reference:
                continue
            g = region_ratios(img, ref, frame, res.measurements.get(reference))
            regions.append({"time_s": res.time_s, "model": m, **g})
        if t == img_t:
            keep_result, keep_cloud = res, cloud
    summary = summarise(rows, regions)
    shares = None
    if keep_cloud is not None:
        try:
            shares = size_shares(keep_cloud, keep_result.geometry, eq12_params=pipeline_kw.get("eq12_params"))
        except Exception as exc:  # diagnostics only: record, don't fail the study
            shares = None
            print(f"validate: size shares skipped ({type(exc).__name__}: {exc})")
    files = {"results": write_csv(out / "results.csv", rows, _pipeline.ROW_COLUMNS)}
    if regions:
        files["regions"] = write_csv(out / "regions.csv", regions, ("time_s", "model", "scale", "lsq_scale",
                                                                     "total_ratio", "core", "edge", "tip", "outside"))
    if sens:
        files["eq12_sensitivity"] = write_csv(out / "eq12_sensitivity.csv", sens)
    if dbi_rows:
        files["dbi"] = write_csv(out / "dbi.csv", dbi_rows)
        dbi_png = _pipeline.snapshot_dir(out / ("snapshots_dbi" if dbi_scene is not None else "snapshots"),
                                         img_t) / "dbi.png"
        if dbi_png.exists():  # next to the other figures: snapshots/ is not kept in git
            files["dbi_figure"] = out / "dbi.png"
            atomic_write_bytes(files["dbi_figure"], dbi_png.read_bytes())
    mass_pen = None
    if keep_result is not None and "raw_mass99" in models:
        mass_pen = keep_result.row("raw_mass99")["penetration_m"]
    files["penetration"] = figure_penetration(rows, out / "penetration.png")
    if keep_result is not None and keep_result.images:
        files["images"] = figure_images(keep_result, out / "images.png", mass_pen)
        files["headline"] = figure_headline(keep_result, rows, out / "headline.png", mass_pen)
    if reference in summary:
        files["pareto"] = figure_pareto(summary, out / "pareto.png")
    thr = pipeline_kw.get("threshold", _analysis.DEFAULT_RULE)
    frac = pipeline_kw.get("fraction")
    smooth = pipeline_kw.get("smooth_px", _analysis.DEFAULT_SMOOTH_PX)
    meta = {"case": str(getattr(c, "path", case)), "scene": getattr(sc, "source", sc.name),
            "n_snapshots": len(all_times), "times_ms": ", ".join(f"{t * 1e3:.3g}" for t in all_times),
            "models": models, "command": command, "dbi_backlight": dbi_note, "seconds": time.perf_counter() - t_start,
            "cpu": f"{os.cpu_count()} cores",
            "analysis": (f"threshold `{thr}`" + (f" (fraction {frac})" if frac is not None else
                         " (5 % of the image maximum, our reading of the paper's 'SAE J2715 95 %')"
                         if thr == _analysis.DEFAULT_RULE else "")
                         + f"; Gaussian blur sigma {smooth:g} px first (stands in for the experiment's "
                         "20-injection average); spray = largest connected region above the threshold; "
                         "penetration = farthest boundary point along the axis; cone angle at half the "
                         "penetration (SAE J2715-style included angle).")}
    files["report"] = write_markdown(out / "report.md", summary, rows, shares, files, meta, sens,
                                     dbi=dbi_rows)
    return ValidationReport(out_dir=out, rows=rows, regions=regions, summary=summary, files=files,
                            seconds=time.perf_counter() - t_start)
