"""Diffuse back-illumination (DBI) set-up of a scene: the ``[backlight]`` section.

A DBI camera looks through the spray at a diffuse light source and records the transmitted
radiance ``I``; ``I / I0`` (``I0``: the same pixel without spray) and ``tau = -ln(I/I0)``
are the measured quantities (the ECN liquid-length technique [1]_).

Geometry (scene keys, file units)
---------------------------------
``[backlight]``
``source_diameter_mm``      diameter of the diffuser (a disk centred on the camera axis,
                            perpendicular to it, behind the spray), mm.
``source_distance_mm``      distance from the object plane (through the spray axis) to the
                            diffuser, mm.
``emission_half_angle_deg`` half-angle, about the optical axis, of the cone into which the
                            diffuser emits; 90 (default) = Lambertian (uniform radiance in
                            every direction toward the camera); ``"lens"`` = the lens's own
                            acceptance half-angle (a diffuser behind a field lens that sends
                            its light only into the camera's collection cone).
``lens_half_angle_deg``     object-side half-angle of the lens's acceptance cone; default
                            from ``focal_length_mm`` (here) with ``[camera] f_number`` and
                            ``distance_mm`` (``tan theta_L = f / (2 N distance)``), or
                            ``[camera] f_number`` and ``magnification``
                            (``tan theta_L = M / (2 N (1 + M))``, thin lens), or
                            ``aperture_diameter_mm`` and ``distance_mm``
                            (``tan theta_L = D / (2 distance)``). Rays through each
                            pixel's object point fill this cone, so droplets off the object
                            plane are seen defocused (depth of field included).
``min_transmission``        detection floor of I/I0 (camera dynamic range), default 1e-4:
                            tau is reported up to ``-ln(min_transmission)``.
``max_scattering_order``    scattering events followed per path (default 64).
``spp``                     camera paths per pixel (default: ``[integrator] spp``).
``estimator``               ``"residual"`` (default) or ``"monte_carlo"``: how the image is
                            formed from the Monte Carlo paths (below).
``deterministic_spp``       rays per pixel of the two deterministic Beer-Lambert passes
                            (footprint x lens cone, stratified; default 256).
``residual_smoothing_voxels`` width (Gaussian sigma, in voxels of the medium, default 1.25)
                            over which the ``"residual"`` estimator averages the Monte Carlo
                            residual; 0 keeps the plain Monte Carlo image.

The image estimator
-------------------
``"monte_carlo"``: I/I0 of the paths alone (``plugins/dbi_integrator.py``), whose per-pixel
noise is that of the scattered light each path finds or misses. ``"residual"``: the
deterministic corrected Beer-Lambert image ``T_c`` (every ray's exact transmittance with
``sigma_t - sum_k F_k sigma_s_k``, :func:`mitsuspray.engine.dbi.collected_fraction`) plus the
Monte Carlo's departure from it smoothed over ``residual_smoothing_voxels``:
``T = T_c + G * (T_mc - T_c)``. The smoothing acts only on what the cheap model misses
(multiple scattering, the lateral path of the scattered light), which varies no faster
than the medium's voxels; the sharp structure (voxel edges, depth of field) is that of
``T_c``, exact per ray. Consistent: ``G`` tends to the identity as the smoothing goes to 0;
its bias and noise are measured in ``validation/results/dbi_noise.md``.

Which forward-scattered light counts
------------------------------------
A pixel in focus on object point P averages the radiance of the rays from P that the lens
accepts: directions ``d`` within ``theta_L`` of the axis. A droplet near P scatters light
arriving from direction ``d'`` into ``d``; that light carries the source radiance if ``d'``,
traced back, hits the diffuser inside its emission cone. The source therefore appears to
the droplet as a cone of half-angle ``theta_src = min(atan(R / z), theta_e)`` (R source
radius, z source distance, theta_e emission half-angle): light scattered by an angle
``theta < theta_src - theta_L`` is always recorded as transmitted, by ``theta > theta_src +
theta_L`` never, and in between partly. For a large Lambertian source the collection angle
is the source's angular radius, *not* the lens cone; the f-number matters only when the
source's emission is restricted to the lens cone (``emission_half_angle_deg = "lens"``).
:attr:`BacklightSpec.collection_half_angle_rad` is ``theta_src``, the cone the
deterministic comparison model (Beer-Lambert with C_ext minus the forward-scattered part
inside the cone) uses; the Monte Carlo render (``plugins/dbi_integrator.py``) follows
every ray and needs no such approximation.

The diffuser must fill the lens cone of every pixel (else I0 itself varies and the image is
vignetted): ``R >= r_view + z tan(theta_L)`` with ``r_view`` the half-diagonal of the field
of view where the rays reach the diffuser; violations raise a SceneError naming
``backlight.source_diameter_mm``.

References
----------
.. [1] Westlye, Penney, Ivarsson, Pickett, Manin and Skeen,
       "Diffuse back-illumination setup for high temporally resolved extinction imaging",
       *Applied Optics* 56(17), 5028, 2017.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mitsuspray._checks import MAX_SPP
from mitsuspray.scene.lens import camera_acceptance_half_angle_rad

__all__ = ["BacklightSpec", "parse_backlight"]


@dataclass(frozen=True)
class BacklightSpec:
    """The DBI source and lens acceptance in SI units (see the module docstring).

    Attributes
    ----------
    source_radius_m : float
        Radius ``R`` of the diffuser disk. [m]
    source_distance_m : float
        Distance ``z`` of the diffuser behind the object plane. [m]
    emission_half_angle_rad : float
        Half-angle ``theta_e`` of the diffuser's emission cone about the axis (pi/2:
        Lambertian). [rad]
    lens_half_angle_rad : float
        Object-side acceptance half-angle ``theta_L`` of the lens. [rad]
    min_transmission : float, default 1e-4
        Detection floor of ``I / I0``. [dimensionless]
    max_scattering_order : int, default 64
        Scattering events followed per path.
    spp : int or None
        Paths per pixel, or ``None`` (the scene's ``[integrator] spp``).
    estimator : {"residual", "monte_carlo"}, default "residual"
        Image estimator (module docstring).
    deterministic_spp : int, default 256
        Rays per pixel of the deterministic Beer-Lambert passes.
    residual_smoothing_voxels : float, default 1.25
        Gaussian sigma of the residual's smoothing, in voxel widths. [voxel]
    """

    source_radius_m: float
    source_distance_m: float
    emission_half_angle_rad: float
    lens_half_angle_rad: float
    min_transmission: float = 1e-4
    max_scattering_order: int = 64
    spp: int | None = None
    estimator: str = "residual"
    deterministic_spp: int = 256
    residual_smoothing_voxels: float = 1.25

    @property
    def source_half_angle_rad(self) -> float:
        """Angular radius of the diffuser seen from the axis point of the object plane, rad."""
        return math.atan(self.source_radius_m / self.source_distance_m)

    @property
    def collection_half_angle_rad(self) -> float:
        """theta_src = min(source angular radius, emission half-angle), rad: the forward
        cone whose scattered light is recorded as transmitted (module docstring)."""
        return min(self.source_half_angle_rad, self.emission_half_angle_rad)

    @property
    def tau_max(self) -> float:
        """Largest reportable optical thickness, -ln(min_transmission)."""
        return -math.log(self.min_transmission)

    def describe(self) -> dict:
        return {"source_diameter_mm": 2e3 * self.source_radius_m,
                "source_distance_mm": 1e3 * self.source_distance_m,
                "emission_half_angle_deg": math.degrees(self.emission_half_angle_rad),
                "lens_half_angle_deg": math.degrees(self.lens_half_angle_rad),
                "collection_half_angle_deg": math.degrees(self.collection_half_angle_rad),
                "min_transmission": self.min_transmission,
                "max_scattering_order": self.max_scattering_order, "spp": self.spp,
                "estimator": self.estimator, "deterministic_spp": self.deterministic_spp,
                "residual_smoothing_voxels": self.residual_smoothing_voxels}


def parse_backlight(sec, camera) -> BacklightSpec:
    """Validate a ``[backlight]`` section against the parsed camera.

    Parameters
    ----------
    sec : mitsuspray.scene.Section
        The ``[backlight]`` section (keys and file units in the module docstring: mm and
        degrees).
    camera : mitsuspray.scene.CameraSpec
        The scene's parsed camera (f-number, distance, lens model, field of view).

    Returns
    -------
    BacklightSpec
        The set-up in SI units (m, rad).

    Raises
    ------
    mitsuspray.scene.SceneError
        A missing or out-of-range key, or a diffuser that does not fill every pixel's lens
        cone; the message names the scene key.
    """
    for key in ("source_diameter_mm", "source_distance_mm"):
        if not sec.has(key):
            raise sec.err(key, "is required in [backlight] (mm)")
    R = 0.5e-3 * sec.number("source_diameter_mm", None, gt=0)
    z = 1e-3 * sec.number("source_distance_mm", None, gt=0)
    lens = sec.get("lens_half_angle_deg", None)
    focal = sec.number("focal_length_mm", None, gt=0, allow_none=True)
    if lens is not None and focal is not None:
        raise sec.err("focal_length_mm", "and lens_half_angle_deg are exclusive")
    if lens is not None:
        lens_deg = sec.number("lens_half_angle_deg", None, gt=0, lt=90)
        theta_l = math.radians(lens_deg)
    elif focal is not None:
        if camera.f_number is None:
            raise sec.err("focal_length_mm", "needs [camera] f_number (pupil = focal length / N)")
        theta_l = math.atan(0.5 * focal * 1e-3 / camera.f_number / camera.distance_m)
    elif camera.lens == "thin":  # the camera's own thin lens (one formula for every image kind)
        theta_l = camera_acceptance_half_angle_rad(camera)
    else:
        raise sec.err("lens_half_angle_deg", "is needed with camera.lens = \"pinhole\": give it, "
                      "or focal_length_mm here, or a [camera] lens = \"thin\" with f_number and "
                      "magnification (or aperture_diameter_mm), so the lens's collection cone is known")
    if not (0.0 < theta_l < math.pi / 2):
        raise sec.err("lens_half_angle_deg", f"must be in (0, 90) deg, got "
                      f"{math.degrees(theta_l):g}")
    em = sec.get("emission_half_angle_deg", 90.0)
    if isinstance(em, str):
        if em.lower() != "lens":
            raise sec.err("emission_half_angle_deg", f"must be an angle in (0, 90] deg or "
                          f"'lens', got {em!r}")
        theta_e = theta_l
    else:
        theta_e = math.radians(sec.number("emission_half_angle_deg", 90.0, gt=0, le=90))
    field = 0.0
    if camera.projection == "perspective":
        field = math.atan(0.5 * math.hypot(*camera.field_of_view_m) / camera.distance_m)
    if theta_e < theta_l + field - 1e-12:
        raise sec.err("emission_half_angle_deg", f"= {math.degrees(theta_e):.4g} deg is "
                      f"narrower than the lens cone ({math.degrees(theta_l):.4g} deg"
                      + (f" + field angle {math.degrees(field):.3g} deg" if field else "")
                      + "): the diffuser would not fill the lens's collection cone")
    floor = sec.number("min_transmission", 1e-4, gt=0, lt=1)
    order = sec.number("max_scattering_order", 64, ge=1, le=10000, integer=True)
    spp = sec.number("spp", None, ge=1, le=MAX_SPP, integer=True, allow_none=True)
    estimator = sec.choice("estimator", "residual", ("residual", "monte_carlo"))
    n_det = sec.number("deterministic_spp", 256, ge=1, le=MAX_SPP, integer=True)
    smooth = sec.number("residual_smoothing_voxels", 1.25, ge=0, le=16)
    sec.done()
    # The diffuser must fill every pixel's lens cone where the rays reach it.
    w, h = camera.field_of_view_m
    r_view = 0.5 * math.hypot(w, h)
    if camera.projection == "perspective":
        r_view *= 1.0 + z / camera.distance_m
    need = r_view + z * math.tan(theta_l)
    if R < need * (1 - 1e-12):
        raise sec.err("source_diameter_mm", f"= {2e3 * R:g} mm does not fill the field of "
                      f"view: the lens cones of the image corners reach {2e3 * need:.4g} mm "
                      f"across at the diffuser ({1e3 * z:g} mm behind the object plane)")
    return BacklightSpec(source_radius_m=R, source_distance_m=z, emission_half_angle_rad=theta_e,
                         lens_half_angle_rad=theta_l, min_transmission=float(floor),
                         max_scattering_order=int(order), spp=None if spp is None else int(spp),
                         estimator=estimator, deterministic_spp=int(n_det),
                         residual_smoothing_voxels=float(smooth))
