"""Checks of the measured shots before they are compared: memory, darkness, background, spray
and injector (each error names the file or argument)."""

from __future__ import annotations

import math

import numpy as np

from mitsuspray import _lazy
from mitsuspray.compare.calibration import Calibration, CompareError
from mitsuspray.compare.measurement import Measurement
from mitsuspray.instrument import frames as _frames

ndimage = _lazy.load("scipy.ndimage")

__all__ = ["DARK_SNR", "signal_to_noise", "WORK_BYTES_PER_PX", "check_frame_memory", "border_ring",
           "FREE_PERCENTILE", "residual_background", "background_mismatch", "noise_peak", "BACKGROUND_LEFT",
           "MEAN_SNR", "check_spray", "NEAR_FRACTION", "NEAR_MIN_PX", "CFD_START_MASS_FRACTION",
           "check_near_injector", "border_median"]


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


#: The measured spray region must start within this share of its length of where the CFD's
#: liquid starts (or within :data:`NEAR_MIN_PX`): a bright speck in a corner is no spray of that
#: injector. After the end of injection the liquid leaves the nozzle and the spray starts part
#: way down (flagged); the CFD's own start (:data:`CFD_START_MASS_FRACTION`) allows for that.
NEAR_FRACTION = 0.5
NEAR_MIN_PX = 10.0
#: Where the CFD's liquid starts: the axial distance from the injector upstream of which this
#: share of the liquid mass lies (0 for a spray still attached to the nozzle).
CFD_START_MASS_FRACTION = 0.01


def check_near_injector(m, cal: Calibration, where: str, start_px: float = 0.0) -> None:
    """Error naming the injector argument when the measured spray region (``m.mask``) lies far
    from the stated injector: its nearest point beyond ``start_px`` (where the CFD's liquid
    starts along the axis, px; 0 before the end of injection) plus max(:data:`NEAR_MIN_PX`,
    :data:`NEAR_FRACTION` x its farthest point's distance beyond ``start_px``)."""
    if not m.found or m.mask is None or not m.mask.any():
        return
    idx = np.argwhere(m.mask)
    d = np.hypot(idx[:, 0] + 0.5 - cal.injector_px[0], idx[:, 1] + 0.5 - cal.injector_px[1])
    near, far = float(d.min()), float(d.max())
    start = float(start_px) if np.isfinite(start_px) and 0.0 < start_px < far else 0.0
    if near - start > max(NEAR_MIN_PX, NEAR_FRACTION * (far - start)):
        r, c = idx[int(np.argmin(d))]
        cfd = (f"; the CFD's liquid starts {start:.0f} px ({start * cal.pixel_size_m * 1e3:.3g} mm) from the "
               "injector" if start > 0 else "")
        raise CompareError(
            f"{cal.names['injector_px']}: no spray near the stated injector at (row {cal.injector_px[0]:g}, "
            f"col {cal.injector_px[1]:g}) in {where}: the spray region found comes no closer than "
            f"{near:.0f} px (at row {r}, col {c}) and reaches {far:.0f} px{cfd}; check the injector position "
            "and that the frames show the spray")


def border_median(img: np.ndarray) -> float:
    ring = np.concatenate([img[0], img[-1], img[1:-1, 0], img[1:-1, -1]])
    return float(np.median(ring))
