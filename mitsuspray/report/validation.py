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

import numpy as np

from mitsuspray import _lazy
from mitsuspray import analysis as _analysis
from mitsuspray import models as _models
from mitsuspray import pipeline as _pipeline
from mitsuspray import scene as _scene
from mitsuspray._checks import (MAX_SPP, SEED_LIMIT, ArgumentError, OutputPathError, check_count, check_output_dir,
                                check_output_files, check_seed)
from mitsuspray._files import atomic_write_bytes, remove_dead_temporaries
from mitsuspray.io import read_case
from mitsuspray.io.times import nearest_time_index
from mitsuspray.report.diagnostics import region_ratios, size_shares
from mitsuspray.report.figures import figure_headline, figure_images, figure_pareto, figure_penetration
from mitsuspray.report.markdown import summarise, write_csv, write_markdown

tqdm = _lazy.load("tqdm")

__all__ = ["ValidationError", "ValidationReport", "SnapshotStudy", "validate", "output_files",
           "REFERENCE_NOISE_SEED_OFFSET", "SEED_TO_SEED_KEYS", "reference_seed_to_seed"]

#: Seed of the reference's second render (its seed-to-seed noise floor): the run's seed plus this,
#: mod 2**32 -- far from the seed + 1 of ``render_quick``, so that the second render shares its
#: random numbers with no other image of the run.
REFERENCE_NOISE_SEED_OFFSET = 1 << 31

#: Keys the reference's rows (results.csv) get from its second render, with what they hold.
SEED_TO_SEED_KEYS = {
    "seed_to_seed_nrmse": "NRMSE of the first render against the second (image_errors, max-normalised, "
                          "as every model's nrmse) [dimensionless]",
    "seed_to_seed_ssim": "SSIM of the first render against the second (as every model's ssim) [dimensionless]",
    "seed_to_seed_pixel_noise_frac": "RMS relative per-pixel noise of one render over the spray "
                                     "(analysis.pixel_noise) [fraction, 0.03 = 3 %]",
    "seed_to_seed_penetration_dev": "(second render's penetration - first's) / first's [fraction]",
    "seed_to_seed_second_seed": "the seed of the second render [integer]",
}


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


@dataclass(frozen=True)
class SnapshotStudy:
    """What a model's report table (:class:`mitsuspray.models.ReportTable`) gets per snapshot.

    cloud : the snapshot; geometry : the placed scene; result : the
    :class:`~mitsuspray.pipeline.SnapshotResult` of the run the model was in; reference_row :
    the reference model's row or None; analysis_kw : the image analysis rule; options : the
    pipeline's options (``eq12_params``).
    """

    cloud: object
    geometry: object
    result: object
    reference_row: dict | None
    analysis_kw: dict
    options: dict


# ----------------------------------------------------------------------------- validate
def _open_case(case):
    if hasattr(case, "times") and hasattr(case, "snapshot"):
        return case
    return read_case(case)


#: Files ``validate`` itself writes at the top of its output folder (the models' tables and
#: figures add theirs: :func:`output_files`).
REPORT_FILES = ("report.md", "results.csv", "regions.csv", "penetration.png", "images.png", "headline.png",
                "pareto.png")


def output_files() -> tuple[str, ...]:
    """Every file name ``validate`` may write at the top of its output folder: its own and
    the registered models' tables and figures."""
    extra = [n for s in _models.specs() for t in s.tables for n in (t.file, t.figure) if n]
    return tuple(dict.fromkeys(REPORT_FILES + tuple(extra)))


def snapshot_folders() -> tuple[str, ...]:
    """``snapshots`` and the folder of every model that ``validate`` may run on a scene of its
    own (``snapshots_<model>``)."""
    return ("snapshots",) + tuple(f"snapshots_{s.name}" for s in _models.specs() if s.validate_scene)


