"""The comparison itself: :func:`compare`, per measurement time, every model against the shots."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from mitsuspray import analysis as _analysis
from mitsuspray import io as _io
from mitsuspray import models as _models
from mitsuspray import pipeline as _pipeline
from mitsuspray import scene as _scene
from mitsuspray._checks import MAX_SPP, check_count, check_output_files
from mitsuspray.analysis.cfd import liquid_penetration
from mitsuspray.compare.calibration import CompareError, scene_for_calibration, to_measurement_grid
from mitsuspray.compare.measurement import Measurement
from mitsuspray.compare.outputs import COMPARE_FILES, ROW_COLUMNS, CompareResult, write_outputs
from mitsuspray.compare.check import axis_hypotheses, calibration_check, pixel_size_hint, principal_axis
from mitsuspray.compare.registration import register
from mitsuspray.compare.shots import (BACKGROUND_LEFT, CFD_START_MASS_FRACTION, DARK_SNR, background_mismatch,
                                      border_median, check_frame_memory,
                                      check_near_injector, check_spray, residual_background,
                                      signal_to_noise)
from mitsuspray.compare.uncertainty import NOISE_SEED_OFFSET, bootstrap, half_counts, model_u, split_noise
from mitsuspray.instrument import frames as _frames
from mitsuspray.io.times import nearest_time_index

__all__ = ["COMPARE_SET", "CALIBRATION_FAILED", "match_time", "nan_row", "compare"]


#: The models compared with the measurement: the pipeline's default list (the one place this
#: module takes model names from).
#: The registry's default set that ``compare`` runs (every model with an image of the camera).
COMPARE_SET = "pipeline"


#: Calibration-check statuses that say the calibration is wrong (a pixel size, injector or axis
#: that the reference image does not fit): the model rows then give no ``z``. So does a check
#: that is "not usable" (no registration) whose tip lengths point at the pixel size
#: (``pixel_size_likely``: a pixel size off by 2x is beyond the registration's range). Otherwise a
#: "not usable" check (the images differ in shape, the calibration may be right) or a "not
#: checked" one (no image model to register) says nothing either way, and ``z`` stays (flagged).
CALIBRATION_FAILED = ("suspect", "axis")


def match_time(t: float, case_times: Sequence[float]) -> float:
    """The CFD snapshot time (s) for measurement time ``t`` (s): the stored time nearest it,
    when it is the same time by the readers' rule (:func:`mitsuspray.io.times.same_time`:
    within ``TIME_RTOL`` of ``t`` plus ``TIME_ATOL_S``).

    Raises :class:`CompareError` naming the case times when the case holds no snapshot, or
    none at that time.
    """
    ct = np.asarray(case_times, float)
    if ct.size == 0:
        raise CompareError("the case holds no snapshots")
    k = nearest_time_index(ct, float(t))
    if k is None:
        raise CompareError(f"measurement time {t:g} s has no CFD snapshot (case times: "
                           + ", ".join(f"{v:g}" for v in ct) + " s)")
    return float(ct[k])


def _reference_among(images: dict, models) -> str | None:
    """The model the calibration check registers: the registry's reference if it made an image,
    else the first absolute-radiance model that did (registry order), else the first image."""
    ref = _models.reference()
    if ref in images:
        return ref
    absolute = [m for m in _models.names(kind=_models.ABSOLUTE) if m in images]
    return absolute[0] if absolute else next((m for m in models if m in images), None)


def _same_camera(bg, shots) -> bool:
    """A background read as 16-bit from its container alone and shots whose pile-up made them
    k-bit: one camera when the background stays within the k-bit range (it need not saturate)."""
    return (shots.bit_depth_from == "pile-up" and bg.bit_depth_from == "container" and bg.bit_depth == 16
            and float(bg.shots.max()) <= shots.saturation)


def _model_rule(threshold, ana: dict, mean_img: np.ndarray, smooth_px: float, where: str, name: str):
    """The threshold rule and analysis keywords of the models' images: the measurement's rule, or
    for an absolute threshold (counts) ``fraction_of_max`` at the fraction of the blurred
    measured average's peak that the threshold is (one number cannot be counts and radiance)."""
    if isinstance(threshold, str):
        return threshold, ana
    peak = float(_analysis.smoothed(mean_img, smooth_px).max())
    if not float(threshold) <= peak:
        raise CompareError(f"{name} {threshold:g}: above the peak of the average of the shots at {where}, "
                           f"{peak:.4g} counts after background subtraction and the {smooth_px:g}-px blur: no "
                           "spray region; give a threshold in counts below it, or a rule")
    return "fraction_of_max", dict(ana, fraction=float(threshold) / peak)


