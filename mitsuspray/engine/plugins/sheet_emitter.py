"""``sheet_emitter``: a collimated light sheet as a Mitsuba emitter (delta direction).

Light travels along ``e_sheet``; the irradiance on a plane normal to ``e_sheet`` is the
sheet profile E(x) of :class:`mitsuspray.engine.plugins._data.SheetData` (W/m^2), so a next-event
estimate from a point x returns direction ``-e_sheet`` with weight E(x) and leaves the
transmittance between x and the emitter to the integrator (stock ``volpath`` computes it
through the medium; :mod:`sheet_integrator` uses the exact voxel sum). Works with any
Mitsuba integrator that does emitter sampling (``volpath`` was checked in the tests).
"""

from __future__ import annotations

from mitsuspray.engine.plugins._data import get_data
from mitsuspray.engine.plugins._jit import JitSheet
from mitsuspray.engine.plugins._variant import per_variant
from mitsuspray._llvm import drjit as dr

__all__ = ["emitter_class"]


@per_variant
def emitter_class(mi):
    """The emitter class for the current Mitsuba variant (created once per variant)."""
    class SheetEmitter(mi.Emitter):
        def __init__(self, props):
            super().__init__(props)
            self.key = props["data_key"]
            self.sheet = get_data(self.key)
            self.jit = JitSheet(mi, self.sheet)
            self.m_flags = mi.EmitterFlags.DeltaDirection
            self.far = float(self.sheet.far)

        def sample_direction(self, it, sample, active=True):
            E = self.jit.irradiance(it.p)
            ds = dr.zeros(mi.DirectionSample3f)
            ds.p = it.p - self.jit.e_sheet * self.far
            ds.n = mi.Vector3f(self.jit.e_sheet)
            ds.d = -mi.Vector3f(self.jit.e_sheet)
            ds.dist = mi.Float(self.far)
            ds.pdf = mi.Float(1.0)
            ds.delta = mi.Bool(True)
            ds.time = it.time
            ds.emitter = mi.EmitterPtr(self)
            return ds, mi.Spectrum(dr.select(active, E, 0.0))

        def pdf_direction(self, it, ds, active=True):
            return mi.Float(0.0)

        def eval_direction(self, it, ds, active=True):
            return mi.Spectrum(0.0)

        def eval(self, si, active=True):
            return mi.Spectrum(0.0)

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            raise NotImplementedError("sheet_emitter does not support light tracing")

        def bbox(self):
            return mi.ScalarBoundingBox3f()

        def traverse(self, callback):
            pass

        def parameters_changed(self, keys):
            pass

        def to_string(self):
            return f"SheetEmitter[{self.sheet.profile}, E0={self.sheet.irradiance_w_m2} W/m^2]"

    return SheetEmitter
