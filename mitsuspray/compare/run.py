"""The comparison itself: :func:`compare`, per measurement time, every model against the shots."""

from __future__ import annotations

import math
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np

from mitsuspray import _lazy
from mitsuspray import analysis as _analysis
from mitsuspray import io as _io
from mitsuspray import models as _models
from mitsuspray import pipeline as _pipeline
from mitsuspray import scene as _scene
from mitsuspray._checks import check_count
from mitsuspray.compare.calibration import (CALIBRATION_TOLERANCE, Calibration, CompareError, scene_for_calibration,
                          to_measurement_grid)
from mitsuspray.compare.measurement import Measurement
from mitsuspray.compare.outputs import ROW_COLUMNS, CompareResult, write_outputs
from mitsuspray.compare.registration import register
from mitsuspray.instrument import frames as _frames
from mitsuspray.io.times import nearest_time_index

ndimage = _lazy.load("scipy.ndimage")

__all__ = ["COMPARE_SET", "BOOTSTRAP_RESAMPLES", "DARK_SNR", "bootstrap",
           "signal_to_noise", "border_median", "match_time", "nan_row", "compare",
           "calibration_check", "residual_background", "check_spray", "check_near_injector",
           "noise_peak", "MEAN_SNR", "BACKGROUND_LEFT",
           "REG_MAX_NRMSE", "model_u", "split_noise", "half_counts", "NOISE_SEED_OFFSET",
           "CALIBRATION_FAILED", "WORK_BYTES_PER_PX", "check_frame_memory",
           "REG_SCALE_RANGE", "REG_MIN_GAIN", "registration_problem", "principal_axis",
           "axis_hypotheses", "NEAR_FRACTION", "NEAR_MIN_PX", "FREE_PERCENTILE"]


#: The models compared with the measurement: the pipeline's default list (the one place this
#: module takes model names from).
#: The registry's default set that ``compare`` runs (every model with an image of the camera).
COMPARE_SET = "pipeline"


#: Bootstrap resamples of the shots for the uncertainty of the ensemble-average analysis.
BOOTSTRAP_RESAMPLES = 100


def bootstrap(sub: list, frame, threshold, ana: dict, n_boot: int = BOOTSTRAP_RESAMPLES,
               seed: int = 0) -> tuple[float, float]:
    """Standard deviation of the penetration (m) and cone angle (deg) of the ensemble average
    over bootstrap resamples of the shots (Efron & Tibshirani 1993): the statistical
    uncertainty of the analysed average, nonlinear threshold included.  NaN for one shot."""
    n = len(sub)
    if n < 2:
        return float("nan"), float("nan")
    stack = np.asarray(sub)  # the shot stack itself (no copy) or a list of shots
    rng = np.random.default_rng(seed)
    pen, cone = [], []
    for _ in range(int(n_boot)):
        idx = rng.integers(0, n, n)
        m = _analysis.analyse_image(stack[idx].mean(axis=0), frame, threshold, **ana)
        pen.append(m.penetration_m)
        cone.append(m.cone_angle_deg)
    pen, cone = np.array(pen), np.array(cone)
    sd = lambda v: float(np.std(v[np.isfinite(v)], ddof=1)) if np.isfinite(v).sum() > 1 else float("nan")  # noqa: E731
    return sd(pen), sd(cone)


#: A shot whose (blurred, background-subtracted) peak is below this many times the noise of
#: its border is refused as all-dark (chosen: a 5 %-of-max boundary would then lie in noise).
DARK_SNR = 5.0


def signal_to_noise(img: np.ndarray, smooth_px: float) -> tuple[float, float]:
    """Peak of the blurred image and the robust rms noise of its blurred border ring (1.4826
    x the median absolute deviation: the spray may touch the border)."""
    sm = ndimage.gaussian_filter(img, smooth_px, mode="nearest") if smooth_px else img
    ring = np.concatenate([sm[0], sm[-1], sm[1:-1, 0], sm[1:-1, -1]])
    noise = 1.4826 * float(np.median(np.abs(ring - np.median(ring))))
    return float(sm.max()), noise