def clear_previous_outputs(out: Path) -> list[Path]:
    """Remove what an earlier ``validate`` wrote into ``out`` (:func:`output_files` and the
    ``t<time>us`` folders under :func:`snapshot_folders`), so that a rerun with other models or
    times leaves no file of the old one beside the new; anything else in ``out`` is kept.
    Returns the paths removed."""
    gone = []
    for name in output_files():
        p = out / name
        if p.is_file():
            p.unlink()
            gone.append(p)
    for name in snapshot_folders():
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
        if p.name in snapshot_folders() and p.is_dir():
            (out / p.name).mkdir(exist_ok=True)  # may hold the user's own files
            for sub in sorted(p.iterdir()):
                os.replace(sub, out / p.name / sub.name)
        else:
            os.replace(p, out / p.name)
    shutil.rmtree(stage)


def validate(case, out_dir, scene=None, models: Sequence[str] | None = None, *, times=None,
             image_time: float | None = None, spp: int | None = None, quick_spp: int | None = None,
             seed: int | None = None, progress: bool = False, command: str = "mitsuspray validate",
             sensitivity_study: bool = True, reference_noise: bool = True, **pipeline_kw) -> ValidationReport:
    """Run every model on every snapshot of ``case`` and write the report in ``out_dir``.

    Parameters
    ----------
    case : a case path (anything :func:`mitsuspray.io.read_case` opens) or a Case object.
    scene : SceneSpec, scene TOML path, or None (the paper's scene).
    models : registered model names (default: the registry's ``"validate"`` set). A model
        with a ``validate_scene`` hook runs on the scene it returns (e.g. the DBI liquid length
        on the scene with a default back-light) into ``snapshots_<model>``; each model's
        report tables (:class:`mitsuspray.models.ReportTable`) go to their CSV and section.
    times : only these snapshot times, s (default: all).
    image_time : the time shown in ``images.png`` / ``headline.png`` (default: the latest).
    spp, quick_spp, seed : render settings (default: the scene's); ``spp`` also replaces the
        DBI render's ``[backlight] spp``.
    sensitivity_study : also run the models' optional studies (their tables with ``optional``,
        e.g. eq. 12 with each free parameter moved off its default, which needs the
        reference).
    reference_noise : render the reference a second time per snapshot, with seed ``seed +``
        :data:`REFERENCE_NOISE_SEED_OFFSET` and the same settings (one extra reference render per
        snapshot), and report the two renders' NRMSE, SSIM, per-pixel noise and penetration
        against each other (:data:`SEED_TO_SEED_KEYS` in the reference's rows; the floor under
        every model's image error, in the report). False skips it (CLI ``--no-reference-noise``).
    pipeline_kw : passed to :func:`mitsuspray.pipeline.run_snapshot` (threshold, fraction, ...).

    The run writes into a hidden folder in ``out_dir`` and replaces an earlier run's files
    there only when it has succeeded: a run that raises (or is killed) leaves them as they
    were. A run in which every model failed on every snapshot is a :class:`ValidationError`
    (naming the models and the first error); the report's ``failed`` lists the models that
    failed on some snapshot.
    """
    t_start = time.perf_counter()
    final = check_output_dir(out_dir, "out_dir")
    check_output_files(final, output_files(), "out_dir")
    for name in snapshot_folders():  # folders of their own: a file of that name is in the way
        if (final / name).exists() and not (final / name).is_dir():
            raise OutputPathError(f"out_dir {final}: {name} there is a file, where validate writes a folder")
    spp, quick_spp = check_count(spp, "spp", maximum=MAX_SPP), check_count(quick_spp, "quick_spp", maximum=MAX_SPP)
    seed = check_seed(seed, "seed")
    if not isinstance(reference_noise, (bool, np.bool_)):
        raise ArgumentError(f"reference_noise must be True or False, got {reference_noise!r}")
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
    own_scenes, notes = {}, {}
    for m in models:
        spec = _models.get(m) if _models.is_registered(m) else None
        if spec is None or spec.validate_scene is None:
            continue
        # the side-scatter scene stays as it is (its sheet checks, its lens); such a model
        # renders the same snapshot and camera on the scene it asks for
        try:
            got = spec.validate_scene(sc)
        except _scene.SceneError as exc:
            print(f"validate: {m} skipped: its scene does not fit this one ({exc})")
            models = tuple(x for x in models if x != m)
            continue
        if got is not None:
            own_scenes[m], notes[f"{m}_scene"] = got
    side_models = tuple(m for m in models if m not in own_scenes)
    final.mkdir(parents=True, exist_ok=True)
    remove_dead_temporaries(final)  # the staging folders of killed runs
    out = _stage_folder(final)
    out.mkdir()
    try:
        rep = _validate_into(out, c, case, sc, models, side_models, own_scenes, notes, all_times,
                             image_time, spp, quick_spp, seed, progress, command, sensitivity_study,
                             bool(reference_noise), pipeline_kw, t_start)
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


