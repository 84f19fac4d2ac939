"""Mitsuba plugins written in Python/Dr.Jit (imported only by :mod:`mitsuspray.engine`).

* ``sheet_emitter`` -- a collimated light sheet (delta direction, profile E(x) in W/m^2);
* ``size_phase`` -- size-resolved tabulated Mie phase function (mixture of size classes
  weighted by sigma_s_k at the interaction point);
* ``sheet_integrator`` -- single scattering sampled inside the sheet with exact
  transmittance through the whole voxel medium, optional higher orders;
* ``dbi_integrator`` -- diffuse back-illumination (extinction) images, I/I0, with the
  light scattered into the collection cone (multiple scattering).
* ``random_walk`` (not a plugin) -- photons traced from given origins and directions through
  the same voxel medium and phase tables, tallied where they leave the grid (slab benchmarks).

:func:`register_all` registers them with Mitsuba for the current variant.
"""

from __future__ import annotations

from mitsuspray.engine.plugins._data import MediumData, SheetData, get_data, register_data, release_data
from mitsuspray.engine.plugins.dbi_integrator import integrator_class as dbi_class
from mitsuspray.engine.plugins.sheet_emitter import emitter_class
from mitsuspray.engine.plugins.sheet_integrator import integrator_class
from mitsuspray.engine.plugins.size_phase import phase_class

_registered: set[str] = set()


def register_all(mi) -> None:
    """Register the plugins for the current Mitsuba variant (idempotent)."""
    variant = mi.variant()
    if variant in _registered:
        return
    mi.register_emitter("sheet_emitter", lambda props: emitter_class(mi)(props))
    mi.register_phase("size_phase", lambda props: phase_class(mi)(props))
    mi.register_integrator("sheet_integrator", lambda props: integrator_class(mi)(props))
    mi.register_integrator("dbi_integrator", lambda props: dbi_class(mi)(props))
    _registered.add(variant)


__all__ = ["MediumData", "SheetData", "register_all", "register_data", "get_data", "release_data"]