#: Bytes per frame pixel that a comparison needs besides the frames themselves (float64, 8 B per
#: pixel and frame): the average, blurred copies, masks and labels of the analysis, the models'
#: images and their re-gridding (a 4096^2 frame cost ~170 B per pixel).
WORK_BYTES_PER_PX = 200


def check_frame_memory(measurement: Measurement, limit_bytes: int, limit_name: str) -> None:
    """Before decoding any frame: error naming the file when the frames a time (with the
    background) declares would need more than ``limit_bytes``."""
    bg_n = 0
    if measurement.background is not None:
        d = _frames.declared_shape(measurement.background)
        bg_n = d[0] if d else 0
        if d is not None:
            _memory_bound(d[1], d[2], d[0], 0, str(measurement.background), limit_bytes, limit_name)
    for files in measurement.shots:
        n, first = 0, None
        for f in files:
            d = _frames.declared_shape(f)
            if d is None:
                continue
            first = first or (d, f)
            n += d[0]
        if first is not None:
            (_, rows, cols), f = first
            _memory_bound(rows, cols, n, bg_n, str(f), limit_bytes, limit_name)


def _memory_bound(rows, cols, n, bg_n, name, limit_bytes, limit_name) -> None:
    need = int(rows) * int(cols) * (8 * (int(n) + int(bg_n)) + WORK_BYTES_PER_PX)
    if need > limit_bytes:
        raise CompareError(f"{name}: declares {cols}x{rows} px frames ({n} at this time"
                           + (f", {bg_n} background" if bg_n else "") + f"); comparing them needs about "
                           f"{need / 2**20:.4g} MiB, above {limit_name} = {limit_bytes / 2**20:.4g} MiB; "
                           "crop or bin the frames, or raise the limit")


def model_u(res_p_m: float, res_c_deg: float, noise_p_m: float, noise_c_deg: float,
            cfd_p_m: float | None, cfd_c_deg: float | None) -> dict:
    """The model side of ``z``, by component, and their quadrature sums.

    Parameters
    ----------
    res_p_m, res_c_deg : resolution of the model's image on the measurement grid: one pixel as
        a rectangular distribution (GUM 4.3.7, as the measurement's), m and deg; 0 for a model
        without image.
    noise_p_m, noise_c_deg : the model's own noise on its penetration (m) and cone angle (deg):
        0 for a deterministic model, :func:`split_noise` for a sampled one, NaN when it could not
        be estimated (then left out of the sum, and the row says so).
    cfd_p_m, cfd_c_deg : the stated standard uncertainty of the CFD's penetration (m) and cone
        angle (deg), or None.

    Returns
    -------
    dict
        ``model_penetration_u_{res,noise,cfd}_m`` and ``model_cone_angle_u_{res,noise,cfd}_deg``
        (the components; NaN where not given or not estimated), ``model_penetration_u_m`` and
        ``model_cone_angle_u_deg`` (their quadrature sum over the finite ones).
    """
    nan = float("nan")
    parts_p = (res_p_m, noise_p_m, nan if cfd_p_m is None else cfd_p_m)
    parts_c = (res_c_deg, noise_c_deg, nan if cfd_c_deg is None else cfd_c_deg)
    q = lambda v: math.sqrt(sum(x * x for x in v if math.isfinite(x)))  # noqa: E731
    out = {f"model_penetration_u_{k}_m": float(v) for k, v in zip(("res", "noise", "cfd"), parts_p)}
    out.update({f"model_cone_angle_u_{k}_deg": float(v) for k, v in zip(("res", "noise", "cfd"), parts_c)})
    out.update(model_penetration_u_m=q(parts_p), model_cone_angle_u_deg=q(parts_c))
    return out


#: Calibration-check statuses that say the calibration is wrong (a pixel size, injector or axis
#: that the reference image does not fit): the model rows then give no ``z``. A check that is
#: "not usable" says nothing either way, and ``z`` stays (flagged).
CALIBRATION_FAILED = ("suspect", "axis")


