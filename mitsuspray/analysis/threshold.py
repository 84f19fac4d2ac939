"""Background subtraction, ensemble average and the threshold rules."""

from __future__ import annotations

from typing import Iterable

import numpy as np

from mitsuspray import _lazy
from mitsuspray.analysis.frame import DEFAULT_FRACTION, DEFAULT_RULE, THRESHOLD_RULES, ImageAnalysisError
from mitsuspray.analysis.reading import as_image

skimage_filters = _lazy.load("skimage.filters")

__all__ = ["subtract_background", "ensemble_average", "check_threshold", "threshold_value"]


def subtract_background(image, background=None, *, percentile: float | None = None,
                        clip: bool = True) -> np.ndarray:
    """Remove the background from an image.

    Parameters
    ----------
    image : array_like
        (rows, cols) image in any linear unit (radiance, counts); colour channels are averaged.
    background : array_like or float, optional
        Background/dark frame of the same shape, or a scalar, in the image's unit.
    percentile : float, optional
        Without ``background``: this percentile (e.g. 5) of the image's own pixels is taken as
        a uniform background. [percent]
    clip : bool, default True
        Set negative results to zero (noise below the background is not light).

    Returns
    -------
    numpy.ndarray
        (rows, cols) float64 image, unit of ``image``; unchanged when neither ``background``
        nor ``percentile`` is given.
    """
    img = as_image(image)
    if background is not None and percentile is not None:
        raise ImageAnalysisError("give either background= or percentile=, not both")
    if background is not None:
        bg = np.asarray(background, dtype=np.float64)
        if bg.ndim != 0:
            bg = as_image(bg, "background")
            if bg.shape != img.shape:
                raise ImageAnalysisError(f"background shape {bg.shape} differs from image shape {img.shape}")
        out = img - bg
    elif percentile is not None:
        if not (0.0 <= percentile <= 100.0):
            raise ImageAnalysisError(f"percentile must be in [0, 100], got {percentile}")
        out = img - np.percentile(img, percentile)
    else:
        out = img.copy()
    return np.maximum(out, 0.0) if clip else out


def ensemble_average(images: Iterable) -> np.ndarray:
    """Pixel-wise mean of several images of one shape (injections, or CFD realisations).

    Parameters
    ----------
    images : iterable of array_like
        (rows, cols) images in one linear unit.

    Returns
    -------
    numpy.ndarray
        (rows, cols) float64 mean, unit of the images.
    """
    total = None
    count = 0
    for k, im in enumerate(images):
        arr = as_image(im, f"images[{k}]")
        if total is None:
            total = arr.copy()
        elif arr.shape != total.shape:
            raise ImageAnalysisError(f"images[{k}] has shape {arr.shape}, images[0] has {total.shape}")
        else:
            total += arr
        count += 1
    if count == 0:
        raise ImageAnalysisError("ensemble_average: no images given")
    return total / count


# ---------------------------------------------------------------------------- threshold
def check_threshold(threshold: str | float = DEFAULT_RULE, fraction: float | None = None) -> None:
    """Check a threshold rule and fraction up front, without an image.

    Parameters
    ----------
    threshold : str or float, default "fraction_of_max"
        A rule name of :func:`threshold_value`, or an absolute intensity > 0.
    fraction : float, optional
        The rule's fraction, in (0, 1]. [dimensionless]

    Raises
    ------
    ImageAnalysisError
        For a rule or fraction that :func:`threshold_value` would refuse.
    """
    if isinstance(threshold, str):
        if threshold not in THRESHOLD_RULES or threshold == "absolute":
            raise ImageAnalysisError(f"unknown threshold rule {threshold!r}; choose one of "
                                     f"{THRESHOLD_RULES[:3]} or an absolute intensity > 0")
        if fraction is not None and threshold in ("fraction_of_max", "cumulative") and \
                not (np.isfinite(fraction) and 0.0 < float(fraction) <= 1.0):
            raise ImageAnalysisError(
                f"fraction must be in (0, 1] for rule {threshold!r}, got {fraction!r}")
        return
    threshold_value(np.ones((1, 1)), "absolute", value=float(threshold))


def threshold_value(image, rule: str = DEFAULT_RULE, fraction: float | None = None,
                    value: float | None = None) -> float:
    """The intensity that separates spray from background.

    Parameters
    ----------
    image : array_like
        (rows, cols) image in any linear unit (radiance, counts); colour channels are averaged.
    rule : str, default "fraction_of_max"
        ``"fraction_of_max"``: ``fraction * max``; ``"cumulative"``: the intensity above which
        the brightest pixels hold ``fraction`` of the summed intensity; ``"otsu"``: Otsu's
        between-class variance maximum [1]_; ``"absolute"``: ``value`` as given.
    fraction : float, optional
        The rule's fraction in (0, 1] (defaults: 0.05 for ``"fraction_of_max"``, see the module
        docstring; 0.95 for ``"cumulative"``). [dimensionless]
    value : float, optional
        Threshold of the ``"absolute"`` rule, > 0, in the image's unit.

    Returns
    -------
    float
        Threshold in the image's unit; ``inf`` for an all-dark image (max <= 0), so that
        nothing is spray and the caller reports "no boundary found".

    References
    ----------
    .. [1] N. Otsu, "A threshold selection method from gray-level histograms", *IEEE
           Transactions on Systems, Man, and Cybernetics* 9(1), 62-66, 1979.
    """
    img = as_image(image)
    if rule not in THRESHOLD_RULES:
        raise ImageAnalysisError(f"unknown threshold rule {rule!r}; choose one of {THRESHOLD_RULES}")
    peak = float(img.max())
    if rule == "absolute":
        if value is None or not np.isfinite(value) or value <= 0:
            raise ImageAnalysisError(
                f"an absolute threshold must be a finite intensity > 0, got {value!r} "
                "(at <= 0 every pixel, background included, would count as spray)")
        return float(value)
    if peak <= 0.0:
        return float("inf")
    if rule == "fraction_of_max":
        f = DEFAULT_FRACTION if fraction is None else float(fraction)
        if not (0.0 < f <= 1.0):
            raise ImageAnalysisError(f"fraction must be in (0, 1] for rule 'fraction_of_max', got {f}")
        return f * peak
    if rule == "cumulative":
        f = 0.95 if fraction is None else float(fraction)
        if not (0.0 < f <= 1.0):
            raise ImageAnalysisError(f"fraction must be in (0, 1] for rule 'cumulative', got {f}")
        v = np.sort(np.maximum(img.ravel(), 0.0))[::-1]
        cum = np.cumsum(v)
        k = int(np.searchsorted(cum, f * cum[-1]))
        return float(v[min(k, len(v) - 1)])
    # otsu
    if float(img.min()) == peak:
        return float("inf")  # uniform image: no two classes
    t = float(skimage_filters.threshold_otsu(img))
    if t <= 0.0:  # the boundary step takes everything outside the image as 0: above t
        raise ImageAnalysisError(
            f"Otsu's threshold of this image is {t:g} <= 0: its background lies below zero, and a "
            "threshold <= 0 counts the background as spray; subtract the background so that it "
            "sits at zero, or use another threshold rule")
    return t
