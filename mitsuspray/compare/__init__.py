"""Compare a CFD case with a measurement: camera shots in, the same analysis, side by side.

:func:`compare` takes a case (anything :func:`mitsuspray.io.read_case` opens) and a
:class:`Measurement` (shots per time, a background, a calibration) and, per measurement time:

1. reads the shots (:func:`mitsuspray.instrument.frames.read_shot_set`), subtracts the background and
   averages them (:func:`mitsuspray.analysis.ensemble_average`);
2. analyses the average *and every single shot* with the same rule
   (:func:`mitsuspray.analysis.analyse_image`); the single shots give the experiment's
   shot-to-shot spread;
3. runs every model on the CFD snapshot at the same time (:func:`mitsuspray.pipeline.run_snapshot`)
   on a scene camera made from the calibration (:func:`scene_for_calibration`), puts each image on
   the measurement's pixel grid (:func:`to_measurement_grid`) and analyses it the same way;
4. checks the calibration by registering the reference model's image on the measurement
   (:func:`register`): a scale about the injector and a shift that make them agree best.
   A pixel size off by a factor f shows as a scale f, an injector off by d px as a shift d,
   at every time and for every model -- reported, never absorbed;
5. writes ``compare.csv`` (one row per time and source), ``shots.csv`` (one row per shot),
   ``compare.json``, ``compare_images.png`` (measurement and models side by side, boundaries
   overlaid), ``compare_penetration.png`` (penetration and cone angle against time with the
   measurement's uncertainty band) and ``report.md``.

Calibration and the scene camera
--------------------------------
A :class:`Calibration` states the object-plane pixel size, the injector's continuous (row, col)
pixel position (pixel ``[i, j]`` covers ``[i, i+1) x [j, j+1)``) and the spray axis as a
(d_row, d_col) direction.  The scene's camera always looks with the spray axis along +row and
the light sheet entering from the right-hand (+col) edge, i.e. from the +lateral side, lateral =
the axis turned by +90 deg in (row, col).  ``mirrored = True`` says the sheet enters the
measurement from the other side.  The scene camera is sized and placed (resolution, field of
view, ``injector_in_frame``) so its pixel centres fall on the measurement's pixel centres when
the axis is along a pixel axis (then the re-gridding is exact); for a tilted axis the model
images are bilinearly interpolated (a smoothing of under one pixel).

Uncertainty of the measured penetration
---------------------------------------
``penetration_u_m`` = sqrt(u_stat^2 + (pixel / sqrt 12)^2).  ``u_stat`` (``penetration_u_stat_m``)
is the standard deviation of the penetration of the ensemble average over bootstrap resamples
of the shots (:data:`BOOTSTRAP_RESAMPLES`, fixed seed): the statistical uncertainty of the
analysed average, including what the nonlinear threshold does with noise (the standard error of
the single-shot penetrations understates it at low light).  The second term is the resolution of
one pixel as a rectangular distribution (GUM, JCGM 100:2008, 4.3.7).  The cone angle likewise,
with one pixel on each side at the cone distance.  Not included: the noise of the background
frame, which is common to every shot -- average many background frames (a multi-page TIFF is
accepted) to make it small.  The band in the figure is +-s (s the single-shot standard
deviation, the experiment's shot-to-shot scatter), the error bar +-2u.

``z`` of a model = (model - measured) / sqrt(u^2 + u_model^2), u_model (``model_penetration_u_m``,
``model_cone_angle_u_deg``) the model side, the quadrature sum of three components, each in its
own column: ``res``, one pixel's resolution of its image on the same grid (0 for a model without
image); ``noise``, the model's own sampling noise -- 0 for a deterministic model; a render (a
model that reports samples per pixel) is run as two halves of its samples with independent seeds
(the second the seed + :data:`run.NOISE_SEED_OFFSET`), their average is the image compared and
|x1 - x2| / 2 of the two halves' values its noise (:func:`run.split_noise`, one degree of
freedom; not estimated, and flagged, at 1 sample per pixel); ``cfd``, the stated CFD uncertainty
(``cfd_penetration_u_m``, ``--cfd-u-mm``; ``cfd_cone_u_deg``, ``--cfd-u-deg``) if given.  When the
calibration check fails (status "suspect" or "axis", :data:`run.CALIBRATION_FAILED`, or "not
usable" with tip lengths that point at the pixel size) the model rows give no ``z`` (NaN,
``null`` in compare.json, "n/a (calibration failed)" in the tables), ``calibration_failed`` is
true and the flag says that the deviation includes the calibration's error.  A "not usable"
check (no registration) names the pixel size when the measured spray's length differs from
the reference image's by more than :data:`check.LENGTH_HINT_FACTOR` (a pixel size off by 2x
lies beyond the registration's range); otherwise it, or "not checked" (no image model among
the models), leaves ``z`` with a flag: the images differ in shape, the calibration may be right.
A camera made from the calibration that sees none of the CFD spray (a pixel size wrong by
orders of magnitude) is an error naming the pixel size when the measured and CFD lengths
disagree that way.

Background
----------
With a background frame (or a stack: its mean) it is subtracted from every shot.  Without one,
each shot's uniform background is the median of its outermost pixel ring (stated in the
report); negative values after subtraction are kept (clipping noise at zero would bias the
average upward).
"""


from mitsuspray.compare import check, shots, uncertainty  # noqa: F401  (submodules of the package)
from mitsuspray.compare.calibration import (CALIBRATION_TOLERANCE, Calibration, CompareError, scene_for_calibration,
                                            to_measurement_grid)
from mitsuspray.compare.measurement import Measurement, load_measurement, measurement_from_pattern
from mitsuspray.compare.outputs import CompareResult
from mitsuspray.compare.registration import register
from mitsuspray.compare.run import COMPARE_SET, compare

__all__ = ["CompareError", "Calibration", "Measurement", "CompareResult", "COMPARE_SET",
           "compare", "scene_for_calibration", "to_measurement_grid", "register",
           "measurement_from_pattern", "load_measurement", "CALIBRATION_TOLERANCE"]