#: Seed of the second half of a sampled model's render: the stated seed plus this (mod 2^32),
#: far from the seed + 1 of the quick render, so the halves are independent of every other image.
NOISE_SEED_OFFSET = 1 << 31


def half_counts(n: int) -> tuple[int, int]:
    """Samples per pixel of the two halves a sampled model's render is split into."""
    return (int(n) + 1) // 2, int(n) // 2


def split_noise(x1: float, x2: float, n1: int, n2: int) -> float:
    """Standard uncertainty of a quantity read from the average of two independent renders of
    ``n1`` and ``n2`` samples per pixel, from its values ``x1``, ``x2`` on each.

    Parameters
    ----------
    x1, x2 : the quantity (penetration, cone angle) analysed on each half.
    n1, n2 : samples per pixel of each half.

    Returns
    -------
    float
        ``|x1 - x2| sqrt(n1 n2) / (n1 + n2)``: with a variance c / n per render of n samples,
        var(x1 - x2) = c (1/n1 + 1/n2) and the n1 + n2 sample average has c / (n1 + n2); for
        equal halves ``|x1 - x2| / 2``.  One degree of freedom (an estimate as uncertain as a
        single pair of renders allows); NaN when either value is not finite.
    """
    if not (math.isfinite(x1) and math.isfinite(x2)) or n1 < 1 or n2 < 1:
        return float("nan")
    return abs(x1 - x2) * math.sqrt(n1 * n2) / (n1 + n2)


def border_ring(img: np.ndarray) -> np.ndarray:
    return np.concatenate([img[0], img[-1], img[1:-1, 0], img[1:-1, -1]])


#: The share of the border ring that may be spray when its level is read: the spray-free level
#: is the ring's 25th percentile (a spray may cross three quarters of the border).
FREE_PERCENTILE = 25.0


def residual_background(img: np.ndarray) -> float:
    """Level of the spray-free region of a background-subtracted image: the
    :data:`FREE_PERCENTILE` th percentile of its border ring (0 when the background matches)."""
    return float(np.percentile(border_ring(img), FREE_PERCENTILE))


def background_mismatch(s: np.ndarray, noise: float, bg_name: str, shot_name: str) -> None:
    """Error naming the background when, after subtracting it, the spray-free border of a shot
    sits far (> :data:`DARK_SNR` x its noise) from zero: a background on another scale."""
    level = residual_background(s)
    if abs(level) > DARK_SNR * max(noise, 1e-300):
        raise CompareError(f"{bg_name}: after subtracting it the spray-free border of {shot_name} sits at "
                           f"{level:+.4g} counts ({abs(level) / max(noise, 1e-300):.3g} x its noise {noise:.3g} "
                           "rms): the background does not match the shots (another bit depth, gain or "
                           "exposure?)")


def noise_peak(n_px: int) -> float:
    """How many rms the largest of ``n_px`` pixels of pure (blurred) noise reaches, with a margin
    of 2 rms: sqrt(2 ln n) + 2 (the extreme of n Gaussian values; blurring only lowers it)."""
    return math.sqrt(2.0 * math.log(max(int(n_px), 2))) + 2.0


#: Background left after subtraction in the spray-free border of the average, as a share of the
#: threshold (chosen): above the first the measurement row is flagged, above the second it is
#: an error naming the background (the boundary would lie at under half the intended level).
BACKGROUND_LEFT = (0.2, 0.5)


#: The average of the shots must peak at this many times its border noise (chosen: a boundary at
#: 5 % of the maximum then lies 1 rms above the noise; the low-light test frames reach 120).
MEAN_SNR = 20.0


