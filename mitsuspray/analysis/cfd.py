"""Raw-CFD spray metrics computed directly from the parcels.

These are what spray CFD studies usually compare with experiments, and what the
image-based metrics of :mod:`mitsuspray.analysis` are compared with:

* liquid penetration: the axial distance from the injector holding a given fraction
  (99 % in the paper, 95 % also common) of the liquid mass;
* ECN projected liquid volume (PLV, mm^3 of liquid per mm^2 of projected area along a
  line of sight) and the liquid penetration at the ECN thresholds 0.2e-3 and
  2.0e-3 mm^3/mm^2 (Engine Combustion Network, "Spray A" liquid-length guidelines;
  Pickett et al., SAE Int. J. Engines 4(1), 2011-01-0686; Kastengren et al.,
  Atomization and Sprays 2014);
* a parcel-based cone angle (definition in :func:`cone_angle_from_parcels`);
* D32, liquid mass, parcel count (:func:`summary`).

Lengths are metres, angles degrees, masses kg.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mitsuspray import _lazy
from mitsuspray.parcels import ParcelCloud, ParcelDataError

ndimage = _lazy.load("scipy.ndimage")

__all__ = ["ECN_PLV_THRESHOLDS", "PLV_MAX_PIXELS", "PLV_BULK_FRACTION", "PLV_BULK_MARGIN", "PLVResult",
           "axial_distance", "liquid_penetration", "projected_liquid_volume", "farthest_crossing",
           "cone_angle_from_parcels", "summary"]

#: ECN PLV thresholds, mm^3 of liquid per mm^2 of projected area
ECN_PLV_THRESHOLDS = (0.2e-3, 2.0e-3)


def _frame(cloud: ParcelCloud, origin, axis) -> tuple[np.ndarray, np.ndarray]:
    if origin is None or axis is None:
        o, a = (cloud.origin, cloud.axis)
        origin = o if origin is None else origin
        axis = a if axis is None else axis
    if origin is None or axis is None:
        raise ParcelDataError(
            f"{cloud.source}: injector origin/axis unknown; pass origin=(x, y, z) m and "
            "axis=(ax, ay, az), or read an OpenFOAM case whose injection model states them")
    origin = np.asarray(origin, dtype=float).reshape(3)
    axis = np.asarray(axis, dtype=float).reshape(3)
    n = np.linalg.norm(axis)
    if not np.all(np.isfinite(origin)) or not np.isfinite(n) or n == 0:
        raise ValueError(f"origin {origin} / axis {axis}: expected finite values and a non-zero axis")
    return origin, axis / n


def _check_fraction(fraction: float, name: str = "fraction") -> float:
    fraction = float(fraction)
    if not (0.0 < fraction <= 1.0):
        raise ValueError(f"{name}={fraction}: expected 0 < {name} <= 1")
    return fraction


def axial_distance(cloud: ParcelCloud, origin=None, axis=None) -> np.ndarray:
    """Signed distance of each parcel along the spray axis from the injector.

    Parameters
    ----------
    cloud : ParcelCloud
        The parcels.
    origin : array_like of 3 floats, optional
        Injector position (default ``cloud.origin``). [m]
    axis : array_like of 3 floats, optional
        Spray axis direction, any length (default ``cloud.axis``). [dimensionless]

    Returns
    -------
    numpy.ndarray
        ``(position - origin) . axis_hat``, shape (N,). [m]
    """
    o, a = _frame(cloud, origin, axis)
    return (cloud.position - o) @ a


def _mass_quantile(values: np.ndarray, weights: np.ndarray, fraction: float) -> float:
    """Smallest value v such that the weight of {values <= v} >= fraction * total."""
    order = np.argsort(values, kind="stable")
    cum = np.cumsum(weights[order])
    total = cum[-1]
    if not total > 0:
        raise ParcelDataError("the cloud holds no liquid mass")
    i = int(np.searchsorted(cum, fraction * total * (1 - 1e-12), side="left"))
    return float(values[order][min(i, len(values) - 1)])


def liquid_penetration(cloud: ParcelCloud, fraction: float = 0.99, origin=None, axis=None) -> float:
    """Axial distance from the injector that holds ``fraction`` of the liquid mass.

    Parameters
    ----------
    cloud : ParcelCloud
        The parcels (not empty).
    fraction : float, default 0.99
        Liquid-mass fraction in (0, 1]; 0.99 is the paper's raw-CFD penetration ([Wang] in
        :mod:`mitsuspray`), 0.95 is also common. [dimensionless]
    origin : array_like of 3 floats, optional
        Injector position (default ``cloud.origin``). [m]
    axis : array_like of 3 floats, optional
        Spray axis direction, any length (default ``cloud.axis``). [dimensionless]

    Returns
    -------
    float
        Penetration ``s_f``, >= 0; a :class:`mitsuspray.parcels.ParcelDataError` where it would
        be negative (the liquid upstream of ``origin`` along ``axis``: a reversed axis). [m]

    Notes
    -----
    ``s_f`` is the smallest ``s`` such that the parcels with axial distance ``<= s`` carry at
    least ``fraction`` of the total liquid mass, parcel mass ``= n pi/6 d^3 rho_l``.
    """
    fraction = _check_fraction(fraction)
    cloud.require_nonempty()
    s = axial_distance(cloud, origin, axis)
    pen = _mass_quantile(s, cloud.parcel_mass, fraction)
    if pen < 0:  # a reversed axis or a wrong origin: no penetration to report
        raise ParcelDataError(
            f"{cloud.source}: {fraction:.4g} of the liquid mass lies upstream of the injector along the axis "
            f"(penetration {pen:.4g} m); check the origin and that the axis points from the injector into the spray")
    return pen


@dataclass(frozen=True)
class PLVResult:
    """Projected liquid volume image and the ECN penetrations derived from it.

    Attributes
    ----------
    image : numpy.ndarray
        (rows, cols) PLV; the row index grows along the spray axis from the injector (row 0
        starts at ``axial_min_m``), the column index along ``e_lateral`` (column 0 starts at
        ``lateral_min_m``). [mm^3 of liquid per mm^2 of projected area]
    pixel_size_m : float
        Edge of one (square) pixel. [m]
    axial_min_m, lateral_min_m : float
        Axial and lateral position of the image's first row and column edge. [m]
    e_axis, e_lateral, line_of_sight : numpy.ndarray
        Unit vectors (3,) of the rows, the columns and the viewing direction. [dimensionless]
    penetration_m : dict
        ``{threshold [mm^3/mm^2]: farthest axial distance where the PLV reaches it [m]}``
        (NaN if nowhere).
    """

    image: np.ndarray
    pixel_size_m: float
    axial_min_m: float
    lateral_min_m: float
    e_axis: np.ndarray
    e_lateral: np.ndarray
    line_of_sight: np.ndarray
    penetration_m: dict

    @property
    def axial_centres_m(self) -> np.ndarray:
        return self.axial_min_m + (np.arange(self.image.shape[0]) + 0.5) * self.pixel_size_m

    @property
    def lateral_centres_m(self) -> np.ndarray:
        return self.lateral_min_m + (np.arange(self.image.shape[1]) + 0.5) * self.pixel_size_m


def projected_liquid_volume(cloud: ParcelCloud, line_of_sight=None, pixel_size_m: float = 1e-4,
                            origin=None, axis=None, thresholds=ECN_PLV_THRESHOLDS,
                            extent_m: tuple[float, float] | None = None,
                            smoothing_sigma_m: float | None = 0.25e-3) -> PLVResult:
    """ECN projected liquid volume (PLV) seen along ``line_of_sight``.

    Parameters
    ----------
    cloud : ParcelCloud
        The parcels (not empty).
    line_of_sight : array_like of 3 floats, optional
        Viewing direction; default: perpendicular to the axis (the axis crossed with the world
        direction least aligned with it). [dimensionless]
    pixel_size_m : float, default 1e-4
        Edge of the square pixels (ECN analyses use about 0.1 mm). [m]
    origin : array_like of 3 floats, optional
        Injector position (default ``cloud.origin``). [m]
    axis : array_like of 3 floats, optional
        Spray axis direction, any length (default ``cloud.axis``). [dimensionless]
    thresholds : sequence of float, default :data:`ECN_PLV_THRESHOLDS`
        PLV levels at which the penetration is reported. [mm^3/mm^2]
    extent_m : (float, float), optional
        ``(axial_max, lateral_half_width)`` of the image; default from the parcels: their full
        extent, but at most the region holding 99.9 % of the liquid volume widened by its own
        size (a few stray parcels far away are left out rather than sizing the image). An
        image above :data:`PLV_MAX_PIXELS` pixels is refused. [m]
    smoothing_sigma_m : float or None, default 0.25e-3
        Standard deviation of the Gaussian kernel that spreads each parcel's volume (about half
        a typical spray-CFD cell), standing in for the Eulerian liquid-volume-fraction field
        that ECN PLV is defined on; ``None`` or 0: none. Without it a single parcel in one pixel
        easily exceeds both thresholds. [m]

    Returns
    -------
    PLVResult
        The PLV image [mm^3/mm^2] and the penetration per threshold [m].

    Notes
    -----
    Each parcel's liquid volume ``n pi/6 d^3`` is binned into pixels in the plane
    perpendicular to the line of sight, spanned by the spray axis (rows) and
    ``e_lateral = axis x line_of_sight`` (columns); ``PLV = V_liquid / A_pixel``. The
    penetration at a threshold is the farthest axial position where the lateral maximum of the
    PLV is at or above it, linearly interpolated between pixel centres.
    """
    cloud.require_nonempty()
    if not (pixel_size_m > 0 and np.isfinite(pixel_size_m)):
        raise ValueError(f"pixel_size_m={pixel_size_m}: expected a positive length in m")
    o, a = _frame(cloud, origin, axis)
    if line_of_sight is None:
        helper = np.eye(3)[int(np.argmin(np.abs(a)))]
        los = np.cross(a, helper)
    else:
        los = np.asarray(line_of_sight, dtype=float).reshape(3)
    los = los - (los @ a) * a  # only the part perpendicular to the axis matters
    n = np.linalg.norm(los)
    if n < 1e-12:
        raise ValueError(f"line_of_sight {line_of_sight} is parallel to the spray axis {a}")
    los /= n
    e_lat = np.cross(a, los)
    rel = cloud.position - o
    s = rel @ a
    t = rel @ e_lat
    vol = cloud.count * cloud.droplet_volume  # m^3
    pad = 4.0 * (smoothing_sigma_m or 0.0) + pixel_size_m
    if extent_m is None:
        s_lo, s_hi, t_hi = _bulk_extent(s, np.abs(t), vol)
        s_max = max(min(float(s.max()), s_hi), 0.0) + pad
        half = min(float(np.abs(t).max()), t_hi) + pad
        s_min = min(0.0, float(np.floor((max(float(s.min()), s_lo) - pad) / pixel_size_m)
                               * pixel_size_m))
    else:
        s_max, half = map(float, extent_m)
        s_min = 0.0
    nrows = int(np.ceil((s_max - s_min) / pixel_size_m)) + 1
    ncols = 2 * int(np.ceil(half / pixel_size_m)) + 1
    if nrows * ncols > PLV_MAX_PIXELS:
        raise ValueError(
            f"{cloud.source}: a projected-liquid-volume image of {nrows}x{ncols} pixels of "
            f"{pixel_size_m * 1e3:g} mm (over {(s_max - s_min) * 1e3:.4g} x {2 * half * 1e3:.4g} mm) "
            f"exceeds {PLV_MAX_PIXELS} pixels; use a larger pixel_size_m or a smaller extent_m")
    lat_min = -ncols * pixel_size_m / 2.0
    r = np.floor((s - s_min) / pixel_size_m).astype(np.int64)
    c = np.floor((t - lat_min) / pixel_size_m).astype(np.int64)
    ok = (r >= 0) & (r < nrows) & (c >= 0) & (c < ncols)
    img = np.bincount(r[ok] * ncols + c[ok], vol[ok], nrows * ncols).reshape(nrows, ncols)
    if smoothing_sigma_m:
        img = ndimage.gaussian_filter(img, smoothing_sigma_m / pixel_size_m, mode="constant")
    img = img * 1e9 / (pixel_size_m**2 * 1e6)  # m^3 -> mm^3, m^2 -> mm^2
    res = PLVResult(img, float(pixel_size_m), float(s_min), float(lat_min), a, e_lat, los, {})
    prof = img.max(axis=1)
    centres = res.axial_centres_m
    for thr in thresholds:
        res.penetration_m[float(thr)] = farthest_crossing(prof, centres, float(thr))
    return res


#: Most pixels a PLV image may have (float64: 8 B each, twice with smoothing): 320 MB.
PLV_MAX_PIXELS = 40_000_000
#: The default PLV image spans the region holding this fraction of the liquid volume ...
PLV_BULK_FRACTION = 0.999
#: ... widened by this factor of its size, so that only far strays fall outside.
PLV_BULK_MARGIN = 1.0


def _bulk_extent(s: np.ndarray, t_abs: np.ndarray, vol: np.ndarray) -> tuple[float, float, float]:
    """(axial min, axial max, lateral half width), m, of the region holding
    :data:`PLV_BULK_FRACTION` of the liquid volume, widened by :data:`PLV_BULK_MARGIN` times
    its size: parcels beyond (a stray parcel metres away, a unit mistake in a few rows) do
    not size the image, so its cost does not depend on them."""
    tail = 0.5 * (1.0 - PLV_BULK_FRACTION)
    lo, hi = _mass_quantile(s, vol, tail), _mass_quantile(s, vol, 1.0 - tail)
    t_q = _mass_quantile(t_abs, vol, PLV_BULK_FRACTION)
    span = max(hi - lo, 0.0)
    return lo - PLV_BULK_MARGIN * span, hi + PLV_BULK_MARGIN * span, t_q * (1.0 + PLV_BULK_MARGIN)


def farthest_crossing(profile: np.ndarray, x: np.ndarray, thr: float) -> float:
    """Farthest position where a profile still reaches a threshold.

    Parameters
    ----------
    profile : numpy.ndarray
        (n,) profile sampled at ``x`` (e.g. projected liquid volume along the axis), any unit.
    x : numpy.ndarray
        (n,) increasing sample positions, any length unit.
    thr : float
        Threshold, unit of ``profile``.

    Returns
    -------
    float
        Position, unit of ``x``, where the profile falls below ``thr`` after its last sample at
        or above it (linear interpolation to the next sample; the last sample's position when
        the profile ends above; NaN when it never reaches ``thr``).
    """
    above = np.nonzero(profile >= thr)[0]
    if above.size == 0:
        return float("nan")
    i = int(above[-1])
    if i + 1 >= len(profile):
        return float(x[i])
    p0, p1 = profile[i], profile[i + 1]
    frac = (p0 - thr) / (p0 - p1) if p0 != p1 else 0.0
    return float(x[i] + frac * (x[i + 1] - x[i]))


def cone_angle_from_parcels(cloud: ParcelCloud, fraction: float = 0.95, window=(0.1, 0.6),
                            penetration_fraction: float = 0.99, origin=None, axis=None) -> float:
    """Full cone angle of the liquid spray from the parcels.

    Parameters
    ----------
    cloud : ParcelCloud
        The parcels (not empty).
    fraction : float, default 0.95
        Liquid-mass fraction the cone holds within the window. [dimensionless]
    window : (float, float), default (0.1, 0.6)
        Axial window as fractions of the liquid penetration at ``penetration_fraction``.
        [dimensionless]
    penetration_fraction : float, default 0.99
        Mass fraction of the penetration that scales the window. [dimensionless]
    origin : array_like of 3 floats, optional
        Injector position (default ``cloud.origin``). [m]
    axis : array_like of 3 floats, optional
        Spray axis direction, any length (default ``cloud.axis``). [dimensionless]

    Returns
    -------
    float
        Full cone angle ``2 theta_half``. [degree]

    Notes
    -----
    The parcels whose axial distance ``s`` lies in ``window`` x (penetration) count, by
    default 10-60 % of the 99 % mass penetration (near-nozzle and tip regions excluded, as
    image-based definitions such as SAE J2715 restrict the cone to the upstream part of the
    spray). Each has the half-angle ``theta = arctan(r / s)``, ``r`` its radial distance from
    the axis; ``theta_half`` is the liquid-mass-weighted ``fraction`` quantile of ``theta``.
    """
    fraction = _check_fraction(fraction)
    lo, hi = map(float, window)
    if not (0.0 <= lo < hi <= 1.0):
        raise ValueError(f"window={window}: expected 0 <= lo < hi <= 1 (fractions of the penetration)")
    cloud.require_nonempty()
    o, a = _frame(cloud, origin, axis)
    pen = liquid_penetration(cloud, penetration_fraction, o, a)
    rel = cloud.position - o
    s = rel @ a
    r = np.linalg.norm(rel - s[:, None] * a, axis=1)
    sel = (s > max(lo * pen, 0.0)) & (s <= hi * pen)
    if not sel.any():
        raise ParcelDataError(
            f"{cloud.source}: no parcels between {lo:g} and {hi:g} of the penetration {pen:g} m")
    theta = np.arctan2(r[sel], s[sel])
    half = _mass_quantile(theta, cloud.parcel_mass[sel], fraction)
    return float(np.degrees(2.0 * half))


def summary(cloud: ParcelCloud, fractions=(0.99, 0.95)) -> dict:
    """Raw-CFD numbers of a snapshot with units in the keys (JSON-ready).

    Parameters
    ----------
    cloud : ParcelCloud
        The parcels (may be empty).
    fractions : sequence of float, default (0.99, 0.95)
        Liquid-mass fractions of the penetrations reported. [dimensionless]

    Returns
    -------
    dict
        Always ``time_s`` [s], ``n_parcels``, ``n_droplets``, ``liquid_mass_kg`` [kg],
        ``d32_m``, ``d10_m``, ``d_max_m`` [m]. With a known injector (origin and axis) also
        ``pen99_m``, ``pen95_m`` (per ``fractions``) [m], ``cone_angle_deg`` [degree] and the
        ECN PLV penetrations ``plv_pen_0.0002_m`` and ``plv_pen_0.002_m`` [m] (thresholds
        0.2e-3 and 2.0e-3 mm^3/mm^2; line of sight perpendicular to the axis, 0.1 mm pixels,
        0.25 mm Gaussian kernel).
    """
    out: dict = {"time_s": float(cloud.time), "n_parcels": int(len(cloud)), "source": cloud.source}
    if len(cloud) == 0:
        out.update(n_droplets=0.0, liquid_mass_kg=0.0, d32_m=float("nan"), d10_m=float("nan"),
                   d_max_m=float("nan"))
        return out
    w = cloud.count
    out["n_droplets"] = float(w.sum())
    out["liquid_mass_kg"] = cloud.liquid_mass
    out["d32_m"] = cloud.d32
    out["d10_m"] = float(np.sum(w * cloud.diameter) / np.sum(w))
    out["d_max_m"] = float(cloud.diameter.max())
    if cloud.origin is not None and cloud.axis is not None:
        for f in fractions:
            out[f"pen{round(f * 100):d}_m"] = liquid_penetration(cloud, f)
        try:
            out["cone_angle_deg"] = cone_angle_from_parcels(cloud)
        except ParcelDataError:
            out["cone_angle_deg"] = float("nan")
        plv = projected_liquid_volume(cloud)
        for thr, pen in plv.penetration_m.items():
            out[f"plv_pen_{thr:g}_m"] = pen
    return out