def _validate_into(out, c, case, sc, models, side_models, own_scenes, notes, all_times,
                   image_time, spp, quick_spp, seed, progress, command, sensitivity_study,
                   reference_noise, pipeline_kw, t_start) -> ValidationReport:
    reference = _models.reference()
    img_t = all_times[-1] if image_time is None else min(all_times, key=lambda t: abs(t - image_time))
    specs = [_models.get(m) for m in models if _models.is_registered(m)]
    tables = [(s, t) for s in specs for t in s.tables if sensitivity_study or not t.optional]
    table_rows: dict = {t.file: [] for _, t in tables}
    akw = {k: pipeline_kw[k] for k in ("threshold", "fraction", "region", "cone_distance", "smooth_px")
           if k in pipeline_kw}
    rows, regions = [], []
    keep_result = None
    keep_cloud = None
    it = all_times
    if progress:
        try:
            it = tqdm.tqdm(all_times, desc="validate", unit="snapshot")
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
        if side_models:
            res = _pipeline.run_snapshot(cloud, sc, side_models, out_dir=out / "snapshots", spp=spp,
                                         quick_spp=quick_spp, seed=seed, on_error="row", **pipeline_kw)
        else:  # every model runs in a scene of its own (e.g. --models dbi)
            res = _pipeline.SnapshotResult(time_s=float(cloud.time), rows=[], geometry=_scene.place(sc, cloud))
        snap_rows = list(res.rows)
        ref_row = next((r for r in res.rows if r["model"] == reference), None)
        if reference_noise and ref_row is not None and reference in res.images:
            second = (int(sc.integrator.seed if seed is None else seed) + REFERENCE_NOISE_SEED_OFFSET) % SEED_LIMIT
            ref_row.update(reference_seed_to_seed(cloud, sc, res, reference, second, spp=spp, **pipeline_kw))
        ran_in = {m: res for m in side_models}
        for m, own_scene in own_scenes.items():
            ores = _pipeline.run_snapshot(cloud, own_scene, (m,), out_dir=out / f"snapshots_{m}",
                                          spp=spp, seed=seed, on_error="row", **pipeline_kw)
            orow = ores.rows[0]
            if ref_row is not None and ref_row.get("boundary_found") and ref_row["penetration_m"] > 0:
                orow["penetration_dev"] = (orow["penetration_m"] - ref_row["penetration_m"]) / ref_row["penetration_m"]
            snap_rows.append(orow)
            ran_in[m] = ores
        order = {m: i for i, m in enumerate(models)}
        rows.extend(sorted(snap_rows, key=lambda r: order.get(r["model"], len(order))))
        for spec, table in tables:
            study = SnapshotStudy(cloud=cloud, geometry=res.geometry, result=ran_in[spec.name],
                                  reference_row=ref_row, analysis_kw=akw,
                                  options={"eq12_params": pipeline_kw.get("eq12_params")})
            table_rows[table.file].extend(table.rows(study))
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
            shares = size_shares(keep_cloud, keep_result.geometry, models,
                                 _models.SnapshotContext(eq12_params=pipeline_kw.get("eq12_params")))
        except Exception as exc:  # diagnostics only: record, don't fail the study
            shares = None
            print(f"validate: size shares skipped ({type(exc).__name__}: {exc})")
    files = {"results": write_csv(out / "results.csv", rows, _pipeline.ROW_COLUMNS)}
    if regions:
        files["regions"] = write_csv(out / "regions.csv", regions, ("time_s", "model", "scale", "lsq_scale",
                                                                     "total_ratio", "core", "edge", "tip", "outside"))
    for spec, table in tables:
        if not table_rows[table.file]:
            continue
        files[Path(table.file).stem] = write_csv(out / table.file, table_rows[table.file])
        if table.figure:
            folder = "snapshots" if spec.name not in own_scenes else f"snapshots_{spec.name}"
            src = _pipeline.snapshot_dir(out / folder, img_t) / table.figure
            if src.exists():  # next to the other figures: snapshots/ is not kept in git
                files[f"{spec.name}_figure"] = out / table.figure
                atomic_write_bytes(out / table.figure, src.read_bytes())
    mass_pen = None
    marks = [s.name for s in specs if s.marks_images]
    if keep_result is not None and marks:
        mass_pen = keep_result.row(marks[0])["penetration_m"]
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
            "models": models, "command": command, "notes": notes, "seconds": time.perf_counter() - t_start,
            "cpu": f"{os.cpu_count()} cores",
            "analysis": (f"threshold `{thr}`" + (f" (fraction {frac})" if frac is not None else
                         " (5 % of the image maximum, our reading of the paper's 'SAE J2715 95 %')"
                         if thr == _analysis.DEFAULT_RULE else "")
                         + f"; Gaussian blur sigma {smooth:g} px first (stands in for the experiment's "
                         "20-injection average); spray = largest connected region above the threshold; "
                         "penetration = farthest boundary point along the axis; cone angle at half the "
                         "penetration (SAE J2715-style included angle).")}
    sections = [(t, table_rows[t.file]) for _, t in tables if t.section is not None and table_rows[t.file]]
    files["report"] = write_markdown(out / "report.md", summary, rows, shares, files, meta, sections)
    return ValidationReport(out_dir=out, rows=rows, regions=regions, summary=summary, files=files,
                            seconds=time.perf_counter() - t_start)