def check_spray(mean_img: np.ndarray, smooth_px: float, where: str) -> None:
    """Error when the average of the shots holds no spray above the noise: its (blurred) peak
    below max(:data:`MEAN_SNR`, :func:`noise_peak`) x the robust noise of its border ring (sparse
    low-count noise passes the single-shot :data:`DARK_SNR` and was compared: "calibration check
    passed")."""
    peak, noise = signal_to_noise(mean_img, smooth_px)
    need = max(MEAN_SNR, noise_peak(mean_img.size))
    if not peak > need * noise:
        raise CompareError(f"{where}: no spray above the noise in the average of the shots (peak "
                           f"{peak:.3g} counts after the {smooth_px:g}-px blur, {peak / max(noise, 1e-300):.3g} "
                           f"x the border noise {noise:.3g} rms; {need:.3g} x is needed): frames without "
                           "spray cannot be compared")


#: The measured spray region must come within this share of its own far end of the stated
#: injector (or :data:`NEAR_MIN_PX`): a spray detached after the end of injection starts part
#: way down (flagged), a bright speck in a corner is no spray of that injector.
NEAR_FRACTION = 0.5
NEAR_MIN_PX = 10.0


def check_near_injector(m, cal: Calibration, where: str) -> None:
    """Error naming the injector argument when the measured spray region (``m.mask``) lies far
    from the stated injector: nearest point beyond max(:data:`NEAR_MIN_PX`,
    :data:`NEAR_FRACTION` x its farthest point)."""
    if not m.found or m.mask is None or not m.mask.any():
        return
    idx = np.argwhere(m.mask)
    d = np.hypot(idx[:, 0] + 0.5 - cal.injector_px[0], idx[:, 1] + 0.5 - cal.injector_px[1])
    near, far = float(d.min()), float(d.max())
    if near > max(NEAR_MIN_PX, NEAR_FRACTION * far):
        r, c = idx[int(np.argmin(d))]
        raise CompareError(
            f"{cal.names['injector_px']}: no spray near the stated injector at (row {cal.injector_px[0]:g}, "
            f"col {cal.injector_px[1]:g}) in {where}: the spray region found comes no closer than "
            f"{near:.0f} px (at row {r}, col {c}) and reaches {far:.0f} px; check the injector position "
            "and that the frames show the spray")


