"""Registration of a model image on the measurement: a scale about the injector and a shift."""

from __future__ import annotations

import math

import numpy as np

from mitsuspray import _lazy

ndimage = _lazy.load("scipy.ndimage")
optimize = _lazy.load("scipy.optimize")
skimage_registration = _lazy.load("skimage.registration")

__all__ = ["REGISTER_MAX_SIDE", "warp", "block_mean", "register"]


def warp(img: np.ndarray, inj, scale: float, shift, *, prefiltered: bool = False) -> np.ndarray:
    """``img`` magnified by ``scale`` about ``inj`` and shifted by ``shift`` (rows, cols px).
    ``prefiltered``: ``img`` holds cubic B-spline coefficients (``scipy.ndimage.spline_filter``)."""
    rows, cols = img.shape
    rr, cc = np.meshgrid(np.arange(rows) + 0.5, np.arange(cols) + 0.5, indexing="ij")
    src_r = inj[0] + (rr - shift[0] - inj[0]) / scale
    src_c = inj[1] + (cc - shift[1] - inj[1]) / scale
    # cubic splines: bilinear interpolation blurs by an amount that varies with the sub-pixel
    # offset, which biases the fitted scale by ~1 % on images with 2-5 px features
    return ndimage.map_coordinates(img, [src_r - 0.5, src_c - 0.5], order=3, mode="constant", cval=0.0,
                                   prefilter=not prefiltered)


#: Registration works on images block-averaged to at most this many pixels on a side (the
#: scale and shift of a spray hundreds of pixels long are found as well, in far less time).
REGISTER_MAX_SIDE = 256


def block_mean(img: np.ndarray, f: int) -> np.ndarray:
    r, c = (img.shape[0] // f) * f, (img.shape[1] // f) * f
    return img[:r, :c].reshape(r // f, f, c // f, f).mean(axis=(1, 3))


def register(measured, model, injector_px, *, smooth_px: float = 2.0) -> dict:
    """Scale about the injector and shift that make ``model`` look most like ``measured``.

    The model image is magnified about the injector and shifted (cubic splines), then both are
    blurred (Gaussian, ``smooth_px``: the same blur in the measurement's frame) and given the
    least-squares gain; the normalised L2 difference is minimised over (scale, d_row, d_col) by
    Nelder-Mead from no shift and from the phase-correlation shift.  Images larger than
    :data:`REGISTER_MAX_SIDE` are block-averaged first.  Returns ``scale`` (the measured spray
    is the model's magnified by it: a stated pixel size ``scale`` times too large),
    ``shift_px`` (the measured injector lies at the stated one plus this), ``nrmse`` before
    and after.
    """
    a = np.asarray(measured, float)
    b = np.asarray(model, float)
    if a.ndim != 2 or a.shape != b.shape:
        raise ValueError(f"register: measured image {a.shape} and model image {b.shape} must be "
                         "2-D and of the same shape")
    for name, img in (("measured", a), ("model", b)):
        if not np.isfinite(img).all():
            raise ValueError(f"register: the {name} image holds {int((~np.isfinite(img)).sum())} "
                             "non-finite pixels")
    f = max(1, math.ceil(max(a.shape) / REGISTER_MAX_SIDE))
    if f > 1:  # pixel centre (i + 0.5) f of the full grid is (i + 0.5) of the coarse one
        a, b = block_mean(a, f), block_mean(b, f)
        injector_px = (injector_px[0] / f, injector_px[1] / f)
        smooth_px = smooth_px / f

    def blur(x):
        return ndimage.gaussian_filter(x, smooth_px, mode="constant") if smooth_px else x

    a = blur(a)
    bb = blur(b)
    if a.max() <= 0 or bb.max() <= 0:
        return {"scale": float("nan"), "shift_px": [float("nan")] * 2, "nrmse_before": float("nan"),
                "nrmse_after": float("nan")}
    a = a / a.max()
    b = ndimage.spline_filter(b / bb.max(), order=3, mode="constant")
    na = float(np.linalg.norm(a))
    inj = tuple(injector_px)

    def cost(x):
        # warp first, then blur (both then carry the same blur in the measurement's frame), and
        # the least-squares gain: models are proportional, and a max-normalisation biases the scale
        w = blur(warp(b, inj, math.exp(x[0]), x[1:], prefiltered=True))
        ww = float(np.vdot(w, w))
        g = float(np.vdot(w, a)) / ww if ww > 0 else 0.0
        return float(np.linalg.norm(g * w - a)) / na

    sh0 = skimage_registration.phase_cross_correlation(a, bb / bb.max(), upsample_factor=1, normalization=None)[0]
    starts = [np.array([0.0, 0.0, 0.0]), np.array([0.0, float(sh0[0]), float(sh0[1])])]
    best = None
    for x0 in starts:
        simplex = x0 + np.array([[0, 0, 0], [0.05, 0, 0], [0, 3, 0], [0, 0, 3]])
        res = optimize.minimize(cost, x0, method="Nelder-Mead",
                                options={"xatol": 1e-5, "fatol": 1e-12, "maxiter": 3000, "initial_simplex": simplex})
        if best is None or res.fun < best.fun:
            best = res
    return {"scale": float(math.exp(best.x[0])), "shift_px": [float(best.x[1]) * f, float(best.x[2]) * f],
            "nrmse_before": cost(np.zeros(3)), "nrmse_after": float(best.fun), "block": f}
