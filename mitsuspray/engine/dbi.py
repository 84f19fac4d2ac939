"""Diffuse back-illumination (DBI) extinction images of a snapshot and the ECN metrics.

One file: the DBI render, its optical-depth products and the ECN metrics all read one
:class:`DBIResult` and its conventions.

The technique is the ECN's liquid-length measurement (Westlye, Penney, Ivarsson, Pickett,
Manin and Skeen, "Diffuse back-illumination setup for high temporally resolved extinction
imaging", Appl. Opt. 56(17), 5028 (2017)).

The scene's ``[backlight]`` section (:mod:`mitsuspray.scene.backlight`) describes the diffuser and
the lens; the droplets are the same voxel medium and Mie optics as the side-scatter render
(:func:`mitsuspray.engine.prepare` builds both: one code path), so a side-scatter and a DBI
image of one snapshot share their voxels and optics.

Products (:class:`DBIResult`), all (rows, cols) images in the camera's pixel layout
---------------------------------------------------------------------------------
``transmission``     I/I0 of the render: ballistic light plus light scattered (any number of
                     times, up to the scene's ``max_scattering_order``) into the collection
                     cone; the Monte Carlo paths (``plugins/dbi_integrator.py``) alone with
                     ``[backlight] estimator = "monte_carlo"``, else (``"residual"``, the
                     default) ``tau_corrected``'s image plus the paths' departure from it
                     smoothed over ``residual_smoothing_voxels``
                     (:mod:`mitsuspray.scene.backlight`, :func:`residual_estimate`).
``tau``              -ln(I/I0), I/I0 clipped at ``min_transmission`` (finite everywhere).
``tau_beer_lambert`` -ln<exp(-tau_ext)> with the full extinction coefficient (all scattered
                     light lost): the naive model; ``<>`` is the same pixel-footprint and
                     lens-cone average the render makes.
``tau_corrected``    the same with ``sigma_t - sum_k F_k sigma_s_k``: the fraction F_k of each
                     size class's scattered light that is recorded (:func:`collected_fraction`:
                     the phase function weighted by the acceptance of the source cone
                     theta_c = ``BacklightSpec.collection_half_angle_rad`` convolved with the
                     lens cone theta_L; for theta_L << theta_c the plain forward fraction
                     2 pi integral_{cos theta_c}^{1} p_k d mu, :func:`forward_fraction`)
                     removed -- single scattering recorded as transmitted, nothing else.
``plv``              projected liquid volume from ``tau``, mm^3/mm^2: ``PLV = tau / k_ext``
                     with ``k_ext = sum n (C_ext - F C_sca) / sum n V`` over the snapshot's
                     droplets (1/mm; the snapshot's own size distribution, collection-angle
                     corrected; :func:`plv_coefficient`).

Liquid length (:func:`liquid_length`): the farthest axial distance from the injector where
the lateral maximum of a PLV image reaches the ECN thresholds 0.2e-3 and 2e-3 mm^3/mm^2
(the rule of :func:`mitsuspray.analysis.cfd.projected_liquid_volume`, whose raw-CFD PLV
:func:`render_dbi` reports alongside), on the image smoothed first (a Gaussian of
:data:`LIQUID_LENGTH_SMOOTH_PX` pixels, as the ECN processing smooths before thresholding):
the maximum of noisy pixels read the length long, and pixel noise at half the low threshold
anywhere downstream read it at the frame edge. The render is made as two independent halves
of its paths; half their liquid lengths' difference is reported as the liquid length's noise
(``metrics["liquid_length_noise_m"]``).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from mitsuspray import _lazy
from mitsuspray import engine as render_mod
from mitsuspray import scene as scene_mod
from mitsuspray._llvm import configure
from mitsuspray.analysis.cfd import ECN_PLV_THRESHOLDS, farthest_crossing, projected_liquid_volume
from mitsuspray.engine.plugins import register_data, release_data
from mitsuspray.engine.plugins.dbi_integrator import BacklightData
from mitsuspray.engine import SCENE_UNIT_M, sensor_dict
from mitsuspray.engine.settings import DBISettings
from mitsuspray.optics import mie
from mitsuspray.optics.build import required_n_mu
from mitsuspray.optics.inputs import optics_inputs

ndimage = _lazy.load("scipy.ndimage")

__all__ = ["DBIResult", "DBIError", "render_dbi", "forward_fraction", "acceptance",
           "collected_fraction", "plv_coefficient", "residual_estimate", "stratified_count",
           "liquid_length", "frame_limited", "dbi_metrics", "LIQUID_LENGTH_SMOOTH_PX"]


class DBIError(ValueError):
    """A DBI render that cannot be made (names the scene key to change)."""


def forward_fraction(mu: np.ndarray, phase: np.ndarray, theta_c_rad: float) -> np.ndarray:
    """Fraction of scattered light within ``theta_c_rad`` of the forward direction.

    Parameters
    ----------
    mu : numpy.ndarray
        Uniform cosines of the scattering angle, ascending, shape (M,). [dimensionless]
    phase : numpy.ndarray
        Phase functions, one row per size class, shape (K, M), linearly interpolated in
        ``mu`` (the layout of the render's phase tables). [sr^-1]
    theta_c_rad : float
        Half-angle of the forward cone. [rad]

    Returns
    -------
    numpy.ndarray
        ``F_k``, shape (K,). [dimensionless]

    Notes
    -----
    ``F_k = 2 pi integral_{cos theta_c}^{1} p_k d mu``, exact for the piecewise-linear table,
    divided by the table's own integral over 4 pi sr.
    """
    mu = np.asarray(mu, float)
    p = np.atleast_2d(np.asarray(phase, float))
    mc = math.cos(theta_c_rad)
    seg = 0.5 * (p[:, 1:] + p[:, :-1]) * np.diff(mu)
    total = seg.sum(axis=1)
    i = int(np.clip(np.searchsorted(mu, mc, side="right") - 1, 0, len(mu) - 2))
    f = (mc - mu[i]) / (mu[i + 1] - mu[i])
    pc = p[:, i] + f * (p[:, i + 1] - p[:, i])
    part = 0.5 * (pc + p[:, i + 1]) * (mu[i + 1] - mc) + seg[:, i + 1:].sum(axis=1)
    return part / total


def acceptance(theta_rad, theta_src_rad: float, theta_lens_rad: float) -> np.ndarray:
    """Probability that light scattered by ``theta`` into the lens came from the source cone.

    Parameters
    ----------
    theta_rad : float or array_like
        Scattering angle(s). [rad]
    theta_src_rad : float
        Half-angle of the source cone seen from the droplet. [rad]
    theta_lens_rad : float
        Object-side half-angle of the lens's acceptance cone; 0 gives the step
        ``theta <= theta_src``. [rad]

    Returns
    -------
    numpy.ndarray
        Acceptance ``A(theta)`` in [0, 1], shape of ``atleast_1d(theta_rad)``. [dimensionless]

    Notes
    -----
    Camera directions are uniform (in solid angle) within ``theta_lens`` of the axis; the
    incoming directions lie on the circle ``theta`` around them and are recorded when within
    ``theta_src`` of the axis. Small-angle (planar) geometry, relative error about
    ``theta^2 / 6``; Gauss-Legendre quadrature (96 nodes) over the lens cone.
    """
    th = np.atleast_1d(np.asarray(theta_rad, float))
    ts = float(theta_src_rad)
    tl = float(theta_lens_rad)
    if tl <= 0:
        return (th <= ts).astype(float)
    x, w = np.polynomial.legendre.leggauss(96)
    r = 0.5 * tl * (x + 1.0)  # radial offset of the camera direction
    wr = w * r / (0.5 * tl)  # weight 2 r dr / tl^2 on [0, tl] (sums to 1)
    R, T = np.meshgrid(r, th, indexing="xy")
    with np.errstate(divide="ignore", invalid="ignore"):
        c = (R * R + T * T - ts * ts) / (2.0 * R * T)
        frac = np.arccos(np.clip(c, -1.0, 1.0)) / np.pi
    frac = np.where(R + T <= ts, 1.0, frac)
    frac = np.where(np.abs(R - T) >= ts, np.where(R + T <= ts, 1.0, 0.0), frac)
    frac = np.where(T == 0, (R <= ts).astype(float), frac)
    return (frac * wr[None, :]).sum(axis=1) / wr.sum()


def collected_fraction(mu: np.ndarray, phase: np.ndarray, theta_src_rad: float,
                       theta_lens_rad: float, n_theta: int = 4000) -> np.ndarray:
    """Per size class, the fraction of scattered light recorded as transmitted.

    Parameters
    ----------
    mu : numpy.ndarray
        Uniform cosines of the scattering angle, ascending, shape (M,). [dimensionless]
    phase : numpy.ndarray
        Phase functions, shape (K, M), linearly interpolated in ``mu``. [sr^-1]
    theta_src_rad : float
        Half-angle of the source cone. [rad]
    theta_lens_rad : float
        Object-side half-angle of the lens's acceptance cone. [rad]
    n_theta : int, default 4000
        Quadrature angles from 0 to ``theta_src + theta_lens``.

    Returns
    -------
    numpy.ndarray
        ``F_k``, shape (K,). [dimensionless]

    Notes
    -----
    ``F_k = 2 pi integral p_k(theta) A(theta) sin(theta) d theta / (table's 4 pi integral)``
    with the acceptance ``A`` of :func:`acceptance` (source cone convolved with the lens cone);
    the table is interpolated in ``mu``, so the result does not depend on its cell size.
    """
    mu = np.asarray(mu, float)
    p = np.atleast_2d(np.asarray(phase, float))
    total = (0.5 * (p[:, 1:] + p[:, :-1]) * np.diff(mu)).sum(axis=1)
    tmax = min(theta_src_rad + theta_lens_rad, math.pi)
    th = np.linspace(0.0, tmax, n_theta)
    A = acceptance(th, theta_src_rad, theta_lens_rad)
    out = np.empty(p.shape[0])
    for k in range(p.shape[0]):
        pk = np.interp(np.cos(th), mu, p[k])
        out[k] = np.trapezoid(pk * A * np.sin(th), th) / total[k]
    return out


@dataclass(eq=False)
class DBIResult:
    """A DBI render (see the module docstring for each image).

    Attributes
    ----------
    transmission : numpy.ndarray
        ``I / I0`` of the Monte Carlo render, (rows, cols). [dimensionless]
    tau, tau_beer_lambert, tau_corrected : numpy.ndarray
        Optical thickness images ``-ln(I / I0)`` of the render, of Beer-Lambert with the full
        ``C_ext`` and with the collected forward part removed, (rows, cols). [dimensionless]
    plv : numpy.ndarray or None
        Projected liquid volume from ``tau``, (rows, cols). [mm^3/mm^2]
    collection_half_angle_rad : float
        ``theta_c`` of the corrected model. [rad]
    forward_fraction : numpy.ndarray
        ``F_k`` per size class, (K,). [dimensionless]
    plv_coefficient_per_mm : float or None
        ``k_ext`` of the PLV conversion. [mm^-1]
    metrics : dict
        Liquid lengths of the rendered, Beer-Lambert and raw-CFD PLV at the ECN thresholds
        [m], and the angles [degree].
    geometry : mitsuspray.scene.SceneGeometry
        The placed camera.
    metadata : dict
        JSON-friendly record of the render.
    inputs : mitsuspray.engine.RenderInputs
        The prepared inputs (shared with a side-scatter render).
    raw_plv : mitsuspray.analysis.cfd.PLVResult or None
        Raw-CFD PLV of the snapshot along the line of sight.
    """

    transmission: np.ndarray
    tau: np.ndarray
    tau_beer_lambert: np.ndarray
    tau_corrected: np.ndarray
    plv: np.ndarray | None
    collection_half_angle_rad: float
    forward_fraction: np.ndarray
    plv_coefficient_per_mm: float | None
    metrics: dict
    geometry: object
    metadata: dict = field(default_factory=dict)
    inputs: object = None
    raw_plv: object = None  # cfd_metrics.PLVResult of the snapshot along the line of sight


def plv_coefficient(cloud, optics, theta_c_rad: float, mu=None, phase=None,
                    theta_lens_rad: float = 0.0) -> float:
    """Extinction per liquid volume that turns DBI optical thickness into PLV.

    Parameters
    ----------
    cloud : ParcelCloud
        The snapshot's parcels (diameters [m], droplet counts).
    optics : mitsuspray.optics.OpticsTable
        Its optics; per-droplet ``C_ext``, ``C_sca`` from the fine (untruncated) Mie table.
    theta_c_rad : float
        Source-cone half-angle; 0 gives the full ``C_ext``. [rad]
    mu, phase : numpy.ndarray, optional
        Phase table (M,), (K, M) [sr^-1] for ``F``; default the optics' untruncated one.
    theta_lens_rad : float, default 0.0
        Lens-cone half-angle. [rad]

    Returns
    -------
    float
        ``k_ext``, so that ``PLV = tau / k_ext``. [mm^-1 = (mm^2 / mm^3)]

    Notes
    -----
    ``k_ext = sum n (C_ext(d) - F(d) C_sca(d)) / sum n pi d^3 / 6`` over the droplets, ``F`` of
    the droplet's size class from :func:`collected_fraction`.
    """
    d = np.asarray(cloud.diameter, float)
    n = np.asarray(cloud.count, float)
    c_ext, c_sca = optics.parcel_cross_sections(d, truncated=False)
    if mu is None:
        mu, phase = optics.mu, getattr(optics, "phase_full", optics.phase)
    if theta_c_rad <= 0:
        F = np.zeros(d.shape)
    else:
        F = collected_fraction(mu, phase, theta_c_rad, theta_lens_rad)[optics.bin_index(d)]
    k = float(np.sum(n * (c_ext - F * c_sca))) / float(np.sum(n * np.pi * d**3 / 6.0))  # 1/m
    return k * 1e-3


#: Gaussian smoothing (sigma, pixels) of a PLV image before its liquid length is read. On a
#: synthetic tapered spray with pixel noise of 0.1x the low threshold, sigma = 1 px cut the
#: noise bias of the length from +0.97 px to -0.04 px and its spread from 0.52 to 0.25 px, for
#: a -0.13 px bias without noise (tests/engine/test_dbi.py); 2 px costs -0.5 px.
LIQUID_LENGTH_SMOOTH_PX = 1.0


def _smoothed(plv: np.ndarray, smooth_px: float) -> np.ndarray:
    img = np.asarray(plv, float)
    if not smooth_px:
        return img
    return ndimage.gaussian_filter(img, float(smooth_px), mode="reflect")  # reflect: no dark frame edge


def liquid_length(plv: np.ndarray, geometry, thresholds=ECN_PLV_THRESHOLDS,
                  smooth_px: float = LIQUID_LENGTH_SMOOTH_PX) -> dict:
    """ECN liquid lengths of a PLV image in the camera's layout.

    Parameters
    ----------
    plv : numpy.ndarray
        (rows, cols) PLV image, rows along ``+e_axis``. [mm^3/mm^2]
    geometry : mitsuspray.scene.SceneGeometry
        The camera (injector pixel, pixel size [m]).
    thresholds : sequence of float, default :data:`mitsuspray.analysis.cfd.ECN_PLV_THRESHOLDS`
        PLV levels. [mm^3/mm^2]
    smooth_px : float, default :data:`LIQUID_LENGTH_SMOOTH_PX`
        Gaussian sigma the image is smoothed with first (reflective edges); 0: none. [px]

    Returns
    -------
    dict
        ``{threshold: farthest axial distance from the injector where the lateral maximum of
        each row of the smoothed image reaches it}`` [m], linearly interpolated between pixel
        centres (NaN where never reached).
    """
    rows = plv.shape[0]
    r0 = geometry.injector_px[0]
    x = (np.arange(rows) + 0.5 - r0) * geometry.pixel_size_m
    prof = _smoothed(plv, smooth_px).max(axis=1)
    keep = x >= 0
    return {float(t): farthest_crossing(prof[keep], x[keep], float(t)) for t in thresholds}


def frame_limited(plv: np.ndarray, thresholds=ECN_PLV_THRESHOLDS,
                  smooth_px: float = LIQUID_LENGTH_SMOOTH_PX) -> dict:
    """Where the liquid runs past the frame, so :func:`liquid_length` is a lower bound.

    Parameters
    ----------
    plv : numpy.ndarray
        (rows, cols) PLV image, rows along ``+e_axis``. [mm^3/mm^2]
    thresholds : sequence of float, default :data:`mitsuspray.analysis.cfd.ECN_PLV_THRESHOLDS`
        PLV levels. [mm^3/mm^2]
    smooth_px : float, default :data:`LIQUID_LENGTH_SMOOTH_PX`
        Gaussian sigma of the smoothing, as :func:`liquid_length`'s. [px]

    Returns
    -------
    dict
        ``{threshold: True}`` where the smoothed image's last row still reaches it (the
        liquid length is then the last pixel centre).
    """
    last = float(_smoothed(plv, smooth_px)[-1].max())
    return {float(t): bool(last >= float(t)) for t in thresholds}


def _check_forward_peak(scene, inputs, theta_c, theta_l, truncation_deg):
    """Warn when the phase table is coarser than the forward peak the acceptance records."""
    _, wl, nmed = optics_inputs(scene)
    x = float(mie.size_parameter(float(np.max(inputs.cloud.diameter)), wl, nmed))
    need, why = required_n_mu(x, collection_half_angle_rad=theta_c, lens_half_angle_rad=theta_l,
                              truncation_rad=math.radians(truncation_deg))
    have = len(inputs.medium.mu)
    if have < need:
        warnings.warn(f"{scene.source}: the phase table's {have} cosines do not resolve the "
                      f"forward peak this DBI set-up records ({why['limited_by']}: largest "
                      f"droplet x = {x:.4g}, first diffraction minimum "
                      f"{why['first_minimum_deg']:.3g} deg; source {math.degrees(theta_c):.3g}"
                      f" / lens {math.degrees(theta_l):.3g} deg); tau reads high "
                      "(validation/results/dbi_forward_peak.md): set [optics] n_mu = 'auto' or >= "
                      f"{need}", stacklevel=3)


def _backlight_data(inputs, bl, rows, cols):
    g = inputs.geometry
    u = SCENE_UNIT_M
    axis = -(inputs.rotation @ g.camera_dir)  # camera -> spray -> diffuser (render frame)
    focus = inputs.to_scene_units(g.image_center_world[None])[0]
    ext = np.asarray(inputs.medium.extent, float)
    # the diffuser must lie behind the whole grid (else droplets would sit behind it)
    half_depth = 0.5 * float(np.abs(ext) @ np.abs(axis))
    depth_behind = float(-focus @ axis) + half_depth  # grid's far face beyond the object plane
    if bl.source_distance_m / u <= depth_behind:
        raise DBIError(f"{inputs.scene.source}: backlight.source_distance_mm = "
                       f"{bl.source_distance_m * 1e3:g} mm puts the diffuser inside the droplet "
                       f"grid (which reaches {depth_behind * u * 1e3:.4g} mm behind the object "
                       "plane); move it farther")
    fov = math.hypot(rows, cols) * g.pixel_size_m / u
    far = float(np.linalg.norm(ext) + fov + 1.0)
    return BacklightData(focus_point=focus, axis=axis,
                         source_center=focus + axis * bl.source_distance_m / u,
                         source_radius=bl.source_radius_m / u,
                         emission_half_angle=float(bl.emission_half_angle_rad),
                         lens_half_angle=float(bl.lens_half_angle_rad), far=far,
                         max_order=int(bl.max_scattering_order))


def stratified_count(n: int) -> int:
    """The smallest sample count >= ``n`` that Mitsuba's ``multijitter`` sampler takes as it is.

    Parameters
    ----------
    n : int
        Samples per pixel asked for (values below 1 count as 1).

    Returns
    -------
    int
        ``m >= n`` with ``m = r * ceil(m / r)``, ``r = floor(sqrt(m))`` (its strata); the
        sampler rounds any other count up itself, with a warning (32 -> 35).
    """
    m = max(int(n), 1)
    while True:
        r = math.isqrt(m)
        if r * (-(-m // r)) == m:
            return m
        m += 1


def _render_pass(mi, inputs, medium, bdata, spp, seed, mode_ballistic: bool, second_sigma_t=None):
    """One pass of the DBI integrator with ``stratified_count(spp)`` samples per pixel;
    returns (image, that count), the image of shape (rows, cols), or (rows, cols, 2) with
    ``second_sigma_t`` (ballistic passes only): channel 1 the transmittance through that
    extinction grid along the same rays.

    The sampler is stratified (``multijitter``: the footprint and the lens cone in strata,
    about half the per-pixel noise of independent samples, validation/results/dbi_noise.md)."""
    spp = stratified_count(spp)
    rows, cols = inputs.geometry.image_shape
    mkey = register_data(medium)
    bkey = register_data(replace(bdata, max_order=0) if mode_ballistic else bdata)
    integ = {"type": "dbi_integrator", "medium_key": mkey, "backlight_key": bkey}
    skey = None
    if second_sigma_t is not None:
        skey = register_data(second_sigma_t)
        integ["second_sigma_t_key"] = skey
    try:
        scene = mi.load_dict({
            "type": "scene", "integrator": integ,
            "sensor": sensor_dict(mi, inputs, spp, rows, cols, "multijitter")})
        img = np.array(mi.render(scene, seed=int(seed), spp=int(spp)), dtype=np.float64)
        return (img[..., 0] if skey is None else img[..., :2]), spp
    finally:
        release_data(mkey)
        release_data(bkey)
        if skey is not None:
            release_data(skey)


def residual_estimate(t_mc: np.ndarray, t_det: np.ndarray, sigma_px: float) -> np.ndarray:
    """``T_det + G_sigma * (T_mc - T_det)``: the deterministic image with the Monte Carlo's
    departure from it smoothed by a Gaussian of ``sigma_px`` pixels (0: ``t_mc`` itself).

    Parameters
    ----------
    t_mc, t_det : numpy.ndarray
        I/I0 of the Monte Carlo paths and of the deterministic model, same shape.
        [dimensionless]
    sigma_px : float
        Gaussian sigma, pixels (``nearest`` at the frame's border).

    Returns
    -------
    numpy.ndarray
        I/I0. [dimensionless]
    """
    if sigma_px <= 0:
        return np.array(t_mc, dtype=np.float64)
    r = np.asarray(t_mc, np.float64) - np.asarray(t_det, np.float64)
    return t_det + ndimage.gaussian_filter(r, float(sigma_px), mode="nearest")


def render_dbi(cloud, scene=None, *, spp: int | None = None, seed: int | None = None,
               inputs=None, optics=None, cfd_plv: bool = True,
               variant: str = "llvm_ad_mono", settings: DBISettings | None = None) -> DBIResult:
    """Render the DBI image of ``cloud`` for a scene with a ``[backlight]`` section.

    Parameters
    ----------
    cloud : ParcelCloud
        The snapshot.
    scene : SceneSpec, path or None
        Scene with ``[backlight]`` (``None``: the default scene); ignored when ``inputs`` is
        given.
    spp : int, optional
        Paths per pixel, >= 1, in place of the scene's ``[backlight] spp`` (default: that, or
        ``[integrator] spp`` when it is not given).
    seed : int, optional
        Random seed of the Monte Carlo render, 0 <= seed < 2**32 (default ``[integrator]
        seed``).
    inputs : mitsuspray.engine.RenderInputs, optional
        From ``render.prepare`` (the same one a side-scatter render uses); built from
        ``cloud`` and ``scene`` if None.
    optics : mitsuspray.optics.OpticsTable, optional
        Optics for ``prepare`` (built if None).
    cfd_plv : bool, default True
        Also compute the raw-CFD PLV and its liquid lengths (:mod:`mitsuspray.analysis.cfd`).
    variant : str, default "llvm_ad_mono"
        Mitsuba variant.
    settings : DBISettings, optional
        Prebuilt settings (:meth:`DBISettings.from_scene`) instead of ``spp`` and ``seed``.
        Either way they are checked before any optics or voxels are built, and recorded in
        ``metadata["settings"]`` (with where ``spp`` came from: ``spp_from``).

    Returns
    -------
    DBIResult
        Transmission [dimensionless], optical thickness images, PLV [mm^3/mm^2] and liquid
        lengths [m].

    Raises
    ------
    DBIError
        No ``[backlight]`` section, or a forward truncation of the optics not below the
        collection half-angle.
    """
    configure()
    if inputs is None:
        if scene is None:
            scene = scene_mod.default_scene()
        elif not isinstance(scene, scene_mod.SceneSpec):
            scene = scene_mod.load_scene(scene)
    else:
        scene = inputs.scene
    bl = scene.backlight
    if bl is None:
        raise DBIError(f"{scene.source}: a DBI render needs a [backlight] section "
                       "(source_diameter_mm, source_distance_mm; see mitsuspray.scene.backlight)")
    if settings is None:
        settings = DBISettings.from_scene(scene, spp=spp, seed=seed)
    elif spp is not None or seed is not None:
        raise DBIError("render_dbi: give settings= or spp=/seed=, not both")
    if inputs is None:
        inputs = render_mod.prepare(cloud, scene, optics=optics, exact_single=False)  # extinction only
    theta_c = bl.collection_half_angle_rad
    opt = inputs.optics
    tr = float(getattr(opt, "truncation_deg", 0.0))
    if tr > 0 and math.radians(tr) >= theta_c:
        raise DBIError(f"{scene.source}: optics.forward_truncation_deg = {tr:g} is not below the "
                       f"collection half-angle {math.degrees(theta_c):.3g} deg: truncated light "
                       "would count as transmitted; set it to 0 (or below the collection angle)")
    if len(inputs.cloud):
        _check_forward_peak(scene, inputs, theta_c, bl.lens_half_angle_rad, tr)
    spp, seed = settings.spp, settings.seed
    rows, cols = inputs.geometry.image_shape
    bdata = _backlight_data(inputs, bl, rows, cols)
    mi = render_mod.load_mitsuba(variant)
    med = inputs.medium
    # Untruncated coefficients for the deterministic models (truncation < theta_c only).
    f_tr = np.asarray(getattr(opt, "trunc_fraction", np.zeros(med.n_classes)), float)
    sig_s_full = med.sigma_s_k / (1.0 - f_tr)[:, None, None, None]
    sig_t_full = med.sigma_t + (sig_s_full - med.sigma_s_k).sum(axis=0)
    phase_full = np.asarray(getattr(opt, "phase_full", med.phase), float)
    F = collected_fraction(med.mu, phase_full, theta_c, bl.lens_half_angle_rad)
    sig_t_corr = np.maximum(sig_t_full - np.tensordot(F, sig_s_full, axes=1), 0.0)
    t0 = time.perf_counter()
    # two independent halves of the paths (their mean is the render): their liquid lengths'
    # difference estimates the liquid length's Monte Carlo noise
    halves = [spp // 2, spp - spp // 2] if spp >= 2 else [spp]
    runs = [_render_pass(mi, inputs, med, bdata, n, (seed + k * 2**31) % 2**32, False)
            for k, n in enumerate(halves)]
    used = [u for _, u in runs]
    mc_parts = [img for img, _ in runs]
    mc = sum(u * p for u, p in zip(used, mc_parts)) / sum(used)
    t1 = time.perf_counter()
    n_det = int(bl.deterministic_spp)
    # Beer-Lambert with the full and with the corrected extinction along the same rays
    both, n_det_used = _render_pass(mi, inputs, replace(med, sigma_t=sig_t_full), bdata, n_det,
                                    (seed + 1) % 2**32, True, second_sigma_t=sig_t_corr)
    bl_full, bl_corr = both[..., 0], both[..., 1]
    t2 = time.perf_counter()
    pixel_mm = inputs.geometry.pixel_size_m / SCENE_UNIT_M
    sigma_px = 0.0
    if bl.estimator == "residual":
        sigma_px = float(bl.residual_smoothing_voxels) * float(np.mean(med.voxel)) / pixel_mm
    trans = residual_estimate(mc, bl_corr, sigma_px)
    parts = [residual_estimate(p, bl_corr, sigma_px) for p in mc_parts]
    if not np.isfinite(trans).all():
        raise DBIError(f"{inputs.cloud.source}: the DBI render produced non-finite pixels")
    floor = bl.min_transmission
    tau = lambda img: -np.log(np.clip(img, floor, None))  # noqa: E731
    geom = inputs.geometry
    metrics = {"collection_half_angle_deg": math.degrees(theta_c),
               "lens_half_angle_deg": math.degrees(bl.lens_half_angle_rad)}
    plv = k_plv = None
    tau_mc = tau(trans)
    if len(inputs.cloud):
        k_plv = plv_coefficient(inputs.cloud, opt, theta_c, med.mu, phase_full,
                                bl.lens_half_angle_rad) \
            if hasattr(opt, "parcel_cross_sections") else None
    raw = None
    if k_plv:
        plv = tau_mc / k_plv
        metrics["liquid_length_m"] = {"dbi_render": liquid_length(plv, geom),
                                      "beer_lambert_corrected": liquid_length(
                                          tau(bl_corr) / k_plv, geom)}
        metrics["liquid_length_frame_limited"] = frame_limited(plv)
        if len(parts) == 2:  # half the difference of the halves: the noise of their mean
            la, lb = (liquid_length(tau(p) / k_plv, geom) for p in parts)
            metrics["liquid_length_noise_m"] = {
                "dbi_render": {t: 0.5 * abs(la[t] - lb[t]) for t in la}}
        if cfd_plv:
            raw = projected_liquid_volume(inputs.cloud, line_of_sight=geom.camera_dir,
                                          pixel_size_m=geom.pixel_size_m, origin=geom.origin,
                                          axis=geom.e_axis)
            metrics["liquid_length_m"]["raw_cfd_plv"] = dict(raw.penetration_m)
        k_naive = plv_coefficient(inputs.cloud, opt, 0.0, med.mu, phase_full)
        metrics["plv_coefficient_full_cext_per_mm"] = k_naive
        metrics["liquid_length_m"]["dbi_render_full_cext"] = liquid_length(tau_mc / k_naive, geom)
        metrics["liquid_length_m"]["beer_lambert_full"] = liquid_length(tau(bl_full) / k_naive,
                                                                        geom)
    meta = {"kind": "dbi", "spp": spp, "spp_used": int(sum(used)), "seed": seed,
            "settings": settings.to_dict(), "estimator": bl.estimator,
            "residual_smoothing_px": sigma_px, "seconds_render": t1 - t0,
            "seconds_deterministic": t2 - t1,
            "backlight": bl.describe(), "forward_fraction": [float(v) for v in F],
            "plv_coefficient_per_mm": k_plv, "tau_max": bl.tau_max,
            "deterministic_spp": n_det, "deterministic_spp_used": n_det_used,
            "grid": inputs.grid_info,
            "optics": {"n_mu": int(len(med.mu)),
                       "n_mu_rule": dict(getattr(opt, "info", {}).get("n_mu_rule", {}))}}
    return DBIResult(transmission=trans, tau=tau_mc, tau_beer_lambert=tau(bl_full),
                     tau_corrected=tau(bl_corr), plv=plv, collection_half_angle_rad=theta_c,
                     forward_fraction=F, plv_coefficient_per_mm=k_plv, metrics=metrics,
                     geometry=geom, metadata=meta, inputs=inputs, raw_plv=raw)


def dbi_metrics(result: DBIResult) -> dict:
    """JSON-friendly summary of a DBI render.

    Parameters
    ----------
    result : DBIResult
        A DBI render.

    Returns
    -------
    dict
        Liquid lengths per model [mm] and the rendered one's Monte Carlo noise [mm]
        (``liquid_length_noise_mm``), collection and lens half-angles [degree], the PLV
        coefficients [mm^-1] and the mean optical thickness [dimensionless] of each model over
        the pixels where the full-``C_ext`` Beer-Lambert tau exceeds 0.01 (a mask fixed by the
        medium, the same for every collection angle); ``settings``: the render's
        :class:`DBISettings` (its ``spp_from`` says whether the spp is the scene's or an
        argument's).
    """
    m = result.tau_beer_lambert > 0.01
    out = {"collection_half_angle_deg": result.metrics["collection_half_angle_deg"],
           "lens_half_angle_deg": result.metrics["lens_half_angle_deg"],
           "mean_tau_render": float(result.tau[m].mean()) if m.any() else 0.0,
           "mean_tau_beer_lambert": float(result.tau_beer_lambert[m].mean()) if m.any() else 0.0,
           "mean_tau_corrected": float(result.tau_corrected[m].mean()) if m.any() else 0.0,
           "plv_coefficient_per_mm": result.plv_coefficient_per_mm}
    ll = result.metrics.get("liquid_length_m", {})
    out["liquid_length_mm"] = {k: {str(t): v * 1e3 for t, v in d.items()} for k, d in ll.items()}
    noise = result.metrics.get("liquid_length_noise_m", {})  # Monte Carlo noise (two halves)
    out["liquid_length_noise_mm"] = {k: {str(t): v * 1e3 for t, v in d.items()}
                                     for k, d in noise.items()}
    out["plv_coefficient_full_cext_per_mm"] = result.metrics.get("plv_coefficient_full_cext_per_mm")
    out["settings"] = result.metadata.get("settings")
    return out