def border_median(img: np.ndarray) -> float:
    ring = np.concatenate([img[0], img[-1], img[1:-1, 0], img[1:-1, -1]])
    return float(np.median(ring))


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
            cfd_penetration_u_m: float | None = None, cfd_cone_u_deg: float | None = None) -> CompareResult:
    """Compare ``case`` with ``measurement`` (see the module docstring).

    Parameters
    ----------
    case : a case path or a :class:`mitsuspray.io` case object (``.times``, ``.snapshot(t)``).
    measurement : :class:`Measurement` (:func:`measurement_from_pattern`, :func:`load_measurement`).
    out_dir : folder for the CSV, JSON, figures and report (None: nothing written).
    scene : SceneSpec or path (default: the paper's); its camera is replaced by the calibration's.
    models : registered model names (default: the registry's :data:`COMPARE_SET` set).
    threshold, fraction, smooth_px : the analysis rule, identical for measurement and models.
    spp, quick_spp, seed : render settings passed to the pipeline.
    reference : the model the calibration check registers (default: the registry's reference
        if run, else the first absolute-radiance model run in the registry's order, else the
        first image model).
    names : what to call the keywords in messages (the CLI: ``{"smooth_px": "--smooth-px"}``).
    cfd_penetration_u_m, cfd_cone_u_deg : the stated standard uncertainty of the CFD's
        penetration (m) and cone angle (deg), if any: part of the model side of ``z`` (see
        :func:`model_u`).
    """
    for key, v in (("cfd_penetration_u_m", cfd_penetration_u_m), ("cfd_cone_u_deg", cfd_cone_u_deg)):
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise CompareError(f"{(names or {}).get(key, key)}: must be an uncertainty >= 0, got {v!r}")
    names = {"smooth_px": "smooth_px", **(names or {})}
    spp, quick_spp = check_count(spp, "spp"), check_count(quick_spp, "quick_spp")
    t_start = time.perf_counter()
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
        if background is not None and bg.bit_depth != shots.bit_depth:
            # counts of another ADC range: subtracting them is no background subtraction at all
            raise CompareError(f"{bg_name}: bit depth {bg.bit_depth or 'float'} differs from the shots' "
                               f"{shots.bit_depth or 'float'} ({shots.sources[0]})")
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
        check_near_injector(m_avg, cal, where)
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
        cloud = cs.snapshot(t_cfd)
        # a sampled model (a render) is run as two independent halves of its samples: their
        # average is the image compared, their difference its own noise (split_noise)
        full = sc.integrator.spp if spp is None else spp
        quick = sc.render.quick_spp if quick_spp is None else quick_spp
        split = min(int(full), int(quick)) >= 2
        (f1, f2), (q1, q2) = half_counts(full), half_counts(quick)
        seed0 = int(sc.integrator.seed if seed is None else seed)
        try:  # the pipeline knows the model names (unknown ones are its error)
            res = _pipeline.run_snapshot(cloud, sc, models, threshold=threshold, fraction=fraction,
                                         smooth_px=smooth_px, spp=f1 if split else full,
                                         quick_spp=q1 if split else quick, seed=seed0, on_error="row")
            sampled = [m for m in models if m in res.images and res.row(m)["spp"] > 0]
            halves = {}
            if split and sampled:
                res2 = _pipeline.run_snapshot(cloud, sc, sampled, threshold=threshold, fraction=fraction,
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
        if reference is None:
            reference = _reference_among(res.images, models)
        for model in models:
            prow = res.row(model)
            row = nan_row(time_s=t, cfd_time_s=t_cfd, source=model, flag=prow.get("flag", ""))
            if model in res.images:
                img = to_measurement_grid(res.images[model], cal, gm, shape)
                mm = _analysis.analyse_image(img, frame, threshold, **ana)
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
                    reg_rows.append({"time_s": t, **reg, "tip_ratio": tip})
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
                a1, a2 = (_analysis.analyse_image(to_measurement_grid(h, cal, gm, shape), frame, threshold, **ana)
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
        failed = status in CALIBRATION_FAILED
        mark = (f"calibration check {status}: z not given (calibration failed); the deviation includes "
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
                       analysis={"threshold": threshold, "fraction": fraction, "smooth_px": smooth_px})
    return result


#: A registration is usable when its fit leaves at most this NRMSE (least-squares gain: 1 means
#: the model explains nothing of the measured image; the test renders fit at 0.02-0.1, a wrong
#: spray axis left 0.99), its scale lies in :data:`REG_SCALE_RANGE`, its fitted injector in the
#: frame, and a fit beyond the tolerances lowers the NRMSE to under :data:`REG_MIN_GAIN` x the
#: unmoved one (chosen).
REG_MAX_NRMSE = 0.5
REG_SCALE_RANGE = (0.5, 2.0)
REG_MIN_GAIN = 0.8


def registration_problem(r: dict, cal: Calibration, shape=None) -> str:
    """Why the registration ``r`` (:func:`register`'s result) says nothing of the calibration,
    or "" when it is usable (see :data:`REG_MAX_NRMSE`)."""
    scale, sh = r["scale"], r["shift_px"]
    a, b = r.get("nrmse_after", float("nan")), r.get("nrmse_before", float("nan"))
    if not (np.isfinite(scale) and np.isfinite(sh).all() and np.isfinite(a)):
        return "the registration failed (a blank image)"
    if a > REG_MAX_NRMSE:
        return (f"the best fit leaves NRMSE {a:.2f} (usable up to {REG_MAX_NRMSE:g}): the {{ref}} image does "
                "not match the measured one")
    lo, hi = REG_SCALE_RANGE
    if not lo <= scale <= hi:
        return f"the fitted scale {scale:.3g} lies outside {lo:g}..{hi:g}"
    if shape is not None:
        rr, cc = cal.injector_px[0] + sh[0], cal.injector_px[1] + sh[1]
        if not (0.0 <= rr <= shape[0] and 0.0 <= cc <= shape[1]):
            return (f"the fitted injector (row {rr:.1f}, col {cc:.1f}) lies outside the {shape[1]}x{shape[0]} px "
                    "frame")
    tol = CALIBRATION_TOLERANCE
    moved = abs(scale - 1.0) > tol["scale"] or float(np.hypot(*sh)) > tol["shift_px"]
    if moved and not a < REG_MIN_GAIN * b:
        return f"the fit is no better than none (NRMSE {b:.2f} unmoved, {a:.2f} fitted)"
    return ""


def principal_axis(img: np.ndarray, mask, injector_px) -> tuple[float, float] | None:
    """Unit (d_row, d_col) of the measured spray: the principal direction of the intensity in
    ``mask`` about the injector (second moments), pointing away from it; None without a region."""
    if mask is None or not mask.any():
        return None
    idx = np.argwhere(mask)
    w = np.clip(img[mask], 0.0, None)
    if not w.sum() > 0:
        return None
    d = idx + 0.5 - np.asarray(injector_px, float)
    m = (d * w[:, None]).T @ d / w.sum()
    v = np.linalg.eigh(m)[1][:, -1]
    if float(w @ (d @ v)) < 0:
        v = -v
    return float(v[0]), float(v[1])


def axis_hypotheses(store: list, cal: Calibration, shape, smooth_px: float, reference, stated: dict) -> dict:
    """Register the reference image laid along other spray axes -- the four pixel directions and
    the measured principal axis of each time -- and, when one fits (usable, NRMSE under
    :data:`REG_MIN_GAIN` x the stated axis's), the check naming the axis; else ``stated``."""
    a0 = np.array(cal.axis_px)
    hyps: list[np.ndarray] = []
    for h in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] + [x[4] for x in store if x[4] is not None]:
        h = np.asarray(h, float) / np.hypot(*h)
        if float(h @ a0) > math.cos(math.radians(5.0)) or any(float(h @ g) > math.cos(math.radians(5.0))
                                                             for g in hyps):
            continue
        hyps.append(h)
    stated_nrmse = float(np.median([r["nrmse_after"] for r in stated.get("per_time", [])] or [np.nan]))
    best = None
    for h in hyps:
        cal_h = replace(cal, axis_px=(float(h[0]), float(h[1])))
        regs = [register(mean_img, to_measurement_grid(canon, cal_h, gm, shape), cal.injector_px,
                         smooth_px=smooth_px) for _, mean_img, canon, gm, _ in store]
        if any(registration_problem(r, cal_h, shape) for r in regs):
            continue
        score = float(np.median([r["nrmse_after"] for r in regs]))
        if best is None or score < best[0]:
            best = (score, h, regs)
    if best is None or not (best[0] < REG_MIN_GAIN * stated_nrmse or not np.isfinite(stated_nrmse)):
        return stated
    score, h, regs = best
    n = cal.names
    msg = (f"calibration check: the spray runs along ({h[0]:+.3f}, {h[1]:+.3f}) (d_row, d_col), not the "
           f"stated ({a0[0]:+.3f}, {a0[1]:+.3f}): the {reference} image fits it with NRMSE {score:.2f}, the "
           f"stated axis with {stated_nrmse:.2f}; check {n['axis_px']} (penetrations and cone angles here are "
           "measured along the stated axis; pixel size and injector are checked once the axis is right)")
    out = dict(stated)
    out.update(status="axis", suspect=True, usable=True, axis_suspect=True, scale_suspect=False,
               shift_suspect=False, suggested_axis_px=[float(h[0]), float(h[1])], axis_nrmse=score,
               stated_axis_nrmse=stated_nrmse, axis_per_time=[{"time_s": x[0], **r} for x, r in zip(store, regs)],
               message=msg)
    out.pop("suggested_pixel_size_m", None)
    out.pop("suggested_injector_px", None)
    return out


def calibration_check(reg_rows: list[dict], cal: Calibration, reference, shape=None) -> dict:
    if not reg_rows:
        return {"reference": reference, "suspect": False, "usable": False, "status": "passed",
                "message": "no image model to register"}
    for r in reg_rows:
        r["problem"] = registration_problem(r, cal, shape).replace("{ref}", str(reference))
    scales = np.array([r["scale"] for r in reg_rows])
    shifts = np.array([r["shift_px"] for r in reg_rows])
    ok = np.array([not r["problem"] for r in reg_rows])
    if not ok.any():
        why = "; ".join(f"t = {r['time_s']:g} s: {r['problem']}" for r in reg_rows)
        return {"reference": reference, "suspect": False, "usable": False, "status": "not usable",
                "per_time": reg_rows, "tolerance": dict(CALIBRATION_TOLERANCE),
                "message": (f"calibration check not usable: the {reference} image does not register on the "
                            f"measurement ({why}); neither the pixel size nor the injector is checked")}
    scale = float(np.median(scales[ok]))
    shift = np.median(shifts[ok], axis=0)
    tol = CALIBRATION_TOLERANCE
    bad_scale = abs(scale - 1.0) > tol["scale"]
    bad_shift = float(np.hypot(*shift)) > tol["shift_px"]
    n = cal.names
    parts = []
    # a wrong pixel size magnifies the whole spray about the injector, its tip included; a
    # registration scale that the tips do not share comes from the brightness distribution
    tips = np.array([r.get("tip_ratio", float("nan")) for r in reg_rows], float)
    tip = float(np.median(tips[np.isfinite(tips)])) if np.isfinite(tips).any() else float("nan")
    unsupported = bad_scale and np.isfinite(tip) and abs(tip - 1.0) < 0.5 * abs(scale - 1.0)
    if unsupported:  # the shift is fitted with that scale: neither says anything of calibration
        bad_scale = bad_shift = False
        parts_note = (f"; the registration's scale {scale:.3f} and shift are no calibration error: the "
                      f"measured tip is {tip:.3f} x the {reference} image's, so the images differ in "
                      "how the light is spread over the spray, not in size")
    else:
        parts_note = ""
    if bad_scale:
        parts.append(f"the measured spray is {scale:.3f} x the {reference} image's size about the "
                     f"injector (pixel size {cal.pixel_size_m * 1e3:.4g} mm would be "
                     f"{cal.pixel_size_m / scale * 1e3:.4g} mm if the model were right; check "
                     f"{n['pixel_size_m']})")
    if bad_shift:
        parts.append(f"the measured spray is shifted by ({shift[0]:+.1f}, {shift[1]:+.1f}) px (rows, cols) "
                     f"from the {reference} image (injector at ({cal.injector_px[0] + shift[0]:.1f}, "
                     f"{cal.injector_px[1] + shift[1]:.1f}) px instead of the stated "
                     f"({cal.injector_px[0]:g}, {cal.injector_px[1]:g}); check {n['injector_px']})")
    msg = ("calibration check: " + "; ".join(parts) + f" (median over {int(ok.sum())} time(s); a "
           "model that is uniformly too long, too wide or displaced looks the same at one time, a "
           "calibration error shows at every time and for every model)") if parts else (
        f"calibration check passed: scale {scale:.3f}, shift ({shift[0]:+.1f}, {shift[1]:+.1f}) px "
        f"(tolerance {tol['scale']:g}, {tol['shift_px']:g} px)")
    msg += parts_note
    if not ok.all():
        msg += (" (registration not usable at " + "; ".join(f"t = {r['time_s']:g} s: {r['problem']}"
                                                             for r in reg_rows if r["problem"]) + ")")
    return {"reference": reference, "scale": scale, "shift_px": [float(shift[0]), float(shift[1])],
            "status": "suspect" if bad_scale or bad_shift else "passed", "usable": True,
            "per_time": reg_rows, "suspect": bool(bad_scale or bad_shift), "scale_suspect": bool(bad_scale),
            "shift_suspect": bool(bad_shift), "suggested_pixel_size_m": cal.pixel_size_m / scale,
            "suggested_injector_px": [cal.injector_px[0] + float(shift[0]), cal.injector_px[1] + float(shift[1])],
            "tolerance": dict(tol), "message": msg, "tip_ratio": tip, "scale_unsupported_by_tip": bool(unsupported)}