def _liquid_start_m(sc, cloud) -> float:
    """Axial distance from the injector where the CFD's liquid starts (m; 0 where it cannot tell:
    the placement or the cloud's mass is for the comparison to report)."""
    try:
        g = _scene.place(sc, cloud, check=False)
        return float(liquid_penetration(cloud, CFD_START_MASS_FRACTION, origin=g.origin, axis=g.e_axis))
    except ValueError:
        return 0.0


def _at_edge(m) -> bool:
    return "tip at image edge" in (m.flag or "")


def _placement_error(exc: Exception, sc, cloud, cal, shape, m_avg, where: str) -> CompareError:
    """The error of a scene camera, made from the calibration, that sees none of the CFD spray:
    naming the pixel size when the measured spray's length at it is far from the CFD's."""
    rows, cols = shape
    view = (f"{cols}x{rows} px of {cal.pixel_size_m * 1e3:.4g} mm, injector at (row {cal.injector_px[0]:g}, "
            f"col {cal.injector_px[1]:g})")
    # the scene's advice names keys that compare set itself; the snapshot is named by the time
    reason = str(exc).split("; check ")[0].removeprefix(f"{cloud.source}: ")
    hint = ""
    if m_avg.found:
        try:
            g = _scene.place(sc, cloud, check=False)
            cfd = float(liquid_penetration(cloud, 0.99, origin=g.origin, axis=g.e_axis))
            hint = pixel_size_hint(m_avg.penetration_m / cfd if cfd > 0 else float("nan"), cal,
                                   f"the CFD's {cfd * 1e3:.3g} mm (99 % liquid mass)", _at_edge(m_avg))
        except ValueError:  # no penetration to compare with: the plain message
            hint = ""
    n = cal.names
    if hint:  # the hint says what to do; the scene's numbers for that camera only lengthen it
        reason = reason.split(" (")[0]
    return CompareError(f"{where}: the calibration's camera ({view}) sees none of the CFD spray "
                        f"({reason}); " + (hint or f"check {n['pixel_size_m']} and {n['injector_px']}, and "
                                                   f"[placement] and [sheet] of the scene {sc.source}"))


def nan_row(**kw) -> dict:
    row = {k: float("nan") for k in ROW_COLUMNS}
    row.update(flag="", boundary_found=False, n_shots=0, saturated_shots=0, calibration_failed=False)
    row.update(kw)
    return row