def reference_seed_to_seed(cloud, scene, result, reference: str, second_seed: int, *, spp: int | None = None,
                           **pipeline_kw) -> dict:
    """The reference's own noise floor on one snapshot: ``reference`` rendered again with
    ``second_seed`` (the same scene, ``spp`` and analysis rule ``pipeline_kw``), compared with
    its image in ``result`` (a :class:`~mitsuspray.pipeline.SnapshotResult` that ran it) with the
    functions every model is compared with. Returns :data:`SEED_TO_SEED_KEYS` (NaN numbers, and
    the reason printed, if the second render fails)."""
    first = result.images[reference]
    out = {k: float("nan") for k in SEED_TO_SEED_KEYS}
    out["seed_to_seed_second_seed"] = int(second_seed)
    again = _pipeline.run_snapshot(cloud, scene, (reference,), spp=spp, seed=second_seed, on_error="row",
                                   **pipeline_kw)
    if reference not in again.images:
        print(f"validate: the reference's second render failed at t = {result.time_s:g} s "
              f"({again.rows[0].get('flag')}); its seed-to-seed floor is not stated")
        return out
    img = again.images[reference]
    errs = _analysis.image_errors(img, first)
    out["seed_to_seed_nrmse"], out["seed_to_seed_ssim"] = errs["nrmse"], errs["ssim"]
    out["seed_to_seed_pixel_noise_frac"] = _analysis.pixel_noise(first, img)
    p0, p1 = result.row(reference)["penetration_m"], again.rows[0]["penetration_m"]
    if np.isfinite(p0) and p0 > 0:
        out["seed_to_seed_penetration_dev"] = float((p1 - p0) / p0)
    return out
