"""The spray region and its penetration and cone angle: :func:`analyse_image`."""

from __future__ import annotations


import numpy as np

from mitsuspray import _lazy
from mitsuspray.analysis.frame import DEFAULT_RULE, ImageAnalysisError, ImageFrame, SprayMeasurement
from mitsuspray.analysis.reading import as_image
from mitsuspray.analysis.threshold import subtract_background, threshold_value

ndimage = _lazy.load("scipy.ndimage")
skimage_measure = _lazy.load("skimage.measure")

__all__ = ["spray_mask", "bilinear", "nan_measurement", "analyse_image", "MAX_SMOOTH_FRACTION",
           "check_smooth_px", "smoothed"]


#: The largest blur (Gaussian sigma) :func:`analyse_image` accepts, as a share of the image's
#: larger side: the filter's kernel reaches 4 sigma, so a wider blur only spreads the spray over
#: the whole frame (and its kernel and run time grow without bound: sigma 1e9 allocated 60 GiB).
MAX_SMOOTH_FRACTION = 0.25


def check_smooth_px(smooth_px, shape, name: str = "smooth_px", where: str = "the image") -> float:
    """Check an image blur against the image it blurs.

    Parameters
    ----------
    smooth_px : float
        The Gaussian blur (sigma). [px]
    shape : (int, int)
        (rows, cols) of the image. [px]
    name : str
        The argument's name in the error message.
    where : str
        What the image is, in the error message.

    Returns
    -------
    float
        ``smooth_px`` as a float.

    Raises
    ------
    ImageAnalysisError
        Naming ``name`` when it is not a number >= 0 or is wider than
        :data:`MAX_SMOOTH_FRACTION` of the larger side of ``shape``.
    """
    try:
        v = float(smooth_px)
    except (TypeError, ValueError):
        v = float("nan")
    if not (np.isfinite(v) and v >= 0):
        raise ImageAnalysisError(f"{name} must be a blur (sigma) >= 0 px, got {smooth_px!r}")
    rows, cols = (int(n) for n in shape)
    top = MAX_SMOOTH_FRACTION * max(rows, cols)
    if v > top:
        raise ImageAnalysisError(f"{name} = {v:.4g} px is a blur wider than {where} ({cols}x{rows} px): "
                                 f"at most {top:g} px (a quarter of its larger side)")
    return v


def spray_mask(image, threshold: float, region: str = "largest") -> np.ndarray:
    """Boolean spray region: pixels at or above the threshold, holes filled.

    Parameters
    ----------
    image : array_like
        (rows, cols) image in any linear unit (radiance, counts); colour channels are averaged.
    threshold : float
        Intensity threshold, unit of ``image``.
    region : {"largest", "all"}, default "largest"
        The 8-connected component holding the most intensity, or every pixel above threshold.

    Returns
    -------
    numpy.ndarray
        (rows, cols) bool mask.
    """
    img = as_image(image)
    if region not in ("largest", "all"):
        raise ImageAnalysisError(f"region must be 'largest' or 'all', got {region!r}")
    mask = img >= threshold
    if not mask.any():
        return mask
    if region == "all":
        return ndimage.binary_fill_holes(mask)
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), bool))
    if n > 1:
        weight = ndimage.sum_labels(img, labels, index=np.arange(1, n + 1))
        mask = labels == (int(np.argmax(weight)) + 1)
    return ndimage.binary_fill_holes(mask)


