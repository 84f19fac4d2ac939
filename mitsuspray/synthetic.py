"""Synthetic spray clouds shaped like a single-hole gasoline spray.

For tests, benchmarks and scaling studies where a real CFD snapshot is not needed
or too small. Not a spray model: a plausible shape (a cone with a dense core and
a dilute edge, big drops near the axis and at the tip) with a known ground truth.
"""

from __future__ import annotations

import math

import numpy as np

from mitsuspray.parcels import ParcelCloud

__all__ = ["synthetic_spray"]


def _orthonormal_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def synthetic_spray(
    n_parcels: int = 20_000,
    *,
    penetration_m: float = 0.04,
    cone_angle_deg: float = 20.0,
    d32_m: float = 15e-6,
    liquid_mass_kg: float = 1.3e-6,
    liquid_density: float = 690.0,
    origin=(0.0, 0.0, 0.0),
    axis=(0.0, 0.0, 1.0),
    time_s: float = 1.0e-3,
    seed: int = 0,
    droplet_d32_m: float | None = None,
) -> ParcelCloud:
    """A cone-shaped cloud of ``n_parcels`` parcels.

    Parameters
    ----------
    penetration_m : axial reach of the farthest parcels, m (> 0).
    cone_angle_deg : full cone angle of the plume, degrees, in (0, 120).
    d32_m : size parameter of the parcels' diameters, m: the log-normal (geometric standard
        deviation 1.6, larger drops near the axis and the tip) whose parcel-weighted D32 is
        about ``d32_m``. The parcels carry equal liquid mass, so small ones hold more
        droplets and the droplets' own D32 (``cloud.d32``, the parcels' harmonic mean
        diameter) is about ``exp(-3 ln^2 1.6) d32_m``, half of it; kept so that the sprays of
        earlier studies stay the same. Give ``droplet_d32_m`` instead for a
        spray of a stated droplet D32.
    droplet_d32_m : if given, the parcels' diameters are scaled so that the droplets' Sauter
        mean diameter ``sum n d^3 / sum n d^2`` is this, m (``d32_m`` then only sets the
        shape of the distribution).
    liquid_mass_kg : total liquid mass, kg (default: 0.5 ms at 3.75 cm^3/s of
        isooctane, the paper's Table 1).
    origin, axis : injector position (m) and direction (3 numbers, not zero).
    seed : seed of the random draws, an integer >= 0.
    """
    if isinstance(n_parcels, bool) or not isinstance(n_parcels, (int, np.integer)) or n_parcels < 1:
        raise ValueError(f"n_parcels must be an integer >= 1, got {n_parcels!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    for name, v, lo, hi in (("penetration_m", penetration_m, 0.0, 10.0),
                            ("cone_angle_deg", cone_angle_deg, 0.0, 120.0),
                            ("d32_m", d32_m, 0.0, 400e-6),
                            ("liquid_mass_kg", liquid_mass_kg, 0.0, math.inf),
                            ("liquid_density", liquid_density, 0.0, math.inf)):
        if not (isinstance(v, (int, float, np.floating)) and lo < float(v) < hi):
            raise ValueError(f"{name} must be in ({lo:g}, {hi:g}), got {v!r}")
    if droplet_d32_m is not None and not (0.0 < float(droplet_d32_m) < 400e-6):
        raise ValueError(f"droplet_d32_m must be in (0, 0.0004) m, got {droplet_d32_m!r}")
    rng = np.random.default_rng(seed)
    origin = np.asarray(origin, dtype=float)
    axis = np.asarray(axis, dtype=float)
    if origin.shape != (3,) or not np.isfinite(origin).all():
        raise ValueError(f"origin must be 3 finite numbers (m), got {origin.tolist()}")
    if axis.shape != (3,) or not np.isfinite(axis).all() or not np.linalg.norm(axis) > 0:
        raise ValueError(f"axis must be 3 finite numbers, not all zero, got {axis.tolist()}")
    axis = axis / np.linalg.norm(axis)
    e1, e2 = _orthonormal_basis(axis)

    # Axial position: most parcels in the body, a thinning tip.
    s = penetration_m * rng.beta(2.2, 1.6, n_parcels)
    half = np.deg2rad(cone_angle_deg) / 2
    # Radial position: Gaussian core, width growing with distance (plus a near-nozzle floor).
    width = np.tan(half) * s * 0.5 + 2e-4
    r = np.abs(rng.normal(0.0, 1.0, n_parcels)) * width
    phi = rng.uniform(0.0, 2 * np.pi, n_parcels)
    pos = origin + s[:, None] * axis + (r * np.cos(phi))[:, None] * e1 + (r * np.sin(phi))[:, None] * e2

    # Sizes: log-normal; D32 = d_med * exp(2.5 ln^2 sigma_g).
    sig = np.log(1.6)
    core = np.exp(-((r / width) ** 2))
    scale = (0.7 + 0.6 * core) * (0.8 + 0.4 * s / penetration_m)
    d_med = d32_m / np.exp(2.5 * sig**2)
    d = np.clip(d_med * scale * np.exp(rng.normal(0.0, sig, n_parcels)), 1e-6, 400e-6)
    if droplet_d32_m is not None:  # equal-mass parcels: droplet D32 = 1 / mean(1 / d)
        for _ in range(50):  # the clip to [1, 400] um moves it: rescale until it holds
            f = float(droplet_d32_m) * float(np.mean(1.0 / d))
            d = np.clip(d * f, 1e-6, 400e-6)
            if abs(f - 1.0) < 1e-13:
                break

    # Droplet counts: parcels share the mass equally.
    m_parcel = liquid_mass_kg / n_parcels
    count = m_parcel / (liquid_density * np.pi / 6 * d**3)
    speed = 120.0 * (1 - 0.6 * s / penetration_m) * (0.5 + 0.5 * core)
    vel = speed[:, None] * ((pos - origin) / np.maximum(np.linalg.norm(pos - origin, axis=1), 1e-9)[:, None])
    return ParcelCloud(
        position=pos, diameter=d, count=count, velocity=vel,
        temperature=np.full(n_parcels, 293.0), time=time_s,
        source=f"synthetic_spray(n={n_parcels}, seed={seed})",
        origin=origin, axis=axis, liquid_density=liquid_density,
    )
