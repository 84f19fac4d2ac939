"""What every optics table is made from: (m, wavelength, n_medium), its error, its cache version."""

from __future__ import annotations

import math

from mitsuspray.optics import cache as _cache

__all__ = ["OpticsError", "optics_inputs", "table_code_version"]


class OpticsError(ValueError):
    """Inputs that cannot make an optics table (names the argument and the bound)."""


def optics_inputs(source) -> tuple[complex, float, float]:
    """Relative index, wavelength and ambient index of an optics source.

    Parameters
    ----------
    source : SceneSpec or tuple
        A scene, or ``(m, wavelength_m [m], n_medium)``.

    Returns
    -------
    m : complex
        Relative refractive index, ``Re m > 0``, ``Im m >= 0``. [dimensionless]
    wavelength_m : float
        Vacuum wavelength. [m]
    n_medium : float
        Refractive index of the ambient. [dimensionless]
    """
    if isinstance(source, tuple | list):
        if len(source) != 3:
            raise OpticsError("optics source tuple must be (m, wavelength_m, n_medium)")
        m, wl, nmed = source
        m = complex(m)
        wl = float(wl)
        nmed = float(nmed)
    elif hasattr(source, "relative_index") and hasattr(source, "wavelength_m"):
        m, wl, nmed = complex(source.relative_index()), float(source.wavelength_m), float(source.n_medium())
    else:
        raise OpticsError(f"optics source must be a SceneSpec or (m, wavelength_m, n_medium), "
                          f"got {type(source).__name__}")
    if not (m.real > 0 and m.imag >= 0):
        raise OpticsError(f"relative refractive index must have Re > 0 and Im >= 0, got {m}")
    if not (wl > 0 and math.isfinite(wl)):
        raise OpticsError(f"wavelength_m must be > 0, got {wl!r}")
    if not (nmed > 0 and math.isfinite(nmed)):
        raise OpticsError(f"n_medium must be > 0, got {nmed!r}")
    return m, wl, nmed



def table_code_version() -> str:
    """Cache-key version of the code that computes the tables (changes with any of it)."""
    return _cache.code_version("mitsuspray.optics.build", "mitsuspray.optics.phase",
                               "mitsuspray.optics.per_droplet", "mitsuspray.optics.cross_sections",
                               "mitsuspray.optics.mie", "mitsuspray._mie")
