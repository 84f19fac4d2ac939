"""Image error of one image against a reference: NRMSE and SSIM."""

from __future__ import annotations


import numpy as np

from mitsuspray import _lazy
from mitsuspray.analysis.frame import ImageAnalysisError
from mitsuspray.analysis.reading import as_image

skimage_metrics = _lazy.load("skimage.metrics")

__all__ = ["image_errors"]


def image_errors(image, reference, *, normalise: str = "max") -> dict:
    """Image error of ``image`` against ``reference`` (same shape).

    Parameters
    ----------
    image : array_like
        (rows, cols) image.
    reference : array_like
        (rows, cols) reference image, same unit as ``image``.
    normalise : {"max", None}, default "max"
        Scale both to unit maximum first (shortcut models are only proportional to the
        radiance), or compare them as they are (``incoherent`` and renders are absolute).

    Returns
    -------
    dict
        ``nrmse`` = ``||a - b||_2 / ||b||_2`` and ``ssim`` (structural similarity [1]_,
        ``skimage.metrics.structural_similarity``, data range 1 after scaling, else the
        reference's range). [dimensionless]

    References
    ----------
    .. [1] Z. Wang, A. C. Bovik, H. R. Sheikh and E. P. Simoncelli, "Image quality assessment:
           from error visibility to structural similarity", *IEEE Transactions on Image
           Processing* 13(4), 600-612, 2004.
    """
    a = as_image(image, "image")
    b = as_image(reference, "reference")
    if a.shape != b.shape:
        raise ImageAnalysisError(f"image shape {a.shape} differs from reference shape {b.shape}")
    if normalise == "max":
        am, bm = float(a.max()), float(b.max())
        if bm <= 0:
            raise ImageAnalysisError("reference image is all dark; image errors undefined")
        a = a / am if am > 0 else a
        b = b / bm
        rng = 1.0
    elif normalise is None:
        rng = float(b.max() - b.min())
        if rng <= 0:
            raise ImageAnalysisError("reference image is uniform; image errors undefined")
    else:
        raise ImageAnalysisError(f"normalise must be 'max' or None, got {normalise!r}")
    nb = float(np.linalg.norm(b))
    nrmse = float(np.linalg.norm(a - b) / nb) if nb > 0 else float("nan")
    win = min(7, min(a.shape) - (1 - min(a.shape) % 2))
    ssim = _ssim(a, b, rng, max(win, 3)) if min(a.shape) >= 3 else float("nan")
    return {"nrmse": nrmse, "ssim": ssim}


#: Rows of the SSIM map computed at a time: scikit-image holds about a dozen float64 arrays of
#: the image's size while it computes one; in strips (with the window's halo) they stay small.
SSIM_STRIP_ROWS = 256


def _ssim(a: np.ndarray, b: np.ndarray, data_range: float, win: int) -> float:
    """scikit-image's mean SSIM (the map cropped by half a window on each side, then averaged),
    computed over strips of rows: each strip carries the window's halo, so every value of the
    cropped map comes from the same neighbourhood as in one call on the whole image."""
    pad = (win - 1) // 2
    rows = a.shape[0]
    if rows <= SSIM_STRIP_ROWS + 2 * pad:
        return float(skimage_metrics.structural_similarity(a, b, data_range=data_range, win_size=win))
    total, count = 0.0, 0
    for r0 in range(pad, rows - pad, SSIM_STRIP_ROWS):
        r1 = min(r0 + SSIM_STRIP_ROWS, rows - pad)
        _, smap = skimage_metrics.structural_similarity(a[r0 - pad:r1 + pad], b[r0 - pad:r1 + pad],
                                                        data_range=data_range, win_size=win, full=True)
        block = smap[pad:pad + (r1 - r0), pad:smap.shape[1] - pad]
        total += float(block.sum(dtype=np.float64))
        count += block.size
    return total / count