def compare(case, measurement: Measurement, out_dir=None, *, scene=None,
            models: Sequence[str] | None = None, threshold: str | float = _analysis.DEFAULT_RULE,
            fraction: float | None = None, smooth_px: float = 2.0, spp: int | None = None,
            quick_spp: int | None = None, seed: int | None = None, reference: str | None = None,
            figures: bool = True, command: str = "", names: dict | None = None,
            cfd_penetration_u_m: float | None = None, cfd_cone_u_deg: float | None = None,
            cli_overrides: dict | None = None) -> CompareResult:
    """Compare ``case`` with ``measurement`` (see the module docstring).

    Parameters
    ----------
    case : a case path or a :class:`mitsuspray.io` case object (``.times``, ``.snapshot(t)``).
    measurement : :class:`Measurement` (:func:`measurement_from_pattern`, :func:`load_measurement`).
    out_dir : folder for the CSV, JSON, figures and report (None: nothing written).
    scene : SceneSpec or path (default: the paper's); its camera is replaced by the calibration's.
    models : registered model names (default: the registry's :data:`COMPARE_SET` set).
    threshold, fraction, smooth_px : the analysis rule, identical for measurement and models. An
        absolute ``threshold`` is in counts (after background subtraction) and applies to the
        shots; the models' images are in other units (radiance, mass per pixel), so at each time
        they are thresholded at the fraction of their own peak that it is of the (blurred)
        average of the shots: the same relative level, flagged. A threshold above that peak is
        an error naming it.
    spp, quick_spp, seed : render settings passed to the pipeline.
    reference : the model the calibration check registers (default: the registry's reference
        if run, else the first absolute-radiance model run in the registry's order, else the
        first image model).
    names : what to call the keywords in messages (the CLI: ``{"smooth_px": "--smooth-px"}``).
    cfd_penetration_u_m, cfd_cone_u_deg : the stated standard uncertainty of the CFD's
        penetration (m) and cone angle (deg), if any: part of the model side of ``z`` (see
        :func:`model_u`).
    cli_overrides : the scene keys the command line replaced and their values
        (``{"integrator.spp": 64}``), recorded in ``compare.json``.
    """
    for key, v in (("cfd_penetration_u_m", cfd_penetration_u_m), ("cfd_cone_u_deg", cfd_cone_u_deg)):
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise CompareError(f"{(names or {}).get(key, key)}: must be an uncertainty >= 0, got {v!r}")
    names = {"smooth_px": "smooth_px", "bit_depth": "the measurement's bit_depth", "threshold": "threshold",
             **(names or {})}
    try:
        _analysis.check_threshold(threshold, fraction)
    except _analysis.ImageAnalysisError as exc:
        raise CompareError(f"{names['threshold']}: {exc}") from None
    spp, quick_spp = check_count(spp, "spp", maximum=MAX_SPP), check_count(quick_spp, "quick_spp", maximum=MAX_SPP)
    t_start = time.perf_counter()
    if out_dir is not None:
        check_output_files(out_dir, COMPARE_FILES, (names or {}).get("out_dir", "out_dir"))
    sc0 = _scene.as_scene(scene)
    cs = _io.read_case(case) if isinstance(case, (str, os.PathLike)) else case
    models = _models.names(COMPARE_SET) if models is None else tuple(models)
    if not models:
        raise CompareError("no models given")
    if reference is not None and reference not in models:
        raise CompareError(f"reference {reference!r} is not one of the models run {list(models)}")
    cal = measurement.calibration
    cfd_times = [match_time(t, cs.times) for t in measurement.times_s]
    check_frame_memory(measurement, sc0.grid.memory_limit_bytes, f"grid.memory_limit_MB of {sc0.source}")

    background = None
    if measurement.background is not None:
        bg = _frames.read_shot_set([measurement.background], bit_depth=measurement.bit_depth)
        background = bg.shots.mean(axis=0)
        bg_name = str(measurement.background)
    rows, shot_rows, flags = [], [], []
    images, meas_all = {}, {}
    reg_rows, axis_store = [], []
    shape0 = None
    ana = dict(fraction=fraction, smooth_px=smooth_px)
    for t, t_cfd, files in zip(measurement.times_s, cfd_times, measurement.shots):
        shots = _frames.read_shot_set(list(files), bit_depth=measurement.bit_depth)
        shape = shots.shots.shape[1:]
        if shape0 is None:
            shape0 = shape
            cal.check_in_frame(shape, f"the images ({shots.sources[0]})")
            try:
                _analysis.check_smooth_px(smooth_px, shape, names["smooth_px"], f"the frames of {shots.sources[0]}")
            except _analysis.ImageAnalysisError as exc:
                raise CompareError(str(exc)) from None
        elif shape != shape0:
            raise CompareError(f"{shots.sources[0]}: frames of {shape[1]}x{shape[0]} px differ from the "
                               f"earlier times' {shape0[1]}x{shape0[0]} px")
        if background is not None and background.shape != shape:
            raise CompareError(f"{bg_name}: background of {background.shape[1]}x{background.shape[0]} px "
                               f"differs from the shots' {shape[1]}x{shape[0]} px ({shots.sources[0]})")
        if background is not None and bg.bit_depth != shots.bit_depth and not _same_camera(bg, shots):
            # counts of another ADC range: subtracting them is no background subtraction at all
            raise CompareError(f"{bg_name}: bit depth {bg.bit_depth or 'float'} differs from the shots' "
                               f"{shots.bit_depth or 'float'} ({shots.sources[0]})"
                               + (f" (read from their pile-up at the top; give {names['bit_depth']} to override)"
                                  if shots.bit_depth_from == "pile-up" else ""))
        if shots.bit_depth_from == "pile-up":
            flags.append(f"t = {t:g} s: bit depth {shots.bit_depth} inferred: {shots.sources[0]}"
                         + (f" and {len(shots) - 1} more" if len(shots) > 1 else "")
                         + f" state no bit depth, and {int(shots.saturated_px.sum())} px sit at {shots.saturation:g} "
                         f"= 2**{shots.bit_depth} - 1 in a 16-bit container (a {shots.bit_depth}-bit camera's "
                         f"saturation); give {names['bit_depth']} to override")
        frame = cal.frame(shape)
        raw_max = shots.shots.reshape(len(shots), -1).max(axis=1)
        for k, shot in enumerate(shots.shots):  # in place: one float64 array per shot in all
            shot -= background if background is not None else border_median(shot)
            s = shot
            peak, noise = signal_to_noise(s, smooth_px)
            if float(s.max()) <= 0.0 or not peak > DARK_SNR * noise:
                if background is not None:  # a background on another scale, not a dark shot
                    background_mismatch(s, noise, bg_name, shots.sources[k])
                if float(s.max()) <= 0.0:
                    raise CompareError(f"{shots.sources[k]}: no light above the background (max "
                                       f"{s.max():g} after subtraction): an all-dark shot")
                raise CompareError(f"{shots.sources[k]}: no spray above the noise (peak {peak:.3g} "
                                   f"counts after background subtraction and the {smooth_px:g}-px blur, "
                                   f"noise {noise:.3g} rms): an all-dark shot; remove it")
        sub = shots.shots
        mean_img = _analysis.ensemble_average(sub)
        where = f"t = {t:g} s ({shots.sources[0]}" + (f" and {len(sub) - 1} more" if len(sub) > 1 else "") + ")"
        check_spray(mean_img, smooth_px, where)
        m_avg = _analysis.analyse_image(mean_img, frame, threshold, keep_mask=True, **ana)
        level = residual_background(mean_img)
        if background is not None and m_avg.found and abs(level) > BACKGROUND_LEFT[1] * m_avg.threshold:
            raise CompareError(
                f"{bg_name}: after subtracting it the spray-free border of {where} sits at {level:+.4g} "
                f"counts, {abs(level) / m_avg.threshold:.2g} x the threshold ({m_avg.threshold:.4g}; at most "
                f"{BACKGROUND_LEFT[1]:g} x): the background does not match the shots (another bit depth, "
                "gain or exposure?) and would move the boundary")
        cloud = cs.snapshot(t_cfd)
        check_near_injector(m_avg, cal, where, _liquid_start_m(sc0, cloud) / cal.pixel_size_m)
        m_rule, m_ana = _model_rule(threshold, ana, mean_img, smooth_px, where, names["threshold"])
        if m_rule != threshold:
            flags.append(f"t = {t:g} s: threshold {threshold:g} counts = {m_ana['fraction']:.4g} x the peak of the "
                         "average of the shots; the models are thresholded at that fraction of their own peak")
        per = [_analysis.analyse_image(s, frame, threshold, **ana) for s in sub]
        pens = np.array([m.penetration_m for m in per])
        cones = np.array([m.cone_angle_deg for m in per])
        for k, m in enumerate(per):
            f = m.flag
            if shots.saturated_px[k] > 0:
                f = "; ".join(x for x in (f"saturated: {int(shots.saturated_px[k])} px at "
                                          f"{shots.saturation:g} counts", f) if x)
            shot_rows.append({"time_s": t, "shot": k, "file": shots.sources[k],
                              "penetration_m": m.penetration_m, "cone_angle_deg": m.cone_angle_deg,
                              "saturated_px": int(shots.saturated_px[k]), "max_counts": float(raw_max[k]),
                              "boundary_found": m.found, "flag": f})
        n = len(per)
        ok_p = pens[np.isfinite(pens)]
        ok_c = cones[np.isfinite(cones)]
        s_p = float(np.std(ok_p, ddof=1)) if ok_p.size > 1 else float("nan")
        s_c = float(np.std(ok_c, ddof=1)) if ok_c.size > 1 else float("nan")
        b_p, b_c = bootstrap(sub, frame, threshold, ana)
        res_px = cal.pixel_size_m / math.sqrt(12.0)
        u_p = math.hypot(b_p, res_px) if np.isfinite(b_p) else res_px
        # cone-angle resolution: one pixel (rectangular) on each side at the cone distance
        L = m_avg.cone_distance_m
        res_c = (math.degrees(cal.pixel_size_m / L) / math.sqrt(12.0) * math.sqrt(2.0)
                 if L and L > 0 else float("nan"))
        u_c = math.hypot(b_c, res_c) if np.isfinite(b_c) else res_c
        n_sat = int((shots.saturated_px > 0).sum())
        mflags = [m_avg.flag] if m_avg.flag else []
        if n_sat:
            msg = (f"t = {t:g} s: {n_sat} of {n} shots saturated (up to {int(shots.saturated_px.max())} px "
                   f"at {shots.saturation:g} counts); intensities there are clipped")
            mflags.append(f"{n_sat} of {n} shots saturated")
            flags.append(msg)
        if background is None:
            mflags.append("no background frame: border median subtracted")
        elif m_avg.found and abs(level) > BACKGROUND_LEFT[0] * m_avg.threshold:
            mflags.append(f"background left: {level:+.3g} counts in the spray-free border "
                          f"({abs(level) / m_avg.threshold:.2g} x the threshold)")
        rows.append(nan_row(time_s=t, cfd_time_s=t_cfd, source="measurement",
                             penetration_m=m_avg.penetration_m, penetration_u_m=u_p,
                             penetration_shot_std_m=s_p, penetration_u_stat_m=b_p,
                             cone_angle_deg=m_avg.cone_angle_deg,
                             cone_angle_u_deg=u_c, cone_angle_shot_std_deg=s_c, n_shots=n,
                             saturated_shots=n_sat, boundary_found=m_avg.found, flag="; ".join(mflags)))
        images[t] = {"measurement": mean_img}
        meas_all[t] = {"measurement": m_avg}

        # -- models on the calibration's camera
        sc, gm = scene_for_calibration(sc0, cal, shape)
        # a sampled model (a render) is run as two independent halves of its samples: their
        # average is the image compared, their difference its own noise (split_noise)
        full = sc.integrator.spp if spp is None else spp
        quick = sc.render.quick_spp if quick_spp is None else quick_spp
        split = min(int(full), int(quick)) >= 2
        (f1, f2), (q1, q2) = half_counts(full), half_counts(quick)
        seed0 = int(sc.integrator.seed if seed is None else seed)
        try:  # the pipeline knows the model names (unknown ones are its error)
            res = _pipeline.run_snapshot(cloud, sc, models, threshold=m_rule, fraction=m_ana["fraction"],
                                         smooth_px=smooth_px, spp=f1 if split else full,
                                         quick_spp=q1 if split else quick, seed=seed0, on_error="row")
            sampled = [m for m in models if m in res.images and res.row(m)["spp"] > 0]
            halves = {}
            if split and sampled:
                res2 = _pipeline.run_snapshot(cloud, sc, sampled, threshold=m_rule, fraction=m_ana["fraction"],
                                              smooth_px=smooth_px, spp=f2, quick_spp=q2,
                                              seed=(seed0 + NOISE_SEED_OFFSET) % (1 << 32), on_error="row")
                for m in sampled:
                    if m in res2.images:
                        n1, n2 = int(res.row(m)["spp"]), int(res2.row(m)["spp"])
                        h1, h2 = res.images[m], res2.images[m]
                        halves[m] = (h1, h2, n1, n2)
                        res.images[m] = (n1 * h1 + n2 * h2) / (n1 + n2)
        except _pipeline.PipelineError as exc:
            raise CompareError(f"--models: {exc}") from None
        except _scene.SceneError as exc:  # the camera compare made from the calibration sees no spray
            raise _placement_error(exc, sc, cloud, cal, shape, m_avg, f"t = {t:g} s") from None
        if reference is None:
            reference = _reference_among(res.images, models)
        for model in models:
            prow = res.row(model)
            row = nan_row(time_s=t, cfd_time_s=t_cfd, source=model, flag=prow.get("flag", ""))
            if model in res.images:
                img = to_measurement_grid(res.images[model], cal, gm, shape)
                mm = _analysis.analyse_image(img, frame, m_rule, **m_ana)
                images[t][model] = img
                meas_all[t][model] = mm
                errs = _analysis.image_errors(img, mean_img) if mean_img.max() > 0 and img.max() > 0 else {}
                row.update(penetration_m=mm.penetration_m, cone_angle_deg=mm.cone_angle_deg,
                           boundary_found=mm.found, flag=mm.flag or row["flag"],
                           nrmse=errs.get("nrmse", float("nan")))
                if model == reference:
                    reg = register(mean_img, img, cal.injector_px, smooth_px=smooth_px)
                    row.update(reg_scale=reg["scale"], reg_shift_row_px=reg["shift_px"][0],
                               reg_shift_col_px=reg["shift_px"][1])
                    tip = (m_avg.penetration_m / mm.penetration_m if m_avg.found and mm.found
                           and mm.penetration_m > 0 else float("nan"))
                    reg_rows.append({"time_s": t, **reg, "tip_ratio": tip,
                                     "measured_at_edge": _at_edge(m_avg), "reference_at_edge": _at_edge(mm)})
                    axis_store.append((t, mean_img, res.images[model], gm,
                                       principal_axis(mean_img, m_avg.mask, cal.injector_px)))
            else:  # raw_mass99 (no image) or a failed model
                row.update(penetration_m=prow["penetration_m"], cone_angle_deg=prow["cone_angle_deg"],
                           boundary_found=prow["boundary_found"])
            dp = row["penetration_m"] - m_avg.penetration_m
            sampled_model = model in sampled or _models.get(model).uses_mitsuba
            noise_p = noise_c = float("nan") if sampled_model else 0.0
            if model in halves:
                h1, h2, n1, n2 = halves[model]
                a1, a2 = (_analysis.analyse_image(to_measurement_grid(h, cal, gm, shape), frame, m_rule, **m_ana)
                          for h in (h1, h2))
                noise_p = split_noise(a1.penetration_m, a2.penetration_m, n1, n2)
                noise_c = split_noise(a1.cone_angle_deg, a2.cone_angle_deg, n1, n2)
            elif sampled_model:
                row["flag"] = "; ".join(x for x in (row["flag"], "its own sampling noise is not estimated "
                                                    "(not in u_model)") if x)
            has_img = model in res.images
            um = model_u(res_px if has_img else 0.0, res_c if has_img else 0.0, noise_p, noise_c,
                         cfd_penetration_u_m, cfd_cone_u_deg)
            row.update(um)
            row.update(penetration_dev_m=dp,
                       penetration_dev_rel=dp / m_avg.penetration_m if m_avg.found else float("nan"),
                       penetration_z=dp / math.hypot(u_p, um["model_penetration_u_m"]),
                       cone_angle_dev_deg=row["cone_angle_deg"] - m_avg.cone_angle_deg,
                       cone_angle_z=(row["cone_angle_deg"] - m_avg.cone_angle_deg)
                       / math.hypot(u_c, um["model_cone_angle_u_deg"]))
            rows.append(row)

    check = calibration_check(reg_rows, cal, reference, shape0)
    if check.get("status") in ("suspect", "not usable") and axis_store:
        check = axis_hypotheses(axis_store, cal, shape0, smooth_px, reference, check)
    status = check.get("status", "passed")
    if status != "passed":
        flags.insert(0, check["message"])
        failed = status in CALIBRATION_FAILED or bool(check.get("pixel_size_likely"))
        why = " (the tip lengths point at the pixel size)" if status not in CALIBRATION_FAILED else ""
        mark = (f"calibration check {status}{why}: z not given (calibration failed); the deviation includes "
                "the calibration's error, not the model's alone" if failed else
                f"calibration check {status}: the calibration is unchecked, the deviation and z may "
                "include its error")
        for r in rows:
            if r["source"] != "measurement":
                r["flag"] = "; ".join(x for x in (mark, r["flag"]) if x)
                if failed:
                    r.update(calibration_failed=True, penetration_z=float("nan"), cone_angle_z=float("nan"))
    result = CompareResult(rows=rows, shot_rows=shot_rows, calibration_check=check, images=images,
                           measurements=meas_all, flags=flags)
    if out_dir is not None:
        write_outputs(result, Path(out_dir), measurement, models, reference, figures,
                       command=command, seconds=time.perf_counter() - t_start,
                       cli_overrides=dict(cli_overrides or {}),
                       analysis={"threshold": threshold, "fraction": fraction, "smooth_px": smooth_px})
    return result