def bilinear(img: np.ndarray, r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Bilinear interpolation at continuous (row, col) with pixel centres at i + 0.5."""
    rows, cols = img.shape
    rr = np.clip(r - 0.5, 0.0, rows - 1.0)
    cc = np.clip(c - 0.5, 0.0, cols - 1.0)
    r0 = np.minimum(np.floor(rr).astype(int), rows - 2) if rows > 1 else np.zeros_like(rr, int)
    c0 = np.minimum(np.floor(cc).astype(int), cols - 2) if cols > 1 else np.zeros_like(cc, int)
    fr = rr - r0
    fc = cc - c0
    r1 = np.minimum(r0 + 1, rows - 1)
    c1 = np.minimum(c0 + 1, cols - 1)
    return ((1 - fr) * (1 - fc) * img[r0, c0] + (1 - fr) * fc * img[r0, c1]
            + fr * (1 - fc) * img[r1, c0] + fr * fc * img[r1, c1])


#: A region whose nearest point lies farther downstream than this share of its penetration
#: (and :data:`DETACHED_MIN_PX`) is flagged as detached from the injector: a spray after the
#: end of injection, whose cone angle at half penetration is not the nozzle's spreading.
DETACHED_FRACTION = 0.2
DETACHED_MIN_PX = 3.0


def nan_measurement(thr: float, rule: str, flag: str) -> SprayMeasurement:
    nan = float("nan")
    return SprayMeasurement(nan, nan, nan, thr, rule, False, flag)


def smoothed(image, smooth_px: float = 0.0) -> np.ndarray:
    """The image :func:`analyse_image` thresholds, blurred as it blurs it.

    Parameters
    ----------
    image : array_like
        (rows, cols) image in any linear unit (radiance, counts); colour channels are averaged.
    smooth_px : float, default 0.0
        Standard deviation of the Gaussian filter (0: none; reflective padding at the frame
        edge). [px]

    Returns
    -------
    numpy.ndarray
        (rows, cols) float64 image, unit of ``image``.
    """
    return _blur(as_image(image), smooth_px)


def _blur(img: np.ndarray, smooth_px: float) -> np.ndarray:
    if not smooth_px:
        return img
    if not (np.isfinite(smooth_px) and smooth_px > 0):
        raise ImageAnalysisError(f"smooth_px must be >= 0, got {smooth_px!r}")
    check_smooth_px(smooth_px, img.shape)
    # reflective padding: zeros outside the frame would dim a spray that leaves it, so its
    # region would stop short of the border and "tip at image edge" would never fire
    return ndimage.gaussian_filter(img, float(smooth_px), mode="reflect")


def analyse_image(image, frame, threshold: str | float = DEFAULT_RULE, *,
                  fraction: float | None = None, region: str = "largest",
                  cone_distance: str | float = "half_penetration",
                  background=None, smooth_px: float = 0.0, keep_mask: bool = False) -> SprayMeasurement:
    """Boundary, tip penetration, cone angle and projected area of the spray in ``image``.

    Parameters
    ----------
    image : array_like
        (rows, cols) image in any linear unit (radiance, counts); colour channels are averaged.
    frame : mitsuspray.scene.SceneGeometry, ImageFrame or tuple
        ``SceneGeometry`` (from ``mitsuspray.scene.place``), :class:`ImageFrame`, or
        ``(injector_px [px], axis_px, pixel_size_m [m])``. With a frame that states an image
        shape, an image of another shape is an error.
    threshold : str or float, default "fraction_of_max"
        A rule name from :data:`THRESHOLD_RULES`, or an absolute intensity in the image's unit.
    fraction : float, optional
        The rule's fraction (defaults: 0.05 of max; 0.95 cumulative). [dimensionless]
    region : {"largest", "all"}, default "largest"
        See :func:`spray_mask`.
    cone_distance : str or float, default "half_penetration"
        ``"half_penetration"`` or an axial distance from the injector. [m]
    background : array_like or float, optional
        Background frame or scalar subtracted first (:func:`subtract_background`).
    smooth_px : float, default 0.0
        Standard deviation of a Gaussian filter applied before thresholding (0: none; reflective
        padding at the frame edge). A single CFD realisation with few parcels gives a speckled
        image where the experiment averages 20 injections; a blur of about the parcel spacing
        plays the role of that ensemble average. [px]
    keep_mask : bool, default False
        Store the boolean spray mask in the result.

    Returns
    -------
    SprayMeasurement
        Penetration [m], cone angle [degree], area [m^2], threshold and flags; ``found=False``
        with NaN numbers for an all-dark image or a threshold above every pixel.

    Notes
    -----
    Definitions (threshold, region, tip, cone angle) are in the module docstring; the tip
    penetration is ``max over the contour of (p - injector_px) . axis_px * pixel_size_m``.
    """
    fr = ImageFrame.coerce(frame)
    img = as_image(image)
    if fr.image_shape is not None and img.shape != fr.image_shape:
        raise ImageAnalysisError(
            f"image shape {img.shape} does not match the scene's camera {fr.image_shape} (rows, cols)")
    if background is not None:
        img = subtract_background(img, background)
    img = _blur(img, smooth_px)
    if isinstance(threshold, str):
        rule = threshold
        thr = threshold_value(img, rule, fraction)
    else:
        rule = "absolute"
        thr = threshold_value(img, "absolute", value=float(threshold))
    if float(img.max()) <= 0.0:
        return nan_measurement(thr, rule, "no boundary found: all-dark image")
    if not np.isfinite(thr) or not (img >= thr).any():
        return nan_measurement(thr, rule, f"no boundary found: threshold {thr:.4g} above every pixel")
    mask = spray_mask(img, thr, region)

    # Sub-pixel contour of the chosen region only: zero the image outside it (1-px margin).
    keep = ndimage.binary_dilation(mask, iterations=1)
    work = np.where(keep, img, 0.0)
    work = np.where(mask, np.maximum(work, thr), np.minimum(work, np.nextafter(thr, -np.inf)))
    padded = np.pad(work, 1, constant_values=0.0)  # closes contours at the image edge
    contours = skimage_measure.find_contours(padded, level=thr)
    if contours:
        pts = np.concatenate(contours) - 1.0 + 0.5  # undo padding; array index -> pixel centre
        # For plotting: the contours one after the other, separated by a NaN row.
        sep = np.full((1, 2), np.nan)
        drawn = np.concatenate([x for c in contours for x in (c - 0.5, sep)])[:-1]
    else:  # a single-pixel region at the threshold exactly
        idx = np.argwhere(mask)
        pts = idx + 0.5
        drawn = pts.copy()
    rows, cols = img.shape
    pts[:, 0] = np.clip(pts[:, 0], 0.0, rows)
    pts[:, 1] = np.clip(pts[:, 1], 0.0, cols)

    inj = np.array(fr.injector_px)
    ax = np.array(fr.axis_px)
    lat = np.array(fr.lateral_px)
    s_px = (pts - inj) @ ax
    k_tip = int(np.argmax(s_px))
    pen_px = float(s_px[k_tip])
    tip = (float(pts[k_tip, 0]), float(pts[k_tip, 1]))
    flags = []
    # Tip on the image border: the spray may continue outside the field of view.
    idx = np.argwhere(mask)
    if (idx[:, 0].min() == 0 or idx[:, 0].max() == rows - 1 or idx[:, 1].min() == 0 or idx[:, 1].max() == cols - 1):
        far = (idx + 0.5 - inj) @ ax
        edge = (idx[:, 0] == 0) | (idx[:, 0] == rows - 1) | (idx[:, 1] == 0) | (idx[:, 1] == cols - 1)
        if edge.any() and far[edge].max() >= pen_px - 1.0:
            flags.append("tip at image edge (penetration is a lower bound)")
    if pen_px <= 0:
        flags.append("spray region lies behind the injector")
    px = fr.pixel_size_m
    start_px = float(s_px.min())
    if pen_px > 0 and start_px > max(DETACHED_FRACTION * pen_px, DETACHED_MIN_PX):
        # after the end of injection: the cone angle is then the detached cloud's, not the nozzle's
        flags.append(f"spray detached from the injector (its region starts {start_px * px * 1e3:.3g} mm "
                     "downstream; the cone angle is the detached cloud's)")
    penetration = max(pen_px, 0.0) * px

    # Cone angle at axial distance L.
    if isinstance(cone_distance, str):
        if cone_distance != "half_penetration":
            raise ImageAnalysisError(f"cone_distance must be 'half_penetration' or metres, got {cone_distance!r}")
        L_px = 0.5 * pen_px
    else:
        if not (np.isfinite(cone_distance) and cone_distance > 0):
            raise ImageAnalysisError(f"cone_distance must be > 0 m, got {cone_distance!r}")
        L_px = float(cone_distance) / px
    cone = float("nan")
    if L_px <= 0 or L_px >= pen_px:
        flags.append("cone angle: spray shorter than the cone distance")
    else:
        half_span = float(np.hypot(rows, cols))
        t = np.arange(-half_span, half_span, 0.1)  # 0.1 px steps across the image
        pr = inj[0] + L_px * ax[0] + t * lat[0]
        pc = inj[1] + L_px * ax[1] + t * lat[1]
        inside = (pr >= 0) & (pr <= rows) & (pc >= 0) & (pc <= cols)
        t, pr, pc = t[inside], pr[inside], pc[inside]
        mval = mask[np.clip(pr.astype(int), 0, rows - 1), np.clip(pc.astype(int), 0, cols - 1)]
        ival = bilinear(img, pr, pc)
        hit = mval & (ival >= thr)
        if not hit.any():
            hit = mval
        if hit.any():
            w_pos = float(t[hit].max()) + 0.05
            w_neg = float(-t[hit].min()) + 0.05
            cone = float(np.degrees(np.arctan2(w_pos, L_px) + np.arctan2(w_neg, L_px)))
        else:
            flags.append("cone angle: no spray on the cut at the cone distance")
    area = float(mask.sum()) * px * px
    return SprayMeasurement(
        penetration_m=penetration, cone_angle_deg=cone, area_m2=area, threshold=float(thr), rule=rule,
        found=True, flag="; ".join(flags), cone_distance_m=L_px * px if L_px > 0 else float("nan"),
        contour_px=drawn, tip_px=tip, mask=mask if keep_mask else None,
    )
