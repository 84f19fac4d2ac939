"""Experiment-style analysis of spray images (measured or simulated, same code).

The chain is the one an experimentalist applies to a Mie-scattering movie:

1. :func:`read_image` (PNG / TIFF / EXR / NumPy) -> float64 (rows, cols) image;
2. :func:`subtract_background` (a dark/background frame, or a percentile of the image);
3. :func:`ensemble_average` of several injections (the paper averages 20);
4. :func:`threshold_value` -- the rule that separates spray from background;
5. :func:`analyse_image` -- boundary contour, tip penetration along the spray axis from the
   injector, cone angle and projected area, returned as a :class:`SprayMeasurement`.

Definitions (chosen here and stated, because the paper and SAE J2715 leave room)
---------------------------------------------------------------------------------
Pixel coordinates
    Continuous (row, col): pixel ``[i, j]`` covers ``[i, i+1) x [j, j+1)``; its centre is at
    ``(i + 0.5, j + 0.5)``.  This is the convention of ``SceneGeometry.project`` and of
    ``injector_px``.  Row 0 is the top of the image.

Threshold ("95 % of maximum light intensity", the paper's "Results and Discussions", citing
SAE J2715 [1]_)
    Read literally -- keep pixels brighter than 0.95 x max -- it would keep only the brightest
    core of a Mie image and give a penetration of a few millimetres, which contradicts the
    paper's Fig. 5 (penetrations that match the 99 %-mass CFD value).  We read it as a boundary
    at 5 % of the maximum (background-subtracted) intensity, i.e. the spray is what holds the
    upper 95 % of the dynamic range: ``rule="fraction_of_max", fraction=0.05`` is the default.
    Alternatives, selectable: ``"cumulative"`` (the brightest pixels that together hold
    ``fraction`` of the total intensity; ``fraction=0.95`` is the other possible reading of
    "95 %"), ``"otsu"`` (Otsu [2]_, ``skimage.filters.threshold_otsu``) and ``"absolute"``.

Spray region
    Pixels at or above the threshold, holes filled; by default (``region="largest"``) the
    8-connected component holding the most intensity is the spray, which is what an
    experimentalist's boundary tracing does (isolated specks are not the spray).
    ``region="all"`` keeps every pixel above threshold.

Tip penetration
    The largest axial distance from the injector, ``(p - injector_px) . axis_px *
    pixel_size_m``, over the sub-pixel boundary contour of the spray region (SAE J2715:
    "the axial distance travelled by the leading edge of the spray").

Cone angle
    SAE J2715 defines the cone angle as the included angle formed by the spray boundary at a
    specified distance from the injector tip.  We cut the spray region (at sub-pixel resolution,
    bilinear interpolation of the image) along the line perpendicular to the axis at axial
    distance ``L`` and take the outermost boundary points on either side, at lateral offsets
    ``w_left`` and ``w_right``; the cone angle is ``atan(w_left / L) + atan(w_right / L)`` (the
    angle between the two lines from the injector through those points).  ``L`` defaults to half
    the measured penetration (``cone_distance="half_penetration"``); pass a length in metres for
    a fixed distance (then the angle is NaN, flagged, while the spray is shorter than ``L``).

Projected area
    Number of pixels of the spray region x ``pixel_size_m**2`` (m^2, object plane).

Bad input
    A non-finite or wrongly shaped image raises :class:`ImageAnalysisError` (a ``ValueError``).
    An all-dark image or a threshold that leaves no spray returns a :class:`SprayMeasurement`
    with ``found=False``, NaN numbers and a ``flag`` saying why -- never a silent zero.

References
----------
.. [1] D. L. S. Hung, D. L. Harrington, A. H. Gandhi, L. E. Markel, S. Parrish, J. S. Shakal,
       H. Sayar, S. D. Cummings and J. L. Kramer, "Gasoline fuel injector spray measurement
       and characterization - a new SAE J2715 recommended practice", *SAE International
       Journal of Fuels and Lubricants* 1, 534-548, 2009 (as cited by the paper, [Wang] in
       :mod:`mitsuspray`).
.. [2] N. Otsu, "A threshold selection method from gray-level histograms", *IEEE
       Transactions on Systems, Man, and Cybernetics* 9(1), 62-66, 1979.
"""


from mitsuspray.analysis.frame import (DEFAULT_FRACTION, DEFAULT_RULE, DEFAULT_SMOOTH_PX, THRESHOLD_RULES,
    ImageAnalysisError, ImageFrame, SprayMeasurement)
from mitsuspray.analysis.measure import MAX_SMOOTH_FRACTION, analyse_image, check_smooth_px, smoothed, spray_mask
from mitsuspray.analysis.metrics import image_errors, pixel_noise
from mitsuspray.analysis.reading import read_exr_image, read_image
from mitsuspray.analysis.threshold import check_threshold, ensemble_average, subtract_background, threshold_value

#: ``threshold_rule`` of liquid-length rows (an ECN projected-liquid-volume threshold, mm^3 of
#: liquid per mm^2): a length of another kind than an image penetration; reports list such rows
#: apart from the models compared with the reference.
LIQUID_LENGTH_RULE = "ecn_plv_mm3_per_mm2"

__all__ = [
    "LIQUID_LENGTH_RULE",
    "ImageAnalysisError",
    "ImageFrame",
    "SprayMeasurement",
    "THRESHOLD_RULES",
    "DEFAULT_RULE",
    "DEFAULT_SMOOTH_PX",
    "DEFAULT_FRACTION",
    "read_image",
    "read_exr_image",
    "check_threshold",
    "subtract_background",
    "ensemble_average",
    "threshold_value",
    "spray_mask",
    "analyse_image",
    "check_smooth_px",
    "smoothed",
    "MAX_SMOOTH_FRACTION",
    "image_errors",
    "pixel_noise",
]
